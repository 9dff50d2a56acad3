//! A conformance harness for other implementations' own test suites.
//!
//! A downstream crate (an optimised, SIMD, GPU or `rayon` version of an op) checks
//! itself against the oracle from its own `cargo test`; `liga_ref.testing.check`
//! (Python) hands a Python function to the same code. `spec/conformance.md` states the
//! rules.
//!
//! * **The one driver**, [`check`] (cargo feature `conformance`): the golden cases,
//!   then seeded random cases drawn by the op's strategy ([`strategies`]), each judged
//!   against the oracle in f64 or by the op's float32 model ([`CheckOptions`]'s
//!   `precision`); the first failing random case is shrunk to a small one, reported
//!   with the seed that reproduces it ([`CheckReport::render`]).
//! * **Golden cases** alone: [`golden_cases`] yields an op's fixture cases as typed
//!   values ([`GoldenCase`]: parameters, inputs, cotangents, expected outputs and
//!   gradients, tolerances, float32 judgement, flags), built by the same generator as
//!   `fixtures/`; [`check_golden`] hands each to a candidate closure and judges the
//!   results into the same [`OpReport`] as `liga-ref verify` (render it with
//!   [`render_reports`]).
//! * **Judging** one case: [`judge`], the rule both use.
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
//! The driver, for any candidate closure (here the oracle rounded to float32, judged
//! by the float32 model):
//!
//! ```
//! use liga_ref::conformance::{check, CheckOptions, Precision};
//! use liga_ref::tensor::TensorMap;
//!
//! let op = liga_ref::registry::by_name("depth-loss").unwrap();
//! let mut candidate = |params: &serde_json::Value, inputs: &TensorMap| {
//!     let out = op.run(params, inputs, "candidate")?;
//!     Ok(out.into_iter().map(|(k, v)| (k, v.mapv(|x| x as f32 as f64))).collect())
//! };
//! let options = CheckOptions { precision: Precision::F32, random: 20, ..Default::default() };
//! let report = check("depth-loss", &mut candidate, &options).unwrap();
//! assert!(report.passed(), "{}", report.render());
//! ```
//!
//! The candidate returns its results named as the oracle's (`liga-ref list`): every
//! output and, when the case has cotangents, every gradient. An `Err` (or a panic)
//! from the candidate fails that case with the error's message; it does not stop the
//! check.

#[cfg(feature = "conformance")]
pub mod strategies;

use std::collections::BTreeMap;
use std::fmt::Write as _;

use crate::float32::{no_model_message, F32Judgement};
use crate::gradcheck::Tolerance;
use crate::profile::Profile;
use crate::registry::{self, Op, Role};
use crate::tensor::TensorMap;
use crate::verify::{compare_tensor, compare_tensor_f32, scaled, OpReport, TensorComparison};
use crate::{fixtures, Error, Result};

pub use crate::verify::{render_reports, Precision};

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
    /// The case's float32 judgement (its `f32_tolerance` and `f32_unstable`), `None`
    /// if the op has no float32 model.
    pub f32: Option<F32Judgement>,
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
        let f32 = case.f32_judgement(&what("float32 tolerance"))?;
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
            f32,
        });
    }
    Ok(cases)
}

/// How far random cases' extents reach (every drawn count, `1..=hi` by default, goes
/// up to `hi · scale`). The golden cases are not affected.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Sizes {
    /// Multiplies the upper bound of every extent a strategy draws; at least 1.
    pub scale: usize,
}

impl Default for Sizes {
    fn default() -> Self {
        Sizes { scale: 1 }
    }
}

impl Sizes {
    /// The extents `lo..=hi · scale`.
    pub fn extent(&self, lo: usize, hi: usize) -> std::ops::RangeInclusive<usize> {
        lo..=(hi * self.scale.max(1)).max(lo)
    }
}

