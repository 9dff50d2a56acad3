#![allow(clippy::needless_range_loop)]
//! Conformance tests for the auxiliary 2D head (Sec. 3.3): targets, anchors, the ATSS
//! assignment with 3D centres and L_2d — gradient and adjoint checks, the stated tie and
//! kink rules, hand-computed cases, errors, and the fixtures' flags.

use liga_ref::boxes::Box3d;
use liga_ref::gradcheck::{
    check_adjoint, check_gradient, dot, jvp_by_central_difference, Blocks, FiniteDifference,
    Tolerance,
};
use liga_ref::head2d::anchors::{generate, AnchorParams, Box2d};
use liga_ref::head2d::assign::{assign, iou_2d, mean_and_std, AssignParams};
use liga_ref::head2d::cases;
use liga_ref::head2d::loss::{
    backward, forward, giou_and_gradient, Loss2dCotangents, Loss2dInputs, Loss2dParams,
};
use liga_ref::head2d::op::{random_gt_2d, toy_anchor_params};
use liga_ref::head2d::targets::{target_of_box, targets, TargetParams};
use liga_ref::profile::Profile;
use liga_ref::registry;
use liga_ref::rng::SeededRng;
use nalgebra::Matrix3x4;

/// A toy problem: 30 anchors assigned to three random boxes, random logits and deltas
/// (deltas in (−1, 1), far inside the clamp; random positions keep every GIoU edge away
/// from a tie).
struct Problem {
    anchors: Vec<Box2d>,
    gt: Vec<Box2d>,
    labels: Vec<usize>,
    assigned: Vec<Option<usize>>,
    x: Vec<f64>,
}

fn problem(seed: u64) -> Problem {
    let mut rng = SeededRng::new(seed);
    let mut ap = toy_anchor_params();
    ap.image_size = [32, 48];
    ap.strides = vec![8, 16];
    let a = generate(&ap).unwrap();
    let (gt, centres, labels) = random_gt_2d(&mut rng, 3, 32.0, 48.0, 3);
    let r = assign(
        &AssignParams::for_profile(Profile::Upstream),
        &a.boxes,
        &a.num_level,
        &gt,
        &centres,
        &labels,
    )
    .unwrap();
    assert!(r.assigned_gt.iter().filter(|g| g.is_some()).count() >= 3);
    let n = a.boxes.len();
    let mut x = rng.uniform_vec(n * 3, -3.0, 2.0);
    x.extend(rng.uniform_vec(n * 12, -1.0, 1.0));
    x.extend(rng.uniform_vec(n, -2.0, 2.0));
    Problem {
        anchors: a.boxes,
        gt,
        labels: r.labels,
        assigned: r.assigned_gt,
        x,
    }
}

fn inputs<'a>(p: &'a Problem, x: &'a [f64]) -> Loss2dInputs<'a> {
    let n = p.anchors.len();
    Loss2dInputs {
        cls_logits: &x[..n * 3],
        box_deltas: &x[n * 3..n * 15],
        centerness_logits: &x[n * 15..],
        anchors: &p.anchors,
        gt_boxes: &p.gt,
        labels: &p.labels,
        assigned_gt: &p.assigned,
    }
}

fn terms(params: &Loss2dParams, p: &Problem, x: &[f64]) -> Vec<f64> {
    let f = forward(params, &inputs(p, x)).unwrap();
    vec![f.loss_cls, f.loss_bbox, f.loss_centerness, f.loss_2d]
}

fn grad_flat(params: &Loss2dParams, p: &Problem, g: [f64; 4]) -> Vec<f64> {
    let c = Loss2dCotangents {
        d_loss_cls: g[0],
        d_loss_bbox: g[1],
        d_loss_centerness: g[2],
        d_loss_2d: g[3],
    };
    let r = backward(params, &inputs(p, &p.x), &c).unwrap();
    let mut out = r.d_cls_logits;
    out.extend(r.d_box_deltas);
    out.extend(r.d_centerness_logits);
    out
}

