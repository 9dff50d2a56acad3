//! Depth-error metrics of supplementary Table 4; spec page `spec/depth_loss.md`
//! (section "Metrics").
//!
//! For a predicted depth map `d̃` (upstream: the local soft-argmin,
//! [`crate::depth_estimate`]) and LiDAR ground truth `d*`, with `e = |d̃ − d*|` at the
//! valid pixels (`valid_min < d* < valid_max`):
//!
//! * **All**: per sample, the median of `e` and the fractions of `e > τ` for
//!   `τ ∈ {0.2, 0.4, 0.8, 1.6}` m. Table 4's "All" column is the mean of these over
//!   images.
//! * **Fg**: the same over the valid pixels whose box id is not 0.
//! * **Per box**: per sample and box `b` (box id `b + 1` in `box_id`), over its valid
//!   pixels: the median ground-truth depth ("distance"), the median error and the four
//!   fractions; a box with fewer than `box_min_points` valid pixels is skipped. Table 4's
//!   "Fg" column is the mean over counted boxes ([`DepthMetrics::box_mean`]).
//!
//! Each set's statistics are laid out as `[count, median, frac_0.2, frac_0.4,
//! frac_0.8, frac_1.6]`; a set with no element (or a skipped box) has its statistics
//! +0.0 with the count kept. Fractions are `(number of e > τ) / count` (strict `>`, as
//! upstream; see the spec for Table 4's "< 0.2m" header). No gradient: evaluation only.
//!
//! Layouts: `depth_pred`, `depth_gt`, `box_id` `(N, H, W)`.

pub mod cases;
pub mod f32_model;
pub mod op;

use ndarray::{Array1, Array2, Array3, ArrayView3};
use serde::{Deserialize, Serialize};

use crate::profile::Profile;
use crate::tensor::{ensure_finite, ensure_shape};
use crate::{Error, Result};

/// Error thresholds, metres (`depth_loss_head.py`, `for thresh in [0.2, 0.4, 0.8, 1.6]`;
/// Table 4 reports the first two).
pub const ERROR_THRESHOLDS: [f64; 4] = [0.2, 0.4, 0.8, 1.6];

/// The largest box id accepted (a guard against allocating per-box tables for
/// nonsense ids; KITTI images hold well under 100 boxes).
pub const MAX_BOX_ID: usize = 65_535;

/// Statistics per set: count, median, then one fraction per threshold.
pub const STATS_LEN: usize = 2 + ERROR_THRESHOLDS.len();

/// Per-box statistics: count, counted flag, median ground-truth depth, median error,
/// then one fraction per threshold.
pub const BOX_STATS_LEN: usize = 4 + ERROR_THRESHOLDS.len();

/// How the median of an even number of values is taken.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MedianRule {
    /// The lower of the two middle values (`torch.median`, which upstream uses).
    Lower,
    /// `(a + b) / 2` of the two middle values (NumPy's `median`; the paper does not say).
    Mean,
}

/// Parameters of the metrics.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DepthMetricsParams {
    /// Provenance only.
    pub profile: Profile,
    /// A pixel is valid when `valid_min < d* < valid_max`.
    pub valid_min: f64,
    /// See `valid_min`.
    pub valid_max: f64,
    /// The median of an even count.
    pub median: MedianRule,
    /// A box is counted when it has at least this many valid pixels. Paper (Table 4
    /// caption): "boxes with less than 5 ... points are ignored" → 5; upstream
    /// (`depth_loss_head.py`: `if torch.sum(fg_ids == idx) <= 5: continue`) → 6.
    pub box_min_points: usize,
}

