//! Judging another implementation's results: `liga-ref verify` (against the golden
//! fixtures) and `liga-ref compare` (against the oracle on arbitrary `.npz` inputs).
//!
//! A candidate directory holds one file per fixture file, with the same name
//! (`<op>.json`), in schema `liga-ref-candidate` version 1 (`spec/fixtures.md`,
//! "Candidates"):
//!
//! ```json
//! {"schema": "liga-ref-candidate", "schema_version": 1, "op": "plane_sweep",
//!  "implementation": "free text",
//!  "results": [{"id": 1, "outputs": {"volume": {"shape": [...], "data": [...]}},
//!               "gradients": {"d_feat_left": {...}, "d_feat_right": {...}}}]}
//! ```
//!
//! Every expected tensor is compared elementwise with the case's group tolerance:
//! `|got − expected| <= atol + rtol · |expected|`; a non-finite expected value must be
//! matched exactly (NaN by NaN). The elements a case lists in `f64_unstable` (decisions a
//! correct f64 implementation can take the other way, `spec/fixtures.md`,
//! "Reproducibility") are exempt and counted; `compare` derives them from its inputs with
//! the op's [`crate::registry::Op::f64_model`]. A missing file, case or tensor, a shape mismatch, or
//! an unknown case id fails.
//!
//! With [`Precision::F32`] each element is instead judged by the case's own float32
//! allowance (`f32_tolerance`, written by the op's float32 error model,
//! [`crate::float32`]): `|got − expected| <= allowed[i]`, and the elements listed in
//! `f32_unstable` are exempt (and counted in the report). An op without a model, or a
//! fixture file of schema version 1, fails loudly rather than passing.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::fs;
use std::path::Path;

use ndarray::ArrayD;
use serde::{Deserialize, Serialize};

use crate::fixtures::{
    read_fixture_file, read_json_with_schema, sha256_hex, tensors_from_json, FixtureFile, Manifest,
    TensorsJson, CANDIDATE_SCHEMA, MANIFEST_FILE, MANIFEST_SCHEMA,
};
use crate::float32::{no_model_message, Allowance, F32Judgement};
use crate::gradcheck::{unravel, Tolerance};
use crate::{Error, Result};

/// One case's results in a candidate file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CandidateResult {
    /// The fixture case id.
    pub id: u32,
    /// Every output of the case.
    pub outputs: TensorsJson,
    /// Every gradient of the case (may be omitted with `--forward-only`).
    #[serde(default)]
    pub gradients: TensorsJson,
}

/// A candidate file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CandidateFile {
    /// Always `liga-ref-candidate`.
    pub schema: String,
    /// Always 1.
    pub schema_version: u32,
    /// The fixture file's `op`.
    pub op: String,
    /// Free text naming the implementation.
    pub implementation: String,
    /// One entry per case.
    pub results: Vec<CandidateResult>,
}

/// Where the largest error relative to its tolerance was found.
#[derive(Clone, Debug, PartialEq)]
pub struct WorstElement {
    /// Row-major multi-index.
    pub index: Vec<usize>,
    /// The oracle's value.
    pub expected: f64,
    /// The candidate's value.
    pub got: f64,
    /// What the tolerance allowed there.
    pub allowed: f64,
}

/// The comparison of one tensor.
#[derive(Clone, Debug, PartialEq)]
pub struct TensorComparison {
    /// The tensor's name.
    pub name: String,
    /// Whether every element passed.
    pub passed: bool,
    /// Elements outside tolerance.
    pub failed_elements: usize,
    /// Largest `|got − expected|` (over finite expected values).
    pub max_abs: f64,
    /// Largest `|got − expected| / |expected|` over expected values ≠ 0.
    pub max_rel: f64,
    /// The element with the largest `|got − expected| / allowed`.
    pub worst: Option<WorstElement>,
    /// Set when the tensor could not be compared at all (missing, wrong shape).
    pub problem: Option<String>,
}

impl TensorComparison {
    /// A comparison that could not be made (missing tensor, wrong shape).
    pub fn problem(name: &str, problem: String) -> Self {
        TensorComparison {
            name: name.to_string(),
            passed: false,
            failed_elements: 0,
            max_abs: f64::NAN,
            max_rel: f64::NAN,
            worst: None,
            problem: Some(problem),
        }
    }

    /// One line for reports.
    pub fn describe(&self) -> String {
        if let Some(p) = &self.problem {
            return format!("{}: {p}", self.name);
        }
        match &self.worst {
            Some(w) => format!(
                "{}{:?}: expected {:e}, got {:e}, |err| {:e} (allowed {:e}); {} element(s) out of tolerance",
                self.name,
                w.index,
                w.expected,
                w.got,
                (w.got - w.expected).abs(),
                w.allowed,
                self.failed_elements
            ),
            None => format!("{}: empty", self.name),
        }
    }
}

fn same_non_finite(expected: f64, got: f64) -> bool {
    (expected.is_nan() && got.is_nan()) || expected == got
}

/// Compares `got` with `expected` elementwise.
pub fn compare_tensor<S: ndarray::Data<Elem = f64>>(
    name: &str,
    expected: &ArrayD<f64>,
    got: &ndarray::ArrayBase<S, ndarray::IxDyn>,
    tol: Tolerance,
) -> TensorComparison {
    compare_tensor_by(name, expected, got, |_, e| (tol.allowed(e), false))
}

