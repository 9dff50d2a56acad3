//! A conformance harness for other implementations' own test suites.
//!
//! A downstream crate (an optimised, SIMD, GPU or `rayon` version of an op) checks
//! itself against the oracle from its own `cargo test`, two ways:
//!
//! * **Golden cases**: [`golden_cases`] yields an op's fixture cases as typed values
//!   ([`GoldenCase`]: parameters, inputs, cotangents, expected outputs and gradients,
//!   tolerances, flags), built by the same generator as `fixtures/`; [`check_golden`]
//!   hands each to a candidate closure and judges the results into the same
//!   [`OpReport`] as `liga-ref verify` (render it with [`render_reports`]).
//! * **Differential testing** (cargo feature `conformance`): [`strategies`] gives
//!   proptest strategies of valid random parameters and inputs per op (shapes, edge
//!   positions, both profiles); [`check_against_oracle`] runs the oracle and the
//!   candidate on one such case, so that proptest checks thousands of cases and
//!   shrinks a failure to a minimal one.
//!
//! ```
//! use liga_ref::conformance::{check_golden, CheckOptions};
//! use liga_ref::registry::by_name;
//!
//! // The oracle judged against itself passes every golden case.
//! let op = by_name("plane-sweep").unwrap();
//! let report = check_golden("plane-sweep", &CheckOptions::default(), |case| {
//!     op.run(&case.params, &case.inputs_with_cotangents(), &case.name)
//! })
//! .unwrap();
//! assert!(report.all_passed(), "{}", liga_ref::verify::render_reports(&[report]));
//! ```
//!
//! The candidate returns its results named as the oracle's (`liga-ref list`): every
//! output and, when the case has cotangents, every gradient. An `Err` from the
//! candidate fails that case with the error's message; it does not stop the check.

#[cfg(feature = "conformance")]
pub mod strategies;

use crate::gradcheck::Tolerance;
use crate::profile::Profile;
use crate::registry::{self, Op, Role};
use crate::tensor::TensorMap;
use crate::verify::{compare_tensor, scaled, OpReport, TensorComparison};
use crate::{fixtures, Result};

pub use crate::verify::render_reports;

/// One golden case of an op, as typed values (the fixture file's case with its group).
#[derive(Clone, Debug, PartialEq)]
pub struct GoldenCase {
    /// The op's fixture id, e.g. `plane_sweep`.
    pub op: String,
    /// The case id (as in the fixture file and `verify`'s report).
    pub id: u32,
    /// The case function's name.
    pub name: String,
    /// One line on what the case is.
    pub comment: String,
    /// The edge cases it probes (defined in the fixture file's `notes`).
    pub flags: Vec<String>,
    /// Its test group's name.
    pub group: String,
    /// The profile its parameters follow.
    pub profile: Profile,
    /// The op's full parameters (what `liga-ref run --params` reads).
    pub params: serde_json::Value,
    /// The inputs, without the cotangents.
    pub inputs: TensorMap,
    /// The seed cotangents `d_<output>` (empty for forward-only ops).
    pub cotangents: TensorMap,
    /// The oracle's outputs.
    pub outputs: TensorMap,
    /// The oracle's gradients `d_<input>` for the cotangents.
    pub gradients: TensorMap,
    /// What outputs must meet: `|got − expected| <= atol + rtol · |expected|`.
    pub tolerance: Tolerance,
    /// The same for gradients.
    pub gradient_tolerance: Tolerance,
}

impl GoldenCase {
    /// Whether the case carries `flag`.
    pub fn has_flag(&self, flag: &str) -> bool {
        self.flags.iter().any(|f| f == flag)
    }

    /// The inputs and the cotangents in one map, as `Op::run` and `liga-ref run` take
    /// them.
    pub fn inputs_with_cotangents(&self) -> TensorMap {
        let mut all = self.inputs.clone();
        all.extend(self.cotangents.iter().map(|(k, v)| (k.clone(), v.clone())));
        all
    }
}

/// An op's golden cases, in fixture order, generated in memory by the case functions
/// (byte for byte the contents of `fixtures/<op>.json`). `op` is the CLI name or the id.
pub fn golden_cases(op: &str) -> Result<Vec<GoldenCase>> {
    let op = registry::by_name(op)?;
    let file = registry::fixture_of(op)?;
    let mut cases = Vec::with_capacity(file.number_of_cases);
    for (group, case) in file.cases() {
        let what = |part: &str| format!("{} case {} {part}", file.op, case.id);
        cases.push(GoldenCase {
            op: file.op.clone(),
            id: case.id,
            name: case.name.clone(),
            comment: case.comment.clone(),
            flags: case.flags.clone(),
            group: group.name.clone(),
            profile: group.profile,
            params: group.params.clone(),
            inputs: fixtures::tensors_from_json(&case.inputs, &what("inputs"))?,
            cotangents: fixtures::tensors_from_json(&case.cotangents, &what("cotangents"))?,
            outputs: fixtures::tensors_from_json(&case.outputs, &what("outputs"))?,
            gradients: fixtures::tensors_from_json(&case.gradients, &what("gradients"))?,
            tolerance: group.tolerance,
            gradient_tolerance: group.gradient_tolerance,
        });
    }
    Ok(cases)
}

