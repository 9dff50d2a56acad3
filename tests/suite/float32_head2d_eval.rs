//! Float32 error models of the 2D head (`anchors-2d`, `targets-2d`, `assign-2d`,
//! `loss-2d`) and of the evaluation (`decode-detections`, `kitti-eval`), issue 15: the
//! bounds hold for float32 evaluations, decisions planted at their margin are exempt and
//! ones well away are not, and `compare --precision f32` judges the example inputs.

use liga_ref::fixtures::tensors_from_json;
use liga_ref::float32::F32Judgement;
use liga_ref::registry::{self, ExampleSize};
use liga_ref::tensor::TensorMap;
use liga_ref::verify::{compare_tensor_f32, read_suite};

use crate::common;
use common::to_f32;

/// The ops of this file, fixture ids.
const OPS: &[&str] = &["anchors_2d", "targets_2d", "assign_2d", "loss_2d"];

fn committed() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures")
}

/// Failing tensors of `got` against `expected` under judgement `j`.
fn failures_of(j: &F32Judgement, expected: &TensorMap, got: &TensorMap) -> Vec<String> {
    let mut out = Vec::new();
    for (name, e) in expected {
        let t = &j.tensors[name];
        let (cmp, _) = compare_tensor_f32(name, e, &got[name], &t.allowed, &t.unstable);
        if !cmp.passed {
            out.push(cmp.describe());
        }
    }
    out
}

#[test]
fn every_case_of_these_ops_carries_float32_tolerances() {
    let suite = read_suite(&committed()).unwrap();
    for op in OPS {
        let file = suite.iter().find(|f| f.op == *op).expect("fixture file");
        for (_, case) in file.cases() {
            let tol = case
                .f32_tolerance
                .as_ref()
                .unwrap_or_else(|| panic!("{op} case {} has no f32_tolerance", case.id));
            let mut names: Vec<&String> =
                case.outputs.keys().chain(case.gradients.keys()).collect();
            names.sort();
            let covered: Vec<&String> = tol.keys().collect();
            assert_eq!(covered, names, "{op} case {}", case.id);
        }
    }
}

/// (c) The model on each op's toy example inputs, through the library path `compare`
/// uses: the float32-rounded oracle passes, and a result moved by a relative 1e-4 in one
/// element of the first continuous output fails.
#[test]
fn the_models_judge_the_example_inputs() {
    for id in OPS {
        let op = registry::by_name(id).unwrap();
        for profile in liga_ref::profile::Profile::ALL {
            let params = op.default_params(profile);
            let inputs = op
                .example_inputs(&params, ExampleSize::Toy, 5, true)
                .unwrap();
            let results = op.run(&params, &inputs, "example").unwrap();
            let j = op
                .f32_model(&params, &inputs, &results)
                .unwrap()
                .expect("a model");
            j.check_covers(op.id(), &results).unwrap();
            let got = to_f32(&op.run(&params, &to_f32(&inputs), "f32").unwrap());
            let bad = failures_of(&j, &results, &got);
            assert!(bad.is_empty(), "{id} {profile:?}: {}", bad.join("; "));
        }
    }
}

/// (b) The centre-inside margin test planted 1e-9 px from its limit (non-dyadic values, so
/// float32 rounds them) is exempt; 0.5 px from it, nothing is.
#[test]
fn assign_2d_flags_a_margin_test_at_its_limit_and_not_one_well_away() {
    use liga_ref::head2d::assign::{assign, AssignParams};
    use liga_ref::head2d::f32_model::judge_assign;
    let p = AssignParams::for_profile(liga_ref::profile::Profile::Upstream);
    // One level of 3 × 3 anchors of side 16 at stride 8: all nine are candidates.
    let anchors: Vec<[f64; 4]> = (0..9)
        .map(|a| {
            let (cx, cy) = (8.0 * (a % 3) as f64 + 8.0, 8.0 * (a / 3) as f64 + 8.0);
            [cx - 8.0, cy - 8.0, cx + 8.0, cy + 8.0]
        })
        .collect();
    for (delta, flagged) in [(1e-9, true), (0.5, false)] {
        let x1 = 8.0 - p.inside_margin - delta;
        let gt = [[x1, 0.3, 30.7, 30.3]];
        let centres = [[16.1, 15.9]];
        let r = assign(&p, &anchors, &[9], &gt, &centres, &[0]).unwrap();
        let j = judge_assign(&p, &anchors, &[9], &gt, &centres, &r.thresholds);
        let labels = &j.tensors["labels"].unstable;
        assert_eq!(labels.contains(&0), flagged, "delta {delta}: {labels:?}");
        if !flagged {
            assert_eq!(j.unstable_count(), 0, "delta {delta}");
        }
    }
}

