//! The float32 error model of `decode-detections` (`spec/evaluation.md`, "Decoding",
//! "Float32 error model").
//!
//! Per box, with `u = 2⁻²⁴`, inputs rounded, one rounding per operation ([`E`]):
//!
//! ```text
//! the decoded box   the decoder's one bound, box_coder::f32_model::decoded_box_errors
//!                   (box-decode's `boxes`, and the box the IoU loss and L_det decode)
//! heading        θ, that box's heading, then the direction fix
//!                r = (θ − θ₀) − floor((θ − θ₀)/P + ρ) P,  θ' = r + θ₀ + P k (+ the wrap):
//!                e(θ') = e(θ) + u (3|θ − θ₀| + 3|θ₀| + (|n| + k + 1) (P + 1) · 3 + 3|θ'|)
//! scores         σ(x): the input envelope + 3u σ
//! d_box_codes    the decode backward: d · d_a (e(d_a) + u d_a), d · exp(t) a (u |t| + 5u),
//!                the heading's cotangent (+ the camera form's sums)
//! d_cls_logits   d s (1 − s) with e(1 − s) = 3u s + u (1 − s): |d| (3u s² + 3u s(1 − s)) + …
//! ```
//!
//! times [`SAFETY`]. Unstable: `dir_bins` is the argmax of rounded inputs, so float32
//! flips it exactly when the rounded logits have another first maximum (rounding is
//! monotone; a tie of equal inputs stays a tie, decided by the lowest index); then that
//! box's bin and heading are exempt. A `floor` of the direction fix (or of the paper's
//! wrap) whose argument is within `SAFETY · e` of an integer moves the heading by `P` (or
//! `2π`): that heading is exempt (the `bin_boundary` cases). The gradients do not
//! depend on either decision (`∂θ''/∂θ = 1` on every piece).

use ndarray::{ArrayD, ArrayView2, IxDyn};

use crate::box_coder::f32_model::decoded_box_errors;
use crate::box_coder::CoderFrame;
use crate::boxes::Box3d;
use crate::eval::decode::{argmax_first, sigmoid, DecodeParams};
use crate::float32::{input_envelope, r32, F32Judgement, E, SAFETY, UNIT_ROUNDOFF as U};

