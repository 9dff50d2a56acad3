//! Eq. S2, the IoU loss: exact gradient through the decoder, the upstream-style central
//! difference output, errors. Spec: `spec/iou3d.md`, "IoU loss".

use liga_ref::box_coder::encode;
use liga_ref::boxes::Box3d;
use liga_ref::gradcheck::{check_gradient, Blocks, FiniteDifference};
use liga_ref::iou3d::clip_bev;
use liga_ref::iou_loss::{backward, forward, upstream_fd_jacobian, IouLossParams};
use liga_ref::profile::Profile;
use liga_ref::rng::SeededRng;
use ndarray::Array2;

/// Car-sized anchor, ground truth nearby, prediction nearby: a positive anchor.
fn positive(rng: &mut SeededRng) -> (Box3d, Box3d, Box3d) {
    let a = Box3d::from_array([
        rng.uniform(5.0, 50.0),
        rng.uniform(-20.0, 20.0),
        -1.0,
        3.9,
        1.6,
        1.56,
        if rng.uniform01() < 0.5 { 0.0 } else { 1.57 },
    ]);
    let jitter = |rng: &mut SeededRng, b: &Box3d, s: f64| {
        Box3d::from_array([
            b.x + rng.uniform(-0.6, 0.6) * s,
            b.y + rng.uniform(-0.6, 0.6) * s,
            b.z + rng.uniform(-0.3, 0.3) * s,
            b.dx * (1.0 + rng.uniform(-0.2, 0.2) * s),
            b.dy * (1.0 + rng.uniform(-0.2, 0.2) * s),
            b.dz * (1.0 + rng.uniform(-0.2, 0.2) * s),
            b.heading + rng.uniform(-0.5, 0.5) * s,
        ])
    };
    let g = jitter(rng, &a, 1.0);
    let p = jitter(rng, &g, 0.5);
    (a, g, p)
}

fn smooth(p: &Box3d, g: &Box3d) -> bool {
    let c = clip_bev(p, g);
    !c.vertices.is_empty()
        && !c.degenerate
        && (p.z_top() - g.z_top()).abs() > 1e-3
        && (p.z_bottom() - g.z_bottom()).abs() > 1e-3
}

#[test]
fn exact_gradient_matches_central_differences_through_the_decoder() {
    for profile in Profile::ALL {
        let params = IouLossParams::for_profile(profile);
        let mut rng = SeededRng::new(5);
        let (mut anchors, mut gts, mut preds) = (vec![], vec![], vec![]);
        while anchors.len() < 8 {
            let (a, g, p) = positive(&mut rng);
            if smooth(&p, &g) {
                anchors.push(a);
                gts.push(g);
                preds.push(p);
            }
        }
        let n = anchors.len();
        let deltas = encode(&params.coder, &preds, &anchors).unwrap();
        let weights = rng.uniform_vec(n, 0.1, 1.0);
        let d_loss = rng.uniform_vec(n, 0.5, 1.5);
        let grads = backward(&params, deltas.view(), &anchors, &gts, &weights, &d_loss).unwrap();
        let x: Vec<f64> = deltas.iter().copied().collect();
        check_gradient(
            &format!("iou_loss {profile}"),
            |x| {
                let d = Array2::from_shape_vec((n, 7), x.to_vec()).unwrap();
                let f = forward(&params, d.view(), &anchors, &gts, &weights).unwrap();
                f.loss.iter().zip(&d_loss).map(|(l, g)| l * g).sum()
            },
            &x,
            grads.d_deltas.as_slice().unwrap(),
            &Blocks::single("deltas", &[n, 7]),
            &FiniteDifference::default(),
        )
        .unwrap();

        // With a tiny step, the upstream-style output converges to the exact gradient.
        let mut fine = params;
        fine.fd_step = 1e-7;
        let g2 = backward(&fine, deltas.view(), &anchors, &gts, &weights, &d_loss).unwrap();
        for (e, f) in grads.d_deltas.iter().zip(g2.d_deltas_upstream_fd.iter()) {
            assert!((e - f).abs() <= 1e-6 * e.abs().max(1.0), "{e} vs {f}");
        }
    }
}

#[test]
fn loss_is_weighted_one_minus_iou() {
    let params = IouLossParams::for_profile(Profile::Upstream);
    let a = Box3d::from_array([10.0, 0.0, -1.0, 2.0, 2.0, 2.0, 0.0]);
    let g = Box3d::from_array([11.0, 0.0, -1.0, 2.0, 2.0, 2.0, 0.0]);
    let f = forward(&params, Array2::zeros((1, 7)).view(), &[a], &[g], &[0.25]).unwrap();
    assert!((f.iou[0] - 1.0 / 3.0).abs() < 1e-15);
    assert!((f.loss[0] - 0.25 * (2.0 / 3.0)).abs() < 1e-15);
}

#[test]
fn upstream_fd_on_axis_aligned_shift_has_the_exact_sign() {
    // The oracle's FD runs on the exact IoU, so for two 2 m cubes 5 mm apart it has the
    // right sign (upstream's float32 kernel with its 1 cm margin gets it wrong).
    let params = IouLossParams::for_profile(Profile::Upstream);
    let g = Box3d::from_array([0.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0]);
    let p = Box3d::from_array([0.005, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0]);
    let jac = upstream_fd_jacobian(&params, &p, &g, 0).unwrap();
    assert!(jac[0] < 0.0, "{jac:?}");
}

#[test]
fn errors_name_inputs() {
    let params = IouLossParams::for_profile(Profile::Upstream);
    let a = Box3d::from_array([10.0, 0.0, -1.0, 2.0, 2.0, 2.0, 0.0]);
    let mut bad = a;
    bad.dy = f64::NAN;
    let d = Array2::zeros((1, 7));
    let e = forward(&params, d.view(), &[a], &[bad], &[1.0])
        .unwrap_err()
        .to_string();
    assert!(e.contains("gt_boxes[0].dy"), "{e}");
    let e = forward(&params, d.view(), &[a], &[a], &[f64::INFINITY])
        .unwrap_err()
        .to_string();
    assert!(e.contains("weights"), "{e}");
    assert!(forward(&params, Array2::zeros((2, 7)).view(), &[a], &[a], &[1.0]).is_err());
    // A sub-millimetre prediction cannot take a 1e-3 step in its size.
    let tiny = Box3d::from_array([10.0, 0.0, -1.0, 5e-4, 2.0, 2.0, 0.0]);
    let deltas = encode(&params.coder, &[tiny], &[a]).unwrap();
    let e = backward(&params, deltas.view(), &[a], &[a], &[1.0], &[1.0])
        .unwrap_err()
        .to_string();
    assert!(e.contains("fd_step"), "{e}");
}
