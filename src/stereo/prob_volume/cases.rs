//! Golden cases for the probability volume (`fixtures/prob_volume.json`).

use crate::cases::{build_fixture, case_rng, CaseSpec};
use crate::fixtures::FixtureFile;
use crate::prob_volume::op::{ProbVolumeOp, TOLERANCE};
use crate::prob_volume::ProbVolumeParams;
use crate::profile::Profile;
use crate::tensor::{from_flat, TensorMap};
use crate::Result;

/// Every flag used in `prob_volume.json`, defined once.
pub const NOTES: &[(&str, &str)] = &[
    ("paper_profile", "Paper profile (same rule as upstream: the paper does not say how it upsamples)."),
    ("upstream_profile", "Upstream profile: nn.Upsample(scale_factor=4, trilinear, align_corners=True) then softmax over depth."),
    ("default_params", "Factor 4 on every axis."),
    ("single_level", "D = 1 before upsampling: every output level copies level 0 (scale 0)."),
    ("large_costs", "Costs of magnitude ~700: exp would overflow without subtracting the per-pixel maximum."),
    ("anisotropic_scale", "Different factors per axis."),
    ("batch", "N = 2."),
];

fn case(
    name: &'static str,
    comment: &str,
    flags: &[&'static str],
    group: &'static str,
    p: ProbVolumeParams,
    shape: [usize; 4],
    (lo, hi): (f64, f64),
) -> CaseSpec {
    let mut rng = case_rng(name);
    let [n, d, h, w] = shape;
    let [sd, sh, sw] = p.scale;
    let out = [n, d * sd, h * sh, w * sw];
    let len: usize = out.iter().product();
    let mut inputs = TensorMap::new();
    inputs.insert(
        "cost".into(),
        from_flat(&shape, rng.uniform_vec(n * d * h * w, lo, hi)).expect("shape"),
    );
    inputs.insert(
        "d_upsampled_cost".into(),
        from_flat(&out, rng.uniform_vec(len, -1.0, 1.0)).expect("shape"),
    );
    inputs.insert(
        "d_depth_probability".into(),
        from_flat(&out, rng.uniform_vec(len, -1.0, 1.0)).expect("shape"),
    );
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

/// Factor 4 on a (3, 2, 3) cost.
pub fn upstream_factor_four() -> CaseSpec {
    case(
        "upstream_factor_four",
        "Cost (1, 3, 2, 3) upsampled 4x to (12, 8, 12), softmax over the 12 levels",
        &["upstream_profile", "default_params"],
        "upstream-default",
        ProbVolumeParams::for_profile(Profile::Upstream),
        [1, 3, 2, 3],
        (-3.0, 3.0),
    )
}

/// The paper profile's defaults.
pub fn paper_factor_four() -> CaseSpec {
    case(
        "paper_factor_four",
        "Cost (1, 2, 2, 2) upsampled 4x to (8, 8, 8)",
        &["paper_profile", "default_params"],
        "paper-default",
        ProbVolumeParams::for_profile(Profile::Paper),
        [1, 2, 2, 2],
        (-3.0, 3.0),
    )
}

/// D = 1.
pub fn single_level_cost() -> CaseSpec {
    case(
        "single_level_cost",
        "D = 1 upsampled to 4 levels: P_st = 1/4 everywhere; d_cost gets only the d_upsampled_cost part",
        &["upstream_profile", "single_level", "anisotropic_scale"],
        "anisotropic",
        ProbVolumeParams { profile: Profile::Upstream, scale: [4, 1, 2] },
        [1, 1, 2, 3],
        (-3.0, 3.0),
    )
}

/// Costs near 700.
pub fn large_costs_stable_softmax() -> CaseSpec {
    case(
        "large_costs_stable_softmax",
        "Costs uniform in [690, 710]: exp(700) overflows f64, exp(x - max) does not",
        &["upstream_profile", "large_costs", "anisotropic_scale"],
        "anisotropic",
        ProbVolumeParams {
            profile: Profile::Upstream,
            scale: [4, 1, 2],
        },
        [1, 3, 1, 2],
        (690.0, 710.0),
    )
}

/// N = 2.
pub fn batch_of_two() -> CaseSpec {
    case(
        "batch_of_two",
        "N = 2, factors (3, 2, 1)",
        &["upstream_profile", "batch", "anisotropic_scale"],
        "batch",
        ProbVolumeParams {
            profile: Profile::Upstream,
            scale: [3, 2, 1],
        },
        [2, 2, 2, 2],
        (-2.0, 2.0),
    )
}

/// Every case, in file order.
pub fn all_cases() -> Vec<CaseSpec> {
    vec![
        upstream_factor_four(),
        paper_factor_four(),
        single_level_cost(),
        large_costs_stable_softmax(),
        batch_of_two(),
    ]
}

/// `fixtures/prob_volume.json`.
pub fn fixture() -> Result<FixtureFile> {
    build_fixture(&ProbVolumeOp, NOTES, TOLERANCE, TOLERANCE, all_cases())
}
