//! The conformance harness used as a downstream crate would: the plane-sweep variants of
//! `examples/conformance_plane_sweep.rs` checked against the golden cases and against
//! the oracle on random cases; the broken one must be caught and shrunk.

#[path = "../../examples/conformance_plane_sweep.rs"]
mod example;

use example::{plane_sweep, Variant};
use liga_ref::conformance::strategies::{differential, for_op, RandomCase, STRATEGIES};
use liga_ref::conformance::{check_golden, golden_cases, render_reports, CheckOptions};
use liga_ref::registry::{self, by_name};
use proptest::strategy::{Strategy, ValueTree};
use proptest::test_runner::{Config, RngAlgorithm, TestCaseError, TestError, TestRng, TestRunner};

/// A reproducible runner: fixed seed, no regression files, `cases` cases.
fn runner(cases: u32) -> TestRunner {
    TestRunner::new_with_rng(
        Config {
            cases,
            failure_persistence: None,
            ..Config::default()
        },
        TestRng::deterministic_rng(RngAlgorithm::ChaCha),
    )
}

#[allow(clippy::result_large_err)] // proptest's own error type, returned as is
fn random_check(variant: Variant, cases: u32) -> Result<(), TestError<RandomCase>> {
    let op = by_name("plane-sweep").unwrap();
    runner(cases).run(&for_op("plane-sweep").unwrap(), |case| {
        differential(op, &case, |c| plane_sweep(variant, &c.params, &c.inputs))
            .map_err(TestCaseError::fail)
    })
}

#[test]
fn golden_cases_match_the_fixture_file() {
    let cases = golden_cases("plane-sweep").unwrap();
    let file = registry::fixture_of(by_name("plane-sweep").unwrap()).unwrap();
    assert_eq!(cases.len(), file.number_of_cases);
    for (c, (_, fc)) in cases.iter().zip(file.cases()) {
        assert_eq!((c.id, c.name.as_str()), (fc.id, fc.name.as_str()));
        assert!(!c.outputs.is_empty());
    }
}

#[test]
fn the_oracle_passes_its_own_golden_cases_for_every_op() {
    for op in registry::all() {
        let report = check_golden(op.name(), &CheckOptions::default(), |case| {
            op.run(&case.params, &case.inputs_with_cotangents(), &case.name)
        })
        .unwrap();
        assert!(report.all_passed(), "{}", render_reports(&[report]));
    }
}

#[test]
fn the_reordered_plane_sweep_passes_the_golden_cases() {
    let report = check_golden("plane-sweep", &CheckOptions::default(), |case| {
        plane_sweep(
            Variant::Reordered,
            &case.params,
            &case.inputs_with_cotangents(),
        )
    })
    .unwrap();
    assert!(report.all_passed(), "{}", render_reports(&[report]));
    assert!(report.cases > 0 && report.passed == report.cases);
}

#[test]
fn the_broken_plane_sweep_fails_golden_cases_naming_them() {
    let report = check_golden("plane-sweep", &CheckOptions::default(), |case| {
        plane_sweep(
            Variant::DropsLeftPartialTap,
            &case.params,
            &case.inputs_with_cotangents(),
        )
    })
    .unwrap();
    assert!(!report.all_passed());
    let text = render_reports(std::slice::from_ref(&report));
    assert!(text.contains("FAIL plane_sweep case"), "{text}");
    assert!(report.failures.iter().all(|f| !f.reasons.is_empty()));
}

#[test]
fn the_reordered_plane_sweep_passes_random_cases() {
    random_check(Variant::Reordered, 300).unwrap();
}

#[test]
fn the_broken_plane_sweep_is_caught_on_random_cases_and_shrunk() {
    match random_check(Variant::DropsLeftPartialTap, 300) {
        Err(TestError::Fail(reason, case)) => {
            // Only zero padding (the paper profile, k = 1) is broken; shrunk to one
            // sample, one channel, one level, one row, two columns.
            assert_eq!(case.profile, liga_ref::profile::Profile::Paper);
            let left = case.inputs["feat_left"].shape().to_vec();
            assert_eq!(left, vec![1, 1, 1, 2], "not shrunk: {case:?}");
            assert_eq!(case.inputs["d_volume"].shape()[2], 1, "{case:?}");
            // Shrinking zeroes F_R, so the forward agrees and the gradient shows it.
            let why = reason.message();
            assert!(
                why.contains("out of tolerance") && why.contains("feat_right"),
                "{why}"
            );
        }
        other => panic!("the broken variant was not caught: {other:?}"),
    }
}

