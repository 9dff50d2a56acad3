//! Eq. 4 at the paper's size: the final config's two pairs, BEV feature
//! (1, 64, 304, 288) and 3D volume (1, 32, 5, 304, 288), 40 car-sized boxes.
//!
//! Measured: the foreground masks from the boxes (BEV and volume grids), and the loss with
//! all gradients (forward + backward of both pairs, the registry path `run` with `d_loss`),
//! in both profiles. Run with `cargo bench --bench oracle -- --sample-size 10 imitation`.

use criterion::Criterion;
use liga_ref::imitation::op::{random_cars, ImitationLossOp, ImitationSetParams};
use liga_ref::imitation_mask::{foreground_mask, ForegroundMaskParams, UPSTREAM_RANGE};
use liga_ref::profile::Profile;
use liga_ref::registry::{ExampleSize, Op};
use liga_ref::rng::SeededRng;
use std::hint::black_box;
use std::time::Duration;

pub fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("imitation_paper_size");
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(20))
        .warm_up_time(Duration::from_secs(2));
    let boxes = random_cars(&mut SeededRng::new(1), 1, 40, &UPSTREAM_RANGE);
    for profile in Profile::ALL {
        for grid in [vec![304, 288], vec![5, 304, 288]] {
            let mut p = ForegroundMaskParams::for_profile(profile);
            p.range = UPSTREAM_RANGE;
            p.grid = grid.clone();
            let name = format!(
                "mask_{}_{}",
                if grid.len() == 2 { "bev" } else { "volume" },
                profile
            );
            group.bench_function(name, |b| {
                b.iter(|| black_box(foreground_mask(boxes.view(), &p).unwrap()))
            });
        }
        let op = ImitationLossOp;
        let params = serde_json::to_value(ImitationSetParams::for_profile(profile)).unwrap();
        let inputs = op
            .example_inputs(&params, ExampleSize::Paper, 1, true)
            .unwrap();
        group.bench_function(format!("loss_and_gradients_{profile}"), |b| {
            b.iter(|| black_box(op.run(&params, &inputs, "bench").unwrap()))
        });
    }
    group.finish();
}
