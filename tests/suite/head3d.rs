//! The 3D head's training side: anchors, target assignment and `L_det` (Eq. 5). Hand
//! values on tiny cases, the rules at their decision points, finite-difference and
//! adjoint checks of every gradient, and errors that name the tensor and index.
//! Spec: `spec/detection_head.md`.

use liga_ref::anchors::{anchors_from_tensor, bev_grid, flat_index, generate, AnchorParams};
use liga_ref::boxes::Box3d;
use liga_ref::det_loss::{
    backward, direction_bin, focal, forward, reg_penalty, DetLossCotangents, DetLossInputs,
    DetLossParams, RegLoss, UPSTREAM_BETA, UPSTREAM_DIR_OFFSET,
};
use liga_ref::gradcheck::{
    check_adjoint, check_gradient, dot, jvp_by_central_difference, Blocks, FiniteDifference,
    Tolerance,
};
use liga_ref::imitation_mask::ForegroundMaskParams;
use liga_ref::iou3d::bev_overlap;
use liga_ref::profile::Profile;
use liga_ref::registry::{by_name, ExampleSize};
use liga_ref::rng::SeededRng;
use liga_ref::target_assign::{
    assign, gt_from_tensors, iou_axis_aligned, match_iou, nearest_bev_rect, GtBox, Matching,
    TargetAssignParams, ROTATED_PREFILTER_GAP,
};
use liga_ref::tensor::TensorMap;
use ndarray::{Array2, Array3, ArrayD, Ix2, Ix3, Ix5};

// ---------------------------------------------------------------- anchors

#[test]
fn anchor_grids_are_the_profiles_bev_grids() {
    for profile in Profile::ALL {
        let p = AnchorParams::for_profile(profile);
        let a = generate(&p).unwrap();
        let [n_y, n_x] = bev_grid(profile);
        assert_eq!(a.shape(), &[n_y, n_x, 3, 2, 7]);
        assert_eq!(
            ForegroundMaskParams::for_profile(profile).grid,
            vec![n_y, n_x]
        );
        // Classes: car centre −1.78 + 1.56/2, pedestrian and cyclist −0.6 + 1.73/2.
        assert_eq!(a[[0, 0, 0, 0, 2]], -1.78 + 1.56 / 2.0);
        assert_eq!(a[[0, 0, 1, 0, 2]], -0.6 + 1.73 / 2.0);
        assert_eq!(
            [a[[0, 0, 2, 1, 3]], a[[0, 0, 2, 1, 4]], a[[0, 0, 2, 1, 5]]],
            [1.76, 0.6, 1.73]
        );
    }
    // 300 × 288 × 6 and 304 × 288 × 6 anchors.
    assert_eq!(bev_grid(Profile::Paper), [300, 288]);
    assert_eq!(bev_grid(Profile::Upstream), [304, 288]);
}

#[test]
fn paper_anchors_sit_on_cell_centres_and_upstream_anchors_on_the_range_edges() {
    let a = generate(&AnchorParams::for_profile(Profile::Paper)).unwrap();
    // Hand values: x_0 = 2 + 0.5 · 0.2, y_0 = −30 + 0.5 · 0.2, rotation π/2.
    assert!((a[[0, 0, 0, 0, 0]] - 2.1).abs() < 1e-12 && (a[[0, 0, 0, 0, 1]] + 29.9).abs() < 1e-12);
    assert!(
        (a[[299, 287, 0, 0, 0]] - 59.5).abs() < 1e-12
            && (a[[299, 287, 0, 0, 1]] - 29.9).abs() < 1e-12
    );
    assert_eq!(a[[0, 0, 0, 1, 6]], core::f64::consts::FRAC_PI_2);
    let u = generate(&AnchorParams::for_profile(Profile::Upstream)).unwrap();
    assert_eq!(u[[0, 0, 0, 0, 0]], 2.0);
    assert_eq!(u[[0, 0, 0, 0, 1]], -30.4);
    assert!(
        (u[[303, 287, 0, 0, 0]] - 59.6).abs() < 1e-12
            && (u[[303, 287, 0, 0, 1]] - 30.4).abs() < 1e-12
    );
    // Stride 57.6/287 along x: x_1 − x_0 ≈ 0.2006969.
    assert!((u[[0, 1, 0, 0, 0]] - 2.0 - 57.6 / 287.0).abs() < 1e-14);
    assert_eq!(u[[0, 0, 0, 1, 6]], 1.57);
}

