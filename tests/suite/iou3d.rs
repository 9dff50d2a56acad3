//! Rotated 3D IoU (supplementary Eq. S2's IoU_3d): cross-check against parry, gradient
//! and adjoint checks, and the properties of issue 6. Spec: `spec/iou3d.md`.

use liga_ref::boxes::Box3d;
use liga_ref::gradcheck::{
    check_adjoint, check_gradient, jvp_by_central_difference, Blocks, FiniteDifference, Tolerance,
};
use liga_ref::iou3d::{
    bev_overlap, clip_bev, iou_elementwise, iou_elementwise_backward, iou_pair, iou_pair_backward,
    iou_pairwise, iou_pairwise_backward, Iou3dParams,
};
use liga_ref::profile::Profile;
use liga_ref::rng::SeededRng;
use proptest::prelude::*;

use core::f64::consts::PI;

/// A random box near the origin and a second one overlapping it in general.
fn random_pair(rng: &mut SeededRng) -> (Box3d, Box3d) {
    let a = Box3d::from_array([
        rng.uniform(-5.0, 5.0),
        rng.uniform(-5.0, 5.0),
        rng.uniform(-1.0, 1.0),
        rng.uniform(0.3, 4.5),
        rng.uniform(0.3, 2.5),
        rng.uniform(0.5, 2.0),
        rng.uniform(-PI, PI),
    ]);
    let b = Box3d::from_array([
        a.x + rng.uniform(-2.0, 2.0),
        a.y + rng.uniform(-2.0, 2.0),
        a.z + rng.uniform(-0.8, 0.8),
        rng.uniform(0.3, 4.5),
        rng.uniform(0.3, 2.5),
        rng.uniform(0.5, 2.0),
        rng.uniform(-PI, PI),
    ]);
    (a, b)
}

fn shoelace(points: &[[f64; 2]]) -> f64 {
    let n = points.len();
    let mut s = 0.0;
    for k in 0..n {
        let (p, q) = (points[k], points[(k + 1) % n]);
        s += p[0] * q[1] - q[0] * p[1];
    }
    s / 2.0
}

/// parry2d-f64's convex polygon intersection of the two BEV rectangles, area by shoelace.
fn parry_overlap(a: &Box3d, b: &Box3d) -> f64 {
    use parry2d_f64::math::Vector2;
    let poly = |bx: &Box3d| -> Vec<Vector2> {
        bx.bev_corners()
            .iter()
            .map(|p| Vector2::new(p[0], p[1]))
            .collect()
    };
    let mut out = Vec::new();
    parry2d_f64::transformation::convex_polygons_intersection_points(&poly(a), &poly(b), &mut out);
    let pts: Vec<[f64; 2]> = out.iter().map(|v| [v.x, v.y]).collect();
    shoelace(&pts).abs()
}

#[test]
fn bev_overlap_matches_parry_on_random_boxes() {
    let mut rng = SeededRng::new(20261213);
    let mut overlapping = 0;
    for case in 0..3000 {
        // Box a centred at the origin, so that both shoelace sums (ours works relative to
        // a's centre; parry's takes the absolute corners) see the same well-conditioned
        // coordinates; translation invariance is its own property test below.
        let (mut a, mut b) = random_pair(&mut rng);
        b.x -= a.x;
        b.y -= a.y;
        a.x = 0.0;
        a.y = 0.0;
        let ours = bev_overlap(&a, &b);
        let theirs = parry_overlap(&a, &b);
        // Relative to the overlap; for slivers (overlap below 1e-3 of the smaller
        // rectangle) relative to the smaller rectangle's area, since both shoelace sums
        // then cancel.
        let small = (a.dx * a.dy).min(b.dx * b.dy);
        let scale = ours.max(1e-3 * small);
        assert!(
            (ours - theirs).abs() <= 1e-12 * scale,
            "case {case}: ours {ours:e}, parry {theirs:e}, a {a:?}, b {b:?}"
        );
        if ours > 0.0 {
            overlapping += 1;
        }
    }
    assert!(overlapping > 1500, "only {overlapping} overlapping pairs");
}

