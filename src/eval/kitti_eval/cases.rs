//! Golden cases for the KITTI metric (`fixtures/kitti_eval.json`). Each case is a few
//! hand-placed frames that land on one decision rule of `spec/evaluation.md`; the flag
//! `empty_threshold` is computed from the result, the others are chosen by hand.

use super::op::{frames_to_rows, synthetic_frames, KittiEvalOp, TOLERANCE};
use crate::boxes::KittiLabel;
use crate::cases::{build_fixture, case_rng, CaseSpec};
use crate::eval::kitti_eval::{evaluate, EvalClass, EvalParams, Frame, OverlapSet};
use crate::eval::kitti_label::KittiObject;
use crate::eval::overlap::Metric;
use crate::fixtures::FixtureFile;
use crate::profile::Profile;
use crate::tensor::{to_dyn, TensorMap};
use crate::Result;

use core::f64::consts::FRAC_PI_2;

/// Every flag used in `fixtures/kitti_eval.json`, defined once.
pub const NOTES: &[(&str, &str)] = &[
    ("hand_computed", "AP values small enough to verify on paper; the computation is in spec/evaluation.md (Worked example)."),
    ("compressed_curve", "Fewer than 40 counted GTs: slot i is the i-th threshold, not recall i/40 (N perfect detections give R40 = (N-1)/40 x 100)."),
    ("overlap_at_minimum", "An overlap exactly equal to the class's minimum overlap (exact in f64): not a match (strictly above is required)."),
    ("difficulty_boundary", "A GT exactly at a difficulty limit (height 40 px: out of easy; truncation 0.15 / 0.30: in), or a detection of height exactly 25 px (not small)."),
    ("neighbour_class", "Van for Car, Person_sitting for Pedestrian: ignored GTs that absorb detections without counting."),
    ("dont_care", "A DontCare region removes a false positive from the bbox metric only (coverage I / A_det strictly above the minimum overlap)."),
    ("small_detection", "A detection below the level's minimum height (any class) absorbs a GT in pass 1: no threshold, neither TP nor FN."),
    ("no_gt_frame", "A frame with detections and no ground truth: all its detections are false positives."),
    ("equal_scores", "Equal detection scores: pass 1 keeps the first in file order, pass 2 picks the highest overlap."),
    ("score_at_threshold", "A detection whose score equals a threshold is kept at that threshold (dropped only if score < threshold)."),
    ("aos_absent", "The first detection has alpha = -10: AOS is not computed."),
    ("float32_flip", "Upstream's float32 GPU overlap is known to misjudge this configuration (identical rotated boxes: 0, 1/3 or 1 upstream); the exact value decides here."),
    ("empty_threshold", "Some threshold has TP + FP = 0: upstream gives NaN there, the oracle precision 0 (computed flag)."),
    ("generic", "Synthetic KITTI-like frames, all classes."),
];

/// A label with the camera box `[h, w, l, x, y, z, ry]`.
fn obj(
    name: &str,
    trunc: f64,
    occ: i64,
    alpha: f64,
    bbox: [f64; 4],
    b: [f64; 7],
    score: Option<f64>,
) -> KittiObject {
    KittiObject {
        name: name.to_string(),
        truncated: trunc,
        occluded: occ,
        alpha,
        bbox,
        label: KittiLabel::from_array(b),
        score,
    }
}

/// An easy GT.
fn gt(name: &str, bbox: [f64; 4], b: [f64; 7]) -> KittiObject {
    obj(name, 0.0, 0, 0.0, bbox, b, None)
}

/// A detection equal to a GT's boxes, with a score.
fn det_of(g: &KittiObject, name: &str, score: f64) -> KittiObject {
    let mut d = g.clone();
    d.name = name.to_string();
    d.truncated = -1.0;
    d.occluded = -1;
    d.score = Some(score);
    d
}

/// A car-sized camera box at lateral position `x`, depth 20 m, `ry = 0` (exact corners).
fn car_at(x: f64) -> [f64; 7] {
    [1.5, 2.0, 4.0, x, 1.65, 20.0, 0.0]
}

fn params(classes: &[EvalClass], metrics: &[Metric], sets: &[OverlapSet]) -> EvalParams {
    EvalParams {
        profile: Profile::Upstream,
        classes: classes.to_vec(),
        metrics: metrics.to_vec(),
        overlap_sets: sets.to_vec(),
    }
}

