//! The 2D head's targets from the 3D ground truth — paper Sec. 3.3 ("2D detection head
//! should predict high scores around re-projected 3D object centers"); spec page
//! `spec/head2d.md`, section "targets-2d".
//!
//! For each 3D box (canonical LiDAR form, [`crate::boxes::Box3d`]) and the 3 × 4 camera
//! projection `P`, the 2D target box `[x1, y1, x2, y2]` and the projected 3D centre
//! `(c_u, c_v)`:
//!
//! ```text
//! local point (a, b, c) ∈ [−½, ½]³  →  LiDAR  q = (x, y, z) + R(heading)(a dx, b dy) ⊕ c dz
//!                                    →  camera p = (−q_y, −q_z, q_x)
//! h = P (p, 1)ᵀ
//! paper:    u = h₀ / h₂, v = h₁ / h₂ (pinhole);  front test h₂ >= near_plane
//!           extent over the vertices of box ∩ {h₂ >= near_plane}: the 8 corners in front
//!           plus the crossings of the 12 edges with the plane h₂ = near_plane
//! upstream: u = h₀ / p_z, v = h₁ / p_z;           front test P[2, 0..3] · p > 0
//!           extent over the 7 × 7 × 7 grid a, b, c ∈ {−½, −⅓, …, ½} of points in front
//! box = [min u, min v, max u, max v], each clipped to [0, W − 1] (u) or [0, H − 1] (v)
//! centre = the projection of (a, b, c) = (0, 0, 0), not clipped
//! ```
//!
//! Upstream (xy-guo/LIGA-Stereo@aee3731, `liga/utils/box_utils.py`,
//! `boxes3d_kitti_camera_to_imageboxes(fix_neg_z_bug=True)`, `boxes3d_to_grid3d_kitti_camera`,
//! `boxes3d_kitti_camera_to_imagecenters`; `liga/utils/calibration_kitti.py`, `rect_to_img`)
//! does the same in the camera frame in float32; the oracle rotates in the LiDAR frame (no
//! rounding of `ry = −heading − π/2`), which is the same point set in exact arithmetic.
//! Its "centre" is the mean of the 8 corners, which is the box centre.
//!
//! Errors (never a made-up box): a centre not in front (`h₂ <= 0` paper, `p_z <= 0`
//! upstream: upstream would divide by a negative depth), and a box with no point in front
//! (upstream's `np.min` of an empty set raises). A box entirely outside the image is not
//! an error: its clipped box is degenerate (zero width or height, `degenerate = 1`), and
//! the assignment gives it no positive anchor (upstream's outcome).

use nalgebra::{Matrix3x4, Point3, Vector4};
use serde::{Deserialize, Serialize};

use crate::boxes::Box3d;
use crate::head2d::anchors::Box2d;
use crate::profile::Profile;
use crate::voxel_grid::{lidar_to_camera, project};
use crate::{Error, Result};

/// Which points span the 2D box.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Extent {
    /// The 8 corners, clipped against the near plane (paper profile).
    CornersNearClip,
    /// The `n × n × n` grid of points filling the box, those in front (upstream).
    Grid,
}

/// How image coordinates are formed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Division {
    /// `u = h₀ / h₂` (a pinhole camera; paper profile).
    Homogeneous,
    /// `u = h₀ / p_z`, the camera-frame depth (upstream `rect_to_img`).
    RectDepth,
}

/// Parameters of `targets-2d`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TargetParams {
    /// Provenance of the values.
    pub profile: Profile,
    /// The image `(H, W)` the boxes are clipped to, per frame: the cropped image before
    /// batch padding (`H = 320` rows, `W = W0` the frame's own width, 1224 to 1242 in
    /// KITTI), so a box is clipped at column `W0 − 1`. Upstream takes it from the cropped
    /// left image (`liga/datasets/stereo_dataset_template.py` L183, `image_shape =
    /// data_dict['left_img'].shape[:2]`, before `collate_batch` pads to 1248) and clips to
    /// `image_shape[1] − 1` (`liga/utils/box_utils.py` L342-345). Default: the common
    /// 320 × 1242 frame.
    pub image_size: [usize; 2],
    /// Which points span the box.
    pub extent: Extent,
    /// Points per axis of the grid (`Extent::Grid`; upstream 7).
    pub grid_points: usize,
    /// The near plane `h₂ >= near_plane` of `Extent::CornersNearClip`, metres (the
    /// oracle's choice, 0.01 m, the depth of upstream's own "in front" mask
    /// `corners3d[..., 2] >= 0.01` in `boxes3d_kitti_camera_to_imageboxes`).
    pub near_plane: f64,
    /// How image coordinates are formed.
    pub division: Division,
}

