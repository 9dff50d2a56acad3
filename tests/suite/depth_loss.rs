//! Conformance tests for the depth loss (Eq. 6 / S3), the depth estimates (Eq. S4) and
//! the Table 4 metrics: gradient and adjoint checks, properties, edge cases, errors,
//! and fixture drift.

use liga_ref::depth_bins::DepthBins;
use liga_ref::depth_estimate::{self, DepthEstimateParams, WindowRule};
use liga_ref::depth_loss::{
    self, full_resolution_bins, target_distribution, DepthLossParams, HardRule, Normalisation,
    Target,
};
use liga_ref::depth_metrics::{self, DepthMetricsParams, MedianRule};
use liga_ref::gradcheck::{
    check_adjoint, check_gradient, dot, jvp_by_central_difference, Blocks, FiniteDifference,
    Tolerance,
};
use liga_ref::profile::Profile;
use liga_ref::registry;
use liga_ref::rng::SeededRng;
use liga_ref::Error;
use ndarray::{Array3, Array4};
use proptest::prelude::*;

fn small_bins(profile: Profile) -> DepthBins {
    DepthBins {
        z_min: 2.0,
        v_d: 0.5,
        count: 8,
        offset: if profile == Profile::Paper { 0.0 } else { 0.5 },
    }
}

fn small_params(profile: Profile, target: Target) -> DepthLossParams {
    DepthLossParams {
        profile,
        depth_bins: small_bins(profile),
        valid_min: 2.0,
        valid_max: 6.0,
        target,
    }
}

/// Every target variant of Table 4 under `profile`.
fn variants(profile: Profile) -> Vec<Target> {
    vec![
        Target::Bilinear,
        Target::hard_assigned(profile),
        Target::gaussian(profile, 0.2),
        Target::gaussian(profile, 0.8),
        Target::laplacian(profile, 0.2),
        Target::laplacian(profile, 0.8),
    ]
}

/// Random logits `(N, D, H, W)` and a depth map with valid and invalid pixels kept away
/// from nothing in particular (the loss is smooth in the cost everywhere).
fn random_inputs(seed: u64, n: usize, d: usize, h: usize, w: usize) -> (Array4<f64>, Array3<f64>) {
    let mut rng = SeededRng::new(seed);
    let cost =
        Array4::from_shape_vec((n, d, h, w), rng.uniform_vec(n * d * h * w, -3.0, 3.0)).unwrap();
    let gt = Array3::from_shape_fn((n, h, w), |(_, v, u)| {
        let z = rng.uniform(1.5, 6.5);
        if (v + u) % 4 == 3 {
            0.0
        } else {
            z
        }
    });
    (cost, gt)
}

#[test]
fn loss_gradient_matches_central_differences_for_every_variant_and_profile() {
    for profile in Profile::ALL {
        for (k, target) in variants(profile).into_iter().enumerate() {
            let params = small_params(profile, target);
            let (cost, gt) = random_inputs(100 + k as u64, 2, 8, 2, 3);
            let d_loss = 0.7;
            let analytic = depth_loss::backward(cost.view(), gt.view(), &params, d_loss).unwrap();
            let shape = cost.shape().to_vec();
            let loss = |x: &[f64]| {
                let c = Array4::from_shape_vec(cost.dim(), x.to_vec()).unwrap();
                d_loss
                    * depth_loss::forward(c.view(), gt.view(), &params)
                        .unwrap()
                        .loss
            };
            check_gradient(
                &format!("depth_loss {profile} {target:?}"),
                loss,
                cost.as_slice().unwrap(),
                analytic.as_slice().unwrap(),
                &Blocks::single("cost", &shape),
                &FiniteDifference::default(),
            )
            .unwrap();
        }
    }
}

