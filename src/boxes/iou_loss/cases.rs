//! Golden cases for supplementary Eq. S2, the IoU loss (`fixtures/iou_loss.json`).

use ndarray::Array1;

use crate::box_coder::encode;
use crate::boxes::{boxes_to_rows, Box3d};
use crate::cases::{build_fixture, case_rng, CaseSpec};
use crate::fixtures::FixtureFile;
use crate::iou3d::op::{GRADIENT_TOLERANCE, TOLERANCE};
use crate::iou3d::{iou_pair, upstream_margin_affects};
use crate::iou_loss::op::IouLossOp;
use crate::iou_loss::IouLossParams;
use crate::profile::Profile;
use crate::tensor::{to_dyn, TensorMap};
use crate::Result;

/// Every flag used in `iou_loss.json`, defined once.
pub const NOTES: &[(&str, &str)] = &[
    ("paper_profile", "Paper profile: camera-frame decoder, IoU without union floor."),
    ("upstream_profile", "Upstream profile: LiDAR-frame decoder, IoU with union floor 1e-6."),
    ("generic", "Random positive anchors: car anchors, ground truth near them, predictions near the ground truth."),
    ("perfect", "The prediction equals the ground truth: loss 0 (IoU exactly 1)."),
    ("disjoint", "The prediction misses the ground truth: loss = w, exact gradient 0."),
    ("weights", "Weights differ between anchors, one of them 0."),
    ("fd_straddles_kink", "The upstream-style central difference (step 1e-3) straddles a non-differentiable configuration, so d_deltas_upstream_fd differs from d_deltas by O(1), not O(h^2)."),
    ("nondifferentiable", "Some pair sits exactly at a kink of the IoU (decided on the box parameters, spec/iou3d.md); the exact gradient is the one-sided piece of spec/iou3d.md."),
    ("ill_conditioned", "Some pair is within f64 rounding of a kink it is provably not on, or its polygon has a crossing of nearly parallel edges: f64 cannot pin its gradient (spec/iou3d.md, Decisions)."),
    ("forward_only", "The case has no cotangents and no gradients because some pair is ill_conditioned: compare outputs only (spec/fixtures.md, Reproducibility)."),
    ("upstream_margin", "A faithful port of the upstream overlap kernel (1 cm corner margin) would give a different IoU for some pair, and its finite-difference gradient can have the wrong sign."),
];

fn flag(profile: Profile) -> &'static str {
    match profile {
        Profile::Paper => "paper_profile",
        Profile::Upstream => "upstream_profile",
    }
}

