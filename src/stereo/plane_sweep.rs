//! The plane-sweep volume in stereo space — paper Sec. 3.1, Eq. 1; spec page
//! `spec/plane_sweep.md`.
//!
//! ```text
//! V_st(u, v, w) = concat[ F_L(u, v),  F_R(u − f·L / (d(w) · s_F), v) ]          (1)
//! ```
//!
//! with `d(w)` from [`crate::depth_bins`], `f·L` the focal length times the baseline in
//! image pixels (one value per sample), and `s_F` the feature stride (image pixels per
//! feature pixel). A volume subsampling factor `k` generalises the equation to the
//! authors' code, which builds the volume at every `k`-th pixel of full-resolution
//! features:
//!
//! ```text
//! volume[n, c,     w, v, u] = feat_left [n, c, k·v, k·u]                          c < C
//! volume[n, C + c, w, v, u] = feat_right[n, c, k·v, x(n, w, u)]  (linear in x)   c < C
//! x(n, w, u) = k·u − f·L[n] / (d(w) · s_F)
//! ```
//!
//! The row `k·v` is always an integer, so only the column is interpolated, linearly,
//! with one of two [`BorderRule`]s. The op is linear in both feature maps; its backward
//! is the exact transpose of the forward (no gradient flows to `f·L` or to the depths,
//! as upstream).
//!
//! Layouts: `feat_left`, `feat_right` `(N, C, H, W)`; `focal_baseline` `(N)`;
//! `volume` `(N, 2C, D, H/k, W/k)`. `H` and `W` must be divisible by `k`.

pub mod cases;
pub mod f32_model;
pub mod op;

use ndarray::{Array4, Array5, ArrayView1, ArrayView4, ArrayView5, ArrayViewMut5};
use serde::{Deserialize, Serialize};

use crate::depth_bins::DepthBins;
use crate::profile::Profile;
use crate::sampling::axis_taps;
use crate::tensor::{ensure_finite, ensure_shape};
use crate::{Error, Result};

/// How the right feature is read at a column `x` that may fall outside `[0, W − 1]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BorderRule {
    /// The authors' CUDA kernel: exactly 0 unless `0 <= x <= W − 1`; inside, linear
    /// interpolation between `floor(x)` and `floor(x) + 1`, the latter clamped to
    /// `W − 1` (so `x = W − 1` reads the last column with weight 1).
    UpstreamCuda,
    /// Zero padding as PyTorch `grid_sample(padding_mode="zeros")` does it: the feature
    /// row is extended by zeros and interpolated linearly, so each of the two taps
    /// `floor(x)`, `floor(x) + 1` that falls outside contributes 0 on its own. Columns in
    /// `(−1, 0)` and `(W − 1, W)` give partial values.
    ZerosPadding,
}

/// Parameters of Eq. 1. Every field is explicit; [`PlaneSweepParams::for_profile`]
/// gives each profile's defaults at the paper's size.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlaneSweepParams {
    /// The profile these values were taken from (recorded for provenance; the other
    /// fields decide the result).
    pub profile: Profile,
    /// The depth levels `d(w)`.
    pub depth_bins: DepthBins,
    /// `s_F`: image pixels per feature pixel. Feature pixel `i` is taken to sit at image
    /// pixel `s_F · i` (corner-aligned), which is what dividing the disparity by `s_F`
    /// in Eq. 1 means.
    pub feature_stride: f64,
    /// `k`: the volume is built at every `k`-th feature pixel, rows and columns.
    pub subsample: usize,
    /// How columns outside the feature map are read.
    pub border: BorderRule,
}

