//! Eq. 4 (LiDAR feature imitation): adapter, masks, scales and loss.
//!
//! Gradient checks and adjoint tests for every differentiable input (stereo feature,
//! adapter weight, adapter bias) in both profiles, 2D and 3D, with and without the ReLU
//! (pre-activations kept >= 0.2 away from its kink); the properties the issue lists; the
//! least-squares optimality check with nalgebra's SVD; the point-in-box test against parry.

use liga_ref::adapter;
use liga_ref::boxes::Box3d;
use liga_ref::gradcheck::{
    check_adjoint, check_gradient, jvp_by_central_difference, Blocks, FiniteDifference, Tolerance,
};
use liga_ref::imitation::{
    self, backward, forward, paper_scale, update_running_scale, ImitationParams, Norm, Normaliser,
    PairInputs, ScaleRule, ScaleUpdateParams,
};
use liga_ref::imitation_mask::{
    foreground_mask, point_in_box, BoundaryRule, CellPositions, ForegroundMaskParams, HeightRule,
    UPSTREAM_MARGIN,
};
use liga_ref::profile::Profile;
use liga_ref::rng::SeededRng;
use ndarray::{Array1, Array2, Array3, ArrayD, IxDyn};
use proptest::prelude::*;

/// One imitated pair's owned inputs.
#[derive(Clone, Debug)]
struct Pair {
    stereo: ArrayD<f64>,
    weight: Array2<f64>,
    bias: Array1<f64>,
    lidar: ArrayD<f64>,
    fg: ArrayD<f64>,
    scale: Option<Array1<f64>>,
}

impl Pair {
    fn inputs(&self) -> PairInputs<'_> {
        PairInputs {
            stereo: self.stereo.view(),
            weight: self.weight.view(),
            bias: self.bias.view(),
            lidar: self.lidar.view(),
            fg_mask: self.fg.view(),
            scale: self.scale.as_ref().map(|s| s.view()),
        }
    }

    fn blocks(&self) -> Blocks {
        Blocks::new(&[
            ("stereo", self.stereo.shape()),
            ("weight", self.weight.shape()),
            ("bias", self.bias.shape()),
        ])
    }

    fn flat(&self) -> Vec<f64> {
        let mut x: Vec<f64> = self.stereo.iter().copied().collect();
        x.extend(self.weight.iter());
        x.extend(self.bias.iter());
        x
    }

    fn with_flat(&self, x: &[f64]) -> Pair {
        let mut p = self.clone();
        let (a, b) = (p.stereo.len(), p.weight.len());
        p.stereo.iter_mut().zip(&x[..a]).for_each(|(d, s)| *d = *s);
        p.weight
            .iter_mut()
            .zip(&x[a..a + b])
            .for_each(|(d, s)| *d = *s);
        p.bias
            .iter_mut()
            .zip(&x[a + b..])
            .for_each(|(d, s)| *d = *s);
        p
    }
}

/// A random pair: `n` samples, `c_in` → `c_out` channels, `spatial` extents. LiDAR cells
/// are empty with probability 1/4 and single channels zero with probability 1/4; the
/// foreground mask is 1 with probability 1/2. With `relu_safe`, pre-activations are at
/// least 0.2 away from 0 (|W F| <= 0.1 · c_in · 1 < |b| - 0.2).
fn random_pair(
    seed: u64,
    n: usize,
    c_in: usize,
    c_out: usize,
    spatial: &[usize],
    profile: Profile,
) -> Pair {
    let mut rng = SeededRng::new(seed);
    let cells: usize = spatial.iter().product();
    let mut shape_in = vec![n, c_in];
    shape_in.extend_from_slice(spatial);
    let mut shape_out = vec![n, c_out];
    shape_out.extend_from_slice(spatial);
    let mut shape_mask = vec![n];
    shape_mask.extend_from_slice(spatial);
    let stereo = ArrayD::from_shape_vec(
        IxDyn(&shape_in),
        rng.uniform_vec(n * c_in * cells, -1.0, 1.0),
    )
    .unwrap();
    let weight =
        Array2::from_shape_vec((c_out, c_in), rng.uniform_vec(c_out * c_in, -0.1, 0.1)).unwrap();
    let bias = Array1::from_iter((0..c_out).map(|_| {
        let m = rng.uniform(0.3 + 0.1 * c_in as f64, 0.5 + 0.1 * c_in as f64);
        if rng.below(2) == 0 {
            m
        } else {
            -m
        }
    }));
    let mut lidar = ArrayD::from_shape_vec(
        IxDyn(&shape_out),
        rng.uniform_vec(n * c_out * cells, -2.0, 3.0),
    )
    .unwrap();
    for nn in 0..n {
        for s in 0..cells {
            let empty = rng.below(4) == 0;
            for c in 0..c_out {
                let zero_channel = rng.below(4) == 0;
                if empty || zero_channel {
                    lidar.as_slice_mut().unwrap()[(nn * c_out + c) * cells + s] = 0.0;
                }
            }
        }
    }
    let fg = ArrayD::from_shape_vec(
        IxDyn(&shape_mask),
        (0..n * cells).map(|_| rng.below(2) as f64).collect(),
    )
    .unwrap();
    let scale = match profile {
        Profile::Paper => None,
        Profile::Upstream => Some(Array1::from_vec(rng.uniform_vec(c_out, 0.5, 2.0))),
    };
    Pair {
        stereo,
        weight,
        bias,
        lidar,
        fg,
        scale,
    }
}

