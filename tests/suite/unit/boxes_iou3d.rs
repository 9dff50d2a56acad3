//! Unit tests of `liga_ref::boxes::iou3d` (src/boxes/iou3d.rs).

use liga_ref::boxes::iou3d::*;
use liga_ref::boxes::Box3d;
use liga_ref::profile::Profile;

fn bx(a: [f64; 7]) -> Box3d {
    Box3d::from_array(a)
}

#[test]
fn identical_is_exactly_one() {
    let p = Iou3dParams::for_profile(Profile::Paper);
    for h in [0.0, 0.3, 1.0, -2.9, 3.1, 100.0] {
        let b = bx([12.3, -4.5, -0.7, 3.9, 1.6, 1.56, h]);
        let d = iou_pair(&p, &b, &b);
        assert_eq!(d.iou, 1.0, "heading {h}");
        assert!(d.nondifferentiable);
    }
}

#[test]
fn axis_aligned_values() {
    let p = Iou3dParams::for_profile(Profile::Paper);
    let a = bx([0.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0]);
    let b = bx([1.0, 1.0, 0.0, 2.0, 2.0, 2.0, 0.0]);
    let d = iou_pair(&p, &a, &b);
    assert!((d.bev_overlap - 1.0).abs() < 1e-15);
    assert!((d.iou - 2.0 / 14.0).abs() < 1e-15);
    let far = bx([5.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0]);
    assert_eq!(iou_pair(&p, &a, &far).iou, 0.0);
}

#[test]
fn square_rotated_45_inside_circle() {
    // Unit-half-width square and the same square rotated 45°: overlap is the regular
    // octagon of area 8 (√2 − 1) · 1² ... for half-width 1: 8(√2 − 1).
    let a = bx([0.0, 0.0, 0.0, 2.0, 2.0, 1.0, 0.0]);
    let b = bx([0.0, 0.0, 0.0, 2.0, 2.0, 1.0, core::f64::consts::FRAC_PI_4]);
    let area = bev_overlap(&a, &b);
    let want = 8.0 * (core::f64::consts::SQRT_2 - 1.0);
    assert!((area - want).abs() < 1e-14, "{area} vs {want}");
}

#[test]
fn errors_name_the_box() {
    let p = Iou3dParams::for_profile(Profile::Paper);
    let good = bx([0.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0]);
    let bad = bx([0.0, 0.0, 0.0, 2.0, -2.0, 2.0, 0.0]);
    let e = iou_pairwise(&p, &[good], &[good, bad])
        .unwrap_err()
        .to_string();
    assert!(e.contains("boxes_b[1].dy"), "{e}");
    assert!(iou_elementwise(&p, &[good], &[good, good]).is_err());
}
