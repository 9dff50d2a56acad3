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

use nalgebra::Matrix3x4;
use ndarray::{Array, Array4, Array5, ArrayView3, ArrayView4, ArrayView5, Ix4, Ix5};
use serde::{Deserialize, Serialize};

use crate::depth_bins::DepthBins;
use crate::profile::Profile;
use crate::sampling::{bilinear_stencil, trilinear_stencil, Stencil};
use crate::tensor::{ensure_finite, ensure_shape};
use crate::voxel_grid::{project_grid, Projected, VoxelGrid};
use crate::{Error, Result};

/// The KITTI image size upstream normalises by: the 320-row crop, padded to a multiple
/// of 32 columns (1242 → 1248) by the collate function (`stereo_dataset_template.py`).
pub const UPSTREAM_IMAGE_SIZE: (usize, usize) = (320, 1248);

/// The unpadded width of most KITTI images: upstream's `image_shape[1]`, the bound of
/// its validity test.
pub const UPSTREAM_VALID_WIDTH: f64 = 1242.0;

/// The upstream depth range `[CV_DEPTH_MIN, CV_DEPTH_MAX]`, metres (`POINT_CLOUD_RANGE`
/// x limits in the LiDAR frame).
pub const UPSTREAM_DEPTH_RANGE: (f64, f64) = (2.0, 59.6);

/// `grid_sample`'s normalisation: `((c − lo) / (hi − lo)) · 2 − 1`, in that order.
pub fn normalise(c: f64, lo: f64, hi: f64) -> f64 {
    ((c - lo) / (hi - lo)) * 2.0 - 1.0
}

/// `grid_sample(align_corners=True)`'s unnormalisation onto `size` nodes:
/// `((n + 1) / 2) · (size − 1)`, in that order (ATen `grid_sampler_unnormalize`).
pub fn unnormalise_align_corners(n: f64, size: usize) -> f64 {
    ((n + 1.0) / 2.0) * (size as f64 - 1.0)
}

/// How a pixel coordinate (`u` or `v`, in the projection's units) becomes a continuous
/// index into a sampled tensor.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum AxisRule {
    /// `i = (c − origin) / step` (paper: K_F already gives feature pixels, `step = 1`;
    /// a tensor at `s` times K_F's resolution has `step = 1/s`).
    Affine {
        /// The coordinate of node 0.
        origin: f64,
        /// The coordinate distance between nodes.
        step: f64,
    },
    /// Upstream: `n = ((c − lo)/(hi − lo))·2 − 1`, then `i = ((n + 1)/2)·(size − 1)`
    /// with `size` the tensor's own extent on that axis: `lo` and `hi` land on its first
    /// and last node whatever its resolution.
    AlignCorners {
        /// The coordinate mapped to node 0 (upstream: the crop's first column, 0).
        lo: f64,
        /// The coordinate mapped to the last node (upstream: image width − 1).
        hi: f64,
    },
}

impl AxisRule {
    /// The continuous index of coordinate `c` on an axis of `size` nodes.
    pub fn index(&self, c: f64, size: usize) -> f64 {
        match *self {
            AxisRule::Affine { origin, step } => (c - origin) / step,
            AxisRule::AlignCorners { lo, hi } => {
                unnormalise_align_corners(normalise(c, lo, hi), size)
            }
        }
    }

    fn validate(&self, field: &str) -> Result<()> {
        match *self {
            AxisRule::Affine { origin, step } => {
                if !origin.is_finite() {
                    return Err(Error::param(format!("{field}.origin"), "must be finite"));
                }
                if !(step.is_finite() && step > 0.0) {
                    return Err(Error::param(
                        format!("{field}.step"),
                        format!("must be finite and > 0, got {step}"),
                    ));
                }
            }
            AxisRule::AlignCorners { lo, hi } => {
                if !(lo.is_finite() && hi.is_finite() && hi > lo) {
                    return Err(Error::param(
                        field.to_string(),
                        format!("need finite lo < hi, got lo = {lo}, hi = {hi}"),
                    ));
                }
            }
        }
        Ok(())
    }
}

