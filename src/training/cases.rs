//! Golden cases for Eq. 5, the total loss (`fixtures/total_loss.json`).

use ndarray::Array0;

use crate::cases::{build_fixture, case_rng, CaseSpec};
use crate::fixtures::FixtureFile;
use crate::profile::Profile;
use crate::tensor::{to_dyn, TensorMap};
use crate::training::op::{TotalLossOp, GRADIENT_TOLERANCE, TOLERANCE};
use crate::training::total_loss::{forward, Terms, TotalLossParams, TERM_NAMES};
use crate::Result;

/// Every flag used in `total_loss.json`, defined once.
pub const NOTES: &[(&str, &str)] = &[
    ("paper_profile", "Eq. 5 as printed (paper assembly)."),
    ("upstream_profile", "The authors' assembly (liga.py, anchor_head_template.py, mmdet_2d_head.py)."),
    ("hand_computed", "Dyadic term values whose total is computed by hand in the comment (exact in f64)."),
    ("generic", "Random positive term values."),
    ("assembly_rounding", "Term values where the paper and upstream orders of addition give different f64 totals (by one unit in the last place); either is within tolerance."),
];

fn case(
    name: &'static str,
    comment: &str,
    flags: &[&'static str],
    profile: Profile,
    values: [f64; 10],
) -> CaseSpec {
    let p = TotalLossParams::for_profile(profile);
    let mut all = vec![match profile {
        Profile::Paper => "paper_profile",
        Profile::Upstream => "upstream_profile",
    }];
    all.extend_from_slice(flags);
    if flags.contains(&"assembly_rounding") {
        let t = Terms::from_array(values);
        let a = forward(&TotalLossParams::for_profile(Profile::Paper), &t).expect("valid");
        let b = forward(&TotalLossParams::for_profile(Profile::Upstream), &t).expect("valid");
        assert_ne!(a.l, b.l, "case {name} must separate the assemblies");
    }
    let mut rng = case_rng(name);
    let mut inputs = TensorMap::new();
    for (n, v) in TERM_NAMES.iter().zip(values) {
        inputs.insert(n.to_string(), to_dyn(Array0::from_elem((), v)));
    }
    inputs.insert(
        "d_L".into(),
        to_dyn(Array0::from_elem((), rng.dyadic_vec(1, 0.5, 1.5, 8)[0])),
    );
    CaseSpec {
        name,
        comment: comment.to_string(),
        flags: all,
        group: profile.name(),
        profile,
        params: serde_json::to_value(p).expect("params"),
        inputs,
    }
}

/// `L_depth = 1`, `L_cls = 2`, `L_L1 = 4`, `L_IoU = 8`, `L_dir = 10`, pairs 1 and 3, 2D
/// terms 0.5, 0.25, 0.125: `L = 1 + (2 + 2 + 8 + 2) + 4 + 0.875 = 19.875`.
const HAND: [f64; 10] = [1.0, 2.0, 4.0, 8.0, 10.0, 1.0, 3.0, 0.5, 0.25, 0.125];

/// Hand-computed total, paper assembly.
pub fn hand_computed_paper() -> CaseSpec {
    case(
        "hand_computed_paper",
        "L = 1 + (2 + 0.5*4 + 8 + 0.2*10) + (1 + 3) + (0.5 + 0.25 + 0.125) = 19.875",
        &["hand_computed"],
        Profile::Paper,
        HAND,
    )
}

/// Hand-computed total, upstream assembly.
pub fn hand_computed_upstream() -> CaseSpec {
    case(
        "hand_computed_upstream",
        "L = 19.875 as in the paper case; rpn_loss_iou is logged as 8 (before its weight)",
        &["hand_computed"],
        Profile::Upstream,
        HAND,
    )
}

fn random_terms(name: &str) -> [f64; 10] {
    let mut rng = case_rng(name);
    rng.next_u64();
    let v = rng.uniform_vec(10, 0.01, 2.0);
    std::array::from_fn(|i| v[i])
}

/// Random terms, paper assembly.
pub fn random_terms_paper() -> CaseSpec {
    case(
        "random_terms_paper",
        "Ten random term values",
        &["generic"],
        Profile::Paper,
        random_terms("random_terms_paper"),
    )
}

/// Random terms, upstream assembly.
pub fn random_terms_upstream() -> CaseSpec {
    case(
        "random_terms_upstream",
        "Ten random term values",
        &["generic"],
        Profile::Upstream,
        random_terms("random_terms_upstream"),
    )
}

/// `λ_cls L_cls = 1`, `λ_L1 L_L1 = 2⁻⁵³`, `λ_IoU L_IoU = 2⁻⁵³`: the paper adds them left
/// to right (`1 + 2⁻⁵³` rounds to 1, twice), upstream adds the two small ones first
/// (`1 + 2⁻⁵²`).
const ROUNDING: [f64; 10] = [
    0.0,
    1.0,
    2.220446049250313e-16,
    1.1102230246251565e-16,
    0.0,
    0.0,
    0.0,
    0.0,
    0.0,
    0.0,
];

/// The assemblies differ in the last bit, paper.
pub fn assembly_rounding_paper() -> CaseSpec {
    case(
        "assembly_rounding_paper",
        "L_cls = 1, L_reg_l1 = 2^-52, L_reg_iou = 2^-53: L = 1",
        &["assembly_rounding"],
        Profile::Paper,
        ROUNDING,
    )
}

/// The assemblies differ in the last bit, upstream.
pub fn assembly_rounding_upstream() -> CaseSpec {
    case(
        "assembly_rounding_upstream",
        "L_cls = 1, L_reg_l1 = 2^-52, L_reg_iou = 2^-53: L = 1 + 2^-52",
        &["assembly_rounding"],
        Profile::Upstream,
        ROUNDING,
    )
}

/// `fixtures/total_loss.json`.
pub fn fixture() -> Result<FixtureFile> {
    build_fixture(
        &TotalLossOp,
        NOTES,
        TOLERANCE,
        GRADIENT_TOLERANCE,
        vec![
            hand_computed_paper(),
            hand_computed_upstream(),
            random_terms_paper(),
            random_terms_upstream(),
            assembly_rounding_paper(),
            assembly_rounding_upstream(),
        ],
    )
}
