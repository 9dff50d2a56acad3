//! Index rules of Eq. 2: how a projected voxel centre `(u, v, z)` becomes a continuous
//! index into each sampled tensor, and which voxels count — paper Sec. 3.1 (`d⁻¹(z)`),
//! upstream `grid_sample(align_corners=True)` normalisation; spec page
//! `spec/voxel_resample.md`, "Index rules, exactly".
//!
//! ```text
//! Affine { origin, step }:   i = (c − origin) / step                     (paper, pixels)
//! Bins { levels }:           i = (z − z_min) / v_d − offset              (paper, depth)
//! AlignCorners { lo, hi }:   n = ((c − lo)/(hi − lo))·2 − 1,  i = ((n + 1)/2)·(size − 1)
//! ```
//!
//! each evaluated in exactly that order in f64, `size` being the sampled tensor's own
//! extent on that axis.

use serde::{Deserialize, Serialize};

use crate::depth_bins::DepthBins;
use crate::voxel_grid::Projected;
use crate::{Error, Result};

/// The KITTI image size upstream normalises by: the 320-row crop, padded to a multiple
/// of 32 columns (1242 → 1248) by the collate function (`stereo_dataset_template.py`).
pub const UPSTREAM_IMAGE_SIZE: (usize, usize) = (320, 1248);

/// The unpadded width of most KITTI images: upstream's `image_shape[1]`, the bound of
/// its validity test.
pub const UPSTREAM_VALID_WIDTH: f64 = 1242.0;

/// The original height of most KITTI images, 375 rows: upstream's `image_shape[0]`, the
/// other bound of its validity test. The KITTI loader overwrites `image_shape` with the
/// original image size after the 320-row crop (`liga/datasets/kitti/stereo_kitti_dataset.py`
/// L384, `data_dict['image_shape'] = img_shape`, read at L308 from the frame's info), so
/// voxels projecting into crop rows 320 to 375 count as valid.
pub const UPSTREAM_VALID_HEIGHT: f64 = 375.0;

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
    /// The paper's affine rule `index = (x − origin) / step`.
    pub fn affine(origin: f64, step: f64) -> Self {
        AxisRule::Affine { origin, step }
    }

    /// The continuous index of coordinate `c` on an axis of `size` nodes.
    pub fn index(&self, c: f64, size: usize) -> f64 {
        match *self {
            AxisRule::Affine { origin, step } => (c - origin) / step,
            AxisRule::AlignCorners { lo, hi } => {
                unnormalise_align_corners(normalise(c, lo, hi), size)
            }
        }
    }

    pub(crate) fn validate(&self, field: &str) -> Result<()> {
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
    /// The paper's depth-bin rule over `count` levels of `v_d` from `z_min`, offset 0.
    pub fn bins(z_min: f64, v_d: f64, count: usize) -> Self {
        DepthRule::Bins {
            levels: DepthBins {
                z_min,
                v_d,
                count,
                offset: 0.0,
            },
        }
    }

    /// The continuous depth index of `z` in a tensor of `depth` levels.
    pub fn index(&self, z: f64, depth: usize) -> f64 {
        match *self {
            DepthRule::Bins { levels: bins } => bins.index_of_depth(z),
            DepthRule::AlignCorners { lo, hi } => {
                unnormalise_align_corners(normalise(z, lo, hi), depth)
            }
        }
    }

    pub(crate) fn validate(&self, field: &str) -> Result<()> {
        match *self {
            DepthRule::Bins { levels: bins } => bins.validate(&format!("{field}.levels")),
            DepthRule::AlignCorners { lo, hi } => AxisRule::AlignCorners { lo, hi }.validate(field),
        }
    }

    pub(crate) fn check_levels(&self, field: &str, tensor: &str, depth: usize) -> Result<()> {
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
    /// Upstream (`liga/models/backbones_3d_stereo/liga_backbone.py` L331-334, `forward`):
    /// `0 <= u <= width`, `0 <= v <= height` (closed at both ends, in the projection's
    /// pixel units) and `−1 <= z_n <= 1` with `z_n = ((z − z_lo)/(z_hi − z_lo))·2 − 1`.
    /// `(height, width)` is `image_shape`, the original image size (e.g. 375 × 1242), not
    /// the 320-row crop.
    Upstream {
        /// `image_shape[1]`, the original image width (pixels).
        width: f64,
        /// `image_shape[0]`, the original image height (before the crop).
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
                    && (-1.0..=1.0).contains(&z_n)
            }
        }
    }

    pub(crate) fn validate(&self) -> Result<()> {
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
