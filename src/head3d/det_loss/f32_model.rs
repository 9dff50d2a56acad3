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
//! IoU      err(IoU) = Σ_q max_± |IoU(box ± SAFETY e_q) − IoU| / SAFETY + 16u (IoU + (A_a + A_b) h / U)
//! terms    err(L_t) = Σ err(term) / n_t + 4u |L_t|, plus (n − 1) u Σ|term| / n_t unscaled
//! l_det    Σ_t (λ_t err(L_t) + 3u |λ_t L_t|), plus Σ_t λ_t (sum part of L_t) + 3u Σ_t |λ_t L_t|
//!
//! (the worst-case sum bounds are added after `SAFETY`, not multiplied by it: they hold
//! for any order and need no extra factor).
//! seeds    err(g_t) = (u|d_t| + 3u|λ_t d_det| + u|d_t + λ_t d_det|) / n_t + 4u |g_t|
//! ```
//!
//! The IoU term is propagated through the float32 error `e_q` of each of the 14 decoded
//! box parameters (prediction and target; positions `6u (|p| + |anchor| + |p − anchor| +
//! dx + dy + dz)`, sizes `6u |p| + u |t_k| |p|`, headings `4u (|t_6| + |a_6| + π + |p|)`)
//! by evaluating the oracle's IoU and its exact gradient at `±SAFETY · e_q`: a
//! first-order propagation of the input error that also covers a kink (a one-sided
//! piece changing) or an ill-conditioned crossing within that distance. The gradient of
//! the IoU term then goes through the decoder's Jacobian `J`:
//! `|g_iou| (|J|ᵀ err(∂IoU/∂box) + (4u + u max|δ|) |J|ᵀ|∂IoU/∂box|) + err(g_iou) |J|ᵀ|∂IoU/∂box|`.
//!
//! Decisions. The direction bin compares `x = θ_g − θ_off` with the multiples of `π`;
//! with `err(θ_g) = 4u (|t_6| + |a_6| + π + |θ_g|)` and
//! `err(v) = err(θ_g) + u|θ_off| + u|x| + 8π u (|⌊x/2π⌋| + 1) + 2u|v|`, the bin is
//! unstable when `|x − π round(x/π)| <= SAFETY · err(v)`: that positive's `dir_targets`
//! and `d_dir_logits`, and `l_dir`, `l_det` are exempt. The sign of an L1 residual
//! (paper, `ρ = |d|`, `ρ' = sign d`): rounding is monotone, so float32 flips the sign of
//! `δ_k − t_k` exactly when it differs from the sign of `f32(δ_k) − f32(t_k)` (for the
//! heading also within the error of `|r| = π`); then that element of `d_box_codes` is
//! exempt. Labels are exact inputs: `num_pos` and the normalisers are exact.

use ndarray::{ArrayD, IxDyn};

use crate::box_coder::{decode_one, decode_one_backward};
use crate::boxes::Box3d;
use crate::float32::{sum_error, F32Judgement, SAFETY, UNIT_ROUNDOFF};
use crate::head3d::det_loss::{
    direction_bin, focal, reg_penalty, softmax_ce, DetLossCotangents, DetLossInputs, DetLossParams,
    Normaliser, RegLoss,
};
use crate::iou3d::{iou_pair, iou_pair_backward};
use crate::Result;

const PI: f64 = core::f64::consts::PI;

fn row7(t: &ndarray::ArrayView3<f64>, b: usize, a: usize) -> [f64; 7] {
    std::array::from_fn(|k| t[[b, a, k]])
}

/// Float32 error of each parameter of a box decoded from code `t` against anchor `a`.
fn decode_errors(t: &[f64; 7], a: &Box3d, bx: &Box3d) -> [f64; 7] {
    let u = UNIT_ROUNDOFF;
    let (p, an) = (bx.to_array(), a.to_array());
    let dims = bx.dx + bx.dy + bx.dz;
    std::array::from_fn(|k| match k {
        0..=2 => 6.0 * u * (p[k].abs() + an[k].abs() + (p[k] - an[k]).abs() + dims),
        3..=5 => 6.0 * u * p[k].abs() + u * t[k].abs() * p[k].abs(),
        _ => 4.0 * u * (t[6].abs() + an[6].abs() + PI + p[6].abs()),
    })
}