#[test]
fn loss_backward_passes_the_adjoint_test() {
    for profile in Profile::ALL {
        for (k, target) in variants(profile).into_iter().enumerate() {
            let params = small_params(profile, target);
            let (cost, gt) = random_inputs(200 + k as u64, 1, 8, 3, 2);
            let mut rng = SeededRng::new(300 + k as u64);
            let u = rng.uniform_vec(cost.len(), -1.0, 1.0);
            let v = [rng.uniform(-2.0, 2.0)];
            let j_u = jvp_by_central_difference(
                |x| {
                    let c = Array4::from_shape_vec(cost.dim(), x.to_vec()).unwrap();
                    vec![
                        depth_loss::forward(c.view(), gt.view(), &params)
                            .unwrap()
                            .loss,
                    ]
                },
                cost.as_slice().unwrap(),
                &u,
                1e-6,
            );
            let jt_v = depth_loss::backward(cost.view(), gt.view(), &params, v[0]).unwrap();
            check_adjoint(
                &format!("depth_loss adjoint {profile} {target:?}"),
                &j_u,
                &v,
                &u,
                jt_v.as_slice().unwrap(),
                Tolerance::new(1e-9, 1e-7),
            )
            .unwrap();
        }
    }
}

#[test]
fn global_soft_argmin_gradient_and_adjoint() {
    for profile in Profile::ALL {
        let params = DepthEstimateParams {
            profile,
            depth_bins: small_bins(profile),
            window: 5,
            window_rule: if profile == Profile::Paper {
                WindowRule::CentredOnArgmax
            } else {
                WindowRule::BestSum
            },
        };
        let (cost, _) = random_inputs(400, 2, 8, 2, 2);
        let mut rng = SeededRng::new(401);
        let g = Array3::from_shape_vec((2, 2, 2), rng.uniform_vec(8, -1.0, 1.0)).unwrap();
        let analytic = depth_estimate::backward(cost.view(), &params, g.view()).unwrap();
        let forward = |x: &[f64]| {
            let c = Array4::from_shape_vec(cost.dim(), x.to_vec()).unwrap();
            depth_estimate::forward(c.view(), &params)
                .unwrap()
                .depth_global
                .iter()
                .copied()
                .collect::<Vec<f64>>()
        };
        let g_flat: Vec<f64> = g.iter().copied().collect();
        check_gradient(
            "soft-argmin",
            |x| dot(&forward(x), &g_flat),
            cost.as_slice().unwrap(),
            analytic.as_slice().unwrap(),
            &Blocks::single("cost", cost.shape()),
            &FiniteDifference::default(),
        )
        .unwrap();
        let u = rng.uniform_vec(cost.len(), -1.0, 1.0);
        let j_u = jvp_by_central_difference(forward, cost.as_slice().unwrap(), &u, 1e-6);
        check_adjoint(
            "soft-argmin adjoint",
            &j_u,
            &g_flat,
            &u,
            analytic.as_slice().unwrap(),
            Tolerance::new(1e-9, 1e-7),
        )
        .unwrap();
    }
}

#[test]
fn no_valid_pixel_gives_positive_zero_and_zero_gradient() {
    let params = small_params(Profile::Upstream, Target::Bilinear);
    let (cost, _) = random_inputs(7, 1, 8, 1, 4);
    let gt = Array3::from_shape_vec((1, 1, 4), vec![0.0, 2.0, 6.0, -3.0]).unwrap();
    let (out, mid) =
        depth_loss::forward_with_intermediates(cost.view(), gt.view(), &params).unwrap();
    assert_eq!(out.num_valid, 0);
    assert_eq!(out.loss.to_bits(), 0.0f64.to_bits());
    assert!(mid.target.iter().all(|&p| p == 0.0));
    assert_eq!(
        out,
        depth_loss::forward(cost.view(), gt.view(), &params).unwrap()
    );
    let d = depth_loss::backward(cost.view(), gt.view(), &params, 1.0).unwrap();
    assert!(d.iter().all(|&g| g.to_bits() == 0.0f64.to_bits()));
}