#[test]
fn loss_gradient_matches_central_differences_in_both_profiles() {
    for profile in Profile::ALL {
        for seed in [11, 12] {
            let params = Loss2dParams::for_profile(profile);
            let p = problem(seed);
            let n = p.anchors.len();
            let g = [0.7, 1.3, 0.9, 0.4];
            let analytic = grad_flat(&params, &p, g);
            let blocks = Blocks::new(&[
                ("cls_logits", &[n, 3]),
                ("box_deltas", &[n, 4, 3]),
                ("centerness_logits", &[n]),
            ]);
            let loss = |x: &[f64]| dot(&terms(&params, &p, x), &g);
            check_gradient(
                &format!("loss-2d {profile} seed {seed}"),
                loss,
                &p.x,
                &analytic,
                &blocks,
                &FiniteDifference::default(),
            )
            .unwrap();
        }
    }
}

#[test]
fn loss_gradient_passes_the_adjoint_test_in_both_profiles() {
    for profile in Profile::ALL {
        let params = Loss2dParams::for_profile(profile);
        let p = problem(13);
        let mut rng = SeededRng::new(22);
        let u = rng.uniform_vec(p.x.len(), -1.0, 1.0);
        let v = rng.uniform_vec(4, -1.0, 1.0);
        let j_u = jvp_by_central_difference(|x| terms(&params, &p, x), &p.x, &u, 1e-6);
        let jt_v = grad_flat(&params, &p, [v[0], v[1], v[2], v[3]]);
        check_adjoint(
            &format!("loss-2d {profile}"),
            &j_u,
            &v,
            &u,
            &jt_v,
            Tolerance::new(1e-8, 1e-6),
        )
        .unwrap();
    }
}

#[test]
fn giou_gradient_matches_central_differences_in_every_overlap_regime() {
    let t = [10.0, 20.0, 50.0, 60.0];
    let boxes = [
        [12.3, 18.1, 47.2, 66.4],  // overlapping, edges on both sides
        [55.5, 70.25, 80.3, 90.7], // disjoint: only the enclosure acts
        [0.5, 0.7, 99.1, 98.3],    // contains the target
        [20.1, 30.3, 40.2, 50.4],  // inside the target
    ];
    for b in boxes {
        let (_, d) = giou_and_gradient(&b, &t, 1e-6);
        let f = |x: &[f64]| giou_and_gradient(&[x[0], x[1], x[2], x[3]], &t, 1e-6).0;
        check_gradient(
            "giou",
            f,
            &b,
            &d,
            &Blocks::single("box", &[4]),
            &FiniteDifference::default(),
        )
        .unwrap();
    }
}

#[test]
fn giou_kink_rules_are_the_stated_one_sided_derivatives() {
    let t = [0.0, 10.0, 50.0, 64.0];
    // Shared x1 and y2: the target's branch is taken there. Moving the predicted x1 left
    // (the enclosure's min grows with it) or right (the overlap's max moves with it) have
    // different derivatives; with the target rule neither the overlap's nor the
    // enclosure's x1 term reaches the prediction, leaving only the union's area term.
    let b = [0.0, 0.0, 64.0, 64.0];
    let (_, d) = giou_and_gradient(&b, &t, 1e-6);
    let area_b = 64.0 * 64.0;
    let area_t = 50.0 * 54.0;
    let overlap = 50.0 * 54.0;
    let union = area_b + area_t - overlap;
    let enclose = 64.0 * 64.0;
    let g_union = -overlap / (union * union) + 1.0 / enclose;
    // x1 of the prediction enters only area_b: ∂area_b/∂x1 = −(y2 − y1) = −64.
    assert_eq!(d[0], g_union * -64.0);
    // A perfect prediction: every edge ties and the gradient is exactly 0.
    let (g, d) = giou_and_gradient(&t, &t, 1e-6);
    assert_eq!((g, d), (1.0, [0.0; 4]));
    // Touching (overlap width exactly 0): max(·, 0) passes the gradient, so moving the
    // predicted x1 left would grow the overlap: a nonzero derivative.
    let touching = [50.0, 10.0, 90.0, 64.0];
    let (_, d) = giou_and_gradient(&touching, &t, 1e-6);
    let (_, d_left) = giou_and_gradient(&[49.999, 10.0, 90.0, 64.0], &t, 1e-6);
    assert!(d[0] < 0.0);
    assert!((d[0] - d_left[0]).abs() < 1e-3 * d[0].abs());
}

