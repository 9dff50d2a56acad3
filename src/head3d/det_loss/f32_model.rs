//! The float32 error model of `L_det` (`spec/detection_head.md`, "Float32 error model",
//! det-loss): first-order bounds for an implementation that rounds every input and
//! parameter to float32 and evaluates the loss and its gradient in float32, and the
//! decisions it can flip (the direction bin, the sign of an L1 residual).
//!
//! With `u = 2⁻²⁴`, per term (before [`SAFETY`]):
//!
//! ```text
//! focal    err(FL)  = |FL'(x)| u|x| + 10u |FL|,   err(FL') = |FL''(x)| u|x| + 14u |FL'|
//! residual err(d_k) = |cw| (u(|δ_k| + |t_k|) + u|δ_k − t_k|) + 2u|d_k|       (k < 6)
//!          err(d_6) = |cw| (|cos r| err(r) + 2u|sin r|) + 2u|d_6|,  r = δ_6 − t_6
//! ρ        err(ρ)   = err(d) + 4u (|ρ| + β)     (|ρ'| <= 1; smooth-L1 is C¹ at β)
//! dir CE   err(ce)  = u(|ℓ_0| + |ℓ_1|) + u(|m| + |log s| + |ce|) + 4u
//! IoU      err(IoU) = the rotated 3D IoU's model (spec/iou3d.md) with the decoded boxes' errors
//! terms    err(L_t) = Σ err(term) / n_t + 4u |L_t|, plus (n − 1) u Σ|term| / n_t unscaled
//! l_det    Σ_t (λ_t err(L_t) + 3u |λ_t L_t|), plus Σ_t λ_t (sum part of L_t) + 3u Σ_t |λ_t L_t|
//!
//! (the worst-case sum bounds are added after `SAFETY`, not multiplied by it: they hold
//! for any order and need no extra factor).
//! seeds    err(g_t) = (u|d_t| + 3u|λ_t d_det| + u|d_t + λ_t d_det|) / n_t + 4u |g_t|
//! ```
//!
//! The IoU term uses the two models it is made of, the same ones `iou-loss` uses: the
//! decoder's bound ([`decoded_box_errors`], `spec/box_coder.md`) gives the float32 error
//! of each parameter of the decoded prediction `decode(δ, a)` and of the decoded target
//! `decode(t, a)`; the rotated 3D IoU's model ([`pair_errors`], [`gradient_errors`],
//! `spec/iou3d.md`) turns them into the error of the IoU and of its gradient
//! `∂IoU/∂box`, and flags a pair whose gradient piece float32 can flip (a corner at the
//! other box's boundary, z faces meeting, the union at its floor, within `SAFETY` times
//! their errors). The gradient of the IoU term, `−g_iou ∂IoU/∂box`, then goes through
//! the decoder's transpose ([`through_decoder`]):
//! `|J|ᵀ (|g_iou| (err(∂IoU/∂box) + u |∂IoU/∂box|) + err(g_iou) |∂IoU/∂box|) +
//! (5u + u |δ_k|) |J|ᵀ |g_iou ∂IoU/∂box|`, plus `u` of the summed element.
//!
//! Decisions. The direction bin compares `x = θ_g − θ_off` with the multiples of `π`;
//! with `err(θ_g)` the decoder's bound of the decoded target's heading and
//! `err(v) = err(θ_g) + u|θ_off| + u|x| + 8π u (|⌊x/2π⌋| + 1) + 2u|v|`, the bin is
//! unstable when `|x − π round(x/π)| <= SAFETY · err(v)`: that positive's `dir_targets`
//! and `d_dir_logits`, and `l_dir`, `l_det` are exempt. The sign of an L1 residual
//! (paper, `ρ = |d|`, `ρ' = sign d`): rounding is monotone, so float32 flips the sign of
//! `δ_k − t_k` exactly when it differs from the sign of `f32(δ_k) − f32(t_k)` (for the
//! heading also within the error of `|r| = π`); then that element of `d_box_codes` is
//! exempt. An unstable IoU pair exempts that positive's row of `d_box_codes` (the L1
//! part of the row included). Labels are exact inputs: `num_pos` and the normalisers
//! are exact.

use ndarray::{ArrayD, IxDyn};

use crate::box_coder::decode_one;
use crate::box_coder::f32_model::{decoded_box_errors, decoder_abs_jacobian, through_decoder};
use crate::float32::{sum_error, F32Judgement, SAFETY, UNIT_ROUNDOFF};
use crate::head3d::det_loss::{
    direction_bin, focal, reg_penalty, softmax_ce, DetLossCotangents, DetLossInputs, DetLossParams,
    Normaliser, RegLoss,
};
use crate::iou3d::f32_model::{gradient_errors, pair_errors};
use crate::iou3d::iou_pair;
use crate::Result;

