//! The float32 error model of the depth metrics (`spec/depth_loss.md`, "Float32 error
//! model (the metrics)"): an implementation that rounds `depth_pred`, `depth_gt` and the
//! parameters to float32 and computes the errors `e = |d̃ − d*|`, the medians and the
//! fractions in float32.
//!
//! With `u = 2⁻²⁴` (first order, before [`SAFETY`]):
//!
//! ```text
//! e            err(e) = u (|d̃| + |d*|) + u e
//! median       max over the set of err(e) (an order statistic is 1-Lipschitz in the
//!              largest input change), + u |median| for the mean of two middle values
//! distance     max over the box of u |d*| (+ u |median| for the mean rule)
//! fraction     u · fraction (one division of exact integers); counts exact
//! box_mean     (Σ_b err(stat_b) + (m − 1) u Σ_b |stat_b|) / m + u |mean|, m boxes counted
//! ```
//!
//! Unstable: a pixel's validity compares two rounded inputs, so (rounding being monotone)
//! float32 flips it exactly when `d* > valid_min` and `f32(d*) > f32(valid_min)` differ
//! (likewise at `valid_max`); that exempts its sample's `all_stats` row and, for a box
//! pixel, the `fg_stats` row, its box's `box_stats` row and all of `box_mean`. An error
//! within `SAFETY · (err(e) + u τ)` of a threshold `τ` exempts that threshold's fraction
//! in every set holding the pixel (and in `box_mean` if its box is counted). A median
//! whose set order float32 changes is continuous and covered by the allowance.

use ndarray::{Array1, Array2, Array3, ArrayView1, ArrayView2, ArrayView3};

use crate::depth_metrics::{DepthMetricsParams, MedianRule, ERROR_THRESHOLDS, STATS_LEN};
use crate::float32::{sum_error, F32Judgement, SAFETY, UNIT_ROUNDOFF};

const U: f64 = UNIT_ROUNDOFF;

/// Per set (one sample's all, fg, or one box): the largest error of an `e` and of a
/// `d*`, and which thresholds float32 can flip.
#[derive(Clone, Copy, Default)]
struct SetModel {
    max_err_e: f64,
    max_err_gt: f64,
    threshold_unstable: [bool; ERROR_THRESHOLDS.len()],
    validity_unstable: bool,
}

impl SetModel {
    fn add(&mut self, err_e: f64, err_gt: f64, near: &[bool; ERROR_THRESHOLDS.len()]) {
        self.max_err_e = self.max_err_e.max(err_e);
        self.max_err_gt = self.max_err_gt.max(err_gt);
        for (t, &n) in self.threshold_unstable.iter_mut().zip(near) {
            *t |= n;
        }
    }
}

fn median_err(max_err: f64, median: f64, rule: MedianRule, count: f64) -> f64 {
    let even = count > 0.0 && count % 2.0 == 0.0;
    max_err
        + if rule == MedianRule::Mean && even {
            U * median.abs()
        } else {
            0.0
        }
}

/// Bounds and exemptions of one `[count, median, frac…]` row from `stats` (the oracle's).
fn stats_row(
    j: &mut F32Judgement,
    name: &str,
    flat0: usize,
    stats: ArrayView1<f64>,
    set: &SetModel,
    rule: MedianRule,
    bound: &mut [f64],
) {
    bound[0] = 0.0;
    bound[1] = median_err(set.max_err_e, stats[1], rule, stats[0]);
    for i in 0..ERROR_THRESHOLDS.len() {
        bound[2 + i] = U * stats[2 + i].abs();
        if set.threshold_unstable[i] {
            j.unstable(name, flat0 + 2 + i);
        }
    }
    if set.validity_unstable {
        for k in 0..bound.len() {
            j.unstable(name, flat0 + k);
        }
    }
}

/// The oracle's results of one case (the sets' medians and fractions are read from
/// them).
pub struct OracleStats<'a> {
    /// `all_stats`, `(N, 6)`.
    pub all_stats: ArrayView2<'a, f64>,
    /// `fg_stats`, `(N, 6)`.
    pub fg_stats: ArrayView2<'a, f64>,
    /// `box_stats`, `(N, B, 8)`.
    pub box_stats: ArrayView3<'a, f64>,
    /// `box_mean`, `(6)`.
    pub box_mean: ArrayView1<'a, f64>,
}