/// The loss and `d_cost` evaluated one pixel at a time from the spec's per-pixel order
/// (gather the pixel's logits, `log_softmax_forward`, the target, then the loss sum and
/// `log_softmax_backward`): what the row-at-a-time passes must reproduce bit for bit.
fn pixel_by_pixel(
    cost: &Array4<f64>,
    gt: &Array3<f64>,
    params: &DepthLossParams,
    d_loss: f64,
) -> (f64, Array4<f64>, Array4<f64>) {
    let (n_batch, d, h, w) = cost.dim();
    let num_valid = gt.iter().filter(|&&z| params.is_valid(z)).count();
    let c = d_loss / num_valid as f64;
    let mut d_cost = Array4::zeros(cost.dim());
    let mut log_prob = Array4::zeros(cost.dim());
    let mut total = 0.0;
    for n in 0..n_batch {
        for v in 0..h {
            for u in 0..w {
                let x: Vec<f64> = (0..d).map(|k| cost[[n, k, v, u]]).collect();
                let mut lp = vec![0.0; d];
                depth_loss::log_softmax_forward(&x, &mut lp).unwrap();
                for k in 0..d {
                    log_prob[[n, k, v, u]] = lp[k];
                }
                if !params.is_valid(gt[[n, v, u]]) {
                    continue;
                }
                let mut p = vec![0.0; d];
                target_distribution(&params.target, &params.depth_bins, gt[[n, v, u]], &mut p);
                let mut s = 0.0;
                for k in 0..d {
                    s += p[k] * lp[k];
                }
                total += -s;
                let g: Vec<f64> = p.iter().map(|&pk| (-c) * pk).collect();
                let mut dx = vec![0.0; d];
                depth_loss::log_softmax_backward(&lp, &g, &mut dx);
                for k in 0..d {
                    d_cost[[n, k, v, u]] = dx[k];
                }
            }
        }
    }
    let loss = if num_valid == 0 {
        0.0
    } else {
        total / num_valid as f64
    };
    (loss, d_cost, log_prob)
}

#[test]
fn every_pass_gives_the_bits_of_the_pixel_by_pixel_evaluation() {
    let bits = |a: &Array4<f64>| a.iter().map(|v| v.to_bits()).collect::<Vec<u64>>();
    for profile in Profile::ALL {
        for (k, target) in variants(profile).into_iter().enumerate() {
            let params = small_params(profile, target);
            let (cost, gt) = random_inputs(400 + k as u64, 2, 8, 3, 5);
            let d_loss = -1.3;
            let (loss, d_cost, log_prob) = pixel_by_pixel(&cost, &gt, &params, d_loss);
            let (c, g) = (cost.view(), gt.view());
            let forward = depth_loss::forward(c, g, &params).unwrap();
            assert_eq!(
                forward.loss.to_bits(),
                loss.to_bits(),
                "{profile} {target:?}"
            );
            let backward = depth_loss::backward(c, g, &params, d_loss).unwrap();
            assert_eq!(bits(&backward), bits(&d_cost), "{profile} {target:?}");
            let (both, both_d) = depth_loss::forward_backward(c, g, &params, d_loss).unwrap();
            assert_eq!(both, forward);
            assert_eq!(bits(&both_d), bits(&d_cost));
            let (with, mid) = depth_loss::forward_with_intermediates(c, g, &params).unwrap();
            assert_eq!(with, forward);
            assert_eq!(bits(&mid.log_prob), bits(&log_prob));
            let (all, all_d, all_mid) =
                depth_loss::forward_backward_with_intermediates(c, g, &params, d_loss).unwrap();
            assert_eq!(all, forward);
            assert_eq!(bits(&all_d), bits(&d_cost));
            assert_eq!(all_mid, mid);
        }
    }
}

#[test]
fn flat_logits_halfway_bilinear_loss_is_log_d() {
    // Each valid pixel: p* = (0.5, 0.5) on two levels, log P = −log 8 everywhere.
    let params = small_params(Profile::Upstream, Target::Bilinear);
    let cost = Array4::from_elem((1, 8, 1, 1), 0.25);
    let gt = Array3::from_elem((1, 1, 1), 2.5);
    let out = depth_loss::forward(cost.view(), gt.view(), &params).unwrap();
    assert_eq!(out.loss, libm::log(8.0));
}

#[test]
fn extreme_logits_keep_finite_log_probabilities() {
    let mut lp = [0.0; 4];
    depth_loss::log_softmax_forward(&[1000.0, -1000.0, 1000.0, -1000.0], &mut lp).unwrap();
    let l2 = libm::log(2.0);
    assert_eq!(lp, [-l2, -2000.0 - l2, -l2, -2000.0 - l2]);
    // Logits too far apart for x − max to be finite are an error, not a NaN.
    let params = small_params(Profile::Paper, Target::Bilinear);
    let mut cost = Array4::zeros((1, 8, 1, 1));
    cost[[0, 0, 0, 0]] = 1.7e308;
    cost[[0, 5, 0, 0]] = -1.7e308;
    let gt = Array3::from_elem((1, 1, 1), 3.0);
    let err = depth_loss::forward(cost.view(), gt.view(), &params).unwrap_err();
    assert!(
        matches!(err, Error::NonFinite { ref index, .. } if index == &vec![0, 5, 0, 0]),
        "{err}"
    );
}