impl DepthMetricsParams {
    /// Each profile's defaults (valid range as [`crate::depth_loss::DEFAULT_VALID_RANGE`]).
    pub fn for_profile(profile: Profile) -> Self {
        let (valid_min, valid_max) = crate::depth_loss::DEFAULT_VALID_RANGE;
        match profile {
            Profile::Paper => DepthMetricsParams {
                profile,
                valid_min,
                valid_max,
                median: MedianRule::Mean,
                box_min_points: 5,
            },
            Profile::Upstream => DepthMetricsParams {
                profile,
                valid_min,
                valid_max,
                median: MedianRule::Lower,
                box_min_points: 6,
            },
        }
    }

    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        if !(self.valid_min.is_finite()
            && self.valid_max.is_finite()
            && self.valid_min < self.valid_max)
        {
            return Err(Error::param(
                "valid_min",
                format!(
                    "need finite valid_min < valid_max, got {:?} and {:?}",
                    self.valid_min, self.valid_max
                ),
            ));
        }
        if self.box_min_points == 0 {
            return Err(Error::param("box_min_points", "must be at least 1"));
        }
        Ok(())
    }

    fn is_valid(&self, d_star: f64) -> bool {
        d_star > self.valid_min && d_star < self.valid_max
    }
}

/// The median of `values` (sorted in place, ascending by `f64::total_cmp`); +0.0 when
/// empty.
///
/// ```
/// use liga_ref::depth_metrics::{median, MedianRule};
/// assert_eq!(median(&mut [3.0, 1.0, 4.0, 2.0], MedianRule::Lower), 2.0);
/// assert_eq!(median(&mut [3.0, 1.0, 4.0, 2.0], MedianRule::Mean), 2.5);
/// ```
pub fn median(values: &mut [f64], rule: MedianRule) -> f64 {
    if values.is_empty() {
        return 0.0;
    }
    values.sort_by(f64::total_cmp);
    let n = values.len();
    if n % 2 == 1 {
        return values[n / 2];
    }
    let (a, b) = (values[n / 2 - 1], values[n / 2]);
    match rule {
        MedianRule::Lower => a,
        MedianRule::Mean => (a + b) / 2.0,
    }
}

/// `[count, median, frac_τ…]` of a set of errors.
pub fn error_stats(errors: &[f64], rule: MedianRule) -> [f64; STATS_LEN] {
    let mut out = [0.0; STATS_LEN];
    out[0] = errors.len() as f64;
    if errors.is_empty() {
        return out;
    }
    let mut sorted = errors.to_vec();
    out[1] = median(&mut sorted, rule);
    for (i, &tau) in ERROR_THRESHOLDS.iter().enumerate() {
        let above = errors.iter().filter(|&&e| e > tau).count();
        out[2 + i] = above as f64 / errors.len() as f64;
    }
    out
}

/// All metrics of a batch.
#[derive(Clone, Debug, PartialEq)]
pub struct DepthMetrics {
    /// `(N, 6)`: all valid pixels of each sample.
    pub all_stats: Array2<f64>,
    /// `(N, 6)`: valid foreground pixels (box id > 0) of each sample.
    pub fg_stats: Array2<f64>,
    /// `(N, B, 8)`: `[count, counted (1/0), median d*, median error, frac_τ…]` per box,
    /// `B` the largest box id in the batch.
    pub box_stats: Array3<f64>,
    /// `(6)`: `[boxes counted, mean median error, mean frac_τ…]` over the counted boxes
    /// of the batch, samples then boxes ascending; zeros after the count if none.
    pub box_mean: Array1<f64>,
}