const PI: f64 = core::f64::consts::PI;

fn row7(t: &ndarray::ArrayView3<f64>, b: usize, a: usize) -> [f64; 7] {
    std::array::from_fn(|k| t[[b, a, k]])
}

/// The float32 error of a loss term `Σ / n` from its terms' errors and magnitudes, as
/// `(first-order part, sum part)`: the allowance is `SAFETY · first + sum`. The
/// worst-case bound of a sum in any order, `(n − 1) u Σ|term|`, is not multiplied by
/// `SAFETY` (`spec/fixtures.md`, "Float32": it needs no extra factor).
fn term_error(n_terms: usize, sum_err: f64, sum_abs: f64, n: f64, value: f64) -> (f64, f64) {
    let u = UNIT_ROUNDOFF;
    (
        sum_err / n + 4.0 * u * value.abs(),
        sum_error(n_terms, sum_abs) / n,
    )
}

/// The float32 error of a seed `g_t = (d_t + λ_t d_det) / n_t`.
fn seed_error(d_t: f64, w: f64, d_det: f64, n: f64) -> (f64, f64) {
    let u = UNIT_ROUNDOFF;
    let g = (d_t + w * d_det) / n;
    let e = (u * d_t.abs() + 3.0 * u * (w * d_det).abs() + u * (d_t + w * d_det).abs()) / n
        + 4.0 * u * g.abs();
    (g, e)
}

