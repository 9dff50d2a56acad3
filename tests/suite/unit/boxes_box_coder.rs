//! Unit tests of `liga_ref::boxes::box_coder` (src/boxes/box_coder.rs).

use liga_ref::boxes::box_coder::*;
use liga_ref::boxes::Box3d;
use liga_ref::profile::Profile;

#[test]
fn limit_period_range_and_kink() {
    let pi = core::f64::consts::PI;
    assert_eq!(limit_period(0.0, 0.5, ANGLE_PERIOD), 0.0);
    // π itself wraps to −π: [−π, π).
    assert!((limit_period(pi, 0.5, ANGLE_PERIOD) + pi).abs() < 1e-15);
    assert!((limit_period(-pi, 0.5, ANGLE_PERIOD) + pi).abs() < 1e-15);
    assert!((limit_period(3.0 * pi / 2.0, 0.5, ANGLE_PERIOD) + pi / 2.0).abs() < 1e-15);
}

#[test]
fn paper_codes_match_eq_s1_by_hand() {
    let p = BoxCoderParams::for_profile(Profile::Paper);
    let a = Box3d::from_kitti(&liga_ref::boxes::KittiLabel::from_array([
        1.56, 1.6, 3.9, 1.0, 1.78, 20.0, 0.0,
    ]));
    let g = Box3d::from_kitti(&liga_ref::boxes::KittiLabel::from_array([
        1.5, 1.7, 4.2, 1.5, 1.70, 21.0, 0.3,
    ]));
    let t = encode_one(&p, &g, &a);
    let d_a = (3.9f64 * 3.9 + 1.6 * 1.6).sqrt();
    let (ac, gc) = (a.to_camera(), g.to_camera());
    let want = [
        (gc.x - ac.x) / d_a,
        (gc.y - ac.y) / ac.h,
        (gc.z - ac.z) / d_a,
        libm::log(gc.w / ac.w),
        libm::log(gc.l / ac.l),
        libm::log(gc.h / ac.h),
        gc.theta - ac.theta,
    ];
    for k in 0..7 {
        assert!(
            (t[k] - want[k]).abs() < 1e-14,
            "{k}: {} vs {}",
            t[k],
            want[k]
        );
    }
    // The camera residuals of x and z are the LiDAR −y and x residuals.
    let u = encode_one(&BoxCoderParams::for_profile(Profile::Upstream), &g, &a);
    assert!((t[2] - u[0]).abs() < 1e-14 && (t[0] + u[1]).abs() < 1e-14);
}

#[test]
fn size_floor_acts_below_1e5() {
    let p = BoxCoderParams::for_profile(Profile::Upstream);
    let a = Box3d::from_array([0.0, 0.0, 0.0, 2.0, 1.0, 1.0, 0.0]);
    let g = Box3d::from_array([0.0, 0.0, 0.0, 1e-7, 1.0, 1.0, 0.0]);
    let t = encode_one(&p, &g, &a);
    assert_eq!(t[3], libm::log(1e-5 / 2.0));
    let d = encode_one_backward(&p, &g, &a, &[1.0; 7]);
    assert_eq!(d[3], 0.0);
}