/// Options of [`check`] and [`check_golden`], as `liga-ref verify`'s and `compare`'s.
#[derive(Clone, Debug, PartialEq)]
pub struct CheckOptions {
    /// How the candidate is judged: [`Precision::F64`] by the f64 tolerances (each
    /// golden group's, the op's default on random cases, times `tolerance_scale`);
    /// [`Precision::F32`] by the op's float32 error model, elementwise, unstable
    /// elements exempt and counted, exactly as `liga-ref verify --precision f32`
    /// (golden cases: the fixture's `f32_tolerance`/`f32_unstable`) and `liga-ref
    /// compare --precision f32` (random cases: the model run on the case).
    pub precision: Precision,
    /// Compare outputs only: the candidate gets no cotangents and need not return
    /// gradients.
    pub forward_only: bool,
    /// Multiplies every f64 tolerance; must be 1 with [`Precision::F32`].
    pub tolerance_scale: f64,
    /// Golden cases: only those carrying one of these flags; all if empty.
    pub flags: Vec<String>,
    /// Only this profile (golden groups and random cases); both if `None`.
    pub profile: Option<Profile>,
    /// Fixed parameters, a JSON object (partial: overlaid on the profile's defaults,
    /// `profile` or paper): random cases all use exactly these parameters (the
    /// strategy draws only the inputs for them), golden cases whose group parameters
    /// differ in one of the given fields are skipped. `None`: random parameters.
    pub params: Option<serde_json::Value>,
    /// Run the golden cases.
    pub golden: bool,
    /// How many random cases to run (0: none).
    pub random: u32,
    /// Random case `i` is generated from seed `seed + i` (proptest's ChaCha runner);
    /// a failure reports its case's seed, which `random: 1, seed: <it>` reproduces.
    pub seed: u64,
    /// How large random cases get.
    pub sizes: Sizes,
    /// At most this many shrinking steps on a failing random case.
    pub max_shrink_steps: u32,
}

impl Default for CheckOptions {
    fn default() -> Self {
        CheckOptions {
            precision: Precision::F64,
            forward_only: false,
            tolerance_scale: 1.0,
            flags: Vec::new(),
            profile: None,
            params: None,
            golden: true,
            random: 200,
            seed: 0,
            sizes: Sizes::default(),
            max_shrink_steps: 2000,
        }
    }
}

impl CheckOptions {
    fn validate(&self) -> Result<()> {
        if !(self.tolerance_scale.is_finite() && self.tolerance_scale > 0.0) {
            return Err(Error::param("tolerance_scale", "must be finite and > 0"));
        }
        if self.precision == Precision::F32 && self.tolerance_scale != 1.0 {
            return Err(Error::param(
                "tolerance_scale",
                "applies to the f64 tolerances only; precision f32 derives each element's tolerance",
            ));
        }
        if self.sizes.scale == 0 {
            return Err(Error::param("sizes.scale", "must be >= 1"));
        }
        if let Some(p) = &self.params {
            if !p.is_object() {
                return Err(Error::param("params", "must be a JSON object"));
            }
        }
        Ok(())
    }
}

/// How one case's results are judged.
#[derive(Clone, Copy, Debug)]
pub enum Judging<'a> {
    /// `|got − expected| <= atol + rtol · |expected|`, outputs and gradients each by
    /// their own tolerance.
    F64 {
        /// For outputs (and intermediates).
        outputs: Tolerance,
        /// For gradients.
        gradients: Tolerance,
    },
    /// `|got − expected| <= allowed[i]`, the float32 model's unstable elements exempt.
    F32(&'a F32Judgement),
}

/// The judgement of one case's results.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct CaseVerdict {
    /// One comparison per judged tensor (and per problem: missing, unexpected).
    pub comparisons: Vec<TensorComparison>,
    /// Elements exempt as float32-unstable.
    pub exempt: usize,
}

impl CaseVerdict {
    /// Whether every comparison passed.
    pub fn passed(&self) -> bool {
        self.comparisons.iter().all(|c| c.passed)
    }

