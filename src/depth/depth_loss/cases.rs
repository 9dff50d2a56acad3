//! Golden cases for the depth loss, Eq. 6 / S3 (`fixtures/depth_loss.json`).
//!
//! Most cases use dyadic levels (`z_min = 2`, `v_d = 0.5`, 8 levels, valid range
//! (2, 6)) so that "on a centre" and "exactly halfway" are exact in f64. Their cost has
//! four rows of logits (generic, very peaked, flat, ±1000) and eight columns of
//! ground-truth depth ([`edge_depths`]), so every variant meets every edge case.

use ndarray::{Array0, Array3, Array4};

use crate::cases::{build_fixture, case_rng, CaseSpec};
use crate::depth_bins::DepthBins;
use crate::depth_loss::op::{DepthLossOp, TOLERANCE};
use crate::depth_loss::{DepthLossParams, Target};
use crate::fixtures::FixtureFile;
use crate::profile::Profile;
use crate::rng::SeededRng;
use crate::tensor::{to_dyn, TensorMap};
use crate::Result;

/// Every flag used in `depth_loss.json`, defined once.
pub const NOTES: &[(&str, &str)] = &[
    ("paper_profile", "Parameters follow the paper profile (offset 0; hard = nearest level; Gaussian/Laplacian divided by their sum)."),
    ("upstream_profile", "Parameters follow the upstream profile (offset 0.5; hard = bilinear >= 0.5; Gaussian/Laplacian divided by max(sum, 1))."),
    ("default_params", "The profile's full default parameters (288 levels over [2, 59.6] m, interval 0.2 m)."),
    ("bilinear", "Target of Eq. 6: max(1 - |d* - d(w)| / v_d, 0)."),
    ("hard_assigned", "Hard-assigned target (Table 4)."),
    ("gaussian", "Gaussian target (Table 4)."),
    ("laplacian", "Laplacian target (Table 4)."),
    ("on_centre", "Some d* equals a level d(w) exactly."),
    ("halfway", "Some d* lies exactly halfway between two levels (upstream hard target: two ones; paper: the lower level)."),
    ("below_first", "Some d* is valid but below the first level (upstream) or within a quarter interval above it (paper, whose first level is z_min)."),
    ("above_last", "Some d* is valid but above the last level: the bilinear target sums to less than 1."),
    ("at_range_ends", "Some d* equals valid_min or valid_max exactly: invalid (strict inequalities)."),
    ("no_point", "Some d* is 0 (no LiDAR point): invalid."),
    ("generic_depth", "Some d* is a generic f64 between levels."),
    ("peaked_logits", "One row of logits is 60 at one level and 0 elsewhere (softmax nearly one-hot)."),
    ("flat_logits", "One row of logits is constant (softmax uniform)."),
    ("extreme_logits", "One row of logits is +-1000 (log-probabilities near -2000; only max subtraction keeps them finite)."),
    ("generic_logits", "One row of logits is uniform in [-3, 3)."),
    ("no_valid_pixel", "No pixel is valid: loss +0.0 and a zero gradient."),
    ("clamp_active", "A narrow Gaussian whose weights sum to less than 1: the upstream clamp leaves them unnormalised."),
    ("cost_is_log_target", "The cost equals log p* where p* > 0 and is very negative elsewhere: the gradient is close to 0 (the minimiser)."),
    ("batch", "N = 2 with different numbers of valid pixels per sample."),
    ("negative_cotangent", "d_loss is not 1."),
];

/// Dyadic levels: `z_min = 2`, `v_d = 0.5`, 8 levels, offset by profile.
fn dyadic_bins(profile: Profile) -> DepthBins {
    DepthBins {
        z_min: 2.0,
        v_d: 0.5,
        count: 8,
        offset: match profile {
            Profile::Paper => 0.0,
            Profile::Upstream => 0.5,
        },
    }
}

