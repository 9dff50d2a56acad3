//! The float32 error model of the depth estimates (`spec/depth_loss.md`, "Float32 error
//! model (the depth estimates)"): first-order bounds for an implementation that rounds
//! the cost, the cotangent and the depth levels' parameters to float32 and evaluates the
//! softmax and the soft-argmins in float32, and the window choices it can flip.
//!
//! Per pixel, with `u = 2⁻²⁴`, `err(x_w) = u |x_w|`, `err(P_w)` the softmax bound of
//! [`crate::float32::softmax_error`] and `err(d(w))` that of
//! [`crate::depth_bins::DepthBins::depth_error_f32`]:
//!
//! ```text
//! d̂        : Σ_w (err(P_w) |d(w)| + P_w err(d(w)) + u P_w |d(w)|) + (D − 1) u Σ_w P_w |d(w)|
//! num, den : the same over the window (k levels), and Σ err(P_w) + (k − 1) u Σ P_w
//! d̃        : err(num)/den + |d̃| err(den)/den + u |d̃|
//! d_cost_w : err(P_w) |a_w − A| + P_w (err(a_w) + err(A) + u |a_w − A|) + u |d_cost_w|,
//!            a_w = g d(w), err(a_w) = |g| err(d(w)) + 2u |a_w|,
//!            err(A) = Σ_j (err(P_j)|a_j| + P_j err(a_j) + u P_j |a_j|) + (D − 1) u Σ_j P_j |a_j|
//! ```
//!
//! times [`SAFETY`]; `window_start` is exact (bound 0). Unstable: the window (then that
//! pixel's `window_start` and `depth_local`). `centred_on_argmax`: some level `w ≠ k`
//! with `P_k − P_w <= SAFETY · (err(P_k) + err(P_w))` and `x_w ≠ x_k`; `best_sum`: some
//! start `s ≠ s*` with `S_{s*} − S_s <= SAFETY · (err(S_{s*}) + err(S_s))`,
//! `err(S_s) = Σ_o err(P_{s+o}) + (window − 1) u S_s`, unless the two windows' logits
//! are the same sequence. Equal logits give bitwise equal probabilities (and equal
//! windows equal sums, summed in the stated order) in float32 too, so an exact tie is
//! decided by the lowest-index rule there as well and is not exempt.

use ndarray::{ArrayD, ArrayView3, ArrayView4, IxDyn};

use crate::depth_estimate::{softmax, DepthEstimateParams, WindowRule};
use crate::float32::{softmax_error, sum_error, F32Judgement, SAFETY, UNIT_ROUNDOFF};

/// Whether float32 can choose another window than the oracle's for one pixel.
fn window_unstable(params: &DepthEstimateParams, x: &[f64], p: &[f64], ep: &[f64]) -> bool {
    let d = p.len();
    let win = params.window;
    match params.window_rule {
        WindowRule::CentredOnArgmax => {
            let mut k = 0;
            for w in 1..d {
                if p[w] > p[k] {
                    k = w;
                }
            }
            (0..d).any(|w| w != k && x[w] != x[k] && p[k] - p[w] <= SAFETY * (ep[k] + ep[w]))
        }
        WindowRule::BestSum => {
            let sum = |s: usize| -> (f64, f64) {
                let mut acc = 0.0;
                let mut err = 0.0;
                for o in 0..win {
                    acc += p[s + o];
                    err += ep[s + o];
                }
                (acc, err + sum_error(win, acc))
            };
            let mut best = 0;
            for s in 1..=d - win {
                if sum(s).0 > sum(best).0 {
                    best = s;
                }
            }
            let (sb, eb) = sum(best);
            (0..=d - win).any(|s| {
                let (ss, es) = sum(s);
                s != best && x[s..s + win] != x[best..best + win] && sb - ss <= SAFETY * (eb + es)
            })
        }
    }
}