#[test]
fn the_flat_index_is_the_tensors_memory_order() {
    let mut p = AnchorParams::for_profile(Profile::Upstream);
    p.grid = [3, 4];
    let a = generate(&p).unwrap();
    let (flat, n_c, n_r) = anchors_from_tensor(a.view()).unwrap();
    let data = a.as_slice().unwrap();
    for iy in 0..3 {
        for ix in 0..4 {
            for c in 0..n_c {
                for r in 0..n_r {
                    let i = flat_index(4, n_c, n_r, iy, ix, c, r);
                    assert_eq!(&data[i * 7..i * 7 + 7], &flat[i].to_array());
                    assert_eq!(flat[i].x, a[[iy, ix, c, r, 0]]);
                }
            }
        }
    }
}

// ---------------------------------------------------------------- target assignment

fn bx(a: [f64; 7]) -> Box3d {
    Box3d::from_array(a)
}

#[test]
fn nearest_bev_iou_by_hand() {
    // Two 4 × 2 rectangles shifted by 1 m: I = 3 · 2 = 6, U = 16 − 6 = 10 (hand-computed).
    let a = bx([0.0, 0.0, 0.0, 4.0, 2.0, 1.0, 0.0]);
    let g = bx([1.0, 0.0, 0.0, 4.0, 2.0, 1.0, 0.0]);
    assert_eq!(
        iou_axis_aligned(&nearest_bev_rect(&a), &nearest_bev_rect(&g)),
        0.6
    );
    // Heading 1.57 swaps the dims (|1.57| >= π/4); 0.78 keeps them; 2.4 (wraps to −0.74) keeps them.
    assert_eq!(
        nearest_bev_rect(&bx([0.0, 0.0, 0.0, 4.0, 2.0, 1.0, 1.57])),
        [-1.0, -2.0, 1.0, 2.0]
    );
    assert_eq!(
        nearest_bev_rect(&bx([0.0, 0.0, 0.0, 4.0, 2.0, 1.0, 0.78])),
        [-2.0, -1.0, 2.0, 1.0]
    );
    assert_eq!(
        nearest_bev_rect(&bx([0.0, 0.0, 0.0, 4.0, 2.0, 1.0, 2.4])),
        [-2.0, -1.0, 2.0, 1.0]
    );
    // The rotated IoU of the same axis-aligned pair is the same ratio.
    assert!((match_iou(Matching::RotatedBev, &a, &g) - 0.6).abs() < 1e-15);
}

#[test]
fn the_rotated_prefilter_only_skips_disjoint_pairs() {
    // Pairs whose bounding rectangles are apart by more than the gap have zero overlap.
    let mut rng = SeededRng::new(11);
    let mut checked = 0;
    for _ in 0..4000 {
        let a = bx([
            rng.uniform(-3.0, 3.0),
            rng.uniform(-3.0, 3.0),
            0.0,
            rng.uniform(0.3, 4.0),
            rng.uniform(0.3, 2.0),
            1.0,
            rng.uniform(-3.2, 3.2),
        ]);
        let b = bx([
            rng.uniform(-3.0, 3.0),
            rng.uniform(-3.0, 3.0),
            0.0,
            rng.uniform(0.3, 4.0),
            rng.uniform(0.3, 2.0),
            1.0,
            rng.uniform(-3.2, 3.2),
        ]);
        let r = |q: &Box3d| {
            let c = q.bev_corners();
            let xs = c.map(|p| p[0]);
            let ys = c.map(|p| p[1]);
            (
                xs.iter().cloned().fold(f64::INFINITY, f64::min),
                ys.iter().cloned().fold(f64::INFINITY, f64::min),
                xs.iter().cloned().fold(f64::NEG_INFINITY, f64::max),
                ys.iter().cloned().fold(f64::NEG_INFINITY, f64::max),
            )
        };
        let (ra, rb) = (r(&a), r(&b));
        let apart = ra.2 + ROTATED_PREFILTER_GAP <= rb.0
            || rb.2 + ROTATED_PREFILTER_GAP <= ra.0
            || ra.3 + ROTATED_PREFILTER_GAP <= rb.1
            || rb.3 + ROTATED_PREFILTER_GAP <= ra.1;
        if apart {
            assert_eq!(bev_overlap(&a, &b), 0.0, "{a:?} {b:?}");
            checked += 1;
        }
    }
    assert!(checked > 500, "{checked}");
}