/// How the camera depth `z` becomes a continuous depth index.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum DepthRule {
    /// `i = d⁻¹(z) = (z − z_min)/v_d − offset` ([`DepthBins::index_of_depth`]); the
    /// paper has offset 0. `levels.count` must equal the tensor's depth extent.
    Bins {
        /// The tensor's depth levels.
        levels: DepthBins,
    },
    /// Upstream: `n = ((z − lo)/(hi − lo))·2 − 1`, `i = ((n + 1)/2)·(D − 1)`.
    AlignCorners {
        /// Depth mapped to level 0 (upstream `CV_DEPTH_MIN` = 2 m).
        lo: f64,
        /// Depth mapped to level D − 1 (upstream `CV_DEPTH_MAX` = 59.6 m).
        hi: f64,
    },
}

impl DepthRule {
    /// The continuous depth index of `z` in a tensor of `depth` levels.
    pub fn index(&self, z: f64, depth: usize) -> f64 {
        match *self {
            DepthRule::Bins { levels: bins } => bins.index_of_depth(z),
            DepthRule::AlignCorners { lo, hi } => {
                unnormalise_align_corners(normalise(z, lo, hi), depth)
            }
        }
    }

    fn validate(&self, field: &str) -> Result<()> {
        match *self {
            DepthRule::Bins { levels: bins } => bins.validate(&format!("{field}.levels")),
            DepthRule::AlignCorners { lo, hi } => AxisRule::AlignCorners { lo, hi }.validate(field),
        }
    }