#[test]
fn every_strategy_generates_valid_cases_for_both_profiles() {
    for s in STRATEGIES {
        let op = by_name(s.op()).unwrap();
        let strategy = liga_ref::conformance::strategies::cases(
            s.op(),
            None,
            None,
            liga_ref::conformance::Sizes::default(),
        )
        .unwrap();
        let mut runner = runner(1);
        let mut seen = [false; 2];
        for _ in 0..60 {
            let case = strategy.new_tree(&mut runner).unwrap().current();
            seen[(case.profile == liga_ref::profile::Profile::Upstream) as usize] = true;
            let out = op.run(&case.params, &case.inputs, "generated");
            assert!(out.is_ok(), "{}: {:?} on {case:?}", s.op(), out.err());
            // The oracle agrees with itself (a check that can fail: NaN would).
            let got = out.unwrap();
            assert_eq!(
                differential(op, &case, |_| Ok(got.clone())),
                Ok(()),
                "{}",
                s.op()
            );
        }
        assert!(seen[0] && seen[1], "{}: both profiles", s.op());
    }
}

// ---------------------------------------------------------------- the one driver (issue 21)

use liga_ref::conformance::{check, CheckReport, Precision, Sizes};
use liga_ref::tensor::TensorMap;

/// Every result rounded to float32 and back (a float32 implementation's best).
fn rounded(map: TensorMap) -> TensorMap {
    map.into_iter()
        .map(|(k, v)| (k, v.mapv(|x| x as f32 as f64)))
        .collect()
}

fn options(precision: Precision, golden: bool, random: u32, seed: u64) -> CheckOptions {
    CheckOptions {
        precision,
        golden,
        random,
        seed,
        ..CheckOptions::default()
    }
}

fn run_check(
    op: &str,
    options: &CheckOptions,
    mut f: impl FnMut(&serde_json::Value, &TensorMap) -> liga_ref::Result<TensorMap>,
) -> CheckReport {
    check(op, &mut f, options).unwrap()
}

#[test]
fn every_op_has_a_strategy() {
    for op in registry::all() {
        assert!(
            STRATEGIES.iter().any(|s| s.op() == op.name()),
            "{} has no strategy",
            op.name()
        );
    }
    assert_eq!(STRATEGIES.len(), registry::all().len());
}

#[test]
fn the_oracle_passes_check_for_every_op_in_f64_and_rounded_to_f32_in_f32() {
    for op in registry::all() {
        let oracle = |p: &serde_json::Value, x: &TensorMap| op.run(p, x, "oracle");
        let r = run_check(op.name(), &options(Precision::F64, true, 40, 1), oracle);
        assert!(r.passed(), "{}", r.render());
        assert_eq!(r.random_cases, 40);
        let r = run_check(op.name(), &options(Precision::F32, true, 40, 1), |p, x| {
            oracle(p, x).map(rounded)
        });
        assert!(r.passed(), "{}", r.render());
    }
}

/// Eq. 2 with a half-pixel shift in u (the candidate adds 0.5 px to every projected u:
/// `P[0] += 0.5 P[2]`, an align-corners confusion).
fn voxel_half_pixel_shift(p: &serde_json::Value, x: &TensorMap) -> liga_ref::Result<TensorMap> {
    let mut x = x.clone();
    let proj = x.get_mut("projection").unwrap();
    for b in 0..proj.shape()[0] {
        for c in 0..4 {
            let h = proj[[b, 2, c]];
            proj[[b, 0, c]] += 0.5 * h;
        }
    }
    by_name("voxel-resample").unwrap().run(p, &x, "shifted")
}

#[test]
fn a_half_pixel_shift_in_eq2_is_caught_and_shrunk_in_both_precisions() {
    for precision in [Precision::F64, Precision::F32] {
        let r = run_check(
            "voxel-resample",
            &options(precision, true, 100, 0),
            voxel_half_pixel_shift,
        );
        assert!(!r.passed());
        assert!(!r.golden.as_ref().unwrap().all_passed());
        let f = r.failure.as_ref().expect("a random case fails");
        let shapes = f.shapes();
        // Shrunk to one sample and one channel per tensor.
        assert_eq!(shapes["stereo_volume"][..2], [1, 1], "{}", r.render());
        assert_eq!(shapes["semantic_feature"][..2], [1, 1], "{}", r.render());
        assert!(f.size() <= 200, "not small: {}", r.render());
        let text = r.render();
        assert!(text.contains("volume_3d"), "{text}");
        assert!(text.contains(&format!("seed {}", f.seed)), "{text}");
    }
}