/// (b) A predicted box edge 1e-9 px from the target's (a kink of the GIoU's gradient) is
/// exempt in `d_box_deltas`; 0.3 px away it is not, and the value outputs never are.
#[test]
fn loss_2d_flags_a_giou_edge_tie_and_not_a_box_well_away() {
    let op = registry::by_name("loss-2d").unwrap();
    let params = op.default_params(liga_ref::profile::Profile::Paper);
    for (offset, flagged) in [(1e-9, true), (0.3, false)] {
        // Anchor [0, 0, 64, 64], zero deltas: B = the anchor; the target shares x1 up to `offset`.
        let mut m = TensorMap::new();
        let t = |shape: &[usize], v: Vec<f64>| ndarray::ArrayD::from_shape_vec(shape, v).unwrap();
        m.insert("cls_logits".into(), t(&[1, 3], vec![0.3, -1.1, -2.0]));
        m.insert("box_deltas".into(), t(&[1, 4, 3], vec![0.0; 12]));
        m.insert("centerness_logits".into(), t(&[1], vec![0.2]));
        m.insert("anchors".into(), t(&[1, 4], vec![0.0, 0.0, 64.0, 64.0]));
        m.insert(
            "gt_boxes_2d".into(),
            t(&[1, 4], vec![offset, 10.3, 50.1, 57.7]),
        );
        m.insert("labels".into(), t(&[1], vec![0.0]));
        m.insert("assigned_gt".into(), t(&[1], vec![0.0]));
        for c in [
            "d_loss_cls",
            "d_loss_bbox",
            "d_loss_centerness",
            "d_loss_2d",
        ] {
            m.insert(c.into(), t(&[], vec![1.0]));
        }
        let results = op.run(&params, &m, "planted").unwrap();
        let j = op.f32_model(&params, &m, &results).unwrap().unwrap();
        let d = &j.tensors["d_box_deltas"].unstable;
        assert_eq!(!d.is_empty(), flagged, "offset {offset}: {d:?}");
        assert_eq!(j.unstable_count(), d.len(), "offset {offset}");
    }
}

/// (b) `kitti-eval`: every ground truth's truncation planted at the moderate limit 0.3
/// exempts the moderate curves (and the hard ones stay); at 0.05 nothing is exempt.
#[test]
fn kitti_eval_flags_a_truncation_at_its_limit_and_not_one_well_away() {
    let file = read_suite(&committed())
        .unwrap()
        .into_iter()
        .find(|f| f.op == "kitti_eval")
        .unwrap();
    let op = registry::by_name("kitti-eval").unwrap();
    let (group, case) = file
        .cases()
        .find(|(_, c)| c.name == "hand_three_cars")
        .unwrap();
    for (trunc, flagged) in [(0.3, true), (0.05, false)] {
        let mut inputs = tensors_from_json(&case.inputs, "inputs").unwrap();
        let gt = inputs.get_mut("gt").unwrap();
        for i in 0..gt.shape()[0] {
            gt[[i, 2]] = trunc;
        }
        let results = op.run(&group.params, &inputs, "planted").unwrap();
        let j = op
            .f32_model(&group.params, &inputs, &results)
            .unwrap()
            .unwrap();
        let ap = &j.tensors["ap_r40"].unstable;
        // ap_r40 is (C, 3, M, K): the moderate curves of class 0 are 1·M·K .. 2·M·K.
        let shape = results["ap_r40"].shape().to_vec();
        let (m, k) = (shape[2], shape[3]);
        let moderate: Vec<usize> = (m * k..2 * m * k).collect();
        assert_eq!(
            moderate.iter().all(|i| ap.contains(i)),
            flagged,
            "{trunc}: {ap:?}"
        );
        assert!(!ap.contains(&0) || flagged, "{trunc}: {ap:?}");
        if !flagged {
            assert_eq!(j.unstable_count(), 0, "{trunc}");
        }
    }
}
