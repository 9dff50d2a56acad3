//! One loss-plus-gradient evaluation of the depth loss at the paper's size, for timing
//! and peak-memory measurement (`/usr/bin/time -v`):
//!
//! ```text
//! cargo run --release --example depth_loss_paper_size -- [sparse|dense] [paper|upstream]
//! ```

use liga_ref::depth_loss::op::DepthLossOp;
use liga_ref::depth_loss::{forward_backward, DepthLossParams};
use liga_ref::profile::Profile;
use liga_ref::registry::{ExampleSize, Op};
use liga_ref::rng::SeededRng;
use ndarray::{Array3, Ix3, Ix4};
use std::time::Instant;

fn main() -> liga_ref::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let dense = args.get(1).map(|s| s == "dense").unwrap_or(false);
    let profile = Profile::from_name(args.get(2).map(String::as_str).unwrap_or("upstream"))?;
    let params = DepthLossParams::for_profile(profile);
    let json = serde_json::to_value(params).expect("params serialize");
    let inputs = DepthLossOp.example_inputs(&json, ExampleSize::Paper, 1, false)?;
    let cost = inputs["cost"]
        .clone()
        .into_dimensionality::<Ix4>()
        .expect("rank 4");
    let mut gt = inputs["depth_gt"]
        .clone()
        .into_dimensionality::<Ix3>()
        .expect("rank 3");
    if dense {
        let (_, h, w) = gt.dim();
        let mut rng = SeededRng::new(2);
        gt = Array3::from_shape_vec((1, h, w), rng.uniform_vec(h * w, 2.05, 59.55)).expect("shape");
    }
    let start = Instant::now();
    let (loss, d_cost) = forward_backward(cost.view(), gt.view(), &params, 1.0)?;
    let elapsed = start.elapsed();
    let checksum: f64 = d_cost.iter().map(|g| g.abs()).sum();
    println!(
        "{} {profile}: cost {:?}, {} valid pixels, loss {:.6}, sum |d_cost| {:.6e}, loss + gradient {:.3} s",
        if dense { "dense" } else { "sparse" },
        cost.shape(),
        loss.num_valid,
        loss.loss,
        checksum,
        elapsed.as_secs_f64()
    );
    Ok(())
}
