//! The sizes for the 3D head: target assignment of the profile's full anchor set
//! (paper 300 × 288 × 6 = 518 400 anchors, upstream 304 × 288 × 6 = 525 312) against 40
//! ground-truth boxes, batch 1; and `L_det` forward + all gradients on the same anchors
//! (labels and targets from that assignment). Inputs are the registry's paper-sized
//! examples (`liga-ref inputs target-assign|det-loss --size paper`).
//! Run with `cargo bench --bench oracle -- --sample-size 10 head3d`.

use criterion::Criterion;
use liga_ref::anchors::anchors_from_tensor;
use liga_ref::det_loss::op::DetLossOp;
use liga_ref::det_loss::{backward, forward, DetLossCotangents, DetLossInputs, DetLossParams};
use liga_ref::profile::Profile;
use liga_ref::registry::{ExampleSize, Op};
use liga_ref::target_assign::op::TargetAssignOp;
use liga_ref::target_assign::{assign, gt_from_tensors, TargetAssignParams};
use ndarray::{Ix2, Ix3, Ix5};
use std::hint::black_box;
use std::time::Duration;

pub fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("head3d_paper_size");
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(10))
        .warm_up_time(Duration::from_secs(1));
    for profile in Profile::ALL {
        let tp = TargetAssignParams::for_profile(profile);
        let ex = TargetAssignOp
            .example_inputs(
                &serde_json::to_value(&tp).unwrap(),
                ExampleSize::Paper,
                1,
                false,
            )
            .unwrap();
        let anchors = ex["anchors"].clone().into_dimensionality::<Ix5>().unwrap();
        let (flat, n_c, n_r) = anchors_from_tensor(anchors.view()).unwrap();
        let boxes = ex["gt_boxes"].clone().into_dimensionality::<Ix3>().unwrap();
        let classes = ex["gt_classes"]
            .clone()
            .into_dimensionality::<Ix2>()
            .unwrap();
        let gt = gt_from_tensors(boxes.view(), classes.view(), n_c).unwrap();
        group.bench_function(
            format!("target_assign_{profile}_{}_anchors_40_boxes", flat.len()),
            |b| b.iter(|| black_box(assign(&tp, &flat, n_c, n_r, &gt).unwrap())),
        );

        let dp = DetLossParams::for_profile(profile);
        let ex = DetLossOp
            .example_inputs(
                &serde_json::to_value(&dp).unwrap(),
                ExampleSize::Paper,
                1,
                true,
            )
            .unwrap();
        let get3 = |n: &str| ex[n].clone().into_dimensionality::<Ix3>().unwrap();
        let (cls, codes, dir, targets) = (
            get3("cls_logits"),
            get3("box_codes"),
            get3("dir_logits"),
            get3("box_targets"),
        );
        let labels = ex["labels"].clone().into_dimensionality::<Ix2>().unwrap();
        let x = DetLossInputs {
            cls_logits: cls.view(),
            box_codes: codes.view(),
            dir_logits: dir.view(),
            anchors: &flat,
            labels: labels.view(),
            box_targets: targets.view(),
        };
        let seeds = DetLossCotangents {
            d_l_det: 1.0,
            ..Default::default()
        };
        group.bench_function(
            format!("det_loss_{profile}_forward_and_all_gradients"),
            |b| {
                b.iter(|| {
                    let f = forward(&dp, &x).unwrap();
                    let g = backward(&dp, &x, &seeds).unwrap();
                    black_box((f.l_det, g.d_box_codes[[0, 0, 0]]))
                })
            },
        );
    }
    group.finish();
}
