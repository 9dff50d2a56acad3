//! Conformance tests for Eq. 1, the plane-sweep volume (`spec/plane_sweep.md`).
//!
//! Gradient and adjoint checks of the backward, the properties the spec promises, and
//! the errors bad input gets.

use liga_ref::depth_bins::DepthBins;
use liga_ref::gradcheck::{
    check_adjoint, check_gradient, dot, jvp_by_central_difference, Blocks, FiniteDifference,
    Tolerance,
};
use liga_ref::plane_sweep::{backward, forward, forward_into, taps, BorderRule, PlaneSweepParams};
use liga_ref::profile::Profile;
use liga_ref::rng::SeededRng;
use liga_ref::Error;
use ndarray::{s, Array1, Array4, Array5};
use proptest::prelude::*;

const RULES: [BorderRule; 2] = [BorderRule::UpstreamCuda, BorderRule::ZerosPadding];

fn params(
    border: BorderRule,
    subsample: usize,
    feature_stride: f64,
    bins: DepthBins,
) -> PlaneSweepParams {
    PlaneSweepParams {
        profile: Profile::Upstream,
        depth_bins: bins,
        feature_stride,
        subsample,
        border,
    }
}

fn random4(rng: &mut SeededRng, shape: (usize, usize, usize, usize)) -> Array4<f64> {
    let len = shape.0 * shape.1 * shape.2 * shape.3;
    Array4::from_shape_vec(shape, rng.uniform_vec(len, -1.0, 1.0)).unwrap()
}

fn random5(rng: &mut SeededRng, shape: (usize, usize, usize, usize, usize)) -> Array5<f64> {
    let len = shape.0 * shape.1 * shape.2 * shape.3 * shape.4;
    Array5::from_shape_vec(shape, rng.uniform_vec(len, -1.0, 1.0)).unwrap()
}

fn out_shape(
    p: &PlaneSweepParams,
    (n, c, h, w): (usize, usize, usize, usize),
) -> (usize, usize, usize, usize, usize) {
    (
        n,
        2 * c,
        p.depth_bins.count,
        h / p.subsample,
        w / p.subsample,
    )
}

/// A setup with fractional disparities that reach both borders' neighbourhoods.
/// Parameters, input shape `(N, C, H, W)`, and `f·L` per sample.
type Setup = (PlaneSweepParams, (usize, usize, usize, usize), Vec<f64>);

fn setups() -> Vec<Setup> {
    let bins = DepthBins {
        z_min: 2.0,
        v_d: 0.7,
        count: 3,
        offset: 0.5,
    };
    let mut out = Vec::new();
    for rule in RULES {
        out.push((params(rule, 1, 1.0, bins), (1, 2, 2, 7), vec![7.3]));
        out.push((params(rule, 2, 1.0, bins), (2, 1, 4, 10), vec![5.1, 11.9]));
        out.push((params(rule, 1, 2.0, bins), (1, 3, 3, 6), vec![9.7]));
    }
    out
}

/// Flattens (feat_left, feat_right) into one vector for the harness.
fn pack(left: &Array4<f64>, right: &Array4<f64>) -> Vec<f64> {
    left.iter().chain(right.iter()).copied().collect()
}

fn unpack(x: &[f64], shape: (usize, usize, usize, usize)) -> (Array4<f64>, Array4<f64>) {
    let len = shape.0 * shape.1 * shape.2 * shape.3;
    (
        Array4::from_shape_vec(shape, x[..len].to_vec()).unwrap(),
        Array4::from_shape_vec(shape, x[len..].to_vec()).unwrap(),
    )
}

#[test]
fn backward_matches_central_differences() {
    let mut rng = SeededRng::new(11);
    for (p, shape, fl) in setups() {
        let fl = Array1::from_vec(fl);
        let left = random4(&mut rng, shape);
        let right = random4(&mut rng, shape);
        let g = random5(&mut rng, out_shape(&p, shape));
        let grads = backward(left.view(), right.view(), fl.view(), &p, g.view()).unwrap();
        let analytic = pack(&grads.d_feat_left, &grads.d_feat_right);
        let dims = [shape.0, shape.1, shape.2, shape.3];
        let blocks = Blocks::new(&[("feat_left", &dims), ("feat_right", &dims)]);
        let loss = |x: &[f64]| {
            let (l, r) = unpack(x, shape);
            let v = forward(l.view(), r.view(), fl.view(), &p).unwrap();
            dot(v.as_slice().unwrap(), g.as_slice().unwrap())
        };
        check_gradient(
            &format!("plane sweep {:?} k={}", p.border, p.subsample),
            loss,
            &pack(&left, &right),
            &analytic,
            &blocks,
            &FiniteDifference::default(),
        )
        .unwrap();
    }
}