#[test]
fn a_sign_flip_in_the_depth_loss_gradient_is_caught_and_shrunk() {
    let op = by_name("depth-loss").unwrap();
    let r = run_check(
        "depth-loss",
        &options(Precision::F64, true, 100, 0),
        |p, x| {
            let mut out = op.run(p, x, "flipped")?;
            if let Some(g) = out.get_mut("d_cost") {
                g.mapv_inplace(|v| -v);
            }
            Ok(out)
        },
    );
    assert!(!r.passed());
    let f = r.failure.as_ref().unwrap();
    // One sample of one pixel, the fewest levels the strategy draws.
    assert_eq!(f.shapes()["cost"], vec![1, 2, 1, 1], "{}", r.render());
    assert!(
        f.reasons.iter().any(|s| s.contains("d_cost")),
        "{:?}",
        f.reasons
    );
}

/// NMS with the wrong tie rule: equal scores visited from the highest index down (an
/// unstable sort), by running the oracle on the boxes in reverse order.
fn nms_reversed_ties(p: &serde_json::Value, x: &TensorMap) -> liga_ref::Result<TensorMap> {
    let n = x["boxes"].shape()[0];
    let rev: Vec<usize> = (0..n).rev().collect();
    let mut y = TensorMap::new();
    for name in ["boxes", "scores"] {
        y.insert(name.into(), x[name].select(ndarray::Axis(0), &rev));
    }
    let mut out = by_name("nms-bev").unwrap().run(p, &y, "reversed")?;
    out.get_mut("kept_index")
        .unwrap()
        .mapv_inplace(|i| (n - 1) as f64 - i);
    Ok(out)
}

#[test]
fn the_wrong_tie_rule_in_nms_is_caught_and_shrunk_to_two_boxes() {
    let r = run_check(
        "nms-bev",
        &options(Precision::F64, false, 200, 0),
        nms_reversed_ties,
    );
    let f = r.failure.as_ref().expect("ties are generated");
    assert_eq!(f.shapes()["boxes"], vec![2, 7], "{}", r.render());
    assert!(r.golden.is_none());
}

#[test]
fn the_failing_seed_reproduces_the_shrunk_case() {
    let r = run_check(
        "nms-bev",
        &options(Precision::F64, false, 200, 0),
        nms_reversed_ties,
    );
    let f = r.failure.unwrap();
    let again = run_check(
        "nms-bev",
        &options(Precision::F64, false, 1, f.seed),
        nms_reversed_ties,
    );
    let g = again.failure.unwrap();
    assert_eq!((g.seed, g.case_index), (f.seed, 0));
    assert_eq!(g.inputs, f.inputs);
    assert_eq!(g.reasons, f.reasons);
}

#[test]
fn bad_candidates_fail_naming_the_case_and_the_problem() {
    let op = by_name("iou3d-elementwise").unwrap();
    let oracle = |p: &serde_json::Value, x: &TensorMap| op.run(p, x, "oracle");
    type Bad = Box<dyn Fn(TensorMap) -> liga_ref::Result<TensorMap>>;
    let cases: Vec<(&str, Bad)> = vec![
        (
            "the candidate returned an error: bad input",
            Box::new(|_| Err(liga_ref::Error::param("x", "oops"))),
        ),
        (
            "missing from the candidate's results",
            Box::new(|mut m| {
                m.remove("iou");
                Ok(m)
            }),
        ),
        (
            "has no result of that name",
            Box::new(|mut m| {
                let v = m.remove("iou").unwrap();
                m.insert("iuo".into(), v);
                Ok(m)
            }),
        ),
        (
            "where [",
            Box::new(|mut m| {
                m.insert("iou".into(), ndarray::ArrayD::zeros(ndarray::IxDyn(&[9])));
                Ok(m)
            }),
        ),
        (
            "got NaN",
            Box::new(|mut m| {
                m.get_mut("iou").unwrap().fill(f64::NAN);
                Ok(m)
            }),
        ),
        ("the candidate panicked", Box::new(|_| panic!("boom"))),
    ];
    for (expect, bad) in cases {
        for precision in [Precision::F64, Precision::F32] {
            let r = run_check(
                "iou3d-elementwise",
                &options(precision, true, 20, 0),
                |p, x| bad(oracle(p, x)?),
            );
            assert!(!r.passed(), "{expect}");
            let text = r.render();
            let golden = r.golden.as_ref().unwrap();
            assert_eq!(golden.passed, 0, "{text}");
            assert!(text.contains("FAIL iou3d_elementwise case"), "{text}");
            let f = r.failure.as_ref().unwrap();
            let wanted = if expect == "the candidate returned an error: bad input" {
                "the candidate returned an error"
            } else {
                expect
            };
            assert!(
                f.reasons.iter().any(|s| s.contains(wanted)),
                "{expect}: {:?}",
                f.reasons
            );
            // Nothing depends on the values: shrunk to one pair.
            assert_eq!(f.shapes()["boxes_a"], vec![1, 7], "{text}");
        }
    }
}

