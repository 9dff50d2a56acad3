//! The 3D head's anchors — supplementary Sec. 1 ("3D Detection Head"); spec page
//! `spec/detection_head.md`, section "Anchors".
//!
//! "For each class and each (x, z) location in the BEV space, we create two anchors with
//! fixed average size and rotations of 0 and 90 degrees." Per class `c` one size
//! `(dx_c, dy_c, dz_c) = (l_a, w_a, h_a)`, one bottom height `z_c^bottom`, and the
//! rotations `r_0, r_1, …`; the anchor at BEV cell `(iy, ix)` is the canonical box
//!
//! ```text
//! anchor[iy, ix, c, r] = [x_ix, y_iy, z_c^bottom + dz_c / 2, dx_c, dy_c, dz_c, r_r]
//! cell centres   (paper):    x_ix = x_min + (ix + ½) · (x_max − x_min) / n_x
//! corner-aligned (upstream): x_ix = x_min + ix · (x_max − x_min) / (n_x − 1)   (x_0 = x_min if n_x = 1)
//! ```
//!
//! and `y_iy` likewise over `[y_min, y_max]` and `n_y`. The tensor is `(n_y, n_x, C, R, 7)`
//! and anchor `(iy, ix, c, r)` has the flat index `a = ((iy · n_x + ix) · C + c) · R + r`
//! ([`flat_index`]), the order of the head's convolution outputs.
//!
//! Each coordinate is computed with one division (the stride), one product and one sum,
//! in that order, in f64 (upstream builds them in float32 with `torch.arange`).

pub mod cases;
pub mod f32_model;
pub mod op;

use ndarray::{Array5, ArrayView5};
use serde::{Deserialize, Serialize};

use crate::imitation::mask::{PAPER_RANGE, UPSTREAM_RANGE};
use crate::profile::Profile;
use crate::voxel_grid::VoxelGrid;
use crate::{Error, Result};

/// Upstream's second rotation, the literal `1.57` of `anchor_rotations: [0, 1.57]`
/// (`configs/stereo/kitti_models/liga.3d-and-bev.yaml`), not `π/2`.
pub const UPSTREAM_ROTATION_90: f64 = 1.57;

/// Where the anchors of a BEV cell sit.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AnchorPositions {
    /// Cell centres of `n` equal cells over `[min, max]` (the paper's "each location",
    /// pinned to the voxel centres of Eq. 2's grid).
    CellCentres,
    /// `n` points from `min` to `max` inclusive (upstream `align_center: False`).
    CornerAligned,
}

/// One class's anchor shape.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AnchorClass {
    /// The class name (`Car`, `Pedestrian`, `Cyclist`); class id = position + 1.
    pub name: String,
    /// `[dx, dy, dz] = [l_a, w_a, h_a]`, metres, each > 0.
    pub size: [f64; 3],
    /// The anchor's bottom height `z^bottom` (LiDAR z); the centre is `z^bottom + dz/2`.
    pub bottom_z: f64,
}

/// Parameters of the anchor set.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AnchorParams {
    /// The profile these values were taken from (provenance only).
    pub profile: Profile,
    /// `[x_min, y_min, z_min, x_max, y_max, z_max]`, LiDAR frame, metres (z unused).
    pub range: [f64; 6],
    /// `[n_y, n_x]`: the BEV grid.
    pub grid: [usize; 2],
    /// Where the anchors of a cell sit.
    pub positions: AnchorPositions,
    /// One entry per class, in class-id order.
    pub classes: Vec<AnchorClass>,
    /// The rotations (headings), radians, in order.
    pub rotations: Vec<f64>,
}

/// The three KITTI classes: sizes and bottom heights (supplementary Sec. 1; the same
/// values in `liga.3d-and-bev.yaml`, `ANCHOR_GENERATOR_CONFIG`). The paper prints the
/// bottoms as camera-frame `y_a = 1.78, 0.6, 0.6` m (y down), i.e. LiDAR `z = −1.78, −0.6`.
pub fn kitti_classes() -> Vec<AnchorClass> {
    vec![
        AnchorClass {
            name: "Car".into(),
            size: [3.9, 1.6, 1.56],
            bottom_z: -1.78,
        },
        AnchorClass {
            name: "Pedestrian".into(),
            size: [0.8, 0.6, 1.73],
            bottom_z: -0.6,
        },
        AnchorClass {
            name: "Cyclist".into(),
            size: [1.76, 0.6, 1.73],
            bottom_z: -0.6,
        },
    ]
}

