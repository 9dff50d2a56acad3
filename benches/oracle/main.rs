//! Criterion benchmarks of the oracle at the paper's sizes, one group per area, in one
//! bench binary (one link instead of eight). Run one area with a filter, e.g.
//! `cargo bench --bench oracle -- --sample-size 10 plane_sweep`; all of them with
//! `cargo bench --bench oracle`. Figures and their history: `spec/performance.md`.

use criterion::{criterion_group, criterion_main};

mod depth_loss;
mod eval;
mod head2d;
mod head3d;
mod imitation;
mod iou3d;
mod plane_sweep;
mod voxel_resample;

criterion_group!(
    benches,
    plane_sweep::bench,
    voxel_resample::bench,
    depth_loss::bench,
    imitation::bench,
    iou3d::bench,
    head3d::bench,
    head2d::bench,
    eval::bench
);
criterion_main!(benches);
