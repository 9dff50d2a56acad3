//! # liga-ref — the reference implementation (oracle) of LIGA-Stereo
//!
//! Deterministic, single-threaded, f64 implementations of the equations of
//! *LIGA-Stereo: Learning LiDAR Geometry Aware Representations for Stereo-based 3D
//! Detector* (Guo, Shi, Wang, Li, ICCV 2021), each with a hand-written backward, checked
//! by finite differences and adjoint tests, and golden fixtures for other
//! implementations to be checked against.
//!
//! Start at `spec/README.md` (one row per equation), then read the modules below in
//! paper order. The source is laid out by the paper's sections, one folder each; in a
//! folder, each equation's math module `X.rs` sits beside its folder `X/`, which holds
//! the op's registry adapter (`X/op.rs`) and its golden cases (`X/cases.rs`):
//!
//! | section folder | module | paper | spec page |
//! |---|---|---|---|
//! | `stereo/` | [`depth_bins`] | `d(w)`, Sec. 3.1 | `spec/notation.md` |
//! | `stereo/` | [`plane_sweep`] | Eq. 1, plane-sweep volume | `spec/plane_sweep.md` |
//! | `stereo/` | [`prob_volume`] | P_st: trilinear upsampling + softmax over depth | `spec/voxel_resample.md` |
//! | `volume/` | [`voxel_grid`] | Eq. 2: voxel centres, frames, projection | `spec/voxel_resample.md` |
//! | `volume/` | [`sample_index`] | Eq. 2: index rules (`d⁻¹(z)`, align_corners normalisation), validity | `spec/voxel_resample.md` |
//! | `volume/` | [`sampling`] | Eq. 2: zero-padded linear sampling (`grid_sample`) | `spec/voxel_resample.md` |
//! | `volume/` | [`voxel_resample`] | Eq. 2, stereo space → 3D volume | `spec/voxel_resample.md` |
//! | `volume/` | [`bev`] | 3D volume → BEV (height pooling + merge) | `spec/voxel_resample.md` |
//! | `imitation/` | [`adapter`], [`imitation_mask`], [`imitation`] | Eq. 4, LiDAR feature imitation | `spec/imitation.md` |
//! | `depth/` | [`depth_loss`] | Eq. 6 and supp. Eq. S3, uni-modal depth loss and its variants | `spec/depth_loss.md` |
//! | `depth/` | [`depth_estimate`] | supp. Eq. S4, global and local soft-argmin | `spec/depth_loss.md` |
//! | `depth/` | [`depth_metrics`] | supp. Table 4, depth-error metrics | `spec/depth_loss.md` |
//! | `boxes/` | [`boxes`] (`boxes/forms.rs`) | box forms and frames (supp. Sec. 1) | `spec/conventions.md` (Boxes) |
//! | `boxes/` | [`box_coder`] | supp. Eq. S1, box encoding against anchors | `spec/box_coder.md` |
//! | `boxes/` | [`iou3d`] | supp. Eq. S2, rotated 3D IoU with exact gradient | `spec/iou3d.md` |
//! | `boxes/` | [`iou_loss`] | supp. Eq. S2, the IoU loss | `spec/iou3d.md` |
//! | `head3d/` | [`anchors`], [`target_assign`], [`det_loss`] | supp. Sec. 1 and Eq. 5's `L_det`: anchors, target assignment, detection loss | `spec/detection_head.md` |
//! | `head2d/` | [`head2d::targets`], [`head2d::anchors`], [`head2d::assign`], [`head2d::loss`] | Sec. 3.3, the auxiliary 2D head: targets, anchors, ATSS with 3D centres, `L_2d` | `spec/head2d.md` |
//! | `training/` | [`training::total_loss`] | Eq. 5, the total loss | `spec/total_loss.md` |
//! | `eval/` | [`eval::decode`] | supp. Sec. 1 inference: Eq. S1 decoding, direction fix, sigmoid scores | `spec/evaluation.md` |
//! | `eval/` | [`eval::nms`] | supp. Sec. 1 inference: per-class rotated BEV NMS | `spec/evaluation.md` |
//! | `eval/` | [`eval::kitti_label`], [`eval::overlap`] | KITTI label/calibration files; 2D, BEV, 3D overlaps | `spec/evaluation.md` |
//! | `eval/` | [`eval::kitti_eval`] | Sec. 4 "Evaluation Metric": KITTI AP R11/R40 (2D, BEV, 3D), AOS | `spec/evaluation.md` |
//!
//! Every module is reachable at the crate root (`liga_ref::plane_sweep::forward`, …)
//! whatever folder it lives in.
//!
//! The shared core, `common/`: [`error`], [`profile`] (the `paper` and `upstream`
//! readings), [`gradcheck`] (finite differences and adjoint tests), [`rng`] (the seeded
//! portable generator), [`tensor`] (layouts and checks). The suite machinery, `suite/`:
//! [`registry`] (the ops behind the CLI, each paired with its cases), [`cases`] (the
//! generator that runs them), [`fixtures`] (the golden-file format), [`verify`] (judging
//! a candidate), [`npz`] (NumPy files for `run`/`compare`), [`conformance`] (golden
//! cases as typed values and proptest strategies, for other implementations' own
//! tests). The CLI is `src/main.rs`; the Python module `liga_ref` is the workspace
//! crate `pyext/` (`liga-ref-python`, built by maturin), which uses only this crate's
//! public API.
//!
//! Conventions (frames, layouts, border rules, derivatives at kinks) are in
//! `spec/conventions.md`.

// Loops over explicit indices mirror the equations' indices (STYLE.md, practice 4),
// even where an iterator would do.
#![allow(clippy::needless_range_loop)]

pub mod common;
pub mod suite;

pub mod boxes;
pub mod depth;
pub mod eval;
pub mod head2d;
pub mod head3d;
pub mod imitation;
pub mod stereo;
pub mod trace;
pub mod training;
pub mod volume;

pub use common::{domain, error, gradcheck, profile, rng, tensor};
pub use suite::{cases, conformance, fixtures, float32, npz, registry, verify};

pub use boxes::{box_coder, iou3d, iou_loss};
pub use depth::{depth_estimate, depth_loss, depth_metrics};
pub use head3d::{anchors, det_loss, target_assign};
pub use imitation::{adapter, mask as imitation_mask};
pub use stereo::{depth_bins, plane_sweep, prob_volume};
pub use volume::{bev, sample_index, sampling, voxel_grid, voxel_resample};

pub use error::{Error, Result};