fn params(profile: Profile, relu: bool) -> ImitationParams {
    ImitationParams {
        relu,
        ..ImitationParams::for_profile(profile)
    }
}

fn check_loss_gradients(label: &str, pair: &Pair, p: &ImitationParams, d_loss: f64) {
    let g = backward(&pair.inputs(), p, d_loss).unwrap();
    let mut analytic: Vec<f64> = g.d_stereo.iter().copied().collect();
    analytic.extend(g.d_weight.iter());
    analytic.extend(g.d_bias.iter());
    let x = pair.flat();
    let loss = |x: &[f64]| forward(&pair.with_flat(x).inputs(), p).unwrap().loss * d_loss;
    let report = check_gradient(
        label,
        loss,
        &x,
        &analytic,
        &pair.blocks(),
        &FiniteDifference::default(),
    )
    .unwrap();
    assert_eq!(report.checked, x.len());

    // Adjoint: <J u, v> = <u, Jᵀ v> for a random direction u and the scalar v = d_loss.
    let mut rng = SeededRng::new(7);
    let u = rng.uniform_vec(x.len(), -1.0, 1.0);
    let j_u = jvp_by_central_difference(
        |x| vec![forward(&pair.with_flat(x).inputs(), p).unwrap().loss],
        &x,
        &u,
        1e-6,
    );
    check_adjoint(
        label,
        &j_u,
        &[d_loss],
        &u,
        &analytic,
        Tolerance::new(1e-9, 1e-7),
    )
    .unwrap();
}

#[test]
fn loss_gradients_paper_bev() {
    let pair = random_pair(1, 2, 3, 2, &[3, 4], Profile::Paper);
    check_loss_gradients("paper bev", &pair, &params(Profile::Paper, false), 1.3);
}

#[test]
fn loss_gradients_paper_volume_relu() {
    let pair = random_pair(2, 1, 3, 3, &[2, 3, 3], Profile::Paper);
    check_loss_gradients(
        "paper volume relu",
        &pair,
        &params(Profile::Paper, true),
        -0.7,
    );
}

#[test]
fn loss_gradients_upstream_bev_relu() {
    let pair = random_pair(3, 2, 2, 3, &[4, 3], Profile::Upstream);
    check_loss_gradients(
        "upstream bev relu",
        &pair,
        &params(Profile::Upstream, true),
        0.9,
    );
}

#[test]
fn loss_gradients_upstream_volume() {
    let pair = random_pair(4, 2, 3, 2, &[2, 2, 3], Profile::Upstream);
    check_loss_gradients(
        "upstream volume",
        &pair,
        &params(Profile::Upstream, false),
        1.0,
    );
}

#[test]
fn loss_gradients_mixed_readings() {
    // The two readings' pieces combined the other way round.
    let pair = random_pair(5, 2, 2, 2, &[3, 3], Profile::Upstream);
    let p = ImitationParams {
        norm: Norm::SumOfSquares,
        ..ImitationParams::for_profile(Profile::Upstream)
    };
    check_loss_gradients("sum of squares, clamped", &pair, &p, 1.0);
    let mut pair = random_pair(6, 1, 2, 3, &[3, 3], Profile::Paper);
    pair.scale = None;
    let p = ImitationParams {
        norm: Norm::HalfMeanOverChannels,
        ..ImitationParams::for_profile(Profile::Paper)
    };
    check_loss_gradients("half mean, N_pos", &pair, &p, 1.0);
}

