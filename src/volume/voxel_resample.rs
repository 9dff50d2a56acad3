//! From stereo space to 3D space — paper Sec. 3.1, Eq. 2; spec page
//! `spec/voxel_resample.md`.
//!
//! ```text
//! V_3d(x, y, z) = concat[ V_st(u, v, d⁻¹(z)),  F_sem(u, v) · P_st(u, v, d⁻¹(z)) ]     (2)
//! ```
//!
//! For every voxel centre of a [`VoxelGrid`] (camera frame in the paper, LiDAR frame
//! upstream), [`crate::voxel_grid::project`] gives `(u, v)` and the camera depth `z`.
//! Each of the three sampled tensors has its own continuous index rule
//! ([`VolumeIndex`], [`PixelIndex`]): the paper's `(u, v)` in K_F's feature pixels and
//! `d⁻¹(z) = (z − z_min)/v_d` ([`DepthBins::index_of_depth`]), or the authors'
//! `grid_sample(align_corners=True)` normalisation by the full image size and the depth
//! range ([`AxisRule::AlignCorners`]). Sampling is trilinear (V_st, P_st) or bilinear
//! (F_sem) with zero padding ([`crate::sampling`]); a [`Validity`] rule may zero whole
//! voxels.
//!
//! Channel order of `volume_3d`: `[0, C_st)` the sampled stereo volume, then
//! `[C_st, C_st + C_sem)` the sampled semantic feature times the sampled probability.
//!
//! Layouts: `stereo_volume` `(N, C_st, D_st, H_st, W_st)`; `semantic_feature`
//! `(N, C_sem, H_sem, W_sem)`; `depth_probability` `(N, D_p, H_p, W_p)`; `projection`
//! `(N, 3, 4)`; `volume_3d` `(N, C_st + C_sem, n_z, n_y, n_x)`.
//!
//! Gradients: the op is linear in V_st and bilinear in (F_sem, P_st); [`backward`]
//! returns the exact gradients with respect to all three (upstream detaches P_st in the
//! product; this oracle does not). No gradient flows to the projection.

pub mod cases;
pub mod f32_model;
pub mod op;

use nalgebra::Matrix3x4;
use ndarray::{Array, Array4, Array5, ArrayView3, ArrayView4, ArrayView5, Ix4, Ix5};
use serde::{Deserialize, Serialize};

use crate::depth_bins::DepthBins;
use crate::profile::Profile;
use crate::sampling::{bilinear_stencil, trilinear_stencil, Stencil};
use crate::tensor::{ensure_finite, ensure_shape};
use crate::voxel_grid::{project_grid, Projected, VoxelGrid};
use crate::{Error, Result};

pub use crate::sample_index::{
    normalise, unnormalise_align_corners, AxisRule, DepthRule, PixelIndex, Validity, VolumeIndex,
    UPSTREAM_DEPTH_RANGE, UPSTREAM_IMAGE_SIZE, UPSTREAM_VALID_HEIGHT, UPSTREAM_VALID_WIDTH,
};

/// Parameters of Eq. 2. [`VoxelResampleParams::for_profile`] gives each profile's
/// defaults at the paper's size.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VoxelResampleParams {
    /// The profile these values were taken from (provenance only).
    pub profile: Profile,
    /// The voxels whose centres are projected.
    pub grid: VoxelGrid,
    /// Index rules into `stereo_volume`.
    pub stereo: VolumeIndex,
    /// Index rules into `semantic_feature`.
    pub semantic: PixelIndex,
    /// Index rules into `depth_probability`.
    pub probability: VolumeIndex,
    /// Which voxels count.
    pub validity: Validity,
}

