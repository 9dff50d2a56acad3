//! Golden cases of the 2D head (`fixtures/targets_2d.json`, `fixtures/anchors_2d.json`,
//! `fixtures/assign_2d.json`, `fixtures/loss_2d.json`).
//!
//! Flags are computed from the case's own data by the math modules (a case claims an
//! edge case only when it really hits it); `tests/suite/head2d.rs` checks that every flag
//! below is used by some case.

use ndarray::{Array0, Array1, Array2, Array3};

use crate::boxes::{boxes_to_rows, Box3d};
use crate::cases::{build_fixture, case_rng, CaseSpec};
use crate::fixtures::FixtureFile;
use crate::head2d::anchors::{generate, AnchorParams, Box2d};
use crate::head2d::assign::{assign, centre, inside_depth, iou_2d, AssignParams, Assignment};
use crate::head2d::loss::{target_box, Loss2dParams};
use crate::head2d::op::{
    boxes_2d_to_array, example_projection, projection_tensor, random_car, random_gt_2d,
    toy_anchor_params, Anchors2dOp, Assign2dOp, Loss2dOp, Targets2dOp, GRADIENT_TOLERANCE,
    TOLERANCE,
};
use crate::head2d::targets::{target_of_box, TargetParams};
use crate::profile::Profile;
use crate::tensor::{to_dyn, TensorMap};
use crate::Result;

fn profile_flag(profile: Profile) -> &'static str {
    match profile {
        Profile::Paper => "paper_profile",
        Profile::Upstream => "upstream_profile",
    }
}

const PROFILE_NOTES: [(&str, &str); 2] = [
    ("paper_profile", "Paper profile parameters (spec/head2d.md, divergence table)."),
    ("upstream_profile", "Upstream profile parameters (xy-guo/LIGA-Stereo@aee3731 with xy-guo/mmdetection_kitti@5cf3d22)."),
];

fn vector(v: Vec<f64>) -> ndarray::ArrayD<f64> {
    to_dyn(Array1::from_vec(v))
}

fn scalar(v: f64) -> ndarray::ArrayD<f64> {
    to_dyn(Array0::from_elem((), v))
}

fn notes(extra: &[(&'static str, &'static str)]) -> Vec<(&'static str, &'static str)> {
    let mut v = PROFILE_NOTES.to_vec();
    v.extend_from_slice(extra);
    v
}

// ---------------------------------------------------------------- targets-2d

/// Flags of `targets_2d.json`.
pub const TARGETS_NOTES: &[(&str, &str)] = &[
    ("generic", "Random car-sized boxes in view."),
    ("partly_behind", "Some corner of a 3D box is behind the camera (or the near plane); its centre is in front."),
    ("partly_outside", "The projection of a box is partly outside the image: clipping moves a side."),
    ("fully_outside", "A box projects entirely outside the image: its clipped box has zero width or height (degenerate = 1)."),
    ("right_edge", "Boxes at the right edge of the 1242-wide frame: one crosses it (clipped at W0 - 1 = 1241), one lies between columns 1241 and 1247, outside the frame though inside the padded 1248-wide batch (degenerate)."),
];

