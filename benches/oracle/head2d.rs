//! The 2D head at the paper's size: a 320 × 1248 input, the upstream anchors on five
//! levels (80 × 312 … 5 × 20, 33 250 anchors), 20 ground-truth boxes, K = 3 classes.
//!
//! * `assign`: ATSS with the projected 3D centres (`assign-2d`).
//! * `loss_and_gradients`: `loss-2d` forward and the exact gradient with respect to the
//!   class logits, box deltas and centerness logits (the backward re-runs the forward).
//!
//! Run with `cargo bench --bench oracle -- --sample-size 10 head2d`.

use criterion::Criterion;
use liga_ref::head2d::assign::{assign, AssignParams};
use liga_ref::head2d::loss::{backward, forward, Loss2dCotangents, Loss2dInputs, Loss2dParams};
use liga_ref::head2d::op::{boxes_2d, parse_assign_inputs, Assign2dOp, Loss2dOp};
use liga_ref::profile::Profile;
use liga_ref::registry::{ExampleSize, Op};
use ndarray::Ix2;
use std::hint::black_box;
use std::time::Duration;

pub fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("head2d_paper_size");
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(10))
        .warm_up_time(Duration::from_secs(1));
    for profile in Profile::ALL {
        let ap = AssignParams::for_profile(profile);
        let json = serde_json::to_value(ap).unwrap();
        let inputs = Assign2dOp
            .example_inputs(&json, ExampleSize::Paper, 1, false)
            .unwrap();
        let x = parse_assign_inputs(&ap, &inputs, "bench").unwrap();
        eprintln!("{} anchors, {} boxes", x.anchors.len(), x.gt_boxes.len());
        group.bench_function(format!("assign_{profile}"), |b| {
            b.iter(|| {
                black_box(
                    assign(
                        &ap,
                        &x.anchors,
                        &x.num_level,
                        &x.gt_boxes,
                        &x.gt_centers,
                        &x.gt_labels,
                    )
                    .unwrap(),
                )
            })
        });

        let lp = Loss2dParams::for_profile(profile);
        let json = serde_json::to_value(lp).unwrap();
        let m = Loss2dOp
            .example_inputs(&json, ExampleSize::Paper, 1, false)
            .unwrap();
        let flat = |name: &str| m[name].iter().copied().collect::<Vec<f64>>();
        let (cls, deltas, ctr) = (
            flat("cls_logits"),
            flat("box_deltas"),
            flat("centerness_logits"),
        );
        let anchors = boxes_2d(
            "anchors",
            &m["anchors"].clone().into_dimensionality::<Ix2>().unwrap(),
        )
        .unwrap();
        let gt = boxes_2d(
            "gt_boxes_2d",
            &m["gt_boxes_2d"]
                .clone()
                .into_dimensionality::<Ix2>()
                .unwrap(),
        )
        .unwrap();
        let labels: Vec<usize> = m["labels"].iter().map(|&v| v as usize).collect();
        let assigned: Vec<Option<usize>> = m["assigned_gt"]
            .iter()
            .map(|&v| if v < 0.0 { None } else { Some(v as usize) })
            .collect();
        let x = Loss2dInputs {
            cls_logits: &cls,
            box_deltas: &deltas,
            centerness_logits: &ctr,
            anchors: &anchors,
            gt_boxes: &gt,
            labels: &labels,
            assigned_gt: &assigned,
        };
        eprintln!(
            "{} positives",
            assigned.iter().filter(|g| g.is_some()).count()
        );
        let g = Loss2dCotangents {
            d_loss_cls: 1.0,
            d_loss_bbox: 1.0,
            d_loss_centerness: 1.0,
            d_loss_2d: 0.0,
        };
        group.bench_function(format!("loss_and_gradients_{profile}"), |b| {
            b.iter(|| {
                let f = forward(&lp, &x).unwrap();
                let d = backward(&lp, &x, &g).unwrap();
                black_box((f, d))
            })
        });
    }
    group.finish();
}
