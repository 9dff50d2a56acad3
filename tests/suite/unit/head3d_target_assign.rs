//! Unit tests of `liga_ref::head3d::target_assign` (src/head3d/target_assign.rs).

use liga_ref::boxes::Box3d;
use liga_ref::float32::Arithmetic;
use liga_ref::head3d::target_assign::*;
use liga_ref::profile::Profile;
use liga_ref::registry::{ExampleSize, Op};

/// Issue 20's reproducer: paper profile, paper size, seed 17. The car anchors of cells
/// (248, 100) and (248, 101) overlap box 3 in the same strip; the exact verdict is
/// that both are forced (before the certified tie, only the second was, and the
/// first was labelled −1).
#[test]
fn seed_17_forces_both_anchors_of_an_exact_strip_tie() {
    let op = op::TargetAssignOp;
    let params = op.default_params(Profile::Paper);
    let inputs = op
        .example_inputs(&params, ExampleSize::Paper, 17, false)
        .unwrap();
    let out = op.run(&params, &inputs, "seed 17").unwrap();
    let (a1, a2) = ((248 * 288 + 100) * 6, (248 * 288 + 101) * 6);
    let forced = out["forced"].view();
    let labels = out["labels"].view();
    let iou = out["max_iou"].view();
    for a in [a1, a2] {
        assert_eq!(forced[[0, a]], 1.0, "anchor {a}");
        assert_eq!(labels[[0, a]], 1.0, "anchor {a}");
    }
    assert_eq!(iou[[0, a1]].to_bits(), iou[[0, a2]].to_bits());
    // The rotated clipping alone rounds the two overlaps differently.
    let (flat, _, _) = liga_ref::anchors::anchors_from_tensor(
        inputs["anchors"].view().into_dimensionality().unwrap(),
    )
    .unwrap();
    let b = inputs["gt_boxes"].view();
    let g = Box3d::from_array(std::array::from_fn(|k| b[[0, 3, k]]));
    assert!(certified_same_overlap(&flat[a1], &flat[a2], &g));
    assert_ne!(
        iou_rotated_bev(&flat[a1], &g).to_bits(),
        iou_rotated_bev(&flat[a2], &g).to_bits()
    );
    // Both are f64-unstable: another correct implementation rounds its own way.
    let j = op.f64_model(&params, &inputs, &out).unwrap().unwrap();
    for a in [a1, a2] {
        assert!(j.tensors["forced"].unstable.contains(&a), "anchor {a}");
    }
}

#[test]
fn certified_same_overlap_needs_the_box_inside_the_common_range() {
    let a1 = Box3d::from_array([0.0, 0.0, 0.0, 4.0, 2.0, 1.5, 0.0]);
    let a2 = Box3d::from_array([0.5, 0.0, 0.0, 4.0, 2.0, 1.5, 0.0]);
    // x-extent ±0.6 around 0.25: inside [-1.5, 2]; sticks out of the strip in y.
    let inside = Box3d::from_array([0.25, 0.3, 0.0, 3.0, 1.2, 1.5, 1.3]);
    assert!(certified_same_overlap(&a1, &a2, &inside));
    // Shifted to x = 1.9: its x-extent reaches past 2 (a1's right edge).
    let out = Box3d::from_array([1.9, 0.3, 0.0, 3.0, 1.2, 1.5, 1.3]);
    assert!(!certified_same_overlap(&a1, &a2, &out));
    // Not heading 0, or different rows and columns: never certified.
    let r = Box3d::from_array([0.5, 0.0, 0.0, 4.0, 2.0, 1.5, core::f64::consts::FRAC_PI_2]);
    assert!(!certified_same_overlap(&r, &r, &inside));
    let diag = Box3d::from_array([0.5, 0.5, 0.0, 4.0, 2.0, 1.5, 0.0]);
    assert!(!certified_same_overlap(&a1, &diag, &inside));
}

/// Dyadic ties are exact in f64: the f64 judgement leaves them strict, while the same
/// tie of mathematically equal but differently computed IoUs is flagged.
#[test]
fn the_f64_judgement_keeps_dyadic_ties_and_flags_rounded_ones() {
    let mut p = TargetAssignParams::for_profile(Profile::Upstream);
    (p.matched, p.unmatched) = (vec![0.6], vec![0.45]);
    let car = |x: f64, y: f64| Box3d::from_array([x, y, -1.0, 4.0, 2.0, 1.5, 0.0]);
    let anchors = [car(2.0, -1.0), car(4.0, -1.0)];
    let judge = |g: Box3d| {
        let gt = vec![vec![GtBox {
            row: 0,
            bbox: g,
            class: 1,
        }]];
        let out = assign(&p, &anchors, 1, 1, &gt).unwrap();
        let j = f32_model::judge_in(Arithmetic::F64, &p, &anchors, 1, 1, &gt, &out);
        (out, j)
    };
    // A 2 × 2 car centred between them: IoU 4/8 with both, exactly.
    let (out, exact) = judge(Box3d::from_array([3.0, -1.0, -1.0, 2.0, 2.0, 1.5, 0.0]));
    assert_eq!(out.forced.row(0).to_vec(), vec![1.0, 1.0]);
    assert_eq!(exact.unstable_count(), 0);
    // Width 0.6 at x = 3: inside both anchors' common x-range [2, 4], so both IoUs
    // are built from the same numbers (x-edges fl(3 ± 0.3), equal y-edges and sides):
    // a stable tie although nothing is exact.
    let (out, same) = judge(Box3d::from_array([3.0, -1.0, -1.0, 0.6, 2.0, 1.5, 0.0]));
    assert_eq!(out.forced.row(0).to_vec(), vec![1.0, 1.0]);
    assert_eq!(same.unstable_count(), 0);
    // Width 2.6 at x = 3 straddles both anchors symmetrically: overlaps 4 − fl(1.7)
    // and fl(4.3) − 2 are equal mathematically but computed from different numbers.
    let (_, rounded) = judge(Box3d::from_array([3.0, -1.0, -1.0, 2.6, 2.0, 1.5, 0.0]));
    assert_eq!(rounded.tensors["forced"].unstable.len(), 2);
}
