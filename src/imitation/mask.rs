//! The foreground mask `M_fg` of Eq. 4 — paper Sec. 3.2; spec page `spec/imitation.md`.
//!
//! "`M_fg` is the foreground mask, which is 1 inside any ground-truth object box, and 0
//! otherwise." The paper does not say where a cell is, nor what "inside" means at a box's
//! boundary, nor how heights count; [`ForegroundMaskParams::for_profile`] pins both
//! readings. A cell `(k, j, i)` of a grid `[Z,] Y, X` over the detection range
//! `[x_min, y_min, z_min, x_max, y_max, z_max]` (LiDAR frame, metres) is represented by a
//! point:
//!
//! * [`CellPositions::VoxelCentres`] (paper): `x_i = x_min + (i + ½) · (x_max − x_min)/X`,
//!   `y_j` likewise over `Y`, and (3D grids) `z_k = z_min + (k + ½) · (z_max − z_min)/Z`;
//! * [`CellPositions::AnchorGrid`] (upstream): the mask is evaluated at the dense head's
//!   anchor positions, which sit on a corner-aligned grid,
//!   `x_i = x_min + i · (x_max − x_min)/(X − 1)` (`x_0 = x_min` if `X = 1`), `y_j` likewise
//!   (`anchor_generator.py` with `align_center: False`).
//!
//! A point is inside a box ([`crate::boxes::Box3d`], local coordinates from
//! [`crate::boxes::Box3d::bev_local`]) by the [`BoundaryRule`], and heights count
//! according to the [`HeightRule`]. The mask is the OR over the sample's boxes. Boxes are
//! given as `(N, M, 7)` `[x, y, z, dx, dy, dz, heading]` per sample; a row of seven exact
//! zeros is padding and is skipped (upstream pads `gt_boxes` with zero rows).

use ndarray::{ArrayD, ArrayView3, IxDyn};
use serde::{Deserialize, Serialize};

use crate::boxes::Box3d;
use crate::profile::Profile;
use crate::tensor::ensure_finite;
use crate::{Error, Result};

/// The upstream in-box margin: `MARGIN = 1e-5` as a C `float`
/// (`liga/ops/roiaware_pool3d/src/roiaware_pool3d_kernel.cu`, `check_pt_in_box3d`,
/// xy-guo/LIGA-Stereo@aee3731; the comparison `|local| < d/2.0 + MARGIN` is evaluated in
/// double). The CPU twin in `roiaware_pool3d.cpp` uses 1e-2, but the mask calls the GPU
/// function `points_in_boxes_gpu`.
pub const UPSTREAM_MARGIN: f64 = 1e-5_f32 as f64;

/// The KITTI detection range in the LiDAR frame used by the code,
/// `POINT_CLOUD_RANGE: [2, -30.4, -3, 59.6, 30.4, 1]`
/// (`configs/stereo/dataset_configs/kitti_dataset_fused.yaml`).
pub const UPSTREAM_RANGE: [f64; 6] = [2.0, -30.4, -3.0, 59.6, 30.4, 1.0];

/// The paper's detection range (supplementary Sec. 2: camera `X ∈ [−30, 30]`,
/// `Y ∈ [−1, 3]`, `Z ∈ [2, 59.6]`), in the LiDAR frame `(x, y, z) = (Z, −X, −Y)`.
pub const PAPER_RANGE: [f64; 6] = [2.0, -30.0, -3.0, 59.6, 30.0, 1.0];

/// Where a cell's representative point sits.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CellPositions {
    /// Cell centres of a grid of `X` equal cells over `[x_min, x_max]` (paper: the voxel
    /// centres of `V_3d`).
    VoxelCentres,
    /// `X` points from `x_min` to `x_max` inclusive (upstream: the anchor centres).
    AnchorGrid,
}

/// How the vertical axis counts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HeightRule {
    /// Bird's-eye view only; a 3D grid repeats the BEV mask along `Z` (upstream: box and
    /// anchor z are set to 0 before `points_in_boxes_gpu`, then `repeat` along Z).
    BevOnly,
    /// A 3D grid's cell at height `z_k` (voxel centre) is inside only if also
    /// `|z_k − z| <= dz/2` (paper: "inside any ground-truth object box"). On a 2D grid
    /// heights are ignored.
    #[serde(rename = "inside_3d")]
    Inside3d,
}

/// What counts as inside at a box's boundary.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum BoundaryRule {
    /// `|u| <= dx/2` and `|v| <= dy/2`: points on an edge count (paper reading;
    /// [`Box3d::contains_bev_point`]).
    Closed,
    /// `|u| < dx/2 + margin` and `|v| < dy/2 + margin` (upstream, [`UPSTREAM_MARGIN`]).
    StrictWithMargin {
        /// The margin, metres.
        margin: f64,
    },
}

