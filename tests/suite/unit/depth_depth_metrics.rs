//! Unit tests of `liga_ref::depth::depth_metrics` (src/depth/depth_metrics.rs).

use liga_ref::depth::depth_metrics::*;
use liga_ref::profile::Profile;
use ndarray::Array3;

#[test]
fn even_median_rules() {
    assert_eq!(median(&mut [], MedianRule::Mean), 0.0);
    assert_eq!(median(&mut [5.0], MedianRule::Lower), 5.0);
    assert_eq!(median(&mut [1.0, 2.0], MedianRule::Lower), 1.0);
    assert_eq!(median(&mut [1.0, 2.0], MedianRule::Mean), 1.5);
}

#[test]
fn thresholds_are_strict() {
    let s = error_stats(&[0.2, 0.4, 0.8, 1.6], MedianRule::Lower);
    assert_eq!(s, [4.0, 0.4, 0.75, 0.5, 0.25, 0.0]);
}

#[test]
fn rejects_non_integer_box_ids() {
    let params = DepthMetricsParams::for_profile(Profile::Upstream);
    let z = Array3::<f64>::zeros((1, 1, 2));
    let ids = Array3::from_shape_vec((1, 1, 2), vec![0.0, 1.5]).unwrap();
    assert!(forward(z.view(), z.view(), ids.view(), &params).is_err());
}