#[test]
fn adapter_gradients_and_adjoint() {
    for (seed, spatial, relu) in [
        (11, vec![3, 4], false),
        (12, vec![2, 2, 3], true),
        (13, vec![1, 5], true),
    ] {
        let pair = random_pair(seed, 2, 3, 2, &spatial, Profile::Paper);
        let out_shape = adapter::forward(
            pair.stereo.view(),
            pair.weight.view(),
            pair.bias.view(),
            relu,
        )
        .unwrap()
        .shape()
        .to_vec();
        let mut rng = SeededRng::new(seed + 100);
        let len: usize = out_shape.iter().product();
        let d_out =
            ArrayD::from_shape_vec(IxDyn(&out_shape), rng.uniform_vec(len, -1.0, 1.0)).unwrap();
        let g = adapter::backward(
            pair.stereo.view(),
            pair.weight.view(),
            pair.bias.view(),
            relu,
            d_out.view(),
        )
        .unwrap();
        let mut analytic: Vec<f64> = g.d_feature.iter().copied().collect();
        analytic.extend(g.d_weight.iter());
        analytic.extend(g.d_bias.iter());
        let run = |x: &[f64]| {
            let q = pair.with_flat(x);
            adapter::forward(q.stereo.view(), q.weight.view(), q.bias.view(), relu).unwrap()
        };
        let x = pair.flat();
        let dv: Vec<f64> = d_out.iter().copied().collect();
        let loss = |x: &[f64]| run(x).iter().zip(&dv).map(|(a, b)| a * b).sum::<f64>();
        check_gradient(
            "adapter",
            loss,
            &x,
            &analytic,
            &pair.blocks(),
            &FiniteDifference::default(),
        )
        .unwrap();
        let u = rng.uniform_vec(x.len(), -1.0, 1.0);
        let j_u = jvp_by_central_difference(|x| run(x).iter().copied().collect(), &x, &u, 1e-6);
        check_adjoint(
            "adapter",
            &j_u,
            &dv,
            &u,
            &analytic,
            Tolerance::new(1e-9, 1e-7),
        )
        .unwrap();
    }
}

#[test]
fn empty_mask_gives_zero_loss_and_zero_gradients_in_both_profiles() {
    for profile in Profile::ALL {
        let mut pair = random_pair(21, 1, 2, 2, &[3, 3], profile);
        pair.fg.fill(0.0);
        let p = params(profile, false);
        let out = forward(&pair.inputs(), &p).unwrap();
        assert_eq!(out.n_pos, 0);
        assert_eq!(out.loss, 0.0);
        let g = backward(&pair.inputs(), &p, 1.0).unwrap();
        assert!(g
            .d_stereo
            .iter()
            .chain(g.d_weight.iter())
            .chain(g.d_bias.iter())
            .all(|&v| v == 0.0));
    }
}

#[test]
fn upstream_normaliser_is_clamped_at_ten_and_divided_by_the_batch() {
    // One positive cell, C = 1, N = 2: L = ½ r² / max(1, 10) / 2.
    let stereo = ArrayD::from_shape_vec(IxDyn(&[2, 1, 1, 2]), vec![3.0, 0.0, 0.0, 0.0]).unwrap();
    let lidar = ArrayD::from_shape_vec(IxDyn(&[2, 1, 1, 2]), vec![2.0, 0.0, 0.0, 0.0]).unwrap();
    let fg = ArrayD::from_elem(IxDyn(&[2, 1, 2]), 1.0);
    let (w, b, s) = (
        Array2::from_elem((1, 1), 1.0),
        Array1::from_elem(1, 0.0),
        Array1::from_elem(1, 4.0),
    );
    let x = PairInputs {
        stereo: stereo.view(),
        weight: w.view(),
        bias: b.view(),
        lidar: lidar.view(),
        fg_mask: fg.view(),
        scale: Some(s.view()),
    };
    let out = forward(&x, &ImitationParams::for_profile(Profile::Upstream)).unwrap();
    assert_eq!(out.n_pos, 1);
    let r: f64 = 3.0 - 0.5;
    assert_eq!(out.loss, ((0.5 * (r * r)) * (1.0 / 10.0)) / 1.0 / 2.0);
}