impl VoxelResampleParams {
    /// Each profile's defaults at the paper's size.
    ///
    /// * Paper: camera-frame grid; the projection is K_F at stride 4, so V_st and F_sem
    ///   (1/4 resolution) are indexed by `(u, v)` directly and the full-resolution P_st by
    ///   `(4u, 4v)`; depth indices `(z − 2)/0.8` (72 levels) and `(z − 2)/0.2`
    ///   (288 levels); every voxel counts.
    /// * Upstream: LiDAR-frame grid; the projection is P2 (image pixels); every tensor is
    ///   indexed through `align_corners=True` with `u ∈ [0, 1247]`, `v ∈ [0, 319]`,
    ///   `z ∈ [2, 59.6]`; validity `0 <= u <= 1242`, `0 <= v <= 375` (the original image size, not the
    ///   crop), `2 <= z <= 59.6`.
    pub fn for_profile(profile: Profile) -> Self {
        let grid = VoxelGrid::for_profile(profile);
        match profile {
            Profile::Paper => {
                let unit = AxisRule::Affine {
                    origin: 0.0,
                    step: 1.0,
                };
                let full = AxisRule::Affine {
                    origin: 0.0,
                    step: 0.25,
                };
                VoxelResampleParams {
                    profile,
                    grid,
                    stereo: VolumeIndex {
                        u: unit,
                        v: unit,
                        depth: DepthRule::Bins {
                            levels: DepthBins::cost_volume_default(profile),
                        },
                    },
                    semantic: PixelIndex { u: unit, v: unit },
                    probability: VolumeIndex {
                        u: full,
                        v: full,
                        depth: DepthRule::Bins {
                            levels: DepthBins {
                                z_min: 2.0,
                                v_d: 0.2,
                                count: 288,
                                offset: 0.0,
                            },
                        },
                    },
                    validity: Validity::All,
                }
            }
            Profile::Upstream => {
                let (h_img, w_img) = UPSTREAM_IMAGE_SIZE;
                let (z_lo, z_hi) = UPSTREAM_DEPTH_RANGE;
                let u = AxisRule::AlignCorners {
                    lo: 0.0,
                    hi: w_img as f64 - 1.0,
                };
                let v = AxisRule::AlignCorners {
                    lo: 0.0,
                    hi: h_img as f64 - 1.0,
                };
                let depth = DepthRule::AlignCorners { lo: z_lo, hi: z_hi };
                VoxelResampleParams {
                    profile,
                    grid,
                    stereo: VolumeIndex { u, v, depth },
                    semantic: PixelIndex { u, v },
                    probability: VolumeIndex { u, v, depth },
                    validity: Validity::Upstream {
                        width: UPSTREAM_VALID_WIDTH,
                        height: UPSTREAM_VALID_HEIGHT,
                        z_lo,
                        z_hi,
                    },
                }
            }
        }
    }

    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        self.grid.validate("grid")?;
        self.stereo.u.validate("stereo.u")?;
        self.stereo.v.validate("stereo.v")?;
        self.stereo.depth.validate("stereo.depth")?;
        self.semantic.u.validate("semantic.u")?;
        self.semantic.v.validate("semantic.v")?;
        self.probability.u.validate("probability.u")?;
        self.probability.v.validate("probability.v")?;
        self.probability.depth.validate("probability.depth")?;
        self.validity.validate()
    }
}

/// The extents of the inputs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Dims {
    /// `N`.
    pub batch: usize,
    /// `C_st`.
    pub c_st: usize,
    /// `(D_st, H_st, W_st)`.
    pub stereo: (usize, usize, usize),
    /// `C_sem`.
    pub c_sem: usize,
    /// `(H_sem, W_sem)`.
    pub semantic: (usize, usize),
    /// `(D_p, H_p, W_p)`.
    pub probability: (usize, usize, usize),
}

/// The three stencils of one voxel.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VoxelStencils {
    /// Into one channel of `stereo_volume`, `(D_st, H_st, W_st)`.
    pub stereo: Stencil<8>,
    /// Into one channel of `semantic_feature`, `(H_sem, W_sem)`.
    pub semantic: Stencil<4>,
    /// Into `depth_probability`, `(D_p, H_p, W_p)`.
    pub probability: Stencil<8>,
}

/// The continuous indices `(x, y, z)` = (column, row, depth) of a projected voxel in a
/// volume of `(D, H, W)` nodes under `rule`.
pub fn volume_indices(
    rule: &VolumeIndex,
    q: &Projected,
    (d, h, w): (usize, usize, usize),
) -> [f64; 3] {
    [
        rule.u.index(q.u, w),
        rule.v.index(q.v, h),
        rule.depth.index(q.depth, d),
    ]
}

