//! Unit tests of `liga_ref::stereo::depth_bins` (src/stereo/depth_bins.rs).

use liga_ref::profile::Profile;
use liga_ref::stereo::depth_bins::*;
use liga_ref::Error;

#[test]
fn paper_and_upstream_levels_differ_by_half_an_interval() {
    let p = DepthBins::cost_volume_default(Profile::Paper);
    let u = DepthBins::cost_volume_default(Profile::Upstream);
    assert_eq!(p.depth(0), 2.0);
    assert_eq!(u.depth(0), 2.4);
    for w in 0..p.count {
        approx::assert_abs_diff_eq!(u.depth(w) - p.depth(w), 0.4, epsilon = 1e-12);
    }
}

#[test]
fn inverse_round_trips() {
    let u = DepthBins::cost_volume_default(Profile::Upstream);
    for w in 0..u.count {
        approx::assert_abs_diff_eq!(u.index_of_depth(u.depth(w)), w as f64, epsilon = 1e-12);
    }
}

#[test]
fn rejects_non_positive_levels() {
    let b = DepthBins {
        z_min: -1.0,
        v_d: 0.5,
        count: 4,
        offset: 0.0,
    };
    assert!(matches!(b.validate("depth_bins"), Err(Error::Param { .. })));
    let b = DepthBins {
        z_min: 1.0,
        v_d: 0.0,
        count: 4,
        offset: 0.0,
    };
    assert!(b.validate("depth_bins").is_err());
    let b = DepthBins {
        z_min: 1.0,
        v_d: 0.5,
        count: 0,
        offset: 0.0,
    };
    assert!(b.validate("depth_bins").is_err());
    let b = DepthBins {
        z_min: f64::NAN,
        v_d: 0.5,
        count: 3,
        offset: 0.0,
    };
    assert!(b.validate("depth_bins").is_err());
}
