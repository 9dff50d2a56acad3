//! From stereo space to the 3D volume and BEV — paper Sec. 3.1, Eq. 2: the voxel grid and
//! its projection, the index rules and validity, zero-padded linear sampling, the
//! resampling itself, and the BEV pooling.
//!
//! | module | paper | spec page |
//! |---|---|---|
//! | [`voxel_grid`] | Eq. 2: voxel centres, frames, projection | `spec/voxel_resample.md` |
//! | [`sample_index`] | Eq. 2: index rules (`d⁻¹(z)`, align_corners normalisation), validity | `spec/voxel_resample.md` |
//! | [`sampling`] | Eq. 2: zero-padded linear sampling (`grid_sample`) | `spec/voxel_resample.md` |
//! | [`voxel_resample`] | Eq. 2, stereo space → 3D volume | `spec/voxel_resample.md` |
//! | [`bev`] | 3D volume → BEV (height pooling + merge) | `spec/voxel_resample.md` |

pub mod bev;
pub mod sample_index;
pub mod sampling;
pub mod voxel_grid;
pub mod voxel_resample;