    fn check_levels(&self, field: &str, tensor: &str, depth: usize) -> Result<()> {
        if let DepthRule::Bins { levels: bins } = self {
            if bins.count != depth {
                return Err(Error::param(
                    format!("{field}.levels.count"),
                    format!(
                        "must equal the depth extent of `{tensor}`, {depth}; got {}",
                        bins.count
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// Index rules of a 2D tensor `(.., H, W)`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PixelIndex {
    /// Column rule (from `u`).
    pub u: AxisRule,
    /// Row rule (from `v`).
    pub v: AxisRule,
}

/// Index rules of a volume `(.., D, H, W)`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VolumeIndex {
    /// Column rule (from `u`).
    pub u: AxisRule,
    /// Row rule (from `v`).
    pub v: AxisRule,
    /// Depth rule (from the camera depth `z`).
    pub depth: DepthRule,
}

/// Which voxels count; the others are exactly +0 in every channel and get no gradient.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum Validity {
    /// Every voxel counts: Eq. 2 has no mask; zero padding alone handles the outside.
    All,
    /// Upstream (`liga_backbone.py`, `forward`): `0 <= u <= width`, `0 <= v <= height`
    /// (closed at both ends, in the projection's pixel units) and `−1 <= z_n <= 1` with
    /// `z_n = ((z − z_lo)/(z_hi − z_lo))·2 − 1`.
    Upstream {
        /// `image_shape[1]`, the unpadded image width (pixels).
        width: f64,
        /// `image_shape[0]`, the unpadded image height.
        height: f64,
        /// `CV_DEPTH_MIN`.
        z_lo: f64,
        /// `CV_DEPTH_MAX`.
        z_hi: f64,
    },
}

impl Validity {
    /// Whether a projected voxel counts.
    pub fn accepts(&self, q: &Projected) -> bool {
        match *self {
            Validity::All => true,
            Validity::Upstream {
                width,
                height,
                z_lo,
                z_hi,
            } => {
                let z_n = normalise(q.depth, z_lo, z_hi);
                q.u >= 0.0
                    && q.u <= width
                    && q.v >= 0.0
                    && q.v <= height
                    && z_n >= -1.0
                    && z_n <= 1.0
            }
        }
    }

    fn validate(&self) -> Result<()> {
        if let Validity::Upstream {
            width,
            height,
            z_lo,
            z_hi,
        } = *self
        {
            if !(width.is_finite() && height.is_finite()) {
                return Err(Error::param(
                    "validity.upstream",
                    "width and height must be finite",
                ));
            }
            AxisRule::AlignCorners { lo: z_lo, hi: z_hi }
                .validate("validity.upstream.z_lo/z_hi")?;
        }
        Ok(())
    }
}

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
    ///   `z ∈ [2, 59.6]`; validity `0 <= u <= 1242`, `0 <= v <= 320`, `2 <= z <= 59.6`.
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
                        height: h_img as f64,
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

/// The stencils of one grid row (fixed `k`, `j`) of sample `n`: `None` for voxels the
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
    let mut stencils = Vec::with_capacity(n_x);
    let mut p_s = vec![0.0; n_x];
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
        // One grid row (fixed k, j) at a time; within it, channel by channel, so that
        // every output row is written contiguously. Rejected voxels stay +0.
        for kj in 0..n_z * n_y {
            row_stencils(
                params,
                &points[kj * n_x..(kj + 1) * n_x],
                &dims,
                &mut stencils,
            );
            for (ps, s) in p_s.iter_mut().zip(&stencils) {
                *ps = s.as_ref().map_or(0.0, |s| s.probability.read(p));
            }
            for c in 0..c_st {
                let src = &stereo[(n * c_st + c) * len_st..][..len_st];
                let dst = &mut volume[(n * c_out + c) * cells + kj * n_x..][..n_x];
                for (d, s) in dst.iter_mut().zip(&stencils) {
                    if let Some(s) = s {
                        *d = s.stereo.read(src);
                    }
                }
            }
            for c in 0..c_sem {
                let src = &semantic[(n * c_sem + c) * len_sem..][..len_sem];
                let dst = &mut volume[(n * c_out + c_st + c) * cells + kj * n_x..][..n_x];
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
    let mut stencils = Vec::with_capacity(n_x);
    let mut p_s = vec![0.0; n_x];
    let mut d_p_s = vec![0.0; n_x];
    for n in 0..dims.batch {
        let points = project_grid(
            &params.grid,
            &projection_matrix(&projection, n),
            &format!("projection[{n}]"),
        )?;
        let p = &probability[n * len_p..(n + 1) * len_p];
        for kj in 0..n_z * n_y {
            row_stencils(
                params,
                &points[kj * n_x..(kj + 1) * n_x],
                &dims,
                &mut stencils,
            );
            for (ps, s) in p_s.iter_mut().zip(&stencils) {
                *ps = s.as_ref().map_or(0.0, |s| s.probability.read(p));
            }
            // d_V_st[c, tap] += w · g_st[c].
            for c in 0..c_st {
                let g = &g_all[(n * c_out + c) * cells + kj * n_x..][..n_x];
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
                let g = &g_all[(n * c_out + c_st + c) * cells + kj * n_x..][..n_x];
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn profile_defaults_validate() {
        for p in Profile::ALL {
            VoxelResampleParams::for_profile(p).validate().unwrap();
        }
    }

    #[test]
    fn align_corners_maps_the_range_ends_onto_the_first_and_last_node() {
        let r = AxisRule::AlignCorners {
            lo: 0.0,
            hi: 1247.0,
        };
        assert_eq!(r.index(0.0, 312), 0.0);
        assert_eq!(r.index(1247.0, 312), 311.0);
        assert_eq!(r.index(1247.0, 1248), 1247.0);
        let d = DepthRule::AlignCorners { lo: 2.0, hi: 59.6 };
        assert_eq!(d.index(2.0, 72), 0.0);
        assert_eq!(d.index(59.6, 72), 71.0);
    }

    #[test]
    fn upstream_validity_is_closed_at_both_ends() {
        let v = Validity::Upstream {
            width: 1242.0,
            height: 320.0,
            z_lo: 2.0,
            z_hi: 59.6,
        };
        let q = |u, v_, z| Projected {
            u,
            v: v_,
            depth: z,
            h2: z,
        };
        assert!(v.accepts(&q(1242.0, 320.0, 59.6)));
        assert!(v.accepts(&q(0.0, 0.0, 2.0)));
        assert!(!v.accepts(&q(1242.0 + 1e-9, 10.0, 10.0)));
        assert!(!v.accepts(&q(-1e-12, 10.0, 10.0)));
        assert!(!v.accepts(&q(5.0, 5.0, 1.999_999_999)));
    }
}