#[test]
fn backward_is_the_adjoint_of_forward() {
    let mut rng = SeededRng::new(12);
    for (p, shape, fl) in setups() {
        let fl = Array1::from_vec(fl);
        let x_left = random4(&mut rng, shape);
        let x_right = random4(&mut rng, shape);
        let u_left = random4(&mut rng, shape);
        let u_right = random4(&mut rng, shape);
        let v = random5(&mut rng, out_shape(&p, shape));
        // The op is linear, so J u = f(u) exactly; also take J u by central differences
        // around a random point to exercise the harness path used by non-linear ops.
        let j_u_exact = forward(u_left.view(), u_right.view(), fl.view(), &p).unwrap();
        let j_u_fd = jvp_by_central_difference(
            |x| {
                let (l, r) = unpack(x, shape);
                forward(l.view(), r.view(), fl.view(), &p)
                    .unwrap()
                    .iter()
                    .copied()
                    .collect()
            },
            &pack(&x_left, &x_right),
            &pack(&u_left, &u_right),
            1e-3,
        );
        let jt_v = backward(x_left.view(), x_right.view(), fl.view(), &p, v.view()).unwrap();
        let u = pack(&u_left, &u_right);
        let jt_v = pack(&jt_v.d_feat_left, &jt_v.d_feat_right);
        let v = v.iter().copied().collect::<Vec<_>>();
        check_adjoint(
            "exact J u",
            j_u_exact.as_slice().unwrap(),
            &v,
            &u,
            &jt_v,
            Tolerance::new(1e-13, 1e-13),
        )
        .unwrap();
        check_adjoint(
            "finite-difference J u",
            &j_u_fd,
            &v,
            &u,
            &jt_v,
            Tolerance::new(1e-10, 1e-10),
        )
        .unwrap();
    }
}

#[test]
fn upstream_rule_zeroes_every_sample_left_of_column_zero() {
    let bins = DepthBins {
        z_min: 1.0,
        v_d: 0.37,
        count: 5,
        offset: 0.0,
    };
    let p = params(BorderRule::UpstreamCuda, 1, 1.0, bins);
    let mut rng = SeededRng::new(13);
    let shape = (1, 2, 2, 9);
    let left = random4(&mut rng, shape);
    let right = random4(&mut rng, shape);
    let fl = 4.1;
    let v = forward(
        left.view(),
        right.view(),
        Array1::from_vec(vec![fl]).view(),
        &p,
    )
    .unwrap();
    let mut outside = 0;
    for w in 0..bins.count {
        for u in 0..9 {
            if p.sample_column(fl, w, u) < 0.0 {
                outside += 1;
                for c in 0..2 {
                    for row in 0..2 {
                        assert_eq!(
                            v[[0, 2 + c, w, row, u]].to_bits(),
                            0.0f64.to_bits(),
                            "w {w} u {u}"
                        );
                    }
                }
            }
        }
    }
    assert!(outside > 5, "the setup must put samples outside");
}

#[test]
fn zeros_padding_gives_partial_values_within_one_pixel_of_the_border() {
    // x = u - 0.25: at u = 0 the sample is 0.75 · F_R[0].
    let bins = DepthBins {
        z_min: 4.0,
        v_d: 1.0,
        count: 1,
        offset: 0.0,
    };
    let p = params(BorderRule::ZerosPadding, 1, 1.0, bins);
    let left = Array4::zeros((1, 1, 1, 4));
    let right = Array4::from_shape_vec((1, 1, 1, 4), vec![2.0, 4.0, 8.0, 16.0]).unwrap();
    let v = forward(
        left.view(),
        right.view(),
        Array1::from_vec(vec![1.0]).view(),
        &p,
    )
    .unwrap();
    assert_eq!(
        v.slice(s![0, 1, 0, 0, ..]).to_vec(),
        vec![1.5, 3.5, 7.0, 14.0]
    );
    let p_cuda = PlaneSweepParams {
        border: BorderRule::UpstreamCuda,
        ..p
    };
    let v = forward(
        left.view(),
        right.view(),
        Array1::from_vec(vec![1.0]).view(),
        &p_cuda,
    )
    .unwrap();
    assert_eq!(
        v.slice(s![0, 1, 0, 0, ..]).to_vec(),
        vec![0.0, 3.5, 7.0, 14.0]
    );
}