impl TargetParams {
    /// The profile's values for the common KITTI frame, cropped to 320 × 1242.
    pub fn for_profile(profile: Profile) -> Self {
        let (extent, division) = match profile {
            Profile::Paper => (Extent::CornersNearClip, Division::Homogeneous),
            Profile::Upstream => (Extent::Grid, Division::RectDepth),
        };
        TargetParams {
            profile,
            image_size: [320, 1242],
            extent,
            grid_points: 7,
            near_plane: 0.01,
            division,
        }
    }

    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        if self.image_size[0] == 0 || self.image_size[1] == 0 {
            return Err(Error::param("image_size", "both extents must be > 0"));
        }
        if !(2..=101).contains(&self.grid_points) {
            return Err(Error::param("grid_points", "must lie in 2..=101"));
        }
        if !(self.near_plane.is_finite() && self.near_plane > 0.0) {
            return Err(Error::param("near_plane", "must be finite and > 0"));
        }
        Ok(())
    }
}

/// The targets of one 3D box.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Target2d {
    /// The clipped 2D box.
    pub bbox: Box2d,
    /// The projected 3D centre `(c_u, c_v)`, unclipped.
    pub center: [f64; 2],
    /// The box has zero width or height after clipping (it lies outside the image).
    pub degenerate: bool,
    /// Some corner of the 3D box is not in front (the box is partly behind the camera).
    pub partly_behind: bool,
    /// Clipping moved some side (the projection is partly outside the image).
    pub clipped: bool,
}

/// The camera-frame point of local coordinates `(a, b, c)` (fractions of `dx, dy, dz`).
pub fn local_point_camera(b: &Box3d, a: f64, bb: f64, c: f64) -> Point3<f64> {
    let (s, co) = (libm::sin(b.heading), libm::cos(b.heading));
    let (u, v) = (a * b.dx, bb * b.dy);
    let q = Point3::new(
        b.x + (u * co - v * s),
        b.y + (u * s + v * co),
        b.z + c * b.dz,
    );
    lidar_to_camera(&q)
}

/// `h = P (p, 1)ᵀ`, by the same nalgebra product as [`project`].
fn homogeneous(projection: &Matrix3x4<f64>, p: &Point3<f64>) -> [f64; 3] {
    let h = projection * Vector4::new(p.x, p.y, p.z, 1.0);
    [h[0], h[1], h[2]]
}

/// Upstream's "depth": `P[2, 0] p_x + P[2, 1] p_y + P[2, 2] p_z` (`(P·X)₂ − P[2, 3]`).
fn upstream_depth(projection: &Matrix3x4<f64>, p: &Point3<f64>) -> f64 {
    projection[(2, 0)] * p.x + projection[(2, 1)] * p.y + projection[(2, 2)] * p.z
}

/// `(u, v)` of a point by `division`, with whether it is in front.
fn image_point(
    params: &TargetParams,
    projection: &Matrix3x4<f64>,
    p: &Point3<f64>,
) -> ([f64; 2], bool) {
    match params.division {
        Division::Homogeneous => {
            let q = project(projection, p);
            ([q.u, q.v], q.h2 > 0.0)
        }
        Division::RectDepth => {
            let h = homogeneous(projection, p);
            (
                [h[0] / p.z, h[1] / p.z],
                upstream_depth(projection, p) > 0.0,
            )
        }
    }
}

