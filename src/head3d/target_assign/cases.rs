//! Golden cases for the target assignment (`fixtures/target_assign.json`).
//!
//! The scenes use anchors with dyadic sizes on a grid of stride 2 m (x ∈ {0, 2, 4, 6},
//! y ∈ {−1, 1}) in both profiles, so that the IoUs of axis-aligned pairs are exact
//! ratios and ties and threshold equalities are exact. The edge-case flags are computed
//! from the inputs by exact predicates ([`computed_flags`]), never set by hand.

use ndarray::{Array2, Array3, Array5};

use crate::anchors::{
    anchors_from_tensor, generate, AnchorClass, AnchorParams, AnchorPositions, UPSTREAM_ROTATION_90,
};
use crate::boxes::Box3d;
use crate::cases::{build_fixture, case_rng, CaseSpec};
use crate::fixtures::FixtureFile;
use crate::profile::Profile;
use crate::target_assign::op::{random_gt, TargetAssignOp, TOLERANCE};
use crate::target_assign::{assign, gt_from_tensors, match_iou, Matching, TargetAssignParams};
use crate::tensor::{to_dyn, TensorMap};
use crate::Result;

/// Every flag used in `target_assign.json`, defined once.
pub const NOTES: &[(&str, &str)] = &[
    ("paper_profile", "Paper profile: rotated BEV IoU, camera-frame coder."),
    ("upstream_profile", "Upstream profile: nearest axis-aligned BEV IoU (union floor 1e-6), LiDAR-frame coder."),
    ("padding_rows", "Some ground-truth rows are padding (class 0, all-zero box) and are skipped."),
    ("empty_gt", "A sample without any ground-truth box: every anchor is negative."),
    ("gt_outside_grid", "A ground-truth box overlaps no anchor (best IoU 0): it forces nothing and creates no positive."),
    ("tie_argmax", "A positive anchor has the same best IoU with two boxes: the first box in row order wins."),
    ("tie_forced", "A box's best IoU is attained by several anchors exactly: all of them are forced."),
    ("threshold_equality", "Some anchor's best IoU equals its class's matched threshold (positive) or unmatched threshold (not negative) exactly."),
    ("forced_takes_own_argmax", "A forced anchor's own best box is another box than the one that forced it; label and target come from its own best box."),
    ("matching_differs", "The other profile's matching (rotated vs nearest axis-aligned BEV IoU) gives other labels on these inputs."),
    ("random_scene", "Random boxes of the three classes over the grid."),
];

/// The test anchors: dyadic sizes (Car 4 × 2 × 1.5, Pedestrian 1 × 0.5 × 1.75, Cyclist
/// 2 × 0.5 × 1.75), 2 × 4 cells at x ∈ {0, 2, 4, 6}, y ∈ {−1, 1}, the profile's
/// positions rule and rotations.
pub fn test_anchors(profile: Profile) -> Array5<f64> {
    let mut p = AnchorParams::for_profile(profile);
    p.grid = [2, 4];
    p.range = match p.positions {
        AnchorPositions::CellCentres => [-1.0, -2.0, -3.0, 7.0, 2.0, 1.0],
        AnchorPositions::CornerAligned => [0.0, -1.0, -3.0, 6.0, 1.0, 1.0],
    };
    p.classes = vec![
        AnchorClass {
            name: "Car".into(),
            size: [4.0, 2.0, 1.5],
            bottom_z: -1.75,
        },
        AnchorClass {
            name: "Pedestrian".into(),
            size: [1.0, 0.5, 1.75],
            bottom_z: -0.625,
        },
        AnchorClass {
            name: "Cyclist".into(),
            size: [2.0, 0.5, 1.75],
            bottom_z: -0.625,
        },
    ];
    if profile == Profile::Upstream {
        p.rotations = vec![0.0, UPSTREAM_ROTATION_90];
    }
    generate(&p).expect("valid anchors")
}

const PAD: [f64; 8] = [0.0; 8];

/// `(B, M, 7)` boxes and `(B, M)` classes from rows `[x, y, z, dx, dy, dz, heading, class]`.
fn gt_tensors(samples: &[Vec<[f64; 8]>]) -> (Array3<f64>, Array2<f64>) {
    let m = samples.iter().map(|s| s.len()).max().unwrap_or(0);
    let mut boxes = Array3::zeros((samples.len(), m, 7));
    let mut classes = Array2::zeros((samples.len(), m));
    for (b, s) in samples.iter().enumerate() {
        for (j, row) in s.iter().enumerate() {
            for k in 0..7 {
                boxes[[b, j, k]] = row[k];
            }
            classes[[b, j]] = row[7];
        }
    }
    (boxes, classes)
}