fn dyadic_params(profile: Profile, target: Target) -> DepthLossParams {
    DepthLossParams {
        profile,
        depth_bins: dyadic_bins(profile),
        valid_min: 2.0,
        valid_max: 6.0,
        target,
    }
}

/// The eight ground-truth depths of the edge-case columns for `bins` and the valid
/// range `(lo, hi)`: on the centre `d(2)`; halfway between `d(4)` and `d(5)`;
/// `lo + v_d/4`; `hi − v_d/4`; `lo`; `hi`; 0; a generic 4.3.
pub fn edge_depths(bins: &DepthBins, (lo, hi): (f64, f64)) -> [f64; 8] {
    let q = bins.v_d / 4.0;
    [
        bins.depth(2),
        (bins.depth(4) + bins.depth(5)) / 2.0,
        lo + q,
        hi - q,
        lo,
        hi,
        0.0,
        4.3,
    ]
}

/// Four rows of logits over `d` levels and `w` columns: generic, peaked (60 at level
/// 3), flat (0.75), ±1000 (random signs, at least one of each), as `(1, d, 4, w)`.
fn edge_logits(rng: &mut SeededRng, d: usize, w: usize) -> Array4<f64> {
    let mut cost = Array4::zeros((1, d, 4, w));
    for u in 0..w {
        let generic = rng.uniform_vec(d, -3.0, 3.0);
        for l in 0..d {
            cost[[0, l, 0, u]] = generic[l];
            cost[[0, l, 1, u]] = if l == 3 { 60.0 } else { 0.0 };
            cost[[0, l, 2, u]] = 0.75;
            let sign = if l == 0 {
                1.0
            } else if l == 1 {
                -1.0
            } else if rng.uniform01() < 0.5 {
                1.0
            } else {
                -1.0
            };
            cost[[0, l, 3, u]] = 1000.0 * sign;
        }
    }
    cost
}

fn inputs(cost: Array4<f64>, depth_gt: Array3<f64>, d_loss: f64) -> TensorMap {
    let mut map = TensorMap::new();
    map.insert("cost".into(), to_dyn(cost));
    map.insert("depth_gt".into(), to_dyn(depth_gt));
    map.insert("d_loss".into(), to_dyn(Array0::from_elem((), d_loss)));
    map
}

fn spec(
    name: &'static str,
    comment: &str,
    flags: &[&'static str],
    group: &'static str,
    params: DepthLossParams,
    inputs: TensorMap,
) -> CaseSpec {
    CaseSpec {
        name,
        comment: comment.to_string(),
        flags: flags.to_vec(),
        group,
        profile: params.profile,
        params: serde_json::to_value(params).expect("params serialize"),
        inputs,
    }
}

const EDGE_FLAGS: [&str; 11] = [
    "on_centre",
    "halfway",
    "below_first",
    "above_last",
    "at_range_ends",
    "no_point",
    "generic_depth",
    "peaked_logits",
    "flat_logits",
    "extreme_logits",
    "generic_logits",
];

/// One case: the edge-case grid for `target` under `profile`.
fn edge_case(
    name: &'static str,
    group: &'static str,
    variant_flag: &'static str,
    profile: Profile,
    target: Target,
) -> CaseSpec {
    let params = dyadic_params(profile, target);
    let mut rng = case_rng(name);
    let depths = edge_depths(&params.depth_bins, (params.valid_min, params.valid_max));
    let cost = edge_logits(&mut rng, params.depth_bins.count, depths.len());
    let gt = Array3::from_shape_fn((1, 4, depths.len()), |(_, _, u)| depths[u]);
    let mut flags = vec![profile_flag(profile), variant_flag];
    flags.extend_from_slice(&EDGE_FLAGS);
    spec(
        name,
        &format!(
            "{variant_flag} target, {profile} profile: 4 rows of logits (generic, peaked, flat, +-1000) x 8 edge-case depths, dyadic levels"
        ),
        &flags,
        group,
        params,
        inputs(cost, gt, 1.0),
    )
}

fn profile_flag(profile: Profile) -> &'static str {
    match profile {
        Profile::Paper => "paper_profile",
        Profile::Upstream => "upstream_profile",
    }
}

