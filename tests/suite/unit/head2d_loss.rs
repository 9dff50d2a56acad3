//! Unit tests of `liga_ref::head2d::loss` (src/head2d/loss.rs).

use liga_ref::head2d::loss::*;
use liga_ref::profile::Profile;

#[test]
fn giou_of_a_box_with_itself_is_one_with_zero_gradient() {
    let b = [1.0, 2.0, 5.0, 7.0];
    let (g, d) = giou_and_gradient(&b, &b, 1e-6);
    assert_eq!(g, 1.0);
    assert_eq!(d, [0.0; 4]);
}

#[test]
fn focal_gradient_at_zero_is_the_analytic_value() {
    // p = 1/2: ∂FL(0, 1) = −α 2^−γ (γ ln2 / 2 + 1/2); for α = 0.25, γ = 2: −0.0746…
    let (_, d1) = focal(0.0, true, 0.25, 2.0);
    let want = -0.25 * 0.25 * (2.0 * 0.5 * core::f64::consts::LN_2 + 0.5);
    assert!((d1 - want).abs() < 1e-15);
    assert!((d1 + 0.0746).abs() < 1e-4);
}

#[test]
fn a_narrow_target_is_widened_only_under_the_clamp() {
    let anchor = [0.0, 0.0, 64.0, 64.0];
    let gt = [31.75, 10.0, 32.25, 50.0];
    let up = target_box(&Loss2dParams::for_profile(Profile::Upstream), &anchor, &gt);
    assert!((up[2] - up[0] - 1.024).abs() < 1e-12);
    assert_eq!([up[1], up[3]], [10.0, 50.0]);
    assert_eq!(
        target_box(&Loss2dParams::for_profile(Profile::Paper), &anchor, &gt),
        gt
    );
}