/// The continuous indices `(x, y)` of a projected voxel in a plane of `(H, W)` nodes.
pub fn pixel_indices(rule: &PixelIndex, q: &Projected, (h, w): (usize, usize)) -> [f64; 2] {
    [rule.u.index(q.u, w), rule.v.index(q.v, h)]
}

/// The stencils of a projected voxel.
pub fn voxel_stencils(params: &VoxelResampleParams, q: &Projected, dims: &Dims) -> VoxelStencils {
    let [xs, ys, zs] = volume_indices(&params.stereo, q, dims.stereo);
    let [xf, yf] = pixel_indices(&params.semantic, q, dims.semantic);
    let [xp, yp, zp] = volume_indices(&params.probability, q, dims.probability);
    VoxelStencils {
        stereo: trilinear_stencil(xs, ys, zs, dims.stereo),
        semantic: bilinear_stencil(xf, yf, dims.semantic),
        probability: trilinear_stencil(xp, yp, zp, dims.probability),
    }
}

/// The projection of sample `n` as a nalgebra matrix.
pub fn projection_matrix(projection: &ArrayView3<f64>, n: usize) -> Matrix3x4<f64> {
    Matrix3x4::from_fn(|r, c| projection[[n, r, c]])
}

/// Checks the inputs of Eq. 2 and returns their extents.
pub fn check_inputs(
    stereo_volume: &ArrayView5<f64>,
    semantic_feature: &ArrayView4<f64>,
    depth_probability: &ArrayView4<f64>,
    projection: &ArrayView3<f64>,
    params: &VoxelResampleParams,
) -> Result<Dims> {
    params.validate()?;
    let (n, c_st, d_st, h_st, w_st) = stereo_volume.dim();
    if [n, c_st, d_st, h_st, w_st].contains(&0) {
        return Err(Error::shape(
            "stereo_volume",
            "(N, C_st, D_st, H_st, W_st) with every extent >= 1",
            stereo_volume.shape(),
        ));
    }
    let (n_f, c_sem, h_sem, w_sem) = semantic_feature.dim();
    if n_f != n || c_sem == 0 || h_sem == 0 || w_sem == 0 {
        return Err(Error::shape(
            "semantic_feature",
            format!("(N, C_sem, H_sem, W_sem) with N = {n} and every extent >= 1"),
            semantic_feature.shape(),
        ));
    }
    let (n_p, d_p, h_p, w_p) = depth_probability.dim();
    if n_p != n || d_p == 0 || h_p == 0 || w_p == 0 {
        return Err(Error::shape(
            "depth_probability",
            format!("(N, D_p, H_p, W_p) with N = {n} and every extent >= 1"),
            depth_probability.shape(),
        ));
    }
    ensure_shape("projection", projection, &[n, 3, 4], "(N, 3, 4)")?;
    params
        .stereo
        .depth
        .check_levels("stereo.depth", "stereo_volume", d_st)?;
    params
        .probability
        .depth
        .check_levels("probability.depth", "depth_probability", d_p)?;
    ensure_finite("stereo_volume", stereo_volume)?;
    ensure_finite("semantic_feature", semantic_feature)?;
    ensure_finite("depth_probability", depth_probability)?;
    ensure_finite("projection", projection)?;
    Ok(Dims {
        batch: n,
        c_st,
        stereo: (d_st, h_st, w_st),
        c_sem,
        semantic: (h_sem, w_sem),
        probability: (d_p, h_p, w_p),
    })
}

/// The outputs of [`forward`].
#[derive(Clone, Debug, PartialEq)]
pub struct VoxelResampleOutput {
    /// `V_3d`, `(N, C_st + C_sem, n_z, n_y, n_x)`.
    pub volume_3d: Array5<f64>,
    /// `(u, v, z_cam)` of every voxel centre, `(N, n_z, n_y, n_x, 3)`, before any index
    /// rule (the projection's pixel units, metres).
    pub projected: Array5<f64>,
    /// 1 where the voxel counts, 0 elsewhere, `(N, n_z, n_y, n_x)`.
    pub valid: Array4<f64>,
}