#[test]
fn exact_borders_follow_the_closed_interval_ends() {
    // Shift exactly 2: u = 2 reads x = 0 (inside both), u = 1 reads x = -1.
    let bins = DepthBins {
        z_min: 4.0,
        v_d: 1.0,
        count: 1,
        offset: 0.0,
    };
    let right = Array4::from_shape_vec((1, 1, 1, 4), vec![3.0, 5.0, 7.0, 9.0]).unwrap();
    let left = Array4::zeros((1, 1, 1, 4));
    let fl = Array1::from_vec(vec![8.0]);
    for rule in RULES {
        let p = params(rule, 1, 1.0, bins);
        let v = forward(left.view(), right.view(), fl.view(), &p).unwrap();
        assert_eq!(
            v.slice(s![0, 1, 0, 0, ..]).to_vec(),
            vec![0.0, 0.0, 3.0, 5.0],
            "{rule:?}"
        );
    }
}

#[test]
fn upstream_backward_threshold_would_drop_tiny_weights_but_the_oracle_keeps_them() {
    // x = u - 1 + 2^-40: second tap weight 2^-40, below the kernel's 1e-10 cut.
    let tiny = 1.0 / (1u64 << 40) as f64;
    let t = taps(3.0 + tiny, 6, BorderRule::UpstreamCuda);
    assert_eq!(t.second, Some((4, tiny)));
    assert!(tiny < 1e-10);
    let bins = DepthBins {
        z_min: 1.0,
        v_d: 1.0,
        count: 1,
        offset: 0.0,
    };
    let p = params(BorderRule::UpstreamCuda, 1, 1.0, bins);
    let zeros = Array4::zeros((1, 1, 1, 6));
    let g = Array5::from_elem((1, 2, 1, 1, 6), 1.0);
    let grads = backward(
        zeros.view(),
        zeros.view(),
        Array1::from_vec(vec![1.0 - tiny]).view(),
        &p,
        g.view(),
    )
    .unwrap();
    // Column 5 is reached only through the tiny second tap of u = 5 (x = 4 + 2^-40).
    assert_eq!(grads.d_feat_right[[0, 0, 0, 5]], tiny);
}

#[test]
fn default_profiles_sample_the_same_image_points() {
    // Paper: features at stride 4, k = 1; upstream: stride 1, k = 4. Volume column u
    // reads image column 4u − f·L/d in both (up to the half-bin offset of the levels).
    let paper = PlaneSweepParams::for_profile(Profile::Paper);
    let mut upstream = PlaneSweepParams::for_profile(Profile::Upstream);
    upstream.depth_bins.offset = 0.0;
    let fl = 384.38;
    for w in [0, 17, 71] {
        for u in [0, 5, 311] {
            let x_paper_image = paper.sample_column(fl, w, u) * paper.feature_stride;
            let x_upstream_image = upstream.sample_column(fl, w, u) * upstream.feature_stride;
            approx::assert_relative_eq!(
                x_paper_image,
                x_upstream_image,
                max_relative = 1e-14,
                epsilon = 1e-12
            );
        }
    }
}

