//! Rotated bird's-eye-view non-maximum suppression per class — the inference step of
//! supplementary Sec. 1 (the paper gives no values; the upstream ones are the defaults).
//! Spec page `spec/evaluation.md` ("NMS").
//!
//! ```text
//! for each class k = 1..C (column k − 1 of the scores):
//!   candidates  = { i : s[i, k] >= score_thresh }
//!   order       = candidates sorted by score descending, ties by ascending box index
//!   order       = the first pre_max_size of them
//!   greedy      : walk `order`; a box is kept unless IoU_bev(kept, box) > iou_thresh
//!                 for some already kept box (strict >); stop after post_max_size kept
//!   IoU_bev     = I / max((A_kept + A_box) − I, union_floor),  A = dx · dy,
//!                 I = crate::iou3d::bev_overlap(kept, box)      (exact f64, no margin)
//! output: the kept boxes of class 1, then class 2, …, each in descending score
//! ```
//!
//! Stopping at `post_max_size` gives the same boxes as upstream's "suppress all, then
//! keep the first 500": a box's fate depends only on the boxes before it. Inference
//! only: no gradient (upstream runs it under `torch.no_grad`; the output is piecewise
//! constant in the inputs).

pub mod cases;
pub mod f32_model;
pub mod op;

use serde::{Deserialize, Serialize};

use super::overlap::certainly_disjoint;
use crate::boxes::Box3d;
use crate::iou3d::bev_overlap;
use crate::profile::Profile;
use crate::{Error, Result};

/// Upstream's score threshold (`SCORE_THRESH: 0.1`, kept if `>=`; `liga/utils/nms_utils.py`).
pub const UPSTREAM_SCORE_THRESH: f64 = 0.1;
/// Upstream's pre-NMS size per class (`NMS_PRE_MAXSIZE: 4096`).
pub const UPSTREAM_PRE_MAX_SIZE: usize = 4096;
/// Upstream's post-NMS size per class (`NMS_POST_MAXSIZE: 500`).
pub const UPSTREAM_POST_MAX_SIZE: usize = 500;
/// Upstream's IoU threshold (`NMS_THRESH: 0.25`, suppress if `>`).
pub const UPSTREAM_IOU_THRESH: f64 = 0.25;
/// Upstream's union floor `fmaxf(sa + sb − s_overlap, EPS)`, `EPS = 1e-8`
/// (`liga/ops/iou3d_nms/src/iou3d_nms_kernel.cu`, `iou_bev`).
pub const UPSTREAM_UNION_FLOOR: f64 = 1e-8;

/// Parameters of the NMS.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NmsParams {
    /// The profile these values were taken from (provenance only).
    pub profile: Profile,
    /// Keep candidates with score `>=` this.
    pub score_thresh: f64,
    /// At most this many candidates per class enter the greedy step.
    pub pre_max_size: usize,
    /// At most this many boxes are kept per class.
    pub post_max_size: usize,
    /// Suppress a box whose BEV IoU with a kept box is `>` this.
    pub iou_thresh: f64,
    /// The union is replaced by `max(U, union_floor)`; 0 = no floor.
    pub union_floor: f64,
}

impl NmsParams {
    /// Both profiles use upstream's values (the paper gives none); the paper profile has
    /// no union floor (`U >= max(A_a, A_b) > 0` for valid boxes).
    pub fn for_profile(profile: Profile) -> Self {
        NmsParams {
            profile,
            score_thresh: UPSTREAM_SCORE_THRESH,
            pre_max_size: UPSTREAM_PRE_MAX_SIZE,
            post_max_size: UPSTREAM_POST_MAX_SIZE,
            iou_thresh: UPSTREAM_IOU_THRESH,
            union_floor: match profile {
                Profile::Paper => 0.0,
                Profile::Upstream => UPSTREAM_UNION_FLOOR,
            },
        }
    }

    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        if !self.score_thresh.is_finite() {
            return Err(Error::param("score_thresh", "must be finite"));
        }
        if !(self.iou_thresh.is_finite() && (0.0..=1.0).contains(&self.iou_thresh)) {
            return Err(Error::param("iou_thresh", "must be in [0, 1]"));
        }
        if !(self.union_floor.is_finite() && self.union_floor >= 0.0) {
            return Err(Error::param("union_floor", "must be finite and >= 0"));
        }
        Ok(())
    }
}