#[test]
fn scale_rules_refuse_the_wrong_input() {
    let pair = random_pair(22, 1, 2, 2, &[2, 2], Profile::Upstream);
    let err = forward(
        &pair.inputs(),
        &ImitationParams::for_profile(Profile::Paper),
    )
    .unwrap_err();
    assert!(err.to_string().contains("scale"), "{err}");
    let mut pair = pair;
    pair.scale = None;
    assert!(forward(
        &pair.inputs(),
        &ImitationParams::for_profile(Profile::Upstream)
    )
    .is_err());
    let mut pair = random_pair(22, 1, 2, 2, &[2, 2], Profile::Upstream);
    pair.scale.as_mut().unwrap()[1] = 0.0;
    let err = forward(
        &pair.inputs(),
        &ImitationParams::for_profile(Profile::Upstream),
    )
    .unwrap_err();
    assert!(err.to_string().contains("scale[1]"), "{err}");
    let mut pair = random_pair(22, 1, 2, 2, &[2, 2], Profile::Upstream);
    pair.fg[[0, 1, 0]] = 0.5;
    let err = forward(
        &pair.inputs(),
        &ImitationParams::for_profile(Profile::Upstream),
    )
    .unwrap_err();
    assert!(err.to_string().contains("fg_mask[0, 1, 0]"), "{err}");
}

#[test]
fn all_zero_channel_gets_the_empty_channel_scale() {
    let mut pair = random_pair(23, 1, 2, 3, &[2, 3], Profile::Paper);
    pair.lidar.slice_mut(ndarray::s![.., 1, .., ..]).fill(0.0);
    let s = paper_scale(pair.lidar.view()).unwrap();
    assert_eq!(s[1], imitation::EMPTY_CHANNEL_SCALE);
    assert!(s[0] > 0.0 && s[2] > 0.0);
}

#[test]
fn running_scale_updates_only_with_more_than_ten_cells() {
    let lidar = ArrayD::from_elem(IxDyn(&[1, 2, 1, 11]), 3.0);
    let mut fg = ArrayD::from_elem(IxDyn(&[1, 1, 11]), 1.0);
    let scale = Array1::from_vec(vec![1.0, 2.0]);
    let p = ScaleUpdateParams::default();
    let u = update_running_scale(scale.view(), lidar.view(), fg.view(), &p).unwrap();
    assert!(u.updated);
    assert_eq!(u.positive_cells, 11);
    assert_eq!(
        u.scale.to_vec(),
        vec![
            1.0 * 0.99 + 3.0 * (1.0 - 0.99),
            2.0 * 0.99 + 3.0 * (1.0 - 0.99)
        ]
    );
    fg[[0, 0, 3]] = 0.0;
    let u = update_running_scale(scale.view(), lidar.view(), fg.view(), &p).unwrap();
    assert!(!u.updated);
    assert_eq!(u.scale, scale);
}

#[test]
fn running_scale_counts_zero_channels_of_positive_cells() {
    // 12 positive cells; channel 1 is non-zero in 6 of them: σ_batch[1] = 6·4/12 = 2.
    let mut lidar = ArrayD::from_elem(IxDyn(&[1, 2, 2, 6]), 1.0);
    lidar.slice_mut(ndarray::s![0, 1, 0, ..]).fill(4.0);
    lidar.slice_mut(ndarray::s![0, 1, 1, ..]).fill(0.0);
    let fg = ArrayD::from_elem(IxDyn(&[1, 2, 6]), 1.0);
    let u = update_running_scale(
        Array1::from_elem(2, 1.0).view(),
        lidar.view(),
        fg.view(),
        &ScaleUpdateParams::default(),
    )
    .unwrap();
    assert_eq!(u.batch_scale.to_vec(), vec![1.0, 2.0]);
}

#[test]
fn set_loss_is_the_sum_of_the_pairs() {
    let a = random_pair(31, 1, 3, 2, &[3, 4], Profile::Upstream);
    let b = random_pair(32, 1, 2, 2, &[2, 3, 4], Profile::Upstream);
    let p = ImitationParams::for_profile(Profile::Upstream);
    let (total, outs) = imitation::forward_set(&[(a.inputs(), p), (b.inputs(), p)]).unwrap();
    assert_eq!(total, 0.0 + outs[0].loss + outs[1].loss);
    let grads = imitation::backward_set(&[(a.inputs(), p), (b.inputs(), p)], 1.0).unwrap();
    assert_eq!(grads[1], backward(&b.inputs(), &p, 1.0).unwrap());
}

