//! `--precision f32` (issue 15): each op's float32 error model holds for a float32
//! emulation of the oracle on every golden case, catches a sample position shifted by
//! 1e-3 px, and ops or fixture files without a model fail loudly instead of passing.
//! (The float32 NumPy variants and the deliberately wrong ones are judged in
//! `python/tests/test_float32.py`.)

use std::fs;
use std::path::{Path, PathBuf};

use liga_ref::fixtures::{render_suite, tensors_from_json, write_suite, FixtureFile};
use liga_ref::float32::UNIT_ROUNDOFF;
use liga_ref::registry;
use liga_ref::tensor::TensorMap;
use liga_ref::verify::{
    compare_tensor_f32, read_suite, render_reports, verify, CandidateFile, CandidateResult,
    Precision, VerifyOptions,
};

use crate::common;
use common::{cli, committed, judgement_of, text, to_f32};

/// Ops whose golden cases the float32-rounded oracle run below cannot judge faithfully:
/// it rounds inputs and cotangents but not parameters, and these ops compare inputs with
/// parameters (their own test files round both: `tests/suite/float32_stereo_depth.rs`).
const PARAMS_DECIDE: &[&str] = &["depth_metrics"];

/// Every registered op has a float32 error model: on its toy example inputs, in both
/// profiles, `Op::f32_model` returns a judgement (the trait's default, `Ok(None)`, would
/// make `--precision f32` fail for it) that covers every output and gradient.
#[test]
fn every_op_has_a_float32_model() {
    use liga_ref::profile::Profile;
    use liga_ref::registry::ExampleSize;
    for op in registry::all() {
        for profile in Profile::ALL {
            let params = op.default_params(profile);
            let inputs = op
                .example_inputs(&params, ExampleSize::Toy, 7, true)
                .unwrap_or_else(|e| panic!("{} {profile:?}: {e}", op.name()));
            let results = op.run(&params, &inputs, "toy").unwrap();
            let judgement = op
                .f32_model(&params, &inputs, &results)
                .unwrap_or_else(|e| panic!("{} {profile:?}: {e}", op.name()))
                .unwrap_or_else(|| panic!("op {} has no float32 error model", op.name()));
            for name in results.keys() {
                assert!(
                    judgement.tensors.contains_key(name),
                    "{} {profile:?}: the float32 model does not judge {name}",
                    op.name()
                );
            }
        }
    }
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("liga-ref-f32-{}-{name}", std::process::id()));
    let _ = fs::remove_dir_all(&dir);
    fs::create_dir_all(&dir).unwrap();
    dir
}

/// Failing tensors of `got` against the case's float32 judgement.
fn failures(case: &liga_ref::fixtures::Case, got: &TensorMap) -> Vec<String> {
    let j = judgement_of(case);
    let mut expected = tensors_from_json(&case.outputs, "outputs").unwrap();
    expected.extend(tensors_from_json(&case.gradients, "gradients").unwrap());
    let mut out = Vec::new();
    for (name, e) in &expected {
        let t = &j.tensors[name];
        let (cmp, _) = compare_tensor_f32(name, e, &got[name], &t.allowed, &t.unstable);
        if !cmp.passed {
            out.push(cmp.describe());
        }
    }
    out
}

#[test]
fn every_case_carries_its_float32_tolerances() {
    for file in read_suite(&committed()).unwrap() {
        assert_eq!(file.schema_version, 2, "{}", file.op);
        for (_, case) in file.cases() {
            let tol = case
                .f32_tolerance
                .as_ref()
                .unwrap_or_else(|| panic!("{} case {} has no f32_tolerance", file.op, case.id));
            let names: Vec<&String> = case.outputs.keys().chain(case.gradients.keys()).collect();
            let mut covered: Vec<&String> = tol.keys().collect();
            covered.sort();
            let mut names = names;
            names.sort();
            assert_eq!(covered, names, "{} case {}", file.op, case.id);
        }
    }
}

/// Rounding every input and cotangent to float32, running the oracle, and rounding the
/// results to float32 stays inside every modelled case's allowance (the input-rounding
/// part of each model, which the python float32 variants complement with real float32
/// arithmetic).
#[test]
fn a_float32_rounded_run_of_the_oracle_passes_every_case() {
    for file in read_suite(&committed()).unwrap() {
        if PARAMS_DECIDE.contains(&file.op.as_str()) {
            continue;
        }
        let op = registry::by_name(&file.op).unwrap();
        for (group, case) in file.cases() {
            let mut inputs = tensors_from_json(&case.inputs, "inputs").unwrap();
            inputs.extend(tensors_from_json(&case.cotangents, "cotangents").unwrap());
            let got = to_f32(&op.run(&group.params, &to_f32(&inputs), "f32").unwrap());
            let bad = failures(case, &got);
            assert!(
                bad.is_empty(),
                "{} case {} ({}): {}",
                file.op,
                case.id,
                case.name,
                bad.join("; ")
            );
        }
    }
}