#[test]
fn clamped_deltas_get_no_gradient_upstream_and_full_gradient_in_the_paper_profile() {
    let anchors = vec![[0.0, 0.0, 64.0, 64.0]];
    let gt = vec![[10.0, 10.0, 50.0, 50.0]];
    let mut deltas = vec![0.0; 12];
    deltas[2 * 3] = 25.0; // dw = 5 > 4.135 for class 0
    deltas[3 * 3] = 0.3;
    let x = Loss2dInputs {
        cls_logits: &[0.2, -1.0, -2.0],
        box_deltas: &deltas,
        centerness_logits: &[0.1],
        anchors: &anchors,
        gt_boxes: &gt,
        labels: &[0],
        assigned_gt: &[Some(0)],
    };
    let c = Loss2dCotangents {
        d_loss_cls: 1.0,
        d_loss_bbox: 1.0,
        d_loss_centerness: 1.0,
        d_loss_2d: 0.0,
    };
    let up = backward(&Loss2dParams::for_profile(Profile::Upstream), &x, &c).unwrap();
    assert_eq!(up.d_box_deltas[2 * 3], 0.0);
    assert_ne!(up.d_box_deltas[3 * 3], 0.0);
    let paper = backward(&Loss2dParams::for_profile(Profile::Paper), &x, &c).unwrap();
    assert_ne!(paper.d_box_deltas[2 * 3], 0.0);
    // Only the assigned class's deltas get a gradient.
    for k in [1, 2] {
        for r in 0..4 {
            assert_eq!(up.d_box_deltas[r * 3 + k], 0.0);
        }
    }
}

#[test]
fn hand_computed_loss_of_one_positive_anchor() {
    // Anchor [0, 0, 64, 64], target [16, 16, 48, 48] (centred), zero deltas: B = anchor.
    // c = 1 (centred); GIoU = 1024/4096 − 0 = 0.25; L_bbox = 2 · 1 · 0.75 / 1 = 1.5.
    // Logits: class 0 positive at x = 0: FL = 0.25 · 0.25 · ln 2; classes 1, 2 negative at
    // x = 0: 0.75 · 0.25 · ln 2 each; N = 1. Centerness logit 0, target 1: BCE = ln 2.
    let anchors = vec![[0.0, 0.0, 64.0, 64.0]];
    let gt = vec![[16.0, 16.0, 48.0, 48.0]];
    let x = Loss2dInputs {
        cls_logits: &[0.0, 0.0, 0.0],
        box_deltas: &[0.0; 12],
        centerness_logits: &[0.0],
        anchors: &anchors,
        gt_boxes: &gt,
        labels: &[0],
        assigned_gt: &[Some(0)],
    };
    let ln2 = core::f64::consts::LN_2;
    for profile in Profile::ALL {
        let f = forward(&Loss2dParams::for_profile(profile), &x).unwrap();
        assert_eq!(f.loss_bbox, 1.5);
        assert!((f.loss_cls - (0.0625 + 2.0 * 0.1875) * ln2).abs() < 1e-15);
        assert!((f.loss_centerness - ln2).abs() < 1e-15);
        assert_eq!((f.num_pos, f.centerness_sum), (1.0, 1.0));
    }
}

#[test]
fn no_positives_gives_unit_normalisers_and_zero_box_terms() {
    let p = problem(31);
    let n = p.anchors.len();
    let bg = Problem {
        labels: vec![3; n],
        assigned: vec![None; n],
        anchors: p.anchors.clone(),
        gt: p.gt.clone(),
        x: p.x.clone(),
    };
    let f = forward(
        &Loss2dParams::for_profile(Profile::Upstream),
        &inputs(&bg, &bg.x),
    )
    .unwrap();
    assert_eq!((f.num_pos, f.centerness_sum), (1.0, 1.0));
    assert_eq!((f.loss_bbox, f.loss_centerness), (0.0, 0.0));
    assert!(f.loss_cls > 0.0);
}

#[test]
fn loss_errors_name_what_and_where() {
    let p = problem(41);
    let mut bad = Problem {
        labels: p.labels.clone(),
        assigned: p.assigned.clone(),
        anchors: p.anchors.clone(),
        gt: p.gt.clone(),
        x: p.x.clone(),
    };
    let a = bad.assigned.iter().position(|g| g.is_some()).unwrap();
    bad.labels[a] = 3; // a positive with the background label
    let err = forward(
        &Loss2dParams::for_profile(Profile::Upstream),
        &inputs(&bad, &bad.x),
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains(&format!("labels[{a}]")), "{err}");
    // NaN logits through the op name the tensor and the index.
    let op = registry::by_name("loss-2d").unwrap();
    let params = op.default_params(Profile::Upstream);
    let mut map = op
        .example_inputs(&params, registry::ExampleSize::Toy, 3, true)
        .unwrap();
    map.get_mut("cls_logits").unwrap()[[2, 1]] = f64::NAN;
    let err = op.run(&params, &map, "t").unwrap_err().to_string();
    assert!(
        err.contains("cls_logits") && err.contains("[2, 1]"),
        "{err}"
    );
}

