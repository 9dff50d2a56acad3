//! The float32 error model of the rotated BEV NMS (`spec/evaluation.md`, "NMS", "Float32
//! error model"): an implementation that rounds boxes and scores to float32 and runs the
//! same greedy rule in float32.
//!
//! The outputs are copies (indices, labels, scores): `kept_index` and `kept_label` are
//! exact (allowance 0), `kept_score` is a float32 score (`u |s|`). What float32 can
//! change is *which* boxes are kept, through three decisions, walked in the oracle's
//! order class by class:
//!
//! - the score threshold `s >= score_thresh` compares two rounded inputs; rounding is
//!   monotone, so float32 flips it exactly when `s >= t` and `f32(s) >= f32(t)` differ;
//! - the order (score descending, ties by index): the float32 order is that of the
//!   rounded scores, which differs from the oracle's exactly where two different scores
//!   round to the same float32 number in an order the index tie-break reverses; the
//!   model sorts the rounded scores and compares (the `pre_max_size` cut included). A
//!   permuted run of such scores whose members cannot suppress one another (every
//!   mutual `IoU + SAFETY · err < t`) only permutes their output positions: those are
//!   unstable, nothing else;
//! - suppression `IoU_bev(kept, box) > iou_thresh`: the float32 IoU errs by
//!   `err(A)/D + IoU err(D)/D + u IoU` with `err(A)` the overlap bound of the IoU model
//!   (`spec/iou3d.md`), `err(D) = err(A_a) + err(A_b) + err(A) + 2u (A_a + A_b + A)`,
//!   `err(A_box) = A_box (e_dx/dx + e_dy/dy + u)`, `D = max(U, floor)`. A box is
//!   surely suppressed if some kept box has `IoU − t > SAFETY · err`, surely kept if
//!   every kept box has `t − IoU > SAFETY · err`; otherwise its fate is unstable.
//!
//! Any other unstable decision (a permuted run whose members interact, a threshold
//! flip, a doubtful suppression) makes its output position and every later one unstable
//! (that class's remaining kept boxes, and every position after them: their places
//! shift when the count changes), in all three outputs. Positions before it are stable.

use crate::boxes::Box3d;
use crate::eval::nms::{candidate_order, nms_iou, NmsParams};
use crate::eval::overlap::certainly_disjoint;
use crate::float32::{F32Judgement, SAFETY, UNIT_ROUNDOFF};
use crate::iou3d::f32_model::{bev_iou_error, rounding_errors};
use crate::iou3d::Iou3dParams;

/// The first-order float32 error of the NMS IoU of `a` (kept) and `b`: the rotated BEV
/// IoU's bound of the IoU model ([`bev_iou_error`]) with the rounded boxes' errors.
pub fn nms_iou_error(params: &NmsParams, a: &Box3d, b: &Box3d) -> f64 {
    if certainly_disjoint(a, b) {
        return 0.0;
    }
    let ip = Iou3dParams {
        profile: params.profile,
        union_floor: params.union_floor,
    };
    let (ea, eb) = (rounding_errors(a), rounding_errors(b));
    bev_iou_error(&ip, a, b, &ea, &eb, nms_iou(params, a, b))
}

/// The float32 order of one class: indices with `f32(s) >= f32(t)`, by rounded score
/// descending, ties by ascending index, cut to `pre_max_size`.
fn float32_order(params: &NmsParams, scores: &[f64]) -> Vec<usize> {
    let r = |v: f64| v as f32;
    let t = r(params.score_thresh);
    let mut order: Vec<usize> = (0..scores.len()).filter(|&i| r(scores[i]) >= t).collect();
    order.sort_by(|&a, &b| r(scores[b]).total_cmp(&r(scores[a])));
    order.truncate(params.pre_max_size);
    order
}

