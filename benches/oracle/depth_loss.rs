//! The depth loss (Eq. 6 / S3) at the paper's size: N = 1, D = 288 levels, 320 × 1248
//! pixels (the cost after upstream's 4× upsampling, 0.92 GB of f64), loss plus gradient
//! with respect to the cost in one pass (`forward_backward`, the same bits as `forward`
//! then `backward`).
//!
//! * `sparse`: about 20 000 valid pixels (a KITTI LiDAR projection), the rest 0.
//! * `dense`: all 399 360 pixels valid.
//!
//! Run with `cargo bench --bench oracle -- --sample-size 10 depth_loss`.

use criterion::Criterion;
use liga_ref::depth_loss::op::DepthLossOp;
use liga_ref::depth_loss::{forward, forward_backward, DepthLossParams};
use liga_ref::profile::Profile;
use liga_ref::registry::{ExampleSize, Op};
use liga_ref::rng::SeededRng;
use ndarray::{Array3, Ix3, Ix4};
use std::hint::black_box;
use std::time::Duration;

pub fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("depth_loss_paper_size");
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(30))
        .warm_up_time(Duration::from_secs(1));
    let profile = Profile::Upstream;
    let params = DepthLossParams::for_profile(profile);
    let json = serde_json::to_value(params).unwrap();
    let inputs = DepthLossOp
        .example_inputs(&json, ExampleSize::Paper, 1, false)
        .unwrap();
    let cost = inputs["cost"].clone().into_dimensionality::<Ix4>().unwrap();
    let sparse = inputs["depth_gt"]
        .clone()
        .into_dimensionality::<Ix3>()
        .unwrap();
    let (_, _, h, w) = cost.dim();
    let mut rng = SeededRng::new(2);
    let dense = Array3::from_shape_vec((1, h, w), rng.uniform_vec(h * w, 2.05, 59.55)).unwrap();
    for (name, gt) in [("sparse", &sparse), ("dense", &dense)] {
        let valid = forward(cost.view(), gt.view(), &params).unwrap().num_valid;
        eprintln!("{name}: {valid} valid pixels");
        group.bench_function(format!("loss_and_gradient_{name}_{profile}"), |b| {
            b.iter(|| black_box(forward_backward(cost.view(), gt.view(), &params, 1.0).unwrap()))
        });
    }
    group.finish();
}
