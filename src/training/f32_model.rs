//! The float32 error model of Eq. 5, the total loss (`spec/total_loss.md`, "Float32 error
//! model"): first-order bounds for an implementation that rounds the term values, the
//! λs and `d_L` to float32 and adds the weighted terms in float32, in any order.
//!
//! Every output is a sum over a set `S` of terms, each either weighted (`λ_i t_i`) or
//! not (`t_i`). With `u = 2⁻²⁴` and `w_i = |λ_i t_i|` (or `|t_i|`):
//!
//! ```text
//! err(λ_i t_i) = 3u w_i          (t_i rounded, λ_i rounded, one product; also a λ applied
//!                                 after a partial sum, as in λ_2d (L_2d,cls + …))
//! err(t_i)     = u w_i           (an input passed through: the upstream log keys)
//! err(Σ_S)     = Σ_S err(term), plus (|S| − 1) u Σ_S w_i   (the worst-case sum in any
//!                                 order, added after SAFETY: it needs no extra factor)
//! err(d_t)     = 3u |λ_t d_L|     (λ rounded, d_L rounded, one product)
//! ```
//!
//! The per-term parts times [`SAFETY`](crate::float32::SAFETY). No decision: `L` is linear in its inputs.

use ndarray::{Array0, ArrayD};

use crate::float32::{sum_error, F32Judgement, UNIT_ROUNDOFF};
use crate::training::total_loss::{gradient, TotalLossParams, LOG_KEYS, TERM_NAMES};

/// The terms of each output: `(index in TERM_NAMES, weighted)`.
fn members(name: &str) -> Vec<(usize, bool)> {
    let w = |r: std::ops::Range<usize>| r.map(|i| (i, true)).collect::<Vec<_>>();
    let raw = |r: std::ops::Range<usize>| r.map(|i| (i, false)).collect::<Vec<_>>();
    if let Some(term) = name.strip_prefix("weighted_") {
        let i = TERM_NAMES.iter().position(|t| *t == term).expect("a term");
        return vec![(i, true)];
    }
    match name {
        "L" | "log_loss" => w(0..10),
        "L_det" => w(1..5),
        "L_im" => w(5..7),
        "L_2d" => w(7..10),
        "log_loss_rpn" | "log_rpn_loss" => w(1..7),
        "log_loss_depth" => w(0..1),
        "log_loss_depth_0_ce" => raw(0..1),
        "log_rpn_loss_cls" => w(1..2),
        "log_rpn_loss_loc" => w(2..3),
        "log_rpn_loss_iou" => raw(3..4),
        "log_rpn_loss_dir" => w(4..5),
        "log_rpn_loss_imitation_spatial_features_2d" => w(5..6),
        "log_rpn_loss_imitation_volume_features" => w(6..7),
        "log_rpn2d_loss_cls" => raw(7..8),
        "log_rpn2d_loss_bbox" => raw(8..9),
        "log_rpn2d_loss_centerness" => raw(9..10),
        "log_loss_rpn2d" => raw(7..10),
        other => panic!("total-loss output `{other}` has no float32 model"),
    }
}

/// Every output name of the op, in the order `run` inserts them.
pub fn output_names() -> Vec<String> {
    let mut v: Vec<String> = ["L", "L_det", "L_im", "L_2d"].map(String::from).to_vec();
    v.extend(TERM_NAMES.iter().map(|t| format!("weighted_{t}")));
    v.extend(LOG_KEYS.iter().map(|k| format!("log_{k}")));
    v
}

fn scalar(v: f64) -> ArrayD<f64> {
    Array0::from_elem((), v).into_dyn()
}

/// The float32 judgement of one case: term values `t` (in [`TERM_NAMES`] order) and the
/// cotangent `d_l`, if given.
pub fn judge(p: &TotalLossParams, t: &[f64; 10], d_l: Option<f64>) -> F32Judgement {
    let u = UNIT_ROUNDOFF;
    let lambda = gradient(p);
    let mut j = F32Judgement::new();
    for name in output_names() {
        let terms = members(&name);
        let (mut err, mut sum_abs, mut extra) = (0.0, 0.0, 0.0);
        for &(i, weighted) in &terms {
            let w = if weighted {
                (lambda[i] * t[i]).abs()
            } else {
                t[i].abs()
            };
            err += if weighted { 3.0 * u * w } else { u * w };
            sum_abs += w;
        }
        if terms.len() > 1 {
            // Added after SAFETY: the worst-case bound of any order needs no factor.
            extra = sum_error(terms.len(), sum_abs);
        }
        j.bound_plus(&name, scalar(err), &scalar(extra));
    }
    if let Some(d) = d_l {
        for (name, l) in TERM_NAMES.iter().zip(lambda) {
            j.bound(&format!("d_{name}"), scalar(3.0 * u * (l * d).abs()));
        }
    }
    j
}
