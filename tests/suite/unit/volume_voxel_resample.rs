//! Unit tests of `liga_ref::volume::voxel_resample` (src/volume/voxel_resample.rs).

use liga_ref::profile::Profile;
use liga_ref::volume::voxel_resample::*;

#[test]
fn profile_defaults_validate() {
    for p in Profile::ALL {
        VoxelResampleParams::for_profile(p).validate().unwrap();
    }
}
