//! Unit tests of `liga_ref::volume::bev` (src/volume/bev.rs).

use liga_ref::profile::Profile;
use liga_ref::volume::bev::*;
use liga_ref::Error;
use ndarray::Array5;

#[test]
fn vertical_axis_three_and_four_merge_the_right_axis() {
    let v = Array5::from_shape_fn((1, 1, 2, 4, 3), |(_, _, a, b, c)| {
        (100 * a + 10 * b + c) as f64
    });
    let p3 = BevParams {
        profile: Profile::Paper,
        vertical_axis: 3,
        factor: 2,
    };
    let out = forward(v.view(), &p3).unwrap();
    assert_eq!(out.shape(), &[1, 2, 2, 3]);
    assert_eq!(out[[0, 1, 1, 2]], 100.0 + 25.0 + 2.0);
    let p4 = BevParams {
        profile: Profile::Paper,
        vertical_axis: 4,
        factor: 3,
    };
    let out = forward(v.view(), &p4).unwrap();
    assert_eq!(out.shape(), &[1, 1, 2, 4]);
    assert_eq!(out[[0, 0, 1, 3]], 100.0 + 30.0 + 1.0);
    let d = backward(v.view(), &p4, ndarray::Array4::ones((1, 1, 2, 4)).view()).unwrap();
    assert_eq!(d[[0, 0, 1, 3, 2]], 1.0 / 3.0);
}

#[test]
fn too_short_vertical_axis_is_an_error() {
    let v = Array5::<f64>::zeros((1, 1, 3, 2, 2));
    let p = BevParams {
        profile: Profile::Upstream,
        vertical_axis: 2,
        factor: 4,
    };
    assert!(matches!(forward(v.view(), &p), Err(Error::Shape { .. })));
    let p = BevParams {
        profile: Profile::Upstream,
        vertical_axis: 5,
        factor: 4,
    };
    assert!(matches!(forward(v.view(), &p), Err(Error::Param { .. })));
}