/// The float32 judgement of an `nms-bev` case: `scores` `(N, C)` row-major, `kept` the
/// number of kept boxes the oracle returned (the length of the outputs).
pub fn judge(
    params: &NmsParams,
    boxes: &[Box3d],
    scores: &[f64],
    num_classes: usize,
    kept_scores: &[f64],
) -> F32Judgement {
    let total = kept_scores.len();
    let mut first_unstable: Option<usize> = None;
    let mut swapped_positions: Vec<usize> = Vec::new();
    let mut offset = 0;
    for k in 0..num_classes {
        let col: Vec<f64> = (0..boxes.len())
            .map(|i| scores[i * num_classes + k])
            .collect();
        let order = candidate_order(params, &col);
        let order32 = float32_order(params, &col);
        // Where the float32 candidate's order differs. With the same candidates, the
        // float32 order permutes runs of scores that round to one float32 number; a
        // permuted run whose members cannot suppress one another only permutes their
        // output positions (each member's fate depends on the same earlier kept boxes).
        // Otherwise (other candidates, or members that interact) everything from the
        // first difference on is unstable.
        let mut sorted64 = order.clone();
        let mut sorted32 = order32.clone();
        sorted64.sort_unstable();
        sorted32.sort_unstable();
        let r = |v: f64| v as f32;
        let mut swapped = vec![false; boxes.len()];
        let mut order_diff = order.len();
        if sorted64 != sorted32 {
            order_diff = order
                .iter()
                .zip(&order32)
                .position(|(a, b)| a != b)
                .unwrap_or(order.len().min(order32.len()));
        } else {
            let mut p = 0;
            while p < order.len() {
                let mut q = p + 1;
                while q < order.len() && r(col[order[q]]) == r(col[order[p]]) {
                    q += 1;
                }
                if order[p..q] != order32[p..q] {
                    let run = &order[p..q];
                    let interact = run.iter().enumerate().any(|(x, &i)| {
                        run[x + 1..].iter().any(|&k| {
                            let iou = nms_iou(params, &boxes[i], &boxes[k])
                                .max(nms_iou(params, &boxes[k], &boxes[i]));
                            let err = SAFETY
                                * nms_iou_error(params, &boxes[i], &boxes[k])
                                    .max(nms_iou_error(params, &boxes[k], &boxes[i]));
                            iou + err >= params.iou_thresh
                        })
                    });
                    if interact {
                        order_diff = p;
                        break;
                    }
                    for &i in run {
                        swapped[i] = true;
                    }
                }
                p = q;
            }
        }
        let order_same = order.len() == order32.len() && order_diff == order.len();
        let mut kept: Vec<usize> = Vec::new();
        let mut unstable_here = None;
        for (p, &i) in order.iter().enumerate() {
            if kept.len() >= params.post_max_size {
                break;
            }
            if !order_same && p >= order_diff {
                unstable_here = Some(kept.len());
                break;
            }
            let mut surely_suppressed = false;
            let mut doubtful = false;
            for &kb in &kept {
                let iou = nms_iou(params, &boxes[kb], &boxes[i]);
                let err = SAFETY * nms_iou_error(params, &boxes[kb], &boxes[i]);
                if iou - params.iou_thresh > err {
                    surely_suppressed = true;
                    break;
                }
                if (iou - params.iou_thresh).abs() <= err {
                    doubtful = true;
                }
            }
            if surely_suppressed {
                continue;
            }
            if doubtful {
                unstable_here = Some(kept.len());
                break;
            }
            if swapped[i] {
                swapped_positions.push(offset + kept.len());
            }
            kept.push(i);
        }
        if !order_same && unstable_here.is_none() && kept.len() < params.post_max_size {
            // The orders differ only beyond what the oracle walked (a longer float32
            // list): the float32 candidate may keep more boxes.
            unstable_here = Some(kept.len());
        }
        if let Some(pos) = unstable_here {
            first_unstable = Some(offset + pos);
            break;
        }
        offset += kept.len();
    }
    let mut j = F32Judgement::new();
    j.bound_uniform("kept_index", 0.0);
    j.bound_uniform("kept_label", 0.0);
    j.bound(
        "kept_score",
        ndarray::ArrayD::from_shape_vec(
            ndarray::IxDyn(&[total]),
            kept_scores
                .iter()
                .map(|s| UNIT_ROUNDOFF * s.abs())
                .collect(),
        )
        .expect("shape"),
    );
    for name in ["kept_index", "kept_label", "kept_score"] {
        for &pos in swapped_positions.iter().filter(|&&p| p < total) {
            j.unstable(name, pos);
        }
    }
    if let Some(first) = first_unstable {
        for name in ["kept_index", "kept_label", "kept_score"] {
            for pos in first..total {
                j.unstable(name, pos);
            }
        }
    }
    j
}
