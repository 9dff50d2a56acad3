//! Conformance tests for Eq. 5, the total loss: the gradient (by central differences and
//! the adjoint test), the two assemblies, the log values, errors.

use liga_ref::gradcheck::{
    check_adjoint, check_gradient, dot, Blocks, FiniteDifference, Tolerance,
};
use liga_ref::profile::Profile;
use liga_ref::registry;
use liga_ref::rng::SeededRng;
use liga_ref::training::total_loss::{
    forward, gradient, Assembly, Terms, TotalLossParams, LOG_KEYS, TERM_NAMES,
};

fn outputs(p: &TotalLossParams, x: &[f64]) -> Vec<f64> {
    let r = forward(p, &Terms::from_array(std::array::from_fn(|i| x[i]))).unwrap();
    let mut v = vec![r.l, r.l_det, r.l_im, r.l_2d];
    v.extend(r.weighted);
    v.extend(r.log);
    v
}

#[test]
fn gradient_is_the_weights_by_central_differences_and_the_adjoint_test() {
    let mut rng = SeededRng::new(5);
    for profile in Profile::ALL {
        let p = TotalLossParams::for_profile(profile);
        let x = rng.uniform_vec(10, 0.1, 3.0);
        let g = gradient(&p);
        check_gradient(
            &format!("total-loss {profile}"),
            |x: &[f64]| outputs(&p, x)[0],
            &x,
            &g,
            &Blocks::single("terms", &[10]),
            &FiniteDifference::default(),
        )
        .unwrap();
        // L is linear: J u = L(u) exactly (no constant term), and Jᵀ v = v · λ.
        let u = rng.uniform_vec(10, -1.0, 1.0);
        let v = rng.uniform(0.5, 1.5);
        let j_u = [outputs(&p, &u)[0]];
        let jt_v: Vec<f64> = g.iter().map(|l| l * v).collect();
        check_adjoint(
            "total-loss",
            &j_u,
            &[v],
            &u,
            &jt_v,
            Tolerance::new(1e-14, 1e-13),
        )
        .unwrap();
        assert!((dot(&g, &u) - j_u[0]).abs() < 1e-13);
    }
}

#[test]
fn the_paper_weights_and_the_upstream_log_keys() {
    let p = TotalLossParams::for_profile(Profile::Upstream);
    assert_eq!(
        gradient(&p),
        [1.0, 1.0, 0.5, 1.0, 0.2, 1.0, 1.0, 1.0, 1.0, 1.0]
    );
    assert_eq!(p.assembly, Assembly::Upstream);
    // One-hot terms show which log key carries which term and whether it is weighted.
    let key = |k: &str| LOG_KEYS.iter().position(|x| *x == k).unwrap();
    for (i, name) in TERM_NAMES.iter().enumerate() {
        let mut v = [0.0; 10];
        v[i] = 2.0;
        let r = forward(&p, &Terms::from_array(v)).unwrap();
        assert_eq!(r.l, 2.0 * gradient(&p)[i], "{name}");
        assert_eq!(r.log[key("loss")], r.l);
        match *name {
            "L_reg_l1" => assert_eq!(r.log[key("rpn_loss_loc")], 1.0),
            "L_reg_iou" => assert_eq!(r.log[key("rpn_loss_iou")], 2.0), // before its weight
            "L_dir" => assert_eq!(r.log[key("rpn_loss_dir")], 2.0 * 0.2),
            "L_depth" => {
                assert_eq!(r.log[key("loss_depth")], 2.0);
                assert_eq!(r.log[key("loss_depth_0_ce")], 2.0);
                assert_eq!(r.log[key("loss_rpn")], 0.0);
            }
            "L_im_volume" => {
                assert_eq!(r.log[key("rpn_loss_imitation_volume_features")], 2.0);
                assert_eq!(r.log[key("rpn_loss")], 2.0);
            }
            "L_2d_bbox" => {
                assert_eq!(r.log[key("rpn2d_loss_bbox")], 2.0);
                assert_eq!(r.log[key("loss_rpn2d")], 2.0);
            }
            _ => {}
        }
    }
}

#[test]
fn the_two_assemblies_differ_only_in_rounding() {
    let mut rng = SeededRng::new(9);
    for _ in 0..200 {
        let t = Terms::from_array(std::array::from_fn(|_| rng.uniform(0.0, 5.0)));
        let a = forward(&TotalLossParams::for_profile(Profile::Paper), &t).unwrap();
        let b = forward(&TotalLossParams::for_profile(Profile::Upstream), &t).unwrap();
        assert!((a.l - b.l).abs() <= 8.0 * f64::EPSILON * a.l);
    }
    // The golden case that separates them by one unit in the last place.
    let t = Terms::from_array([
        0.0,
        1.0,
        2f64.powi(-52),
        2f64.powi(-53),
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
    ]);
    let a = forward(&TotalLossParams::for_profile(Profile::Paper), &t).unwrap();
    let b = forward(&TotalLossParams::for_profile(Profile::Upstream), &t).unwrap();
    assert_eq!((a.l, b.l), (1.0, 1.0 + f64::EPSILON));
}

#[test]
fn non_finite_terms_and_weights_are_errors_naming_them() {
    let mut t = Terms::from_array([1.0; 10]);
    t.l_dir = f64::NAN;
    let err = forward(&TotalLossParams::for_profile(Profile::Paper), &t)
        .unwrap_err()
        .to_string();
    assert!(err.contains("L_dir"), "{err}");
    let mut p = TotalLossParams::for_profile(Profile::Paper);
    p.lambda_im = -1.0;
    let err = forward(&p, &Terms::from_array([1.0; 10]))
        .unwrap_err()
        .to_string();
    assert!(err.contains("lambda_im"), "{err}");
    // Through the op: a term given as a vector is a shape error naming it.
    let op = registry::by_name("total-loss").unwrap();
    let params = op.default_params(Profile::Upstream);
    let mut map = op
        .example_inputs(&params, registry::ExampleSize::Toy, 1, true)
        .unwrap();
    map.insert("L_cls".into(), ndarray::ArrayD::zeros(ndarray::IxDyn(&[2])));
    let err = op.run(&params, &map, "t").unwrap_err().to_string();
    assert!(err.contains("L_cls"), "{err}");
}
