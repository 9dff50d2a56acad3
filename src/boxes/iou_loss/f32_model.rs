//! The float32 error model of the IoU loss, Eq. S2 (`spec/iou3d.md`, "Float32 error
//! model of the IoU loss"): the decoder's error per decoded parameter, the IoU model of
//! [`crate::iou3d::f32_model`] with those errors, the loss, and both gradients.
//!
//! The decoded prediction's float32 error per parameter is the decoder's bound,
//! [`crate::box_coder::f32_model::decoded_box_errors`] (`spec/box_coder.md`, "Float32
//! error model"), the same bound `box-decode` states for its `boxes` and `L_det` uses
//! for its decoded boxes; the ground truth carries its rounding `u |g_k|`.
//! Then, for `IoU = IoU(pred, g)` with the errors of [`crate::iou3d::f32_model`]:
//!
//! ```text
//! loss    : |w| err(IoU) + 3u |w| |1 − IoU|
//! d_deltas: |J|ᵀ (c (err(g) + 3u |g|)) + (5u + u |t_k|) |J|ᵀ |c g|,  c = |w d_loss|
//! fd      : jac_k = (IoU(p + h e_k) − IoU(p − h e_k)) / 2h in float32:
//!           err = (err₀(IoU₊) + err₀(IoU₋)) / 2h + Σ_m |g₊ − g₋|_m e_m / 2h
//!                 + |jac_k| (u (|p_k| + h) / h + 3u),   then through |J|ᵀ as d_deltas
//! ```
//!
//! In the difference the input errors (the rounded ground truth, the decoded
//! prediction's error) are common to both IoUs: they move it by the change of the
//! gradient across the step, `Σ_m |g(p + h e_k) − g(p − h e_k)|_m e_m / 2h` (the exact
//! f64 gradients of both boxes), while only the internal rounding `err₀` (the IoU model
//! with zero input errors) differs between the two evaluations, as does the rounding of
//! `p_k ± h`.
//!
//! `J` is the decoder's Jacobian `∂box/∂code`. Unstable: a pair the IoU model calls
//! unstable exempts its row of `d_deltas` (the exact gradient's piece); the central
//! difference of a continuous IoU has no decision and is never exempt.

use ndarray::{ArrayD, IxDyn};

use crate::box_coder::decode_one;
use crate::box_coder::f32_model::{decoded_box_errors, decoder_abs_jacobian, through_decoder};
use crate::boxes::Box3d;
use crate::float32::{F32Judgement, UNIT_ROUNDOFF};
use crate::iou3d::f32_model::{gradient_errors, pair_errors, rounding_errors};
use crate::iou3d::{iou_pair, iou_pair_backward};
use crate::iou_loss::IouLossParams;

/// The float32 error of each parameter of `decode(t, a)` (canonical order): the
/// decoder's one bound, [`decoded_box_errors`].
pub fn decode_errors(params: &IouLossParams, t: &[f64; 7], a: &Box3d) -> [f64; 7] {
    decoded_box_errors(&params.coder, t, a)
}

/// The float32 judgement of an `iou-loss` case.
pub fn judge(
    params: &IouLossParams,
    deltas: &[[f64; 7]],
    anchors: &[Box3d],
    gt: &[Box3d],
    weights: &[f64],
    d_loss: Option<&[f64]>,
) -> F32Judgement {
    let u = UNIT_ROUNDOFF;
    let n = anchors.len();
    let mut j = F32Judgement::new();
    let mut e_loss = vec![0.0; n];
    let mut e_iou = vec![0.0; n];
    let mut e_pred = ArrayD::<f64>::zeros(IxDyn(&[n, 7]));
    let mut e_dd = ArrayD::<f64>::zeros(IxDyn(&[n, 7]));
    let mut e_fd = ArrayD::<f64>::zeros(IxDyn(&[n, 7]));
    for i in 0..n {
        let t = &deltas[i];
        let pred = decode_one(&params.coder, t, &anchors[i]);
        let ep = decode_errors(params, t, &anchors[i]);
        let eg = rounding_errors(&gt[i]);
        let pe = pair_errors(&params.iou, &pred, &gt[i], &ep, &eg);
        let iou = iou_pair(&params.iou, &pred, &gt[i]).iou;
        let w = weights[i];
        e_iou[i] = pe.iou;
        e_loss[i] = w.abs() * pe.iou + 3.0 * u * w.abs() * (1.0 - iou).abs();
        for k in 0..7 {
            e_pred[[i, k]] = ep[k];
        }
        let Some(d) = d_loss else { continue };
        let c = (w * d[i]).abs();
        let jac = decoder_abs_jacobian(&params.coder, t, &anchors[i]);
        // The exact gradient.
        if pe.unstable {
            for k in 0..7 {
                j.unstable("d_deltas", i * 7 + k);
            }
        } else {
            let (ga_err, _, ga, _) = gradient_errors(&params.iou, &pred, &gt[i], &ep, &eg, &pe);
            let err: [f64; 7] = core::array::from_fn(|m| c * (ga_err[m] + 3.0 * u * ga[m].abs()));
            let g: [f64; 7] = core::array::from_fn(|m| c * ga[m]);
            let e = through_decoder(&jac, t, &err, &g);
            for k in 0..7 {
                e_dd[[i, k]] = e[k];
            }
        }
        // Upstream's float32 central difference.
        let h = params.fd_step;
        let x = pred.to_array();
        let mut err = [0.0; 7];
        let mut g = [0.0; 7];
        for k in 0..7 {
            let (mut plus, mut minus) = (x, x);
            plus[k] += h;
            minus[k] -= h;
            if (3..6).contains(&k) && minus[k] <= 0.0 {
                continue; // the op itself reports this as an error
            }
            let (bp, bm) = (Box3d::from_array(plus), Box3d::from_array(minus));
            let (ip, im) = (
                iou_pair(&params.iou, &bp, &gt[i]).iou,
                iou_pair(&params.iou, &bm, &gt[i]).iou,
            );
            let jk = (ip - im) / (2.0 * h);
            // Internal rounding of the two IoUs (no input errors: those are common to
            // both and enter through the gradients' difference below).
            let zero = [0.0; 7];
            let int_p = pair_errors(&params.iou, &bp, &gt[i], &zero, &zero).iou;
            let int_m = pair_errors(&params.iou, &bm, &gt[i], &zero, &zero).iou;
            let (gpa, gpb) = iou_pair_backward(&params.iou, &bp, &gt[i], 1.0);
            let (gma, gmb) = iou_pair_backward(&params.iou, &bm, &gt[i], 1.0);
            let common: f64 = (0..7)
                .map(|m| (gpa[m] - gma[m]).abs() * ep[m] + (gpb[m] - gmb[m]).abs() * eg[m])
                .sum::<f64>()
                / (2.0 * h);
            let e_jk = (int_p + int_m) / (2.0 * h)
                + common
                + jk.abs() * (u * (x[k].abs() + h) / h + 3.0 * u);
            err[k] = c * (e_jk + 3.0 * u * jk.abs());
            g[k] = c * jk;
        }
        let e = through_decoder(&jac, t, &err, &g);
        for k in 0..7 {
            e_fd[[i, k]] = e[k];
        }
    }
    let vec1 = |v: Vec<f64>| ArrayD::from_shape_vec(IxDyn(&[n]), v).expect("shape");
    j.bound("loss", vec1(e_loss));
    j.bound("iou", vec1(e_iou));
    j.bound("pred_boxes", e_pred);
    if d_loss.is_some() {
        j.bound("d_deltas", e_dd);
        j.bound("d_deltas_upstream_fd", e_fd);
    }
    j
}