/// Brute force over every pair (no prefilter), straight from the spec's rule table.
fn brute_force(
    params: &TargetAssignParams,
    anchors: &[Box3d],
    n_c: usize,
    n_r: usize,
    gt: &[GtBox],
) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let n = anchors.len();
    let (mut labels, mut best, mut forced) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
    for c in 0..n_c {
        let gts: Vec<&GtBox> = gt.iter().filter(|g| g.class == c + 1).collect();
        if gts.is_empty() {
            continue;
        }
        let idx: Vec<usize> = (0..n).filter(|a| (a / n_r) % n_c == c).collect();
        let iou: Vec<Vec<f64>> = idx
            .iter()
            .map(|&a| {
                gts.iter()
                    .map(|g| match_iou(params.matching, &anchors[a], &g.bbox))
                    .collect()
            })
            .collect();
        let g_max: Vec<f64> = (0..gts.len())
            .map(|j| iou.iter().map(|r| r[j]).fold(0.0, f64::max))
            .collect();
        for (i, &a) in idx.iter().enumerate() {
            let m = iou[i].iter().cloned().fold(0.0, f64::max);
            let f = iou[i].iter().zip(&g_max).any(|(&v, &g)| g > 0.0 && v == g);
            best[a] = m;
            forced[a] = if f { 1.0 } else { 0.0 };
            labels[a] = if f || m >= params.matched[c] {
                (c + 1) as f64
            } else if m < params.unmatched[c] {
                0.0
            } else {
                -1.0
            };
        }
    }
    (labels, best, forced)
}

#[test]
fn assignment_equals_the_brute_force_rule_on_random_scenes() {
    for profile in Profile::ALL {
        let params = TargetAssignParams::for_profile(profile);
        let op = by_name("target-assign").unwrap();
        for seed in 0..4 {
            let ex = op
                .example_inputs(&op.default_params(profile), ExampleSize::Toy, seed, false)
                .unwrap();
            let anchors = ex["anchors"].clone().into_dimensionality::<Ix5>().unwrap();
            let (flat, n_c, n_r) = anchors_from_tensor(anchors.view()).unwrap();
            let boxes = ex["gt_boxes"].clone().into_dimensionality::<Ix3>().unwrap();
            let classes = ex["gt_classes"]
                .clone()
                .into_dimensionality::<Ix2>()
                .unwrap();
            let gt = gt_from_tensors(boxes.view(), classes.view(), n_c).unwrap();
            let out = assign(&params, &flat, n_c, n_r, &gt).unwrap();
            let (labels, best, forced) = brute_force(&params, &flat, n_c, n_r, &gt[0]);
            assert_eq!(out.labels.row(0).to_vec(), labels, "{profile} seed {seed}");
            assert_eq!(out.max_iou.row(0).to_vec(), best);
            assert_eq!(out.forced.row(0).to_vec(), forced);
            assert!(
                labels.iter().any(|&l| l > 0.0),
                "{profile} seed {seed}: no positive"
            );
        }
    }
}

fn one_cell_anchors() -> Vec<Box3d> {
    // One cell, three classes × one rotation: car 4 × 2, two dyadic small classes far away.
    vec![
        bx([0.0, 0.0, -1.0, 4.0, 2.0, 1.5, 0.0]),
        bx([50.0, 0.0, 0.0, 1.0, 0.5, 1.75, 0.0]),
        bx([60.0, 0.0, 0.0, 2.0, 0.5, 1.75, 0.0]),
    ]
}

#[test]
fn thresholds_are_inclusive_for_positives_and_strict_for_negatives() {
    let p = TargetAssignParams::for_profile(Profile::Upstream);
    // IoU 0.6 exactly (shift 1 m) is positive; a second, far car makes the first car's
    // anchor not forced by it... the single anchor is forced anyway, so use two anchors.
    let mut anchors = one_cell_anchors();
    anchors.extend(
        one_cell_anchors()
            .iter()
            .map(|a| bx([a.x + 1.0, a.y, a.z, a.dx, a.dy, a.dz, a.heading])),
    );
    // Car 4 × 2 at x = 1: IoU 1 with anchor 3 (forced), 0.6 with anchor 0 (threshold).
    let car = GtBox {
        row: 0,
        bbox: bx([1.0, 0.0, -1.0, 4.0, 2.0, 1.5, 0.0]),
        class: 1,
    };
    let out = assign(&p, &anchors, 3, 1, &[vec![car]]).unwrap();
    assert_eq!(out.max_iou[[0, 0]], 0.6);
    assert_eq!(out.labels[[0, 0]], 1.0);
    assert_eq!(out.forced[[0, 0]], 0.0);
    let mut q = p.clone();
    q.matched[0] = 0.6 + 1e-12;
    q.unmatched[0] = 0.6;
    let out = assign(&q, &anchors, 3, 1, &[vec![car]]).unwrap();
    assert_eq!(out.labels[[0, 0]], -1.0, "IoU = unmatched is not negative");
}

