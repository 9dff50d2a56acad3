//! Unit tests of `liga_ref::boxes::iou3d::exact` (src/boxes/iou3d/exact.rs).

use core::cmp::Ordering;
use liga_ref::boxes::iou3d::exact::*;

#[test]
fn exact_sign_sees_what_rounding_hides() {
    // 1e16 + 1 − 1e16 rounds to 0 (or 2) in f64; the exact sum is 1.
    assert_eq!(exact_sum_sign(&[1e16, 1.0, -1e16]), Some(Ordering::Greater));
    // The f64 values 0.1 + 0.2 exceed the f64 value 0.3 by 2.8e-17.
    assert_eq!(exact_sum_sign(&[0.1, 0.2, -0.3]), Some(Ordering::Greater));
    assert_eq!(exact_sum_sign(&[0.5, 0.25, -0.75]), Some(Ordering::Equal));
    assert_eq!(exact_sum_sign(&[]), Some(Ordering::Equal));
    assert_eq!(exact_sum_sign(&[f64::MAX, f64::MAX]), None);
}

#[test]
fn axis_rules() {
    // a = [−1, 1], b = [0, 2]: a bounds the bottom, b the top... b's top is 2 > 1.
    let ax = Axis::exact(0.0, 2.0, 1.0, 2.0);
    assert!(ax.top_a && !ax.bottom_a && ax.arg == Ordering::Greater && !ax.tie);
    // Touching: b = [1, 3].
    let ax = Axis::exact(0.0, 2.0, 2.0, 2.0);
    assert_eq!(ax.arg, Ordering::Equal);
    // Tied tops: b = [0, 1].
    let ax = Axis::exact(0.0, 2.0, 0.5, 1.0);
    assert!(ax.tie && ax.top_a && !ax.bottom_a);
    // Separated.
    assert_eq!(Axis::exact(0.0, 2.0, 5.0, 2.0).arg, Ordering::Less);
}