#[test]
fn fixed_params_and_one_profile_restrict_both_halves() {
    let op = by_name("plane-sweep").unwrap();
    let fixed = serde_json::json!({"depth_bins": {"count": 3}});
    let mut seen = 0;
    let r = run_check(
        "plane-sweep",
        &CheckOptions {
            profile: Some(liga_ref::profile::Profile::Upstream),
            params: Some(fixed),
            random: 30,
            sizes: Sizes { scale: 2 },
            ..CheckOptions::default()
        },
        |p, x| {
            assert_eq!(p["profile"], "upstream");
            assert_eq!(p["depth_bins"]["count"], 3);
            seen += 1;
            op.run(p, x, "oracle")
        },
    );
    assert!(r.passed(), "{}", r.render());
    assert!(seen >= 30);
}

#[test]
fn float32_results_fail_in_f64_mode_and_pass_in_f32_mode() {
    let op = by_name("plane-sweep").unwrap();
    let f32_oracle = |p: &serde_json::Value, x: &TensorMap| op.run(p, x, "o").map(rounded);
    let r = run_check(
        "plane-sweep",
        &options(Precision::F64, true, 50, 0),
        f32_oracle,
    );
    assert!(!r.passed());
    let r = run_check(
        "plane-sweep",
        &options(Precision::F32, true, 50, 0),
        f32_oracle,
    );
    assert!(r.passed(), "{}", r.render());
    assert!(check(
        "plane-sweep",
        &mut |_: &serde_json::Value, _: &TensorMap| Ok(TensorMap::new()),
        &CheckOptions {
            precision: Precision::F32,
            tolerance_scale: 10.0,
            ..CheckOptions::default()
        }
    )
    .is_err());
}

/// Issue 21, "for every op": depth-metrics is judged in float32 mode like every other op.
/// Its results are counts, decisions and order statistics; float32 judging is its model
/// (`spec/depth_loss.md`, "Float32 error model (the metrics)"): counts and the counted
/// flag exact unless a validity flips, medians within the largest error of their set,
/// fractions within one rounding, and the pixels whose validity or threshold float32 can
/// flip exempt. A float32 evaluation (inputs and limits rounded, results rounded)
/// passes; the other profile's median rule fails in the golden and the random cases,
/// and the random failure is shrunk.
#[test]
fn depth_metrics_is_judged_in_float32_mode() {
    let op = by_name("depth-metrics").unwrap();
    let f32_eval = |p: &serde_json::Value, x: &TensorMap| {
        let mut p = p.clone();
        for k in ["valid_min", "valid_max"] {
            p[k] = serde_json::json!(p[k].as_f64().unwrap() as f32 as f64);
        }
        let x: TensorMap = x
            .iter()
            .map(|(k, v)| (k.clone(), v.mapv(|t| t as f32 as f64)))
            .collect();
        op.run(&p, &x, "float32 evaluation").map(rounded)
    };
    let r = run_check(
        "depth-metrics",
        &options(Precision::F32, true, 200, 5),
        f32_eval,
    );
    assert!(r.passed(), "{}", r.render());
    assert_eq!(r.random_cases, 200);
    let golden = r.golden.as_ref().unwrap();
    assert!(golden.all_passed());

    let other_rule = |p: &serde_json::Value, x: &TensorMap| {
        let mut p = p.clone();
        let flipped = match p["median"].as_str().unwrap() {
            "mean" => "lower",
            _ => "mean",
        };
        p["median"] = serde_json::json!(flipped);
        op.run(&p, x, "other median rule").map(rounded)
    };
    let r = run_check(
        "depth-metrics",
        &options(Precision::F32, true, 200, 5),
        other_rule,
    );
    assert!(!r.passed());
    assert!(!r.golden.as_ref().unwrap().all_passed(), "{}", r.render());
    let f = r.failure.as_ref().expect("a random case fails");
    assert!(f.size() <= 64, "not small: {}", r.render());
    assert!(r.render().contains("median"), "{}", r.render());
}
