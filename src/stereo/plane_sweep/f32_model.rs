//! The float32 error model of Eq. 1 (`spec/plane_sweep.md`, "Float32 error model"):
//! what an implementation that rounds the inputs to float32 and computes the plane sweep
//! in float32 may differ from the oracle by, element by element, and which elements a
//! float32 sample position can flip (a tap entering or leaving at a closed border of the
//! CUDA rule).
//!
//! With `u = 2⁻²⁴` and, per sample `(n, w, u)`, the disparity `δ = f·L / (d(w) · s_F)`
//! and the column `x = k·u − δ`:
//!
//! ```text
//! err(x)       = |δ| · (err(d(w)) / d(w) + 4u) + u · |x| + grid(x, W)   (sample column)
//! err(y)       = grid(k·v, H)                              (sample row, an integer in f64)
//! volume right : slope · err(x) + row_slope · err(y) + 8u · mag   (one bilinear sample)
//! volume left  : u · |F_L|                                     (a copy of a rounded input)
//! d_feat_left  : D · u · Σ_w |g|                               (a sum of D cotangents)
//! d_feat_right : Σ_terms |g| · (err(x) + weight · err(y) + 5u · weight)
//!                + (m − 1) · u · Σ_terms |g| · weight;  rows k·v ± 1: Σ_terms |g| · weight · err(y)
//! ```
//!
//! `grid(x, size) = 4u |x| + u |x − (size − 1)/2|` is the position error of a coordinate
//! sent through a normalised `align_corners=True` grid and un-normalised by the sampler
//! ([`grid_round_trip_error`]), the way a `grid_sample` port writes Eq. 1: it is the
//! largest term at the left of a wide row (`u (W − 1)/2` at `x = 0`). `slope` and `mag`
//! are the largest `|F_R[i+1] − F_R[i]|` and `|F_R[i]|` over the columns a float32
//! position within `SAFETY · err(x)` of `x` can read (zero outside the row), `row_slope`
//! the largest `|F_R[k·v ± 1, i] − F_R[k·v, i]|` over those columns (zero outside the
//! image): the weight a normalised row leaks into its neighbour. `8u` counts, per tap of
//! a 2D bilinear sample, the input, the two per-axis weights, their product, the tap
//! product and the sum of the taps; `5u` the cotangent, the two weights, their product
//! and the tap product. `m` is the number of terms a column receives; a column that a
//! float32 position can reach but the f64 one does not gets a term of weight
//! `SAFETY · err(x)`. Every bound is then multiplied by [`SAFETY`].
//!
//! Unstable: under [`BorderRule::UpstreamCuda`] a sample with `|x| <= SAFETY · err(x)` or
//! `|x − (W − 1)| <= SAFETY · err(x)` reads 0 on one side of the closed end and a full
//! tap on the other; its volume elements and the `d_feat_right` columns it touches
//! (`0, 1` or `W − 2, W − 1`, every channel of that sample, in its row and the two
//! rows beside it) are exempt. The
//! zero-padded rule is continuous in `x` everywhere (a tap enters with weight 0), as is
//! `floor` at an interior integer, so neither is a decision float32 can flip.

use ndarray::{ArrayD, ArrayView1, ArrayView4, ArrayView5, IxDyn};

use crate::float32::{
    grid_round_trip_error, rounding, sum_error, F32Judgement, SAFETY, UNIT_ROUNDOFF,
};
use crate::plane_sweep::{BorderRule, PlaneSweepParams};

/// One sample position and what float32 can do to it.
struct Sample {
    x: f64,
    /// First-order float32 error of `x`.
    err: f64,
    /// Whether float32 can flip a tap at a closed border (CUDA rule).
    unstable: bool,
    /// Whether every float32 position within the error reads nothing (exactly 0).
    empty: bool,
}

fn sample(
    params: &PlaneSweepParams,
    focal_baseline: f64,
    level: usize,
    u: usize,
    width: usize,
) -> Sample {
    let uu = UNIT_ROUNDOFF;
    let d = params.depth_bins.depth(level);
    let disp = params.disparity(focal_baseline, level);
    let x = params.sample_column(focal_baseline, level, u);
    let err = disp.abs() * (params.depth_bins.depth_error_f32(level) / d.abs() + 4.0 * uu)
        + uu * x.abs()
        + grid_round_trip_error(x, width);
    let reach = SAFETY * err;
    let last = width as f64 - 1.0;
    let (unstable, empty) = match params.border {
        BorderRule::UpstreamCuda => (
            x.abs() <= reach || (x - last).abs() <= reach,
            x < -reach || x > last + reach,
        ),
        BorderRule::ZerosPadding => (false, x <= -1.0 - reach || x >= width as f64 + reach),
    };
    Sample {
        x,
        err,
        unstable,
        empty,
    }
}

/// The columns `lo..=hi` a float32 position within `SAFETY · err` of `x` can read (as
/// signed columns; may lie outside the row).
fn reach(s: &Sample) -> (i64, i64) {
    let r = SAFETY * s.err;
    ((s.x - r).floor() as i64, (s.x + r).floor() as i64 + 1)
}

/// The f64 weight of signed column `col` for a sample at `x` (0 if not a tap).
fn weight(x: f64, col: i64) -> f64 {
    let x0 = x.floor();
    if col as f64 == x0 {
        (x0 + 1.0) - x
    } else if col as f64 == x0 + 1.0 {
        x - x0
    } else {
        0.0
    }
}

