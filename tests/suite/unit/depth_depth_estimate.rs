//! Unit tests of `liga_ref::depth::depth_estimate` (src/depth/depth_estimate.rs).

use liga_ref::depth::depth_estimate::*;
use liga_ref::profile::Profile;

#[test]
fn centred_window_truncates_at_both_ends() {
    let mut p = vec![0.1; 8];
    p[7] = 0.3;
    assert_eq!(local_window(&p, 5, WindowRule::CentredOnArgmax), (5, 7));
    p[7] = 0.1;
    assert_eq!(local_window(&p, 5, WindowRule::CentredOnArgmax), (0, 2)); // tie: first
}

#[test]
fn best_sum_ties_take_the_first_start() {
    let p = vec![0.125; 8];
    assert_eq!(local_window(&p, 5, WindowRule::BestSum), (0, 4));
}

#[test]
fn best_sum_needs_enough_levels() {
    let mut params = DepthEstimateParams::for_profile(Profile::Upstream);
    params.depth_bins.count = 4;
    assert!(params.validate().is_err());
    let mut params = DepthEstimateParams::for_profile(Profile::Paper);
    params.window = 4;
    assert!(params.validate().is_err());
}
