//! The voxel grid of Eq. 2, its frames, and the projection of voxel centres — paper
//! Sec. 3.1 ("Volume in 3D Space"); spec page `spec/voxel_resample.md`.
//!
//! "The 3D detection area is divided into small voxels of the same size. For each voxel,
//! we project its center (x, y, z) back into the stereo space using the feature
//! intrinsics K_F to obtain its reprojected pixel coordinate (u, v) and depth index
//! d⁻¹(z)." This module gives the centres, the two frames they may be expressed in
//! (the paper's camera frame, the authors' "pseudo-LiDAR" frame) with the conversion and
//! its inverse, and the projection with a 3 × 4 matrix:
//!
//! ```text
//! centre(i, j, k) = origin + ((i, j, k) + 0.5) ⊙ voxel_size          (grid frame)
//! (x, y, z)_cam   = (−y, −z, x)_lidar,   (x, y, z)_lidar = (z, −x, −y)_cam
//! h = P · (x, y, z, 1)ᵀ_cam,   u = h₀ / h₂,   v = h₁ / h₂,   depth = z_cam
//! ```
//!
//! The depth used for the depth index is the camera-frame `z`, not the homogeneous
//! `h₂` (they differ when `P[2, 3] ≠ 0`, as in KITTI's P2): that is what the paper's
//! `d⁻¹(z)` and the authors' code (`liga_backbone.py`, `forward`) both use.
//!
//! Layout: a volume over the grid is `(N, C, n_z, n_y, n_x)` in the grid's own frame,
//! `x` fastest; voxel `(i, j, k)` is at flat offset `(k · n_y + j) · n_x + i`.

use nalgebra::{Matrix3, Matrix3x4, Point3, Vector4};
use serde::{Deserialize, Serialize};

use crate::profile::Profile;
use crate::{Error, Result};

/// The frame voxel centres are expressed in.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Frame {
    /// KITTI rectified camera frame: x right, y down, z forward (the paper).
    Camera,
    /// The authors' pseudo-LiDAR frame: x forward, y left, z up.
    Lidar,
}

/// `(x, y, z)_cam = (−y, −z, x)_lidar`, as a signed permutation (exact, no arithmetic
/// beyond negation).
pub fn lidar_to_camera(p: &Point3<f64>) -> Point3<f64> {
    Point3::new(-p.y, -p.z, p.x)
}

/// The inverse of [`lidar_to_camera`]: `(x, y, z)_lidar = (z, −x, −y)_cam`.
pub fn camera_to_lidar(p: &Point3<f64>) -> Point3<f64> {
    Point3::new(p.z, -p.x, -p.y)
}

/// The rotation matrix `R` with `p_cam = R · p_lidar` (for readers and tests; the
/// functions above apply it without rounding).
pub fn lidar_to_camera_matrix() -> Matrix3<f64> {
    Matrix3::new(0.0, -1.0, 0.0, 0.0, 0.0, -1.0, 1.0, 0.0, 0.0)
}

/// An axis-aligned grid of voxels in `frame`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VoxelGrid {
    /// The frame `origin` and the axes are expressed in.
    pub frame: Frame,
    /// The lower corner `(x_min, y_min, z_min)` of the detection area, metres.
    pub origin: [f64; 3],
    /// The voxel size along x, y, z, metres.
    pub voxel_size: [f64; 3],
    /// `(n_x, n_y, n_z)`: voxels along each axis.
    pub shape: [usize; 3],
}

impl VoxelGrid {
    /// Each profile's grid at the paper's size.
    ///
    /// * Paper (Sec. 4, "Implementation details"): camera frame, X in [−30, 30] m,
    ///   Y in [−1, 3] m, Z in [2, 59.6] m, voxels of 0.2 m: 300 × 20 × 288.
    /// * Upstream (`POINT_CLOUD_RANGE` [2, −30.4, −3, 59.6, 30.4, 1], voxel size 0.2 m):
    ///   LiDAR frame, 288 × 304 × 20.
    pub fn for_profile(profile: Profile) -> Self {
        match profile {
            Profile::Paper => VoxelGrid {
                frame: Frame::Camera,
                origin: [-30.0, -1.0, 2.0],
                voxel_size: [0.2, 0.2, 0.2],
                shape: [300, 20, 288],
            },
            Profile::Upstream => VoxelGrid {
                frame: Frame::Lidar,
                origin: [2.0, -30.4, -3.0],
                voxel_size: [0.2, 0.2, 0.2],
                shape: [288, 304, 20],
            },
        }
    }

    /// Checks the fields: origin in `[−1e6, 1e6]` m, sizes in `(0, 1e6]` m, every
    /// extent >= 1.
    pub fn validate(&self, field: &str) -> Result<()> {
        let max = crate::domain::MAX_EXTENT;
        for axis in 0..3 {
            let name = ["x", "y", "z"][axis];
            crate::domain::closed(
                &format!("{field}.origin[{axis}]"),
                self.origin[axis],
                -max,
                max,
            )?;
            crate::domain::positive_at_most(
                &format!("{field}.voxel_size[{axis}]"),
                self.voxel_size[axis],
                max,
            )?;
            if self.shape[axis] == 0 {
                return Err(Error::param(
                    format!("{field}.shape[{axis}]"),
                    format!("n_{name} must be at least 1"),
                ));
            }
        }
        Ok(())
    }