fn case(
    name: &'static str,
    comment: &str,
    flags: &[&'static str],
    profile: Profile,
    triples: Vec<(Box3d, Box3d, Box3d)>,
    weights: Vec<f64>,
) -> CaseSpec {
    let p = IouLossParams::for_profile(profile);
    let mut rng = case_rng(name);
    let anchors: Vec<Box3d> = triples.iter().map(|t| t.0).collect();
    let gts: Vec<Box3d> = triples.iter().map(|t| t.1).collect();
    let preds: Vec<Box3d> = triples.iter().map(|t| t.2).collect();
    let mut all = vec![flag(profile)];
    all.extend_from_slice(flags);
    let pairs: Vec<(Box3d, Box3d)> = preds.iter().copied().zip(gts.iter().copied()).collect();
    if pairs
        .iter()
        .any(|(x, y)| iou_pair(&p.iou, x, y).nondifferentiable)
    {
        all.push("nondifferentiable");
    }
    if pairs.iter().any(|(x, y)| upstream_margin_affects(x, y)) {
        all.push("upstream_margin");
    }
    if pairs
        .iter()
        .any(|(x, y)| iou_pair(&p.iou, x, y).ill_conditioned)
    {
        all.push("ill_conditioned");
        all.push("forward_only");
    }
    let n = triples.len();
    let mut inputs = TensorMap::new();
    inputs.insert(
        "deltas".into(),
        to_dyn(encode(&p.coder, &preds, &anchors).expect("valid")),
    );
    inputs.insert("anchors".into(), to_dyn(boxes_to_rows(&anchors)));
    inputs.insert("gt_boxes".into(), to_dyn(boxes_to_rows(&gts)));
    inputs.insert("weights".into(), to_dyn(Array1::from_vec(weights)));
    let d_loss = rng.uniform_vec(n, 0.5, 1.5);
    if !all.contains(&"forward_only") {
        inputs.insert("d_loss".into(), to_dyn(Array1::from_vec(d_loss)));
    }
    CaseSpec {
        name,
        comment: comment.to_string(),
        flags: all,
        group: profile.name(),
        profile,
        params: serde_json::to_value(p).expect("params"),
        inputs,
    }
}

fn generic(name: &str, n: usize) -> Vec<(Box3d, Box3d, Box3d)> {
    let mut rng = case_rng(name);
    rng.next_u64();
    (0..n)
        .map(|_| {
            let (a, g) = crate::box_coder::op::random_anchor_and_box(&mut rng);
            let p = Box3d::from_array([
                g.x + rng.uniform(-0.5, 0.5),
                g.y + rng.uniform(-0.5, 0.5),
                g.z + rng.uniform(-0.2, 0.2),
                g.dx * rng.uniform(0.9, 1.1),
                g.dy * rng.uniform(0.9, 1.1),
                g.dz * rng.uniform(0.9, 1.1),
                g.heading + rng.uniform(-0.3, 0.3),
            ]);
            (a, g, p)
        })
        .collect()
}

/// Random positives, paper profile.
pub fn generic_positives_paper() -> CaseSpec {
    let name = "generic_positives_paper";
    case(
        name,
        "Five random positive anchors",
        &["generic"],
        Profile::Paper,
        generic(name, 5),
        vec![0.2; 5],
    )
}

/// Random positives, upstream profile.
pub fn generic_positives_upstream() -> CaseSpec {
    let name = "generic_positives_upstream";
    case(
        name,
        "Five random positive anchors",
        &["generic"],
        Profile::Upstream,
        generic(name, 5),
        vec![0.2; 5],
    )
}

const ANCHOR: [f64; 7] = [20.0, -3.0, -1.0, 3.9, 1.6, 1.56, 0.0];

/// A perfect prediction, a missed one and a weight of 0.
pub fn perfect_missed_and_zero_weight() -> CaseSpec {
    let a = Box3d::from_array(ANCHOR);
    let g = Box3d::from_array([20.3, -2.8, -1.0, 4.0, 1.7, 1.5, 0.2]);
    let far = Box3d::from_array([30.0, -2.8, -1.0, 4.0, 1.7, 1.5, 0.2]);
    let near = Box3d::from_array([20.5, -2.9, -0.9, 3.8, 1.6, 1.6, 0.3]);
    case("perfect_missed_and_zero_weight", "Prediction = ground truth (loss 0), a prediction 10 m off (loss w, gradient 0), and a good prediction with weight 0", &["perfect", "disjoint", "weights"], Profile::Upstream, vec![(a, g, g), (a, g, far), (a, g, near)], vec![0.5, 0.25, 0.0])
}

/// Prediction 5 mm from the ground truth: upstream's kernel has the wrong gradient sign.
pub fn prediction_5mm_off() -> CaseSpec {
    let a = Box3d::from_array([10.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0]);
    let g = Box3d::from_array([10.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0]);
    let p = Box3d::from_array([10.005, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0]);
    let q = Box3d::from_array([10.0004, 0.0003, 0.0, 2.0, 2.0, 2.0, 0.0]);
    case("prediction_5mm_off", "2 m cubes, prediction shifted by 5 mm, and by (0.4, 0.3) mm: the step-1e-3 difference straddles the coincident edges in the second", &["fd_straddles_kink"], Profile::Upstream, vec![(a, g, p), (a, g, q)], vec![1.0, 1.0])
}

/// `fixtures/iou_loss.json`.
pub fn fixture() -> Result<FixtureFile> {
    build_fixture(
        &IouLossOp,
        NOTES,
        TOLERANCE,
        GRADIENT_TOLERANCE,
        vec![
            generic_positives_paper(),
            generic_positives_upstream(),
            perfect_missed_and_zero_weight(),
            prediction_5mm_off(),
        ],
    )
}
