//! The sizes: the full KITTI evaluation (3 classes x 3 metrics x 3 difficulties
//! x 2 overlap sets, R40 and R11 from the same curves) at KITTI-val scale — 3,769 frames,
//! ~18,000 GT objects, ~50,000 scored detections, synthetic data generated here by the
//! registry's generator — and the per-class NMS of 4,096 candidate boxes (3 classes).
//! Run with `cargo bench --bench oracle -- --sample-size 10 eval`.

use criterion::Criterion;
use liga_ref::eval::kitti_eval::op::synthetic_frames;
use liga_ref::eval::kitti_eval::{evaluate, EvalParams};
use liga_ref::eval::nms::op::clustered_boxes;
use liga_ref::eval::nms::{nms_bev, NmsParams};
use liga_ref::profile::Profile;
use liga_ref::rng::SeededRng;
use std::hint::black_box;
use std::time::Duration;

pub fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("eval_issue_sizes");
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(20))
        .warm_up_time(Duration::from_secs(1));

    let frames = synthetic_frames(&mut SeededRng::new(1), 3769, 4.8, 13.3);
    let gt: usize = frames.iter().map(|f| f.gt.len()).sum();
    let det: usize = frames.iter().map(|f| f.det.len()).sum();
    eprintln!(
        "kitti-val scale: {} frames, {gt} GT, {det} detections",
        frames.len()
    );
    let p = EvalParams::for_profile(Profile::Upstream);
    group.bench_function("kitti_eval_3769_frames_3_classes_3_metrics", |b| {
        b.iter(|| black_box(evaluate(&p, &frames).unwrap()))
    });

    let np = NmsParams::for_profile(Profile::Upstream);
    let (boxes, scores) = clustered_boxes(&mut SeededRng::new(2), 4096, 3);
    group.bench_function("nms_bev_4096_boxes_3_classes", |b| {
        b.iter(|| black_box(nms_bev(&np, &boxes, &scores, 3).unwrap()))
    });
    let one: Vec<f64> = (0..4096).map(|i| scores[i * 3]).collect();
    group.bench_function("nms_bev_4096_boxes_1_class", |b| {
        b.iter(|| black_box(nms_bev(&np, &boxes, &one, 1).unwrap()))
    });
    group.finish();
}