// ---------------------------------------------------------------- assignment

#[test]
fn equal_ious_between_boxes_go_to_the_lower_index_and_larger_iou_wins() {
    let a = generate(&toy_anchor_params()).unwrap();
    let g = [20.0, 4.0, 60.0, 40.0];
    let r = assign(
        &AssignParams::for_profile(Profile::Upstream),
        &a.boxes,
        &a.num_level,
        &[g, g],
        &[[40.0, 22.0], [40.0, 22.0]],
        &[0, 1],
    )
    .unwrap();
    assert!(r.assigned_gt.iter().all(|x| *x != Some(1)));
    assert!(r.assigned_gt.contains(&Some(0)));
    assert_eq!(
        r.positives_before_resolution[0],
        r.positives_before_resolution[1]
    );
    assert!(r.labels.iter().all(|&l| l == 0 || l == 3));
}

#[test]
fn distance_ties_take_the_lower_anchor_index_across_the_kth_place() {
    let a = generate(&toy_anchor_params()).unwrap();
    let p = AssignParams::for_profile(Profile::Upstream);
    let r = assign(
        &p,
        &a.boxes,
        &a.num_level,
        &[[0.0, 0.0, 40.0, 36.0]],
        &[[12.0, 12.0]],
        &[1],
    )
    .unwrap();
    // Level 0 is 6 × 12 on stride 8. From (12, 12): 4 anchors at √32, then 8 at √160:
    // (8, 0), (16, 0), (0, 8), (24, 8), (0, 16), (24, 16), (8, 24), (16, 24) in index
    // order; the first five fill places 5–9.
    let idx = |x: usize, y: usize| (y / 8) * 12 + x / 8;
    let level0: Vec<usize> = r.candidates[0]
        .iter()
        .copied()
        .filter(|&i| i < 72)
        .collect();
    let want = vec![
        idx(8, 8),
        idx(16, 8),
        idx(8, 16),
        idx(16, 16),
        idx(8, 0),
        idx(16, 0),
        idx(0, 8),
        idx(24, 8),
        idx(0, 16),
    ];
    assert_eq!(level0, want);
}

#[test]
fn a_single_candidate_has_no_threshold_and_no_positive() {
    let r = assign(
        &AssignParams::for_profile(Profile::Upstream),
        &[[0.0, 0.0, 32.0, 32.0]],
        &[1],
        &[[4.0, 4.0, 28.0, 28.0]],
        &[[16.0, 16.0]],
        &[0],
    )
    .unwrap();
    assert!(r.thresholds[0].is_nan());
    assert_eq!(r.assigned_gt, vec![None]);
    let (m, s) = mean_and_std(&[0.3, 0.5], 0);
    assert_eq!((m, s), (0.4, 0.1));
}

#[test]
fn assignment_errors_name_what_and_where() {
    let a = generate(&toy_anchor_params()).unwrap();
    let p = AssignParams::for_profile(Profile::Upstream);
    let err = assign(&p, &a.boxes, &[72, 0, 24], &[], &[], &[])
        .unwrap_err()
        .to_string();
    assert!(err.contains("num_level_anchors[1]"), "{err}");
    let err = assign(
        &p,
        &a.boxes,
        &a.num_level,
        &[[5.0, 0.0, 4.0, 9.0]],
        &[[4.5, 4.5]],
        &[0],
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("gt_boxes_2d[0]"), "{err}");
    let err = assign(
        &p,
        &a.boxes,
        &a.num_level,
        &[[0.0, 0.0, 4.0, 9.0]],
        &[[2.0, 4.5]],
        &[3],
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("gt_labels[0]"), "{err}");
}