fn targets_case(
    name: &'static str,
    comment: &str,
    base_flags: &[&'static str],
    profile: Profile,
    boxes: Vec<Box3d>,
) -> CaseSpec {
    let p = TargetParams::for_profile(profile);
    let proj = example_projection();
    let mut flags = vec![profile_flag(profile)];
    flags.extend_from_slice(base_flags);
    for (j, b) in boxes.iter().enumerate() {
        let t =
            target_of_box(&p, &proj, b, &format!("gt_boxes[{j}]")).expect("case boxes are valid");
        for (hit, flag) in [
            (t.partly_behind, "partly_behind"),
            (t.clipped && !t.degenerate, "partly_outside"),
            (t.degenerate, "fully_outside"),
        ] {
            if hit && !flags.contains(&flag) {
                flags.push(flag);
            }
        }
    }
    let mut inputs = TensorMap::new();
    inputs.insert("gt_boxes".into(), to_dyn(boxes_to_rows(&boxes)));
    inputs.insert(
        "projection".into(),
        projection_tensor(&example_projection()),
    );
    CaseSpec {
        name,
        comment: comment.to_string(),
        flags,
        group: profile.name(),
        profile,
        params: serde_json::to_value(p).expect("params"),
        inputs,
    }
}

fn edge_boxes() -> Vec<Box3d> {
    vec![
        // Centre 1.5 m ahead, 4 m long: the rear 0.5 m is behind the camera.
        Box3d::from_array([1.5, 0.3, -0.9, 4.0, 1.6, 1.5, 0.1]),
        // 12 m ahead, 5 m to the left: the left side leaves the image at u < 0.
        Box3d::from_array([12.0, 5.0, -0.9, 3.9, 1.6, 1.5, 0.0]),
        // 10 m ahead, 30 m to the left: entirely left of the image.
        Box3d::from_array([10.0, 30.0, -0.9, 3.9, 1.6, 1.5, 0.0]),
        // 20 m ahead, on the optical axis: fully visible.
        Box3d::from_array([20.0, 0.0, -0.9, 3.9, 1.6, 1.5, 0.5]),
    ]
}

/// Random cars, paper profile.
pub fn targets_generic_paper() -> CaseSpec {
    let mut rng = case_rng("targets_generic_paper");
    let boxes = (0..3).map(|_| random_car(&mut rng)).collect();
    targets_case(
        "targets_generic_paper",
        "Three random cars in view",
        &["generic"],
        Profile::Paper,
        boxes,
    )
}

/// Random cars, upstream profile.
pub fn targets_generic_upstream() -> CaseSpec {
    let mut rng = case_rng("targets_generic_upstream");
    let boxes = (0..3).map(|_| random_car(&mut rng)).collect();
    targets_case(
        "targets_generic_upstream",
        "Three random cars in view",
        &["generic"],
        Profile::Upstream,
        boxes,
    )
}

/// Partly behind, partly outside, fully outside, in view (paper profile).
pub fn targets_edges_paper() -> CaseSpec {
    targets_case("targets_edges_paper", "A box partly behind the camera, one partly outside the image, one fully outside, one in view", &[], Profile::Paper, edge_boxes())
}

/// Partly behind, partly outside, fully outside, in view (upstream profile).
pub fn targets_edges_upstream() -> CaseSpec {
    targets_case("targets_edges_upstream", "A box partly behind the camera, one partly outside the image, one fully outside, one in view", &[], Profile::Upstream, edge_boxes())
}

fn right_edge_boxes() -> Vec<Box3d> {
    vec![
        // 12 m ahead, 10 m to the right: projects to u in [1088, 1389], clipped at 1241.
        Box3d::from_array([12.0, -10.0, -0.9, 3.9, 1.6, 1.5, 0.0]),
        // 20 m ahead, 20.05 m to the right: u >= 1244.2, right of the frame's last column
        // 1241 but left of the padded batch's 1247.
        Box3d::from_array([20.0, -20.05, -0.9, 3.9, 1.6, 1.5, 0.0]),
    ]
}

/// A right-truncated box and one between the frame and the padding (paper profile).
pub fn targets_right_edge_paper() -> CaseSpec {
    targets_case("targets_right_edge_paper", "A box crossing the right edge of the 1242-wide frame (clipped at 1241), one between columns 1241 and 1247 (degenerate)", &["right_edge"], Profile::Paper, right_edge_boxes())
}

/// A right-truncated box and one between the frame and the padding (upstream profile).
pub fn targets_right_edge_upstream() -> CaseSpec {
    targets_case("targets_right_edge_upstream", "A box crossing the right edge of the 1242-wide frame (clipped at 1241), one between columns 1241 and 1247 (degenerate)", &["right_edge"], Profile::Upstream, right_edge_boxes())
}

/// `fixtures/targets_2d.json`.
pub fn targets_fixture() -> Result<FixtureFile> {
    build_fixture(
        &Targets2dOp,
        &notes(TARGETS_NOTES),
        TOLERANCE,
        GRADIENT_TOLERANCE,
        vec![
            targets_generic_paper(),
            targets_generic_upstream(),
            targets_edges_paper(),
            targets_edges_upstream(),
            targets_right_edge_paper(),
            targets_right_edge_upstream(),
        ],
    )
}

// ---------------------------------------------------------------- anchors-2d

/// Flags of `anchors_2d.json`.
pub const ANCHORS_NOTES: &[(&str, &str)] = &[(
    "ceil_sizes",
    "The image width is not a multiple of every stride: the map size is the ceiling (100 / 8 -> 13, 100 / 32 -> 4).",
)];

fn anchors_case(name: &'static str, profile: Profile) -> CaseSpec {
    let mut p = AnchorParams::for_profile(profile);
    p.image_size = [64, 100];
    p.strides = vec![8, 16, 32];
    CaseSpec {
        name,
        comment: "A 64 x 100 image with strides 8, 16, 32 (maps 8 x 13, 4 x 7, 2 x 4)".to_string(),
        flags: vec![profile_flag(profile), "ceil_sizes"],
        group: profile.name(),
        profile,
        params: serde_json::to_value(p).expect("params"),
        inputs: TensorMap::new(),
    }
}

/// Small image, paper profile (sides 8 × stride, centres on cell centres).
pub fn anchors_small_paper() -> CaseSpec {
    anchors_case("anchors_small_paper", Profile::Paper)
}

/// Small image, upstream profile (sides 16 × stride, centres at `i · stride`).
pub fn anchors_small_upstream() -> CaseSpec {
    anchors_case("anchors_small_upstream", Profile::Upstream)
}

/// `fixtures/anchors_2d.json`.
pub fn anchors_fixture() -> Result<FixtureFile> {
    build_fixture(
        &Anchors2dOp,
        &notes(ANCHORS_NOTES),
        TOLERANCE,
        GRADIENT_TOLERANCE,
        vec![anchors_small_paper(), anchors_small_upstream()],
    )
}

// ---------------------------------------------------------------- assign-2d

/// Flags of `assign_2d.json`.
pub const ASSIGN_NOTES: &[(&str, &str)] = &[
    ("generic", "Random ground truth in a 48 x 96 image; toy anchors (strides 8, 16, 32; 96 anchors)."),
    ("level_smaller_than_k", "A level has fewer anchors than k = 9: all of them are candidates (min(k, A_l))."),
    ("level_without_positives", "Some level has no positive anchor at all."),
    ("distance_tie_at_k", "Two anchors of one level are at exactly the same distance from a projected centre across the k-th place: the lower anchor index is the candidate."),
    ("all_ious_equal", "Every candidate of a ground truth has the same IoU: mean = that IoU, std = 0, and all qualify (f64 summation would make the mean differ in the last bit)."),
    ("iou_at_threshold", "A candidate's IoU equals its ground truth's threshold exactly (IoU >= threshold: it qualifies)."),
    ("multi_claim", "An anchor is positive for two ground truths: it goes to the larger IoU."),
    ("multi_claim_tie", "An anchor is positive for two ground truths with equal IoU: it goes to the lower ground-truth index."),
    ("inside_margin_boundary", "A qualifying candidate's centre lies exactly 0.01 px inside the box: the strict test excludes it."),
    ("no_positives", "Some ground truth gets no positive anchor (degenerate box, or every candidate filtered out)."),
    ("degenerate_gt", "A ground-truth box with zero width (a box outside the image after clipping)."),
    ("no_gt", "No ground truth: every anchor is background."),
    ("std_undefined", "A ground truth has a single candidate: the unbiased std is NaN, the threshold is NaN and nothing qualifies (upstream's outcome)."),
];

struct AssignCaseData {
    anchors: Vec<Box2d>,
    num_level: Vec<usize>,
    gt: Vec<Box2d>,
    centres: Vec<[f64; 2]>,
    labels: Vec<usize>,
}

fn toy_anchors() -> (Vec<Box2d>, Vec<usize>) {
    let a = generate(&toy_anchor_params()).expect("toy anchors");
    (a.boxes, a.num_level)
}

/// Flags that the assignment itself shows.
fn assignment_flags(p: &AssignParams, d: &AssignCaseData, r: &Assignment) -> Vec<&'static str> {
    let mut flags = Vec::new();
    let push = |f: &'static str, flags: &mut Vec<&'static str>| {
        if !flags.contains(&f) {
            flags.push(f);
        }
    };
    if d.num_level.iter().any(|&n| n < p.topk) {
        push("level_smaller_than_k", &mut flags);
    }
    if d.gt.is_empty() {
        push("no_gt", &mut flags);
    }
    // Levels without positives.
    let mut start = 0;
    for &n in &d.num_level {
        if !d.gt.is_empty() && (start..start + n).all(|a| r.assigned_gt[a].is_none()) {
            push("level_without_positives", &mut flags);
        }
        start += n;
    }
    let centres: Vec<[f64; 2]> = d.anchors.iter().map(centre).collect();
    for (j, g) in d.gt.iter().enumerate() {
        if !(g[2] > g[0] && g[3] > g[1]) {
            push("degenerate_gt", &mut flags);
        }
        if r.positives_before_resolution[j].is_empty() {
            push("no_positives", &mut flags);
        }
        if r.thresholds[j].is_nan() {
            push("std_undefined", &mut flags);
        }
        let cand = &r.candidates[j];
        let ious: Vec<f64> = cand
            .iter()
            .map(|&a| iou_2d(&d.anchors[a], g, p.union_floor))
            .collect();
        if ious.len() > 1 && ious.iter().all(|x| x.to_bits() == ious[0].to_bits()) {
            push("all_ious_equal", &mut flags);
        }
        for (&a, &iou) in cand.iter().zip(&ious) {
            if iou == r.thresholds[j] {
                push("iou_at_threshold", &mut flags);
            }
            if iou >= r.thresholds[j] && inside_depth(&centres[a], g) == p.inside_margin {
                push("inside_margin_boundary", &mut flags);
            }
        }
        // Distance ties across the k-th place of a level.
        let mut start = 0;
        for &n in &d.num_level {
            if n > p.topk {
                let mut ds: Vec<f64> = (start..start + n)
                    .map(|a| {
                        let (dx, dy) = (
                            centres[a][0] - d.centres[j][0],
                            centres[a][1] - d.centres[j][1],
                        );
                        libm::sqrt(dx * dx + dy * dy)
                    })
                    .collect();
                ds.sort_by(f64::total_cmp);
                if ds[p.topk - 1] == ds[p.topk] {
                    push("distance_tie_at_k", &mut flags);
                }
            }
            start += n;
        }
    }
    // Anchors claimed by several ground truths.
    for a in 0..d.anchors.len() {
        let claims: Vec<usize> = (0..d.gt.len())
            .filter(|&j| r.positives_before_resolution[j].contains(&a))
            .collect();
        if claims.len() > 1 {
            push("multi_claim", &mut flags);
            let ious: Vec<f64> = claims
                .iter()
                .map(|&j| iou_2d(&d.anchors[a], &d.gt[j], p.union_floor))
                .collect();
            let best = ious.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            if ious.iter().filter(|&&x| x == best).count() > 1 {
                push("multi_claim_tie", &mut flags);
            }
        }
    }
    flags
}