impl PlaneSweepParams {
    /// Each profile's defaults at the paper's size.
    ///
    /// * Paper: features at 1/4 resolution (`s_F = 4`), a volume at every feature
    ///   pixel (`k = 1`), `d(w) = w · 0.8 + 2` over 72 levels, [`BorderRule::ZerosPadding`].
    /// * Upstream: full-resolution features (`s_F = 1`, the U-Net of Table 1), the volume
    ///   at every 4th pixel (`k = 4`), centres `(w + 0.5) · 0.8 + 2`,
    ///   [`BorderRule::UpstreamCuda`].
    ///
    /// Both sample the same image-space points; `spec/plane_sweep.md` explains the
    /// choice of border rule.
    pub fn for_profile(profile: Profile) -> Self {
        let depth_bins = DepthBins::cost_volume_default(profile);
        match profile {
            Profile::Paper => PlaneSweepParams {
                profile,
                depth_bins,
                feature_stride: 4.0,
                subsample: 1,
                border: BorderRule::ZerosPadding,
            },
            Profile::Upstream => PlaneSweepParams {
                profile,
                depth_bins,
                feature_stride: 1.0,
                subsample: 4,
                border: BorderRule::UpstreamCuda,
            },
        }
    }

    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        self.depth_bins.validate("depth_bins")?;
        crate::domain::positive_at_most(
            "feature_stride",
            self.feature_stride,
            crate::domain::MAX_EXTENT,
        )?;
        if self.subsample == 0 {
            return Err(Error::param("subsample", "must be at least 1"));
        }
        Ok(())
    }

    /// The disparity in feature pixels for sample `n`'s `f·L` and level `w`:
    /// `f·L / (d(w) · s_F)`, evaluated in exactly that order.
    pub fn disparity(&self, focal_baseline: f64, w: usize) -> f64 {
        focal_baseline / (self.depth_bins.depth(w) * self.feature_stride)
    }

    /// The right-feature column read for volume column `u` at level `w`:
    /// `x = k·u − f·L / (d(w) · s_F)`.
    pub fn sample_column(&self, focal_baseline: f64, w: usize, u: usize) -> f64 {
        (self.subsample * u) as f64 - self.disparity(focal_baseline, w)
    }
}

/// The (at most two) columns and weights that make up one right-feature sample.
///
/// A sample reads `Σ weight · feat_right[.., column]` over the present taps, in the
/// order `first`, `second`. With `λ = x − floor(x)`, the weights are `1 − λ` on
/// `floor(x)` and `λ` on `floor(x) + 1`; which taps are present depends on the
/// [`BorderRule`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Taps {
    /// `(column, weight)` of `floor(x)`, if read.
    pub first: Option<(usize, f64)>,
    /// `(column, weight)` of `floor(x) + 1` (or of the clamped last column), if read.
    pub second: Option<(usize, f64)>,
}

impl Taps {
    /// No tap: the sample lies outside the row and reads nothing.
    pub const NONE: Taps = Taps {
        first: None,
        second: None,
    };

    /// The interpolated value of `row` (one feature row of width `W`).
    pub fn read(&self, row: &[f64]) -> f64 {
        match (self.first, self.second) {
            (Some((c0, w0)), Some((c1, w1))) => w0 * row[c0] + w1 * row[c1],
            (Some((c0, w0)), None) => w0 * row[c0],
            (None, Some((c1, w1))) => w1 * row[c1],
            (None, None) => 0.0,
        }
    }

    /// Adds `weight · g` into `row` for each present tap (the transpose of [`Taps::read`]).
    pub fn scatter(&self, row: &mut [f64], g: f64) {
        if let Some((c0, w0)) = self.first {
            row[c0] += w0 * g;
        }
        if let Some((c1, w1)) = self.second {
            row[c1] += w1 * g;
        }
    }
}

/// The taps of a sample at column `x` in a row of `width >= 1` columns.
///
/// At an integer `x` the second tap has weight exactly 0: the value (and the gradient
/// with respect to the features) is that of the right-hand piece, i.e. `floor` is
/// taken, as in PyTorch `grid_sample` and the authors' kernel.
pub fn taps(x: f64, width: usize, border: BorderRule) -> Taps {
    let last = width as f64 - 1.0;
    match border {
        BorderRule::UpstreamCuda => {
            if !(x >= 0.0 && x <= last) {
                return Taps::NONE;
            }
            let x0 = x.floor();
            if x0 >= last {
                // Only reachable at x = W − 1: the kernel clamps both taps there.
                return Taps {
                    first: Some((width - 1, 1.0)),
                    second: None,
                };
            }
            let lambda = x - x0;
            let c0 = x0 as usize;
            Taps {
                first: Some((c0, 1.0 - lambda)),
                second: Some((c0 + 1, lambda)),
            }
        }
        BorderRule::ZerosPadding => {
            // The zero-padded linear rule of PyTorch's grid_sample along one axis: the
            // same sampler Eq. 2 uses (its first weight `(x0 + 1) − x` equals `1 − λ`
            // bit for bit wherever that tap is read, i.e. for x >= 0). At x <= −1 no tap
            // is read (at x = −1 the one inside would have weight 0), so the value is +0.
            if x.is_nan() || x <= -1.0 {
                return Taps::NONE;
            }
            let [first, second] = axis_taps(x, width);
            Taps { first, second }
        }
    }
}

