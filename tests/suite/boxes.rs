//! Box forms: round-trip properties of the conversions (spec/conventions.md, "Boxes").

use liga_ref::boxes::{Box3d, CameraBox, KittiLabel};
use proptest::prelude::*;

/// Each way adds once (`ry + π/2`, `−y + h/2`): at most 2 ulp of `max(|v|, 2)` per field.
fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 2.0 * f64::EPSILON * a.abs().max(2.0)
}

fn arb7() -> impl Strategy<Value = [f64; 7]> {
    (
        -80.0..80.0f64,
        -5.0..5.0f64,
        -80.0..80.0f64,
        0.01..10.0f64,
        0.01..10.0f64,
        0.01..10.0f64,
        -7.0..7.0f64,
    )
        .prop_map(|(a, b, c, d, e, f, g)| [a, b, c, d, e, f, g])
}

proptest! {
    #[test]
    fn lidar_kitti_lidar(v in arb7()) {
        let b = Box3d::from_array(v);
        let back = Box3d::from_kitti(&b.to_kitti()).to_array();
        for k in 0..7 { prop_assert!(close(v[k], back[k]), "field {k}: {} vs {}", v[k], back[k]); }
    }

    #[test]
    fn kitti_lidar_kitti(v in arb7()) {
        // As a label: h, w, l, x, y, z, ry (sizes positive).
        let k = KittiLabel::from_array([v[3], v[4], v[5], v[0], v[1], v[2], v[6]]);
        let back = Box3d::from_kitti(&k).to_kitti().to_array();
        let orig = k.to_array();
        for i in 0..7 { prop_assert!(close(orig[i], back[i]), "field {i}: {} vs {}", orig[i], back[i]); }
    }

    #[test]
    fn camera_lidar_camera(v in arb7()) {
        let c = CameraBox::from_array([v[0], v[1], v[2], v[3], v[4], v[5], v[6]]);
        let back = Box3d::from_camera(&c).to_camera().to_array();
        let orig = c.to_array();
        for i in 0..7 { prop_assert!(close(orig[i], back[i]), "field {i}: {} vs {}", orig[i], back[i]); }
        // The camera form is a bit-exact reordering of the KITTI label.
        prop_assert_eq!(CameraBox::from_kitti(&c.to_kitti()), c);
    }

    #[test]
    fn corners_inside_closed_and_centre_inside(v in arb7()) {
        let b = Box3d::from_array(v);
        prop_assert!(b.contains_bev_point(b.x, b.y));
        // Points just outside the middle of each edge (by 1e-6 of the size) are outside.
        let (s, c) = (libm::sin(b.heading), libm::cos(b.heading));
        for (u, w) in [(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)] {
            let (lu, lv) = (u * b.dx / 2.0 * (1.0 + 1e-6), w * b.dy / 2.0 * (1.0 + 1e-6));
            let (px, py) = (b.x + lu * c - lv * s, b.y + lu * s + lv * c);
            prop_assert!(!b.contains_bev_point(px, py));
        }
    }
}