fn case(
    name: &'static str,
    comment: &str,
    flags: &[&'static str],
    p: EvalParams,
    frames: Vec<Frame>,
) -> CaseSpec {
    let _ = case_rng(name);
    let mut all = flags.to_vec();
    if let Ok(r) = evaluate(&p, &frames) {
        if r.curves.iter().any(|c| c.empty_threshold) {
            all.push("empty_threshold");
        }
    }
    let (g, d) = frames_to_rows(&frames);
    let mut inputs = TensorMap::new();
    inputs.insert("gt".into(), to_dyn(g));
    inputs.insert("det".into(), to_dyn(d));
    // Cases with other lists than the default land in their own group.
    let group = Box::leak(
        format!(
            "{}-{}-{}",
            p.classes
                .iter()
                .map(|c| c.name())
                .collect::<Vec<_>>()
                .join("+"),
            p.metrics
                .iter()
                .map(|m| m.name())
                .collect::<Vec<_>>()
                .join("+"),
            p.overlap_sets.len()
        )
        .into_boxed_str(),
    );
    CaseSpec {
        name,
        comment: comment.to_string(),
        flags: all,
        group,
        profile: p.profile,
        params: serde_json::to_value(&p).expect("params serialize"),
        inputs,
    }
}

const CAR: &[EvalClass] = &[EvalClass::Car];
const ALL_METRICS: &[Metric] = &[Metric::Bbox, Metric::Bev, Metric::Box3d];
const STRICT: &[OverlapSet] = &[OverlapSet::Strict];

/// The worked example of the spec: three easy Cars, detections 0.9 (on g1), 0.8 (on
/// nothing), 0.7 (on g2, alpha off by π/2). AP R11 = 100/11, R40 = (2/3)/40·100; AOS
/// R11 = 100/11, R40 = 1.25.
pub fn hand_frames() -> Vec<Frame> {
    let g1 = gt("Car", [300.0, 150.0, 400.0, 200.0], car_at(-6.0));
    let g2 = gt("Car", [500.0, 150.0, 600.0, 200.0], car_at(0.0));
    let g3 = gt("Car", [700.0, 150.0, 800.0, 200.0], car_at(6.0));
    let d1 = det_of(&g1, "Car", 0.9);
    let d2 = obj(
        "Car",
        -1.0,
        -1,
        0.0,
        [1000.0, 150.0, 1100.0, 200.0],
        car_at(20.0),
        Some(0.8),
    );
    let mut d3 = det_of(&g2, "Car", 0.7);
    d3.alpha = FRAC_PI_2;
    vec![Frame {
        gt: vec![g1, g2, g3],
        det: vec![d1, d2, d3],
    }]
}

/// The spec's worked example (one class, three objects, known precision steps).
pub fn hand_three_cars() -> CaseSpec {
    case(
        "hand_three_cars",
        "Three easy Cars; detections 0.9 (TP), 0.8 (FP), 0.7 (TP, alpha off by pi/2): thresholds [0.9, 0.7], precision [1, 2/3], AP R11 100/11, R40 5/3; AOS R11 100/11, R40 1.25",
        &["hand_computed", "compressed_curve"],
        params(CAR, ALL_METRICS, STRICT),
        hand_frames(),
    )
}

/// Three perfect detections: R40 = 2/40·100 = 5, R11 = 100/11.
pub fn three_perfect_detections() -> CaseSpec {
    let gts: Vec<KittiObject> = [-6.0, 0.0, 6.0]
        .iter()
        .enumerate()
        .map(|(i, &x)| {
            gt(
                "Car",
                [
                    300.0 + 200.0 * i as f64,
                    150.0,
                    400.0 + 200.0 * i as f64,
                    200.0,
                ],
                car_at(x),
            )
        })
        .collect();
    let dets = gts
        .iter()
        .zip([0.9, 0.8, 0.7])
        .map(|(g, s)| det_of(g, "Car", s))
        .collect();
    case(
        "three_perfect_detections",
        "Three Cars found exactly (scores 0.9, 0.8, 0.7): three thresholds, precision 1 in slots 0-2: R11 = 100/11, R40 = 5",
        &["hand_computed", "compressed_curve"],
        params(CAR, ALL_METRICS, STRICT),
        vec![Frame { gt: gts.clone(), det: dets }],
    )
}

/// Overlaps exactly at the minimum (Car 0.7, Pedestrian 0.5) in all three metrics, and
/// just above.
pub fn overlap_at_minimum() -> CaseSpec {
    let car_gt = [2.0, 2.0, 5.0, 0.0, 1.65, 20.0, 0.0];
    let car_07 = [2.0, 2.0, 3.5, 0.0, 1.65, 20.0, 0.0];
    let car_above = [2.0, 2.0, 3.5 + 1.0 / 1048576.0, 0.0, 1.65, 20.0, 0.0];
    let g0 = gt("Car", [100.0, 100.0, 200.0, 200.0], car_gt);
    let d0 = obj(
        "Car",
        -1.0,
        -1,
        0.0,
        [100.0, 100.0, 200.0, 170.0],
        car_07,
        Some(0.9),
    );
    let g1 = g0.clone();
    let d1 = obj(
        "Car",
        -1.0,
        -1,
        0.0,
        [100.0, 100.0, 200.0, 170.0001],
        car_above,
        Some(0.8),
    );
    let ped_gt = [2.0, 1.0, 1.0, 3.0, 1.65, 20.0, 0.0];
    let ped_05 = [2.0, 1.0, 0.5, 3.0, 1.65, 20.0, 0.0];
    let g2 = gt("Pedestrian", [300.0, 100.0, 350.0, 200.0], ped_gt);
    let d2 = obj(
        "Pedestrian",
        -1.0,
        -1,
        0.0,
        [300.0, 100.0, 350.0, 150.0],
        ped_05,
        Some(0.7),
    );
    case(
        "overlap_at_minimum",
        "Frame 0: a Car detection with IoU exactly 0.7 in 2D, BEV and 3D (7000/10000, 7/10, 14/20): no match; frame 1: the same +2^-20 m: a match; frame 2: a Pedestrian at exactly 0.5: no match",
        &["overlap_at_minimum"],
        params(&[EvalClass::Car, EvalClass::Pedestrian], ALL_METRICS, STRICT),
        vec![
            Frame { gt: vec![g0], det: vec![d0] },
            Frame { gt: vec![g1], det: vec![d1] },
            Frame { gt: vec![g2], det: vec![d2] },
        ],
    )
}

/// GTs exactly at the difficulty limits and a detection of height exactly 25 px.
pub fn difficulty_boundaries() -> CaseSpec {
    let a = obj(
        "Car",
        0.0,
        0,
        0.0,
        [100.0, 100.0, 200.0, 140.0],
        car_at(-12.0),
        None,
    );
    let b = obj(
        "Car",
        0.15,
        0,
        0.0,
        [300.0, 100.0, 400.0, 150.0],
        car_at(-6.0),
        None,
    );
    let c = obj(
        "Car",
        0.0,
        1,
        0.0,
        [500.0, 100.0, 600.0, 150.0],
        car_at(0.0),
        None,
    );
    let d = obj(
        "Car",
        0.3,
        2,
        0.0,
        [700.0, 100.0, 800.0, 150.0],
        car_at(6.0),
        None,
    );
    let e = obj(
        "Car",
        0.5,
        0,
        0.0,
        [1000.0, 100.0, 1100.0, 126.0],
        car_at(18.0),
        None,
    );
    let dets = vec![
        det_of(&a, "Car", 0.9),
        det_of(&b, "Car", 0.8),
        det_of(&c, "Car", 0.7),
        det_of(&d, "Car", 0.6),
        det_of(&e, "Car", 0.5),
        obj(
            "Car",
            -1.0,
            -1,
            0.0,
            [850.0, 100.0, 950.0, 125.0],
            car_at(12.0),
            Some(0.95),
        ),
    ];
    case(
        "difficulty_boundaries",
        "GT heights 40 (out of easy, <=) and 26, truncation 0.15 (in easy) / 0.3 / 0.5, occlusion 1 and 2; an FP of height exactly 25 px (small for easy only)",
        &["difficulty_boundary"],
        params(CAR, ALL_METRICS, STRICT),
        vec![Frame { gt: vec![a, b, c, d, e], det: dets }],
    )
}

/// Van and Person_sitting GTs under Car and Pedestrian detections, and a Van detection
/// on a Car GT.
pub fn neighbour_classes() -> CaseSpec {
    let car = gt("Car", [100.0, 100.0, 200.0, 150.0], car_at(-8.0));
    let van = gt("Van", [300.0, 100.0, 400.0, 150.0], car_at(-3.0));
    let car2 = gt("Car", [500.0, 100.0, 600.0, 150.0], car_at(2.0));
    let ped_box = [1.7, 0.6, 0.8, 7.0, 1.65, 20.0, 0.0];
    let sitting_box = [1.3, 0.6, 0.8, 10.0, 1.65, 20.0, 0.0];
    let ped = gt("Pedestrian", [700.0, 100.0, 730.0, 180.0], ped_box);
    let sitting = gt("Person_sitting", [800.0, 100.0, 830.0, 160.0], sitting_box);
    let dets = vec![
        det_of(&car, "Car", 0.9),
        det_of(&van, "Car", 0.95),
        det_of(&car2, "Van", 0.8),
        det_of(&ped, "Pedestrian", 0.75),
        det_of(&sitting, "Pedestrian", 0.85),
    ];
    case(
        "neighbour_classes",
        "A Car detection (0.95) on a Van GT (ignored: no FP, so Car precision 1 at 0.9), a Van detection on a Car GT (other class: that Car is an FN), a Pedestrian detection (0.85) on a Person_sitting GT (ignored)",
        &["neighbour_class"],
        params(&[EvalClass::Car, EvalClass::Pedestrian], &[Metric::Bbox, Metric::Box3d], STRICT),
        vec![Frame { gt: vec![car, van, car2, ped, sitting], det: dets }],
    )
}

/// False positives inside and half inside a DontCare region.
pub fn dont_care_region() -> CaseSpec {
    let car = gt("Car", [100.0, 100.0, 200.0, 150.0], car_at(-8.0));
    let dc = obj(
        "DontCare",
        -1.0,
        -1,
        -10.0,
        [600.0, 80.0, 800.0, 180.0],
        [-1.0, -1.0, -1.0, -1000.0, -1000.0, -1000.0, -10.0],
        None,
    );
    let inside = obj(
        "Car",
        -1.0,
        -1,
        0.0,
        [620.0, 100.0, 720.0, 150.0],
        car_at(4.0),
        Some(0.8),
    );
    let half = obj(
        "Car",
        -1.0,
        -1,
        0.0,
        [750.0, 100.0, 850.0, 150.0],
        car_at(8.0),
        Some(0.7),
    );
    case(
        "dont_care_region",
        "One TP (0.5); an FP (0.8) fully inside a DontCare region (removed for bbox: precision 1/2; not for BEV/3D: 1/3) and one (0.7) half inside (coverage 0.5 < 0.7: stays)",
        &["dont_care"],
        params(CAR, ALL_METRICS, STRICT),
        vec![Frame { gt: vec![car.clone(), dc], det: vec![det_of(&car, "Car", 0.5), inside, half] }],
    )
}

/// A small detection of another class absorbs a GT in pass 1.
pub fn small_detection_absorbs() -> CaseSpec {
    let car = gt("Car", [100.0, 100.0, 200.0, 126.0], car_at(0.0));
    let mut small = det_of(&car, "Pedestrian", 0.95);
    small.bbox = [100.0, 100.0, 200.0, 124.9];
    case(
        "small_detection_absorbs",
        "A moderate Car GT (height 26) with an exact Car detection (0.9) and a higher-scoring Pedestrian detection of height 24.9 on it: pass 1 gives the GT to the small detection, so no threshold and AP 0 in moderate/hard",
        &["small_detection"],
        params(CAR, ALL_METRICS, STRICT),
        vec![Frame { gt: vec![car.clone()], det: vec![small, det_of(&car, "Car", 0.9)] }],
    )
}

/// A frame with detections and no ground truth.
pub fn frame_without_ground_truth() -> CaseSpec {
    let car = gt("Car", [100.0, 100.0, 200.0, 150.0], car_at(-8.0));
    let fp1 = obj(
        "Car",
        -1.0,
        -1,
        0.0,
        [300.0, 100.0, 400.0, 150.0],
        car_at(-2.0),
        Some(0.9),
    );
    let fp2 = obj(
        "Car",
        -1.0,
        -1,
        0.0,
        [500.0, 100.0, 600.0, 150.0],
        car_at(3.0),
        Some(0.6),
    );
    case(
        "frame_without_ground_truth",
        "Frame 0: one TP (0.5); frame 1: no GT, two Car detections (0.9, 0.6): precision 1/3 at the one threshold",
        &["no_gt_frame"],
        params(CAR, ALL_METRICS, STRICT),
        vec![
            Frame { gt: vec![car.clone()], det: vec![det_of(&car, "Car", 0.5)] },
            Frame { gt: vec![], det: vec![fp1, fp2] },
        ],
    )
}

/// Equal scores in pass 1, the highest overlap in pass 2, and an FP scoring exactly a
/// threshold.
pub fn equal_scores() -> CaseSpec {
    let g1 = gt("Car", [100.0, 100.0, 200.0, 200.0], car_at(-8.0));
    let g2 = gt("Car", [400.0, 100.0, 500.0, 200.0], car_at(0.0));
    let mut da = det_of(&g1, "Car", 0.8);
    da.bbox = [100.0, 100.0, 200.0, 180.0];
    let mut db = det_of(&g1, "Car", 0.8);
    db.bbox = [100.0, 100.0, 200.0, 190.0];
    let d2 = det_of(&g2, "Car", 0.6);
    let fp = obj(
        "Car",
        -1.0,
        -1,
        0.0,
        [700.0, 100.0, 800.0, 200.0],
        car_at(8.0),
        Some(0.6),
    );
    case(
        "equal_scores",
        "Two 0.8 detections on one GT (2D IoU 0.8 and 0.9): pass 1 records the first, pass 2 matches the second (higher overlap) and counts the first as FP; an FP scoring exactly the threshold 0.6 counts at 0.6",
        &["equal_scores", "score_at_threshold"],
        params(CAR, &[Metric::Bbox], STRICT),
        vec![Frame { gt: vec![g1, g2], det: vec![da, db, d2, fp] }],
    )
}

/// AOS switched off by alpha = -10 on the first detection.
pub fn aos_absent() -> CaseSpec {
    let mut frames = hand_frames();
    for d in &mut frames[0].det {
        d.alpha = -10.0;
    }
    case(
        "aos_absent",
        "The worked example with every detection alpha = -10: no AOS (aos_computed 0), APs unchanged",
        &["aos_absent", "hand_computed"],
        params(CAR, &[Metric::Bbox], STRICT),
        frames,
    )
}

/// Identical rotated boxes: exact IoU 1; upstream's float32 kernel can misjudge them.
pub fn identical_rotated_boxes() -> CaseSpec {
    let b = [1.52, 1.61, 3.77, 2.3, 1.7, 25.4, 0.3];
    let g = gt("Car", [550.0, 150.0, 640.0, 200.0], b);
    let mut b2 = b;
    b2[3] = 9.1;
    b2[6] = -1.2;
    let h = gt("Car", [800.0, 150.0, 890.0, 200.0], b2);
    case(
        "identical_rotated_boxes",
        "Detections identical to rotated GTs (ry 0.3 and -1.2): exact BEV and 3D IoU 1; the upstream float32 kernel has given 0 or 1/3 for such pairs",
        &["float32_flip"],
        params(CAR, &[Metric::Bev, Metric::Box3d], STRICT),
        vec![Frame { gt: vec![g.clone(), h.clone()], det: vec![det_of(&g, "Car", 0.9), det_of(&h, "Car", 0.8)] }],
    )
}

/// Synthetic KITTI-like frames, all classes, all metrics, strict overlaps.
pub fn synthetic_scenes() -> CaseSpec {
    let frames = synthetic_frames(&mut case_rng("synthetic_scenes"), 5, 4.0, 8.0);
    case(
        "synthetic_scenes",
        "Five synthetic KITTI-like frames (all classes, DontCare, perturbed detections and false positives)",
        &["generic"],
        params(&crate::eval::kitti_eval::EvalClass::ALL, ALL_METRICS, STRICT),
        frames,
    )
}

/// The fixture file.
pub fn fixture() -> Result<FixtureFile> {
    build_fixture(
        &KittiEvalOp,
        NOTES,
        TOLERANCE,
        TOLERANCE,
        vec![
            hand_three_cars(),
            three_perfect_detections(),
            overlap_at_minimum(),
            difficulty_boundaries(),
            neighbour_classes(),
            dont_care_region(),
            small_detection_absorbs(),
            frame_without_ground_truth(),
            equal_scores(),
            aos_absent(),
            identical_rotated_boxes(),
            synthetic_scenes(),
        ],
    )
}