/// A golden decision is either exactly at its rule (flagged) or far from it: no candidate
/// of an unflagged case lies within 1e-9 of its threshold.
#[test]
fn golden_threshold_decisions_are_exact_or_far_away() {
    let file = cases::assign_fixture().unwrap();
    for g in &file.test_groups {
        for c in &g.cases {
            let t = |name: &str| c.inputs[name].to_array(name).unwrap();
            let rows = |name: &str| {
                let a = t(name);
                let w = a.shape()[1];
                let flat: Vec<f64> = a.iter().copied().collect();
                flat.chunks(w).map(|r| r.to_vec()).collect::<Vec<_>>()
            };
            let anchors: Vec<Box2d> = rows("anchors")
                .iter()
                .map(|r| [r[0], r[1], r[2], r[3]])
                .collect();
            let nl: Vec<usize> = t("num_level_anchors").iter().map(|&v| v as usize).collect();
            let gt: Vec<Box2d> = rows("gt_boxes_2d")
                .iter()
                .map(|r| [r[0], r[1], r[2], r[3]])
                .collect();
            let centres: Vec<[f64; 2]> =
                rows("gt_centers_2d").iter().map(|r| [r[0], r[1]]).collect();
            let labels: Vec<usize> = t("gt_labels").iter().map(|&v| v as usize).collect();
            let p = AssignParams::for_profile(g.profile);
            let r = assign(&p, &anchors, &nl, &gt, &centres, &labels).unwrap();
            for (j, cand) in r.candidates.iter().enumerate() {
                for &a in cand {
                    let gap = (iou_2d(&anchors[a], &gt[j], p.union_floor) - r.thresholds[j]).abs();
                    assert!(
                        gap == 0.0 && c.flags.iter().any(|f| f == "iou_at_threshold")
                            || gap.is_nan()
                            || gap >= 1e-9,
                        "{}: candidate {a} of box {j} is {gap:e} from its threshold",
                        c.name
                    );
                }
            }
        }
    }
}

#[test]
fn every_flag_of_the_head2d_fixtures_is_used_by_some_case() {
    for file in [
        cases::targets_fixture().unwrap(),
        cases::anchors_fixture().unwrap(),
        cases::assign_fixture().unwrap(),
        cases::loss_fixture().unwrap(),
    ] {
        for flag in file.notes.keys() {
            let used = file
                .test_groups
                .iter()
                .flat_map(|g| &g.cases)
                .any(|c| c.flags.iter().any(|f| f == flag));
            assert!(
                used,
                "{}: flag `{flag}` is defined but no case uses it",
                file.op
            );
        }
    }
}

// ---------------------------------------------------------------- targets and anchors

fn pinhole(f: f64, c: f64) -> Matrix3x4<f64> {
    Matrix3x4::new(f, 0.0, c, 0.0, 0.0, f, c, 0.0, 0.0, 0.0, 1.0, 0.0)
}

#[test]
fn hand_computed_target_of_a_cube_straight_ahead() {
    // A 2 m cube 10 m ahead: camera x, y ∈ [−1, 1], z ∈ [9, 11]; f = 90, c = 100:
    // u, v ∈ [100 − 90/9, 100 + 90/9] = [90, 110]; centre (100, 100).
    let b = Box3d::from_array([10.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0]);
    for profile in Profile::ALL {
        let mut p = TargetParams::for_profile(profile);
        p.image_size = [200, 200];
        let t = target_of_box(&p, &pinhole(90.0, 100.0), &b, "b").unwrap();
        for (got, want) in t.bbox.iter().zip([90.0, 90.0, 110.0, 110.0]) {
            assert!((got - want).abs() < 1e-12, "{profile}: {:?}", t.bbox);
        }
        assert_eq!(t.center, [100.0, 100.0]);
        assert!(!t.partly_behind && !t.clipped && !t.degenerate);
    }
}