    /// Number of voxels `n_x · n_y · n_z`.
    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }

    /// Whether the grid has no voxel (never after [`VoxelGrid::validate`]).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The bird's-eye-view grid `[n_y, n_x]` in the LiDAR frame (`x` forward, `y` left):
    /// the grid's cells seen from above. Camera frame: `n_y` = the camera-x extent
    /// (`y_lidar = −x_cam`) and `n_x` = the camera-z extent; LiDAR frame: `shape[1]`,
    /// `shape[0]`. Paper 300 × 288, upstream 304 × 288: the one BEV grid per profile
    /// that anchors, the imitation mask and paper-size examples share
    /// (`spec/conventions.md`, "One BEV grid per profile").
    pub fn bev_shape(&self) -> [usize; 2] {
        match self.frame {
            Frame::Camera => [self.shape[0], self.shape[2]],
            Frame::Lidar => [self.shape[1], self.shape[0]],
        }
    }

    /// The volume extents in layout order, `(n_z, n_y, n_x)`.
    pub fn layout_dims(&self) -> (usize, usize, usize) {
        (self.shape[2], self.shape[1], self.shape[0])
    }

    /// The centre coordinate along `axis` of voxel index `i`:
    /// `origin[axis] + (i + 0.5) · voxel_size[axis]`, one rounding after the product and
    /// one after the sum. (PyTorch's `linspace`, used upstream, can differ by an ulp.)
    pub fn centre_coordinate(&self, axis: usize, i: usize) -> f64 {
        self.origin[axis] + (i as f64 + 0.5) * self.voxel_size[axis]
    }

    /// The centre of voxel `(i, j, k)` in the grid's frame.
    pub fn centre(&self, i: usize, j: usize, k: usize) -> Point3<f64> {
        Point3::new(
            self.centre_coordinate(0, i),
            self.centre_coordinate(1, j),
            self.centre_coordinate(2, k),
        )
    }

    /// The centre of voxel `(i, j, k)` in the camera frame.
    pub fn centre_camera(&self, i: usize, j: usize, k: usize) -> Point3<f64> {
        let p = self.centre(i, j, k);
        match self.frame {
            Frame::Camera => p,
            Frame::Lidar => lidar_to_camera(&p),
        }
    }
}

/// A voxel centre seen through a 3 × 4 projection.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Projected {
    /// Column, in the projection's pixel units: `h₀ / h₂`.
    pub u: f64,
    /// Row: `h₁ / h₂`.
    pub v: f64,
    /// Camera-frame depth `z_cam`, metres (not `h₂`).
    pub depth: f64,
    /// The homogeneous third coordinate `h₂` (must be > 0 for a point in front).
    pub h2: f64,
}

/// Projects a camera-frame point with `projection` (`P`, 3 × 4).
///
/// `h = P · (x, y, z, 1)ᵀ` by nalgebra's matrix–vector product, which sums the four
/// terms of each row left to right without fusing (checked bit for bit by a test).
///
/// ```
/// use liga_ref::voxel_grid::project;
/// use nalgebra::{Matrix3x4, Point3};
/// let p = Matrix3x4::new(100.0, 0.0, 50.0, 0.0, 0.0, 100.0, 20.0, 0.0, 0.0, 0.0, 1.0, 0.0);
/// let q = project(&p, &Point3::new(1.0, -0.5, 10.0));
/// assert_eq!((q.u, q.v, q.depth), (60.0, 15.0, 10.0));
/// ```
pub fn project(projection: &Matrix3x4<f64>, p_cam: &Point3<f64>) -> Projected {
    let h = projection * Vector4::new(p_cam.x, p_cam.y, p_cam.z, 1.0);
    Projected {
        u: h[0] / h[2],
        v: h[1] / h[2],
        depth: p_cam.z,
        h2: h[2],
    }
}

/// Projects every voxel centre of `grid` with `projection`, in layout order
/// `(k, j, i)` (x fastest). Errors if a centre has `h₂ <= 0` (behind the camera: Eq. 2
/// is not defined there); `field` names the projection in the error.
pub fn project_grid(
    grid: &VoxelGrid,
    projection: &Matrix3x4<f64>,
    field: &str,
) -> Result<Vec<Projected>> {
    let (n_z, n_y, n_x) = grid.layout_dims();
    let mut out = Vec::with_capacity(grid.len());
    for k in 0..n_z {
        for j in 0..n_y {
            for i in 0..n_x {
                let q = project(projection, &grid.centre_camera(i, j, k));
                if !(q.h2 > 0.0 && q.u.is_finite() && q.v.is_finite()) {
                    return Err(Error::param(
                        field.to_string(),
                        format!(
                            "voxel (i, j, k) = ({i}, {j}, {k}) projects with h2 = {} (must be > 0: \
                             every voxel centre, placed by grid.origin and grid.voxel_size, must \
                             lie in front of the camera)",
                            q.h2
                        ),
                    ));
                }
                out.push(q);
            }
        }
    }
    Ok(out)
}

/// Back-projects image coordinates `(u, v)` at camera depth `z` through `projection`:
/// the inverse of [`project`] (solves the 3 × 3 system of the first three columns;
/// used by tests to check the round trip). Returns `None` if that block is singular.
pub fn unproject(projection: &Matrix3x4<f64>, u: f64, v: f64, depth: f64) -> Option<Point3<f64>> {
    // h = M p + t with h = h2 · (u, v, 1); the third row gives h2 = m3 · p + t3, and
    // p_z = depth is known. Solve for (p_x, p_y, h2):
    //   M[r,0] p_x + M[r,1] p_y − c_r h2 = −M[r,2] depth − t_r,  c = (u, v, 1).
    let c = [u, v, 1.0];
    let a = Matrix3::from_fn(|r, col| match col {
        0 => projection[(r, 0)],
        1 => projection[(r, 1)],
        _ => -c[r],
    });
    let b = nalgebra::Vector3::from_fn(|r, _| -projection[(r, 2)] * depth - projection[(r, 3)]);
    let s = a.lu().solve(&b)?;
    Some(Point3::new(s[0], s[1], depth))
}