/// Least squares with nalgebra's SVD: for fixed features, the paper loss is a sum over output
/// channels `o` of `‖A [W[o, :], b[o]]ᵀ − t_o‖²` over the positive cells, with rows
/// `A = [F[n, :, s], 1]` and `t_o = T[n, o, s] / σ_o`. At that solution the oracle's
/// gradient with respect to the adapter vanishes.
#[test]
fn least_squares_adapter_makes_the_oracle_gradient_vanish() {
    for (seed, spatial) in [(41u64, vec![6, 7]), (42, vec![3, 4, 5])] {
        let mut pair = random_pair(seed, 2, 4, 3, &spatial, Profile::Paper);
        let p = params(Profile::Paper, false);
        let out = forward(&pair.inputs(), &p).unwrap();
        let sigma = out.scale.clone();
        let cells: usize = spatial.iter().product();
        let positive = out.positive_mask.as_slice().unwrap();
        let rows: Vec<(usize, usize)> = (0..2)
            .flat_map(|n| (0..cells).map(move |s| (n, s)))
            .filter(|&(n, s)| positive[n * cells + s] == 1.0)
            .collect();
        assert!(
            rows.len() > 10,
            "need an over-determined system, got {} rows",
            rows.len()
        );
        let (c_in, c_out) = (4, 3);
        let f = pair.stereo.as_slice().unwrap().to_vec();
        let t = pair.lidar.as_slice().unwrap().to_vec();
        let a = nalgebra::DMatrix::<f64>::from_fn(rows.len(), c_in + 1, |r, j| {
            let (n, s) = rows[r];
            if j < c_in {
                f[(n * c_in + j) * cells + s]
            } else {
                1.0
            }
        });
        let y = nalgebra::DMatrix::<f64>::from_fn(rows.len(), c_out, |r, o| {
            let (n, s) = rows[r];
            t[(n * c_out + o) * cells + s] / sigma[o]
        });
        let sol = a.svd(true, true).solve(&y, 1e-14).unwrap();
        for o in 0..c_out {
            for i in 0..c_in {
                pair.weight[[o, i]] = sol[(i, o)];
            }
            pair.bias[o] = sol[(c_in, o)];
        }
        let g = backward(&pair.inputs(), &p, 1.0).unwrap();
        let worst = g
            .d_weight
            .iter()
            .chain(g.d_bias.iter())
            .fold(0.0f64, |m, v| m.max(v.abs()));
        assert!(
            worst <= 1e-10,
            "adapter gradient at the least-squares solution: {worst:e}"
        );
        // And the solution is a minimum: moving away increases the loss.
        let base = forward(&pair.inputs(), &p).unwrap().loss;
        let mut moved = pair.clone();
        moved.bias[0] += 1e-3;
        assert!(forward(&moved.inputs(), &p).unwrap().loss > base);
    }
}

/// The BEV point-in-box test against parry's rectangle (`Cuboid` with a pose) on random
/// boxes and points; points within 1e-9 m of an edge line are skipped (there the answer
/// is decided by rounding, which the golden cases pin instead).
#[test]
fn point_in_box_agrees_with_parry() {
    use parry2d_f64::math::{Pose, Vector};
    use parry2d_f64::query::PointQuery;
    use parry2d_f64::shape::Cuboid;
    let mut rng = SeededRng::new(51);
    let (mut inside, mut outside, mut skipped) = (0, 0, 0);
    for _ in 0..300 {
        let b = Box3d::from_array([
            rng.uniform(-5.0, 5.0),
            rng.uniform(-5.0, 5.0),
            rng.uniform(-1.0, 1.0),
            rng.uniform(0.3, 5.0),
            rng.uniform(0.3, 3.0),
            rng.uniform(0.5, 2.0),
            rng.uniform(-7.0, 7.0),
        ]);
        let shape = Cuboid::new(Vector::new(b.dx / 2.0, b.dy / 2.0));
        let pose = Pose::new(Vector::new(b.x, b.y), b.heading);
        for _ in 0..100 {
            let (px, py) = (b.x + rng.uniform(-3.0, 3.0), b.y + rng.uniform(-3.0, 3.0));
            let (u, v) = b.bev_local(px, py);
            if (u.abs() - b.dx / 2.0).abs() < 1e-9 || (v.abs() - b.dy / 2.0).abs() < 1e-9 {
                skipped += 1;
                continue;
            }
            let theirs = shape.contains_point(&pose, Vector::new(px, py));
            let closed = point_in_box(&b, px, py, None, BoundaryRule::Closed);
            let strict = point_in_box(
                &b,
                px,
                py,
                None,
                BoundaryRule::StrictWithMargin { margin: 0.0 },
            );
            assert_eq!(
                closed, theirs,
                "box {b:?} point ({px}, {py}) local ({u}, {v})"
            );
            assert_eq!(strict, theirs);
            if theirs {
                inside += 1;
            } else {
                outside += 1;
            }
        }
    }
    assert!(
        inside > 3000 && outside > 10000,
        "inside {inside}, outside {outside}"
    );
    assert!(skipped < 10, "skipped {skipped}");
}