fn case_strategy() -> impl Strategy<Value = (usize, usize, usize, usize, usize, usize, u64)> {
    // (n, c, h/k, w/k, k, D, seed)
    (
        1usize..3,
        1usize..3,
        1usize..3,
        1usize..6,
        1usize..4,
        1usize..4,
        any::<u64>(),
    )
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, .. ProptestConfig::default() })]

    /// The left half does not depend on the level w, and is F_L on the k-grid.
    #[test]
    fn left_half_is_the_left_feature_at_every_level((n, c, ho, wo, k, d, seed) in case_strategy()) {
        let mut rng = SeededRng::new(seed);
        let shape = (n, c, ho * k, wo * k);
        let bins = DepthBins { z_min: rng.uniform(0.5, 3.0), v_d: rng.uniform(0.1, 1.0), count: d, offset: 0.5 };
        for rule in RULES {
            let p = params(rule, k, rng.uniform(0.5, 4.0), bins);
            let left = random4(&mut rng, shape);
            let right = random4(&mut rng, shape);
            let fl = Array1::from_vec(rng.uniform_vec(n, 0.5, 20.0));
            let v = forward(left.view(), right.view(), fl.view(), &p).unwrap();
            for ni in 0..n { for ci in 0..c { for w in 0..d { for row in 0..ho { for col in 0..wo {
                prop_assert_eq!(v[[ni, ci, w, row, col]].to_bits(), left[[ni, ci, k * row, k * col]].to_bits());
            }}}}}
        }
    }

    /// With an integer disparity s the right half is an exact shift: F_R[.., k v, k u − s]
    /// where k u − s >= 0, and exactly 0 elsewhere, under both rules.
    #[test]
    fn integer_disparity_gives_an_exact_shift((n, c, ho, wo, k, _d, seed) in case_strategy(), s in 0u32..9) {
        let mut rng = SeededRng::new(seed);
        let shape = (n, c, ho * k, wo * k);
        // d(0) = 1 m and f·L = s + 1... choose f·L = s·d exactly: levels 1, 2 m, f·L = 2s.
        let bins = DepthBins { z_min: 1.0, v_d: 1.0, count: 2, offset: 0.0 };
        let fl = Array1::from_elem(n, 2.0 * (s.max(1)) as f64);
        for rule in RULES {
            let p = params(rule, k, 1.0, bins);
            let left = random4(&mut rng, shape);
            let right = random4(&mut rng, shape);
            let v = forward(left.view(), right.view(), fl.view(), &p).unwrap();
            for w in 0..2 {
                let shift = (2 * s.max(1)) as i64 / (w as i64 + 1);
                for ni in 0..n { for ci in 0..c { for row in 0..ho { for col in 0..wo {
                    let x = (k * col) as i64 - shift;
                    let expected = if x >= 0 { right[[ni, ci, k * row, x as usize]] } else { 0.0 };
                    prop_assert_eq!(v[[ni, c + ci, w, row, col]], expected);
                }}}}
            }
        }
    }

    /// Linear in each input: f(a x + b y) = a f(x) + b f(y).
    #[test]
    fn linear_in_each_feature_map((n, c, ho, wo, k, d, seed) in case_strategy()) {
        let mut rng = SeededRng::new(seed);
        let shape = (n, c, ho * k, wo * k);
        let bins = DepthBins { z_min: 1.5, v_d: 0.4, count: d, offset: 0.5 };
        let p = params(RULES[(seed % 2) as usize], k, 1.0, bins);
        let fl = Array1::from_vec(rng.uniform_vec(n, 0.5, 12.0));
        let (x_l, x_r, y_l, y_r) = (random4(&mut rng, shape), random4(&mut rng, shape), random4(&mut rng, shape), random4(&mut rng, shape));
        let (a, b) = (rng.uniform(-2.0, 2.0), rng.uniform(-2.0, 2.0));
        let mix = |x: &Array4<f64>, y: &Array4<f64>| x * a + y * b;
        let lhs = forward(mix(&x_l, &y_l).view(), mix(&x_r, &y_r).view(), fl.view(), &p).unwrap();
        let fx = forward(x_l.view(), x_r.view(), fl.view(), &p).unwrap();
        let fy = forward(y_l.view(), y_r.view(), fl.view(), &p).unwrap();
        for ((l, x), y) in lhs.iter().zip(fx.iter()).zip(fy.iter()) {
            prop_assert!((l - (a * x + b * y)).abs() <= 1e-13 * (1.0 + l.abs()));
        }
    }

    /// The two border rules give identical bits wherever the sample lies in [0, W − 1]
    /// (in particular wherever it is at least one pixel inside), and differ only in
    /// (−1, 0), where the CUDA rule gives 0.
    #[test]
    fn border_rules_agree_inside_the_row((n, c, ho, wo, k, d, seed) in case_strategy()) {
        let mut rng = SeededRng::new(seed);
        let shape = (n, c, ho * k, wo * k);
        let bins = DepthBins { z_min: rng.uniform(0.5, 2.0), v_d: rng.uniform(0.2, 1.5), count: d, offset: 0.0 };
        let stride = rng.uniform(0.5, 2.0);
        let fl = Array1::from_vec(rng.uniform_vec(n, 0.2, 6.0));
        let left = random4(&mut rng, shape);
        let right = random4(&mut rng, shape);
        let cuda = params(BorderRule::UpstreamCuda, k, stride, bins);
        let zeros = params(BorderRule::ZerosPadding, k, stride, bins);
        let v_cuda = forward(left.view(), right.view(), fl.view(), &cuda).unwrap();
        let v_zeros = forward(left.view(), right.view(), fl.view(), &zeros).unwrap();
        for ni in 0..n { for w in 0..d { for col in 0..wo {
            let x = cuda.sample_column(fl[ni], w, col);
            for ci in 0..c { for row in 0..ho {
                let (a, b) = (v_cuda[[ni, c + ci, w, row, col]], v_zeros[[ni, c + ci, w, row, col]]);
                if x >= 0.0 {
                    prop_assert_eq!(a.to_bits(), b.to_bits());
                } else {
                    prop_assert_eq!(a, 0.0);
                    if x <= -1.0 { prop_assert_eq!(b, 0.0); }
                }
            }}
        }}}
    }

    /// Gradients vanish off the k-grid: d_feat_left off (k v, k u), d_feat_right off rows k v.
    #[test]
    fn gradients_vanish_off_the_subsampling_grid((n, c, ho, wo, k, d, seed) in case_strategy()) {
        let mut rng = SeededRng::new(seed);
        let shape = (n, c, ho * k, wo * k);
        let bins = DepthBins { z_min: 1.0, v_d: 0.5, count: d, offset: 0.5 };
        let p = params(RULES[(seed % 2) as usize], k, 1.0, bins);
        let fl = Array1::from_vec(rng.uniform_vec(n, 0.5, 8.0));
        let zeros = Array4::zeros(shape);
        let g = random5(&mut rng, out_shape(&p, shape));
        let grads = backward(zeros.view(), zeros.view(), fl.view(), &p, g.view()).unwrap();
        for ((ni, ci, row, col), &value) in grads.d_feat_left.indexed_iter() {
            if row % k != 0 || col % k != 0 { prop_assert_eq!(value, 0.0, "{:?}", (ni, ci, row, col)); }
        }
        for ((_, _, row, _), &value) in grads.d_feat_right.indexed_iter() {
            if row % k != 0 { prop_assert_eq!(value, 0.0); }
        }
    }
}