/// True if the clipped polygon's topology and the height pieces are the same at every
/// ±`delta` perturbation of each of the 14 parameters: the IoU is smooth there.
fn smooth_at(a: &Box3d, b: &Box3d, delta: f64) -> bool {
    let base = clip_bev(a, b);
    if base.vertices.is_empty() || base.degenerate {
        return false;
    }
    let faces = |a: &Box3d, b: &Box3d| {
        let (ta, ba, tb, bb) = (a.z_top(), a.z_bottom(), b.z_top(), b.z_bottom());
        [ta < tb, ba < bb, ta < bb, tb < ba]
    };
    let base_faces = faces(a, b);
    if (a.z_top() - b.z_top()).abs() < 10.0 * delta
        || (a.z_bottom() - b.z_bottom()).abs() < 10.0 * delta
    {
        return false;
    }
    let (xa, xb) = (a.to_array(), b.to_array());
    for k in 0..14 {
        for sgn in [-1.0, 1.0] {
            let (mut pa, mut pb) = (xa, xb);
            if k < 7 {
                pa[k] += sgn * delta;
            } else {
                pb[k - 7] += sgn * delta;
            }
            let (ba2, bb2) = (Box3d::from_array(pa), Box3d::from_array(pb));
            let c = clip_bev(&ba2, &bb2);
            if c.vertices != base.vertices || faces(&ba2, &bb2) != base_faces {
                return false;
            }
        }
    }
    true
}

fn split(x: &[f64]) -> (Box3d, Box3d) {
    let mut a = [0.0; 7];
    let mut b = [0.0; 7];
    a.copy_from_slice(&x[..7]);
    b.copy_from_slice(&x[7..]);
    (Box3d::from_array(a), Box3d::from_array(b))
}

#[test]
fn gradient_matches_central_differences() {
    let mut rng = SeededRng::new(7);
    let mut checked = 0;
    for profile in Profile::ALL {
        let params = Iou3dParams::for_profile(profile);
        while checked < 150 {
            let (a, b) = random_pair(&mut rng);
            if !smooth_at(&a, &b, 1e-4) {
                continue;
            }
            let g = rng.uniform(0.5, 2.0);
            let (ga, gb) = iou_pair_backward(&params, &a, &b, g);
            let x: Vec<f64> = a.to_array().into_iter().chain(b.to_array()).collect();
            let analytic: Vec<f64> = ga.into_iter().chain(gb).collect();
            let blocks = Blocks::new(&[("box_a", &[7]), ("box_b", &[7])]);
            check_gradient(
                &format!("iou3d {profile} case {checked}"),
                |x| {
                    let (a, b) = split(x);
                    g * iou_pair(&params, &a, &b).iou
                },
                &x,
                &analytic,
                &blocks,
                &FiniteDifference::default(),
            )
            .unwrap();
            checked += 1;
        }
        checked = 0;
    }
}