/// One kept box.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Kept {
    /// Index of the box in the input.
    pub index: usize,
    /// Class label, `1..=C` (column + 1, as upstream's `pred_labels`).
    pub label: usize,
    /// Its score for that class.
    pub score: f64,
}

/// BEV IoU of the NMS: `I / max((A_a + A_b) − I, floor)`, `a` the kept box.
pub fn nms_iou(params: &NmsParams, a: &Box3d, b: &Box3d) -> f64 {
    if certainly_disjoint(a, b) {
        return 0.0;
    }
    let inter = bev_overlap(a, b);
    let union = a.dx * a.dy + b.dx * b.dy - inter;
    let denom = if union < params.union_floor {
        params.union_floor
    } else {
        union
    };
    inter / denom
}

/// The candidate order of one class: indices with `score >= score_thresh`, by score
/// descending, ties by ascending index, cut to `pre_max_size`.
pub fn candidate_order(params: &NmsParams, scores: &[f64]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..scores.len())
        .filter(|&i| scores[i] >= params.score_thresh)
        .collect();
    // A stable sort on the descending score keeps ascending indices among equal scores.
    order.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]));
    order.truncate(params.pre_max_size);
    order
}

/// Greedy suppression over `order` (see the module doc); returns the kept indices.
pub fn greedy(params: &NmsParams, boxes: &[Box3d], order: &[usize]) -> Vec<usize> {
    let mut kept: Vec<usize> = Vec::new();
    for &i in order {
        if kept.len() >= params.post_max_size {
            break;
        }
        let suppressed = kept
            .iter()
            .any(|&k| nms_iou(params, &boxes[k], &boxes[i]) > params.iou_thresh);
        if !suppressed {
            kept.push(i);
        }
    }
    kept
}

/// NMS of every class. `boxes` are canonical boxes `(N)`, `scores` `(N, C)` row-major
/// (`scores[i · C + k]`); errors on invalid boxes, non-finite scores or wrong lengths.
///
/// ```
/// use liga_ref::boxes::Box3d;
/// use liga_ref::eval::nms::{nms_bev, NmsParams};
/// use liga_ref::profile::Profile;
/// let a = Box3d::from_array([10.0, 0.0, -1.0, 4.0, 2.0, 1.5, 0.0]);
/// let b = Box3d::from_array([10.5, 0.0, -1.0, 4.0, 2.0, 1.5, 0.1]); // overlaps a
/// let c = Box3d::from_array([20.0, 5.0, -1.0, 4.0, 2.0, 1.5, 0.0]); // far away
/// let kept = nms_bev(&NmsParams::for_profile(Profile::Upstream), &[a, b, c], &[0.9, 0.8, 0.7], 1).unwrap();
/// assert_eq!(kept.iter().map(|k| k.index).collect::<Vec<_>>(), vec![0, 2]);
/// ```
pub fn nms_bev(
    params: &NmsParams,
    boxes: &[Box3d],
    scores: &[f64],
    num_classes: usize,
) -> Result<Vec<Kept>> {
    params.validate()?;
    if num_classes == 0 || scores.len() != boxes.len() * num_classes {
        return Err(Error::shape(
            "scores",
            format!("(N, C) with N = {} boxes and C >= 1", boxes.len()),
            &[scores.len()],
        ));
    }
    for (i, b) in boxes.iter().enumerate() {
        b.validate(&format!("boxes[{i}]"))?;
    }
    if let Some(i) = scores.iter().position(|s| !s.is_finite()) {
        return Err(Error::NonFinite {
            tensor: "scores".into(),
            index: vec![i / num_classes, i % num_classes],
            value: scores[i],
        });
    }
    let mut out = Vec::new();
    for k in 0..num_classes {
        let col: Vec<f64> = (0..boxes.len())
            .map(|i| scores[i * num_classes + k])
            .collect();
        let order = candidate_order(params, &col);
        for i in greedy(params, boxes, &order) {
            out.push(Kept {
                index: i,
                label: k + 1,
                score: col[i],
            });
        }
    }
    Ok(out)
}
