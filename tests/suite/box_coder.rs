//! Eq. S1 box encoding/decoding: round trips, gradient and adjoint checks, errors.
//! Spec: `spec/box_coder.md`.

use liga_ref::box_coder::{decode, decode_backward, encode, encode_backward, BoxCoderParams};
use liga_ref::boxes::Box3d;
use liga_ref::gradcheck::{
    check_adjoint, check_gradient, jvp_by_central_difference, Blocks, FiniteDifference, Tolerance,
};
use liga_ref::profile::Profile;
use liga_ref::rng::SeededRng;
use ndarray::Array2;
use proptest::prelude::*;

fn random_box(rng: &mut SeededRng) -> Box3d {
    Box3d::from_array([
        rng.uniform(2.0, 60.0),
        rng.uniform(-30.0, 30.0),
        rng.uniform(-3.0, 1.0),
        rng.uniform(0.5, 5.0),
        rng.uniform(0.4, 2.5),
        rng.uniform(1.0, 2.0),
        rng.uniform(-3.0, 3.0),
    ])
}

/// A box near an anchor, with a heading residual inside (−π, π) away from the wrap.
fn random_pair(rng: &mut SeededRng) -> (Box3d, Box3d) {
    let a = random_box(rng);
    let mut g = random_box(rng);
    g.x = a.x + rng.uniform(-2.0, 2.0);
    g.y = a.y + rng.uniform(-2.0, 2.0);
    g.z = a.z + rng.uniform(-0.5, 0.5);
    g.heading = a.heading + rng.uniform(-3.0, 3.0);
    (g, a)
}

fn to_boxes(x: &[f64]) -> Vec<Box3d> {
    x.chunks(7)
        .map(|c| Box3d::from_array([c[0], c[1], c[2], c[3], c[4], c[5], c[6]]))
        .collect()
}

#[test]
fn encode_and_decode_gradients_match_central_differences() {
    let mut rng = SeededRng::new(11);
    for profile in Profile::ALL {
        let p = BoxCoderParams::for_profile(profile);
        let pairs: Vec<(Box3d, Box3d)> = (0..6).map(|_| random_pair(&mut rng)).collect();
        let boxes: Vec<Box3d> = pairs.iter().map(|p| p.0).collect();
        let anchors: Vec<Box3d> = pairs.iter().map(|p| p.1).collect();
        let n = boxes.len();
        let cot = Array2::from_shape_vec((n, 7), rng.uniform_vec(n * 7, -1.0, 1.0)).unwrap();
        let blocks = Blocks::single("boxes", &[n, 7]);

        let x: Vec<f64> = boxes.iter().flat_map(|b| b.to_array()).collect();
        let d_boxes = encode_backward(&p, &boxes, &anchors, cot.view()).unwrap();
        check_gradient(
            &format!("encode {profile}"),
            |x| {
                let c = encode(&p, &to_boxes(x), &anchors).unwrap();
                c.iter().zip(cot.iter()).map(|(a, b)| a * b).sum()
            },
            &x,
            d_boxes.as_slice().unwrap(),
            &blocks,
            &FiniteDifference::default(),
        )
        .unwrap();

        let codes = encode(&p, &boxes, &anchors).unwrap();
        let xc: Vec<f64> = codes.iter().copied().collect();
        let d_codes = decode_backward(&p, codes.view(), &anchors, cot.view()).unwrap();
        check_gradient(
            &format!("decode {profile}"),
            |x| {
                let c = Array2::from_shape_vec((n, 7), x.to_vec()).unwrap();
                let b = decode(&p, c.view(), &anchors).unwrap();
                b.iter()
                    .flat_map(|b| b.to_array())
                    .zip(cot.iter())
                    .map(|(a, b)| a * b)
                    .sum()
            },
            &xc,
            d_codes.as_slice().unwrap(),
            &Blocks::single("codes", &[n, 7]),
            &FiniteDifference::default(),
        )
        .unwrap();

        // Adjoint of the decoder.
        let u = rng.uniform_vec(n * 7, -1.0, 1.0);
        let v = rng.uniform_vec(n * 7, -1.0, 1.0);
        let j_u = jvp_by_central_difference(
            |x| {
                let c = Array2::from_shape_vec((n, 7), x.to_vec()).unwrap();
                decode(&p, c.view(), &anchors)
                    .unwrap()
                    .iter()
                    .flat_map(|b| b.to_array())
                    .collect()
            },
            &xc,
            &u,
            1e-6,
        );
        let v_mat = Array2::from_shape_vec((n, 7), v.clone()).unwrap();
        let jt_v = decode_backward(&p, codes.view(), &anchors, v_mat.view()).unwrap();
        check_adjoint(
            &format!("decode {profile}"),
            &j_u,
            &v,
            &u,
            jt_v.as_slice().unwrap(),
            Tolerance::new(1e-9, 1e-8),
        )
        .unwrap();
    }
}

