//! Unit tests of `liga_ref::suite::verify` (src/suite/verify.rs).

use liga_ref::gradcheck::Tolerance;
use liga_ref::suite::verify::*;
use ndarray::arr1;

#[test]
fn compare_tensor_finds_the_worst_element() {
    let e = arr1(&[1.0, 2.0, 0.0, f64::NAN]).into_dyn();
    let g = arr1(&[1.0, 2.5, 0.0, f64::NAN]).into_dyn();
    let c = compare_tensor("t", &e, &g, Tolerance::new(1e-12, 1e-12));
    assert!(!c.passed);
    assert_eq!(c.failed_elements, 1);
    assert_eq!(c.worst.unwrap().index, vec![1]);
    assert_eq!(c.max_abs, 0.5);
    assert_eq!(c.max_rel, 0.25);
}

#[test]
fn nan_must_match_nan_and_finite_must_not_be_nan() {
    let e = arr1(&[f64::NAN, 1.0]).into_dyn();
    assert!(
        !compare_tensor(
            "t",
            &e,
            &arr1(&[0.0, 1.0]).into_dyn(),
            Tolerance::new(1.0, 1.0)
        )
        .passed
    );
    assert!(
        !compare_tensor(
            "t",
            &e,
            &arr1(&[f64::NAN, f64::NAN]).into_dyn(),
            Tolerance::new(1.0, 1.0)
        )
        .passed
    );
    assert!(
        compare_tensor(
            "t",
            &e,
            &arr1(&[f64::NAN, 1.5]).into_dyn(),
            Tolerance::new(1.0, 0.0)
        )
        .passed
    );
}

#[test]
fn shape_mismatch_is_a_problem_not_a_pass() {
    let e = arr1(&[1.0, 2.0]).into_dyn();
    let g = arr1(&[1.0]).into_dyn();
    let c = compare_tensor("t", &e, &g, Tolerance::new(1.0, 1.0));
    assert!(!c.passed);
    assert!(c.problem.is_some());
}
