//! The float32 error model of Eq. 6 / S3 (`spec/depth_loss.md`, "Float32 error model"):
//! first-order bounds for an implementation that rounds the cost, the ground truth and
//! the parameters to float32 and evaluates the loss in float32, and the decisions it can
//! flip (validity at `valid_min`/`valid_max`, the hard threshold at 0.5, the nearest
//! level at a tie).
//!
//! Per pixel, with `u = 2⁻²⁴`, logits `x_w`, `M = max_w |x_w|`, `S = Σ exp(x_w − max x)`:
//!
//! ```text
//! err(log P_w) = u · (2|x_w| + 6M + D + 1 + |log S| + |log P_w|)        (log-softmax)
//! err(t_w)     = err(d(w)) + u · (|d*| + t_w)                           (t = |d(w) − d*|)
//! bilinear     : err(p_w) = err(t_w) / v_d + 2u · t_w / v_d + u
//!                (0 where `t_w − v_d > SAFETY · (err(t_w) + 2u t_w)`: clamped to 0)
//! Gauss/Laplace: err(a_w) = |∂a/∂t| · err(t_w) + 4u · |a_w|,
//!                err(p_w) = p_w · (err(a_w) + Σ_j p_j err(a_j) + (D + 4) u)
//! ℓ            : Σ_w (err(p_w) |log P_w| + p_w err(log P_w)) + D u Σ_w |p_w log P_w|
//! L            : (Σ err(ℓ) + (N_gt − 1) u Σ |ℓ|) / N_gt + 2u |L|
//! d_cost_w     : |c| · (err(p_w) + P_w Σ err(p) + P_w Σ p · (err(log P_w) + (D + 3) u)
//!                + 2u p_w) + 2u |d_cost_w|,        c = d_loss / N_gt
//! ```
//!
//! times [`SAFETY`]. `num_valid` and the hard targets are exact (bound 0) unless a
//! decision is unstable. Unstable: a pixel's validity compares two rounded inputs, so
//! (rounding being monotone) float32 flips it exactly when `d* > valid_min` and
//! `f32(d*) > f32(valid_min)` differ (or the same at `valid_max`); that exempts `loss`,
//! `num_valid`, every `d_cost` element (`N_gt` scales them all) and that pixel's
//! target. With margin `<= SAFETY · error`: a hard threshold (`|p_bilinear − 0.5|`) or a nearest-level tie
//! (`|t_w − t_best|`) exempts that pixel's target and `d_cost` and the `loss`.

use ndarray::{ArrayD, ArrayView3, ArrayView4, IxDyn};

use crate::depth_loss::{target_distribution, DepthLossParams, HardRule, Target, HARD_THRESHOLD};
use crate::float32::{sum_error, F32Judgement, SAFETY, UNIT_ROUNDOFF};

