//! Eq. 2 at the paper's size: V_st (1, 32, 72, 80, 312), F_sem (1, 32, 80, 312),
//! P_st (1, 288, 320, 1248), voxel grid 288 × 304 × 20 (upstream) or 300 × 20 × 288
//! (paper); KITTI calibration. Single-threaded f64.
//! Run with `cargo bench --bench oracle -- --sample-size 10 voxel_resample`; peak memory with
//! `/usr/bin/time -v target/release/examples/voxel_resample_paper_size`.

use criterion::Criterion;
use liga_ref::profile::Profile;
use liga_ref::registry::{ExampleSize, Op};
use liga_ref::voxel_resample::op::VoxelResampleOp;
use liga_ref::voxel_resample::{backward, forward, VoxelResampleParams};
use ndarray::{Ix3, Ix4, Ix5};
use std::hint::black_box;
use std::time::Duration;

pub fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("voxel_resample_paper_size");
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(20))
        .warm_up_time(Duration::from_secs(2));
    for profile in Profile::ALL {
        let params = VoxelResampleParams::for_profile(profile);
        let json = serde_json::to_value(params).unwrap();
        let inputs = VoxelResampleOp
            .example_inputs(&json, ExampleSize::Paper, 1, true)
            .unwrap();
        let v_st = inputs["stereo_volume"]
            .clone()
            .into_dimensionality::<Ix5>()
            .unwrap();
        let f_sem = inputs["semantic_feature"]
            .clone()
            .into_dimensionality::<Ix4>()
            .unwrap();
        let p_st = inputs["depth_probability"]
            .clone()
            .into_dimensionality::<Ix4>()
            .unwrap();
        let proj = inputs["projection"]
            .clone()
            .into_dimensionality::<Ix3>()
            .unwrap();
        let g = inputs["d_volume_3d"]
            .clone()
            .into_dimensionality::<Ix5>()
            .unwrap();
        drop(inputs);
        group.bench_function(format!("forward_{profile}"), |b| {
            b.iter(|| {
                black_box(
                    forward(v_st.view(), f_sem.view(), p_st.view(), proj.view(), &params).unwrap(),
                )
            })
        });
        group.bench_function(format!("backward_{profile}"), |b| {
            b.iter(|| {
                black_box(
                    backward(
                        v_st.view(),
                        f_sem.view(),
                        p_st.view(),
                        proj.view(),
                        &params,
                        g.view(),
                    )
                    .unwrap(),
                )
            })
        });
    }
    group.finish();
}
