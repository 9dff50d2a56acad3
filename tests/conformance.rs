//! The conformance harness used as a downstream crate would: the plane-sweep variants of
//! `examples/conformance_plane_sweep.rs` checked against the golden cases and against
//! the oracle on random cases; the broken one must be caught and shrunk.

#[path = "../examples/conformance_plane_sweep.rs"]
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
