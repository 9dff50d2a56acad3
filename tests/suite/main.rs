//! The integration tests of liga-ref, one module per area, compiled as one test binary
//! (`cargo test --release`; one module: `cargo test --release --test suite robustness::`).
//!
//! One binary instead of one per file: each integration-test file is its own crate,
//! compiled and linked against the whole library separately, and 29 of them cost more CI
//! time than every test they run. The modules are independent; `common` holds the helpers
//! that several of them share.

mod common;

mod box_coder;
mod boxes;
mod cli;
#[cfg(feature = "conformance")]
mod conformance;
mod depth_loss;
mod eval;
mod fixtures;
mod float32;
mod float32_head2d_eval;
mod float32_head3d;
mod float32_imitation_boxes;
mod float32_iou;
mod float32_one_bound;
mod float32_stereo_depth;
mod head2d;
mod head3d;
mod imitation;
mod iou3d;
mod iou3d_degeneracies;
mod iou_loss;
mod layout;
mod plane_sweep;
mod planted_scene;
mod reproducibility;
mod robustness;
mod total_loss;
mod trace;
mod unit;
mod voxel_resample;