/// Bilinear (Eq. 6), paper levels.
pub fn bilinear_edge_cases_paper() -> CaseSpec {
    edge_case(
        "bilinear_edge_cases_paper",
        "bilinear-paper-dyadic",
        "bilinear",
        Profile::Paper,
        Target::Bilinear,
    )
}

/// Bilinear (Eq. 6), upstream levels.
pub fn bilinear_edge_cases_upstream() -> CaseSpec {
    edge_case(
        "bilinear_edge_cases_upstream",
        "bilinear-upstream-dyadic",
        "bilinear",
        Profile::Upstream,
        Target::Bilinear,
    )
}

/// Hard-assigned, paper rule (nearest level).
pub fn hard_assigned_edge_cases_paper() -> CaseSpec {
    edge_case(
        "hard_assigned_edge_cases_paper",
        "hard-paper-dyadic",
        "hard_assigned",
        Profile::Paper,
        Target::hard_assigned(Profile::Paper),
    )
}

/// Hard-assigned, upstream rule (threshold at 0.5).
pub fn hard_assigned_edge_cases_upstream() -> CaseSpec {
    edge_case(
        "hard_assigned_edge_cases_upstream",
        "hard-upstream-dyadic",
        "hard_assigned",
        Profile::Upstream,
        Target::hard_assigned(Profile::Upstream),
    )
}

/// Gaussian σ = 0.2, divided by the sum.
pub fn gaussian_edge_cases_paper() -> CaseSpec {
    edge_case(
        "gaussian_edge_cases_paper",
        "gaussian-0.2-paper-dyadic",
        "gaussian",
        Profile::Paper,
        Target::gaussian(Profile::Paper, 0.2),
    )
}

/// Gaussian σ = 0.2, divided by max(sum, 1).
pub fn gaussian_edge_cases_upstream() -> CaseSpec {
    edge_case(
        "gaussian_edge_cases_upstream",
        "gaussian-0.2-upstream-dyadic",
        "gaussian",
        Profile::Upstream,
        Target::gaussian(Profile::Upstream, 0.2),
    )
}

/// Laplacian λ = 0.2, divided by the sum.
pub fn laplacian_edge_cases_paper() -> CaseSpec {
    edge_case(
        "laplacian_edge_cases_paper",
        "laplacian-0.2-paper-dyadic",
        "laplacian",
        Profile::Paper,
        Target::laplacian(Profile::Paper, 0.2),
    )
}

/// Laplacian λ = 0.2, divided by max(sum, 1).
pub fn laplacian_edge_cases_upstream() -> CaseSpec {
    edge_case(
        "laplacian_edge_cases_upstream",
        "laplacian-0.2-upstream-dyadic",
        "laplacian",
        Profile::Upstream,
        Target::laplacian(Profile::Upstream, 0.2),
    )
}

/// Gaussian σ = 0.8 (Table 4's widest), upstream clamp.
pub fn gaussian_wide_edge_cases_upstream() -> CaseSpec {
    edge_case(
        "gaussian_wide_edge_cases_upstream",
        "gaussian-0.8-upstream-dyadic",
        "gaussian",
        Profile::Upstream,
        Target::gaussian(Profile::Upstream, 0.8),
    )
}

/// Laplacian λ = 0.8, paper normalisation.
pub fn laplacian_wide_edge_cases_paper() -> CaseSpec {
    edge_case(
        "laplacian_wide_edge_cases_paper",
        "laplacian-0.8-paper-dyadic",
        "laplacian",
        Profile::Paper,
        Target::laplacian(Profile::Paper, 0.8),
    )
}