/// Parameters of the foreground mask.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ForegroundMaskParams {
    /// The profile these values were taken from (provenance only).
    pub profile: Profile,
    /// `[x_min, y_min, z_min, x_max, y_max, z_max]`, LiDAR frame, metres.
    pub range: [f64; 6],
    /// The grid: `[Y, X]` (a BEV feature) or `[Z, Y, X]` (a 3D volume).
    pub grid: Vec<usize>,
    /// Where cells sit.
    pub positions: CellPositions,
    /// How heights count.
    pub height: HeightRule,
    /// The boundary rule.
    pub boundary: BoundaryRule,
}

impl ForegroundMaskParams {
    /// Each profile's reading, on its BEV grid of 0.2 m cells (set `grid` to the
    /// feature's extents, e.g. `[5, 304, 288]` for the upstream 3D volume).
    ///
    /// * Paper: [`PAPER_RANGE`] with the paper's 0.2 m cells, grid `[300, 288]`; voxel
    ///   centres, [`HeightRule::Inside3d`], [`BoundaryRule::Closed`].
    /// * Upstream: [`UPSTREAM_RANGE`], [`CellPositions::AnchorGrid`],
    ///   [`HeightRule::BevOnly`], [`BoundaryRule::StrictWithMargin`] with
    ///   [`UPSTREAM_MARGIN`].
    pub fn for_profile(profile: Profile) -> Self {
        match profile {
            Profile::Paper => ForegroundMaskParams {
                profile,
                range: PAPER_RANGE,
                grid: vec![300, 288],
                positions: CellPositions::VoxelCentres,
                height: HeightRule::Inside3d,
                boundary: BoundaryRule::Closed,
            },
            Profile::Upstream => ForegroundMaskParams {
                profile,
                range: UPSTREAM_RANGE,
                grid: vec![304, 288],
                positions: CellPositions::AnchorGrid,
                height: HeightRule::BevOnly,
                boundary: BoundaryRule::StrictWithMargin {
                    margin: UPSTREAM_MARGIN,
                },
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
        for axis in 0..3 {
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
        if !(self.grid.len() == 2 || self.grid.len() == 3) || self.grid.contains(&0) {
            return Err(Error::param(
                "grid",
                format!(
                    "must be [Y, X] or [Z, Y, X] with extents >= 1, got {:?}",
                    self.grid
                ),
            ));
        }
        if let BoundaryRule::StrictWithMargin { margin } = self.boundary {
            if !(margin.is_finite() && margin >= 0.0) {
                return Err(Error::param(
                    "boundary.strict_with_margin.margin",
                    format!("must be finite and >= 0, got {margin}"),
                ));
            }
        }
        Ok(())
    }

    /// The coordinates of the cells along one axis (`axis` 0 = x, 1 = y, 2 = z) for
    /// `count` cells, by [`CellPositions`].
    pub fn cell_coordinates(&self, axis: usize, count: usize) -> Vec<f64> {
        let (lo, hi) = (self.range[axis], self.range[axis + 3]);
        match self.positions {
            CellPositions::VoxelCentres => {
                let v = (hi - lo) / count as f64;
                (0..count).map(|i| lo + (i as f64 + 0.5) * v).collect()
            }
            CellPositions::AnchorGrid => {
                if count == 1 {
                    return vec![lo];
                }
                let stride = (hi - lo) / (count - 1) as f64;
                (0..count).map(|i| lo + i as f64 * stride).collect()
            }
        }
    }
}

/// Whether the point `(px, py)` (and, if `pz` is given, the height) is inside `b` by
/// `rule`, decided exactly (`spec/imitation.md`, "What is exact"): with `c = cos h` and
/// `s = sin h` the f64 values libm returns for the box's heading `h`, the real numbers
/// `u = (px − x)·c + (py − y)·s` and `v = −(px − x)·s + (py − y)·c` (every difference
/// and product exact, no rounding) are compared with the real `dx/2`, `dy/2` (closed:
/// `|u| <= dx/2`; margin rule: `|u| < dx/2 + margin`, the sum exact), and the height
/// `|pz − z| <= dz/2` likewise, by the sign of an exact sum ([`exact_sign`]).
pub fn point_in_box(b: &Box3d, px: f64, py: f64, pz: Option<f64>, rule: BoundaryRule) -> bool {
    if let Some(pz) = pz {
        // |pz − z| <= dz/2  <=>  dz/2 − (pz − z) >= 0 and dz/2 + (pz − z) >= 0.
        let half = two_product(b.dz, 0.5);
        let d = two_sum(pz, -b.z);
        let upper = exact_sign(&[half.0, half.1, -d.0, -d.1]);
        let lower = exact_sign(&[half.0, half.1, d.0, d.1]);
        if !(upper >= 0 && lower >= 0) {
            return false;
        }
    }
    let (s, c) = (libm::sin(b.heading), libm::cos(b.heading));
    let dx = two_sum(px, -b.x);
    let dy = two_sum(py, -b.y);
    if !(dx.0.is_finite() && dy.0.is_finite()) {
        // The difference overflows: outside every box of finite size.
        return false;
    }
    // u = Δx c + Δy s and v = Δy c − Δx s as eight exact products each.
    let u = products(&[(dx, c), (dy, s)]);
    let v = products(&[(dy, c), (dx, -s)]);
    let (margin, inclusive) = match rule {
        BoundaryRule::Closed => (0.0, true),
        BoundaryRule::StrictWithMargin { margin } => (margin, false),
    };
    let holds = |sign: i8| sign > 0 || (inclusive && sign == 0);
    for (local, size) in [(&u, b.dx), (&v, b.dy)] {
        let half = two_product(size, 0.5);
        // A filter: far from the edge the rounded sum decides as the exact one does
        // (its error is below 8u Σ|terms|; the slack is generous); near it, the exact
        // sign decides.
        let approx: f64 = local.iter().sum();
        let scale: f64 = local.iter().map(|t| t.abs()).sum();
        let limit = half.0 + margin;
        let err = 16.0 * f64::EPSILON * (scale + limit) + f64::MIN_POSITIVE;
        let gap = limit - approx.abs();
        if gap.is_finite() && gap > err {
            continue;
        }
        if gap.is_finite() && gap < -err {
            return false;
        }
        let mut terms = [0.0; 11];
        terms[0] = half.0;
        terms[1] = half.1;
        terms[2] = margin;
        // limit − local >= 0 and limit + local >= 0 (or > 0, strict).
        for (t, &l) in terms[3..].iter_mut().zip(local.iter()) {
            *t = -l;
        }
        if !holds(exact_sign(&terms)) {
            return false;
        }
        for (t, &l) in terms[3..].iter_mut().zip(local.iter()) {
            *t = l;
        }
        if !holds(exact_sign(&terms)) {
            return false;
        }
    }
    true
}

/// `a + b = s + e` exactly, `s = fl(a + b)` (Knuth's TwoSum; exact unless `s`
/// overflows).
fn two_sum(a: f64, b: f64) -> (f64, f64) {
    let s = a + b;
    let bb = s - a;
    let e = (a - (s - bb)) + (b - bb);
    (s, e)
}

/// `a · b = p + e` exactly, `p = fl(a · b)`, by a fused multiply-add (exact unless the
/// product underflows, `|a·b| < 2⁻⁹⁶⁹`, or overflows).
fn two_product(a: f64, b: f64) -> (f64, f64) {
    let p = a * b;
    (p, libm::fma(a, b, -p))
}

/// The eight exact products `(d.0 + d.1) · k` of each pair, as doubles whose sum is the
/// real `Σ (d.0 + d.1) · k`.
fn products(pairs: &[((f64, f64), f64); 2]) -> [f64; 8] {
    let mut out = [0.0; 8];
    for (i, &((hi, lo), k)) in pairs.iter().enumerate() {
        let (p0, e0) = two_product(hi, k);
        let (p1, e1) = two_product(lo, k);
        out[4 * i..4 * i + 4].copy_from_slice(&[p0, e0, p1, e1]);
    }
    out
}

/// The sign (−1, 0, 1) of the exact real sum of `terms` (finite doubles): the terms are
/// added into a nonoverlapping expansion (Shewchuk's Grow-Expansion, TwoSum at every
/// step, so the expansion's components sum exactly to the terms' sum), whose sign is
/// that of its largest nonzero component. A non-finite sum has sign −1 (outside).
pub fn exact_sign(terms: &[f64]) -> i8 {
    let mut expansion: Vec<f64> = Vec::with_capacity(terms.len());
    for &t in terms {
        let mut q = t;
        let mut next = Vec::with_capacity(expansion.len() + 1);
        for &e in &expansion {
            let (s, h) = two_sum(q, e);
            if h != 0.0 {
                next.push(h);
            }
            q = s;
        }
        if q != 0.0 {
            next.push(q);
        }
        expansion = next;
    }
    match expansion.last() {
        None => 0,
        Some(v) if !v.is_finite() || expansion.iter().any(|v| !v.is_finite()) => -1,
        Some(&v) if v > 0.0 => 1,
        Some(_) => -1,
    }
}

/// Reads the `(N, M, 7)` box tensor: per sample, its boxes, skipping all-zero rows.
pub fn boxes_per_sample(boxes: ArrayView3<f64>) -> Result<Vec<Vec<Box3d>>> {
    if boxes.shape()[2] != 7 {
        return Err(Error::shape(
            "boxes",
            "(N, M, 7) boxes [x, y, z, dx, dy, dz, heading]",
            boxes.shape(),
        ));
    }
    ensure_finite("boxes", &boxes)?;
    let mut out = Vec::with_capacity(boxes.shape()[0]);
    for (n, sample) in boxes.outer_iter().enumerate() {
        let mut list = Vec::new();
        for (m, r) in sample.outer_iter().enumerate() {
            if r.iter().all(|&v| v == 0.0) {
                continue;
            }
            let b = Box3d::from_array([r[0], r[1], r[2], r[3], r[4], r[5], r[6]]);
            b.validate(&format!("boxes[{n}, {m}]"))?;
            list.push(b);
        }
        out.push(list);
    }
    Ok(out)
}

/// `M_fg`, forward: `(N, Y, X)` or `(N, Z, Y, X)` (by `params.grid`) of 0 and 1.
///
/// * `boxes` — `(N, M, 7)`, LiDAR-frame `[x, y, z, dx, dy, dz, heading]`, finite, sizes
///   `> 0`; all-zero rows are padding.
///
/// Not differentiable (a 0/1 mask).
///
/// ```
/// use liga_ref::imitation_mask::{foreground_mask, ForegroundMaskParams};
/// use liga_ref::profile::Profile;
/// use ndarray::Array3;
///
/// // A 2 m x 2 m box centred on the cell (x, y) = (1.5, 0.5) of a 4 x 4 grid over
/// // [0, 4] x [-2, 2] with 1 m cells: the cells with centres within 1 m count.
/// let mut p = ForegroundMaskParams::for_profile(Profile::Paper);
/// p.range = [0.0, -2.0, -1.0, 4.0, 2.0, 1.0];
/// p.grid = vec![4, 4];
/// let boxes = Array3::from_shape_vec((1, 1, 7), vec![1.5, 0.5, 0.0, 2.0, 2.0, 2.0, 0.0]).unwrap();
/// let m = foreground_mask(boxes.view(), &p).unwrap();
/// assert_eq!(m.shape(), &[1, 4, 4]);
/// // Closed rule: centres x ∈ {0.5, 1.5, 2.5}, y ∈ {-0.5, 0.5, 1.5}, 9 cells.
/// assert_eq!(m.sum(), 9.0);
/// ```
pub fn foreground_mask(
    boxes: ArrayView3<f64>,
    params: &ForegroundMaskParams,
) -> Result<ArrayD<f64>> {
    params.validate()?;
    let per_sample = boxes_per_sample(boxes)?;
    let (z_count, y_count, x_count) = match params.grid.as_slice() {
        [y, x] => (None, *y, *x),
        [z, y, x] => (Some(*z), *y, *x),
        _ => unreachable!("validated"),
    };
    let xs = params.cell_coordinates(0, x_count);
    let ys = params.cell_coordinates(1, y_count);
    // Heights are tested only on 3D grids under Inside3d, always at voxel centres.
    let zs: Option<Vec<f64>> = match (z_count, params.height) {
        (Some(z), HeightRule::Inside3d) => {
            let (lo, hi) = (params.range[2], params.range[5]);
            let v = (hi - lo) / z as f64;
            Some((0..z).map(|k| lo + (k as f64 + 0.5) * v).collect())
        }
        _ => None,
    };
    let layers = z_count.unwrap_or(1);
    let plane = y_count * x_count;
    let mut mask = vec![0.0; per_sample.len() * layers * plane];
    for (n, list) in per_sample.iter().enumerate() {
        for k in 0..layers {
            let pz = zs.as_ref().map(|zs| zs[k]);
            if k > 0 && pz.is_none() {
                // BEV-only: repeat layer 0.
                let (src, dst) = mask.split_at_mut((n * layers + k) * plane);
                dst[..plane].copy_from_slice(&src[n * layers * plane..n * layers * plane + plane]);
                continue;
            }
            for (j, &py) in ys.iter().enumerate() {
                for (i, &px) in xs.iter().enumerate() {
                    if list
                        .iter()
                        .any(|b| point_in_box(b, px, py, pz, params.boundary))
                    {
                        mask[(n * layers + k) * plane + j * x_count + i] = 1.0;
                    }
                }
            }
        }
    }
    let mut shape = vec![per_sample.len()];
    shape.extend_from_slice(&params.grid);
    Ok(ArrayD::from_shape_vec(IxDyn(&shape), mask).expect("shape matches length"))
}