/// The float32 judgement of one case. `d` holds the five cotangents, if given; `l` the
/// oracle's five scalar outputs in the order `l_cls, l_reg_l1, l_reg_iou, l_dir, l_det`.
pub fn judge(
    params: &DetLossParams,
    x: &DetLossInputs,
    d: Option<&DetLossCotangents>,
    l: [f64; 5],
    d_box_codes: Option<&ArrayD<f64>>,
) -> Result<F32Judgement> {
    let u = UNIT_ROUNDOFF;
    let (n_b, n_a, n_k) = x.cls_logits.dim();
    let mut j = F32Judgement::new();
    // Normalisers (exact: integer counts, float32 rounding of (P + clamp) B is covered by
    // the 4u of every term).
    let mut positives = Vec::new();
    for b in 0..n_b {
        for a in 0..n_a {
            if x.labels[[b, a]] > 0.0 {
                positives.push((b, a));
            }
        }
    }
    let total = positives.len() as f64;
    let (n_cls, n_reg) = match params.normaliser {
        Normaliser::Positives => (total.max(1.0), total.max(1.0)),
        Normaliser::Upstream { clamp } => {
            let p = total / n_b as f64;
            ((p + clamp) * n_b as f64, p.max(clamp) * n_b as f64)
        }
    };
    let w = &params.weights;
    let seeds = d.map(|d| {
        [
            seed_error(d.d_l_cls, w.cls, d.d_l_det, n_cls),
            seed_error(d.d_l_reg_l1, w.reg_l1, d.d_l_det, n_reg),
            seed_error(d.d_l_reg_iou, w.reg_iou, d.d_l_det, n_reg),
            seed_error(d.d_l_dir, w.dir, d.d_l_det, n_reg),
        ]
    });
    // L_cls and its gradient.
    let (mut cls_err, mut cls_abs, mut cls_n) = (0.0, 0.0, 0usize);
    let mut d_cls = ArrayD::<f64>::zeros(IxDyn(&[n_b, n_a, n_k]));
    for b in 0..n_b {
        for a in 0..n_a {
            let label = x.labels[[b, a]];
            if label < 0.0 {
                continue;
            }
            for k in 0..n_k {
                let xv = x.cls_logits[[b, a, k]];
                let z = label == (k + 1) as f64;
                let (fl, dfl) = focal(xv, z, params.alpha, params.gamma);
                cls_err += dfl.abs() * u * xv.abs() + 10.0 * u * fl.abs();
                cls_abs += fl.abs();
                cls_n += 1;
                if let Some(s) = &seeds {
                    let h = 1e-4 * (1.0 + xv.abs());
                    let ddfl = (focal(xv + h, z, params.alpha, params.gamma).1
                        - focal(xv - h, z, params.alpha, params.gamma).1)
                        / (2.0 * h);
                    let e_dfl = ddfl.abs() * u * xv.abs() + 14.0 * u * dfl.abs();
                    let (g, eg) = s[0];
                    d_cls[[b, a, k]] = g.abs() * e_dfl + eg * dfl.abs() + u * (g * dfl).abs();
                }
            }
        }
    }
    let e_cls = term_error(cls_n, cls_err, cls_abs, n_cls, l[0]);
    // The positives' terms.
    let (mut l1_err, mut l1_abs) = (0.0, 0.0);
    let (mut dir_err, mut dir_abs) = (0.0, 0.0);
    let (mut iou_err, mut iou_abs) = (0.0, 0.0);
    let mut dir_unstable = false;
    let mut d_box = ArrayD::<f64>::zeros(IxDyn(&[n_b, n_a, 7]));
    let mut d_dir = ArrayD::<f64>::zeros(IxDyn(&[n_b, n_a, 2]));
    for &(b, a) in &positives {
        let anchor = &x.anchors[a];
        let (delta, t) = (row7(&x.box_codes, b, a), row7(&x.box_targets, b, a));
        // Regression.
        for k in 0..7 {
            let (p, tk, cw) = (delta[k], t[k], params.code_weights[k]);
            let r = p - tk;
            let e_r = u * (p.abs() + tk.abs()) + u * r.abs();
            let (dk, e_dk, jac, e_jac) = if k == 6 {
                let (s, c) = (libm::sin(r), libm::cos(r));
                let dk = cw * s;
                let e = cw.abs() * (c.abs() * e_r + 2.0 * u * s.abs()) + 2.0 * u * dk.abs();
                let e_jac =
                    cw.abs() * (s.abs() * e_r + 2.0 * u * c.abs()) + 2.0 * u * (cw * c).abs();
                (dk, e, cw * c, e_jac)
            } else {
                let dk = cw * r;
                (dk, cw.abs() * e_r + 2.0 * u * dk.abs(), cw, u * cw.abs())
            };
            let (rho, drho) = reg_penalty(params.reg_loss, dk);
            let beta = match params.reg_loss {
                RegLoss::L1 => 0.0,
                RegLoss::SmoothL1 { beta } => beta,
            };
            l1_err += e_dk + 4.0 * u * (rho.abs() + beta);
            l1_abs += rho.abs();
            if let Some(s) = &seeds {
                let (g, eg) = s[1];
                let e_drho = match params.reg_loss {
                    RegLoss::L1 => {
                        // sign(δ − t) in float32 is the sign of f32(δ) − f32(t).
                        let r32 = (p as f32 as f64) - (tk as f32 as f64);
                        let near_pi = k == 6 && (r.abs() - PI).abs() <= SAFETY * e_r;
                        if r.signum() != r32.signum() || (r == 0.0) != (r32 == 0.0) || near_pi {
                            j.unstable("d_box_codes", (b * n_a + a) * 7 + k);
                        }
                        0.0
                    }
                    RegLoss::SmoothL1 { beta } => {
                        if dk.abs() < beta + SAFETY * e_dk {
                            e_dk / beta + 2.0 * u * (dk / beta).abs()
                        } else {
                            0.0
                        }
                    }
                };
                let v = drho * jac;
                d_box[[b, a, k]] = g.abs() * (e_drho * jac.abs() + drho.abs() * e_jac)
                    + eg * v.abs()
                    + 2.0 * u * (g * v).abs();
            }
        }
        // Direction. The target box decoded from its codes, with the decoder's bound.
        let gt_box = decode_one(&params.coder, &t, anchor);
        let e_gt = decoded_box_errors(&params.coder, &t, anchor);
        let theta = gt_box.heading;
        let xd = theta - params.dir_offset;
        let e_theta = e_gt[6];
        let turns = libm::floor(xd / (2.0 * PI));
        let v = xd - turns * 2.0 * PI;
        let e_v = e_theta
            + u * params.dir_offset.abs()
            + u * xd.abs()
            + 8.0 * PI * u * (turns.abs() + 1.0)
            + 2.0 * u * v.abs();
        let margin = (xd - PI * libm::round(xd / PI)).abs();
        let bin = direction_bin(theta, params.dir_offset);
        if margin <= SAFETY * e_v {
            dir_unstable = true;
            j.unstable("dir_targets", b * n_a + a);
            j.unstable("d_dir_logits", (b * n_a + a) * 2);
            j.unstable("d_dir_logits", (b * n_a + a) * 2 + 1);
        }
        let (l0, l1) = (x.dir_logits[[b, a, 0]], x.dir_logits[[b, a, 1]]);
        let (ce, gd) = softmax_ce(l0, l1, bin);
        let m = l0.max(l1);
        let log_s = ce + [l0, l1][bin] - m;
        dir_err += u * (l0.abs() + l1.abs()) + u * (m.abs() + log_s.abs() + ce.abs()) + 4.0 * u;
        dir_abs += ce.abs();
        if let Some(s) = &seeds {
            let (g, eg) = s[3];
            let (p0, p1) = (gd[0] + [1.0, 0.0][bin], gd[1] + [0.0, 1.0][bin]);
            for (q, pq) in [p0, p1].into_iter().enumerate() {
                let e_sm = p0 * p1 * (u * (l0.abs() + l1.abs()) + 2.0 * u * (l0 - l1).abs())
                    + 4.0 * u * pq
                    + u * gd[q].abs();
                d_dir[[b, a, q]] = g.abs() * e_sm + eg * gd[q].abs() + u * (g * gd[q]).abs();
            }
        }
        // IoU: the IoU model of the rotated 3D IoU with the decoded boxes' errors.
        let pred = decode_one(&params.coder, &delta, anchor);
        let e_pred = decoded_box_errors(&params.coder, &delta, anchor);
        let pe = pair_errors(&params.iou, &pred, &gt_box, &e_pred, &e_gt);
        let iou = iou_pair(&params.iou, &pred, &gt_box).iou;
        iou_err += pe.iou + u * (1.0 - iou).abs();
        iou_abs += (1.0 - iou).abs();
        if let Some(s) = &seeds {
            let (g, eg) = s[2];
            let flat = (b * n_a + a) * 7;
            if pe.unstable {
                // A kink of the IoU within float32 error: the gradient piece may flip.
                for k in 0..7 {
                    j.unstable("d_box_codes", flat + k);
                }
            } else {
                let (ga_err, _, ga, _) =
                    gradient_errors(&params.iou, &pred, &gt_box, &e_pred, &e_gt, &pe);
                // −g ∂IoU/∂box: the IoU gradient's error, the seed's, the product's.
                let err: [f64; 7] = core::array::from_fn(|m| {
                    g.abs() * (ga_err[m] + u * ga[m].abs()) + eg * ga[m].abs()
                });
                let g_box: [f64; 7] = core::array::from_fn(|m| g * ga[m]);
                let jac = decoder_abs_jacobian(&params.coder, &delta, anchor);
                let e = through_decoder(&jac, &delta, &err, &g_box);
                for k in 0..7 {
                    // Plus the rounding of the sum of the two parts (the oracle's value).
                    let total = d_box_codes.map_or(0.0, |v| v[[b, a, k]].abs());
                    d_box[[b, a, k]] += e[k] + u * total;
                }
            }
        }
    }
    let n_pos = positives.len();
    let e_l1 = term_error(7 * n_pos, l1_err, l1_abs, n_reg, l[1]);
    let e_iou = term_error(n_pos, iou_err, iou_abs, n_reg, l[2]);
    let e_dir = term_error(n_pos, dir_err, dir_abs, n_reg, l[3]);
    let lw = [w.cls, w.reg_l1, w.reg_iou, w.dir];
    let errs = [e_cls, e_l1, e_iou, e_dir];
    let (mut e_det, mut x_det) = (0.0, 0.0);
    let mut det_abs = 0.0;
    for t in 0..4 {
        e_det += lw[t].abs() * errs[t].0 + 3.0 * u * (lw[t] * l[t]).abs();
        x_det += lw[t].abs() * errs[t].1;
        det_abs += (lw[t] * l[t]).abs();
    }
    x_det += sum_error(4, det_abs);
    for (name, (e, x)) in ["l_cls", "l_reg_l1", "l_reg_iou", "l_dir", "l_det"]
        .iter()
        .zip([e_cls, e_l1, e_iou, e_dir, (e_det, x_det)])
    {
        j.bound_plus(
            name,
            ndarray::arr0(e).into_dyn(),
            &ndarray::arr0(x).into_dyn(),
        );
    }
    j.bound_uniform("num_pos", 0.0);
    j.bound_uniform("dir_targets", 0.0);
    if dir_unstable {
        j.unstable("l_dir", 0);
        j.unstable("l_det", 0);
    }
    if seeds.is_some() {
        j.bound("d_cls_logits", d_cls);
        j.bound("d_box_codes", d_box);
        j.bound("d_dir_logits", d_dir);
    } else {
        // No gradients in the results: drop the exemptions recorded for them.
        j.tensors.remove("d_box_codes");
        j.tensors.remove("d_dir_logits");
    }
    Ok(j)
}