#[test]
fn hard_targets_at_the_edges() {
    let up = small_bins(Profile::Upstream); // centres 2.25 … 5.75
    let mut p = vec![0.0; 8];
    // Exactly halfway: the upstream threshold rule sets both neighbours.
    target_distribution(
        &Target::HardAssigned {
            rule: HardRule::Threshold,
        },
        &up,
        4.5,
        &mut p,
    );
    assert_eq!(p, vec![0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0]);
    // More than half an interval outside the levels: no bin at all.
    target_distribution(
        &Target::HardAssigned {
            rule: HardRule::Threshold,
        },
        &up,
        1.9,
        &mut p,
    );
    assert!(p.iter().all(|&x| x == 0.0));
    // The paper's nearest rule at a tie takes the lower level.
    target_distribution(
        &Target::HardAssigned {
            rule: HardRule::Nearest,
        },
        &up,
        4.5,
        &mut p,
    );
    assert_eq!(p, vec![0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]);
}

#[test]
fn invalid_inputs_are_errors_naming_the_tensor() {
    let params = small_params(Profile::Paper, Target::Bilinear);
    let (cost, gt) = random_inputs(9, 1, 8, 2, 2);
    let wrong_d = Array4::<f64>::zeros((1, 7, 2, 2));
    assert!(matches!(
        depth_loss::forward(wrong_d.view(), gt.view(), &params),
        Err(Error::Shape { ref tensor, .. }) if tensor == "cost"
    ));
    let wrong_gt = Array3::<f64>::zeros((1, 2, 3));
    assert!(matches!(
        depth_loss::forward(cost.view(), wrong_gt.view(), &params),
        Err(Error::Shape { ref tensor, .. }) if tensor == "depth_gt"
    ));
    let mut nan_cost = cost.clone();
    nan_cost[[0, 3, 1, 0]] = f64::NAN;
    assert!(matches!(
        depth_loss::forward(nan_cost.view(), gt.view(), &params),
        Err(Error::NonFinite { ref tensor, ref index, .. }) if tensor == "cost" && index == &vec![0, 3, 1, 0]
    ));
    let mut inf_gt = gt.clone();
    inf_gt[[0, 1, 1]] = f64::INFINITY;
    assert!(matches!(
        depth_loss::forward(cost.view(), inf_gt.view(), &params),
        Err(Error::NonFinite { ref tensor, .. }) if tensor == "depth_gt"
    ));
    assert!(depth_loss::backward(cost.view(), gt.view(), &params, f64::NAN).is_err());
    let mut bad = params;
    bad.valid_max = bad.valid_min;
    assert!(matches!(bad.validate(), Err(Error::Param { .. })));
    let mut bad = params;
    bad.target = Target::Laplacian {
        lambda: -1.0,
        normalisation: Normalisation::Sum,
    };
    assert!(matches!(
        depth_loss::forward(cost.view(), gt.view(), &bad),
        Err(Error::Param { ref name, .. }) if name == "target.lambda"
    ));
}

#[test]
fn params_reject_unknown_fields_and_round_trip() {
    for profile in Profile::ALL {
        let mut p = DepthLossParams::for_profile(profile);
        p.target = Target::gaussian(profile, 0.4);
        let json = serde_json::to_value(p).unwrap();
        let back: DepthLossParams = serde_json::from_value(json.clone()).unwrap();
        assert_eq!(back, p);
        let mut extra = json;
        extra["target"]["sgima"] = serde_json::json!(1.0);
        assert!(serde_json::from_value::<DepthLossParams>(extra).is_err());
        p.validate().unwrap();
        DepthEstimateParams::for_profile(profile)
            .validate()
            .unwrap();
        DepthMetricsParams::for_profile(profile).validate().unwrap();
    }
    assert_eq!(full_resolution_bins(Profile::Upstream).depth(0), 2.1);
}