/// The float32 judgement of one depth-metrics case.
pub fn judge(
    params: &DepthMetricsParams,
    pred: ArrayView3<f64>,
    gt: ArrayView3<f64>,
    ids: ArrayView3<f64>,
    oracle: &OracleStats,
) -> F32Judgement {
    let (all_stats, fg_stats, box_stats, box_mean) = (
        oracle.all_stats,
        oracle.fg_stats,
        oracle.box_stats,
        oracle.box_mean,
    );
    let (n_batch, height, width) = pred.dim();
    let num_boxes = box_stats.dim().1;
    let r = |v: f64| v as f32 as f64;
    let mut j = F32Judgement::new();
    let mut all_b = Array2::<f64>::zeros((n_batch, STATS_LEN));
    let mut fg_b = Array2::<f64>::zeros((n_batch, STATS_LEN));
    let mut box_b = Array3::<f64>::zeros((n_batch, num_boxes, STATS_LEN + 2));
    let mut mean_unstable = [false; STATS_LEN];
    let (mut sum_err, mut sum_abs) = ([0.0; STATS_LEN], [0.0; STATS_LEN]);
    for n in 0..n_batch {
        let (mut all, mut fg) = (SetModel::default(), SetModel::default());
        let mut boxes = vec![SetModel::default(); num_boxes];
        for v in 0..height {
            for c in 0..width {
                let d_star = gt[[n, v, c]];
                let flips = (d_star > params.valid_min) != (r(d_star) > r(params.valid_min))
                    || (d_star < params.valid_max) != (r(d_star) < r(params.valid_max));
                let b = ids[[n, v, c]] as usize;
                if flips {
                    all.validity_unstable = true;
                    if b > 0 {
                        fg.validity_unstable = true;
                        boxes[b - 1].validity_unstable = true;
                    }
                }
                if !(d_star > params.valid_min && d_star < params.valid_max) {
                    continue;
                }
                let p = pred[[n, v, c]];
                let e = (p - d_star).abs();
                let err_e = U * (p.abs() + d_star.abs()) + U * e;
                let near: [bool; ERROR_THRESHOLDS.len()] = std::array::from_fn(|i| {
                    let tau = ERROR_THRESHOLDS[i];
                    (e - tau).abs() <= SAFETY * (err_e + U * tau)
                });
                let err_gt = U * d_star.abs();
                all.add(err_e, err_gt, &near);
                if b > 0 {
                    fg.add(err_e, err_gt, &near);
                    boxes[b - 1].add(err_e, err_gt, &near);
                }
            }
        }
        let mut row = [0.0; STATS_LEN];
        stats_row(
            &mut j,
            "all_stats",
            n * STATS_LEN,
            all_stats.row(n),
            &all,
            params.median,
            &mut row,
        );
        all_b.row_mut(n).assign(&Array1::from(row.to_vec()));
        stats_row(
            &mut j,
            "fg_stats",
            n * STATS_LEN,
            fg_stats.row(n),
            &fg,
            params.median,
            &mut row,
        );
        fg_b.row_mut(n).assign(&Array1::from(row.to_vec()));
        for (b, set) in boxes.iter().enumerate() {
            let s = box_stats.slice(ndarray::s![n, b, ..]);
            let flat0 = (n * num_boxes + b) * (STATS_LEN + 2);
            if set.validity_unstable {
                for k in 0..STATS_LEN + 2 {
                    j.unstable("box_stats", flat0 + k);
                }
                mean_unstable = [true; STATS_LEN];
            }
            if s[1] == 0.0 {
                continue; // skipped: exactly zero (unless its count is unstable)
            }
            let mut bound = [0.0; STATS_LEN + 2];
            bound[2] = median_err(set.max_err_gt, s[2], params.median, s[0]);
            bound[3] = median_err(set.max_err_e, s[3], params.median, s[0]);
            for i in 0..ERROR_THRESHOLDS.len() {
                bound[4 + i] = U * s[4 + i].abs();
                if set.threshold_unstable[i] {
                    j.unstable("box_stats", flat0 + 4 + i);
                    mean_unstable[2 + i] = true;
                }
            }
            for k in 1..STATS_LEN {
                sum_err[k] += bound[2 + k];
                sum_abs[k] += s[2 + k].abs();
            }
            for (k, &v) in bound.iter().enumerate() {
                box_b[[n, b, k]] = v;
            }
        }
    }
    let counted = box_mean[0];
    let mut mean_b = Array1::<f64>::zeros(STATS_LEN);
    if counted > 0.0 {
        let m = counted as usize;
        for k in 1..STATS_LEN {
            mean_b[k] = (sum_err[k] + sum_error(m, sum_abs[k])) / counted + U * box_mean[k].abs();
        }
    }
    for (k, &unstable) in mean_unstable.iter().enumerate() {
        if unstable {
            j.unstable("box_mean", k);
        }
    }
    j.bound("all_stats", all_b.into_dyn());
    j.bound("fg_stats", fg_b.into_dyn());
    j.bound("box_stats", box_b.into_dyn());
    j.bound("box_mean", mean_b.into_dyn());
    j
}