/// Compares `got` with `expected` elementwise under the f64 tolerance `tol`, skipping the
/// `unstable` positions (`f64_unstable`); returns the comparison and the number of exempt
/// elements.
pub fn compare_tensor_exempt<S: ndarray::Data<Elem = f64>>(
    name: &str,
    expected: &ArrayD<f64>,
    got: &ndarray::ArrayBase<S, ndarray::IxDyn>,
    tol: Tolerance,
    unstable: &std::collections::BTreeSet<usize>,
) -> (TensorComparison, usize) {
    let cmp = compare_tensor_by(name, expected, got, |flat, e| {
        (tol.allowed(e), unstable.contains(&flat))
    });
    let exempt = if cmp.problem.is_none() {
        unstable.len()
    } else {
        0
    };
    (cmp, exempt)
}

/// Compares `got` with `expected` elementwise under a float32 allowance, skipping the
/// `unstable` positions; returns the comparison and the number of exempt elements.
pub fn compare_tensor_f32(
    name: &str,
    expected: &ArrayD<f64>,
    got: &ArrayD<f64>,
    allowed: &Allowance,
    unstable: &std::collections::BTreeSet<usize>,
) -> (TensorComparison, usize) {
    if let Allowance::PerElement(a) = allowed {
        if a.shape() != expected.shape() {
            let cmp = TensorComparison::problem(
                name,
                format!(
                    "the float32 allowance has shape {:?}, the tensor {:?}",
                    a.shape(),
                    expected.shape()
                ),
            );
            return (cmp, 0);
        }
    }
    let allowed = match allowed {
        Allowance::PerElement(a) => Allowance::PerElement(a.as_standard_layout().into_owned()),
        other => other.clone(),
    };
    let cmp = compare_tensor_by(name, expected, got, |flat, _| {
        (allowed.at(flat), unstable.contains(&flat))
    });
    let exempt = if cmp.problem.is_none() {
        unstable.len()
    } else {
        0
    };
    (cmp, exempt)
}

/// The comparison loop: `rule(flat, expected)` gives the allowance at a row-major
/// position and whether the position is exempt.
fn compare_tensor_by<S: ndarray::Data<Elem = f64>>(
    name: &str,
    expected: &ArrayD<f64>,
    got: &ndarray::ArrayBase<S, ndarray::IxDyn>,
    rule: impl Fn(usize, f64) -> (f64, bool),
) -> TensorComparison {
    if expected.shape() != got.shape() {
        return TensorComparison::problem(
            name,
            format!(
                "shape {:?} where {:?} was expected",
                got.shape(),
                expected.shape()
            ),
        );
    }
    let mut cmp = TensorComparison {
        name: name.to_string(),
        passed: true,
        failed_elements: 0,
        max_abs: 0.0,
        max_rel: 0.0,
        worst: None,
        problem: None,
    };
    let mut worst_ratio = -1.0f64;
    for (flat, (&e, &g)) in expected.iter().zip(got.iter()).enumerate() {
        let (allowed, exempt) = rule(flat, e);
        if exempt {
            continue;
        }
        let (ok, err, allowed) = if e.is_finite() {
            let err = (g - e).abs();
            (err <= allowed, err, allowed)
        } else {
            let ok = same_non_finite(e, g);
            (ok, if ok { 0.0 } else { f64::INFINITY }, 0.0)
        };
        if e.is_finite() {
            if err.is_nan() || err > cmp.max_abs {
                cmp.max_abs = if err.is_nan() { f64::INFINITY } else { err };
            }
            if e != 0.0 {
                let rel = if err.is_nan() {
                    f64::INFINITY
                } else {
                    err / e.abs()
                };
                cmp.max_rel = cmp.max_rel.max(rel);
            }
        }
        if !ok {
            cmp.passed = false;
            cmp.failed_elements += 1;
        }
        let ratio = if ok {
            if allowed > 0.0 {
                err / allowed
            } else {
                0.0
            }
        } else if allowed > 0.0 && err.is_finite() {
            err / allowed
        } else {
            f64::INFINITY
        };
        if ratio > worst_ratio {
            worst_ratio = ratio;
            cmp.worst = Some(WorstElement {
                index: unravel(flat, expected.shape()),
                expected: e,
                got: g,
                allowed,
            });
        }
    }
    cmp
}

/// One failed case in a report.
#[derive(Clone, Debug, PartialEq)]
pub struct CaseFailure {
    /// The case id (0 for a file-level problem).
    pub id: u32,
    /// The case function's name.
    pub name: String,
    /// Its flags.
    pub flags: Vec<String>,
    /// What failed.
    pub reasons: Vec<String>,
}

/// The verdict on one op.
#[derive(Clone, Debug, PartialEq)]
pub struct OpReport {
    /// The op id.
    pub op: String,
    /// The candidate's `implementation` field, if its file was read.
    pub implementation: Option<String>,
    /// Cases in the fixture file.
    pub cases: usize,
    /// Cases whose every tensor passed.
    pub passed: usize,
    /// Largest absolute error over every compared element.
    pub max_abs: f64,
    /// Largest relative error over every compared element.
    pub max_rel: f64,
    /// `case <id> <tensor>[index]` of the element furthest out of (or nearest to) tolerance.
    pub worst: Option<String>,
    /// Every failed case.
    pub failures: Vec<CaseFailure>,
    /// `--precision f32`: elements exempt as float32-unstable (`f32_unstable`).
    pub exempt_elements: usize,
    /// `--precision f32`: cases with at least one exempt element.
    pub exempt_cases: usize,
    /// `--precision f64`: elements exempt as f64-unstable (`f64_unstable`).
    pub f64_exempt_elements: usize,
    /// `--precision f64`: cases with at least one such element.
    pub f64_exempt_cases: usize,
}