/// Checks the inputs of Eq. 1 and returns `(N, C, H, W)`.
fn check_inputs(
    feat_left: &ArrayView4<f64>,
    feat_right: &ArrayView4<f64>,
    focal_baseline: &ArrayView1<f64>,
    params: &PlaneSweepParams,
) -> Result<(usize, usize, usize, usize)> {
    params.validate()?;
    let (n, c, h, w) = feat_left.dim();
    let k = params.subsample;
    if n == 0 || c == 0 || h == 0 || w == 0 || h % k != 0 || w % k != 0 {
        return Err(Error::shape(
            "feat_left",
            format!("(N, C, H, W) with every extent >= 1 and H, W divisible by subsample k = {k}"),
            feat_left.shape(),
        ));
    }
    ensure_shape(
        "feat_right",
        feat_right,
        &[n, c, h, w],
        "(N, C, H, W) of feat_left",
    )?;
    ensure_shape("focal_baseline", focal_baseline, &[n], "(N)")?;
    ensure_finite("feat_left", feat_left)?;
    ensure_finite("feat_right", feat_right)?;
    for (i, &fl) in focal_baseline.iter().enumerate() {
        if !(fl.is_finite() && fl > 0.0) {
            return Err(Error::value(
                format!("focal_baseline[{i}]"),
                format!("f·L must be finite and > 0 (image pixels), got {fl}"),
            ));
        }
    }
    Ok((n, c, h, w))
}

/// The taps for every `(level w, volume column u)` of sample `n`: the sample positions
/// do not depend on the channel or the row.
fn taps_table(focal_baseline: f64, params: &PlaneSweepParams, width: usize) -> Vec<Taps> {
    let w_out = width / params.subsample;
    let mut table = Vec::with_capacity(params.depth_bins.count * w_out);
    for level in 0..params.depth_bins.count {
        for u in 0..w_out {
            let x = params.sample_column(focal_baseline, level, u);
            table.push(taps(x, width, params.border));
        }
    }
    table
}

/// Eq. 1, forward.
///
/// * `feat_left`, `feat_right` — `F_L`, `F_R`, `(N, C, H, W)`, finite.
/// * `focal_baseline` — `f·L` per sample in image pixels, `(N)`, finite and > 0.
/// * returns `volume` — `(N, 2C, D, H/k, W/k)`; channels `[0, C)` are the left feature,
///   `[C, 2C)` the sampled right feature.
///
/// ```
/// use liga_ref::plane_sweep::{forward, PlaneSweepParams, BorderRule};
/// use liga_ref::depth_bins::DepthBins;
/// use liga_ref::profile::Profile;
/// use ndarray::{Array1, Array4};
///
/// // One channel, one row, 4 columns; one depth level with a disparity of exactly 1 px.
/// let params = PlaneSweepParams {
///     profile: Profile::Paper,
///     depth_bins: DepthBins { z_min: 2.0, v_d: 1.0, count: 1, offset: 0.0 },
///     feature_stride: 1.0,
///     subsample: 1,
///     border: BorderRule::UpstreamCuda,
/// };
/// let left = Array4::from_shape_vec((1, 1, 1, 4), vec![1.0, 2.0, 3.0, 4.0]).unwrap();
/// let right = Array4::from_shape_vec((1, 1, 1, 4), vec![10.0, 20.0, 30.0, 40.0]).unwrap();
/// let fl = Array1::from_vec(vec![2.0]); // f·L / d(0) = 2 / 2 = 1 pixel
/// let v = forward(left.view(), right.view(), fl.view(), &params).unwrap();
/// assert_eq!(v.shape(), &[1, 2, 1, 1, 4]);
/// // Right half: column u − 1, and 0 where u − 1 < 0.
/// assert_eq!(v.slice(ndarray::s![0, 1, 0, 0, ..]).to_vec(), vec![0.0, 10.0, 20.0, 30.0]);
/// ```
pub fn forward(
    feat_left: ArrayView4<f64>,
    feat_right: ArrayView4<f64>,
    focal_baseline: ArrayView1<f64>,
    params: &PlaneSweepParams,
) -> Result<Array5<f64>> {
    let dims = check_inputs(&feat_left, &feat_right, &focal_baseline, params)?;
    let mut volume = Array5::zeros(volume_shape(dims, params));
    let out = volume
        .as_slice_mut()
        .expect("a fresh array is in standard layout");
    write_volume(&feat_left, &feat_right, &focal_baseline, params, dims, out);
    Ok(volume)
}

