//! Unit tests of `liga_ref::imitation::adapter` (src/imitation/adapter.rs).

use liga_ref::imitation::adapter::*;
use ndarray::{arr1, arr2};
use ndarray::{ArrayD, IxDyn};

#[test]
fn rejects_bad_shapes_and_values() {
    let f = ArrayD::<f64>::zeros(IxDyn(&[1, 2, 3]));
    let w = arr2(&[[1.0, 2.0]]);
    let b = arr1(&[0.0]);
    assert!(forward(f.view(), w.view(), b.view(), false).is_err());
    let f = ArrayD::<f64>::zeros(IxDyn(&[1, 3, 2, 2]));
    let err = forward(f.view(), w.view(), b.view(), false).unwrap_err();
    assert!(err.to_string().contains("weight"), "{err}");
    let mut f = ArrayD::<f64>::zeros(IxDyn(&[1, 2, 2, 2]));
    f[[0, 1, 1, 0]] = f64::NAN;
    let err = forward(f.view(), w.view(), b.view(), false).unwrap_err();
    assert!(err.to_string().contains("[0, 1, 1, 0]"), "{err}");
    let f = ArrayD::<f64>::zeros(IxDyn(&[1, 2, 2, 2]));
    let b2 = arr1(&[0.0, 1.0]);
    assert!(forward(f.view(), w.view(), b2.view(), false).is_err());
}

#[test]
fn relu_gradient_is_zero_at_exactly_zero() {
    // z = 1·1 + (−1)·1 + 0 = 0 exactly.
    let f = ArrayD::from_shape_vec(IxDyn(&[1, 2, 1, 1]), vec![1.0, 1.0]).unwrap();
    let w = arr2(&[[1.0, -1.0]]);
    let b = arr1(&[0.0]);
    let d = ArrayD::from_elem(IxDyn(&[1, 1, 1, 1]), 1.0);
    let g = backward(f.view(), w.view(), b.view(), true, d.view()).unwrap();
    assert!(g.d_feature.iter().all(|&v| v == 0.0));
    assert_eq!(g.d_bias[0], 0.0);
    let g = backward(f.view(), w.view(), b.view(), false, d.view()).unwrap();
    assert_eq!(g.d_bias[0], 1.0);
}