/// The judgement of one case. `boxes`, `scores` are the oracle's results; the
/// cotangents are given with the gradients.
#[allow(clippy::too_many_arguments)]
pub fn judge(
    p: &DecodeParams,
    codes: ArrayView2<f64>,
    anchors: &[Box3d],
    dir_logits: ArrayView2<f64>,
    cls_logits: ArrayView2<f64>,
    boxes: ArrayView2<f64>,
    cot: Option<(ArrayView2<f64>, ArrayView2<f64>)>,
) -> F32Judgement {
    let n = anchors.len();
    let c = cls_logits.ncols();
    let mut j = F32Judgement::new();
    let mut b_boxes = ArrayD::<f64>::zeros(IxDyn(&[n, 7]));
    let mut b_codes = ArrayD::<f64>::zeros(IxDyn(&[n, 7]));
    let camera = p.coder.frame == CoderFrame::Camera;
    let period = 2.0 * core::f64::consts::PI / p.num_dir_bins as f64;
    // The code index of each canonical component (the camera form's [x_c, y_c, z_c, w, l,
    // h, θ] = [−y, −(z − dz/2), x, dy, dx, dz, −heading − π/2]).
    let src: [usize; 7] = if camera {
        [2, 0, 1, 4, 3, 5, 6]
    } else {
        [0, 1, 2, 3, 4, 5, 6]
    };
    for i in 0..n {
        let a = &anchors[i];
        let code: [f64; 7] = std::array::from_fn(|k| codes[[i, k]]);
        // The decoded box: the decoder's one bound, in canonical order.
        let e_box = decoded_box_errors(&p.coder, &code, a);
        for k in 0..6 {
            b_boxes[[i, k]] = e_box[k];
        }
        // Heading: the decoded heading (camera form: −(t_θ + (−a_θ − π/2)) − π/2), then
        // the fix.
        let theta = if camera {
            a.heading - code[6]
        } else {
            code[6] + a.heading
        };
        let offset = p.dir_offset;
        let x = theta - offset;
        let e_x = e_box[6] + U * offset.abs() + U * x.abs();
        let arg = x / period + p.dir_limit_offset;
        let e_arg = (e_x + U * period * x.abs() / period) / period + 2.0 * U * arg.abs();
        let near_int = |v: f64, e: f64| (v - libm::round(v)).abs() <= SAFETY * e;
        let mut unstable_heading = near_int(arg, e_arg);
        let fl = libm::floor(arg);
        let k = argmax_first(&dir_logits.row(i).to_vec()) as f64;
        let h = boxes[[i, 6]];
        let mut e_h = e_x
            + U * (3.0 * x.abs()
                + 3.0 * offset.abs()
                + 3.0 * (fl.abs() + k + 1.0) * (period + 1.0))
            + 3.0 * U * h.abs();
        if p.wrap_heading {
            let two_pi = 2.0 * core::f64::consts::PI;
            let pre = h + libm::floor(h / two_pi + 0.5) * two_pi;
            let w = pre / two_pi + 0.5;
            let e_w = e_h / two_pi + 2.0 * U * w.abs();
            unstable_heading |= near_int(w, e_w);
            e_h += 3.0 * U * (pre.abs() + (libm::floor(w).abs() + 1.0) * (two_pi + 1.0));
        }
        b_boxes[[i, 6]] = e_h;
        // The direction bin from the rounded logits.
        let row: Vec<f64> = dir_logits.row(i).to_vec();
        let rounded: Vec<f64> = row.iter().map(|&v| r32(v)).collect();
        if argmax_first(&row) != argmax_first(&rounded) {
            j.unstable("dir_bins", i);
            unstable_heading = true;
        }
        if unstable_heading {
            j.unstable("boxes", i * 7 + 6);
        }
        // Gradients of the codes.
        if let Some((db, _)) = cot {
            let ae: [E; 7] = std::array::from_fn(|k| E::input(a.to_array()[k]));
            // The diagonal of the two BEV sizes (dx, dy in either form).
            let diag = ae[3].mul(ae[3]).add(ae[4].mul(ae[4]));
            let d_a = E {
                v: libm::sqrt(diag.v),
                e: 0.5 * diag.e / libm::sqrt(diag.v) + U * libm::sqrt(diag.v),
            };
            let d: [f64; 7] = std::array::from_fn(|k| db[[i, k]]);
            let conv = if camera {
                2.0 * U * (d[2].abs() + 0.5 * d[5].abs())
            } else {
                0.0
            };
            for k in 0..2 {
                b_codes[[i, src[k]]] =
                    d[k].abs() * (d_a.e + U * d_a.v) + U * (d[k] * d_a.v).abs() + conv;
            }
            b_codes[[i, src[2]]] =
                d[2].abs() * (ae[5].e + U * a.dz) + U * (d[2] * a.dz).abs() + conv;
            for k in 3..6 {
                let g = libm::exp(codes[[i, src[k]]]) * a.to_array()[k];
                // The camera form's h also receives half the vertical cotangent.
                let dk = d[k].abs()
                    + if camera && k == 5 {
                        0.5 * d[2].abs()
                    } else {
                        0.0
                    };
                b_codes[[i, src[k]]] =
                    dk * g.abs() * (U * codes[[i, src[k]]].abs() + 5.0 * U) + conv;
            }
            b_codes[[i, 6]] = U * d[6].abs();
        }
    }
    let mut b_scores = ArrayD::<f64>::zeros(IxDyn(&[n, c]));
    let mut b_dcls = ArrayD::<f64>::zeros(IxDyn(&[n, c]));
    for i in 0..n {
        for q in 0..c {
            let x = cls_logits[[i, q]];
            let s = sigmoid(x);
            b_scores[[i, q]] = input_envelope(sigmoid, x) + 3.0 * U * s;
            if let Some((_, ds)) = cot {
                let d = ds[[i, q]];
                let e_s = input_envelope(sigmoid, x) + 3.0 * U * s;
                let e_one_minus = e_s + U * (1.0 - s);
                b_dcls[[i, q]] =
                    d.abs() * (e_s * (1.0 - s) + s * e_one_minus + 3.0 * U * s * (1.0 - s));
            }
        }
    }
    j.bound("boxes", b_boxes);
    j.bound("dir_bins", ArrayD::zeros(IxDyn(&[n])));
    j.bound("scores", b_scores);
    if cot.is_some() {
        j.bound("d_box_codes", b_codes);
        j.bound("d_cls_logits", b_dcls);
    }
    j
}
