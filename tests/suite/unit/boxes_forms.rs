//! Unit tests of `liga_ref::boxes::forms` (src/boxes/forms.rs).

use liga_ref::boxes::forms::*;

fn sample() -> Box3d {
    Box3d::from_array([10.5, -3.25, -0.9, 3.9, 1.6, 1.56, 0.3])
}

/// `|a − b| <= k ulp(scale)`: the round trips add and subtract once each way.
fn close(a: f64, b: f64, scale: f64) -> bool {
    (a - b).abs() <= 2.0 * f64::EPSILON * scale.abs().max(1.0)
}

#[test]
fn kitti_round_trip() {
    let b = sample();
    let k = b.to_kitti();
    let back = Box3d::from_kitti(&k);
    for (u, v) in b.to_array().iter().zip(back.to_array()) {
        assert!(close(*u, v, 4.0), "{u} vs {v}");
    }
    let k2 = Box3d::from_kitti(&k).to_kitti();
    for (u, v) in k.to_array().iter().zip(k2.to_array()) {
        assert!(close(*u, v, 4.0), "{u} vs {v}");
    }
}

#[test]
fn kitti_to_lidar_known_values() {
    // A car 10 m ahead of the camera, 2 m right, bottom 1.7 m below, facing the
    // camera's x axis (ry = 0): LiDAR heading −π/2 (facing −y, i.e. right).
    let k = KittiLabel::from_array([1.5, 1.6, 3.9, 2.0, 1.7, 10.0, 0.0]);
    let b = Box3d::from_kitti(&k);
    assert_eq!(
        b.to_array(),
        [10.0, -2.0, -0.95, 3.9, 1.6, 1.5, -HEADING_OFFSET]
    );
}

#[test]
fn camera_is_a_reordering() {
    let k = KittiLabel::from_array([1.5, 1.6, 3.9, 2.0, 1.7, 10.0, 0.25]);
    let c = CameraBox::from_kitti(&k);
    assert_eq!(c.to_array(), [2.0, 1.7, 10.0, 1.6, 3.9, 1.5, 0.25]);
    assert_eq!(c.to_kitti(), k);
    assert_eq!(Box3d::from_camera(&c), Box3d::from_kitti(&k));
}

#[test]
fn validation_names_box_and_field() {
    for (field, bad) in [(3usize, 0.0), (4, -1.0), (5, f64::NAN), (0, f64::INFINITY)] {
        let mut a = sample().to_array();
        a[field] = bad;
        let err = Box3d::from_array(a)
            .validate("pred[7]")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains(&format!("pred[7].{}", BOX_FIELDS[field])),
            "{err}"
        );
    }
    assert!(sample().validate("ok").is_ok());
}

#[test]
fn rows_shape_and_names() {
    let rows = ndarray::Array2::<f64>::zeros((2, 6));
    assert!(boxes_from_rows("gt", rows.view()).is_err());
    let mut rows = boxes_to_rows(&[sample(), sample()]);
    rows[[1, 5]] = 0.0;
    let err = boxes_from_rows("gt", rows.view()).unwrap_err().to_string();
    assert!(err.contains("gt[1].dz"), "{err}");
}

#[test]
fn corners_are_ccw_and_inside_closed() {
    let b = sample();
    let c = b.bev_corners();
    let mut area2 = 0.0;
    for i in 0..4 {
        let (p, q) = (c[i], c[(i + 1) % 4]);
        area2 += p[0] * q[1] - q[0] * p[1];
    }
    assert!((area2 / 2.0 - b.dx * b.dy).abs() < 1e-12);
    // Axis-aligned: corners exactly on the boundary count (closed rule).
    let a = Box3d::from_array([1.0, 2.0, 0.0, 4.0, 2.0, 1.0, 0.0]);
    for p in a.bev_corners() {
        assert!(a.contains_bev_point(p[0], p[1]));
    }
    assert!(a.contains_bev_point(1.0, 2.0));
    assert!(!a.contains_bev_point(3.0 + 1e-9, 2.0));
    assert!(!a.contains_bev_point(1.0, 3.0 + 1e-9));
    // Rotated by 90 degrees: the long side now along y.
    let r = Box3d::from_array([0.0, 0.0, 0.0, 4.0, 2.0, 1.0, HEADING_OFFSET]);
    assert!(r.contains_bev_point(0.0, 1.9));
    assert!(!r.contains_bev_point(1.9, 0.0));
}

#[test]
fn z_extent() {
    let b = sample();
    assert_eq!(b.z_top() - b.z_bottom(), b.dz);
}
