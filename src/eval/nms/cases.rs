//! Golden cases for the rotated BEV NMS (`fixtures/nms_bev.json`). The flag
//! `upstream_margin` is computed ([`crate::iou3d::upstream_margin_affects`] on every
//! pair of boxes of a case); the others are chosen by hand.

use ndarray::Array2;

use super::op::{clustered_boxes, NmsBevOp, TOLERANCE};
use crate::boxes::{boxes_to_rows, Box3d};
use crate::cases::{build_fixture, case_rng, CaseSpec};
use crate::eval::nms::NmsParams;
use crate::fixtures::FixtureFile;
use crate::iou3d::upstream_margin_affects;
use crate::profile::Profile;
use crate::tensor::{to_dyn, TensorMap};
use crate::Result;

/// Every flag used in `fixtures/nms_bev.json`, defined once.
pub const NOTES: &[(&str, &str)] = &[
    ("paper_profile", "Paper profile: upstream's values, no union floor."),
    ("upstream_profile", "Upstream profile: score >= 0.1, top 4096, IoU > 0.25, 500 kept, union floor 1e-8."),
    ("small_limits", "pre_max_size 3 and post_max_size 2, to exercise both cuts."),
    ("iou_at_threshold", "A pair with BEV IoU exactly 0.25 (exact in f64): not suppressed (strict >)."),
    ("score_at_threshold", "A score exactly 0.1: kept (>=); 0.0999999 is dropped."),
    ("equal_scores", "Equal scores: the lower input index comes first (stable order); upstream's CUDA sort leaves ties unspecified."),
    ("upstream_margin", "A faithful port of the upstream overlap kernel (1 cm corner margin) would compute a different overlap for some pair of boxes here (computed flag)."),
    ("upstream_margin_flips", "The margin changes the decision: upstream suppresses a box the exact IoU keeps (worked out in spec/evaluation.md)."),
    ("multi_class", "Several classes: output grouped by class in label order."),
    ("rotated", "Rotated boxes."),
    ("generic", "Random clustered car-sized boxes."),
];

fn profile_flag(p: Profile) -> &'static str {
    match p {
        Profile::Paper => "paper_profile",
        Profile::Upstream => "upstream_profile",
    }
}

fn b(a: [f64; 7]) -> Box3d {
    Box3d::from_array(a)
}