/// The targets of box `b` (`name` labels it in errors, e.g. `gt_boxes[3]`).
pub fn target_of_box(
    params: &TargetParams,
    projection: &Matrix3x4<f64>,
    b: &Box3d,
    name: &str,
) -> Result<Target2d> {
    b.validate(name)?;
    // The centre.
    let centre = local_point_camera(b, 0.0, 0.0, 0.0);
    let (center, centre_in_front) = image_point(params, projection, &centre);
    if !centre_in_front || !center.iter().all(|v| v.is_finite()) {
        return Err(Error::param(
            name.to_string(),
            "the box centre is not in front of the camera (its projection is undefined)",
        ));
    }
    // The points spanning the box.
    let mut us: Vec<[f64; 2]> = Vec::new();
    let mut partly_behind = false;
    match params.extent {
        Extent::Grid => {
            let n = params.grid_points;
            let frac = |i: usize| (i as f64) / ((n - 1) as f64) - 0.5;
            for i in 0..n {
                for j in 0..n {
                    for k in 0..n {
                        let p = local_point_camera(b, frac(i), frac(j), frac(k));
                        let (uv, front) = image_point(params, projection, &p);
                        if front {
                            us.push(uv);
                        } else {
                            partly_behind = true;
                        }
                    }
                }
            }
        }
        Extent::CornersNearClip => {
            let corner = |m: usize| {
                let f = |bit: usize| if m & bit != 0 { 0.5 } else { -0.5 };
                local_point_camera(b, f(1), f(2), f(4))
            };
            let corners: Vec<Point3<f64>> = (0..8).map(corner).collect();
            let h2: Vec<f64> = corners
                .iter()
                .map(|p| homogeneous(projection, p)[2])
                .collect();
            let near = params.near_plane;
            for m in 0..8 {
                if h2[m] >= near {
                    us.push(project(projection, &corners[m]).uv());
                } else {
                    partly_behind = true;
                }
            }
            // The 12 edges join corners that differ in one bit.
            for m in 0..8 {
                for bit in [1usize, 2, 4] {
                    let n2 = m | bit;
                    if m & bit != 0 {
                        continue;
                    }
                    let (ha, hb) = (h2[m], h2[n2]);
                    if (ha < near) != (hb < near) {
                        let t = (near - ha) / (hb - ha);
                        let (pa, pb) = (corners[m], corners[n2]);
                        let x = pa + (pb - pa) * t;
                        us.push(project(projection, &x).uv());
                    }
                }
            }
        }
    }
    if us.is_empty() {
        return Err(Error::param(
            name.to_string(),
            format!(
                "no point of the box is in front of the camera (beyond near_plane = {:?})",
                params.near_plane
            ),
        ));
    }
    let mut lo = [f64::INFINITY; 2];
    let mut hi = [f64::NEG_INFINITY; 2];
    for uv in &us {
        for d in 0..2 {
            lo[d] = lo[d].min(uv[d]);
            hi[d] = hi[d].max(uv[d]);
        }
    }
    if !(lo.iter().chain(&hi).all(|v| v.is_finite())) {
        return Err(Error::param(
            name.to_string(),
            "a projected point is not finite (a point lies in the camera plane)",
        ));
    }
    let max_u = (params.image_size[1] - 1) as f64;
    let max_v = (params.image_size[0] - 1) as f64;
    let raw = [lo[0], lo[1], hi[0], hi[1]];
    let limit = [max_u, max_v, max_u, max_v];
    let mut bbox = [0.0; 4];
    for d in 0..4 {
        bbox[d] = raw[d].clamp(0.0, limit[d]);
    }
    let clipped = bbox != raw;
    let degenerate = !(bbox[2] > bbox[0] && bbox[3] > bbox[1]);
    Ok(Target2d {
        bbox,
        center,
        degenerate,
        partly_behind,
        clipped,
    })
}

/// The targets of every box, in order.
pub fn targets(
    params: &TargetParams,
    projection: &Matrix3x4<f64>,
    boxes: &[Box3d],
) -> Result<Vec<Target2d>> {
    params.validate()?;
    boxes
        .iter()
        .enumerate()
        .map(|(j, b)| target_of_box(params, projection, b, &format!("gt_boxes[{j}]")))
        .collect()
}

/// `(u, v)` of a [`crate::voxel_grid::Projected`].
trait Uv {
    fn uv(&self) -> [f64; 2];
}

impl Uv for crate::voxel_grid::Projected {
    fn uv(&self) -> [f64; 2] {
        [self.u, self.v]
    }
}