/// A narrow Gaussian (σ = 0.05 = v_d / 10) halfway between levels: upstream's weights
/// sum to about 2·exp(−12.5) < 1 and stay unnormalised; the paper's sum to 1.
fn narrow_gaussian(name: &'static str, group: &'static str, profile: Profile) -> CaseSpec {
    let params = dyadic_params(profile, Target::gaussian(profile, 0.05));
    let mut rng = case_rng(name);
    let b = params.depth_bins;
    let depths = [
        (b.depth(1) + b.depth(2)) / 2.0,
        b.depth(3),
        b.depth(5) + 0.1,
    ];
    let cost = Array4::from_shape_vec((1, b.count, 1, 3), rng.uniform_vec(b.count * 3, -3.0, 3.0))
        .expect("shape");
    let gt = Array3::from_shape_vec((1, 1, 3), depths.to_vec()).expect("shape");
    spec(
        name,
        "Gaussian sigma = 0.05: halfway, on a centre, and 0.1 m off a centre",
        &[
            profile_flag(profile),
            "gaussian",
            "clamp_active",
            "halfway",
            "on_centre",
            "generic_logits",
        ],
        group,
        params,
        inputs(cost, gt, 1.0),
    )
}

/// Narrow Gaussian, paper normalisation.
pub fn narrow_gaussian_paper() -> CaseSpec {
    narrow_gaussian(
        "narrow_gaussian_paper",
        "gaussian-0.05-paper-dyadic",
        Profile::Paper,
    )
}

/// Narrow Gaussian, upstream clamp.
pub fn narrow_gaussian_upstream() -> CaseSpec {
    narrow_gaussian(
        "narrow_gaussian_upstream",
        "gaussian-0.05-upstream-dyadic",
        Profile::Upstream,
    )
}

/// The profile's full defaults (288 levels) on two pixels: just above `z_min` and just
/// below `z_max` (below the first and above the last upstream centre), generic logits.
fn defaults(name: &'static str, group: &'static str, profile: Profile) -> CaseSpec {
    let params = DepthLossParams::for_profile(profile);
    let d = params.depth_bins.count;
    let mut rng = case_rng(name);
    let cost =
        Array4::from_shape_vec((1, d, 1, 2), rng.uniform_vec(d * 2, -3.0, 3.0)).expect("shape");
    let gt = Array3::from_shape_vec((1, 1, 2), vec![2.05, 59.55]).expect("shape");
    spec(
        name,
        "default parameters, d* = 2.05 and 59.55 m",
        &[
            profile_flag(profile),
            "default_params",
            "bilinear",
            "below_first",
            "above_last",
            "generic_logits",
        ],
        group,
        params,
        inputs(cost, gt, 1.0),
    )
}

/// Paper defaults.
pub fn defaults_paper() -> CaseSpec {
    defaults("defaults_paper", "defaults-paper", Profile::Paper)
}

/// Upstream defaults.
pub fn defaults_upstream() -> CaseSpec {
    defaults("defaults_upstream", "defaults-upstream", Profile::Upstream)
}

fn no_valid(name: &'static str, group: &'static str, profile: Profile, target: Target) -> CaseSpec {
    let params = dyadic_params(profile, target);
    let mut rng = case_rng(name);
    let d = params.depth_bins.count;
    let cost =
        Array4::from_shape_vec((1, d, 1, 4), rng.uniform_vec(d * 4, -3.0, 3.0)).expect("shape");
    let gt = Array3::from_shape_vec((1, 1, 4), vec![0.0, 2.0, 6.0, 7.5]).expect("shape");
    spec(
        name,
        "every d* is 0, valid_min, valid_max or beyond: no valid pixel",
        &[
            profile_flag(profile),
            "no_valid_pixel",
            "at_range_ends",
            "no_point",
            "generic_logits",
        ],
        group,
        params,
        inputs(cost, gt, 1.0),
    )
}