/// The BEV grid `[n_y, n_x]` of each profile: derived from the profile's voxel grid
/// (Eq. 2), so anchors, the imitation mask and every paper-size example share it.
/// Paper: 300 × 288 (camera X ∈ [−30, 30] over 0.2 m → LiDAR y); upstream: 304 × 288.
pub fn bev_grid(profile: Profile) -> [usize; 2] {
    VoxelGrid::for_profile(profile).bev_shape()
}

impl AnchorParams {
    /// Paper: [`PAPER_RANGE`], its 300 × 288 grid, cell centres, rotations `0` and `π/2`.
    /// Upstream: [`UPSTREAM_RANGE`], 304 × 288, corner-aligned, rotations `0` and `1.57`.
    /// Both: the three KITTI classes of [`kitti_classes`].
    pub fn for_profile(profile: Profile) -> Self {
        let grid = bev_grid(profile);
        match profile {
            Profile::Paper => AnchorParams {
                profile,
                range: PAPER_RANGE,
                grid,
                positions: AnchorPositions::CellCentres,
                classes: kitti_classes(),
                rotations: vec![0.0, core::f64::consts::FRAC_PI_2],
            },
            Profile::Upstream => AnchorParams {
                profile,
                range: UPSTREAM_RANGE,
                grid,
                positions: AnchorPositions::CornerAligned,
                classes: kitti_classes(),
                rotations: vec![0.0, UPSTREAM_ROTATION_90],
            },
        }
    }

    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        for (i, v) in self.range.iter().enumerate() {
            if !v.is_finite() {
                return Err(Error::param(
                    format!("range[{i}]"),
                    format!("must be finite, got {v}"),
                ));
            }
        }
        for axis in 0..2 {
            if self.range[axis] >= self.range[axis + 3] {
                return Err(Error::param(
                    format!("range[{axis}]"),
                    format!(
                        "min must be < max, got {:?} and {:?}",
                        self.range[axis],
                        self.range[axis + 3]
                    ),
                ));
            }
        }
        for (axis, &n) in self.grid.iter().enumerate() {
            // 1e7 cells per axis is far beyond any BEV map; it keeps sizes from overflowing.
            if n == 0 || n > 10_000_000 {
                return Err(Error::param(
                    format!("grid[{axis}]"),
                    format!("must be in 1..=1e7, got {n}"),
                ));
            }
        }
        if self.classes.is_empty() {
            return Err(Error::param("classes", "at least one class is needed"));
        }
        for (c, cls) in self.classes.iter().enumerate() {
            for (k, &s) in cls.size.iter().enumerate() {
                if !(s.is_finite() && s > 0.0) {
                    return Err(Error::param(
                        format!("classes[{c}].size[{k}]"),
                        format!("must be finite and > 0, got {s}"),
                    ));
                }
            }
            if !cls.bottom_z.is_finite() {
                return Err(Error::param(
                    format!("classes[{c}].bottom_z"),
                    format!("must be finite, got {:?}", cls.bottom_z),
                ));
            }
        }
        if self.rotations.is_empty() {
            return Err(Error::param("rotations", "at least one rotation is needed"));
        }
        for (r, &v) in self.rotations.iter().enumerate() {
            if !v.is_finite() {
                return Err(Error::param(
                    format!("rotations[{r}]"),
                    format!("must be finite, got {v}"),
                ));
            }
        }
        let total = self.grid[0]
            .checked_mul(self.grid[1])
            .and_then(|v| v.checked_mul(self.classes.len()))
            .and_then(|v| v.checked_mul(self.rotations.len()));
        match total {
            Some(n) if n <= 50_000_000 => Ok(()),
            _ => Err(Error::param(
                "grid",
                "more than 5e7 anchors (n_y · n_x · classes · rotations)",
            )),
        }
    }

    /// The coordinates of the cells along `axis` (0 = x with `n_x`, 1 = y with `n_y`).
    pub fn coordinates(&self, axis: usize) -> Vec<f64> {
        let n = self.grid[1 - axis];
        let (lo, hi) = (self.range[axis], self.range[axis + 3]);
        match self.positions {
            AnchorPositions::CellCentres => {
                let v = (hi - lo) / n as f64;
                (0..n).map(|i| lo + (i as f64 + 0.5) * v).collect()
            }
            AnchorPositions::CornerAligned => {
                if n == 1 {
                    return vec![lo];
                }
                let stride = (hi - lo) / (n - 1) as f64;
                (0..n).map(|i| lo + i as f64 * stride).collect()
            }
        }
    }
}