    /// One line per failed comparison.
    pub fn reasons(&self) -> Vec<String> {
        self.comparisons
            .iter()
            .filter(|c| !c.passed)
            .map(|c| c.describe())
            .collect()
    }
}

/// Judges a candidate's results `got` against the oracle's `expected` for `op`: every
/// output and gradient of `expected` is required (gradients not with `forward_only`),
/// an intermediate ([`Role::Intermediate`]) is compared only if the candidate gives
/// it, as `liga-ref compare` does; a name in `got` that is none of the op's results
/// fails (a typo would otherwise hide a missing result). Wrong shapes fail, NaN where
/// a finite value is expected fails.
pub fn judge(
    op: &dyn Op,
    expected: &TensorMap,
    got: &TensorMap,
    judging: &Judging<'_>,
    forward_only: bool,
) -> CaseVerdict {
    let role_of = |name: &str| op.tensors().iter().find(|d| d.name == name).map(|d| d.role);
    let mut verdict = CaseVerdict::default();
    for (name, e) in expected {
        let role = role_of(name);
        let is_gradient = role == Some(Role::Gradient);
        if is_gradient && forward_only {
            continue;
        }
        let Some(g) = got.get(name) else {
            if role == Some(Role::Intermediate) {
                continue;
            }
            let what = if is_gradient { "gradient" } else { "output" };
            verdict.comparisons.push(TensorComparison::problem(
                name,
                format!("missing from the candidate's results (the op's {what} `{name}`)"),
            ));
            continue;
        };
        let cmp = match judging {
            Judging::F64 { outputs, gradients } => {
                compare_tensor(name, e, g, if is_gradient { *gradients } else { *outputs })
            }
            Judging::F32(j) => match j.tensors.get(name) {
                None => TensorComparison::problem(
                    name,
                    format!(
                        "the float32 model of `{}` gives no allowance for it",
                        op.id()
                    ),
                ),
                Some(t) => {
                    let (cmp, exempt) = compare_tensor_f32(name, e, g, &t.allowed, &t.unstable);
                    verdict.exempt += exempt;
                    cmp
                }
            },
        };
        verdict.comparisons.push(cmp);
    }
    let results: Vec<&str> = op
        .tensors()
        .iter()
        .filter(|d| d.role.is_result())
        .map(|d| d.name)
        .collect();
    for name in got.keys() {
        if !results.contains(&name.as_str()) {
            verdict.comparisons.push(TensorComparison::problem(
                name,
                format!(
                    "returned by the candidate, but `{}` has no result of that name (its results: {})",
                    op.id(),
                    results.join(", ")
                ),
            ));
        }
    }
    verdict
}

/// Calls the candidate, turning a panic into an error (a candidate that panics fails
/// its case; it does not stop the check).
fn call_candidate(
    candidate: &mut dyn FnMut(&serde_json::Value, &TensorMap) -> Result<TensorMap>,
    params: &serde_json::Value,
    inputs: &TensorMap,
) -> std::result::Result<TensorMap, String> {
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| candidate(params, inputs))) {
        Ok(Ok(got)) => Ok(got),
        Ok(Err(e)) => Err(format!("the candidate returned an error: {e}")),
        Err(panic) => {
            let msg = panic
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_else(|| "(no message)".into());
            Err(format!("the candidate panicked: {msg}"))
        }
    }
}

/// Whether `params` has every field of `fixed` (recursively, for objects) with an
/// equal value.
fn params_match(params: &serde_json::Value, fixed: &serde_json::Value) -> bool {
    match (params, fixed) {
        (serde_json::Value::Object(p), serde_json::Value::Object(f)) => f
            .iter()
            .all(|(k, fv)| p.get(k).is_some_and(|pv| params_match(pv, fv))),
        (p, f) => p == f,
    }
}