/// The float32 judgement of one depth-estimate case; `d_depth_global` is the cotangent,
/// if given, and `window_start` the oracle's.
pub fn judge(
    params: &DepthEstimateParams,
    cost: ArrayView4<f64>,
    window_start: ArrayView3<f64>,
    d_depth_global: Option<ArrayView3<f64>>,
) -> F32Judgement {
    let u = UNIT_ROUNDOFF;
    let (n_batch, levels, height, width) = cost.dim();
    let bins = &params.depth_bins;
    let depths = bins.depths();
    let e_d: Vec<f64> = (0..levels).map(|w| bins.depth_error_f32(w)).collect();
    let pix_shape = [n_batch, height, width];
    let mut e_global = ArrayD::<f64>::zeros(IxDyn(&pix_shape));
    let mut e_local = ArrayD::<f64>::zeros(IxDyn(&pix_shape));
    let mut e_grad = ArrayD::<f64>::zeros(IxDyn(&[n_batch, levels, height, width]));
    let mut j = F32Judgement::new();
    let (mut x, mut ex, mut p, mut ep) = (
        vec![0.0; levels],
        vec![0.0; levels],
        vec![0.0; levels],
        vec![0.0; levels],
    );
    for n in 0..n_batch {
        for v in 0..height {
            for c in 0..width {
                for w in 0..levels {
                    x[w] = cost[[n, w, v, c]];
                    ex[w] = u * x[w].abs();
                }
                softmax(&x, &mut p);
                softmax_error(&x, &ex, &p, &mut ep);
                let term =
                    |w: usize| ep[w] * depths[w].abs() + p[w] * e_d[w] + u * p[w] * depths[w].abs();
                let abs: f64 = (0..levels).map(|w| p[w] * depths[w].abs()).sum();
                let err: f64 = (0..levels).map(term).sum();
                e_global[[n, v, c]] = err + sum_error(levels, abs);
                // The local estimate over the oracle's window.
                let lo = window_start[[n, v, c]] as usize;
                let hi = match params.window_rule {
                    WindowRule::BestSum => lo + params.window - 1,
                    WindowRule::CentredOnArgmax => {
                        let h = (params.window - 1) / 2;
                        let mut k = 0;
                        for w in 1..levels {
                            if p[w] > p[k] {
                                k = w;
                            }
                        }
                        (k + h).min(levels - 1)
                    }
                };
                let k = hi - lo + 1;
                let (mut num, mut den, mut num_abs, mut e_num, mut e_den) =
                    (0.0, 0.0, 0.0, 0.0, 0.0);
                for w in lo..=hi {
                    num += depths[w] * p[w];
                    num_abs += (depths[w] * p[w]).abs();
                    den += p[w];
                    e_num += term(w);
                    e_den += ep[w];
                }
                e_num += sum_error(k, num_abs);
                e_den += sum_error(k, den);
                let local = num / den;
                e_local[[n, v, c]] = e_num / den + local.abs() * e_den / den + u * local.abs();
                if window_unstable(params, &x, &p, &ep) {
                    j.unstable("window_start", (n * height + v) * width + c);
                    j.unstable("depth_local", (n * height + v) * width + c);
                }
                // The gradient of the global estimate.
                if let Some(g) = &d_depth_global {
                    let g = g[[n, v, c]];
                    let a = |w: usize| g * depths[w];
                    let e_a = |w: usize| g.abs() * e_d[w] + 2.0 * u * a(w).abs();
                    let total: f64 = (0..levels).map(|w| p[w] * a(w)).sum();
                    let total_abs: f64 = (0..levels).map(|w| (p[w] * a(w)).abs()).sum();
                    let e_total: f64 = (0..levels)
                        .map(|w| ep[w] * a(w).abs() + p[w] * e_a(w) + u * (p[w] * a(w)).abs())
                        .sum::<f64>()
                        + sum_error(levels, total_abs);
                    for w in 0..levels {
                        let diff = a(w) - total;
                        let e_diff = e_a(w) + e_total + u * diff.abs();
                        e_grad[[n, w, v, c]] =
                            ep[w] * diff.abs() + p[w] * e_diff + u * (p[w] * diff).abs();
                    }
                }
            }
        }
    }
    j.bound("depth_global", e_global);
    j.bound("depth_local", e_local);
    j.bound_uniform("window_start", 0.0);
    if d_depth_global.is_some() {
        j.bound("d_cost", e_grad);
    }
    j
}