impl OpReport {
    /// An empty report on `op` (its id) with `cases` cases to come.
    pub fn new(op: &str, implementation: Option<String>, cases: usize) -> Self {
        OpReport {
            op: op.to_string(),
            implementation,
            cases,
            passed: 0,
            max_abs: 0.0,
            max_rel: 0.0,
            worst: None,
            failures: Vec::new(),
            exempt_elements: 0,
            exempt_cases: 0,
            f64_exempt_elements: 0,
            f64_exempt_cases: 0,
        }
    }

    /// Whether every case passed.
    pub fn all_passed(&self) -> bool {
        self.passed == self.cases && self.failures.is_empty()
    }

    /// Folds one tensor comparison of case `case_id` into the totals (largest errors,
    /// the worst element, tracked through `worst_ratio`), and adds its description to
    /// `reasons` if it failed. `verify` and [`crate::conformance`] both judge this way.
    pub fn record(
        &mut self,
        worst_ratio: &mut f64,
        case_id: u32,
        cmp: &TensorComparison,
        reasons: &mut Vec<String>,
    ) {
        if cmp.problem.is_none() {
            self.max_abs = self.max_abs.max(cmp.max_abs);
            self.max_rel = self.max_rel.max(cmp.max_rel);
            if let Some(w) = &cmp.worst {
                let err = (w.got - w.expected).abs();
                let ratio = if w.allowed > 0.0 && err.is_finite() {
                    err / w.allowed
                } else if err == 0.0 {
                    0.0
                } else {
                    f64::INFINITY
                };
                if ratio > *worst_ratio {
                    *worst_ratio = ratio;
                    self.worst = Some(format!("case {} {}{:?}", case_id, cmp.name, w.index));
                }
            }
        }
        if !cmp.passed {
            reasons.push(cmp.describe());
        }
    }

    /// Closes case `case_id`: a pass if `reasons` is empty, else a failure.
    pub fn finish_case(
        &mut self,
        case_id: u32,
        name: &str,
        flags: &[String],
        reasons: Vec<String>,
    ) {
        if reasons.is_empty() {
            self.passed += 1;
        } else {
            self.failures.push(CaseFailure {
                id: case_id,
                name: name.to_string(),
                flags: flags.to_vec(),
                reasons,
            });
        }
    }
}

/// The precision a candidate computes in, which decides how it is judged.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Precision {
    /// Each group's f64 tolerance (times `tolerance_scale`).
    #[default]
    F64,
    /// Each case's float32 allowances from the op's error model; unstable elements
    /// exempt.
    F32,
}

/// Options of `liga-ref verify`.
#[derive(Clone, Debug, PartialEq)]
pub struct VerifyOptions {
    /// Only these ops (ids or CLI names); all if empty.
    pub ops: Vec<String>,
    /// Do not require or compare gradients.
    pub forward_only: bool,
    /// Multiplies every group's atol and rtol (f64 precision only).
    pub tolerance_scale: f64,
    /// How the candidate is judged.
    pub precision: Precision,
}

impl Default for VerifyOptions {
    fn default() -> Self {
        VerifyOptions {
            ops: Vec::new(),
            forward_only: false,
            tolerance_scale: 1.0,
            precision: Precision::F64,
        }
    }
}

/// Reads `MANIFEST.json` in `dir` and every file it lists, checking each file's SHA-256.
pub fn read_suite(dir: &Path) -> Result<Vec<FixtureFile>> {
    let manifest_path = dir.join(MANIFEST_FILE);
    let manifest: Manifest = read_json_with_schema(&manifest_path, MANIFEST_SCHEMA)?;
    let mut files = Vec::new();
    for entry in &manifest.files {
        let path = dir.join(&entry.file);
        let bytes = fs::read(&path).map_err(|e| Error::io(&path, e))?;
        let digest = sha256_hex(&bytes);
        if digest != entry.sha256 {
            return Err(Error::format(
                &path,
                format!(
                    "SHA-256 is {digest} but {} lists {}: the file was changed or corrupted",
                    manifest_path.display(),
                    entry.sha256
                ),
            ));
        }
        files.push(read_fixture_file(&path)?);
    }
    Ok(files)
}

pub(crate) fn scaled(t: Tolerance, s: f64) -> Tolerance {
    Tolerance::new(t.atol * s, t.rtol * s)
}

