//! # liga-ref — the reference implementation (oracle) of LIGA-Stereo
//!
//! Deterministic, single-threaded, f64 implementations of the equations of
//! *LIGA-Stereo: Learning LiDAR Geometry Aware Representations for Stereo-based 3D
//! Detector* (Guo, Shi, Wang, Li, ICCV 2021), each with a hand-written backward, checked
//! by finite differences and adjoint tests, and golden fixtures for other
//! implementations to be checked against.
//!
//! Start at `spec/README.md` (one row per equation), then read the modules below in
//! paper order:
//!
//! | module | paper | spec page |
//! |---|---|---|
//! | [`depth_bins`] | `d(w)`, Sec. 3.1 | `spec/notation.md` |
//! | [`plane_sweep`] | Eq. 1, plane-sweep volume | `spec/plane_sweep.md` |
//! | [`prob_volume`] | P_st: trilinear upsampling + softmax over depth | `spec/voxel_resample.md` |
//! | [`voxel_grid`] | Eq. 2: voxel centres, frames, projection | `spec/voxel_resample.md` |
//! | [`sample_index`] | Eq. 2: index rules (`d⁻¹(z)`, align_corners normalisation), validity | `spec/voxel_resample.md` |
//! | [`sampling`] | Eq. 2: zero-padded linear sampling (`grid_sample`) | `spec/voxel_resample.md` |
//! | [`voxel_resample`] | Eq. 2, stereo space → 3D volume | `spec/voxel_resample.md` |
//! | [`bev`] | 3D volume → BEV (height pooling + merge) | `spec/voxel_resample.md` |
//! | [`adapter`], [`imitation_mask`], [`imitation`] | Eq. 4, LiDAR feature imitation | `spec/imitation.md` |
//! | [`depth_loss`] | Eq. 6 and supp. Eq. S3, uni-modal depth loss and its variants | `spec/depth_loss.md` |
//! | [`depth_estimate`] | supp. Eq. S4, global and local soft-argmin | `spec/depth_loss.md` |
//! | [`depth_metrics`] | supp. Table 4, depth-error metrics | `spec/depth_loss.md` |
//! | [`boxes`] | box forms and frames (supp. Sec. 1) | `spec/conventions.md` (Boxes) |
//! | [`box_coder`] | supp. Eq. S1, box encoding against anchors | `spec/box_coder.md` |
//! | [`iou3d`] | supp. Eq. S2, rotated 3D IoU with exact gradient | `spec/iou3d.md` |
//! | [`iou_loss`] | supp. Eq. S2, the IoU loss | `spec/iou3d.md` |
//!
//! Infrastructure: [`profile`] (the `paper` and `upstream` readings), [`gradcheck`]
//! (finite differences and adjoint tests), [`rng`] (the seeded portable generator),
//! [`tensor`] (layouts and checks), [`fixtures`] (the golden-file format), [`cases`]
//! (the named case functions that generate it), [`verify`] (judging a candidate),
//! [`npz`] (NumPy files for `run`/`compare`), [`ops`] (the registry behind the CLI).
//!
//! Conventions (frames, layouts, border rules, derivatives at kinks) are in
//! `spec/conventions.md`.

// Loops over explicit indices mirror the equations' indices (STYLE.md, practice 4),
// even where an iterator would do.
#![allow(clippy::needless_range_loop)]

pub mod error;
pub mod gradcheck;
pub mod profile;
pub mod rng;
pub mod tensor;

pub mod bev;
pub mod box_coder;
pub mod boxes;
pub mod depth_bins;
pub mod iou3d;
pub mod iou_loss;
pub mod plane_sweep;
pub mod prob_volume;
pub mod sample_index;
pub mod sampling;
pub mod voxel_grid;
pub mod voxel_resample;

pub mod adapter;
pub mod depth_estimate;
pub mod depth_loss;
pub mod depth_metrics;
pub mod imitation;
pub mod imitation_mask;

pub mod cases;
pub mod fixtures;
pub mod npz;
pub mod ops;
pub mod verify;

pub use error::{Error, Result};