/// A plane sweep whose every sample position is off by 1e-3 px (f·L changed so that the
/// disparity at the first level moves by 1e-3 px) fails every case that reads the right
/// features, in float32 mode.
#[test]
fn plane_sweep_shifted_by_a_thousandth_of_a_pixel_fails_in_float32_mode() {
    let file = read_suite(&committed())
        .unwrap()
        .into_iter()
        .find(|f| f.op == "plane_sweep")
        .unwrap();
    let op = registry::by_name("plane_sweep").unwrap();
    for (group, case) in file.cases() {
        let mut inputs = tensors_from_json(&case.inputs, "inputs").unwrap();
        inputs.extend(tensors_from_json(&case.cotangents, "cotangents").unwrap());
        let bins = &group.params["depth_bins"];
        let d0 = (bins["offset"].as_f64().unwrap()) * bins["v_d"].as_f64().unwrap()
            + bins["z_min"].as_f64().unwrap();
        let s_f = group.params["feature_stride"].as_f64().unwrap();
        inputs
            .get_mut("focal_baseline")
            .unwrap()
            .mapv_inplace(|fl| fl + 1e-3 * d0 * s_f);
        let got = op.run(&group.params, &inputs, "shifted").unwrap();
        let right_is_zero = case.flags.iter().any(|f| f == "all_outside");
        assert_eq!(
            failures(case, &got).is_empty(),
            right_is_zero,
            "{} case {} ({})",
            file.op,
            case.id,
            case.name
        );
    }
}

fn oracle_candidate(file: &FixtureFile) -> CandidateFile {
    CandidateFile {
        schema: "liga-ref-candidate".into(),
        schema_version: 1,
        op: file.op.clone(),
        implementation: "the oracle".into(),
        results: file
            .cases()
            .map(|(_, c)| CandidateResult {
                id: c.id,
                outputs: c.outputs.clone(),
                gradients: c.gradients.clone(),
            })
            .collect(),
    }
}

fn write_one(dir: &Path, file: &FixtureFile) -> (PathBuf, PathBuf) {
    let fixtures = dir.join("fixtures");
    let candidate = dir.join("candidate");
    fs::create_dir_all(&candidate).unwrap();
    write_suite(&fixtures, &render_suite(std::slice::from_ref(file))).unwrap();
    fs::write(
        candidate.join(file.file_name()),
        serde_json::to_string(&oracle_candidate(file)).unwrap(),
    )
    .unwrap();
    (fixtures, candidate)
}

fn f32_options() -> VerifyOptions {
    VerifyOptions {
        precision: Precision::F32,
        ..VerifyOptions::default()
    }
}

#[test]
fn verify_in_float32_mode_passes_the_oracle_and_reports_exemptions() {
    let dir = scratch("oracle");
    let file = read_suite(&committed())
        .unwrap()
        .into_iter()
        .find(|f| f.op == "plane_sweep")
        .unwrap();
    let (fixtures, candidate) = write_one(&dir, &file);
    let reports = verify(&fixtures, &candidate, &f32_options()).unwrap();
    assert!(reports[0].all_passed(), "{}", render_reports(&reports));
    let listed: usize = file
        .cases()
        .map(|(_, c)| c.f32_unstable.values().map(|v| v.len()).sum::<usize>())
        .sum();
    assert_eq!(reports[0].exempt_elements, listed);
    let _ = fs::remove_dir_all(&dir);
}

#[test]
fn an_op_without_a_model_and_a_version_1_file_fail_loudly_in_float32_mode() {
    let dir = scratch("nomodel");
    let mut file = read_suite(&committed())
        .unwrap()
        .into_iter()
        .find(|f| f.op == "plane_sweep")
        .unwrap();
    for g in &mut file.test_groups {
        for c in &mut g.cases {
            c.f32_tolerance = None;
            c.f32_unstable.clear();
        }
    }
    let (fixtures, candidate) = write_one(&dir, &file);
    let reports = verify(&fixtures, &candidate, &f32_options()).unwrap();
    let text = render_reports(&reports);
    assert!(!reports[0].all_passed(), "{text}");
    assert!(
        text.contains("op `plane_sweep` has no float32 error model yet"),
        "{text}"
    );
    // The same file as schema version 1 (which had no float32 fields) is still read,
    // judged in f64 mode, and refused with a clear message in f32 mode.
    file.schema_version = 1;
    let _ = fs::remove_dir_all(&dir);
    let (fixtures, candidate) = write_one(&dir, &file);
    let f64_reports = verify(&fixtures, &candidate, &VerifyOptions::default()).unwrap();
    assert!(
        f64_reports[0].all_passed(),
        "{}",
        render_reports(&f64_reports)
    );
    let reports = verify(&fixtures, &candidate, &f32_options()).unwrap();
    let text = render_reports(&reports);
    assert!(text.contains("schema version 1"), "{text}");
    assert!(!reports[0].all_passed());
    let _ = fs::remove_dir_all(&dir);
}

#[test]
fn tolerance_scale_is_refused_in_float32_mode() {
    let options = VerifyOptions {
        tolerance_scale: 10.0,
        ..f32_options()
    };
    let err = verify(&committed(), &committed(), &options).unwrap_err();
    assert!(err.to_string().contains("tolerance-scale"), "{err}");
}