/// Judges the candidate directory against the fixture directory.
pub fn verify(fixtures: &Path, candidate: &Path, options: &VerifyOptions) -> Result<Vec<OpReport>> {
    if !(options.tolerance_scale.is_finite() && options.tolerance_scale > 0.0) {
        return Err(Error::param("tolerance-scale", "must be finite and > 0"));
    }
    if options.precision == Precision::F32 && options.tolerance_scale != 1.0 {
        return Err(Error::param(
            "tolerance-scale",
            "applies to the f64 tolerances only; --precision f32 derives each case's tolerance",
        ));
    }
    if !candidate.is_dir() {
        return Err(Error::io(
            candidate,
            std::io::Error::new(
                std::io::ErrorKind::NotFound,
                "candidate directory not found",
            ),
        ));
    }
    let suite = read_suite(fixtures)?;
    let selected: Vec<&FixtureFile> = if options.ops.is_empty() {
        suite.iter().collect()
    } else {
        let mut chosen = Vec::new();
        for name in &options.ops {
            let id = crate::registry::by_name(name)?.id();
            let file = suite
                .iter()
                .find(|f| f.op == id)
                .ok_or_else(|| Error::format(fixtures, format!("no fixture file for op `{id}`")))?;
            chosen.push(file);
        }
        chosen
    };
    selected
        .into_iter()
        .map(|f| verify_op(f, candidate, options))
        .collect()
}

fn verify_op(
    fixture: &FixtureFile,
    candidate_dir: &Path,
    options: &VerifyOptions,
) -> Result<OpReport> {
    let mut report = OpReport::new(&fixture.op, None, fixture.number_of_cases);
    let path = candidate_dir.join(fixture.file_name());
    if !path.exists() {
        report.failures.push(CaseFailure {
            id: 0,
            name: String::new(),
            flags: Vec::new(),
            reasons: vec![format!("candidate file {} is missing", path.display())],
        });
        return Ok(report);
    }
    let cand: CandidateFile = read_json_with_schema(&path, CANDIDATE_SCHEMA)?;
    if cand.op != fixture.op {
        return Err(Error::format(
            &path,
            format!(
                "`op` is `{}` but this file must hold `{}`",
                cand.op, fixture.op
            ),
        ));
    }
    report.implementation = Some(cand.implementation.clone());
    if options.precision == Precision::F32 {
        let problem = if fixture.schema_version < 2 {
            Some(format!(
                "fixture file {} is schema version {}, which has no float32 tolerances: \
                 regenerate the fixtures with this liga-ref (`liga-ref generate`)",
                fixture.file_name(),
                fixture.schema_version
            ))
        } else if fixture.cases().any(|(_, c)| c.f32_tolerance.is_none()) {
            Some(no_model_message(&fixture.op))
        } else {
            None
        };
        if let Some(reason) = problem {
            report.failures.push(CaseFailure {
                id: 0,
                name: String::new(),
                flags: Vec::new(),
                reasons: vec![reason],
            });
            return Ok(report);
        }
    }
    let mut by_id: BTreeMap<u32, &CandidateResult> = BTreeMap::new();
    for r in &cand.results {
        if by_id.insert(r.id, r).is_some() {
            return Err(Error::format(
                &path,
                format!("case id {} appears more than once in `results`", r.id),
            ));
        }
    }
    let mut worst_ratio = -1.0f64;
    for (group, case) in fixture.cases() {
        let mut reasons = Vec::new();
        let what = format!("{} case {}", fixture.file_name(), case.id);
        let f32_judgement = match options.precision {
            Precision::F32 => case.f32_judgement(&what)?,
            _ => None,
        };
        let f64_exempt = if options.precision == Precision::F64 {
            case.f64_unstable_positions(&what)?
        } else {
            BTreeMap::new()
        };
        let no_exemption = std::collections::BTreeSet::new();
        let mut case_exempt = 0usize;
        let mut case_f64_exempt = 0usize;
        match by_id.remove(&case.id) {
            None => reasons.push("no result for this case".to_string()),
            Some(result) => {
                let parts: Vec<(&str, &TensorsJson, &TensorsJson, Tolerance)> = {
                    let mut p = vec![("outputs", &case.outputs, &result.outputs, group.tolerance)];
                    if !options.forward_only {
                        p.push((
                            "gradients",
                            &case.gradients,
                            &result.gradients,
                            group.gradient_tolerance,
                        ));
                    }
                    p
                };
                for (part, expected_map, got_map, tol) in parts {
                    let tol = scaled(tol, options.tolerance_scale);
                    let expected =
                        tensors_from_json(expected_map, &format!("case {} {part}", case.id))?;
                    for (name, e) in &expected {
                        let cmp = match got_map.get(name) {
                            None => {
                                TensorComparison::problem(name, format!("missing from `{part}`"))
                            }
                            Some(t) => match t.to_array(&format!(
                                "{} case {} {part}.{name}",
                                path.display(),
                                case.id
                            )) {
                                Ok(g) => match &f32_judgement {
                                    None => {
                                        let (cmp, exempt) = compare_tensor_exempt(
                                            name,
                                            e,
                                            &g,
                                            tol,
                                            f64_exempt.get(name).unwrap_or(&no_exemption),
                                        );
                                        case_f64_exempt += exempt;
                                        cmp
                                    }
                                    Some(j) => match j.tensors.get(name) {
                                        None => TensorComparison::problem(
                                            name,
                                            "no float32 tolerance in the fixture".into(),
                                        ),
                                        Some(t) => {
                                            let (cmp, exempt) = compare_tensor_f32(
                                                name,
                                                e,
                                                &g,
                                                &t.allowed,
                                                &t.unstable,
                                            );
                                            case_exempt += exempt;
                                            cmp
                                        }
                                    },
                                },
                                Err(err) => TensorComparison::problem(name, err.to_string()),
                            },
                        };
                        report.record(&mut worst_ratio, case.id, &cmp, &mut reasons);
                    }
                }
            }
        }
        if case_exempt > 0 {
            report.exempt_elements += case_exempt;
            report.exempt_cases += 1;
        }
        if case_f64_exempt > 0 {
            report.f64_exempt_elements += case_f64_exempt;
            report.f64_exempt_cases += 1;
        }
        report.finish_case(case.id, &case.name, &case.flags, reasons);
    }
    for (id, _) in by_id {
        report.failures.push(CaseFailure {
            id,
            name: String::new(),
            flags: Vec::new(),
            reasons: vec![format!("case {id} is not in the fixture file")],
        });
    }
    Ok(report)
}