#[allow(clippy::too_many_arguments)]
fn case(
    name: &'static str,
    comment: &str,
    flags: &[&'static str],
    params: NmsParams,
    group: &'static str,
    boxes: Vec<Box3d>,
    scores: Vec<f64>,
    classes: usize,
) -> CaseSpec {
    let mut all = vec![profile_flag(params.profile)];
    all.extend_from_slice(flags);
    let margin = (0..boxes.len())
        .any(|i| (i + 1..boxes.len()).any(|j| upstream_margin_affects(&boxes[i], &boxes[j])));
    if margin && !all.contains(&"upstream_margin") {
        all.push("upstream_margin");
    }
    let n = boxes.len();
    let mut inputs = TensorMap::new();
    inputs.insert("boxes".into(), to_dyn(boxes_to_rows(&boxes)));
    inputs.insert(
        "scores".into(),
        to_dyn(Array2::from_shape_vec((n, classes), scores).expect("shape")),
    );
    CaseSpec {
        name,
        comment: comment.to_string(),
        flags: all,
        group,
        profile: params.profile,
        params: serde_json::to_value(params).expect("params serialize"),
        inputs,
    }
}

fn upstream() -> NmsParams {
    NmsParams::for_profile(Profile::Upstream)
}

/// A 1 × 1 square inside a 2 × 2 one (IoU exactly 1/4) and a slightly larger one.
pub fn iou_at_threshold() -> CaseSpec {
    let big = b([10.0, 0.0, -1.0, 2.0, 2.0, 1.5, 0.0]);
    let exact = b([10.25, 0.25, -1.0, 1.0, 1.0, 1.5, 0.0]);
    let big2 = b([20.0, 0.0, -1.0, 2.0, 2.0, 1.5, 0.0]);
    let above = b([20.25, 0.25, -1.0, 1.0, 1.0 + 1.0 / 1024.0, 1.5, 0.0]);
    case("iou_at_threshold", "IoU(2x2, inner 1x1) = 1/(4 + 1 - 1) = 0.25 exactly: kept; the inner box 1/1024 wider: IoU > 0.25, suppressed", &["iou_at_threshold"], upstream(), "upstream", vec![big, exact, big2, above], vec![0.9, 0.8, 0.7, 0.6], 1)
}

/// Scores at the threshold.
pub fn score_at_threshold() -> CaseSpec {
    let boxes = (0..3)
        .map(|i| b([5.0 + 10.0 * i as f64, 0.0, -1.0, 3.9, 1.6, 1.56, 0.0]))
        .collect();
    case(
        "score_at_threshold",
        "Three disjoint boxes scoring 0.1 (kept), 0.0999999 (dropped) and 0.5",
        &["score_at_threshold"],
        upstream(),
        "upstream",
        boxes,
        vec![0.1, 0.0999999, 0.5],
        1,
    )
}

/// Equal scores: the lower index wins, in both orders of overlap.
pub fn equal_scores() -> CaseSpec {
    let a = b([10.0, 0.0, -1.0, 3.9, 1.6, 1.56, 0.0]);
    let a2 = b([10.3, 0.1, -1.0, 3.9, 1.6, 1.56, 0.05]);
    let c = b([30.0, 5.0, -1.0, 3.9, 1.6, 1.56, 1.0]);
    let c2 = b([30.2, 5.1, -1.0, 3.9, 1.6, 1.56, 1.1]);
    case("equal_scores", "Two overlapping pairs, each pair with equal scores (0.7 and 0.7, 0.9 and 0.9): the lower index of each pair is kept", &["equal_scores", "rotated"], upstream(), "upstream", vec![a2, a, c, c2], vec![0.7, 0.7, 0.9, 0.9], 1)
}

/// The margin case of the spec: exact IoU 0.24919 (kept), upstream 0.25075 (suppressed).
pub fn upstream_margin_flips() -> CaseSpec {
    let a = b([0.0, 0.0, -1.0, 2.0, 2.0, 1.5, 0.0]);
    let c = b([0.5035, 0.0, -1.0, 1.003, 1.0, 1.5, 0.0]);
    case("upstream_margin_flips", "Box b (x in [0.002, 1.005]) pokes 5 mm out of box a (x in [-1, 1]): exact IoU 0.998/4.005 = 0.2492, kept; upstream's margin counts b's outside corners, IoU 1.003/4 = 0.2507, suppressed", &["upstream_margin", "upstream_margin_flips"], upstream(), "upstream", vec![a, c], vec![0.9, 0.8], 1)
}

/// Small pre/post limits.
pub fn small_limits() -> CaseSpec {
    let mut p = upstream();
    p.pre_max_size = 3;
    p.post_max_size = 2;
    let boxes = (0..5)
        .map(|i| b([5.0 + 10.0 * i as f64, 0.0, -1.0, 3.9, 1.6, 1.56, 0.0]))
        .collect();
    case("small_limits", "Five disjoint boxes, pre_max_size 3 (the two lowest scores never enter), post_max_size 2 (the third kept box is cut)", &["small_limits"], p, "small_limits", boxes, vec![0.5, 0.9, 0.3, 0.7, 0.8], 1)
}

/// Random clustered boxes, three classes, both profiles.
pub fn generic_multi_class() -> CaseSpec {
    let (boxes, scores) = clustered_boxes(&mut case_rng("generic_multi_class"), 24, 3);
    case(
        "generic_multi_class",
        "24 clustered random car-sized boxes (clusters of 8), 3 classes with random scores",
        &["generic", "multi_class", "rotated"],
        upstream(),
        "upstream",
        boxes,
        scores,
        3,
    )
}

/// The same boxes in the paper profile.
pub fn generic_paper() -> CaseSpec {
    let (boxes, scores) = clustered_boxes(&mut case_rng("generic_paper"), 16, 2);
    case(
        "generic_paper",
        "16 clustered random boxes, 2 classes, paper profile (no union floor)",
        &["generic", "multi_class", "rotated"],
        NmsParams::for_profile(Profile::Paper),
        "paper",
        boxes,
        scores,
        2,
    )
}

/// The fixture file.
pub fn fixture() -> Result<FixtureFile> {
    build_fixture(
        &NmsBevOp,
        NOTES,
        TOLERANCE,
        TOLERANCE,
        vec![
            iou_at_threshold(),
            score_at_threshold(),
            equal_scores(),
            upstream_margin_flips(),
            small_limits(),
            generic_multi_class(),
            generic_paper(),
        ],
    )
}