fn grid_params(profile: Profile, range: [f64; 6], grid: Vec<usize>) -> ForegroundMaskParams {
    ForegroundMaskParams {
        range,
        grid,
        ..ForegroundMaskParams::for_profile(profile)
    }
}

#[test]
fn cells_exactly_on_an_axis_aligned_edge() {
    // 1 m voxel centres at x, y ∈ {0.5, 1.5, 2.5, 3.5}; a 2 x 2 box centred at (1.5, 1.5)
    // has edges through the centres x, y = 0.5 and 2.5 exactly.
    let boxes = Array3::from_shape_vec((1, 1, 7), vec![1.5, 1.5, 0.0, 2.0, 2.0, 1.0, 0.0]).unwrap();
    let mut p = grid_params(Profile::Paper, [0.0, 0.0, -1.0, 4.0, 4.0, 1.0], vec![4, 4]);
    let closed = foreground_mask(boxes.view(), &p).unwrap();
    assert_eq!(closed.sum(), 9.0);
    p.boundary = BoundaryRule::StrictWithMargin { margin: 0.0 };
    assert_eq!(foreground_mask(boxes.view(), &p).unwrap().sum(), 1.0);
    p.boundary = BoundaryRule::StrictWithMargin {
        margin: UPSTREAM_MARGIN,
    };
    assert_eq!(foreground_mask(boxes.view(), &p).unwrap(), closed);
}

#[test]
fn upstream_cells_sit_on_the_anchor_grid() {
    let p = ForegroundMaskParams::for_profile(Profile::Upstream);
    let xs = p.cell_coordinates(0, 288);
    let ys = p.cell_coordinates(1, 304);
    assert_eq!((xs[0], ys[0]), (2.0, -30.4));
    assert!((xs[287] - 59.6).abs() < 1e-12 && (ys[303] - 30.4).abs() < 1e-12);
    let paper = ForegroundMaskParams {
        range: liga_ref::imitation_mask::UPSTREAM_RANGE,
        positions: CellPositions::VoxelCentres,
        ..p
    };
    assert_eq!(paper.cell_coordinates(0, 288)[0], 2.1);
}

#[test]
fn height_rule_bev_repeats_and_inside_3d_tests_the_voxel_centre() {
    // Z = 4 layers of 1 m over [-2, 2]: centres -1.5, -0.5, 0.5, 1.5; the box spans z ∈ [-1, 1].
    let boxes = Array3::from_shape_vec((1, 1, 7), vec![1.0, 1.0, 0.0, 1.0, 1.0, 2.0, 0.0]).unwrap();
    let mut p = grid_params(
        Profile::Paper,
        [0.0, 0.0, -2.0, 2.0, 2.0, 2.0],
        vec![4, 2, 2],
    );
    let m = foreground_mask(boxes.view(), &p).unwrap();
    let per_layer: Vec<f64> = (0..4)
        .map(|k| m.slice(ndarray::s![0, k, .., ..]).sum())
        .collect();
    // The box covers x, y ∈ [0.5, 1.5]: the centres 0.5 and 1.5 on its edges, 4 cells.
    assert_eq!(per_layer, vec![0.0, 4.0, 4.0, 0.0]);
    p.height = HeightRule::BevOnly;
    let m = foreground_mask(boxes.view(), &p).unwrap();
    assert_eq!(m.sum(), 16.0);
}