#[test]
fn assignment_errors_name_the_tensor_and_index() {
    let p = TargetAssignParams::for_profile(Profile::Upstream);
    let check = |boxes: Array3<f64>, classes: Array2<f64>, want: &str| {
        let err = gt_from_tensors(boxes.view(), classes.view(), 3)
            .unwrap_err()
            .to_string();
        assert!(err.contains(want), "{err} lacks {want}");
    };
    let mut b = Array3::zeros((1, 2, 7));
    let row = [5.0, 0.0, -1.0, 3.9, 1.6, 1.5, 0.0];
    for k in 0..7 {
        b[[0, 0, k]] = row[k];
        b[[0, 1, k]] = row[k];
    }
    let mut c = Array2::from_elem((1, 2), 1.0);
    c[[0, 1]] = 4.0;
    check(b.clone(), c.clone(), "gt_classes[0, 1]");
    c[[0, 1]] = 0.0;
    check(b.clone(), c.clone(), "gt_classes[0, 1]"); // class 0 on a non-zero row
    c[[0, 1]] = 1.0;
    b[[0, 1, 3]] = 0.0;
    check(b.clone(), c.clone(), "gt_boxes[0, 1].dx");
    b[[0, 1, 3]] = f64::NAN;
    check(b.clone(), c.clone(), "gt_boxes");
    let mut q = p.clone();
    q.unmatched[2] = 0.9;
    let err = assign(&q, &one_cell_anchors(), 3, 1, &[vec![]])
        .unwrap_err()
        .to_string();
    assert!(err.contains("unmatched[2]"), "{err}");
    q = p.clone();
    q.matched.pop();
    let err = assign(&q, &one_cell_anchors(), 3, 1, &[vec![]])
        .unwrap_err()
        .to_string();
    assert!(err.contains("matched"), "{err}");
    let mut t = TensorMap::new();
    t.insert(
        "anchors".into(),
        ArrayD::zeros(ndarray::IxDyn(&[1, 1, 3, 1, 7])),
    );
    t.insert("gt_boxes".into(), ArrayD::zeros(ndarray::IxDyn(&[1, 1, 7])));
    t.insert("gt_classes".into(), ArrayD::zeros(ndarray::IxDyn(&[1, 1])));
    let op = by_name("target-assign").unwrap();
    let err = op
        .run(&op.default_params(Profile::Paper), &t, "test")
        .unwrap_err()
        .to_string();
    assert!(err.contains("anchors[0, 0, 0, 0]"), "{err}");
}

// ---------------------------------------------------------------- det-loss: values

#[test]
fn focal_terms_by_hand() {
    let ln2 = core::f64::consts::LN_2;
    // x = 0: p = 1/2, −log p = ln 2.
    let (f1, g1) = focal(0.0, true, 0.25, 2.0);
    let (f0, g0) = focal(0.0, false, 0.25, 2.0);
    assert!((f1 - 0.25 * 0.25 * ln2).abs() < 1e-16);
    assert!((f0 - 0.75 * 0.25 * ln2).abs() < 1e-16);
    assert!((g1 + 0.0625 * (ln2 + 0.5)).abs() < 1e-16); // −0.0746
    assert!((g0 - 0.1875 * (ln2 + 0.5)).abs() < 1e-16); // 0.2237
                                                        // Saturated logits stay exact: FL(−800, 1) = 0.25 · 800, FL(800, 0) = 0.75 · 800.
    assert_eq!(focal(-800.0, true, 0.25, 2.0).0, 200.0);
    assert_eq!(focal(800.0, false, 0.25, 2.0).0, 600.0);
    assert_eq!(focal(-800.0, true, 0.25, 2.0).1, -0.25);
    assert_eq!(focal(800.0, true, 0.25, 2.0), (0.0, 0.0));
    // γ = 0, α = 0.5: half the binary cross-entropy; derivative (p − z)/2.
    let (f, g) = focal(1.3, true, 0.5, 0.0);
    let p = 1.0 / (1.0 + (-1.3f64).exp());
    assert!((f + 0.5 * p.ln()).abs() < 1e-15 && (g - 0.5 * (p - 1.0)).abs() < 1e-15);
}

