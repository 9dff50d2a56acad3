//! The sizes: a 1000 x 1000 pairwise rotated-IoU matrix of boxes in a 20 m square
//! (upstream profile; issue 14's size) and one over the detection range, and
//! the IoU loss (Eq. S2) forward + backward for 10 000 positive pairs, with and without
//! the upstream-style finite-difference output (which costs 14 extra IoUs per pair).
//! Inputs are the registry's paper-sized examples (`liga-ref inputs ... --size paper`).
//! Run with `cargo bench --bench oracle -- --sample-size 10 iou3d`.

use criterion::Criterion;
use liga_ref::boxes::{boxes_from_rows, Box3d};
use liga_ref::iou3d::op::{random_overlapping_pair, Iou3dPairwiseOp};
use liga_ref::iou3d::{iou_pair, iou_pair_backward, iou_pairwise, Iou3dParams};
use liga_ref::iou_loss::op::IouLossOp;
use liga_ref::iou_loss::{backward, forward, IouLossParams};
use liga_ref::profile::Profile;
use liga_ref::registry::{ExampleSize, Op};
use liga_ref::rng::SeededRng;
use ndarray::{Ix1, Ix2};
use std::hint::black_box;
use std::time::Duration;

fn rows(inputs: &liga_ref::tensor::TensorMap, name: &str) -> Vec<Box3d> {
    let t = inputs[name].clone().into_dimensionality::<Ix2>().unwrap();
    boxes_from_rows(name, t.view()).unwrap()
}

pub fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("iou3d_issue_sizes");
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(10))
        .warm_up_time(Duration::from_secs(1));

    let profile = Profile::Upstream;
    let p = Iou3dParams::for_profile(profile);
    let json = serde_json::to_value(p).unwrap();
    // The registry's paper-size example: 1000 x 1000 car-sized boxes in a 20 m square
    // (most pairs disjoint, rejected exactly by bounding circles and separating axes).
    let inputs = Iou3dPairwiseOp
        .example_inputs(&json, ExampleSize::Paper, 1, false)
        .unwrap();
    let (sa, sb) = (rows(&inputs, "boxes_a"), rows(&inputs, "boxes_b"));
    group.bench_function("pairwise_1000x1000_20m_square_forward", |bch| {
        bch.iter(|| black_box(iou_pairwise(&p, &sa, &sb).unwrap()))
    });
    // 1000 boxes over the detection range against 1000 near them (almost all disjoint).
    let mut rng = SeededRng::new(1);
    let (a, b): (Vec<Box3d>, Vec<Box3d>) =
        (0..1000).map(|_| random_overlapping_pair(&mut rng)).unzip();
    group.bench_function("pairwise_1000x1000_detection_range_forward", |bch| {
        bch.iter(|| black_box(iou_pairwise(&p, &a, &b).unwrap()))
    });
    group.bench_function("elementwise_10000_forward_backward", |bch| {
        bch.iter(|| {
            let mut s = 0.0;
            for i in 0..10_000 {
                let (x, y) = (&a[i % 1000], &b[(i * 7) % 1000]);
                s += iou_pair(&p, x, y).iou;
                s += iou_pair_backward(&p, x, y, 1.0).0[0];
            }
            black_box(s)
        })
    });

    let lp = IouLossParams::for_profile(profile);
    let json = serde_json::to_value(lp).unwrap();
    let inputs = IouLossOp
        .example_inputs(&json, ExampleSize::Paper, 1, true)
        .unwrap();
    let deltas = inputs["deltas"]
        .clone()
        .into_dimensionality::<Ix2>()
        .unwrap();
    let anchors = rows(&inputs, "anchors");
    let gts = rows(&inputs, "gt_boxes");
    let w = inputs["weights"]
        .clone()
        .into_dimensionality::<Ix1>()
        .unwrap();
    let d = inputs["d_loss"]
        .clone()
        .into_dimensionality::<Ix1>()
        .unwrap();
    let (w, d) = (w.to_vec(), d.to_vec());
    group.bench_function("iou_loss_10000_forward_backward_with_fd", |bch| {
        bch.iter(|| {
            let f = forward(&lp, deltas.view(), &anchors, &gts, &w).unwrap();
            let g = backward(&lp, deltas.view(), &anchors, &gts, &w, &d).unwrap();
            black_box((f, g))
        })
    });
    group.finish();
}
