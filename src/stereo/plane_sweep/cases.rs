//! Golden cases for Eq. 1, the plane-sweep volume (`fixtures/plane_sweep.json`).
//!
//! Each public function is one case. Sizes are tiny on purpose; the values are chosen
//! so that the edge cases land exactly (dyadic features, depth levels and `f·L` whose
//! disparities are exact binary fractions) unless the case says `generic_values`.

use ndarray::{Array1, Array4, Array5};

use crate::cases::{build_fixture, case_rng, CaseSpec};
use crate::depth_bins::DepthBins;
use crate::fixtures::FixtureFile;
use crate::plane_sweep::op::{PlaneSweepOp, KITTI_FOCAL_BASELINE, TOLERANCE};
use crate::plane_sweep::{BorderRule, PlaneSweepParams};
use crate::profile::Profile;
use crate::rng::SeededRng;
use crate::tensor::{to_dyn, TensorMap};
use crate::Result;

/// Every flag used in `plane_sweep.json`, defined once.
pub const NOTES: &[(&str, &str)] = &[
    ("paper_profile", "Parameters follow the paper profile (offset 0, s_F = 4, k = 1, zeros padding)."),
    ("upstream_profile", "Parameters follow the upstream profile (offset 0.5, s_F = 1, k = 4 or smaller, CUDA border rule)."),
    ("default_params", "The profile's full default parameters (72 levels over [2, 59.6] m), on a tiny image."),
    ("border", "Some right samples fall left of column 0 (positive disparities never pass column W - 1)."),
    ("border_partial", "Some right samples fall in (-1, 0): zeros padding gives a partial value, the CUDA rule gives 0."),
    ("border_exact", "Some right samples fall exactly on x = 0 or x = -1, where the two border rules are decided by the closed ends of their intervals."),
    ("integer_position", "Some right samples fall exactly on integer columns: the tap at floor(x) + 1 has weight exactly 0."),
    ("exact_shift", "Every disparity is an integer: the right half is an exact shift of F_R."),
    ("tiny_weight", "Taps with weights in (0, 1e-10): the authors' CUDA backward skips them; the exact transpose (this oracle) keeps them."),
    ("single_level", "D = 1."),
    ("single_channel", "C = 1."),
    ("batch", "N = 2 with a different f*L per sample."),
    ("non_square", "H != W, and H/k != W/k."),
    ("subsample", "k > 1: the volume is built at every k-th pixel; gradients are zero off that grid."),
    ("feature_stride", "s_F > 1: disparities are divided by the feature stride."),
    ("all_outside", "Every right sample is beyond the left border: the right half is exactly 0 and d_feat_right is exactly 0."),
    ("generic_values", "Features and cotangents are generic f64 (not dyadic), and disparities are inexact."),
];

#[derive(Clone, Copy)]
enum Values {
    /// Multiples of 2^-8 in [-1, 1): sums of few products are exact.
    Dyadic,
    /// Uniform f64 in [-1, 1).
    Generic,
}

fn draw(rng: &mut SeededRng, len: usize, values: Values) -> Vec<f64> {
    match values {
        Values::Dyadic => rng.dyadic_vec(len, -1.0, 1.0, 8),
        Values::Generic => rng.uniform_vec(len, -1.0, 1.0),
    }
}

fn params(
    profile: Profile,
    depth_bins: DepthBins,
    feature_stride: f64,
    subsample: usize,
    border: BorderRule,
) -> PlaneSweepParams {
    PlaneSweepParams {
        profile,
        depth_bins,
        feature_stride,
        subsample,
        border,
    }
}

fn bins(z_min: f64, v_d: f64, count: usize, offset: f64) -> DepthBins {
    DepthBins {
        z_min,
        v_d,
        count,
        offset,
    }
}

