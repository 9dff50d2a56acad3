//! Unit tests of `liga_ref::depth::depth_loss` (src/depth/depth_loss.rs).

use liga_ref::depth::depth_loss::*;
use liga_ref::depth_bins::DepthBins;
use liga_ref::profile::Profile;

fn dyadic_bins() -> DepthBins {
    DepthBins {
        z_min: 2.0,
        v_d: 0.5,
        count: 6,
        offset: 0.5,
    }
}

#[test]
fn upstream_hard_target_doubles_at_exactly_halfway() {
    let bins = dyadic_bins(); // centres 2.25, 2.75, ...
    let mut p = vec![0.0; 6];
    target_distribution(
        &Target::hard_assigned(Profile::Upstream),
        &bins,
        2.5,
        &mut p,
    );
    assert_eq!(p, vec![1.0, 1.0, 0.0, 0.0, 0.0, 0.0]);
    target_distribution(&Target::hard_assigned(Profile::Paper), &bins, 2.5, &mut p);
    assert_eq!(p, vec![1.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
}

#[test]
fn bilinear_below_the_first_centre_sums_below_one() {
    let bins = dyadic_bins();
    let mut p = vec![0.0; 6];
    target_distribution(&Target::Bilinear, &bins, 2.125, &mut p);
    assert_eq!(p, vec![0.75, 0.0, 0.0, 0.0, 0.0, 0.0]);
}

#[test]
fn clamped_sum_leaves_narrow_targets_unnormalised() {
    let bins = dyadic_bins();
    let mut p = vec![0.0; 6];
    target_distribution(
        &Target::gaussian(Profile::Upstream, 0.05),
        &bins,
        2.5,
        &mut p,
    );
    // exp(−0.5 · 0.25² / 0.05²) = exp(−12.5) on each neighbour: sum 7.5e-6, kept.
    for w in [0, 1] {
        approx::assert_relative_eq!(p[w], libm::exp(-12.5), max_relative = 1e-14);
    }
    target_distribution(&Target::gaussian(Profile::Paper, 0.05), &bins, 2.5, &mut p);
    assert_eq!(p[0], 0.5);
    assert_eq!(p[1], 0.5);
}

#[test]
fn rejects_bad_sigma() {
    let mut params = DepthLossParams::for_profile(Profile::Paper);
    params.target = Target::gaussian(Profile::Paper, 0.0);
    assert!(params.validate().is_err());
    params.target = Target::laplacian(Profile::Paper, f64::NAN);
    assert!(params.validate().is_err());
}