fn perturbed(b: &Box3d, k: usize, by: f64) -> Box3d {
    let mut v = b.to_array();
    v[k] += by;
    Box3d::from_array(v)
}

/// The IoU's value error and the error of its gradient with respect to the prediction
/// (box order) for one positive.
fn iou_errors(
    params: &DetLossParams,
    pred: &Box3d,
    e_pred: &[f64; 7],
    gt: &Box3d,
    e_gt: &[f64; 7],
) -> (f64, [f64; 7], [f64; 7]) {
    let u = UNIT_ROUNDOFF;
    let d = iou_pair(&params.iou, pred, gt);
    let (g0, _) = iou_pair_backward(&params.iou, pred, gt, 1.0);
    let mut e_val = 0.0;
    let mut e_grad = [0.0; 7];
    for side in 0..2 {
        for q in 0..7 {
            let e = if side == 0 { e_pred[q] } else { e_gt[q] };
            if e == 0.0 {
                continue;
            }
            let mut dv = 0.0f64;
            let mut dg = [0.0f64; 7];
            for sign in [-1.0, 1.0] {
                let (p, g) = if side == 0 {
                    (perturbed(pred, q, sign * SAFETY * e), *gt)
                } else {
                    (*pred, perturbed(gt, q, sign * SAFETY * e))
                };
                dv = dv.max((iou_pair(&params.iou, &p, &g).iou - d.iou).abs());
                let (gp, _) = iou_pair_backward(&params.iou, &p, &g, 1.0);
                for j in 0..7 {
                    dg[j] = dg[j].max((gp[j] - g0[j]).abs());
                }
            }
            e_val += dv / SAFETY;
            for j in 0..7 {
                e_grad[j] += dg[j] / SAFETY;
            }
        }
    }
    let areas = pred.dx * pred.dy + gt.dx * gt.dy;
    let union = d.union.max(params.iou.union_floor);
    let scale = if union > 0.0 {
        areas * d.height_overlap / union
    } else {
        0.0
    };
    e_val += 16.0 * u * (d.iou + scale);
    let g_norm = g0.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    for v in e_grad.iter_mut() {
        *v += 16.0 * u * g_norm;
    }
    (e_val, e_grad, g0)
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
    let max_code = x.box_codes.iter().fold(0.0f64, |m, v| m.max(v.abs()));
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
        // Direction.
        let gt_box = decode_one(&params.coder, &t, anchor);
        let theta = gt_box.heading;
        let xd = theta - params.dir_offset;
        let e_theta = 4.0 * u * (t[6].abs() + anchor.heading.abs() + PI + theta.abs());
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
        // IoU.
        let pred = decode_one(&params.coder, &delta, anchor);
        let e_pred = decode_errors(&delta, anchor, &pred);
        let e_gt = decode_errors(&t, anchor, &gt_box);
        let (e_iou, e_grad, g_box) = iou_errors(params, &pred, &e_pred, &gt_box, &e_gt);
        let iou = iou_pair(&params.iou, &pred, &gt_box).iou;
        iou_err += e_iou + u * (1.0 - iou).abs();
        iou_abs += (1.0 - iou).abs();
        if let Some(s) = &seeds {
            let (g, eg) = s[2];
            // Rows of the decoder's Jacobian: ∂box_q/∂δ for q = 0..7.
            let rows: Vec<[f64; 7]> = (0..7)
                .map(|q| {
                    let mut unit = [0.0; 7];
                    unit[q] = 1.0;
                    decode_one_backward(&params.coder, &delta, anchor, &unit)
                })
                .collect();
            for k in 0..7 {
                let (mut je, mut jg) = (0.0, 0.0);
                for q in 0..7 {
                    je += rows[q][k].abs() * e_grad[q];
                    jg += (rows[q][k] * g_box[q]).abs();
                }
                let e = g.abs() * (je + (4.0 * u + u * max_code) * jg) + eg * jg;
                // Plus the rounding of the sum of the two parts (the oracle's value).
                let total = d_box_codes.map_or(0.0, |v| v[[b, a, k]].abs());
                d_box[[b, a, k]] += e + u * total;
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