fn assign_case(
    name: &'static str,
    comment: &str,
    base_flags: &[&'static str],
    profile: Profile,
    d: AssignCaseData,
) -> CaseSpec {
    let p = AssignParams::for_profile(profile);
    let r = assign(&p, &d.anchors, &d.num_level, &d.gt, &d.centres, &d.labels)
        .expect("case inputs are valid");
    let mut flags = vec![profile_flag(profile)];
    flags.extend_from_slice(base_flags);
    for f in assignment_flags(&p, &d, &r) {
        if !flags.contains(&f) {
            flags.push(f);
        }
    }
    let m = d.gt.len();
    let mut inputs = TensorMap::new();
    inputs.insert("anchors".into(), to_dyn(boxes_2d_to_array(&d.anchors)));
    inputs.insert(
        "num_level_anchors".into(),
        vector(d.num_level.iter().map(|&n| n as f64).collect()),
    );
    inputs.insert("gt_boxes_2d".into(), to_dyn(boxes_2d_to_array(&d.gt)));
    inputs.insert(
        "gt_centers_2d".into(),
        to_dyn(Array2::from_shape_fn((m, 2), |(i, j)| d.centres[i][j])),
    );
    inputs.insert(
        "gt_labels".into(),
        vector(d.labels.iter().map(|&l| l as f64).collect()),
    );
    CaseSpec {
        name,
        comment: comment.to_string(),
        flags,
        group: profile.name(),
        profile,
        params: serde_json::to_value(p).expect("params"),
        inputs,
    }
}

fn generic_assign_data(name: &str) -> AssignCaseData {
    let mut rng = case_rng(name);
    let (anchors, num_level) = toy_anchors();
    let (gt, centres, labels) = random_gt_2d(&mut rng, 3, 48.0, 96.0, 3);
    AssignCaseData {
        anchors,
        num_level,
        gt,
        centres,
        labels,
    }
}

/// Random ground truth, paper profile.
pub fn assign_generic_paper() -> CaseSpec {
    assign_case(
        "assign_generic_paper",
        "Three random boxes, toy anchors",
        &["generic"],
        Profile::Paper,
        generic_assign_data("assign_generic_paper"),
    )
}

/// Random ground truth, upstream profile.
pub fn assign_generic_upstream() -> CaseSpec {
    assign_case(
        "assign_generic_upstream",
        "Three random boxes, toy anchors",
        &["generic"],
        Profile::Upstream,
        generic_assign_data("assign_generic_upstream"),
    )
}

/// A projected centre at (12, 12): the stride-8 level has 4 anchors at distance √32 and 8
/// at √160, so the 9th candidate is chosen among 8 equidistant anchors.
pub fn assign_distance_tie() -> CaseSpec {
    let (anchors, num_level) = toy_anchors();
    assign_case(
        "assign_distance_tie",
        "Projected centre (12, 12) off the box centre: exact distance ties across the 9th place",
        &[],
        Profile::Upstream,
        AssignCaseData {
            anchors,
            num_level,
            gt: vec![[0.0, 0.0, 40.0, 36.0]],
            centres: vec![[12.0, 12.0]],
            labels: vec![1],
        },
    )
}

/// Nine disjoint 8-px anchors in one level inside a 48 × 52 box: every IoU is 64/2496.
pub fn assign_all_ious_equal() -> CaseSpec {
    let anchors: Vec<Box2d> = (0..9)
        .map(|i| {
            let (cx, cy) = (8.0 + 16.0 * (i % 3) as f64, 8.0 + 16.0 * (i / 3) as f64);
            [cx - 4.0, cy - 4.0, cx + 4.0, cy + 4.0]
        })
        .collect();
    assign_case(
        "assign_all_ious_equal",
        "One level of 9 anchors inside a 48 x 52 box: 9 equal IoUs 64/2496, all positive (IoU = mean + std exactly: `>` for `>=` fails here). In f64 a plain left-to-right mean is 1 ulp low, but the std of the nine (3.7e-18) rounds mean + std back to exactly the IoU, so a plain evaluation keeps all nine too; in float32 the plain mean is exact",
        &[],
        Profile::Upstream,
        AssignCaseData {
            anchors,
            num_level: vec![9],
            gt: vec![[0.0, 0.0, 48.0, 52.0]],
            centres: vec![[24.0, 24.0]],
            labels: vec![2],
        },
    )
}

/// Overlapping boxes: an anchor claimed twice, and two identical boxes (a tie).
pub fn assign_multi_claim() -> CaseSpec {
    let (anchors, num_level) = toy_anchors();
    assign_case(
        "assign_multi_claim",
        "Box 0 and box 2 are identical (every shared anchor goes to 0); box 1 overlaps box 0 (the larger IoU wins)",
        &[],
        Profile::Upstream,
        AssignCaseData {
            anchors,
            num_level,
            gt: vec![[20.0, 4.0, 60.0, 44.0], [28.0, 8.0, 76.0, 52.0], [20.0, 4.0, 60.0, 44.0]],
            centres: vec![[40.0, 24.0], [52.0, 30.0], [40.0, 24.0]],
            labels: vec![0, 1, 2],
        },
    )
}

/// A box whose left side is 0.01 px left of the anchor column at x = 0.
pub fn assign_inside_margin() -> CaseSpec {
    let (anchors, num_level) = toy_anchors();
    assign_case(
        "assign_inside_margin",
        "Box [-0.01, 0, 16, 32] with centre (4, 16): the anchors at x = 0 qualify by IoU but are exactly 0.01 px inside, so excluded",
        &[],
        Profile::Upstream,
        AssignCaseData { anchors, num_level, gt: vec![[-0.01, 0.0, 16.0, 32.0]], centres: vec![[4.0, 16.0]], labels: vec![0] },
    )
}

/// A degenerate box at the image's left edge (zero width) next to a normal one.
pub fn assign_degenerate_gt() -> CaseSpec {
    let (anchors, num_level) = toy_anchors();
    assign_case(
        "assign_degenerate_gt",
        "Box 0 is [0, 10, 0, 44] (fully outside, clipped to zero width): no positive; box 1 is normal",
        &[],
        Profile::Upstream,
        AssignCaseData {
            anchors,
            num_level,
            gt: vec![[0.0, 10.0, 0.0, 44.0], [56.0, 8.0, 90.0, 44.0]],
            centres: vec![[-30.0, 30.0], [73.0, 26.0]],
            labels: vec![0, 1],
        },
    )
}

/// No ground truth at all.
pub fn assign_no_gt() -> CaseSpec {
    let (anchors, num_level) = toy_anchors();
    assign_case(
        "assign_no_gt",
        "No ground truth: all background",
        &[],
        Profile::Upstream,
        AssignCaseData {
            anchors,
            num_level,
            gt: vec![],
            centres: vec![],
            labels: vec![],
        },
    )
}

/// One level with one anchor: a single candidate, so the unbiased std is undefined.
pub fn assign_single_candidate() -> CaseSpec {
    assign_case(
        "assign_single_candidate",
        "A single anchor: one candidate, std NaN, no positive",
        &[],
        Profile::Upstream,
        AssignCaseData {
            anchors: vec![[0.0, 0.0, 32.0, 32.0]],
            num_level: vec![1],
            gt: vec![[4.0, 4.0, 28.0, 28.0]],
            centres: vec![[16.0, 16.0]],
            labels: vec![0],
        },
    )
}

/// `fixtures/assign_2d.json`.
pub fn assign_fixture() -> Result<FixtureFile> {
    build_fixture(
        &Assign2dOp,
        &notes(ASSIGN_NOTES),
        TOLERANCE,
        GRADIENT_TOLERANCE,
        vec![
            assign_generic_paper(),
            assign_generic_upstream(),
            assign_distance_tie(),
            assign_all_ious_equal(),
            assign_multi_claim(),
            assign_inside_margin(),
            assign_degenerate_gt(),
            assign_no_gt(),
            assign_single_candidate(),
        ],
    )
}

// ---------------------------------------------------------------- loss-2d

/// Flags of `loss_2d.json`.
pub const LOSS_NOTES: &[(&str, &str)] = &[
    ("generic", "Toy anchors assigned by assign-2d to random boxes; random logits and deltas."),
    ("no_positives", "No positive anchor: N = 1, S = 1, the box and centerness terms are 0."),
    ("edge_tie", "A predicted edge equals a target edge exactly (a kink of min/max): the gradient is the target-side rule of spec/head2d.md."),
    ("perfect_prediction", "The decoded prediction equals the target: GIoU = 1 and its gradient is 0."),
    ("disjoint_prediction", "The prediction does not overlap its target: only the enclosure term has a gradient."),
    ("touching_prediction", "The prediction touches its target (overlap width exactly 0): max(., 0) passes the gradient at 0."),
    ("wh_clamp", "A predicted dw or dh is beyond the upstream clamp |ln 0.016|: clamped, gradient 0 (upstream profile only)."),
    ("target_widened", "A target narrower than 0.016 x the anchor side: upstream's encode/decode round trip widens it."),
    ("logit_zero", "Class or centerness logits exactly 0: both losses are smooth there (the analytic derivative)."),
    ("f32_saturation", "Logits beyond float32 saturation of mmcv's kernel (|x| > 16.6 for 1 - p, > 87.3 for p): the exact value keeps growing."),
];

struct LossCaseData {
    anchors: Vec<Box2d>,
    gt: Vec<Box2d>,
    labels: Vec<usize>,
    assigned: Vec<Option<usize>>,
    cls_logits: Vec<f64>,
    box_deltas: Vec<f64>,
    centerness_logits: Vec<f64>,
}

fn loss_case(
    name: &'static str,
    comment: &str,
    base_flags: &[&'static str],
    profile: Profile,
    d: LossCaseData,
) -> CaseSpec {
    let p = Loss2dParams::for_profile(profile);
    let k = p.num_classes;
    let a = d.anchors.len();
    let mut flags = vec![profile_flag(profile)];
    flags.extend_from_slice(base_flags);
    let mut push = |f: &'static str| {
        if !flags.contains(&f) {
            flags.push(f);
        }
    };
    if d.assigned.iter().all(|g| g.is_none()) {
        push("no_positives");
    }
    if d.cls_logits.contains(&0.0) || d.centerness_logits.contains(&0.0) {
        push("logit_zero");
    }
    if d.cls_logits
        .iter()
        .chain(&d.centerness_logits)
        .any(|x| x.abs() > 16.6)
    {
        push("f32_saturation");
    }
    if let Some(b) = p.clamp_bound() {
        for i in 0..a {
            if let Some(j) = d.assigned[i] {
                let c = d.labels[i];
                for (r, s) in [(2usize, p.target_stds[2]), (3, p.target_stds[3])] {
                    if (d.box_deltas[(i * 4 + r) * k + c] * s).abs() > b {
                        push("wh_clamp");
                    }
                }
                if target_box(&p, &d.anchors[i], &d.gt[j]) != d.gt[j] {
                    push("target_widened");
                }
            }
        }
    }
    let rng_seed_name = name;
    let mut rng = case_rng(rng_seed_name);
    rng.next_u64();
    let mut inputs = TensorMap::new();
    inputs.insert(
        "cls_logits".into(),
        to_dyn(Array2::from_shape_vec((a, k), d.cls_logits).expect("shape")),
    );
    inputs.insert(
        "box_deltas".into(),
        to_dyn(Array3::from_shape_vec((a, 4, k), d.box_deltas).expect("shape")),
    );
    inputs.insert("centerness_logits".into(), vector(d.centerness_logits));
    inputs.insert("anchors".into(), to_dyn(boxes_2d_to_array(&d.anchors)));
    inputs.insert("gt_boxes_2d".into(), to_dyn(boxes_2d_to_array(&d.gt)));
    inputs.insert(
        "labels".into(),
        vector(d.labels.iter().map(|&l| l as f64).collect()),
    );
    inputs.insert(
        "assigned_gt".into(),
        vector(
            d.assigned
                .iter()
                .map(|g| g.map_or(-1.0, |j| j as f64))
                .collect(),
        ),
    );
    for c in [
        "d_loss_cls",
        "d_loss_bbox",
        "d_loss_centerness",
        "d_loss_2d",
    ] {
        inputs.insert(c.into(), scalar(rng.dyadic_vec(1, 0.5, 1.5, 8)[0]));
    }
    CaseSpec {
        name,
        comment: comment.to_string(),
        flags,
        group: profile.name(),
        profile,
        params: serde_json::to_value(p).expect("params"),
        inputs,
    }
}

fn generic_loss_data(name: &str) -> LossCaseData {
    let mut rng = case_rng(name);
    let ap = AssignParams::for_profile(Profile::Upstream);
    // A smaller map than the assignment cases (a 32 × 32 image, strides 8 and 16: 20
    // anchors, sides 16 and 32) keeps the fixture small.
    let mut small = toy_anchor_params();
    small.image_size = [32, 32];
    small.anchor_scale = 2.0;
    small.strides = vec![8, 16];
    let g = generate(&small).expect("anchors");
    let (anchors, num_level) = (g.boxes, g.num_level);
    let (gt, centres, gt_labels) = random_gt_2d(&mut rng, 5, 32.0, 32.0, 3);
    let r = assign(&ap, &anchors, &num_level, &gt, &centres, &gt_labels).expect("valid");
    let a = anchors.len();
    LossCaseData {
        cls_logits: rng.uniform_vec(a * 3, -4.0, 2.0),
        box_deltas: rng.uniform_vec(a * 12, -1.0, 1.0),
        centerness_logits: rng.uniform_vec(a, -2.0, 2.0),
        anchors,
        gt,
        labels: r.labels,
        assigned: r.assigned_gt,
    }
}

/// Random logits and deltas on a toy assignment, paper profile.
pub fn loss_generic_paper() -> CaseSpec {
    loss_case(
        "loss_generic_paper",
        "20 toy anchors assigned to five random boxes",
        &["generic"],
        Profile::Paper,
        generic_loss_data("loss_generic_paper"),
    )
}

/// Random logits and deltas on a toy assignment, upstream profile.
pub fn loss_generic_upstream() -> CaseSpec {
    loss_case(
        "loss_generic_upstream",
        "20 toy anchors assigned to five random boxes",
        &["generic"],
        Profile::Upstream,
        generic_loss_data("loss_generic_upstream"),
    )
}

fn no_positive_data(name: &str) -> LossCaseData {
    let mut rng = case_rng(name);
    let anchors: Vec<Box2d> = vec![
        [0.0, 0.0, 32.0, 32.0],
        [16.0, 0.0, 48.0, 32.0],
        [0.0, 16.0, 32.0, 48.0],
    ];
    LossCaseData {
        cls_logits: rng.uniform_vec(9, -3.0, 3.0),
        box_deltas: rng.uniform_vec(36, -1.0, 1.0),
        centerness_logits: rng.uniform_vec(3, -2.0, 2.0),
        anchors,
        gt: vec![[4.0, 4.0, 20.0, 20.0]],
        labels: vec![3, 3, 3],
        assigned: vec![None, None, None],
    }
}

/// Every anchor background, paper profile.
pub fn loss_no_positives_paper() -> CaseSpec {
    loss_case(
        "loss_no_positives_paper",
        "Three background anchors",
        &[],
        Profile::Paper,
        no_positive_data("loss_no_positives_paper"),
    )
}

/// Every anchor background, upstream profile.
pub fn loss_no_positives_upstream() -> CaseSpec {
    loss_case(
        "loss_no_positives_upstream",
        "Three background anchors",
        &[],
        Profile::Upstream,
        no_positive_data("loss_no_positives_upstream"),
    )
}

/// Four positives at the GIoU's kinks (deltas chosen so the decoded boxes are exact).
fn kink_data(name: &str) -> LossCaseData {
    let mut rng = case_rng(name);
    let anchors: Vec<Box2d> = vec![
        [0.0, 0.0, 64.0, 64.0],
        [64.0, 0.0, 128.0, 64.0],
        [0.0, 64.0, 64.0, 128.0],
        [64.0, 64.0, 128.0, 128.0],
    ];
    let gt: Vec<Box2d> = vec![
        [0.0, 10.0, 50.0, 64.0],
        [64.0, 0.0, 128.0, 64.0],
        [16.0, 72.0, 48.0, 120.0],
        [70.0, 70.0, 100.0, 120.0],
    ];
    let labels = vec![0, 1, 2, 0];
    let k = 3;
    let mut box_deltas = rng.uniform_vec(4 * 4 * k, -1.0, 1.0);
    // Anchors 0 and 1: zero deltas, so the prediction is the anchor (shared edges; equal).
    // Anchor 2: dx = 2.0 (δ0 = 20) moves it 128 px right, off its target.
    // Anchor 3: δ0 = 5.625 gives x1 = 100 = the target's x2 (touching).
    let set = |v: &mut Vec<f64>, a: usize, r: usize, x: f64| v[(a * 4 + r) * k + labels[a]] = x;
    for a in 0..4 {
        for r in 0..4 {
            set(&mut box_deltas, a, r, 0.0);
        }
    }
    set(&mut box_deltas, 2, 0, 20.0);
    set(&mut box_deltas, 3, 0, 5.625);
    LossCaseData {
        cls_logits: rng.uniform_vec(4 * k, -3.0, 3.0),
        box_deltas,
        centerness_logits: rng.uniform_vec(4, -2.0, 2.0),
        anchors,
        gt,
        labels,
        assigned: vec![Some(0), Some(1), Some(2), Some(3)],
    }
}

/// GIoU kinks, paper profile.
pub fn loss_giou_kinks_paper() -> CaseSpec {
    loss_case(
        "loss_giou_kinks_paper",
        "Shared edges, a perfect prediction, a disjoint one and a touching one",
        &[
            "edge_tie",
            "perfect_prediction",
            "disjoint_prediction",
            "touching_prediction",
        ],
        Profile::Paper,
        kink_data("loss_giou_kinks_paper"),
    )
}

/// GIoU kinks, upstream profile.
pub fn loss_giou_kinks_upstream() -> CaseSpec {
    loss_case(
        "loss_giou_kinks_upstream",
        "Shared edges, a perfect prediction, a disjoint one and a touching one",
        &[
            "edge_tie",
            "perfect_prediction",
            "disjoint_prediction",
            "touching_prediction",
        ],
        Profile::Upstream,
        kink_data("loss_giou_kinks_upstream"),
    )
}

/// The dw/dh clamp and a narrow target; saturating and zero logits.
fn clamp_data(name: &str) -> LossCaseData {
    let mut rng = case_rng(name);
    let k = 3;
    let anchors: Vec<Box2d> = vec![
        [0.0, 0.0, 64.0, 64.0],
        [64.0, 0.0, 128.0, 64.0],
        [0.0, 64.0, 64.0, 128.0],
    ];
    let gt: Vec<Box2d> = vec![[31.75, 10.0, 32.25, 50.0], [70.0, 2.0, 126.0, 62.0]];
    let labels = vec![1, 2, 3];
    let mut box_deltas = rng.uniform_vec(3 * 4 * k, -1.0, 1.0);
    box_deltas[(4 + 2) * k + 2] = 25.0; // anchor 1, dw: 0.2 · 25 = 5 > 4.135
    box_deltas[(4 + 3) * k + 2] = -25.0; // anchor 1, dh
    LossCaseData {
        cls_logits: vec![0.0, 30.0, -30.0, 100.0, -100.0, 0.0, 20.0, -20.0, 0.0],
        box_deltas,
        centerness_logits: vec![0.0, 40.0, -40.0],
        anchors,
        gt,
        labels,
        assigned: vec![Some(0), Some(1), None],
    }
}

/// The clamp, a widened target and extreme logits, paper profile (no clamp).
pub fn loss_clamp_and_extremes_paper() -> CaseSpec {
    loss_case(
        "loss_clamp_and_extremes_paper",
        "A 0.5-px target on a 64-px anchor, dw = 5 and dh = -5, logits 0, +-20, +-30, +-100",
        &[],
        Profile::Paper,
        clamp_data("loss_clamp_and_extremes_paper"),
    )
}

/// The clamp, a widened target and extreme logits, upstream profile.
pub fn loss_clamp_and_extremes_upstream() -> CaseSpec {
    loss_case(
        "loss_clamp_and_extremes_upstream",
        "A 0.5-px target on a 64-px anchor, dw = 5 and dh = -5, logits 0, +-20, +-30, +-100",
        &[],
        Profile::Upstream,
        clamp_data("loss_clamp_and_extremes_upstream"),
    )
}

/// `fixtures/loss_2d.json`.
pub fn loss_fixture() -> Result<FixtureFile> {
    build_fixture(
        &Loss2dOp,
        &notes(LOSS_NOTES),
        TOLERANCE,
        GRADIENT_TOLERANCE,
        vec![
            loss_generic_paper(),
            loss_generic_upstream(),
            loss_no_positives_paper(),
            loss_no_positives_upstream(),
            loss_giou_kinks_paper(),
            loss_giou_kinks_upstream(),
            loss_clamp_and_extremes_paper(),
            loss_clamp_and_extremes_upstream(),
        ],
    )
}