#[test]
fn regression_penalties_and_direction_bins_at_their_decision_points() {
    let sl1 = RegLoss::SmoothL1 {
        beta: UPSTREAM_BETA,
    };
    assert_eq!(reg_penalty(sl1, UPSTREAM_BETA), (0.5 * UPSTREAM_BETA, 1.0));
    assert_eq!(reg_penalty(sl1, -UPSTREAM_BETA).1, -1.0);
    assert_eq!(reg_penalty(sl1, 0.0), (0.0, 0.0));
    assert_eq!(reg_penalty(RegLoss::L1, 0.0), (0.0, 0.0));
    assert_eq!(reg_penalty(RegLoss::L1, -0.25), (0.25, -1.0));
    let off = UPSTREAM_DIR_OFFSET;
    let pi = core::f64::consts::PI;
    assert_eq!(direction_bin(off, off), 0); // v = 0
    assert_eq!(direction_bin(off - 1e-12, off), 1); // v just below 2π
    assert_eq!(direction_bin(off + pi + 1e-9, off), 1);
    assert_eq!(direction_bin(off + pi - 1e-9, off), 0);
    assert_eq!(direction_bin(0.0, 0.0), 0);
    assert_eq!(direction_bin(-0.1 + 2.0 * pi, 0.0), 1);
}

/// One sample, two anchors: a positive car and a negative; values by hand.
#[test]
fn normalisers_by_hand() {
    let anchors = one_cell_anchors();
    let n_a = anchors.len();
    for profile in Profile::ALL {
        let p = DetLossParams::for_profile(profile);
        // Two samples: 3 and 1 positives of a 3-anchor cell repeated 3 times (9 anchors).
        let mut a9 = Vec::new();
        for k in 0..3 {
            a9.extend(
                anchors
                    .iter()
                    .map(|a| bx([a.x + 10.0 * k as f64, a.y, a.z, a.dx, a.dy, a.dz, a.heading])),
            );
        }
        let mut labels = Array2::zeros((2, 9));
        for a in [0, 3, 6] {
            labels[[0, a]] = 1.0;
        }
        labels[[1, 0]] = 1.0;
        let zeros3 = Array3::zeros((2, 9, 3));
        let zeros7 = Array3::zeros((2, 9, 7));
        let zeros2 = Array3::zeros((2, 9, 2));
        let x = DetLossInputs {
            cls_logits: zeros3.view(),
            box_codes: zeros7.view(),
            dir_logits: zeros2.view(),
            anchors: &a9,
            labels: labels.view(),
            box_targets: zeros7.view(),
        };
        let f = forward(&p, &x).unwrap();
        assert_eq!(f.num_pos, vec![3, 1]);
        let (n_cls, n_reg) = f.normalisers;
        match profile {
            Profile::Paper => assert_eq!((n_cls, n_reg), (4.0, 4.0)),
            // P = 2: (2 + 10) · 2 and max(2, 10) · 2.
            Profile::Upstream => assert_eq!((n_cls, n_reg), (24.0, 20.0)),
        }
        // All logits 0, codes = targets: L_reg^L1 = 0, L_reg^IoU = 0 (IoU 1), L_dir = 4 ln 2 / n_reg,
        // L_cls = (4 · FL(0,1) + 14 · FL(0,0)) / n_cls (18 logits of the 4 positives and 2 negatives… counted below).
        let ln2 = core::f64::consts::LN_2;
        assert_eq!(f.l_reg_l1, 0.0);
        assert_eq!(f.l_reg_iou, 0.0);
        assert!((f.l_dir - 4.0 * ln2 / n_reg).abs() < 1e-15);
        let n_neg_logits = (2 * 9 * 3 - 4) as f64;
        let want = (4.0 * 0.0625 * ln2 + n_neg_logits * 0.1875 * ln2) / n_cls;
        assert!((f.l_cls - want).abs() < 1e-14, "{} vs {want}", f.l_cls);
        let w = p.weights;
        assert!(
            (f.l_det
                - (w.cls * f.l_cls
                    + w.reg_l1 * f.l_reg_l1
                    + w.reg_iou * f.l_reg_iou
                    + w.dir * f.l_dir))
                .abs()
                < 1e-15
        );
        let _ = n_a;
    }
}