#[test]
fn partly_behind_and_fully_outside_boxes_follow_the_stated_rules() {
    let proj = pinhole(500.0, 300.0);
    // 4 m long, centre 1 m ahead: the rear metre is behind the camera.
    let behind = Box3d::from_array([1.0, 0.0, 0.0, 4.0, 1.0, 1.0, 0.0]);
    // 40 m to the left at 10 m: every point has u < 0.
    let outside = Box3d::from_array([10.0, 40.0, 0.0, 4.0, 1.6, 1.5, 0.0]);
    for profile in Profile::ALL {
        let mut p = TargetParams::for_profile(profile);
        p.image_size = [600, 600];
        let t = target_of_box(&p, &proj, &behind, "b").unwrap();
        assert!(
            t.partly_behind && t.clipped && !t.degenerate,
            "{profile}: {t:?}"
        );
        let o = target_of_box(&p, &proj, &outside, "o").unwrap();
        assert!(o.degenerate, "{profile}: {o:?}");
        assert_eq!((o.bbox[0], o.bbox[2]), (0.0, 0.0));
        // The centre is not clipped.
        assert!(o.center[0] < 0.0);
    }
    // The paper's near-plane section reaches at least as far as upstream's grid points.
    let mut pp = TargetParams::for_profile(Profile::Paper);
    pp.division = liga_ref::head2d::targets::Division::RectDepth;
    pp.image_size = [100_000, 100_000];
    let mut pu = TargetParams::for_profile(Profile::Upstream);
    pu.image_size = [100_000, 100_000];
    let shifted = Matrix3x4::new(
        500.0, 0.0, 50_000.0, 0.0, 0.0, 500.0, 50_000.0, 0.0, 0.0, 0.0, 1.0, 0.0,
    );
    let a = target_of_box(&pp, &shifted, &behind, "b").unwrap();
    let g = target_of_box(&pu, &shifted, &behind, "b").unwrap();
    assert!(
        a.bbox[0] <= g.bbox[0] && a.bbox[2] >= g.bbox[2],
        "{a:?} {g:?}"
    );
}

#[test]
fn target_errors_name_the_box() {
    let proj = pinhole(500.0, 300.0);
    let boxes = [
        Box3d::from_array([10.0, 0.0, 0.0, 4.0, 1.6, 1.5, 0.0]),
        Box3d::from_array([-0.5, 0.0, 0.0, 0.4, 1.6, 1.5, 0.0]),
    ];
    for profile in Profile::ALL {
        let err = targets(&TargetParams::for_profile(profile), &proj, &boxes)
            .unwrap_err()
            .to_string();
        assert!(err.contains("gt_boxes[1]"), "{err}");
    }
}

#[test]
fn paper_size_anchor_levels_and_counts() {
    for profile in Profile::ALL {
        let p = AnchorParams::for_profile(profile);
        assert_eq!(
            p.level_sizes(),
            vec![(80, 312), (40, 156), (20, 78), (10, 39), (5, 20)]
        );
        let a = generate(&p).unwrap();
        assert_eq!(a.boxes.len(), 33_250);
        let last = a.boxes[33_249];
        let side = last[2] - last[0];
        assert_eq!(
            side,
            if profile == Profile::Paper {
                512.0
            } else {
                1024.0
            }
        );
    }
}

mod properties {
    use super::*;
    use liga_ref::head2d::assign::{centre, inside_depth};
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(32))]

        /// Every positive is a candidate of its box, clears that box's threshold and margin,
        /// and has the largest IoU among the boxes it was positive for; labels follow.
        #[test]
        fn positives_satisfy_every_stated_condition(seed in 0u64..10_000, m in 0usize..5) {
            let a = generate(&toy_anchor_params()).unwrap();
            let mut rng = SeededRng::new(seed);
            let (gt, centres, labels) = random_gt_2d(&mut rng, m, 48.0, 96.0, 3);
            let p = AssignParams::for_profile(Profile::Upstream);
            let r = assign(&p, &a.boxes, &a.num_level, &gt, &centres, &labels).unwrap();
            for (i, g) in r.assigned_gt.iter().enumerate() {
                match g {
                    None => prop_assert_eq!(r.labels[i], 3),
                    Some(j) => {
                        let j = *j;
                        prop_assert_eq!(r.labels[i], labels[j]);
                        prop_assert!(r.candidates[j].contains(&i));
                        let iou = iou_2d(&a.boxes[i], &gt[j], p.union_floor);
                        prop_assert!(iou >= r.thresholds[j]);
                        prop_assert!(inside_depth(&centre(&a.boxes[i]), &gt[j]) > p.inside_margin);
                        for k in 0..gt.len() {
                            if r.positives_before_resolution[k].contains(&i) {
                                let other = iou_2d(&a.boxes[i], &gt[k], p.union_floor);
                                prop_assert!(other < iou || (other == iou && k >= j));
                            }
                        }
                    }
                }
            }
            // At most k candidates per level and box.
            for cand in &r.candidates {
                prop_assert_eq!(cand.len(), 9 + 9 + 6);
            }
        }
    }
}