#[test]
fn the_unit_roundoff_is_half_the_float32_epsilon() {
    assert_eq!(UNIT_ROUNDOFF, f32::EPSILON as f64 / 2.0);
}

/// `compare --precision f32` derives the allowances from the given inputs: a
/// float32-rounded oracle run passes and a 1e-3 px shift fails. (An op without a model
/// is refused through the trait's default, `the_default_float32_model_is_none`, and in
/// `verify` by `an_op_without_a_model_and_a_version_1_file_fail_loudly_in_float32_mode`.)
#[test]
fn compare_in_float32_mode_judges_by_the_model() {
    let dir = scratch("compare");
    let (inp, good, bad) = (
        dir.join("in.npz"),
        dir.join("good.npz"),
        dir.join("bad.npz"),
    );
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let o = cli(&[
        "inputs",
        "plane-sweep",
        "--profile",
        "paper",
        "--seed",
        "3",
        "--out",
        &s(&inp),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let op = registry::by_name("plane-sweep").unwrap();
    let params = op.default_params(liga_ref::profile::Profile::Paper);
    let inputs = liga_ref::npz::read_npz(&inp).unwrap();
    let rounded = to_f32(&op.run(&params, &to_f32(&inputs), "f32").unwrap());
    liga_ref::npz::write_npz(&good, &rounded).unwrap();
    let args = |cand: &Path| {
        vec![
            "compare".to_string(),
            "plane-sweep".into(),
            "--profile".into(),
            "paper".into(),
            "--inputs".into(),
            s(&inp),
            "--candidate".into(),
            s(cand),
            "--precision".into(),
            "f32".into(),
        ]
    };
    let run = |a: Vec<String>| cli(&a.iter().map(|x| x.as_str()).collect::<Vec<_>>());
    let o = run(args(&good));
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        text(&o).contains("float32 error model of `plane_sweep`"),
        "{}",
        text(&o)
    );
    // The f64 default tolerance rejects the same float32 results.
    let mut f64_args = args(&good);
    f64_args.truncate(8);
    assert_eq!(run(f64_args).status.code(), Some(1));
    let mut shifted = inputs.clone();
    let bins = &params["depth_bins"];
    let d0 = bins["offset"].as_f64().unwrap() * bins["v_d"].as_f64().unwrap()
        + bins["z_min"].as_f64().unwrap();
    let s_f = params["feature_stride"].as_f64().unwrap();
    shifted
        .get_mut("focal_baseline")
        .unwrap()
        .mapv_inplace(|fl| fl + 1e-3 * d0 * s_f);
    liga_ref::npz::write_npz(&bad, &op.run(&params, &shifted, "shifted").unwrap()).unwrap();
    let o = run(args(&bad));
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert!(text(&o).contains("volume"), "{}", text(&o));
    // The table counts, per tensor, the elements out of their allowance (issue 20).
    let t = text(&o);
    let header = t.lines().next().unwrap();
    let columns: Vec<&str> = header.split_whitespace().collect();
    assert!(
        columns.contains(&"failed") && columns.contains(&"exempt"),
        "{header}"
    );
    let row = t.lines().find(|l| l.starts_with("volume ")).unwrap();
    let cells: Vec<&str> = row.split_whitespace().collect();
    let pass_at = cells.iter().position(|c| *c == "NO").unwrap();
    let failed: usize = cells[pass_at + 1].parse().unwrap();
    assert!(failed > 0, "{row}");
    // --atol with --precision f32 is a usage error.
    let mut both = args(&good);
    both.extend(["--atol".to_string(), "1".to_string()]);
    assert_eq!(run(both).status.code(), Some(2));
    let _ = fs::remove_dir_all(&dir);
}

/// The trait's default model is "none".
#[test]
fn the_default_float32_model_is_none() {
    struct Bare;
    impl registry::Op for Bare {
        fn info(&self) -> registry::OpInfo {
            registry::OpInfo {
                name: "bare",
                id: "bare",
                equation: "-",
                title: "-",
                spec_page: "-",
                module: "-",
                tensors: &[],
            }
        }
        fn default_params(&self, _: liga_ref::profile::Profile) -> serde_json::Value {
            serde_json::Value::Null
        }
        fn default_tolerance(
            &self,
        ) -> (
            liga_ref::gradcheck::Tolerance,
            liga_ref::gradcheck::Tolerance,
        ) {
            let t = liga_ref::gradcheck::Tolerance::new(0.0, 0.0);
            (t, t)
        }
        fn run(
            &self,
            _: &serde_json::Value,
            _: &TensorMap,
            _: &str,
        ) -> liga_ref::Result<TensorMap> {
            Ok(TensorMap::new())
        }
        fn example_inputs(
            &self,
            _: &serde_json::Value,
            _: registry::ExampleSize,
            _: u64,
            _: bool,
        ) -> liga_ref::Result<TensorMap> {
            Ok(TensorMap::new())
        }
    }
    let m = registry::Op::f32_model(
        &Bare,
        &serde_json::Value::Null,
        &TensorMap::new(),
        &TensorMap::new(),
    );
    assert!(m.unwrap().is_none());
}