#[test]
fn pairwise_and_elementwise_adjoint() {
    let mut rng = SeededRng::new(99);
    let params = Iou3dParams::for_profile(Profile::Upstream);
    // N = 3 boxes a, M = 4 boxes b, all pairs smooth.
    let (a, b) = loop {
        let base: Vec<(Box3d, Box3d)> = (0..4).map(|_| random_pair(&mut rng)).collect();
        let a: Vec<Box3d> = base.iter().take(3).map(|p| p.0).collect();
        let b: Vec<Box3d> = base
            .iter()
            .map(|p| {
                let mut q = p.1;
                q.x = base[0].0.x + (q.x - p.0.x) * 0.5;
                q.y = base[0].0.y + (q.y - p.0.y) * 0.5;
                q
            })
            .collect();
        let mut a = a;
        for ai in a.iter_mut() {
            ai.x = base[0].0.x + (ai.x - base[0].0.x) * 0.1;
            ai.y = base[0].0.y + (ai.y - base[0].0.y) * 0.1;
        }
        if a.iter()
            .all(|ai| b.iter().all(|bj| smooth_at(ai, bj, 1e-4)))
        {
            break (a, b);
        }
    };
    let x: Vec<f64> = a.iter().chain(&b).flat_map(|bx| bx.to_array()).collect();
    let unpack = |x: &[f64]| -> (Vec<Box3d>, Vec<Box3d>) {
        let boxes: Vec<Box3d> = x
            .chunks(7)
            .map(|c| Box3d::from_array([c[0], c[1], c[2], c[3], c[4], c[5], c[6]]))
            .collect();
        (boxes[..3].to_vec(), boxes[3..].to_vec())
    };
    let u = rng.uniform_vec(x.len(), -1.0, 1.0);
    let v = rng.uniform_vec(12, -1.0, 1.0);
    let j_u = jvp_by_central_difference(
        |x| {
            let (a, b) = unpack(x);
            iou_pairwise(&params, &a, &b)
                .unwrap()
                .into_raw_vec_and_offset()
                .0
        },
        &x,
        &u,
        1e-6,
    );
    let v_mat = ndarray::Array2::from_shape_vec((3, 4), v.clone()).unwrap();
    let (da, db) = iou_pairwise_backward(&params, &a, &b, v_mat.view()).unwrap();
    let jt_v: Vec<f64> = da.iter().chain(db.iter()).copied().collect();
    check_adjoint(
        "iou_pairwise",
        &j_u,
        &v,
        &u,
        &jt_v,
        Tolerance::new(1e-9, 1e-7),
    )
    .unwrap();

    // Elementwise on the first three pairs (a[i], b[i]).
    let b3 = b[..3].to_vec();
    let x3: Vec<f64> = a.iter().chain(&b3).flat_map(|bx| bx.to_array()).collect();
    let u3 = rng.uniform_vec(x3.len(), -1.0, 1.0);
    let v3 = rng.uniform_vec(3, -1.0, 1.0);
    let j_u3 = jvp_by_central_difference(
        |x| {
            let boxes: Vec<Box3d> = x
                .chunks(7)
                .map(|c| Box3d::from_array([c[0], c[1], c[2], c[3], c[4], c[5], c[6]]))
                .collect();
            iou_elementwise(&params, &boxes[..3], &boxes[3..]).unwrap()
        },
        &x3,
        &u3,
        1e-6,
    );
    let (da, db) = iou_elementwise_backward(&params, &a, &b3, &v3).unwrap();
    let jt_v3: Vec<f64> = da.iter().chain(db.iter()).copied().collect();
    check_adjoint(
        "iou_elementwise",
        &j_u3,
        &v3,
        &u3,
        &jt_v3,
        Tolerance::new(1e-9, 1e-7),
    )
    .unwrap();
}

fn arb_box() -> impl Strategy<Value = Box3d> {
    (
        -20.0..20.0f64,
        -20.0..20.0f64,
        -2.0..2.0f64,
        0.2..5.0f64,
        0.2..5.0f64,
        0.2..3.0f64,
        -4.0..4.0f64,
    )
        .prop_map(|(x, y, z, dx, dy, dz, h)| Box3d::from_array([x, y, z, dx, dy, dz, h]))
}

/// A pair that overlaps in general: b's centre within 2.5 m of a's.
fn arb_pair() -> impl Strategy<Value = (Box3d, Box3d)> {
    (
        arb_box(),
        arb_box(),
        -2.5..2.5f64,
        -2.5..2.5f64,
        -1.0..1.0f64,
    )
        .prop_map(|(a, mut b, ox, oy, oz)| {
            b.x = a.x + ox;
            b.y = a.y + oy;
            b.z = a.z + oz;
            (a, b)
        })
}

fn iou(p: Profile, a: &Box3d, b: &Box3d) -> f64 {
    iou_pair(&Iou3dParams::for_profile(p), a, b).iou
}