/// `base` with the fields of `over` written over it (objects merged recursively).
pub fn overlay_params(base: &serde_json::Value, over: &serde_json::Value) -> serde_json::Value {
    match (base, over) {
        (serde_json::Value::Object(b), serde_json::Value::Object(o)) => {
            let mut merged = b.clone();
            for (k, ov) in o {
                let v = match b.get(k) {
                    Some(bv) => overlay_params(bv, ov),
                    None => ov.clone(),
                };
                merged.insert(k.clone(), v);
            }
            serde_json::Value::Object(merged)
        }
        (_, o) => o.clone(),
    }
}

/// Runs `candidate` on every golden case of `op` and judges its results as
/// `liga-ref verify` judges a candidate file (with [`judge`]'s rule for
/// intermediates and unknown names): in f64 each expected tensor elementwise within
/// the case's group tolerance (times `tolerance_scale`), in f32 within the case's
/// float32 allowances (`f32_tolerance`), its `f32_unstable` elements exempt and
/// counted; a missing tensor, a wrong shape, NaN, an `Err` or a panic from the
/// candidate fails the case. `options.flags`, `profile` and `params` select cases;
/// `random` and `seed` are not used here.
pub fn check_golden<F>(op: &str, options: &CheckOptions, mut candidate: F) -> Result<OpReport>
where
    F: FnMut(&GoldenCase) -> Result<TensorMap>,
{
    options.validate()?;
    let the_op = registry::by_name(op)?;
    let cases: Vec<GoldenCase> = golden_cases(op)?
        .into_iter()
        .filter(|c| options.flags.is_empty() || options.flags.iter().any(|f| c.has_flag(f)))
        .filter(|c| options.profile.is_none_or(|p| p == c.profile))
        .filter(|c| {
            options
                .params
                .as_ref()
                .is_none_or(|f| params_match(&c.params, f))
        })
        .collect();
    let mut report = OpReport::new(the_op.id(), Some("candidate closure".into()), cases.len());
    let mut worst_ratio = -1.0f64;
    for case in &cases {
        let mut reasons = Vec::new();
        let got = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| candidate(case)));
        let got = match got {
            Ok(Ok(got)) => Ok(got),
            Ok(Err(e)) => Err(format!("the candidate returned an error: {e}")),
            Err(_) => Err("the candidate panicked".to_string()),
        };
        match got {
            Err(reason) => reasons.push(reason),
            Ok(got) => {
                let mut expected = case.outputs.clone();
                expected.extend(case.gradients.iter().map(|(k, v)| (k.clone(), v.clone())));
                let judging = match options.precision {
                    Precision::F64 => Judging::F64 {
                        outputs: scaled(case.tolerance, options.tolerance_scale),
                        gradients: scaled(case.gradient_tolerance, options.tolerance_scale),
                    },
                    Precision::F32 => match &case.f32 {
                        Some(j) => Judging::F32(j),
                        None => {
                            reasons.push(no_model_message(&case.op));
                            report.finish_case(case.id, &case.name, &case.flags, reasons);
                            continue;
                        }
                    },
                };
                let verdict = judge(the_op, &expected, &got, &judging, options.forward_only);
                for cmp in &verdict.comparisons {
                    report.record(&mut worst_ratio, case.id, cmp, &mut reasons);
                }
                if verdict.exempt > 0 {
                    report.exempt_elements += verdict.exempt;
                    report.exempt_cases += 1;
                }
            }
        }
        report.finish_case(case.id, &case.name, &case.flags, reasons);
    }
    Ok(report)
}

/// The parameters fixed by `options` (overlaid on the defaults of `options.profile`,
/// paper if none), if any.
fn fixed_params(op: &dyn Op, options: &CheckOptions) -> Option<serde_json::Value> {
    options.params.as_ref().map(|over| {
        let base = op.default_params(options.profile.unwrap_or(Profile::Paper));
        overlay_params(&base, over)
    })
}