/// Grid rows (fixed `k`, `j`) processed together: their stencils are computed once and
/// reused for every channel, so each channel's slab is visited once per block (a speed
/// choice that keeps the touched pages few; it changes no value and no summation order).
const ROWS_PER_BLOCK: usize = 16;

/// The stencils of a run of consecutive voxels of sample `n`: `None` for voxels the
/// validity rule rejects. Computed once per row and reused for every channel.
fn row_stencils(
    params: &VoxelResampleParams,
    points: &[Projected],
    dims: &Dims,
    out: &mut Vec<Option<VoxelStencils>>,
) {
    out.clear();
    out.extend(points.iter().map(|q| {
        params
            .validity
            .accepts(q)
            .then(|| voxel_stencils(params, q, dims))
    }));
}

/// Eq. 2, forward.
///
/// * `stereo_volume` — V_st, `(N, C_st, D_st, H_st, W_st)`, finite.
/// * `semantic_feature` — F_sem, `(N, C_sem, H_sem, W_sem)`, finite.
/// * `depth_probability` — P_st, `(N, D_p, H_p, W_p)`, finite (not required to be a
///   distribution).
/// * `projection` — `(N, 3, 4)`: K_F (paper) or P2 (upstream) per sample.
///
/// Each output value is `Σ_t w_t · V[tap_t]` over the present taps in the order of
/// [`crate::sampling`]; the semantic half is `f_s · p_s` (sampled feature times sampled
/// probability); a voxel the [`Validity`] rejects is +0 in every channel.
///
/// ```
/// use liga_ref::voxel_resample::{forward, VoxelResampleParams, AxisRule, DepthRule, PixelIndex, VolumeIndex, Validity};
/// use liga_ref::voxel_grid::{VoxelGrid, Frame};
/// use liga_ref::depth_bins::DepthBins;
/// use liga_ref::profile::Profile;
/// use ndarray::{Array3, Array4, Array5};
///
/// // One voxel at camera (0.625, 0, 2.5); identity-like K_F: u = x/z, v = y/z.
/// let unit = AxisRule::Affine { origin: 0.0, step: 1.0 };
/// let depth = DepthRule::Bins { levels: DepthBins { z_min: 2.0, v_d: 1.0, count: 2, offset: 0.0 } };
/// let params = VoxelResampleParams {
///     profile: Profile::Paper,
///     grid: VoxelGrid { frame: Frame::Camera, origin: [0.125, -0.5, 2.0], voxel_size: [1.0, 1.0, 1.0], shape: [1, 1, 1] },
///     stereo: VolumeIndex { u: unit, v: unit, depth },
///     semantic: PixelIndex { u: unit, v: unit },
///     probability: VolumeIndex { u: unit, v: unit, depth },
///     validity: Validity::All,
/// };
/// let k = Array3::from_shape_vec((1, 3, 4), vec![1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0]).unwrap();
/// // V_st = depth index (0 or 1) everywhere on a (2, 1, 2) volume.
/// let v_st = Array5::from_shape_vec((1, 1, 2, 1, 2), vec![0.0, 0.0, 1.0, 1.0]).unwrap();
/// let f_sem = Array4::from_elem((1, 1, 1, 2), 3.0);
/// let p_st = Array4::from_elem((1, 2, 1, 2), 0.5);
/// let out = forward(v_st.view(), f_sem.view(), p_st.view(), k.view(), &params).unwrap();
/// // u = 0.25, v = 0, d⁻¹(2.5) = 0.5.
/// assert_eq!(out.volume_3d[[0, 0, 0, 0, 0]], 0.5);
/// assert_eq!(out.volume_3d[[0, 1, 0, 0, 0]], 1.5);
/// ```
pub fn forward(
    stereo_volume: ArrayView5<f64>,
    semantic_feature: ArrayView4<f64>,
    depth_probability: ArrayView4<f64>,
    projection: ArrayView3<f64>,
    params: &VoxelResampleParams,
) -> Result<VoxelResampleOutput> {
    let dims = check_inputs(
        &stereo_volume,
        &semantic_feature,
        &depth_probability,
        &projection,
        params,
    )?;
    forward_checked(
        dims,
        stereo_volume,
        semantic_feature,
        depth_probability,
        projection,
        params,
    )
}