// ---------------------------------------------------------------- det-loss: gradients

struct Example {
    cls: Array3<f64>,
    codes: Array3<f64>,
    dir: Array3<f64>,
    anchors: Vec<Box3d>,
    labels: Array2<f64>,
    targets: Array3<f64>,
}

fn example(profile: Profile, seed: u64) -> Example {
    let op = by_name("det-loss").unwrap();
    let ex = op
        .example_inputs(&op.default_params(profile), ExampleSize::Toy, seed, false)
        .unwrap();
    let get3 = |n: &str| ex[n].clone().into_dimensionality::<Ix3>().unwrap();
    let anchors = ex["anchors"].clone().into_dimensionality::<Ix5>().unwrap();
    Example {
        cls: get3("cls_logits"),
        codes: get3("box_codes"),
        dir: get3("dir_logits"),
        anchors: anchors_from_tensor(anchors.view()).unwrap().0,
        labels: ex["labels"].clone().into_dimensionality::<Ix2>().unwrap(),
        targets: get3("box_targets"),
    }
}

fn unflatten(e: &Example, v: &[f64]) -> (Array3<f64>, Array3<f64>, Array3<f64>) {
    let (n1, n2) = (e.cls.len(), e.codes.len());
    (
        Array3::from_shape_vec(e.cls.dim(), v[..n1].to_vec()).unwrap(),
        Array3::from_shape_vec(e.codes.dim(), v[n1..n1 + n2].to_vec()).unwrap(),
        Array3::from_shape_vec(e.dir.dim(), v[n1 + n2..].to_vec()).unwrap(),
    )
}

fn outputs(p: &DetLossParams, e: &Example, v: &[f64]) -> Vec<f64> {
    let (c, b, d) = unflatten(e, v);
    let f = forward(
        p,
        &DetLossInputs {
            cls_logits: c.view(),
            box_codes: b.view(),
            dir_logits: d.view(),
            anchors: &e.anchors,
            labels: e.labels.view(),
            box_targets: e.targets.view(),
        },
    )
    .unwrap();
    vec![f.l_cls, f.l_reg_l1, f.l_reg_iou, f.l_dir, f.l_det]
}

fn grads(p: &DetLossParams, e: &Example, v: &[f64], seeds: [f64; 5]) -> Vec<f64> {
    let (c, b, d) = unflatten(e, v);
    let x = DetLossInputs {
        cls_logits: c.view(),
        box_codes: b.view(),
        dir_logits: d.view(),
        anchors: &e.anchors,
        labels: e.labels.view(),
        box_targets: e.targets.view(),
    };
    let cot = DetLossCotangents {
        d_l_cls: seeds[0],
        d_l_reg_l1: seeds[1],
        d_l_reg_iou: seeds[2],
        d_l_dir: seeds[3],
        d_l_det: seeds[4],
    };
    let g = backward(p, &x, &cot).unwrap();
    g.d_cls_logits
        .iter()
        .chain(g.d_box_codes.iter())
        .chain(g.d_dir_logits.iter())
        .copied()
        .collect()
}

fn flat_inputs(e: &Example) -> Vec<f64> {
    e.cls
        .iter()
        .chain(e.codes.iter())
        .chain(e.dir.iter())
        .copied()
        .collect()
}

#[test]
fn det_loss_gradients_match_central_differences_in_both_profiles() {
    for profile in Profile::ALL {
        let p = DetLossParams::for_profile(profile);
        for seed in [1, 2] {
            let e = example(profile, seed);
            assert!(
                e.labels.iter().any(|&l| l > 0.0) && e.labels.iter().any(|&l| l < 0.0)
                    || e.labels.iter().any(|&l| l > 0.0)
            );
            let x = flat_inputs(&e);
            let blocks = Blocks::new(&[
                ("cls_logits", e.cls.shape()),
                ("box_codes", e.codes.shape()),
                ("dir_logits", e.dir.shape()),
            ]);
            // Each term on its own, and L_det.
            for t in 0..5 {
                let mut seeds = [0.0; 5];
                seeds[t] = 1.0;
                let analytic = grads(&p, &e, &x, seeds);
                let label = format!("{profile} seed {seed} term {t}");
                check_gradient(
                    &label,
                    |v| outputs(&p, &e, v)[t],
                    &x,
                    &analytic,
                    &blocks,
                    &FiniteDifference::default(),
                )
                .unwrap_or_else(|f| panic!("{f}"));
            }
        }
    }
}