#[test]
fn forward_into_a_reused_buffer_gives_the_same_bits() {
    let mut rng = SeededRng::new(14);
    for (p, shape, fl) in setups() {
        let fl = Array1::from_vec(fl);
        let left = random4(&mut rng, shape);
        let right = random4(&mut rng, shape);
        let expected = forward(left.view(), right.view(), fl.view(), &p).unwrap();
        // A dirty buffer: every element must be overwritten.
        let mut buffer = Array5::from_elem(out_shape(&p, shape), f64::NAN);
        forward_into(left.view(), right.view(), fl.view(), &p, buffer.view_mut()).unwrap();
        for (a, b) in expected.iter().zip(buffer.iter()) {
            assert_eq!(a.to_bits(), b.to_bits());
        }
    }
}

mod errors {
    use super::*;

    fn ok_inputs() -> (Array4<f64>, Array4<f64>, Array1<f64>, PlaneSweepParams) {
        let p = params(
            BorderRule::UpstreamCuda,
            2,
            1.0,
            DepthBins {
                z_min: 2.0,
                v_d: 1.0,
                count: 2,
                offset: 0.5,
            },
        );
        (
            Array4::zeros((1, 2, 4, 6)),
            Array4::zeros((1, 2, 4, 6)),
            Array1::from_vec(vec![3.0]),
            p,
        )
    }

    #[test]
    fn mismatched_right_shape_names_feat_right() {
        let (l, _, fl, p) = ok_inputs();
        let r = Array4::zeros((1, 2, 4, 8));
        match forward(l.view(), r.view(), fl.view(), &p) {
            Err(Error::Shape { tensor, got, .. }) => {
                assert_eq!(tensor, "feat_right");
                assert_eq!(got, vec![1, 2, 4, 8]);
            }
            other => panic!("expected a shape error, got {other:?}"),
        }
    }

    #[test]
    fn size_not_divisible_by_k_is_rejected() {
        let (_, _, fl, p) = ok_inputs();
        let l = Array4::zeros((1, 2, 5, 6));
        assert!(
            matches!(forward(l.view(), l.view(), fl.view(), &p), Err(Error::Shape { tensor, .. }) if tensor == "feat_left")
        );
    }