/// Eq. 2 on inputs [`check_inputs`] has accepted (`dims` is what it returned).
fn forward_checked(
    dims: Dims,
    stereo_volume: ArrayView5<f64>,
    semantic_feature: ArrayView4<f64>,
    depth_probability: ArrayView4<f64>,
    projection: ArrayView3<f64>,
    params: &VoxelResampleParams,
) -> Result<VoxelResampleOutput> {
    let (c_st, c_sem) = (dims.c_st, dims.c_sem);
    let c_out = c_st + c_sem;
    let (n_z, n_y, n_x) = params.grid.layout_dims();
    let cells = n_z * n_y * n_x;
    let len_st = dims.stereo.0 * dims.stereo.1 * dims.stereo.2;
    let len_sem = dims.semantic.0 * dims.semantic.1;
    let len_p = dims.probability.0 * dims.probability.1 * dims.probability.2;
    let stereo = stereo_volume.as_standard_layout();
    let semantic = semantic_feature.as_standard_layout();
    let probability = depth_probability.as_standard_layout();
    let stereo = stereo.as_slice().expect("standard layout");
    let semantic = semantic.as_slice().expect("standard layout");
    let probability = probability.as_slice().expect("standard layout");

    let mut volume = vec![0.0; dims.batch * c_out * cells];
    let mut projected = Vec::with_capacity(dims.batch * cells * 3);
    let mut valid = Vec::with_capacity(dims.batch * cells);
    let mut stencils = Vec::with_capacity(ROWS_PER_BLOCK * n_x);
    let mut p_s = vec![0.0; ROWS_PER_BLOCK * n_x];
    for n in 0..dims.batch {
        let points = project_grid(
            &params.grid,
            &projection_matrix(&projection, n),
            &format!("projection[{n}]"),
        )?;
        for q in &points {
            projected.extend_from_slice(&[q.u, q.v, q.depth]);
            valid.push(if params.validity.accepts(q) { 1.0 } else { 0.0 });
        }
        let p = &probability[n * len_p..(n + 1) * len_p];
        // A block of grid rows at a time; within it, channel by channel, so that
        // every output block is written contiguously. Rejected voxels stay +0.
        for block in (0..cells).step_by(ROWS_PER_BLOCK * n_x) {
            let len = (cells - block).min(ROWS_PER_BLOCK * n_x);
            row_stencils(params, &points[block..block + len], &dims, &mut stencils);
            for (ps, s) in p_s.iter_mut().zip(&stencils) {
                *ps = s.as_ref().map_or(0.0, |s| s.probability.read(p));
            }
            for c in 0..c_st {
                let src = &stereo[(n * c_st + c) * len_st..][..len_st];
                let dst = &mut volume[(n * c_out + c) * cells + block..][..len];
                for (d, s) in dst.iter_mut().zip(&stencils) {
                    if let Some(s) = s {
                        *d = s.stereo.read(src);
                    }
                }
            }
            for c in 0..c_sem {
                let src = &semantic[(n * c_sem + c) * len_sem..][..len_sem];
                let dst = &mut volume[(n * c_out + c_st + c) * cells + block..][..len];
                for ((d, s), &ps) in dst.iter_mut().zip(&stencils).zip(&p_s) {
                    if let Some(s) = s {
                        *d = s.semantic.read(src) * ps;
                    }
                }
            }
        }
    }
    let shape = (dims.batch, n_z, n_y, n_x);
    Ok(VoxelResampleOutput {
        volume_3d: Array::from_shape_vec((dims.batch, c_out, n_z, n_y, n_x), volume)
            .expect("shape matches length"),
        projected: Array::from_shape_vec((dims.batch, n_z, n_y, n_x, 3), projected)
            .expect("shape matches length"),
        valid: Array::from_shape_vec(shape, valid).expect("shape matches length"),
    })
}

