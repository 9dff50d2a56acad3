//! Stereo space — paper Sec. 3.1 ("Revisit of Deep Stereo Geometry Network"): the depth
//! levels `d(w)`, the plane-sweep volume (Eq. 1) and the depth probability `P_st`.
//!
//! | module | paper | spec page |
//! |---|---|---|
//! | [`depth_bins`] | `d(w)`, Sec. 3.1 | `spec/notation.md` |
//! | [`plane_sweep`] | Eq. 1, plane-sweep volume | `spec/plane_sweep.md` |
//! | [`prob_volume`] | P_st: trilinear upsampling + softmax over depth | `spec/voxel_resample.md` |

pub mod depth_bins;
pub mod plane_sweep;
pub mod prob_volume;