/// The table `liga-ref verify` prints, then one block per failed case.
pub fn render_reports(reports: &[OpReport]) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{:<22} {:>6} {:>7} {:>12} {:>12}  worst element",
        "op", "cases", "passed", "max |err|", "max rel err"
    );
    for r in reports {
        let _ = writeln!(
            out,
            "{:<22} {:>6} {:>7} {:>12.3e} {:>12.3e}  {}",
            r.op,
            r.cases,
            r.passed,
            r.max_abs,
            r.max_rel,
            r.worst.as_deref().unwrap_or("-")
        );
    }
    for r in reports {
        for f in &r.failures {
            if f.id == 0 {
                let _ = writeln!(out, "FAIL {}: {}", r.op, f.reasons.join("; "));
            } else {
                let _ = writeln!(
                    out,
                    "FAIL {} case {} ({}) [{}]",
                    r.op,
                    f.id,
                    f.name,
                    f.flags.join(", ")
                );
                for reason in &f.reasons {
                    let _ = writeln!(out, "    {reason}");
                }
            }
        }
    }
    for r in reports.iter().filter(|r| r.exempt_elements > 0) {
        let _ = writeln!(
            out,
            "float32: {} exempt {} element(s) in {} case(s) (f32_unstable: float32 can flip a decision there)",
            r.op, r.exempt_elements, r.exempt_cases
        );
    }
    for r in reports.iter().filter(|r| r.f64_exempt_elements > 0) {
        let _ = writeln!(
            out,
            "f64: {} exempt {} element(s) in {} case(s) (f64_unstable: a correct f64 implementation can take these decisions the other way)",
            r.op, r.f64_exempt_elements, r.f64_exempt_cases
        );
    }
    let total: usize = reports.iter().map(|r| r.cases).sum();
    let passed: usize = reports.iter().map(|r| r.passed).sum();
    let _ = writeln!(out, "{passed} of {total} cases passed");
    out
}

/// One row of `liga-ref compare`'s table: a tensor of the oracle's results.
#[derive(Clone, Debug, PartialEq)]
pub struct CompareRow {
    /// The oracle's shape of the tensor.
    pub shape: Vec<usize>,
    /// Whether it is a gradient (compared with the gradient tolerance).
    pub is_gradient: bool,
    /// The comparison (`problem` says `missing from …` when the candidate lacks it).
    pub comparison: TensorComparison,
    /// Where the errors sit, for a tensor that failed its comparison (not for a
    /// missing or misshapen one).
    pub analysis: Option<ErrorAnalysis>,
    /// The multi-indices of the elements exempt (not compared): in f64 the
    /// `f64_unstable` decisions a correct f64 implementation can take the other way, with
    /// `--precision f32` the float32-unstable ones (the model found a decision there whose
    /// margin float32 can flip).
    pub exempt: Vec<Vec<usize>>,
}

/// `--precision f32`: which model judged a [`CompareReport`].
#[derive(Clone, Debug, PartialEq)]
pub struct Float32Judged {
    /// The op id whose float32 error model derived the allowances.
    pub op: String,
    /// Its spec page, where the model is written down.
    pub spec_page: String,
    /// Elements exempt as float32-unstable, over every compared tensor.
    pub exempt: usize,
}

/// What `liga-ref compare` (and `liga_ref.compare` in Python) reports.
#[derive(Clone, Debug, PartialEq)]
pub struct CompareReport {
    /// One row per compared tensor, ordered by name.
    pub rows: Vec<CompareRow>,
    /// The tolerance applied to outputs (f64 precision).
    pub tolerance: Tolerance,
    /// The tolerance applied to gradients (f64 precision).
    pub gradient_tolerance: Tolerance,
    /// `Some` when judged in float32 ([`compare_results_f32`]): the per-element
    /// allowances of the op's model replace `tolerance` and `gradient_tolerance`.
    pub float32: Option<Float32Judged>,
}

impl CompareReport {
    /// Whether every compared tensor passed.
    pub fn all_passed(&self) -> bool {
        self.rows.iter().all(|r| r.comparison.passed)
    }
}