/// No valid pixel, paper bilinear.
pub fn no_valid_pixel_paper() -> CaseSpec {
    no_valid(
        "no_valid_pixel_paper",
        "bilinear-paper-dyadic",
        Profile::Paper,
        Target::Bilinear,
    )
}

/// No valid pixel, upstream Laplacian.
pub fn no_valid_pixel_upstream() -> CaseSpec {
    no_valid(
        "no_valid_pixel_upstream",
        "laplacian-0.2-upstream-dyadic",
        Profile::Upstream,
        Target::laplacian(Profile::Upstream, 0.2),
    )
}

/// The cost is `log p*` where `p* > 0` and −50 elsewhere, for a target summing to 1
/// (paper Gaussian): near the minimiser the gradient nearly vanishes.
pub fn cost_is_log_target_paper() -> CaseSpec {
    let target = Target::gaussian(Profile::Paper, 0.2);
    let params = dyadic_params(Profile::Paper, target);
    let b = params.depth_bins;
    let d_star = 3.4;
    let mut p = vec![0.0; b.count];
    crate::depth_loss::target_distribution(&target, &b, d_star, &mut p);
    let cost = Array4::from_shape_fn((1, b.count, 1, 1), |(_, w, _, _)| {
        if p[w] > 0.0 {
            libm::log(p[w])
        } else {
            -50.0
        }
    });
    let gt = Array3::from_elem((1, 1, 1), d_star);
    spec(
        "cost_is_log_target_paper",
        "cost = log p* (Gaussian sigma = 0.2, paper): gradient ~ 0",
        &[
            "paper_profile",
            "gaussian",
            "cost_is_log_target",
            "generic_depth",
        ],
        "gaussian-0.2-paper-dyadic",
        params,
        inputs(cost, gt, 1.0),
    )
}

/// N = 2: sample 0 has three valid pixels, sample 1 one; `d_loss = −2.5`.
pub fn batch_of_two_upstream() -> CaseSpec {
    let params = dyadic_params(Profile::Upstream, Target::hard_assigned(Profile::Upstream));
    let mut rng = case_rng("batch_of_two_upstream");
    let d = params.depth_bins.count;
    let cost =
        Array4::from_shape_vec((2, d, 1, 3), rng.uniform_vec(2 * d * 3, -3.0, 3.0)).expect("shape");
    let gt = Array3::from_shape_vec((2, 1, 3), vec![2.3, 4.0, 5.1, 0.0, 3.5, 0.0]).expect("shape");
    spec(
        "batch_of_two_upstream",
        "two samples with 3 and 1 valid pixels: one mean over all 4",
        &[
            "upstream_profile",
            "hard_assigned",
            "batch",
            "negative_cotangent",
            "halfway",
            "no_point",
            "generic_logits",
        ],
        "hard-upstream-dyadic",
        params,
        inputs(cost, gt, -2.5),
    )
}

/// Every case, in file order.
pub fn all_cases() -> Vec<CaseSpec> {
    vec![
        bilinear_edge_cases_paper(),
        bilinear_edge_cases_upstream(),
        hard_assigned_edge_cases_paper(),
        hard_assigned_edge_cases_upstream(),
        gaussian_edge_cases_paper(),
        gaussian_edge_cases_upstream(),
        laplacian_edge_cases_paper(),
        laplacian_edge_cases_upstream(),
        gaussian_wide_edge_cases_upstream(),
        laplacian_wide_edge_cases_paper(),
        narrow_gaussian_paper(),
        narrow_gaussian_upstream(),
        defaults_paper(),
        defaults_upstream(),
        no_valid_pixel_paper(),
        no_valid_pixel_upstream(),
        cost_is_log_target_paper(),
        batch_of_two_upstream(),
    ]
}

/// `fixtures/depth_loss.json`.
pub fn fixture() -> Result<FixtureFile> {
    build_fixture(&DepthLossOp, NOTES, TOLERANCE, TOLERANCE, all_cases())
}