/// Gradients of Eq. 2.
#[derive(Clone, Debug, PartialEq)]
pub struct VoxelResampleGrads {
    /// `∂L/∂V_st`, `(N, C_st, D_st, H_st, W_st)`.
    pub d_stereo_volume: Array5<f64>,
    /// `∂L/∂F_sem`, `(N, C_sem, H_sem, W_sem)`.
    pub d_semantic_feature: Array4<f64>,
    /// `∂L/∂P_st`, `(N, D_p, H_p, W_p)` — the true gradient; upstream detaches P_st
    /// here, so its autograd gives 0 through this path.
    pub d_depth_probability: Array4<f64>,
}

/// Eq. 2, backward. Same arguments as [`forward`], then `d_volume_3d`
/// `(N, C_st + C_sem, n_z, n_y, n_x)`, finite. Returns fresh gradients.
///
/// Differentiates, per counted voxel and channel:
/// * `out_st[c] = Σ_t w_t V_st[c, tap_t]` → `d_V_st[c, tap_t] += w_t · g_st[c]`;
/// * `out_sem[c] = f_s[c] · p_s` → `d_F_sem[c, tap_t] += w_t · (g_sem[c] · p_s)` and
///   `d_P_st[tap_t] += w_t · Σ_c g_sem[c] · f_s[c]` (the sum over `c` ascending).
///
/// Summation order, fixed: every gradient element starts at +0 and receives its
/// contributions voxel by voxel in layout order (`k`, `j`, `i` ascending), and within a
/// voxel tap by tap in the stencil order.
pub fn backward(
    stereo_volume: ArrayView5<f64>,
    semantic_feature: ArrayView4<f64>,
    depth_probability: ArrayView4<f64>,
    projection: ArrayView3<f64>,
    params: &VoxelResampleParams,
    d_volume_3d: ArrayView5<f64>,
) -> Result<VoxelResampleGrads> {
    let dims = check_inputs(
        &stereo_volume,
        &semantic_feature,
        &depth_probability,
        &projection,
        params,
    )?;
    backward_checked(
        dims,
        semantic_feature,
        depth_probability,
        projection,
        params,
        d_volume_3d,
    )
}

/// Forward and backward of Eq. 2 with the inputs checked once (the 1.4 GB of paper-size
/// inputs are scanned for non-finite values once, not twice): the same results, bit for
/// bit, as [`forward`] followed by [`backward`].
pub fn forward_backward(
    stereo_volume: ArrayView5<f64>,
    semantic_feature: ArrayView4<f64>,
    depth_probability: ArrayView4<f64>,
    projection: ArrayView3<f64>,
    params: &VoxelResampleParams,
    d_volume_3d: ArrayView5<f64>,
) -> Result<(VoxelResampleOutput, VoxelResampleGrads)> {
    let dims = check_inputs(
        &stereo_volume,
        &semantic_feature,
        &depth_probability,
        &projection,
        params,
    )?;
    let out = forward_checked(
        dims,
        stereo_volume.view(),
        semantic_feature.view(),
        depth_probability.view(),
        projection.view(),
        params,
    )?;
    let grads = backward_checked(
        dims,
        semantic_feature,
        depth_probability,
        projection,
        params,
        d_volume_3d,
    )?;
    Ok((out, grads))
}