/// Compares a candidate's results `got` with the oracle's `expected` for `op`.
///
/// Compared: every primary output and gradient (a missing one fails), and each
/// intermediate output ([`crate::registry::Role::Intermediate`]) the candidate gives;
/// with `forward_only`, no gradients. `atol`/`rtol` override the op's f64 tolerances
/// (they must be finite and >= 0); `candidate` names the candidate in messages.
pub fn compare_results(
    op: &dyn crate::registry::Op,
    expected: &crate::tensor::TensorMap,
    got: &impl crate::tensor::TensorSource,
    candidate: &str,
    atol: Option<f64>,
    rtol: Option<f64>,
    forward_only: bool,
    f64_unstable: Option<&F32Judgement>,
) -> Result<CompareReport> {
    use crate::registry::Role;
    for (name, v) in [("atol", atol), ("rtol", rtol)] {
        if let Some(v) = v {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Error::param(
                    name,
                    format!("must be finite and >= 0, got {v}"),
                ));
            }
        }
    }
    let (out_tol, grad_tol) = op.default_tolerance();
    let pick = |t: Tolerance| Tolerance::new(atol.unwrap_or(t.atol), rtol.unwrap_or(t.rtol));
    let (tolerance, gradient_tolerance) = (pick(out_tol), pick(grad_tol));
    let role_of = |name: &str| op.tensors().iter().find(|d| d.name == name).map(|d| d.role);
    let mut rows = Vec::new();
    for (name, e) in expected {
        let role = role_of(name);
        let is_gradient = role == Some(Role::Gradient);
        if is_gradient && forward_only {
            continue;
        }
        let tol = if is_gradient {
            gradient_tolerance
        } else {
            tolerance
        };
        let none = std::collections::BTreeSet::new();
        let unstable = f64_unstable
            .and_then(|j| j.tensors.get(name))
            .map_or(&none, |t| &t.unstable);
        let (comparison, exempt, analysis) = match got.tensor(name) {
            Some(g) => {
                let (cmp, exempt) = compare_tensor_exempt(name, e, &g, tol, unstable);
                let analysis = if cmp.passed || cmp.problem.is_some() {
                    None
                } else {
                    analyse_errors(e, &g, |flat, x| (tol.allowed(x), unstable.contains(&flat)))
                };
                (cmp, exempt, analysis)
            }
            None if role == Some(Role::Intermediate) => continue,
            None => (
                TensorComparison::problem(name, format!("missing from {candidate}")),
                0,
                None,
            ),
        };
        rows.push(CompareRow {
            shape: e.shape().to_vec(),
            is_gradient,
            comparison,
            analysis,
            exempt: if exempt > 0 {
                unstable.iter().map(|&f| unravel(f, e.shape())).collect()
            } else {
                Vec::new()
            },
        });
    }
    Ok(CompareReport {
        rows,
        tolerance,
        gradient_tolerance,
        float32: None,
    })
}

/// `liga-ref compare --precision f32` (and `liga_ref.compare(..., precision="f32")`):
/// each element of `got` against the allowance the op's float32 error model derived
/// for these inputs (`judgement`, from [`crate::registry::Op::f32_model`]), the
/// model's unstable elements exempt, listed and counted. Which tensors are compared is
/// [`compare_results`]'s rule; a result the model gives no allowance for is an error.
pub fn compare_results_f32(
    op: &dyn crate::registry::Op,
    expected: &crate::tensor::TensorMap,
    got: &impl crate::tensor::TensorSource,
    candidate: &str,
    judgement: &F32Judgement,
    forward_only: bool,
) -> Result<CompareReport> {
    use crate::registry::Role;
    let role_of = |name: &str| op.tensors().iter().find(|d| d.name == name).map(|d| d.role);
    let mut rows = Vec::new();
    let mut exempt_total = 0usize;
    for (name, e) in expected {
        let role = role_of(name);
        let is_gradient = role == Some(Role::Gradient);
        if is_gradient && forward_only {
            continue;
        }
        let Some(j) = judgement.tensors.get(name) else {
            return Err(Error::param(
                format!("float32 model of `{}`", op.id()),
                format!("no allowance for `{name}`"),
            ));
        };
        let (comparison, exempt, analysis) = match got.tensor(name) {
            Some(g) => {
                let g = g.to_owned();
                let (cmp, exempt) = compare_tensor_f32(name, e, &g, &j.allowed, &j.unstable);
                let analysis = if cmp.passed || cmp.problem.is_some() {
                    None
                } else {
                    analyse_errors_f32(e, &g, &j.allowed, &j.unstable)
                };
                (cmp, exempt, analysis)
            }
            // As in the f64 comparison: intermediates are compared only when given.
            None if role == Some(Role::Intermediate) => continue,
            None => (
                TensorComparison::problem(name, format!("missing from {candidate}")),
                0,
                None,
            ),
        };
        exempt_total += exempt;
        let exempt = if exempt > 0 {
            j.unstable.iter().map(|&f| unravel(f, e.shape())).collect()
        } else {
            Vec::new()
        };
        rows.push(CompareRow {
            shape: e.shape().to_vec(),
            is_gradient,
            comparison,
            analysis,
            exempt,
        });
    }
    let (tolerance, gradient_tolerance) = op.default_tolerance();
    Ok(CompareReport {
        rows,
        tolerance,
        gradient_tolerance,
        float32: Some(Float32Judged {
            op: op.id().to_string(),
            spec_page: op.spec_page().to_string(),
            exempt: exempt_total,
        }),
    })
}

