//! Unit tests of `liga_ref::common::gradcheck` (src/common/gradcheck.rs).

use liga_ref::common::gradcheck::*;

/// f(x) = (x0², x0·x1): Jᵀ g = (2 x0 g0 + x1 g1, x0 g1).
fn toy_forward(x: &[f64]) -> Vec<f64> {
    vec![x[0] * x[0], x[0] * x[1]]
}
fn toy_backward(x: &[f64], g: &[f64]) -> Vec<f64> {
    vec![2.0 * x[0] * g[0] + x[1] * g[1], x[0] * g[1]]
}

#[test]
fn a_correct_gradient_passes() {
    let x = [0.7, -1.3];
    let g = [0.4, 2.0];
    let blocks = Blocks::single("x", &[2]);
    let report = check_gradient(
        "toy",
        |p| dot(&toy_forward(p), &g),
        &x,
        &toy_backward(&x, &g),
        &blocks,
        &FiniteDifference::default(),
    )
    .unwrap();
    assert_eq!(report.checked, 2);
}

#[test]
fn a_wrong_gradient_fails_and_names_the_element() {
    let x = [0.7, -1.3];
    let g = [0.4, 2.0];
    let mut wrong = toy_backward(&x, &g);
    wrong[1] += 1e-3;
    let blocks = Blocks::new(&[("a", &[1]), ("b", &[1])]);
    let err = check_gradient(
        "toy",
        |p| dot(&toy_forward(p), &g),
        &x,
        &wrong,
        &blocks,
        &FiniteDifference::default(),
    )
    .unwrap_err();
    assert!(err.message.contains("b[0]"), "{err}");
}

#[test]
fn a_nan_gradient_fails() {
    let x = [0.7, -1.3];
    let g = [0.4, 2.0];
    let mut wrong = toy_backward(&x, &g);
    wrong[0] = f64::NAN;
    let blocks = Blocks::single("x", &[2]);
    assert!(check_gradient(
        "toy",
        |p| dot(&toy_forward(p), &g),
        &x,
        &wrong,
        &blocks,
        &FiniteDifference::default()
    )
    .is_err());
}

#[test]
fn adjoint_detects_a_wrong_transpose() {
    let x = [0.7, -1.3];
    let u = [0.3, 0.9];
    let v = [-1.1, 0.5];
    let j_u = jvp_by_central_difference(toy_forward, &x, &u, 1e-6);
    let tol = Tolerance::new(1e-9, 1e-7);
    check_adjoint("toy", &j_u, &v, &u, &toy_backward(&x, &v), tol).unwrap();
    let mut wrong = toy_backward(&x, &v);
    wrong[0] *= 1.001;
    assert!(check_adjoint("toy", &j_u, &v, &u, &wrong, tol).is_err());
}

#[test]
fn unravel_is_row_major() {
    assert_eq!(unravel(0, &[2, 3, 4]), vec![0, 0, 0]);
    assert_eq!(unravel(5, &[2, 3, 4]), vec![0, 1, 1]);
    assert_eq!(unravel(23, &[2, 3, 4]), vec![1, 2, 3]);
    let b = Blocks::new(&[("p", &[2, 2]), ("q", &[3])]);
    assert_eq!(b.locate(3), "p[1, 1]");
    assert_eq!(b.locate(4), "q[0]");
}

#[test]
fn subset_selection_covers_both_ends() {
    assert_eq!(selected_elements(10, Some(3)), vec![0, 4, 9]);
    assert_eq!(selected_elements(3, Some(10)), vec![0, 1, 2]);
    assert_eq!(selected_elements(4, None), vec![0, 1, 2, 3]);
}