#[test]
fn local_soft_argmin_window_rules() {
    let bins = small_bins(Profile::Upstream);
    // Argmax at level 1, but levels 4..7 hold more mass: the rules disagree.
    let logits = [0.0, 3.0, 0.0, 0.0, 2.5, 2.5, 2.5, 2.5];
    let mut p = [0.0; 8];
    depth_estimate::softmax(&logits, &mut p);
    assert_eq!(
        depth_estimate::local_window(&p, 5, WindowRule::CentredOnArgmax),
        (0, 3)
    );
    assert_eq!(
        depth_estimate::local_window(&p, 5, WindowRule::BestSum),
        (3, 7)
    );
    // A single level of mass: both give that level's depth.
    let mut params = DepthEstimateParams {
        profile: Profile::Upstream,
        depth_bins: bins,
        window: 5,
        window_rule: WindowRule::BestSum,
    };
    let mut cost = Array4::from_elem((1, 8, 1, 1), -800.0);
    cost[[0, 7, 0, 0]] = 0.0;
    for rule in [WindowRule::BestSum, WindowRule::CentredOnArgmax] {
        params.window_rule = rule;
        let e = depth_estimate::forward(cost.view(), &params).unwrap();
        assert_eq!(e.depth_local[[0, 0, 0]], bins.depth(7));
        assert_eq!(e.depth_global[[0, 0, 0]], bins.depth(7));
    }
}

#[test]
fn metrics_box_boundary_and_median_rules() {
    // One box (id 1) with exactly 5 valid pixels: counted by the paper, not upstream.
    let gt = Array3::from_shape_vec((1, 1, 6), vec![10.0, 11.0, 12.0, 13.0, 14.0, 0.0]).unwrap();
    let pred = Array3::from_shape_vec((1, 1, 6), vec![10.0, 11.5, 12.0, 14.0, 14.25, 3.0]).unwrap();
    let ids = Array3::from_elem((1, 1, 6), 1.0);
    let paper = depth_metrics::forward(
        pred.view(),
        gt.view(),
        ids.view(),
        &DepthMetricsParams::for_profile(Profile::Paper),
    )
    .unwrap();
    let up = depth_metrics::forward(
        pred.view(),
        gt.view(),
        ids.view(),
        &DepthMetricsParams::for_profile(Profile::Upstream),
    )
    .unwrap();
    assert_eq!(paper.box_stats[[0, 0, 1]], 1.0);
    assert_eq!(up.box_stats[[0, 0, 1]], 0.0);
    assert_eq!(paper.box_mean[0], 1.0);
    assert_eq!(up.box_mean.to_vec(), vec![0.0; 6]);
    // Errors 0, 0.5, 0, 1, 0.25: median 0.25 (odd count, both rules).
    assert_eq!(
        paper.all_stats.row(0).to_vec(),
        vec![5.0, 0.25, 0.6, 0.4, 0.2, 0.0]
    );
    assert_eq!(
        up.all_stats.row(0).to_vec(),
        vec![5.0, 0.25, 0.6, 0.4, 0.2, 0.0]
    );
    assert_eq!(
        depth_metrics::median(&mut [4.0, 1.0], MedianRule::Mean),
        2.5
    );
    assert_eq!(
        depth_metrics::median(&mut [4.0, 1.0], MedianRule::Lower),
        1.0
    );
}

#[test]
fn committed_fixtures_match_the_generator() {
    for name in ["depth_loss", "depth_estimate", "depth_metrics"] {
        let op = registry::by_name(name).unwrap();
        let text = registry::fixture_of(op).unwrap().render();
        let path = format!("{}/fixtures/{name}.json", env!("CARGO_MANIFEST_DIR"));
        let committed = std::fs::read_to_string(&path).unwrap();
        assert!(
            text == committed,
            "{path} drifted: run `cargo run -- generate`"
        );
    }
}

#[test]
fn cli_example_inputs_run_for_every_depth_op() {
    for name in ["depth-loss", "depth-estimate", "depth-metrics"] {
        let op = registry::by_name(name).unwrap();
        for profile in Profile::ALL {
            let params = op.default_params(profile);
            let inputs = op
                .example_inputs(&params, registry::ExampleSize::Toy, 5, true)
                .unwrap();
            let out = op.run(&params, &inputs, "example").unwrap();
            assert!(!out.is_empty());
        }
    }
}

