//! Unit tests of `liga_ref::volume::voxel_grid` (src/volume/voxel_grid.rs).

use liga_ref::profile::Profile;
use liga_ref::volume::voxel_grid::*;
use liga_ref::Error;
use nalgebra::{Matrix3x4, Point3, Vector4};

#[test]
fn frame_conversion_round_trips_and_matches_the_matrix() {
    let p = Point3::new(12.5, -3.25, 0.75);
    assert_eq!(camera_to_lidar(&lidar_to_camera(&p)), p);
    assert_eq!(lidar_to_camera(&camera_to_lidar(&p)), p);
    let m = lidar_to_camera_matrix() * p.coords;
    assert_eq!(lidar_to_camera(&p).coords, m);
    // Forward in LiDAR is forward in the camera; up is −y_cam; left is −x_cam.
    assert_eq!(
        lidar_to_camera(&Point3::new(1.0, 0.0, 0.0)),
        Point3::new(-0.0, -0.0, 1.0)
    );
}

#[test]
fn nalgebra_product_sums_rows_left_to_right() {
    let mut rng = liga_ref::rng::SeededRng::new(7);
    for _ in 0..200 {
        let m = Matrix3x4::from_fn(|_, _| rng.uniform(-800.0, 800.0));
        let p = Point3::new(
            rng.uniform(-30.0, 30.0),
            rng.uniform(-3.0, 3.0),
            rng.uniform(2.0, 60.0),
        );
        let h = m * Vector4::new(p.x, p.y, p.z, 1.0);
        for r in 0..3 {
            let explicit = m[(r, 0)] * p.x + m[(r, 1)] * p.y + m[(r, 2)] * p.z + m[(r, 3)];
            assert_eq!(h[r].to_bits(), explicit.to_bits());
        }
    }
}

#[test]
fn projection_round_trips() {
    let p2 = Matrix3x4::new(
        721.5377,
        0.0,
        609.5593,
        44.85728,
        0.0,
        721.5377,
        172.854,
        0.2163791,
        0.0,
        0.0,
        1.0,
        0.002745884,
    );
    let x = Point3::new(-4.3, 1.2, 23.9);
    let q = project(&p2, &x);
    let back = unproject(&p2, q.u, q.v, q.depth).unwrap();
    assert!((back - x).norm() < 1e-10, "{back} vs {x}");
}

#[test]
fn profile_grids_cover_the_documented_ranges() {
    let u = VoxelGrid::for_profile(Profile::Upstream);
    u.validate("grid").unwrap();
    assert!((u.centre_coordinate(0, 0) - 2.1).abs() < 1e-12);
    assert!((u.centre_coordinate(0, 287) - 59.5).abs() < 1e-12);
    assert!((u.centre_coordinate(1, 303) - 30.3).abs() < 1e-12);
    assert!((u.centre_coordinate(2, 19) - 0.9).abs() < 1e-12);
    let p = VoxelGrid::for_profile(Profile::Paper);
    p.validate("grid").unwrap();
    assert!((p.centre_coordinate(0, 299) - 29.9).abs() < 1e-12);
    assert!((p.centre_coordinate(2, 0) - 2.1).abs() < 1e-12);
    assert_eq!(p.layout_dims(), (288, 20, 300));
}

#[test]
fn behind_the_camera_is_an_error() {
    let grid = VoxelGrid {
        frame: Frame::Camera,
        origin: [0.0, 0.0, -1.0],
        voxel_size: [1.0, 1.0, 1.0],
        shape: [1, 1, 2],
    };
    let p = Matrix3x4::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0);
    assert!(matches!(
        project_grid(&grid, &p, "projection[0]"),
        Err(Error::Param { .. })
    ));
    let bad = VoxelGrid {
        voxel_size: [1.0, 0.0, 1.0],
        ..grid
    };
    assert!(bad.validate("grid").is_err());
}