/// The flat anchor index of `(iy, ix, c, r)`: `((iy · n_x + ix) · C + c) · R + r`.
pub fn flat_index(
    n_x: usize,
    n_class: usize,
    n_rot: usize,
    iy: usize,
    ix: usize,
    c: usize,
    r: usize,
) -> usize {
    ((iy * n_x + ix) * n_class + c) * n_rot + r
}

/// The anchor set `(n_y, n_x, C, R, 7)`.
///
/// ```
/// use liga_ref::head3d::anchors::{generate, AnchorParams};
/// use liga_ref::profile::Profile;
/// let mut p = AnchorParams::for_profile(Profile::Upstream);
/// p.grid = [3, 2];
/// let a = generate(&p).unwrap();
/// assert_eq!(a.shape(), &[3, 2, 3, 2, 7]);
/// assert_eq!(a[[0, 1, 0, 1, 0]], 59.6); // the last x sits on the range's edge
/// assert_eq!(a[[0, 0, 0, 1, 6]], 1.57);
/// ```
pub fn generate(params: &AnchorParams) -> Result<Array5<f64>> {
    params.validate()?;
    let xs = params.coordinates(0);
    let ys = params.coordinates(1);
    let (n_y, n_x) = (params.grid[0], params.grid[1]);
    let (n_c, n_r) = (params.classes.len(), params.rotations.len());
    let mut out = Array5::zeros((n_y, n_x, n_c, n_r, 7));
    for iy in 0..n_y {
        for ix in 0..n_x {
            for (c, cls) in params.classes.iter().enumerate() {
                let [dx, dy, dz] = cls.size;
                let z = cls.bottom_z + dz / 2.0;
                for (r, &rot) in params.rotations.iter().enumerate() {
                    let row = [xs[ix], ys[iy], z, dx, dy, dz, rot];
                    for (k, v) in row.into_iter().enumerate() {
                        out[[iy, ix, c, r, k]] = v;
                    }
                }
            }
        }
    }
    Ok(out)
}

/// Reads an anchor tensor `(n_y, n_x, C, R, 7)` given as input to another op, validating
/// every anchor (finite, sizes > 0); anchor `a` (flat index) is named `anchors[iy, ix, c, r]`.
/// Returns the anchors in flat order and `(C, R)`.
pub fn anchors_from_tensor(t: ArrayView5<f64>) -> Result<(Vec<crate::boxes::Box3d>, usize, usize)> {
    let s = t.shape();
    if s[4] != 7 {
        return Err(Error::shape(
            "anchors",
            "(n_y, n_x, C, R, 7) [x, y, z, dx, dy, dz, heading]",
            s,
        ));
    }
    let (n_c, n_r) = (s[2], s[3]);
    let mut out = Vec::with_capacity(s[0] * s[1] * n_c * n_r);
    for iy in 0..s[0] {
        for ix in 0..s[1] {
            for c in 0..n_c {
                for r in 0..n_r {
                    let mut a = [0.0; 7];
                    for (k, v) in a.iter_mut().enumerate() {
                        *v = t[[iy, ix, c, r, k]];
                    }
                    let b = crate::boxes::Box3d::from_array(a);
                    b.validate(&format!("anchors[{iy}, {ix}, {c}, {r}]"))?;
                    out.push(b);
                }
            }
        }
    }
    Ok((out, n_c, n_r))
}