#[test]
fn degenerate_inputs_are_errors() {
    let p = BoxCoderParams::for_profile(Profile::Upstream);
    let a = Box3d::from_array([10.0, 0.0, -1.0, 3.9, 1.6, 1.56, 0.0]);
    let mut bad = a;
    bad.dz = 0.0;
    let e = encode(&p, &[bad], &[a]).unwrap_err().to_string();
    assert!(e.contains("boxes[0].dz"), "{e}");
    let e = encode(&p, &[a], &[bad]).unwrap_err().to_string();
    assert!(e.contains("anchors[0].dz"), "{e}");
    let mut codes = Array2::zeros((1, 7));
    codes[[0, 3]] = 1000.0;
    let e = decode(&p, codes.view(), &[a]).unwrap_err().to_string();
    assert!(e.contains("decoded[0].dx"), "{e}");
    codes[[0, 3]] = f64::NAN;
    assert!(decode(&p, codes.view(), &[a]).is_err());
    assert!(encode(&p, &[a, a], &[a]).is_err());
}

#[test]
fn upstream_wraps_the_angle_residual() {
    let p = BoxCoderParams::for_profile(Profile::Upstream);
    let a = Box3d::from_array([10.0, 0.0, -1.0, 3.9, 1.6, 1.56, 3.0]);
    let mut g = a;
    g.heading = -3.0;
    let t = encode(&p, &[g], &[a]).unwrap();
    let want = -6.0 + core::f64::consts::TAU;
    assert!((t[[0, 6]] - want).abs() < 1e-15);
    // Decoding does not unwrap: the decoded heading is a.heading + r_t = g.heading + 2π.
    let back = decode(&p, t.view(), &[a]).unwrap();
    assert!((back[0].heading - (g.heading + core::f64::consts::TAU)).abs() < 1e-14);
}

fn arb_box() -> impl Strategy<Value = Box3d> {
    (
        2.0..60.0f64,
        -30.0..30.0f64,
        -3.0..1.0f64,
        0.1..6.0f64,
        0.1..3.0f64,
        0.1..3.0f64,
        -3.1..3.1f64,
    )
        .prop_map(|(x, y, z, dx, dy, dz, h)| Box3d::from_array([x, y, z, dx, dy, dz, h]))
}

proptest! {
    #[test]
    fn decode_of_encode_is_identity(g in arb_box(), a in arb_box()) {
        for profile in Profile::ALL {
            let p = BoxCoderParams::for_profile(profile);
            let t = encode(&p, &[g], &[a]).unwrap();
            let back = decode(&p, t.view(), &[a]).unwrap()[0];
            let (ga, ba) = (g.to_array(), back.to_array());
            for k in 0..6 {
                prop_assert!((ga[k] - ba[k]).abs() <= 1e-13 * ga[k].abs().max(1.0), "{profile} field {k}: {} vs {}", ga[k], ba[k]);
            }
            // The heading comes back up to the wrap (upstream) — equal modulo 2π.
            let dh = limit(ga[6] - ba[6]);
            prop_assert!(dh.abs() <= 1e-13, "{profile} heading: {} vs {}", ga[6], ba[6]);
        }
    }
}

fn limit(v: f64) -> f64 {
    liga_ref::box_coder::limit_period(v, 0.5, core::f64::consts::TAU)
}