/// Builds a case: features `(N, C, H, W)` and the cotangent drawn from the case's seed.
#[allow(clippy::too_many_arguments)]
fn case(
    name: &'static str,
    comment: &str,
    flags: &[&'static str],
    group: &'static str,
    p: PlaneSweepParams,
    (n, c, h, w): (usize, usize, usize, usize),
    focal_baseline: &[f64],
    values: Values,
) -> CaseSpec {
    let mut rng = case_rng(name);
    let k = p.subsample;
    let left =
        Array4::from_shape_vec((n, c, h, w), draw(&mut rng, n * c * h * w, values)).expect("shape");
    let right =
        Array4::from_shape_vec((n, c, h, w), draw(&mut rng, n * c * h * w, values)).expect("shape");
    let out_shape = (n, 2 * c, p.depth_bins.count, h / k, w / k);
    let out_len = n * 2 * c * p.depth_bins.count * (h / k) * (w / k);
    let d_volume =
        Array5::from_shape_vec(out_shape, draw(&mut rng, out_len, values)).expect("shape");
    let mut inputs = TensorMap::new();
    inputs.insert("feat_left".into(), to_dyn(left));
    inputs.insert("feat_right".into(), to_dyn(right));
    inputs.insert(
        "focal_baseline".into(),
        to_dyn(Array1::from_vec(focal_baseline.to_vec())),
    );
    inputs.insert("d_volume".into(), to_dyn(d_volume));
    CaseSpec {
        name,
        comment: comment.to_string(),
        flags: flags.to_vec(),
        group,
        profile: p.profile,
        params: serde_json::to_value(p).expect("params serialize"),
        inputs,
    }
}

/// Paper profile at a small size: disparities 3, 2.14…, 1.67 feature pixels.
pub fn paper_small_with_left_border() -> CaseSpec {
    let p = params(
        Profile::Paper,
        bins(2.0, 0.8, 3, 0.0),
        4.0,
        1,
        BorderRule::ZerosPadding,
    );
    case(
        "paper_small_with_left_border",
        "Paper profile, 3 levels, f*L = 24: x = u - 24/(4 d(w)); the first columns fall off the left border",
        &["paper_profile", "border", "border_partial", "generic_values"],
        "paper-small",
        p,
        (1, 2, 3, 8),
        &[24.0],
        Values::Generic,
    )
}

/// Upstream profile with k = 2: shifts 2.5, 1.875, 1.5 image pixels.
pub fn upstream_small_subsampled() -> CaseSpec {
    let p = params(
        Profile::Upstream,
        bins(2.0, 0.8, 3, 0.5),
        1.0,
        2,
        BorderRule::UpstreamCuda,
    );
    case(
        "upstream_small_subsampled",
        "Upstream profile with k = 2: centres 2.4, 3.2, 4.0 m, f*L = 6, shifts 2.5, 1.875, 1.5 px (exact)",
        &["upstream_profile", "subsample", "border", "border_partial", "non_square"],
        "upstream-small",
        p,
        (1, 2, 4, 12),
        &[6.0],
        Values::Dyadic,
    )
}

/// The paper profile's full default parameters on a 2 × 16 feature map.
pub fn paper_defaults_72_levels() -> CaseSpec {
    let p = PlaneSweepParams::for_profile(Profile::Paper);
    case(
        "paper_defaults_72_levels",
        "Paper defaults (72 levels, d(w) = 0.8 w + 2, s_F = 4) with KITTI f*L = 384.38 on a 2 x 16 feature map",
        &["paper_profile", "default_params", "border", "border_partial", "generic_values", "single_channel", "non_square"],
        "paper-defaults",
        p,
        (1, 1, 2, 16),
        &[KITTI_FOCAL_BASELINE],
        Values::Generic,
    )
}

/// The upstream profile's full default parameters on a 4 × 64 full-resolution map.
pub fn upstream_defaults_72_levels() -> CaseSpec {
    let p = PlaneSweepParams::for_profile(Profile::Upstream);
    case(
        "upstream_defaults_72_levels",
        "Upstream defaults (72 centres (w + 0.5) 0.8 + 2, k = 4) with KITTI f*L = 384.38 on a 4 x 64 image",
        &["upstream_profile", "default_params", "subsample", "border", "generic_values", "single_channel", "non_square"],
        "upstream-defaults",
        p,
        (1, 1, 4, 64),
        &[KITTI_FOCAL_BASELINE],
        Values::Generic,
    )
}

/// Integer disparities 6, 3, 2 under the CUDA rule: x = 0 is inside.
pub fn integer_disparity_exact_shift_upstream_rule() -> CaseSpec {
    let p = params(
        Profile::Upstream,
        bins(1.0, 1.0, 3, 0.0),
        1.0,
        1,
        BorderRule::UpstreamCuda,
    );
    case(
        "integer_disparity_exact_shift_upstream_rule",
        "Levels 1, 2, 3 m with f*L = 6: shifts 6, 3, 2 px exactly; x = 0 (inside) and x = -1 (outside) both occur",
        &["upstream_profile", "integer_position", "exact_shift", "border", "border_exact", "non_square"],
        "integer-upstream-rule",
        p,
        (1, 2, 2, 9),
        &[6.0],
        Values::Dyadic,
    )
}

/// The same positions under zeros padding: x = −1 reads 0 with weight 0 on column 0.
pub fn integer_disparity_exact_shift_zeros_rule() -> CaseSpec {
    let p = params(
        Profile::Paper,
        bins(1.0, 1.0, 3, 0.0),
        1.0,
        1,
        BorderRule::ZerosPadding,
    );
    case(
        "integer_disparity_exact_shift_zeros_rule",
        "As the upstream-rule case with zeros padding: identical wherever x >= 0, and 0 at x = -1",
        &[
            "paper_profile",
            "integer_position",
            "exact_shift",
            "border",
            "border_exact",
            "non_square",
        ],
        "integer-zeros-rule",
        p,
        (1, 2, 2, 9),
        &[6.0],
        Values::Dyadic,
    )
}

/// Disparities 0.75, 0.375, 0.25 under zeros padding: partial values at u = 0.
pub fn left_border_partial_values_zeros_rule() -> CaseSpec {
    let p = params(
        Profile::Paper,
        bins(4.0, 4.0, 3, 0.0),
        1.0,
        1,
        BorderRule::ZerosPadding,
    );
    case(
        "left_border_partial_values_zeros_rule",
        "Levels 4, 8, 12 m with f*L = 3: x = u - 0.75, u - 0.375, u - 0.25; column 0 gives partial values",
        &["paper_profile", "border", "border_partial", "single_channel"],
        "left-border-zeros-rule",
        p,
        (1, 1, 1, 6),
        &[3.0],
        Values::Dyadic,
    )
}

/// The same positions under the CUDA rule: x in (−1, 0) reads exactly 0.
pub fn left_border_zeroed_upstream_rule() -> CaseSpec {
    let p = params(
        Profile::Upstream,
        bins(4.0, 4.0, 3, 0.0),
        1.0,
        1,
        BorderRule::UpstreamCuda,
    );
    case(
        "left_border_zeroed_upstream_rule",
        "As the zeros-rule case under the CUDA rule: x in (-1, 0) reads exactly 0, elsewhere identical",
        &["upstream_profile", "border", "border_partial", "single_channel"],
        "left-border-upstream-rule",
        p,
        (1, 1, 1, 6),
        &[3.0],
        Values::Dyadic,
    )
}

/// Weights of 2⁻⁴⁰ on the second tap.
pub fn tiny_weight_kept_by_exact_backward() -> CaseSpec {
    let p = params(
        Profile::Upstream,
        bins(1.0, 1.0, 1, 0.0),
        1.0,
        1,
        BorderRule::UpstreamCuda,
    );
    case(
        "tiny_weight_kept_by_exact_backward",
        "f*L = 1 - 2^-40 at d = 1 m: x = u - 1 + 2^-40, so the second tap has weight 2^-40 < 1e-10",
        &[
            "upstream_profile",
            "tiny_weight",
            "single_level",
            "single_channel",
            "border",
        ],
        "tiny-weight",
        p,
        (1, 1, 1, 6),
        &[1.0 - 1.0 / (1u64 << 40) as f64],
        Values::Dyadic,
    )
}

/// D = 1, C = 1 with generic values.
pub fn single_level_single_channel() -> CaseSpec {
    let p = params(
        Profile::Paper,
        bins(3.0, 0.5, 1, 0.0),
        2.0,
        1,
        BorderRule::ZerosPadding,
    );
    case(
        "single_level_single_channel",
        "One level at 3 m, s_F = 2, f*L = 7.3: disparity 1.2166... feature px",
        &[
            "single_level",
            "single_channel",
            "feature_stride",
            "generic_values",
            "border",
            "border_partial",
        ],
        "single-level",
        p,
        (1, 1, 3, 5),
        &[7.3],
        Values::Generic,
    )
}

/// N = 2 with different calibrations.
pub fn batch_of_two_calibrations() -> CaseSpec {
    let p = params(
        Profile::Upstream,
        bins(2.0, 1.0, 4, 0.5),
        1.0,
        1,
        BorderRule::UpstreamCuda,
    );
    case(
        "batch_of_two_calibrations",
        "N = 2 with f*L = 5.5 and 13.25: each sample uses its own disparities",
        &["batch", "non_square", "generic_values", "border"],
        "batch",
        p,
        (2, 1, 2, 10),
        &[5.5, 13.25],
        Values::Generic,
    )
}

/// Every sample beyond the left border.
pub fn every_sample_beyond_the_left_border() -> CaseSpec {
    let p = params(
        Profile::Paper,
        bins(2.0, 1.0, 2, 0.0),
        1.0,
        1,
        BorderRule::ZerosPadding,
    );
    case(
        "every_sample_beyond_the_left_border",
        "f*L = 1e6: disparities of 5e5 px and more; the right half and d_feat_right are exactly 0",
        &["all_outside", "border"],
        "all-outside",
        p,
        (1, 2, 2, 4),
        &[1e6],
        Values::Dyadic,
    )
}

/// s_F = 2 and k = 2 together.
pub fn feature_stride_and_subsample_together() -> CaseSpec {
    let p = params(
        Profile::Paper,
        bins(2.0, 0.5, 4, 0.5),
        2.0,
        2,
        BorderRule::ZerosPadding,
    );
    case(
        "feature_stride_and_subsample_together",
        "s_F = 2 and k = 2, 4 levels from 2.25 m, f*L = 10: x = 2u - 5/d(w)",
        &[
            "feature_stride",
            "subsample",
            "generic_values",
            "border",
            "border_partial",
        ],
        "stride-and-subsample",
        p,
        (1, 3, 4, 8),
        &[10.0],
        Values::Generic,
    )
}

/// Every case, in file order.
pub fn all_cases() -> Vec<CaseSpec> {
    vec![
        paper_small_with_left_border(),
        upstream_small_subsampled(),
        paper_defaults_72_levels(),
        upstream_defaults_72_levels(),
        integer_disparity_exact_shift_upstream_rule(),
        integer_disparity_exact_shift_zeros_rule(),
        left_border_partial_values_zeros_rule(),
        left_border_zeroed_upstream_rule(),
        tiny_weight_kept_by_exact_backward(),
        single_level_single_channel(),
        batch_of_two_calibrations(),
        every_sample_beyond_the_left_border(),
        feature_stride_and_subsample_together(),
    ]
}

/// `fixtures/plane_sweep.json`.
pub fn fixture() -> Result<FixtureFile> {
    build_fixture(&PlaneSweepOp, NOTES, TOLERANCE, TOLERANCE, all_cases())
}