#[test]
fn det_loss_backward_is_the_adjoint_of_its_linearisation() {
    for profile in Profile::ALL {
        let p = DetLossParams::for_profile(profile);
        let e = example(profile, 3);
        let x = flat_inputs(&e);
        let mut rng = SeededRng::new(17);
        let u = rng.uniform_vec(x.len(), -1.0, 1.0);
        let v = [0.3, -0.7, 1.1, 0.4, 0.9];
        let j_u = jvp_by_central_difference(|y| outputs(&p, &e, y), &x, &u, 1e-6);
        let jt_v = grads(&p, &e, &x, v);
        check_adjoint(
            &format!("det-loss {profile}"),
            &j_u,
            &v,
            &u,
            &jt_v,
            Tolerance::new(1e-8, 1e-6),
        )
        .unwrap_or_else(|f| panic!("{f}"));
        assert!(dot(&u, &jt_v).abs() > 1e-3);
    }
}

#[test]
fn ignored_anchors_and_negatives_get_no_regression_gradient() {
    for profile in Profile::ALL {
        let p = DetLossParams::for_profile(profile);
        let e = example(profile, 4);
        let g = grads(&p, &e, &flat_inputs(&e), [0.0, 0.0, 0.0, 0.0, 1.0]);
        let (dc, db, dd) = unflatten(&e, &g);
        for b in 0..e.labels.nrows() {
            for a in 0..e.labels.ncols() {
                let l = e.labels[[b, a]];
                if l < 0.0 {
                    assert!(dc.slice(ndarray::s![b, a, ..]).iter().all(|&v| v == 0.0));
                }
                if l <= 0.0 {
                    assert!(db.slice(ndarray::s![b, a, ..]).iter().all(|&v| v == 0.0));
                    assert!(dd.slice(ndarray::s![b, a, ..]).iter().all(|&v| v == 0.0));
                }
            }
        }
    }
}

#[test]
fn det_loss_errors_name_the_tensor_and_index() {
    let op = by_name("det-loss").unwrap();
    let params = op.default_params(Profile::Upstream);
    let ex = op
        .example_inputs(&params, ExampleSize::Toy, 1, true)
        .unwrap();
    let run = |m: &TensorMap| op.run(&params, m, "test").unwrap_err().to_string();
    let mut m = ex.clone();
    m.get_mut("labels").unwrap()[[0, 3]] = 0.5;
    assert!(run(&m).contains("labels[0, 3]"));
    let mut m = ex.clone();
    m.get_mut("labels").unwrap()[[0, 5]] = 4.0;
    assert!(run(&m).contains("labels[0, 5]"));
    let mut m = ex.clone();
    m.get_mut("cls_logits").unwrap()[[0, 7, 2]] = f64::NAN;
    let err = run(&m);
    assert!(
        err.contains("cls_logits") && err.contains("[0, 7, 2]"),
        "{err}"
    );
    let mut m = ex.clone();
    let bad = ArrayD::zeros(ndarray::IxDyn(&[1, ex["cls_logits"].shape()[1], 2]));
    m.insert("cls_logits".into(), bad);
    assert!(run(&m).contains("cls_logits"), "{}", run(&m)); // K = 2 but the anchors have 3 classes
    let mut m = ex.clone();
    m.remove("d_l_dir");
    assert!(run(&m).contains("d_l_dir"));
    // A positive whose predicted size overflows on decoding.
    let labels = ex["labels"].clone().into_dimensionality::<Ix2>().unwrap();
    let a = (0..labels.ncols()).find(|&a| labels[[0, a]] > 0.0).unwrap();
    let mut m = ex.clone();
    m.get_mut("box_codes").unwrap()[[0, a, 3]] = 800.0;
    assert!(
        run(&m).contains(&format!("box_codes[0, {a}]")),
        "{}",
        run(&m)
    );
}