/// The float32 judgement of one plane-sweep case.
pub fn judge(
    params: &PlaneSweepParams,
    feat_left: ArrayView4<f64>,
    feat_right: ArrayView4<f64>,
    focal_baseline: ArrayView1<f64>,
    d_volume: Option<ArrayView5<f64>>,
) -> F32Judgement {
    let uu = UNIT_ROUNDOFF;
    let (n_batch, channels, height, width) = feat_left.dim();
    let k = params.subsample;
    let (h_out, w_out, levels) = (height / k, width / k, params.depth_bins.count);
    let vshape = [n_batch, 2 * channels, levels, h_out, w_out];
    let mut vol = ArrayD::<f64>::zeros(IxDyn(&vshape));
    let mut j = F32Judgement::new();
    let at = |col: i64, row: &dyn Fn(usize) -> f64| -> f64 {
        if col >= 0 && (col as usize) < width {
            row(col as usize)
        } else {
            0.0
        }
    };
    let vol_index = |n: usize, ch: usize, w: usize, v: usize, u: usize| {
        (((n * 2 * channels + ch) * levels + w) * h_out + v) * w_out + u
    };
    // The row of a sample is the integer k·v; through a normalised grid it is not
    // (`grid_round_trip_error`), and a 2D bilinear sampler leaks that much weight into
    // the neighbouring row.
    let row_err: Vec<f64> = (0..h_out)
        .map(|v| grid_round_trip_error((k * v) as f64, height))
        .collect();
    let samples: Vec<Vec<Sample>> = (0..n_batch)
        .map(|n| {
            (0..levels * w_out)
                .map(|i| sample(params, focal_baseline[n], i / w_out, i % w_out, width))
                .collect()
        })
        .collect();
    {
        let out = vol.as_slice_mut().expect("fresh array");
        for n in 0..n_batch {
            for c in 0..channels {
                for w in 0..levels {
                    for v in 0..h_out {
                        for u in 0..w_out {
                            out[vol_index(n, c, w, v, u)] =
                                rounding(feat_left[[n, c, k * v, k * u]]);
                            let s = &samples[n][w * w_out + u];
                            let flat = vol_index(n, channels + c, w, v, u);
                            if s.empty {
                                continue;
                            }
                            let r = k * v;
                            let row = |i: usize| feat_right[[n, c, r, i]];
                            let above = |i: usize| {
                                if r > 0 {
                                    feat_right[[n, c, r - 1, i]]
                                } else {
                                    0.0
                                }
                            };
                            let below = |i: usize| {
                                if r + 1 < height {
                                    feat_right[[n, c, r + 1, i]]
                                } else {
                                    0.0
                                }
                            };
                            let (lo, hi) = reach(s);
                            let mut slope = 0.0f64;
                            let mut row_slope = 0.0f64;
                            let mut mag = 0.0f64;
                            for col in lo..=hi {
                                let here = at(col, &row);
                                mag = mag.max(here.abs());
                                row_slope = row_slope
                                    .max((at(col, &above) - here).abs())
                                    .max((at(col, &below) - here).abs());
                                if col < hi {
                                    slope = slope.max((at(col + 1, &row) - here).abs());
                                }
                            }
                            out[flat] = slope * s.err + row_slope * row_err[v] + 8.0 * uu * mag;
                            if s.unstable {
                                j.unstable("volume", flat);
                            }
                        }
                    }
                }
            }
        }
    }
    j.bound("volume", vol);
    let Some(g) = d_volume else {
        return j;
    };
    let gshape = [n_batch, channels, height, width];
    let mut d_left = ArrayD::<f64>::zeros(IxDyn(&gshape));
    let mut first = ArrayD::<f64>::zeros(IxDyn(&gshape));
    let mut sum_abs = ArrayD::<f64>::zeros(IxDyn(&gshape));
    let mut count = vec![0usize; gshape.iter().product()];
    for n in 0..n_batch {
        for c in 0..channels {
            for v in 0..h_out {
                for u in 0..w_out {
                    let abs: f64 = (0..levels).map(|w| g[[n, c, w, v, u]].abs()).sum();
                    d_left[[n, c, k * v, k * u]] = uu * abs + sum_error(levels, abs);
                }
                for w in 0..levels {
                    for u in 0..w_out {
                        let s = &samples[n][w * w_out + u];
                        if s.empty {
                            continue;
                        }
                        let gv = g[[n, channels + c, w, v, u]].abs();
                        let (lo, hi) = reach(s);
                        let r = k * v;
                        for col in lo.max(0)..=hi.min(width as i64 - 1) {
                            let wt = weight(s.x, col).max(SAFETY * s.err).min(1.0);
                            let idx = [n, c, r, col as usize];
                            first[idx] += gv * (s.err + wt * row_err[v] + 5.0 * uu * wt);
                            // The weight a normalised row leaks into its neighbours.
                            for rr in [r.wrapping_sub(1), r + 1] {
                                if rr < height {
                                    first[[n, c, rr, col as usize]] += gv * wt * row_err[v];
                                }
                            }
                            sum_abs[idx] += gv * wt;
                            count[((n * channels + c) * height + k * v) * width + col as usize] +=
                                1;
                            if s.unstable {
                                // The tap's row and the rows its leak reaches.
                                for rr in [r.wrapping_sub(1), r, r + 1] {
                                    if rr < height {
                                        let flat = ((n * channels + c) * height + rr) * width
                                            + col as usize;
                                        j.unstable("d_feat_right", flat);
                                    }
                                }
                            }
                        }
                    }
                }
            }
        }
    }
    let mut d_right = first;
    for ((b, &s), &m) in d_right.iter_mut().zip(sum_abs.iter()).zip(count.iter()) {
        *b += sum_error(m, s);
    }
    j.bound("d_feat_left", d_left);
    j.bound("d_feat_right", d_right);
    j
}