/// The float32 judgement of one depth-loss case; `d_loss` is the cotangent, if given.
pub fn judge(
    params: &DepthLossParams,
    cost: ArrayView4<f64>,
    depth_gt: ArrayView3<f64>,
    d_loss: Option<f64>,
    loss: f64,
    d_cost: Option<&ArrayD<f64>>,
) -> F32Judgement {
    let uu = UNIT_ROUNDOFF;
    let (n_batch, levels, height, width) = cost.dim();
    let shape = [n_batch, levels, height, width];
    let bins = &params.depth_bins;
    let mut j = F32Judgement::new();
    let mut lp_bound = ArrayD::<f64>::zeros(IxDyn(&shape));
    let mut target_bound = ArrayD::<f64>::zeros(IxDyn(&shape));
    let mut grad_bound = ArrayD::<f64>::zeros(IxDyn(&shape));
    let flat = |n: usize, w: usize, v: usize, u: usize| ((n * levels + w) * height + v) * width + u;
    let n_gt = depth_gt.iter().filter(|&&d| params.is_valid(d)).count();
    let mut validity_unstable = false;
    let mut loss_unstable = false;
    let mut num_valid = 0usize;
    let mut sum_ell_err = 0.0f64;
    let mut sum_ell_abs = 0.0f64;
    // Per-pixel work vectors.
    let mut x = vec![0.0; levels];
    let mut lp = vec![0.0; levels];
    let mut elp = vec![0.0; levels];
    let mut p = vec![0.0; levels];
    let mut ep = vec![0.0; levels];
    let mut t = vec![0.0; levels];
    let mut et = vec![0.0; levels];
    for n in 0..n_batch {
        for v in 0..height {
            for u in 0..width {
                // Log-softmax at every pixel.
                for w in 0..levels {
                    x[w] = cost[[n, w, v, u]];
                }
                let m = x.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
                let big = x.iter().fold(0.0f64, |a, v| a.max(v.abs()));
                let s: f64 = x.iter().map(|&xw| libm::exp(xw - m)).sum();
                let log_s = libm::log(s);
                for w in 0..levels {
                    lp[w] = (x[w] - m) - log_s;
                    elp[w] = uu
                        * (2.0 * x[w].abs()
                            + 6.0 * big
                            + levels as f64
                            + 1.0
                            + log_s.abs()
                            + lp[w].abs());
                    lp_bound[IxDyn(&[n, w, v, u])] = elp[w];
                }
                let d_star = depth_gt[[n, v, u]];
                // Validity compares two rounded inputs; rounding is monotone, so float32
                // can flip it only where both round to the same float32 number.
                let r = |v: f64| v as f32 as f64;
                let flips = (d_star > params.valid_min) != (r(d_star) > r(params.valid_min))
                    || (d_star < params.valid_max) != (r(d_star) < r(params.valid_max));
                if flips {
                    validity_unstable = true;
                    for w in 0..levels {
                        j.unstable("target", flat(n, w, v, u));
                    }
                }
                if !params.is_valid(d_star) {
                    continue;
                }
                num_valid += 1;
                // The target and its error.
                for w in 0..levels {
                    t[w] = (bins.depth(w) - d_star).abs();
                    et[w] = bins.depth_error_f32(w) + uu * (d_star.abs() + t[w]);
                }
                let bilinear = |w: usize| 1.0 - (t[w] / bins.v_d).min(1.0);
                let bilinear_err = |w: usize| et[w] / bins.v_d + 2.0 * uu * t[w] / bins.v_d + uu;
                let mut pixel_unstable = false;
                match params.target {
                    Target::Bilinear => {
                        for w in 0..levels {
                            p[w] = bilinear(w);
                            // Beyond one interval (with margin) the clamp makes it exactly 0.
                            let clamped = t[w] - bins.v_d > SAFETY * (et[w] + 2.0 * uu * t[w]);
                            ep[w] = if clamped { 0.0 } else { bilinear_err(w) };
                        }
                    }
                    Target::HardAssigned {
                        rule: HardRule::Threshold,
                    } => {
                        for w in 0..levels {
                            p[w] = if bilinear(w) >= HARD_THRESHOLD {
                                1.0
                            } else {
                                0.0
                            };
                            ep[w] = 0.0;
                            if (bilinear(w) - HARD_THRESHOLD).abs() <= SAFETY * bilinear_err(w) {
                                pixel_unstable = true;
                            }
                        }
                    }
                    Target::HardAssigned {
                        rule: HardRule::Nearest,
                    } => {
                        let mut best = 0;
                        for w in 1..levels {
                            if t[w] < t[best] {
                                best = w;
                            }
                        }
                        for w in 0..levels {
                            p[w] = if w == best { 1.0 } else { 0.0 };
                            ep[w] = 0.0;
                            if w != best && (t[w] - t[best]).abs() <= SAFETY * (et[w] + et[best]) {
                                pixel_unstable = true;
                            }
                        }
                    }
                    Target::Gaussian { sigma, .. } | Target::Laplacian { lambda: sigma, .. } => {
                        let gaussian = matches!(params.target, Target::Gaussian { .. });
                        let mut ea = vec![0.0; levels];
                        for w in 0..levels {
                            let (a, slope) = if gaussian {
                                (
                                    (-0.5 * (t[w] * t[w])) / (sigma * sigma),
                                    t[w] / (sigma * sigma),
                                )
                            } else {
                                ((-t[w]) / sigma, 1.0 / sigma)
                            };
                            ea[w] = slope * et[w] + 4.0 * uu * a.abs();
                        }
                        target_distribution(&params.target, bins, d_star, &mut p);
                        // δp_w = p_w (δa_w − Σ_j p_j δa_j) to first order, plus the sum.
                        let ea_mean: f64 = (0..levels).map(|w| p[w] * ea[w]).sum();
                        for w in 0..levels {
                            ep[w] = p[w] * (ea[w] + ea_mean + (levels as f64 + 4.0) * uu);
                        }
                    }
                }
                for w in 0..levels {
                    target_bound[IxDyn(&[n, w, v, u])] = ep[w];
                }
                if pixel_unstable {
                    loss_unstable = true;
                    for w in 0..levels {
                        j.unstable("target", flat(n, w, v, u));
                        j.unstable("d_cost", flat(n, w, v, u));
                    }
                }
                // The pixel's loss term.
                let mut ell_err = 0.0;
                let mut ell_abs = 0.0;
                for w in 0..levels {
                    ell_err += ep[w] * lp[w].abs() + p[w] * elp[w];
                    ell_abs += (p[w] * lp[w]).abs();
                }
                ell_err += sum_error(levels, ell_abs) + uu * ell_abs;
                sum_ell_err += ell_err;
                sum_ell_abs += ell_abs;
                // The gradient at this pixel.
                if let (Some(g), Some(dc)) = (d_loss, d_cost) {
                    let c = g / n_gt as f64;
                    let psum: f64 = p.iter().sum();
                    let epsum: f64 = ep.iter().sum();
                    for w in 0..levels {
                        let prob = libm::exp(lp[w]);
                        let d = dc[IxDyn(&[n, w, v, u])];
                        grad_bound[IxDyn(&[n, w, v, u])] = c.abs()
                            * (ep[w]
                                + prob * epsum
                                + prob * psum.abs() * (elp[w] + (levels as f64 + 3.0) * uu)
                                + 2.0 * uu * p[w].abs())
                            + 2.0 * uu * d.abs();
                    }
                }
            }
        }
    }
    let loss_bound = if num_valid == 0 {
        0.0
    } else {
        (sum_ell_err + sum_error(num_valid, sum_ell_abs)) / num_valid as f64 + 2.0 * uu * loss.abs()
    };
    j.bound_uniform("loss", loss_bound);
    j.bound_uniform("num_valid", 0.0);
    j.bound("target", target_bound);
    j.bound("log_prob", lp_bound);
    if loss_unstable || validity_unstable {
        j.unstable("loss", 0);
    }
    if validity_unstable {
        j.unstable("num_valid", 0);
    }
    if d_cost.is_some() {
        j.bound("d_cost", grad_bound);
        if validity_unstable {
            j.unstable_all("d_cost", shape.iter().product());
        }
    }
    j
}