/// The smallest failing random case [`check`] found.
#[derive(Clone, Debug)]
pub struct RandomFailure {
    /// The case's seed: `CheckOptions { random: 1, seed, .. }` (same `profile`,
    /// `params`, `sizes`) generates it again and shrinks it to this case.
    pub seed: u64,
    /// Which random case (0-based) failed first.
    pub case_index: u32,
    /// The profile of the case's parameters.
    pub profile: Profile,
    /// The case's parameters.
    pub params: serde_json::Value,
    /// Its inputs, cotangents included (as the candidate got them, minus the
    /// cotangents with `forward_only`).
    pub inputs: TensorMap,
    /// What failed on the shrunk case, one line per problem.
    pub reasons: Vec<String>,
    /// What failed on the case as first generated, before shrinking.
    pub original_reasons: Vec<String>,
    /// The first generated case's input shapes.
    pub original_shapes: BTreeMap<String, Vec<usize>>,
    /// Shrinking steps taken (accepted or not).
    pub shrink_steps: u32,
}

impl RandomFailure {
    /// The shrunk case's input shapes, by name.
    pub fn shapes(&self) -> BTreeMap<String, Vec<usize>> {
        shapes_of(&self.inputs)
    }

    /// The number of input elements of the shrunk case (cotangents included).
    pub fn size(&self) -> usize {
        self.inputs.values().map(|t| t.len()).sum()
    }
}

fn shapes_of(inputs: &TensorMap) -> BTreeMap<String, Vec<usize>> {
    inputs
        .iter()
        .map(|(k, v)| (k.clone(), v.shape().to_vec()))
        .collect()
}

/// What [`check`] found.
#[derive(Clone, Debug)]
pub struct CheckReport {
    /// The op id.
    pub op: String,
    /// How the candidate was judged.
    pub precision: Precision,
    /// The golden cases' report (`None` if `golden` was off).
    pub golden: Option<OpReport>,
    /// Random cases run (up to and including the first failure).
    pub random_cases: u32,
    /// Random cases asked for.
    pub random_requested: u32,
    /// Elements exempt as float32-unstable over the passing random cases.
    pub random_exempt: usize,
    /// The smallest failing random case, if one failed.
    pub failure: Option<RandomFailure>,
}

impl CheckReport {
    /// Whether every golden and random case passed.
    pub fn passed(&self) -> bool {
        self.golden.as_ref().is_none_or(|g| g.all_passed()) && self.failure.is_none()
    }

    /// The report for people: the golden table (as `liga-ref verify` prints it), then
    /// the random cases' verdict and, on a failure, the smallest failing case in full:
    /// its seed, parameters, input shapes and values, and what failed.
    pub fn render(&self) -> String {
        let mut out = String::new();
        let precision = match self.precision {
            Precision::F64 => "f64",
            Precision::F32 => "f32",
        };
        let _ = writeln!(
            out,
            "liga-ref conformance check of `{}` (precision {precision})",
            self.op
        );
        if let Some(g) = &self.golden {
            let _ = writeln!(out, "golden cases:");
            out.push_str(&render_reports(std::slice::from_ref(g)));
        }
        match &self.failure {
            None => {
                let _ = write!(
                    out,
                    "random cases: {} of {} passed",
                    self.random_cases, self.random_requested
                );
                if self.random_exempt > 0 {
                    let _ = write!(
                        out,
                        " ({} element(s) exempt as float32-unstable)",
                        self.random_exempt
                    );
                }
                out.push('\n');
            }
            Some(f) => {
                let _ = writeln!(
                    out,
                    "random cases: FAIL at case {} of {} (seed {}); shrunk in {} step(s) to:",
                    f.case_index + 1,
                    self.random_requested,
                    f.seed,
                    f.shrink_steps
                );
                let _ = writeln!(
                    out,
                    "FAIL {} random case seed {} (profile {}; reproduce with random=1, seed={})",
                    self.op,
                    f.seed,
                    f.profile.name(),
                    f.seed
                );
                for reason in &f.reasons {
                    let _ = writeln!(out, "    {reason}");
                }
                let _ = writeln!(out, "  params: {}", f.params);
                let _ = writeln!(out, "  inputs:");
                for (name, t) in &f.inputs {
                    let _ = writeln!(out, "    {name} {:?} = {}", t.shape(), show_values(t));
                }
                let _ = writeln!(
                    out,
                    "  as first generated (input shapes {}): {}",
                    render_shapes(&f.original_shapes),
                    f.original_reasons.join("; ")
                );
            }
        }
        let _ = writeln!(
            out,
            "{}",
            if self.passed() {
                "conformance: PASS"
            } else {
                "conformance: FAIL"
            }
        );
        out
    }
}