/// The table `liga-ref compare` prints.
pub fn render_compare(report: &CompareReport) -> String {
    if let Some(f32) = &report.float32 {
        return render_compare_f32(report, f32);
    }
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{:<18} {:<24} {:>12} {:>12} {:>6} {:>8} {:>8}  worst element",
        "tensor", "shape", "max |err|", "max rel err", "pass", "failed", "exempt"
    );
    for row in &report.rows {
        let cmp = &row.comparison;
        let worst = match (&cmp.problem, &cmp.worst) {
            (Some(p), _) => p.clone(),
            (None, Some(w)) => format!("{:?}: expected {:e}, got {:e}", w.index, w.expected, w.got),
            (None, None) => "-".into(),
        };
        let _ = writeln!(
            out,
            "{:<18} {:<24} {:>12.3e} {:>12.3e} {:>6} {:>8} {:>8}  {}",
            cmp.name,
            format!("{:?}", row.shape),
            cmp.max_abs,
            cmp.max_rel,
            if cmp.passed { "yes" } else { "NO" },
            cmp.failed_elements,
            row.exempt.len(),
            worst
        );
    }
    for row in &report.rows {
        if let Some(a) = &row.analysis {
            out.push_str(&render_error_analysis(&row.comparison.name, a));
        }
    }
    let exempt: usize = report.rows.iter().map(|r| r.exempt.len()).sum();
    let _ = writeln!(
        out,
        "tolerance: outputs atol {:e} rtol {:e}; gradients atol {:e} rtol {:e}; {exempt} element(s) exempt as f64-unstable (f64_unstable: a correct f64 implementation can take these decisions the other way)",
        report.tolerance.atol,
        report.tolerance.rtol,
        report.gradient_tolerance.atol,
        report.gradient_tolerance.rtol
    );
    out
}

/// How many out-of-allowance elements [`analyse_errors`] lists.
pub const FIRST_LISTED: usize = 8;

/// One element out of its allowance, for listings.
#[derive(Clone, Debug, PartialEq)]
pub struct ElementError {
    /// Row-major multi-index.
    pub index: Vec<usize>,
    /// The oracle's value.
    pub expected: f64,
    /// The candidate's value.
    pub got: f64,
    /// What the tolerance allowed there.
    pub allowed: f64,
}

/// Where the errors of one tensor sit (issue 22, shared by `liga-ref compare` and
/// `liga-ref trace check`): the number of elements out of their allowance and exempt,
/// the first few of them (row-major order), and for each axis the profile of
/// `|err| / allowed` reduced by max over the other axes, so that a border column, one
/// depth plane or one box shows without opening the data. Exempt elements count in
/// `exempt` only; a non-finite expected value not matched exactly, or an error where
/// nothing is allowed, has ratio `inf`.
#[derive(Clone, Debug, PartialEq)]
pub struct ErrorAnalysis {
    /// The tensor's shape.
    pub shape: Vec<usize>,
    /// Elements out of their allowance.
    pub out_of_allowance: usize,
    /// Elements exempt (float32-unstable), not judged.
    pub exempt: usize,
    /// The first [`FIRST_LISTED`] elements out of allowance, in row-major order.
    pub first: Vec<ElementError>,
    /// `axis_profiles[k][i]`: the largest `|err| / allowed` over the elements whose
    /// index on axis `k` is `i` (0 where every such element is exempt).
    pub axis_profiles: Vec<Vec<f64>>,
}

/// The ratio `|got − expected| / allowed` of one element, as the comparison judges it
/// (see [`compare_tensor`]): non-finite expected values must match exactly.
pub fn error_ratio(expected: f64, got: f64, allowed: f64) -> f64 {
    if !expected.is_finite() {
        return if same_non_finite(expected, got) {
            0.0
        } else {
            f64::INFINITY
        };
    }
    let err = (got - expected).abs();
    if err.is_nan() {
        f64::INFINITY
    } else if err == 0.0 {
        0.0
    } else if allowed > 0.0 {
        err / allowed
    } else {
        f64::INFINITY
    }
}

/// [`ErrorAnalysis`] of `got` against `expected`; `rule(flat, expected)` gives the
/// allowance at a row-major position and whether it is exempt (as in the comparison).
/// `None` when the shapes differ (the comparison reports that).
pub fn analyse_errors<S: ndarray::Data<Elem = f64>>(
    expected: &ArrayD<f64>,
    got: &ndarray::ArrayBase<S, ndarray::IxDyn>,
    rule: impl Fn(usize, f64) -> (f64, bool),
) -> Option<ErrorAnalysis> {
    if expected.shape() != got.shape() {
        return None;
    }
    let shape = expected.shape().to_vec();
    let mut a = ErrorAnalysis {
        shape: shape.clone(),
        out_of_allowance: 0,
        exempt: 0,
        first: Vec::new(),
        axis_profiles: shape.iter().map(|&n| vec![0.0; n]).collect(),
    };
    let mut index = vec![0usize; shape.len()];
    for (flat, (&e, &g)) in expected.iter().zip(got.iter()).enumerate() {
        if flat > 0 {
            // Row-major increment of the multi-index.
            for k in (0..index.len()).rev() {
                index[k] += 1;
                if index[k] < shape[k] {
                    break;
                }
                index[k] = 0;
            }
        }
        let (allowed, exempt) = rule(flat, e);
        if exempt {
            a.exempt += 1;
            continue;
        }
        let ratio = error_ratio(e, g, allowed);
        for (k, &i) in index.iter().enumerate() {
            let slot = &mut a.axis_profiles[k][i];
            if ratio > *slot {
                *slot = ratio;
            }
        }
        if ratio > 1.0 {
            a.out_of_allowance += 1;
            if a.first.len() < FIRST_LISTED {
                a.first.push(ElementError {
                    index: index.clone(),
                    expected: e,
                    got: g,
                    allowed,
                });
            }
        }
    }
    Some(a)
}