#[test]
fn padding_rows_are_skipped_and_bad_boxes_named() {
    let mut boxes = Array3::<f64>::zeros((2, 2, 7));
    let p = grid_params(
        Profile::Upstream,
        [-1.0, -1.0, -1.0, 1.0, 1.0, 1.0],
        vec![3, 3],
    );
    // Anchor grid {-1, 0, 1}²: the origin is a cell; a zero-size box there would count
    // under the margin rule, but all-zero rows are padding.
    assert_eq!(foreground_mask(boxes.view(), &p).unwrap().sum(), 0.0);
    boxes[[1, 1, 3]] = 1.0;
    let err = foreground_mask(boxes.view(), &p).unwrap_err().to_string();
    assert!(err.contains("boxes[1, 1].dy"), "{err}");
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, .. ProptestConfig::default() })]

    /// Loss 0 (and gradients 0) when g(F) equals the normalised LiDAR feature on the
    /// positive cells, whatever F is elsewhere: W = I, b = 0, F = T/σ there.
    #[test]
    fn zero_loss_when_the_adapter_reproduces_the_target(seed in any::<u64>(), upstream in any::<bool>(), relu in any::<bool>(), three_d in any::<bool>()) {
        let profile = if upstream { Profile::Upstream } else { Profile::Paper };
        let spatial: Vec<usize> = if three_d { vec![2, 3, 2] } else { vec![3, 4] };
        let mut pair = random_pair(seed, 2, 3, 3, &spatial, profile);
        if relu {
            pair.lidar.mapv_inplace(f64::abs);
        }
        let p = params(profile, relu);
        let out = forward(&pair.inputs(), &p).unwrap();
        pair.weight = Array2::eye(3);
        pair.bias.fill(0.0);
        let cells: usize = spatial.iter().product();
        let positive = out.positive_mask.as_slice().unwrap().to_vec();
        let t = pair.lidar.as_slice().unwrap().to_vec();
        let f = pair.stereo.as_slice_mut().unwrap();
        for n in 0..2 {
            for s in 0..cells {
                if positive[n * cells + s] == 1.0 {
                    for c in 0..3 {
                        f[(n * 3 + c) * cells + s] = t[(n * 3 + c) * cells + s] / out.scale[c];
                    }
                }
            }
        }
        prop_assert_eq!(forward(&pair.inputs(), &p).unwrap().loss, 0.0);
        let g = backward(&pair.inputs(), &p, 1.0).unwrap();
        prop_assert!(g.d_stereo.iter().chain(g.d_weight.iter()).chain(g.d_bias.iter()).all(|&v| v == 0.0));
    }

    /// The gradient with respect to the stereo feature is exactly 0 at every cell that is
    /// not positive (background, or an empty LiDAR cell).
    #[test]
    fn gradient_is_exactly_zero_off_the_mask(seed in any::<u64>(), upstream in any::<bool>(), relu in any::<bool>()) {
        let profile = if upstream { Profile::Upstream } else { Profile::Paper };
        let pair = random_pair(seed, 2, 2, 3, &[2, 2, 3], profile);
        let p = params(profile, relu);
        let out = forward(&pair.inputs(), &p).unwrap();
        let g = backward(&pair.inputs(), &p, 1.0).unwrap();
        let positive = out.positive_mask.as_slice().unwrap();
        let d = g.d_stereo.as_slice().unwrap();
        let cells = 12;
        for n in 0..2 {
            for s in 0..cells {
                for c in 0..2 {
                    let v = d[(n * 2 + c) * cells + s];
                    if positive[n * cells + s] == 0.0 {
                        prop_assert_eq!(v.to_bits(), 0.0f64.to_bits());
                    }
                }
            }
        }
    }

    /// Scaling the LiDAR feature by k > 0 leaves the paper loss unchanged: exactly for
    /// powers of two, to 1e-12 relative otherwise.
    #[test]
    fn paper_loss_is_invariant_to_scaling_the_lidar_feature(seed in any::<u64>(), exponent in -20i32..20, k in 1e-3f64..1e3) {
        let pair = random_pair(seed, 1, 2, 3, &[3, 4], Profile::Paper);
        let p = params(Profile::Paper, false);
        let base = forward(&pair.inputs(), &p).unwrap().loss;
        let mut scaled = pair.clone();
        scaled.lidar.mapv_inplace(|v| v * 2f64.powi(exponent));
        prop_assert_eq!(forward(&scaled.inputs(), &p).unwrap().loss, base);
        let mut scaled = pair.clone();
        scaled.lidar.mapv_inplace(|v| v * k);
        let l = forward(&scaled.inputs(), &p).unwrap().loss;
        prop_assert!((l - base).abs() <= 1e-12 * base.abs(), "{} vs {}", l, base);
    }
}

#[test]
fn unsupported_params_are_rejected() {
    let pair = random_pair(61, 1, 2, 2, &[2, 2], Profile::Upstream);
    let p = ImitationParams {
        normaliser: Normaliser::ClampedCountOverBatch { min_count: 0.0 },
        ..ImitationParams::for_profile(Profile::Upstream)
    };
    assert!(forward(&pair.inputs(), &p).is_err());
    let p = ImitationParams {
        scale: ScaleRule::Given,
        ..ImitationParams::for_profile(Profile::Paper)
    };
    assert!(forward(&pair.inputs(), &p).is_ok());
}

mod registry {
    use super::*;
    use liga_ref::imitation::op::{ImitationLossOp, ImitationSetParams};
    use liga_ref::registry::{by_name, ExampleSize, Op};
    use liga_ref::tensor::TensorMap;