fn render_shapes(shapes: &BTreeMap<String, Vec<usize>>) -> String {
    shapes
        .iter()
        .map(|(k, s)| format!("{k} {s:?}"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// A tensor's values in full (round-trip decimal) up to 64 elements, else the first 16.
fn show_values(t: &ndarray::ArrayD<f64>) -> String {
    let shown: Vec<String> = t.iter().take(64).map(|v| format!("{v:?}")).collect();
    if t.len() <= 64 {
        format!("[{}]", shown.join(", "))
    } else {
        format!("[{}, … ({} elements)]", shown[..16].join(", "), t.len())
    }
}

/// The candidate type of [`check`]: parameters and inputs (cotangents included unless
/// `forward_only`) in, every output and gradient out, named as `liga-ref list` names
/// them. Float32 results are given as their exact f64 values.
pub type Candidate<'a> = dyn FnMut(&serde_json::Value, &TensorMap) -> Result<TensorMap> + 'a;

/// The one driver behind `liga_ref.testing.check` (Python) and a Rust crate's own
/// test: runs `candidate` on the golden cases of `op` ([`check_golden`], if
/// `options.golden`) and on `options.random` random cases drawn by the op's strategy
/// ([`strategies::cases`]), each judged against the oracle by `options.precision`
/// ([`judge`]; f32: the op's float32 model run on the case, as `liga-ref compare
/// --precision f32`). The first failing random case is shrunk (the strategy draws the
/// profile, then the parameters, then the shapes, then the values, and proptest's
/// shrinking simplifies them in that nesting) to the smallest case that still fails,
/// which the report carries with its seed. A candidate that errors, panics, returns
/// wrong names or shapes or NaN fails the case it did that on.
///
/// `Err` only for bad options (unknown op, bad parameters) or a harness defect (the
/// oracle rejecting a generated case), never for a bad candidate.
#[cfg(feature = "conformance")]
pub fn check(
    op: &str,
    candidate: &mut Candidate<'_>,
    options: &CheckOptions,
) -> Result<CheckReport> {
    use proptest::strategy::{Strategy, ValueTree};
    options.validate()?;
    let the_op = registry::by_name(op)?;
    let golden = if options.golden {
        Some(check_golden(op, options, |case| {
            let inputs = if options.forward_only {
                case.inputs.clone()
            } else {
                case.inputs_with_cotangents()
            };
            candidate(&case.params, &inputs)
        })?)
    } else {
        None
    };
    let mut report = CheckReport {
        op: the_op.id().to_string(),
        precision: options.precision,
        golden,
        random_cases: 0,
        random_requested: options.random,
        random_exempt: 0,
        failure: None,
    };
    if options.random == 0 {
        return Ok(report);
    }
    let fixed = fixed_params(the_op, options);
    let strategy = strategies::cases(op, options.profile, fixed.as_ref(), options.sizes)?;
    for i in 0..options.random {
        let seed = options.seed.wrapping_add(u64::from(i));
        let mut runner = strategies::runner(seed);
        let mut tree = strategy.new_tree(&mut runner).map_err(|e| {
            Error::param(
                "strategy",
                format!("{}: no valid random case for seed {seed}: {e}", the_op.id()),
            )
        })?;
        report.random_cases += 1;
        let first = tree.current();
        let verdict = match run_random_case(the_op, &first, candidate, options) {
            Err(e) => {
                return Err(Error::param(
                    "strategy",
                    format!(
                        "the oracle rejected random case seed {seed} of `{}` (a harness defect, please report): {e}",
                        the_op.id()
                    ),
                ))
            }
            Ok(v) => v,
        };
        let reasons = match verdict {
            Ok(exempt) => {
                report.random_exempt += exempt;
                continue;
            }
            Err(reasons) => reasons,
        };
        // Shrink: proptest's loop (simplify while it still fails, complicate when a
        // simplification passes), on the same value tree.
        let mut best = (first.clone(), reasons.clone());
        let mut steps = 0u32;
        if tree.simplify() {
            while steps < options.max_shrink_steps {
                steps += 1;
                let case = tree.current();
                // A case the oracle rejects does not count as failing.
                let failing = match run_random_case(the_op, &case, candidate, options) {
                    Ok(Err(reasons)) => Some(reasons),
                    _ => None,
                };
                // A failing case is accepted only if it is no larger than the best so
                // far: proptest regenerates inner draws when an outer one simplifies,
                // which can make shapes grow.
                let more = match failing {
                    Some(reasons) if case_size(&case) <= case_size(&best.0) => {
                        best = (case, reasons);
                        tree.simplify()
                    }
                    _ => tree.complicate(),
                };
                if !more {
                    break;
                }
            }
        }
        let (case, shrunk_reasons) = best;
        let mut inputs = case.inputs.clone();
        if options.forward_only {
            strip_cotangents(the_op, &mut inputs);
        }
        report.failure = Some(RandomFailure {
            seed,
            case_index: i,
            profile: case.profile,
            params: case.params.clone(),
            inputs,
            reasons: shrunk_reasons,
            original_reasons: reasons,
            original_shapes: shapes_of(&first.inputs),
            shrink_steps: steps,
        });
        break;
    }
    Ok(report)
}

/// The number of input elements of a random case (cotangents included).
#[cfg(feature = "conformance")]
fn case_size(case: &strategies::RandomCase) -> usize {
    case.inputs.values().map(|t| t.len()).sum()
}

/// Removes the cotangents (role [`Role::Cotangent`]) from `inputs`.
fn strip_cotangents(op: &dyn Op, inputs: &mut TensorMap) {
    for d in op.tensors() {
        if d.role == Role::Cotangent {
            inputs.remove(d.name);
        }
    }
}

/// One random case: the oracle's results (`Err` if the oracle rejects the case), the
/// candidate's, and the judgement: `Ok(exempt elements)` on a pass, else the reasons.
#[cfg(feature = "conformance")]
fn run_random_case(
    op: &dyn Op,
    case: &strategies::RandomCase,
    candidate: &mut Candidate<'_>,
    options: &CheckOptions,
) -> Result<std::result::Result<usize, Vec<String>>> {
    let mut inputs = case.inputs.clone();
    if options.forward_only {
        strip_cotangents(op, &mut inputs);
    }
    let expected = op.run(&case.params, &inputs, "random case")?;
    let model;
    let judging = match options.precision {
        Precision::F64 => {
            let (o, g) = op.default_tolerance();
            Judging::F64 {
                outputs: scaled(o, options.tolerance_scale),
                gradients: scaled(g, options.tolerance_scale),
            }
        }
        Precision::F32 => {
            model = op
                .f32_model(&case.params, &inputs, &expected)?
                .ok_or_else(|| Error::param("precision", no_model_message(op.id())))?;
            model.check_covers(op.id(), &expected)?;
            Judging::F32(&model)
        }
    };
    let got = match call_candidate(candidate, &case.params, &inputs) {
        Ok(got) => got,
        Err(reason) => return Ok(Err(vec![reason])),
    };
    let verdict = judge(op, &expected, &got, &judging, options.forward_only);
    Ok(if verdict.passed() {
        Ok(verdict.exempt)
    } else {
        Err(verdict.reasons())
    })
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
