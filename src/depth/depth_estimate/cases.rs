//! Golden cases for the global and local soft-argmin, supp. Eq. S4
//! (`fixtures/depth_estimate.json`).
//!
//! The dyadic cases use 8 levels (`z_min = 2`, `v_d = 0.5`) and one row of pixels whose
//! logits each probe one rule: generic, a peak at the first level, a peak at the last,
//! flat (every window ties), two equal peaks (argmax tie), and a distribution whose
//! best 5-sum window is not centred on its argmax.

use ndarray::{Array3, Array4};

use crate::cases::{build_fixture, case_rng, CaseSpec};
use crate::depth_bins::DepthBins;
use crate::depth_estimate::op::{DepthEstimateOp, TOLERANCE};
use crate::depth_estimate::{DepthEstimateParams, WindowRule, LOCAL_WINDOW};
use crate::fixtures::FixtureFile;
use crate::profile::Profile;
use crate::tensor::{to_dyn, TensorMap};
use crate::Result;

/// Every flag used in `depth_estimate.json`, defined once.
pub const NOTES: &[(&str, &str)] = &[
    (
        "paper_profile",
        "Window centred on the argmax, truncated at the first and last levels; offset 0.",
    ),
    (
        "upstream_profile",
        "Window of 5 with the largest probability sum, always inside; offset 0.5.",
    ),
    (
        "default_params",
        "The profile's full default parameters (288 levels over [2, 59.6] m).",
    ),
    ("generic_logits", "A pixel with logits uniform in [-3, 3)."),
    (
        "peak_first",
        "A pixel peaked at level 0: the centred window is truncated to [0, 2].",
    ),
    (
        "peak_last",
        "A pixel peaked at level D - 1: the centred window is truncated to [D - 3, D - 1].",
    ),
    (
        "flat_logits",
        "A pixel with constant logits: every window ties; the lowest start wins.",
    ),
    (
        "argmax_tie",
        "A pixel with two equal maxima: the lower level is the argmax.",
    ),
    (
        "window_differs",
        "A pixel whose best 5-sum window is not centred on its argmax.",
    ),
    ("batch", "N = 2."),
];

fn dyadic_params(profile: Profile) -> DepthEstimateParams {
    DepthEstimateParams {
        profile,
        depth_bins: DepthBins {
            z_min: 2.0,
            v_d: 0.5,
            count: 8,
            offset: match profile {
                Profile::Paper => 0.0,
                Profile::Upstream => 0.5,
            },
        },
        window: LOCAL_WINDOW,
        window_rule: match profile {
            Profile::Paper => WindowRule::CentredOnArgmax,
            Profile::Upstream => WindowRule::BestSum,
        },
    }
}

fn spec(
    name: &'static str,
    comment: &str,
    flags: &[&'static str],
    group: &'static str,
    params: DepthEstimateParams,
    cost: Array4<f64>,
    d_depth_global: Array3<f64>,
) -> CaseSpec {
    let mut inputs = TensorMap::new();
    inputs.insert("cost".into(), to_dyn(cost));
    inputs.insert("d_depth_global".into(), to_dyn(d_depth_global));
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

/// The six probe pixels as `(N, 8, 1, 6)` logits.
fn probe_logits(rng: &mut crate::rng::SeededRng, n: usize) -> Array4<f64> {
    let d = 8;
    let mut cost = Array4::zeros((n, d, 1, 6));
    for s in 0..n {
        let generic = rng.uniform_vec(d, -3.0, 3.0);
        // Bimodal: argmax at level 1 (value 3) but levels 4..7 hold more mass together.
        let window_differs = [0.0, 3.0, 0.0, 0.0, 2.5, 2.5, 2.5, 2.5];
        for w in 0..d {
            cost[[s, w, 0, 0]] = generic[w];
            cost[[s, w, 0, 1]] = if w == 0 { 5.0 } else { 0.0 };
            cost[[s, w, 0, 2]] = if w == d - 1 { 5.0 } else { 0.0 };
            cost[[s, w, 0, 3]] = -1.25;
            cost[[s, w, 0, 4]] = if w == 2 || w == 5 { 4.0 } else { 0.0 };
            cost[[s, w, 0, 5]] = window_differs[w];
        }
    }
    cost
}

fn probes(name: &'static str, group: &'static str, profile: Profile, n: usize) -> CaseSpec {
    let params = dyadic_params(profile);
    let mut rng = case_rng(name);
    let cost = probe_logits(&mut rng, n);
    let g = Array3::from_shape_vec((n, 1, 6), rng.uniform_vec(n * 6, -1.0, 1.0)).expect("shape");
    let mut flags = vec![
        if profile == Profile::Paper {
            "paper_profile"
        } else {
            "upstream_profile"
        },
        "generic_logits",
        "peak_first",
        "peak_last",
        "flat_logits",
        "argmax_tie",
        "window_differs",
    ];
    if n > 1 {
        flags.push("batch");
    }
    spec(
        name,
        "six probe pixels: generic, peak first, peak last, flat, argmax tie, window differs",
        &flags,
        group,
        params,
        cost,
        g,
    )
}

/// Probe pixels, paper rule.
pub fn probes_paper() -> CaseSpec {
    probes("probes_paper", "paper-dyadic", Profile::Paper, 1)
}

/// Probe pixels, upstream rule.
pub fn probes_upstream() -> CaseSpec {
    probes("probes_upstream", "upstream-dyadic", Profile::Upstream, 1)
}

/// Probe pixels twice (N = 2, generic pixel differs), upstream rule.
pub fn probes_batch_upstream() -> CaseSpec {
    probes(
        "probes_batch_upstream",
        "upstream-dyadic",
        Profile::Upstream,
        2,
    )
}

fn defaults(name: &'static str, group: &'static str, profile: Profile) -> CaseSpec {
    let params = DepthEstimateParams::for_profile(profile);
    let d = params.depth_bins.count;
    let mut rng = case_rng(name);
    let mut cost =
        Array4::from_shape_vec((1, d, 1, 2), rng.uniform_vec(d * 2, -3.0, 3.0)).expect("shape");
    // Pixel 1: a sharp peak at level 1 (second level) over generic logits.
    cost[[0, 1, 0, 1]] = 12.0;
    let g = Array3::from_shape_vec((1, 1, 2), rng.uniform_vec(2, -1.0, 1.0)).expect("shape");
    spec(
        name,
        "default parameters: a generic pixel and one peaked at level 1",
        &[
            if profile == Profile::Paper {
                "paper_profile"
            } else {
                "upstream_profile"
            },
            "default_params",
            "generic_logits",
            "peak_first",
        ],
        group,
        params,
        cost,
        g,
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

/// Every case, in file order.
pub fn all_cases() -> Vec<CaseSpec> {
    vec![
        probes_paper(),
        probes_upstream(),
        probes_batch_upstream(),
        defaults_paper(),
        defaults_upstream(),
    ]
}

/// `fixtures/depth_estimate.json`.
pub fn fixture() -> Result<FixtureFile> {
    build_fixture(&DepthEstimateOp, NOTES, TOLERANCE, TOLERANCE, all_cases())
}