/// Eq. 1, forward, into a caller's buffer: the same values as [`forward`], written into
/// `volume` `(N, 2C, D, H/k, W/k)`, which must be in standard (row-major, contiguous)
/// layout. Every element is overwritten. Reusing one buffer across calls saves the
/// first-touch cost of a fresh allocation (about 0.35 s for the paper's 0.92 GB volume
/// on the benchmark machine).
pub fn forward_into(
    feat_left: ArrayView4<f64>,
    feat_right: ArrayView4<f64>,
    focal_baseline: ArrayView1<f64>,
    params: &PlaneSweepParams,
    mut volume: ArrayViewMut5<f64>,
) -> Result<()> {
    let dims = check_inputs(&feat_left, &feat_right, &focal_baseline, params)?;
    let (n, c2, d, h, w) = volume_shape(dims, params);
    if volume.shape() != [n, c2, d, h, w] {
        return Err(Error::shape(
            "volume",
            format!("(N, 2C, D, H/k, W/k) = {:?}", [n, c2, d, h, w]),
            volume.shape(),
        ));
    }
    let shape = volume.shape().to_vec();
    let out = volume.as_slice_mut().ok_or_else(|| {
        Error::shape(
            "volume",
            "a contiguous row-major (standard layout) array",
            &shape,
        )
    })?;
    write_volume(&feat_left, &feat_right, &focal_baseline, params, dims, out);
    Ok(())
}

/// `(N, 2C, D, H/k, W/k)` for inputs `(N, C, H, W)`.
fn volume_shape(
    (n_batch, channels, height, width): (usize, usize, usize, usize),
    params: &PlaneSweepParams,
) -> (usize, usize, usize, usize, usize) {
    let k = params.subsample;
    (
        n_batch,
        2 * channels,
        params.depth_bins.count,
        height / k,
        width / k,
    )
}

/// The body of Eq. 1 on checked inputs. `out` is the volume, row-major; it is written
/// in memory order, one row of `W/k` values at a time: for each sample, channels
/// `[0, C)` (left), then `[C, 2C)` (right); within a channel, level, row.
fn write_volume(
    feat_left: &ArrayView4<f64>,
    feat_right: &ArrayView4<f64>,
    focal_baseline: &ArrayView1<f64>,
    params: &PlaneSweepParams,
    (n_batch, channels, height, width): (usize, usize, usize, usize),
    out: &mut [f64],
) {
    let k = params.subsample;
    let (h_out, w_out, levels) = (height / k, width / k, params.depth_bins.count);
    let left = feat_left.as_standard_layout();
    let right = feat_right.as_standard_layout();
    let left = left.as_slice().expect("standard layout");
    let right = right.as_slice().expect("standard layout");
    let mut rows = out.chunks_exact_mut(w_out);
    let mut next_row = || {
        rows.next()
            .expect("the volume has one row per (n, channel, level, v)")
    };
    for n in 0..n_batch {
        let table = taps_table(focal_baseline[n], params, width);
        // Channels [0, C): F_L at (k·v, k·u), the same at every level w.
        for c in 0..channels {
            let feature = (n * channels + c) * height * width;
            for _level in 0..levels {
                for v in 0..h_out {
                    let row = feature + k * v * width;
                    let left_row = &left[row..row + width];
                    for (u, dst) in next_row().iter_mut().enumerate() {
                        *dst = left_row[k * u];
                    }
                }
            }
        }
        // Channels [C, 2C): F_R sampled at column x(n, w, u), row k·v.
        for c in 0..channels {
            let feature = (n * channels + c) * height * width;
            for level in 0..levels {
                let level_taps = &table[level * w_out..(level + 1) * w_out];
                for v in 0..h_out {
                    let row = feature + k * v * width;
                    let right_row = &right[row..row + width];
                    for (dst, t) in next_row().iter_mut().zip(level_taps) {
                        *dst = t.read(right_row);
                    }
                }
            }
        }
    }
}

