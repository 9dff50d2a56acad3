//! Unit tests of `liga_ref::head2d::anchors` (src/head2d/anchors.rs).

use liga_ref::head2d::anchors::*;
use liga_ref::profile::Profile;

#[test]
fn paper_profile_sides_are_32_to_512_on_cell_centres() {
    let a = generate(&AnchorParams::for_profile(Profile::Paper)).unwrap();
    let mut start = 0;
    for (l, &n) in a.num_level.iter().enumerate() {
        let b = a.boxes[start];
        assert_eq!(b[2] - b[0], 32.0 * f64::powi(2.0, l as i32));
        let s = 4.0 * f64::powi(2.0, l as i32);
        assert_eq!((b[0] + b[2]) / 2.0, 0.5 * s);
        start += n;
    }
}

#[test]
fn zero_stride_is_an_error() {
    let mut p = AnchorParams::for_profile(Profile::Upstream);
    p.strides[2] = 0;
    assert!(generate(&p).unwrap_err().to_string().contains("strides[2]"));
}