/// Table 4's metrics.
///
/// * `depth_pred` — predicted depth, `(N, H, W)`, finite.
/// * `depth_gt` — LiDAR depth, `(N, H, W)`, finite (0 = no point).
/// * `box_id` — `(N, H, W)`: 0 for background, `b + 1` for box `b`; non-negative
///   integers.
///
/// ```
/// use liga_ref::depth_metrics::{forward, DepthMetricsParams};
/// use liga_ref::profile::Profile;
/// use ndarray::Array3;
/// let params = DepthMetricsParams::for_profile(Profile::Upstream);
/// let gt = Array3::from_shape_vec((1, 1, 4), vec![10.0, 20.0, 0.0, 30.0]).unwrap();
/// let pred = Array3::from_shape_vec((1, 1, 4), vec![10.5, 20.0, 7.0, 29.0]).unwrap();
/// let ids = Array3::<f64>::zeros((1, 1, 4));
/// let m = forward(pred.view(), gt.view(), ids.view(), &params).unwrap();
/// // errors 0.5, 0, 1 over 3 valid pixels: median 0.5, 2/3 above 0.2 and 0.4.
/// assert_eq!(m.all_stats.row(0).to_vec()[..3], [3.0, 0.5, 2.0 / 3.0]);
/// ```
pub fn forward(
    depth_pred: ArrayView3<f64>,
    depth_gt: ArrayView3<f64>,
    box_id: ArrayView3<f64>,
    params: &DepthMetricsParams,
) -> Result<DepthMetrics> {
    params.validate()?;
    let (n_batch, height, width) = depth_pred.dim();
    if n_batch == 0 || height == 0 || width == 0 {
        return Err(Error::shape(
            "depth_pred",
            "(N, H, W) with every extent >= 1",
            depth_pred.shape(),
        ));
    }
    ensure_shape(
        "depth_gt",
        &depth_gt,
        &[n_batch, height, width],
        "(N, H, W)",
    )?;
    ensure_shape("box_id", &box_id, &[n_batch, height, width], "(N, H, W)")?;
    ensure_finite("depth_pred", &depth_pred)?;
    ensure_finite("depth_gt", &depth_gt)?;
    let mut num_boxes = 0usize;
    for ((n, v, u), &b) in box_id.indexed_iter() {
        if !(b.is_finite() && b >= 0.0 && b.fract() == 0.0 && b <= MAX_BOX_ID as f64) {
            return Err(Error::value(
                format!("box_id[{n}, {v}, {u}]"),
                format!("must be an integer in [0, {MAX_BOX_ID}], got {b}"),
            ));
        }
        num_boxes = num_boxes.max(b as usize);
    }

    let mut all_stats = Array2::zeros((n_batch, STATS_LEN));
    let mut fg_stats = Array2::zeros((n_batch, STATS_LEN));
    let mut box_stats = Array3::zeros((n_batch, num_boxes, BOX_STATS_LEN));
    let mut counted = 0usize;
    let mut box_sums = [0.0; STATS_LEN - 1];
    for n in 0..n_batch {
        let mut all = Vec::new();
        let mut fg = Vec::new();
        let mut per_box_err: Vec<Vec<f64>> = vec![Vec::new(); num_boxes];
        let mut per_box_gt: Vec<Vec<f64>> = vec![Vec::new(); num_boxes];
        for v in 0..height {
            for u in 0..width {
                let d_star = depth_gt[[n, v, u]];
                if !params.is_valid(d_star) {
                    continue;
                }
                let e = (depth_pred[[n, v, u]] - d_star).abs();
                all.push(e);
                let b = box_id[[n, v, u]] as usize;
                if b > 0 {
                    fg.push(e);
                    per_box_err[b - 1].push(e);
                    per_box_gt[b - 1].push(d_star);
                }
            }
        }
        for (i, s) in error_stats(&all, params.median).iter().enumerate() {
            all_stats[[n, i]] = *s;
        }
        for (i, s) in error_stats(&fg, params.median).iter().enumerate() {
            fg_stats[[n, i]] = *s;
        }
        for b in 0..num_boxes {
            let count = per_box_err[b].len();
            box_stats[[n, b, 0]] = count as f64;
            if count < params.box_min_points {
                continue;
            }
            let stats = error_stats(&per_box_err[b], params.median);
            box_stats[[n, b, 1]] = 1.0;
            box_stats[[n, b, 2]] = median(&mut per_box_gt[b], params.median);
            for i in 1..STATS_LEN {
                box_stats[[n, b, 2 + i]] = stats[i];
                box_sums[i - 1] += stats[i];
            }
            counted += 1;
        }
    }
    let mut box_mean = Array1::zeros(STATS_LEN);
    box_mean[0] = counted as f64;
    if counted > 0 {
        for i in 1..STATS_LEN {
            box_mean[i] = box_sums[i - 1] / counted as f64;
        }
    }
    Ok(DepthMetrics {
        all_stats,
        fg_stats,
        box_stats,
        box_mean,
    })
}
