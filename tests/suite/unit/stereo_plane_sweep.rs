//! Unit tests of `liga_ref::stereo::plane_sweep` (src/stereo/plane_sweep.rs).

use liga_ref::profile::Profile;
use liga_ref::stereo::plane_sweep::*;

#[test]
fn upstream_taps_follow_the_kernel() {
    let w = 5;
    assert_eq!(taps(-1e-12, w, BorderRule::UpstreamCuda), Taps::NONE);
    assert_eq!(taps(4.0 + 1e-12, w, BorderRule::UpstreamCuda), Taps::NONE);
    assert_eq!(
        taps(0.0, w, BorderRule::UpstreamCuda),
        Taps {
            first: Some((0, 1.0)),
            second: Some((1, 0.0))
        }
    );
    assert_eq!(
        taps(4.0, w, BorderRule::UpstreamCuda),
        Taps {
            first: Some((4, 1.0)),
            second: None
        }
    );
    assert_eq!(
        taps(2.25, w, BorderRule::UpstreamCuda),
        Taps {
            first: Some((2, 0.75)),
            second: Some((3, 0.25))
        }
    );
}

#[test]
fn zeros_padding_taps_give_partial_values_within_one_pixel() {
    let w = 5;
    assert_eq!(
        taps(-0.25, w, BorderRule::ZerosPadding),
        Taps {
            first: None,
            second: Some((0, 0.75))
        }
    );
    assert_eq!(
        taps(4.5, w, BorderRule::ZerosPadding),
        Taps {
            first: Some((4, 0.5)),
            second: None
        }
    );
    assert_eq!(taps(-1.0, w, BorderRule::ZerosPadding), Taps::NONE);
    assert_eq!(taps(5.0, w, BorderRule::ZerosPadding), Taps::NONE);
    assert_eq!(taps(-1e300, w, BorderRule::ZerosPadding), Taps::NONE);
}

#[test]
fn single_column_rows_work_under_both_rules() {
    assert_eq!(
        taps(0.0, 1, BorderRule::UpstreamCuda),
        Taps {
            first: Some((0, 1.0)),
            second: None
        }
    );
    assert_eq!(
        taps(0.0, 1, BorderRule::ZerosPadding),
        Taps {
            first: Some((0, 1.0)),
            second: None
        }
    );
    assert_eq!(
        taps(-0.5, 1, BorderRule::ZerosPadding),
        Taps {
            first: None,
            second: Some((0, 0.5))
        }
    );
}

#[test]
fn profile_defaults_validate() {
    for p in Profile::ALL {
        PlaneSweepParams::for_profile(p).validate().unwrap();
    }
}