/// Gradients of Eq. 1 with respect to both feature maps.
#[derive(Clone, Debug, PartialEq)]
pub struct PlaneSweepGrads {
    /// `∂L/∂feat_left`, `(N, C, H, W)`; zero off the `k`-grid.
    pub d_feat_left: Array4<f64>,
    /// `∂L/∂feat_right`, `(N, C, H, W)`; zero on rows off the `k`-grid.
    pub d_feat_right: Array4<f64>,
}

/// Eq. 1, backward: the exact transpose of [`forward`] applied to `d_volume`.
///
/// Same arguments as [`forward`] (the features only fix shapes: the op is linear), then
/// `d_volume` `(N, 2C, D, H/k, W/k)`, finite. Returns fresh gradients.
///
/// Summation order, fixed: for each `n`, `c`, contributions are added for level `w`
/// ascending, then row, then column ascending, and within one sample the tap at
/// `floor(x)` before the one at `floor(x) + 1`, each as `weight · g` onto a running sum
/// that starts at +0.
///
/// Unlike the authors' kernel, taps with weights below 1e-10 are not skipped (see
/// `spec/plane_sweep.md`, "Backward").
pub fn backward(
    feat_left: ArrayView4<f64>,
    feat_right: ArrayView4<f64>,
    focal_baseline: ArrayView1<f64>,
    params: &PlaneSweepParams,
    d_volume: ArrayView5<f64>,
) -> Result<PlaneSweepGrads> {
    let (n_batch, channels, height, width) =
        check_inputs(&feat_left, &feat_right, &focal_baseline, params)?;
    let k = params.subsample;
    let (h_out, w_out, levels) = (height / k, width / k, params.depth_bins.count);
    ensure_shape(
        "d_volume",
        &d_volume,
        &[n_batch, 2 * channels, levels, h_out, w_out],
        "(N, 2C, D, H/k, W/k)",
    )?;
    ensure_finite("d_volume", &d_volume)?;
    let d_volume = d_volume.as_standard_layout();
    let g = d_volume.as_slice().expect("standard layout");

    let mut d_left = vec![0.0; n_batch * channels * height * width];
    let mut d_right = vec![0.0; n_batch * channels * height * width];
    let plane = h_out * w_out;
    for n in 0..n_batch {
        let table = taps_table(focal_baseline[n], params, width);
        for c in 0..channels {
            let feature = (n * channels + c) * height * width;
            let in_left = ((n * 2 * channels + c) * levels) * plane;
            let in_right = ((n * 2 * channels + channels + c) * levels) * plane;
            for level in 0..levels {
                let level_taps = &table[level * w_out..(level + 1) * w_out];
                for v in 0..h_out {
                    let row = feature + k * v * width;
                    let at = level * plane + v * w_out;
                    let g_left = &g[in_left + at..in_left + at + w_out];
                    let d_left_row = &mut d_left[row..row + width];
                    for (u, &gl) in g_left.iter().enumerate() {
                        d_left_row[k * u] += gl;
                    }
                    let g_right = &g[in_right + at..in_right + at + w_out];
                    let d_right_row = &mut d_right[row..row + width];
                    for (t, &gr) in level_taps.iter().zip(g_right) {
                        t.scatter(d_right_row, gr);
                    }
                }
            }
        }
    }
    let shape = (n_batch, channels, height, width);
    Ok(PlaneSweepGrads {
        d_feat_left: Array4::from_shape_vec(shape, d_left).expect("shape matches length"),
        d_feat_right: Array4::from_shape_vec(shape, d_right).expect("shape matches length"),
    })
}
