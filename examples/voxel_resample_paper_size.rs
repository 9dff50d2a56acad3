//! One forward and one backward of Eq. 2 at the paper's size, timed, for peak-memory
//! measurements: `/usr/bin/time -v target/release/examples/voxel_resample_paper_size [paper|upstream]`.

use liga_ref::profile::Profile;
use liga_ref::registry::{ExampleSize, Op};
use liga_ref::voxel_resample::op::VoxelResampleOp;
use liga_ref::voxel_resample::{backward, forward, VoxelResampleParams};
use ndarray::{Ix3, Ix4, Ix5};
use std::time::Instant;

/// Nanoseconds this thread has run on a CPU (Linux `/proc/thread-self/schedstat`;
/// 0 elsewhere): on a shared machine, CPU time is the honest single-thread figure.
fn cpu_ns() -> u64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next().and_then(|t| t.parse().ok()))
        .unwrap_or(0)
}

/// Peak resident memory so far, MB (Linux `VmHWM`; 0 elsewhere).
fn peak_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines().find(|l| l.starts_with("VmHWM:")).and_then(|l| {
                l.split_whitespace()
                    .nth(1)
                    .and_then(|kb| kb.parse::<f64>().ok())
            })
        })
        .map_or(0.0, |kb| kb / 1024.0)
}

/// Resets the peak-memory mark to the current resident size (Linux `clear_refs` 5).
fn reset_peak() {
    let _ = std::fs::write("/proc/self/clear_refs", "5");
}

fn main() -> liga_ref::Result<()> {
    let profile =
        Profile::from_name(&std::env::args().nth(1).unwrap_or_else(|| "upstream".into()))?;
    let params = VoxelResampleParams::for_profile(profile);
    let json = serde_json::to_value(params).expect("params serialize");
    let inputs = VoxelResampleOp.example_inputs(&json, ExampleSize::Paper, 1, true)?;
    let get5 = |k: &str| {
        inputs[k]
            .clone()
            .into_dimensionality::<Ix5>()
            .expect("rank 5")
    };
    let get4 = |k: &str| {
        inputs[k]
            .clone()
            .into_dimensionality::<Ix4>()
            .expect("rank 4")
    };
    let (v_st, g) = (get5("stereo_volume"), get5("d_volume_3d"));
    let (f_sem, p_st) = (get4("semantic_feature"), get4("depth_probability"));
    let proj = inputs["projection"]
        .clone()
        .into_dimensionality::<Ix3>()
        .expect("rank 3");
    drop(inputs);
    let peak_inputs = peak_mb();
    reset_peak();
    let (t, c) = (Instant::now(), cpu_ns());
    let out = forward(v_st.view(), f_sem.view(), p_st.view(), proj.view(), &params)?;
    let (t_fwd, c_fwd) = (t.elapsed(), cpu_ns() - c);
    let valid: f64 = out.valid.iter().sum();
    let peak_forward = peak_mb();
    drop(out);
    reset_peak();
    let (t, c) = (Instant::now(), cpu_ns());
    let grads = backward(
        v_st.view(),
        f_sem.view(),
        p_st.view(),
        proj.view(),
        &params,
        g.view(),
    )?;
    let (t_bwd, c_bwd) = (t.elapsed(), cpu_ns() - c);
    let checksum: f64 = grads.d_semantic_feature.iter().sum();
    println!("peak resident memory: {peak_inputs:.0} MB while making the inputs; {peak_forward:.0} MB during forward; {:.0} MB during backward (inputs included)", peak_mb());
    println!(
        "{profile}: forward {:.3} s wall / {:.3} s CPU, backward {:.3} s wall / {:.3} s CPU; {} of {} voxels valid; checksum {checksum:e}",
        t_fwd.as_secs_f64(),
        c_fwd as f64 * 1e-9,
        t_bwd.as_secs_f64(),
        c_bwd as f64 * 1e-9,
        valid,
        params.grid.len()
    );
    Ok(())
}