/// Options of [`check_golden`], as `liga-ref verify`'s.
#[derive(Clone, Debug, PartialEq)]
pub struct CheckOptions {
    /// Compare outputs only.
    pub forward_only: bool,
    /// Multiplies every tolerance (e.g. about 1e4 for a float32 candidate).
    pub tolerance_scale: f64,
    /// Only cases carrying one of these flags; all cases if empty.
    pub flags: Vec<String>,
}

impl Default for CheckOptions {
    fn default() -> Self {
        CheckOptions {
            forward_only: false,
            tolerance_scale: 1.0,
            flags: Vec::new(),
        }
    }
}

/// Runs `candidate` on every golden case of `op` and judges its results as
/// `liga-ref verify` judges a candidate file: each expected tensor elementwise within
/// the case's tolerance (times `tolerance_scale`); a missing tensor, a wrong shape or
/// an `Err` from the candidate fails the case.
pub fn check_golden<F>(op: &str, options: &CheckOptions, mut candidate: F) -> Result<OpReport>
where
    F: FnMut(&GoldenCase) -> Result<TensorMap>,
{
    if !(options.tolerance_scale.is_finite() && options.tolerance_scale > 0.0) {
        return Err(crate::Error::param(
            "tolerance_scale",
            "must be finite and > 0",
        ));
    }
    let cases: Vec<GoldenCase> = golden_cases(op)?
        .into_iter()
        .filter(|c| options.flags.is_empty() || options.flags.iter().any(|f| c.has_flag(f)))
        .collect();
    let id = registry::by_name(op)?.id();
    let mut report = OpReport::new(id, Some("candidate closure".into()), cases.len());
    let mut worst_ratio = -1.0f64;
    for case in &cases {
        let mut reasons = Vec::new();
        match candidate(case) {
            Err(e) => reasons.push(format!("the candidate returned an error: {e}")),
            Ok(got) => {
                let mut parts = vec![("outputs", &case.outputs, case.tolerance)];
                if !options.forward_only {
                    parts.push(("gradients", &case.gradients, case.gradient_tolerance));
                }
                for (part, expected, tol) in parts {
                    let tol = scaled(tol, options.tolerance_scale);
                    for (name, e) in expected {
                        let cmp = match got.get(name) {
                            Some(g) => compare_tensor(name, e, g, tol),
                            None => TensorComparison::problem(
                                name,
                                format!("missing from the candidate's {part}"),
                            ),
                        };
                        report.record(&mut worst_ratio, case.id, &cmp, &mut reasons);
                    }
                }
            }
        }
        report.finish_case(case.id, &case.name, &case.flags, reasons);
    }
    Ok(report)
}

/// The oracle's primary results for `inputs` (outputs, and gradients when the
/// cotangents are given), with the op's default f64 tolerances, compared with the
/// candidate's. Returns `Ok(None)` when every primary result matches, else a report
/// of what did not (for a proptest `prop_assert!`). An input the oracle rejects is an
/// `Err`: a strategy must generate valid inputs.
pub fn check_against_oracle(
    op: &dyn Op,
    params: &serde_json::Value,
    inputs: &TensorMap,
    candidate_results: &TensorMap,
) -> Result<Option<String>> {
    let expected = crate::registry::run_checked_owned(op, params, inputs, "generated case")?;
    let (out_tol, grad_tol) = op.default_tolerance();
    let mut problems = Vec::new();
    for (name, e) in &expected {
        let role = op.tensors().iter().find(|d| d.name == name).map(|d| d.role);
        let tol = if role == Some(Role::Gradient) {
            grad_tol
        } else {
            out_tol
        };
        let cmp = match candidate_results.get(name) {
            Some(g) => compare_tensor(name, e, g, tol),
            None if role == Some(Role::Intermediate) => continue,
            None => TensorComparison::problem(name, "missing from the candidate".into()),
        };
        if !cmp.passed {
            problems.push(cmp.describe());
        }
    }
    Ok(if problems.is_empty() {
        None
    } else {
        Some(problems.join("; "))
    })
}
