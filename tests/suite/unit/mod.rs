//! The tests of single functions, next to nothing but the public API: one module per
//! source file (`boxes_forms` tests `src/boxes/forms.rs`). They live in the one test
//! binary rather than in the library, so that `cargo test` compiles the library once.

mod boxes_box_coder;
mod boxes_forms;
mod boxes_iou3d;
mod boxes_iou3d_exact;
mod common_domain;
mod common_gradcheck;
mod common_rng;
mod depth_depth_estimate;
mod depth_depth_loss;
mod depth_depth_metrics;
mod eval_kitti_label;
mod head2d_anchors;
mod head2d_assign;
mod head2d_loss;
mod head2d_targets;
mod head3d_target_assign;
mod imitation_adapter;
mod stereo_depth_bins;
mod stereo_plane_sweep;
mod stereo_prob_volume;
mod suite_cases;
mod suite_fixtures;
mod suite_fixtures_json;
mod suite_float32;
mod suite_npz;
mod suite_verify;
mod training_total_loss;
mod volume_bev;
mod volume_sample_index;
mod volume_sampling;
mod volume_voxel_grid;
mod volume_voxel_resample;
