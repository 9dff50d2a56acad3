//! One forward and one backward of Eq. 1 at the paper's size, for timing and peak-memory
//! measurement (`/usr/bin/time -v`):
//!
//! ```text
//! cargo run --release --example plane_sweep_paper_size -- [paper|upstream] [repeats]
//! ```

use liga_ref::plane_sweep::op::PlaneSweepOp;
use liga_ref::plane_sweep::{backward, forward, PlaneSweepParams};
use liga_ref::profile::Profile;
use liga_ref::registry::{ExampleSize, Op};
use ndarray::{Ix1, Ix4, Ix5};
use std::time::Instant;

fn main() -> liga_ref::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let profile = Profile::from_name(args.get(1).map(String::as_str).unwrap_or("upstream"))?;
    let repeats: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(1);
    let params = PlaneSweepParams::for_profile(profile);
    let json = serde_json::to_value(params).expect("params serialize");
    let inputs = PlaneSweepOp.example_inputs(&json, ExampleSize::Paper, 1, true)?;
    let dim4 = |name: &str| {
        inputs[name]
            .clone()
            .into_dimensionality::<Ix4>()
            .expect("rank 4")
    };
    let (left, right) = (dim4("feat_left"), dim4("feat_right"));
    let fl = inputs["focal_baseline"]
        .clone()
        .into_dimensionality::<Ix1>()
        .expect("rank 1");
    let d_volume = inputs["d_volume"]
        .clone()
        .into_dimensionality::<Ix5>()
        .expect("rank 5");
    for _ in 0..repeats {
        let t = Instant::now();
        let volume = forward(left.view(), right.view(), fl.view(), &params)?;
        let t_forward = t.elapsed();
        let t = Instant::now();
        let grads = backward(
            left.view(),
            right.view(),
            fl.view(),
            &params,
            d_volume.view(),
        )?;
        let t_backward = t.elapsed();
        println!(
            "{profile}: volume {:?}, forward {:.3} s, backward {:.3} s (checksums {:e} {:e})",
            volume.shape(),
            t_forward.as_secs_f64(),
            t_backward.as_secs_f64(),
            volume.sum(),
            grads.d_feat_right.sum()
        );
    }
    Ok(())
}