/// The edge-case flags these inputs hit, by exact predicates on the IoUs of every
/// anchor–box pair of the same class (the assignment's own rules, evaluated without its
/// prefilter) and on the assignment under the other matching.
pub fn computed_flags(
    params: &TargetAssignParams,
    anchors: &Array5<f64>,
    boxes: &Array3<f64>,
    classes: &Array2<f64>,
) -> Vec<&'static str> {
    let (flat, n_c, n_r) = anchors_from_tensor(anchors.view()).expect("valid anchors");
    let gt = gt_from_tensors(boxes.view(), classes.view(), n_c).expect("valid boxes");
    let mut flags = Vec::new();
    let add = |f: &'static str, flags: &mut Vec<&'static str>| {
        if !flags.contains(&f) {
            flags.push(f);
        }
    };
    if classes.iter().any(|&c| c == 0.0) {
        add("padding_rows", &mut flags);
    }
    for sample in &gt {
        if sample.is_empty() {
            add("empty_gt", &mut flags);
        }
        for c in 0..n_c {
            let gts: Vec<&Box3d> = sample
                .iter()
                .filter(|g| g.class == c + 1)
                .map(|g| &g.bbox)
                .collect();
            if gts.is_empty() {
                continue;
            }
            let class_anchors: Vec<&Box3d> = flat
                .iter()
                .enumerate()
                .filter(|(a, _)| (a / n_r) % n_c == c)
                .map(|(_, b)| b)
                .collect();
            let iou: Vec<Vec<f64>> = class_anchors
                .iter()
                .map(|a| {
                    gts.iter()
                        .map(|g| match_iou(params.matching, a, g))
                        .collect()
                })
                .collect();
            let g_max: Vec<f64> = (0..gts.len())
                .map(|j| iou.iter().map(|r| r[j]).fold(0.0, f64::max))
                .collect();
            for (j, &g) in g_max.iter().enumerate() {
                if g == 0.0 {
                    add("gt_outside_grid", &mut flags);
                } else if iou.iter().filter(|r| r[j] == g).count() >= 2 {
                    add("tie_forced", &mut flags);
                }
            }
            for row in &iou {
                let m = row.iter().copied().fold(0.0, f64::max);
                let arg = row.iter().position(|&v| v == m).unwrap_or(0);
                let forced = row.iter().zip(&g_max).any(|(&v, &g)| g > 0.0 && v == g);
                let positive = forced || m >= params.matched[c];
                if m > 0.0 && (m == params.matched[c] || m == params.unmatched[c]) {
                    add("threshold_equality", &mut flags);
                }
                if positive && m > 0.0 && row.iter().filter(|&&v| v == m).count() >= 2 {
                    add("tie_argmax", &mut flags);
                }
                if forced && row[arg] < g_max[arg] {
                    add("forced_takes_own_argmax", &mut flags);
                }
            }
        }
    }
    let mut other = params.clone();
    other.matching = match params.matching {
        Matching::RotatedBev => Matching::NearestBev,
        Matching::NearestBev => Matching::RotatedBev,
    };
    let a = assign(params, &flat, n_c, n_r, &gt).expect("assign");
    let b = assign(&other, &flat, n_c, n_r, &gt).expect("assign");
    if a.labels != b.labels {
        add("matching_differs", &mut flags);
    }
    flags
}