/// The backward of Eq. 2 on inputs [`check_inputs`] has accepted; checks `d_volume_3d`.
/// (Eq. 2 is linear in `V_st`, so its values do not enter; only its extents, in `dims`.)
fn backward_checked(
    dims: Dims,
    semantic_feature: ArrayView4<f64>,
    depth_probability: ArrayView4<f64>,
    projection: ArrayView3<f64>,
    params: &VoxelResampleParams,
    d_volume_3d: ArrayView5<f64>,
) -> Result<VoxelResampleGrads> {
    let (c_st, c_sem) = (dims.c_st, dims.c_sem);
    let c_out = c_st + c_sem;
    let (n_z, n_y, n_x) = params.grid.layout_dims();
    let cells = n_z * n_y * n_x;
    ensure_shape(
        "d_volume_3d",
        &d_volume_3d,
        &[dims.batch, c_out, n_z, n_y, n_x],
        "(N, C_st + C_sem, n_z, n_y, n_x)",
    )?;
    ensure_finite("d_volume_3d", &d_volume_3d)?;
    let len_st = dims.stereo.0 * dims.stereo.1 * dims.stereo.2;
    let len_sem = dims.semantic.0 * dims.semantic.1;
    let len_p = dims.probability.0 * dims.probability.1 * dims.probability.2;
    let semantic = semantic_feature.as_standard_layout();
    let probability = depth_probability.as_standard_layout();
    let g_all = d_volume_3d.as_standard_layout();
    let semantic = semantic.as_slice().expect("standard layout");
    let probability = probability.as_slice().expect("standard layout");
    let g_all = g_all.as_slice().expect("standard layout");

    let mut d_stereo = vec![0.0; dims.batch * c_st * len_st];
    let mut d_semantic = vec![0.0; dims.batch * c_sem * len_sem];
    let mut d_probability = vec![0.0; dims.batch * len_p];
    let mut stencils = Vec::with_capacity(ROWS_PER_BLOCK * n_x);
    let mut p_s = vec![0.0; ROWS_PER_BLOCK * n_x];
    let mut d_p_s = vec![0.0; ROWS_PER_BLOCK * n_x];
    for n in 0..dims.batch {
        let points = project_grid(
            &params.grid,
            &projection_matrix(&projection, n),
            &format!("projection[{n}]"),
        )?;
        let p = &probability[n * len_p..(n + 1) * len_p];
        for block in (0..cells).step_by(ROWS_PER_BLOCK * n_x) {
            let len = (cells - block).min(ROWS_PER_BLOCK * n_x);
            row_stencils(params, &points[block..block + len], &dims, &mut stencils);
            for (ps, s) in p_s.iter_mut().zip(&stencils) {
                *ps = s.as_ref().map_or(0.0, |s| s.probability.read(p));
            }
            // d_V_st[c, tap] += w · g_st[c].
            for c in 0..c_st {
                let g = &g_all[(n * c_out + c) * cells + block..][..len];
                let dst = &mut d_stereo[(n * c_st + c) * len_st..][..len_st];
                for (s, &gi) in stencils.iter().zip(g) {
                    if let Some(s) = s {
                        s.stereo.scatter(dst, gi);
                    }
                }
            }
            // d_F_sem[c, tap] += w · (g_sem[c] · p_s); d_p_s = Σ_c g_sem[c] · f_s[c].
            d_p_s.fill(0.0);
            for c in 0..c_sem {
                let g = &g_all[(n * c_out + c_st + c) * cells + block..][..len];
                let f = &semantic[(n * c_sem + c) * len_sem..][..len_sem];
                let dst = &mut d_semantic[(n * c_sem + c) * len_sem..][..len_sem];
                for (((s, &gi), &ps), dps) in stencils.iter().zip(g).zip(&p_s).zip(d_p_s.iter_mut())
                {
                    if let Some(s) = s {
                        s.semantic.scatter(dst, gi * ps);
                        *dps += gi * s.semantic.read(f);
                    }
                }
            }
            // d_P_st[tap] += w · d_p_s.
            let dst = &mut d_probability[n * len_p..(n + 1) * len_p];
            for (s, &dps) in stencils.iter().zip(&d_p_s) {
                if let Some(s) = s {
                    s.probability.scatter(dst, dps);
                }
            }
        }
    }
    let (d_st_d, h_st, w_st) = dims.stereo;
    let (d_p_d, h_p, w_p) = dims.probability;
    Ok(VoxelResampleGrads {
        d_stereo_volume: Array::from_shape_vec((dims.batch, c_st, d_st_d, h_st, w_st), d_stereo)
            .expect("shape matches length")
            .into_dimensionality::<Ix5>()
            .expect("rank 5"),
        d_semantic_feature: Array::from_shape_vec(
            (dims.batch, c_sem, dims.semantic.0, dims.semantic.1),
            d_semantic,
        )
        .expect("shape matches length")
        .into_dimensionality::<Ix4>()
        .expect("rank 4"),
        d_depth_probability: Array::from_shape_vec((dims.batch, d_p_d, h_p, w_p), d_probability)
            .expect("shape matches length"),
    })
}