fn arb_profile() -> impl Strategy<Value = Profile> {
    prop_oneof![Just(Profile::Paper), Just(Profile::Upstream)]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// Each target sums to what its variant promises.
    #[test]
    fn targets_sum_as_promised(profile in arb_profile(), d_star in 2.0001f64..5.9999, sigma in 0.05f64..1.5) {
        let bins = small_bins(profile);
        let (first, last) = (bins.depth(0), bins.depth(bins.count - 1));
        let mut p = vec![0.0; bins.count];
        let sum = |p: &[f64]| p.iter().sum::<f64>();
        target_distribution(&Target::Bilinear, &bins, d_star, &mut p);
        if d_star >= first && d_star <= last {
            prop_assert!((sum(&p) - 1.0).abs() <= 1e-12);
        } else {
            prop_assert!(sum(&p) < 1.0);
        }
        target_distribution(&Target::HardAssigned { rule: HardRule::Nearest }, &bins, d_star, &mut p);
        prop_assert_eq!(sum(&p), 1.0);
        for target in [
            Target::Gaussian { sigma, normalisation: Normalisation::Sum },
            Target::Laplacian { lambda: sigma, normalisation: Normalisation::Sum },
        ] {
            target_distribution(&target, &bins, d_star, &mut p);
            prop_assert!((sum(&p) - 1.0).abs() <= 1e-12);
        }
        for target in [
            Target::Gaussian { sigma, normalisation: Normalisation::ClampedSum },
            Target::Laplacian { lambda: sigma, normalisation: Normalisation::ClampedSum },
        ] {
            target_distribution(&target, &bins, d_star, &mut p);
            prop_assert!(sum(&p) <= 1.0 + 1e-12);
        }
    }

    /// Where p* > 0 everywhere, cost = log p* minimises the loss: zero gradient, and
    /// any perturbation does not decrease it.
    #[test]
    fn log_target_minimises_the_loss(profile in arb_profile(), d_star in 2.01f64..5.99, width in 0.3f64..1.5, seed in 0u64..1000) {
        for target in [Target::gaussian(profile, width), Target::laplacian(profile, width)] {
            let params = small_params(profile, target);
            let mut p = vec![0.0; 8];
            target_distribution(&target, &params.depth_bins, d_star, &mut p);
            prop_assume!(p.iter().all(|&x| x > 0.0));
            let cost = Array4::from_shape_fn((1, 8, 1, 1), |(_, w, _, _)| libm::log(p[w]));
            let gt = Array3::from_elem((1, 1, 1), d_star);
            let best = depth_loss::forward(cost.view(), gt.view(), &params).unwrap().loss;
            let grad = depth_loss::backward(cost.view(), gt.view(), &params, 1.0).unwrap();
            prop_assert!(grad.iter().all(|g| g.abs() <= 1e-12));
            let mut rng = SeededRng::new(seed);
            let delta = rng.uniform_vec(8, -0.5, 0.5);
            let moved = Array4::from_shape_fn((1, 8, 1, 1), |(_, w, _, _)| cost[[0, w, 0, 0]] + delta[w]);
            let other = depth_loss::forward(moved.view(), gt.view(), &params).unwrap().loss;
            prop_assert!(other >= best - 1e-12);
        }
    }

    /// Adding one constant to every logit changes neither the loss nor its gradient.
    #[test]
    fn translation_invariance(profile in arb_profile(), shift in -50.0f64..50.0, seed in 0u64..1000, k in 0usize..6) {
        let target = variants(profile)[k];
        let params = small_params(profile, target);
        let (cost, gt) = random_inputs(seed, 1, 8, 2, 2);
        let shifted = cost.mapv(|x| x + shift);
        let a = depth_loss::forward(cost.view(), gt.view(), &params).unwrap().loss;
        let b = depth_loss::forward(shifted.view(), gt.view(), &params).unwrap().loss;
        prop_assert!((a - b).abs() <= 1e-12 * a.abs().max(1.0));
        let ga = depth_loss::backward(cost.view(), gt.view(), &params, 1.0).unwrap();
        let gb = depth_loss::backward(shifted.view(), gt.view(), &params, 1.0).unwrap();
        for (x, y) in ga.iter().zip(gb.iter()) {
            prop_assert!((x - y).abs() <= 1e-12);
        }
    }
}