fn case(
    name: &'static str,
    comment: &str,
    extra: &[&'static str],
    profile: Profile,
    boxes: Array3<f64>,
    classes: Array2<f64>,
) -> CaseSpec {
    let p = TargetAssignParams::for_profile(profile);
    let anchors = test_anchors(profile);
    let mut flags = vec![match profile {
        Profile::Paper => "paper_profile",
        Profile::Upstream => "upstream_profile",
    }];
    flags.extend_from_slice(extra);
    for f in computed_flags(&p, &anchors, &boxes, &classes) {
        if !flags.contains(&f) {
            flags.push(f);
        }
    }
    let mut inputs = TensorMap::new();
    inputs.insert("anchors".into(), to_dyn(anchors));
    inputs.insert("gt_boxes".into(), to_dyn(boxes));
    inputs.insert("gt_classes".into(), to_dyn(classes));
    CaseSpec {
        name,
        comment: comment.to_string(),
        flags,
        group: profile.name(),
        profile,
        params: serde_json::to_value(&p).expect("params"),
        inputs,
    }
}

fn two_samples() -> Vec<Vec<[f64; 8]>> {
    vec![
        vec![
            [2.6, -0.7, -1.0, 4.2, 1.9, 1.5, 0.15, 1.0],
            [4.1, 1.1, 0.25, 0.9, 0.6, 1.7, 1.5, 2.0],
            PAD,
        ],
        vec![
            [1.8, 0.9, 0.2, 1.9, 0.55, 1.7, -0.3, 3.0],
            PAD,
            [5.2, -1.2, -0.9, 3.8, 1.7, 1.5, 2.9, 1.0],
        ],
    ]
}

/// Two samples with three classes and a padding row each (one in the middle).
pub fn two_samples_paper() -> CaseSpec {
    let (b, c) = gt_tensors(&two_samples());
    case("two_samples_paper", "Two samples: a car, a pedestrian, a cyclist, a rotated car; padding rows at the end and in the middle", &[], Profile::Paper, b, c)
}

/// As [`two_samples_paper`], upstream.
pub fn two_samples_upstream() -> CaseSpec {
    let (b, c) = gt_tensors(&two_samples());
    case("two_samples_upstream", "Two samples: a car, a pedestrian, a cyclist, a rotated car; padding rows at the end and in the middle", &[], Profile::Upstream, b, c)
}

fn empty_and_outside() -> Vec<Vec<[f64; 8]>> {
    vec![
        vec![PAD, PAD],
        vec![
            [40.0, 20.0, -1.0, 3.9, 1.6, 1.5, 0.3, 1.0],
            [2.1, -1.0, 0.25, 0.8, 0.6, 1.7, 0.1, 2.0],
        ],
    ]
}

/// Sample 0 has no ground truth; sample 1 has a car 40 m away from the grid and a
/// pedestrian on it.
pub fn empty_and_outside_paper() -> CaseSpec {
    let (b, c) = gt_tensors(&empty_and_outside());
    case("empty_and_outside_paper", "Sample 0 without ground truth (all negative, max IoU 0); sample 1: a car far outside the grid (no forced match, no positive) and a pedestrian on it", &[], Profile::Paper, b, c)
}

/// As [`empty_and_outside_paper`], upstream.
pub fn empty_and_outside_upstream() -> CaseSpec {
    let (b, c) = gt_tensors(&empty_and_outside());
    case("empty_and_outside_upstream", "Sample 0 without ground truth (all negative, max IoU 0); sample 1: a car far outside the grid (no forced match, no positive) and a pedestrian on it", &[], Profile::Upstream, b, c)
}

fn ties() -> Vec<Vec<[f64; 8]>> {
    vec![vec![
        // 2 × 2 car centred between the anchors at x = 2 and x = 4: IoU 4/8 = 0.5 with both.
        [3.0, -1.0, -1.0, 2.0, 2.0, 1.5, 0.0, 1.0],
        // The same pedestrian twice, exactly on the anchor at (4, 1).
        [4.0, 1.0, 0.25, 1.0, 0.5, 1.75, 0.0, 2.0],
        [4.0, 1.0, 0.25, 1.0, 0.5, 1.75, 0.0, 2.0],
    ]]
}

/// Exact ties: two anchors forced by one car (IoU 0.5 each), one anchor matching two
/// identical pedestrians.
pub fn ties_paper() -> CaseSpec {
    let (b, c) = gt_tensors(&ties());
    case("ties_paper", "A car whose best IoU 0.5 is attained by two anchors (both forced), and a duplicated pedestrian (the first row wins)", &[], Profile::Paper, b, c)
}

/// As [`ties_paper`], upstream.
pub fn ties_upstream() -> CaseSpec {
    let (b, c) = gt_tensors(&ties());
    case("ties_upstream", "A car whose best IoU 0.5 is attained by two anchors (both forced), and a duplicated pedestrian (the first row wins)", &[], Profile::Upstream, b, c)
}

fn thresholds() -> Vec<Vec<[f64; 8]>> {
    vec![vec![
        // Anchor (0, −1): I = 2.25 · 2 = 4.5, U = 8 + 6.5 − 4.5 = 10: IoU = 0.45 = unmatched.
        [1.375, -1.0, -1.0, 3.25, 2.0, 1.5, 0.0, 1.0],
        // A 6 × 2 car over x ∈ [0.25, 6.25]: the anchor at (2, 1) has I = 3.75 · 2 = 7.5,
        // U = 8 + 12 − 7.5 = 12.5: IoU = 0.6 = matched, and is not forced (the anchor at
        // (4, 1) lies inside the car: IoU 8/12).
        [3.25, 1.0, -1.0, 6.0, 2.0, 1.5, 0.0, 1.0],
        // A pedestrian inside the anchor at (2, 1): I = 0.25, U = 0.5: IoU = 0.5 = matched.
        [2.0, 1.0, 0.25, 1.0, 0.25, 1.75, 0.0, 2.0],
    ]]
}

/// IoUs exactly at the thresholds (hand-computed above).
pub fn threshold_equality_paper() -> CaseSpec {
    let (b, c) = gt_tensors(&thresholds());
    case("threshold_equality_paper", "IoU exactly 0.45 (car unmatched: ignored, not negative), exactly 0.6 on an anchor that is not forced (car matched: positive), exactly 0.5 (pedestrian matched)", &[], Profile::Paper, b, c)
}

/// As [`threshold_equality_paper`], upstream.
pub fn threshold_equality_upstream() -> CaseSpec {
    let (b, c) = gt_tensors(&thresholds());
    case("threshold_equality_upstream", "IoU exactly 0.45 (car unmatched: ignored, not negative), exactly 0.6 on an anchor that is not forced (car matched: positive), exactly 0.5 (pedestrian matched)", &[], Profile::Upstream, b, c)
}

fn forced_other() -> Vec<Vec<[f64; 8]>> {
    vec![vec![
        // Car A: IoU 7/9 with the anchor at (4, 1), 5/11 with the anchor at (6, 1).
        [4.5, 1.0, -1.0, 4.0, 2.0, 1.5, 0.0, 1.0],
        // Car B (0.5 × 0.5) overlaps only the anchor at (6, 1): IoU 0.25/8, which forces it;
        // that anchor's own best box is A.
        [7.75, 1.0, -1.0, 0.5, 0.5, 1.5, 0.0, 1.0],
    ]]
}

/// A forced anchor takes its own best box.
pub fn forced_takes_own_argmax_upstream() -> CaseSpec {
    let (b, c) = gt_tensors(&forced_other());
    case(
        "forced_takes_own_argmax_upstream",
        "The anchor at (6, 1) is forced by car B but its best box is car A: gt_index = row 0",
        &[],
        Profile::Upstream,
        b,
        c,
    )
}

/// As [`forced_takes_own_argmax_upstream`], paper.
pub fn forced_takes_own_argmax_paper() -> CaseSpec {
    let (b, c) = gt_tensors(&forced_other());
    case(
        "forced_takes_own_argmax_paper",
        "The anchor at (6, 1) is forced by car B but its best box is car A: gt_index = row 0",
        &[],
        Profile::Paper,
        b,
        c,
    )
}

fn rotated() -> Vec<Vec<[f64; 8]>> {
    vec![vec![
        [3.1, 0.1, -1.0, 4.0, 1.8, 1.5, 0.7, 1.0],
        [1.0, -0.8, 0.2, 1.8, 0.6, 1.7, 0.8, 3.0],
    ]]
}

/// Rotated boxes: the matchings differ.
pub fn rotated_gt_paper() -> CaseSpec {
    let (b, c) = gt_tensors(&rotated());
    case(
        "rotated_gt_paper",
        "A car and a cyclist at 0.7-0.8 rad: the rotated and the nearest axis-aligned IoU disagree",
        &[],
        Profile::Paper,
        b,
        c,
    )
}

/// As [`rotated_gt_paper`], upstream.
pub fn rotated_gt_upstream() -> CaseSpec {
    let (b, c) = gt_tensors(&rotated());
    case(
        "rotated_gt_upstream",
        "A car and a cyclist at 0.7-0.8 rad: the rotated and the nearest axis-aligned IoU disagree",
        &[],
        Profile::Upstream,
        b,
        c,
    )
}

fn random_scene(name: &str) -> (Array3<f64>, Array2<f64>) {
    let mut rng = case_rng(name);
    random_gt(&mut rng, 1, 4, &[-1.0, -2.0, -3.0, 7.0, 2.0, 1.0])
}

/// Random boxes, paper.
pub fn random_scene_paper() -> CaseSpec {
    let (b, c) = random_scene("random_scene_paper");
    case(
        "random_scene_paper",
        "Four random boxes over the grid",
        &["random_scene"],
        Profile::Paper,
        b,
        c,
    )
}

/// Random boxes, upstream.
pub fn random_scene_upstream() -> CaseSpec {
    let (b, c) = random_scene("random_scene_upstream");
    case(
        "random_scene_upstream",
        "Four random boxes over the grid",
        &["random_scene"],
        Profile::Upstream,
        b,
        c,
    )
}

/// `fixtures/target_assign.json`.
pub fn fixture() -> Result<FixtureFile> {
    build_fixture(
        &TargetAssignOp,
        NOTES,
        TOLERANCE,
        TOLERANCE,
        vec![
            two_samples_paper(),
            empty_and_outside_paper(),
            ties_paper(),
            threshold_equality_paper(),
            forced_takes_own_argmax_paper(),
            rotated_gt_paper(),
            random_scene_paper(),
            two_samples_upstream(),
            empty_and_outside_upstream(),
            ties_upstream(),
            threshold_equality_upstream(),
            forced_takes_own_argmax_upstream(),
            rotated_gt_upstream(),
            random_scene_upstream(),
        ],
    )
}