    #[test]
    fn the_set_op_sums_the_pairs_and_returns_no_lidar_gradient() {
        for profile in Profile::ALL {
            let op = ImitationLossOp;
            let params = serde_json::to_value(ImitationSetParams::for_profile(profile)).unwrap();
            let inputs = op
                .example_inputs(&params, ExampleSize::Toy, 3, true)
                .unwrap();
            let out = op.run(&params, &inputs, "test").unwrap();
            let total = out["loss"].iter().next().copied().unwrap();
            let bev = out["loss_bev"].iter().next().copied().unwrap();
            let vol = out["loss_volume"].iter().next().copied().unwrap();
            assert_eq!(total, 0.0 + bev + vol);
            assert!(out.keys().all(|k| !k.starts_with("d_lidar")
                && !k.starts_with("d_fg")
                && !k.starts_with("d_scale")));
            for pair in ["bev", "volume"] {
                assert_eq!(
                    out[&format!("d_stereo_{pair}")].shape(),
                    inputs[&format!("stereo_{pair}")].shape()
                );
            }
            // One pair alone gives the same term.
            let mut only_bev = TensorMap::new();
            for (k, v) in &inputs {
                if !k.ends_with("_volume") {
                    only_bev.insert(k.clone(), v.clone());
                }
            }
            let out_bev = op.run(&params, &only_bev, "test").unwrap();
            assert_eq!(out_bev["loss"], out["loss_bev"]);
            assert_eq!(out_bev["d_weight_bev"], out["d_weight_bev"]);
        }
    }

    #[test]
    fn a_pair_tensor_without_its_stereo_feature_is_an_error() {
        let op = by_name("imitation").unwrap();
        let params = op.default_params(Profile::Paper);
        let mut inputs = op
            .example_inputs(&params, ExampleSize::Toy, 3, false)
            .unwrap();
        inputs.remove("stereo_volume");
        let err = op.run(&params, &inputs, "x.npz").unwrap_err().to_string();
        assert!(err.contains("stereo_volume"), "{err}");
        let empty = TensorMap::new();
        assert!(op.run(&params, &empty, "x.npz").is_err());
    }

    #[test]
    fn every_imitation_op_runs_its_examples_in_both_profiles() {
        for name in [
            "imitation-adapter",
            "imitation-mask",
            "imitation",
            "imitation-scale-update",
        ] {
            let op = by_name(name).unwrap();
            for profile in Profile::ALL {
                let params = op.default_params(profile);
                let inputs = op
                    .example_inputs(&params, ExampleSize::Toy, 5, true)
                    .unwrap();
                op.run(&params, &inputs, "example").unwrap();
            }
        }
    }
}

/// The closed point-in-box rule is decided exactly (issue 20): the point `(c, s)`, with
/// `c`, `s` libm's cosine and sine of the heading, is at local `u = c² + s²` (exactly,
/// `v = 0`) from the centre of a box of length 2 at that heading, so it is inside iff
/// the real `c² + s² <= 1`, checked here in integers (`c = M_c 2⁻⁵⁶`). A rounded
/// evaluation gets some of these wrong (asserted, so the check can tell).
#[test]
fn closed_rule_is_decided_by_the_exact_local_coordinate() {
    use liga_ref::imitation_mask::{point_in_box, BoundaryRule};
    let (mut inside, mut rounded_wrong) = (0, 0);
    for k in 0..2000 {
        let h = 0.1 + 1.3 * (k as f64) / 2000.0;
        let (s, c) = (libm::sin(h), libm::cos(h));
        let m = |v: f64| (v * (1u64 << 56) as f64) as u128;
        assert_eq!(m(c) as f64, c * (1u64 << 56) as f64);
        let exact_inside = m(c) * m(c) + m(s) * m(s) <= 1u128 << 112;
        let b = Box3d::from_array([0.0, 0.0, 0.0, 2.0, 1.0, 1.0, h]);
        let got = point_in_box(&b, c, s, None, BoundaryRule::Closed);
        assert_eq!(got, exact_inside, "heading {h:e}");
        inside += usize::from(exact_inside);
        let (u, v) = b.bev_local(c, s);
        rounded_wrong += usize::from((u.abs() <= 1.0 && v.abs() <= 0.5) != exact_inside);
    }
    assert!(inside > 0 && inside < 2000, "{inside}");
    assert!(
        rounded_wrong > 0,
        "the rounded evaluation agrees everywhere here"
    );
}