/// Agreement up to rounding of quantities of size ~1 (IoU) — 1e-12 absolute.
const IOU_ROUNDING: f64 = 1e-12;

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn iou_in_unit_interval_and_symmetric((a, b) in arb_pair()) {
        for p in Profile::ALL {
            let ab = iou(p, &a, &b);
            let ba = iou(p, &b, &a);
            prop_assert!((0.0..=1.0).contains(&ab), "{ab}");
            prop_assert!((ab - ba).abs() <= IOU_ROUNDING, "{ab} vs {ba}");
        }
    }

    #[test]
    fn iou_with_itself_is_one(a in arb_box()) {
        for p in Profile::ALL {
            prop_assert_eq!(iou(p, &a, &a), 1.0);
        }
    }

    #[test]
    fn invariant_under_common_rigid_motion((a, b) in arb_pair(), phi in -PI..PI, tx in -50.0..50.0f64, ty in -50.0..50.0f64, tz in -5.0..5.0f64) {
        let (s, c) = (libm::sin(phi), libm::cos(phi));
        let mv = |bx: &Box3d| Box3d::from_array([
            c * bx.x - s * bx.y + tx,
            s * bx.x + c * bx.y + ty,
            bx.z + tz, bx.dx, bx.dy, bx.dz, bx.heading + phi,
        ]);
        let before = iou(Profile::Paper, &a, &b);
        let after = iou(Profile::Paper, &mv(&a), &mv(&b));
        // Moving the centres by up to ~80 m costs ~1e-14 m of absolute position each.
        prop_assert!((before - after).abs() <= 1e-10, "{before} vs {after}");
    }

    #[test]
    fn yaw_is_2pi_periodic_and_bev_overlap_pi_periodic((a, b) in arb_pair(), k in -3i32..4) {
        let mut b2 = b;
        b2.heading += 2.0 * PI * f64::from(k);
        let (v, w) = (iou(Profile::Paper, &a, &b), iou(Profile::Paper, &a, &b2));
        prop_assert!((v - w).abs() <= 1e-11, "{v} vs {w}");
        let mut b3 = b;
        b3.heading += PI * f64::from(k);
        let (o, o3) = (bev_overlap(&a, &b), bev_overlap(&a, &b3));
        prop_assert!((o - o3).abs() <= 1e-11 * (a.dx * a.dy).max(1.0), "{o} vs {o3}");
    }

    #[test]
    fn decreases_as_one_box_slides_away((a, b) in arb_pair(), along_y in any::<bool>()) {
        // Common centre, then slide b along a LiDAR axis: the overlap of two centrally
        // symmetric convex sets is even and log-concave in the shift, so non-increasing.
        let mut b = b;
        b.x = a.x;
        b.y = a.y;
        b.z = a.z;
        let mut prev = iou(Profile::Paper, &a, &b);
        for step in 1..=40 {
            let mut m = b;
            let t = 0.2 * f64::from(step);
            if along_y { m.y += t } else { m.x += t }
            let cur = iou(Profile::Paper, &a, &m);
            prop_assert!(cur <= prev + IOU_ROUNDING, "step {step}: {cur} > {prev}");
            prev = cur;
        }
        prop_assert_eq!(prev, 0.0);
    }
}

/// The convention of spec/iou3d.md at non-differentiable configurations: the returned
/// derivative is the one-sided derivative for moving box a's boundary inward. Checked
/// against one-sided differences `(f(x) − f(x − h e_k)) / h` for the sizes of a (which
/// shrink a) at identical boxes, at coincident long edges, and at tied top faces.
#[test]
fn kink_gradient_is_the_one_sided_derivative_for_shrinking_a() {
    let params = Iou3dParams::for_profile(Profile::Paper);
    let cases = [
        // identical boxes
        (
            Box3d::from_array([1.0, 2.0, 0.0, 3.9, 1.6, 1.56, 0.4]),
            Box3d::from_array([1.0, 2.0, 0.0, 3.9, 1.6, 1.56, 0.4]),
        ),
        // 2 m cubes shifted by 5 mm: the y-edges coincide
        (
            Box3d::from_array([0.005, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0]),
            Box3d::from_array([0.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0]),
        ),
        // tied top faces (z + dz/2 = 1 for both), partial BEV overlap
        (
            Box3d::from_array([0.0, 0.0, 0.0, 2.0, 1.0, 2.0, 0.4]),
            Box3d::from_array([0.3, 0.1, 0.5, 2.0, 1.0, 1.0, 0.5]),
        ),
    ];
    let h = 1e-7;
    for (n, (a, b)) in cases.iter().enumerate() {
        assert!(iou_pair(&params, a, b).nondifferentiable, "case {n}");
        let (ga, _) = iou_pair_backward(&params, a, b, 1.0);
        let f0 = iou_pair(&params, a, b).iou;
        for k in 3..6 {
            let mut x = a.to_array();
            x[k] -= h;
            let left = (f0 - iou_pair(&params, &Box3d::from_array(x), b).iou) / h;
            assert!(
                (ga[k] - left).abs() <= 1e-5 * left.abs().max(1.0),
                "case {n} field {k}: returned {} vs one-sided {}",
                ga[k],
                left
            );
        }
    }
}
