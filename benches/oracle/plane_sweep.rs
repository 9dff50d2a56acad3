//! Eq. 1 at the paper's size: N = 1, C = 32, image 320 × 1248, D = 72 levels.
//!
//! Upstream profile: full-resolution features, k = 4 (volume (1, 64, 72, 80, 312),
//! 0.92 GB of f64). Paper profile: stride-4 features (80 × 312), k = 1, same volume.
//! `forward` allocates its output; `forward_into` overwrites a reused buffer, which saves
//! the first touch of 0.92 GB of fresh memory.
//! Run with `cargo bench --bench oracle -- plane_sweep`; figures are reported in the README.

use criterion::Criterion;
use liga_ref::plane_sweep::op::PlaneSweepOp;
use liga_ref::plane_sweep::{backward, forward, forward_into, PlaneSweepParams};
use liga_ref::profile::Profile;
use liga_ref::registry::{ExampleSize, Op};
use ndarray::{Ix1, Ix4, Ix5};
use std::hint::black_box;
use std::time::Duration;

pub fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("plane_sweep_paper_size");
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(20))
        .warm_up_time(Duration::from_secs(2));
    for profile in Profile::ALL {
        let params = PlaneSweepParams::for_profile(profile);
        let json = serde_json::to_value(params).unwrap();
        let inputs = PlaneSweepOp
            .example_inputs(&json, ExampleSize::Paper, 1, true)
            .unwrap();
        let left = inputs["feat_left"]
            .clone()
            .into_dimensionality::<Ix4>()
            .unwrap();
        let right = inputs["feat_right"]
            .clone()
            .into_dimensionality::<Ix4>()
            .unwrap();
        let fl = inputs["focal_baseline"]
            .clone()
            .into_dimensionality::<Ix1>()
            .unwrap();
        let d_volume = inputs["d_volume"]
            .clone()
            .into_dimensionality::<Ix5>()
            .unwrap();
        group.bench_function(format!("forward_{profile}"), |b| {
            b.iter(|| black_box(forward(left.view(), right.view(), fl.view(), &params).unwrap()))
        });
        let mut buffer = forward(left.view(), right.view(), fl.view(), &params).unwrap();
        group.bench_function(format!("forward_into_reused_buffer_{profile}"), |b| {
            b.iter(|| {
                forward_into(
                    left.view(),
                    right.view(),
                    fl.view(),
                    &params,
                    black_box(buffer.view_mut()),
                )
                .unwrap()
            })
        });
        drop(buffer);
        group.bench_function(format!("backward_{profile}"), |b| {
            b.iter(|| {
                black_box(
                    backward(
                        left.view(),
                        right.view(),
                        fl.view(),
                        &params,
                        d_volume.view(),
                    )
                    .unwrap(),
                )
            })
        });
    }
    group.finish();
}