    #[test]
    fn nan_and_infinity_are_located() {
        let (mut l, r, fl, p) = ok_inputs();
        l[[0, 1, 2, 3]] = f64::NAN;
        match forward(l.view(), r.view(), fl.view(), &p) {
            Err(Error::NonFinite { tensor, index, .. }) => {
                assert_eq!(tensor, "feat_left");
                assert_eq!(index, vec![0, 1, 2, 3]);
            }
            other => panic!("expected NonFinite, got {other:?}"),
        }
        let (l, mut r, fl, p) = ok_inputs();
        r[[0, 0, 0, 1]] = f64::NEG_INFINITY;
        assert!(
            matches!(forward(l.view(), r.view(), fl.view(), &p), Err(Error::NonFinite { tensor, .. }) if tensor == "feat_right")
        );
    }

    #[test]
    fn focal_baseline_must_be_positive_and_finite_and_one_per_sample() {
        let (l, r, _, p) = ok_inputs();
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            let fl = Array1::from_vec(vec![bad]);
            assert!(
                matches!(forward(l.view(), r.view(), fl.view(), &p), Err(Error::Value { tensor, .. }) if tensor == "focal_baseline[0]")
            );
        }
        let fl = Array1::from_vec(vec![1.0, 2.0]);
        assert!(
            matches!(forward(l.view(), r.view(), fl.view(), &p), Err(Error::Shape { tensor, .. }) if tensor == "focal_baseline")
        );
    }

    #[test]
    fn bad_parameters_are_named() {
        let (l, r, fl, p) = ok_inputs();
        let cases: Vec<(PlaneSweepParams, &str)> = vec![
            (PlaneSweepParams { subsample: 0, ..p }, "subsample"),
            (
                PlaneSweepParams {
                    feature_stride: 0.0,
                    ..p
                },
                "feature_stride",
            ),
            (
                PlaneSweepParams {
                    feature_stride: f64::NAN,
                    ..p
                },
                "feature_stride",
            ),
            (
                PlaneSweepParams {
                    depth_bins: DepthBins {
                        v_d: -1.0,
                        ..p.depth_bins
                    },
                    ..p
                },
                "depth_bins.v_d",
            ),
            (
                PlaneSweepParams {
                    depth_bins: DepthBins {
                        count: 0,
                        ..p.depth_bins
                    },
                    ..p
                },
                "depth_bins.count",
            ),
            (
                PlaneSweepParams {
                    depth_bins: DepthBins {
                        z_min: -5.0,
                        ..p.depth_bins
                    },
                    ..p
                },
                "depth_bins",
            ),
        ];
        for (bad, field) in cases {
            match forward(l.view(), r.view(), fl.view(), &bad) {
                Err(Error::Param { name, .. }) => assert_eq!(name, field),
                other => panic!("expected a parameter error for {field}, got {other:?}"),
            }
        }
    }

    #[test]
    fn forward_into_checks_the_buffer() {
        let (l, r, fl, p) = ok_inputs();
        let mut wrong = Array5::zeros((1, 4, 2, 2, 4));
        assert!(
            matches!(forward_into(l.view(), r.view(), fl.view(), &p, wrong.view_mut()), Err(Error::Shape { tensor, .. }) if tensor == "volume")
        );
        // A transposed (non-contiguous) view of the right shape is refused, not misread.
        let mut big = Array5::zeros((1, 4, 2, 3, 2));
        let view = big.view_mut().permuted_axes([0, 1, 2, 4, 3]);
        assert!(
            matches!(forward_into(l.view(), r.view(), fl.view(), &p, view), Err(Error::Shape { tensor, .. }) if tensor == "volume")
        );
    }

    #[test]
    fn cotangent_shape_and_values_are_checked() {
        let (l, r, fl, p) = ok_inputs();
        let bad_shape = Array5::zeros((1, 2, 2, 2, 3));
        assert!(
            matches!(backward(l.view(), r.view(), fl.view(), &p, bad_shape.view()), Err(Error::Shape { tensor, .. }) if tensor == "d_volume")
        );
        let mut g = Array5::zeros((1, 4, 2, 2, 3));
        g[[0, 3, 1, 1, 2]] = f64::NAN;
        assert!(
            matches!(backward(l.view(), r.view(), fl.view(), &p, g.view()), Err(Error::NonFinite { tensor, index, .. }) if tensor == "d_volume" && index == vec![0, 3, 1, 1, 2])
        );
    }
}