/// [`analyse_errors`] under an f64 tolerance.
pub fn analyse_errors_f64<S: ndarray::Data<Elem = f64>>(
    expected: &ArrayD<f64>,
    got: &ndarray::ArrayBase<S, ndarray::IxDyn>,
    tol: Tolerance,
) -> Option<ErrorAnalysis> {
    analyse_errors(expected, got, |_, e| (tol.allowed(e), false))
}

/// [`analyse_errors`] under a float32 allowance with its exempt positions.
pub fn analyse_errors_f32<S: ndarray::Data<Elem = f64>>(
    expected: &ArrayD<f64>,
    got: &ndarray::ArrayBase<S, ndarray::IxDyn>,
    allowed: &Allowance,
    unstable: &std::collections::BTreeSet<usize>,
) -> Option<ErrorAnalysis> {
    if let Allowance::PerElement(p) = allowed {
        if p.shape() != expected.shape() {
            return None;
        }
    }
    let allowed = match allowed {
        Allowance::PerElement(p) => Allowance::PerElement(p.as_standard_layout().into_owned()),
        other => other.clone(),
    };
    analyse_errors(expected, got, |flat, _| {
        (allowed.at(flat), unstable.contains(&flat))
    })
}

/// The runs of consecutive indices where `profile` exceeds 1, as `a..=b` ranges (at
/// most `max_runs`, then `…`).
pub fn runs_over_one(profile: &[f64], max_runs: usize) -> String {
    let mut runs: Vec<(usize, usize)> = Vec::new();
    for (i, &r) in profile.iter().enumerate() {
        if r > 1.0 {
            match runs.last_mut() {
                Some((_, b)) if *b + 1 == i => *b = i,
                _ => runs.push((i, i)),
            }
        }
    }
    let mut parts: Vec<String> = runs
        .iter()
        .take(max_runs)
        .map(|&(a, b)| {
            if a == b {
                format!("{a}")
            } else {
                format!("{a}..={b}")
            }
        })
        .collect();
    if runs.len() > max_runs {
        parts.push("…".into());
    }
    parts.join(", ")
}

/// The text block `liga-ref compare` and `liga-ref trace check` print under a failing
/// tensor: counts, the first elements out of allowance, and per axis where the ratio
/// exceeds 1 and where it peaks.
pub fn render_error_analysis(name: &str, a: &ErrorAnalysis) -> String {
    let mut out = String::new();
    let total: usize = a.shape.iter().product();
    let _ = writeln!(
        out,
        "  {name} {:?}: {} of {} element(s) out of allowance, {} exempt",
        a.shape, a.out_of_allowance, total, a.exempt
    );
    for e in &a.first {
        let _ = writeln!(
            out,
            "    {name}{:?}: expected {:e}, got {:e}, |err| {:e}, allowed {:e}",
            e.index,
            e.expected,
            e.got,
            (e.got - e.expected).abs(),
            e.allowed
        );
    }
    if a.out_of_allowance > a.first.len() {
        let _ = writeln!(out, "    … {} more", a.out_of_allowance - a.first.len());
    }
    for (k, p) in a.axis_profiles.iter().enumerate() {
        let over = p.iter().filter(|&&r| r > 1.0).count();
        let (peak_at, peak) =
            p.iter().enumerate().fold(
                (0, -1.0f64),
                |(bi, b), (i, &r)| if r > b { (i, r) } else { (bi, b) },
            );
        let _ = writeln!(
            out,
            "    axis {k} (size {}): |err|/allowed > 1 at {} of {} [{}]; peak {:.3e} at {}",
            p.len(),
            over,
            p.len(),
            runs_over_one(p, 6),
            peak.max(0.0),
            peak_at
        );
    }
    out
}

/// The table `liga-ref compare --precision f32` prints: per tensor the elements out of
/// their allowance and the exempt ones, and the allowance at the worst element.
fn render_compare_f32(report: &CompareReport, f32: &Float32Judged) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{:<18} {:<24} {:>12} {:>12} {:>6} {:>8} {:>8}  worst element (allowed)",
        "tensor", "shape", "max |err|", "max rel err", "pass", "failed", "exempt"
    );
    for row in &report.rows {
        let cmp = &row.comparison;
        let worst = match (&cmp.problem, &cmp.worst) {
            (Some(p), _) => p.clone(),
            (None, Some(w)) => format!(
                "{:?}: expected {:e}, got {:e} ({:e})",
                w.index, w.expected, w.got, w.allowed
            ),
            (None, None) => "-".into(),
        };
        let _ = writeln!(
            out,
            "{:<18} {:<24} {:>12.3e} {:>12.3e} {:>6} {:>8} {:>8}  {}",
            cmp.name,
            format!("{:?}", row.shape),
            cmp.max_abs,
            cmp.max_rel,
            if cmp.passed { "yes" } else { "NO" },
            cmp.failed_elements,
            row.exempt.len(),
            worst
        );
    }
    for row in &report.rows {
        if let Some(a) = &row.analysis {
            out.push_str(&render_error_analysis(&row.comparison.name, a));
        }
    }
    let _ = writeln!(
        out,
        "tolerance: float32 error model of `{}` (spec: {}); {} element(s) exempt as float32-unstable",
        f32.op, f32.spec_page, f32.exempt
    );
    out
}
