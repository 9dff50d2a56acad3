//! Unit tests of `liga_ref::head2d::targets` (src/head2d/targets.rs).

use liga_ref::boxes::Box3d;
use liga_ref::head2d::targets::*;
use liga_ref::profile::Profile;
use nalgebra::Matrix3x4;

fn kitti_like() -> Matrix3x4<f64> {
    Matrix3x4::new(
        700.0, 0.0, 600.0, 40.0, 0.0, 700.0, 100.0, 0.2, 0.0, 0.0, 1.0, 0.003,
    )
}

#[test]
fn a_box_in_front_has_the_same_extent_by_corners_and_by_grid_when_divisions_agree() {
    // With P[2, 3] = 0 the two divisions agree, and for a box fully in front the grid's
    // extreme points are corners.
    let p = Matrix3x4::new(
        700.0, 0.0, 600.0, 0.0, 0.0, 700.0, 100.0, 0.0, 0.0, 0.0, 1.0, 0.0,
    );
    let b = Box3d::from_array([15.0, 1.0, -0.8, 3.9, 1.6, 1.5, 0.3]);
    let mut paper = TargetParams::for_profile(Profile::Paper);
    paper.image_size = [4000, 4000];
    let mut up = TargetParams::for_profile(Profile::Upstream);
    up.image_size = [4000, 4000];
    let a = target_of_box(&paper, &p, &b, "b").unwrap();
    let g = target_of_box(&up, &p, &b, "b").unwrap();
    for d in 0..4 {
        assert!((a.bbox[d] - g.bbox[d]).abs() < 1e-9, "{d}: {a:?} {g:?}");
    }
    assert!(!a.partly_behind && !a.clipped && !a.degenerate);
}

#[test]
fn a_centre_behind_the_camera_is_an_error_naming_the_box() {
    let b = Box3d::from_array([-3.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0]);
    for profile in Profile::ALL {
        let err = targets(&TargetParams::for_profile(profile), &kitti_like(), &[b])
            .unwrap_err()
            .to_string();
        assert!(err.contains("gt_boxes[0]"), "{err}");
    }
}
