//! Issue 14: the rotated IoU's gradient at exact degeneracies is the promised one-sided
//! piece, decided on the box parameters (not on rounded corners); `nondifferentiable` is
//! set only at kinks; pairs f64 cannot pin are forward-only fixture cases. Spec:
//! `spec/iou3d.md`, "Decisions" and "Kinks".
//!
//! The expected gradients here are derived by hand from the piece (formulas in each
//! test), not taken from the implementation.

use std::path::Path;

use liga_ref::box_coder::{decode_one, encode_one};
use liga_ref::boxes::Box3d;
use liga_ref::fixtures::{tensors_from_json, FixtureFile};
use liga_ref::iou3d::{iou_pair, iou_pair_backward, Iou3dParams};
use liga_ref::iou_loss::IouLossParams;
use liga_ref::profile::Profile;
use liga_ref::rng::SeededRng;
use liga_ref::verify::read_suite;

use core::f64::consts::{FRAC_PI_2, PI};

fn paper() -> Iou3dParams {
    Iou3dParams::for_profile(Profile::Paper)
}

fn bx(a: [f64; 7]) -> Box3d {
    Box3d::from_array(a)
}

fn close(got: f64, want: f64) -> bool {
    (got - want).abs() <= 1e-13 + 1e-12 * want.abs()
}

fn assert_grad(what: &str, got: [f64; 7], want: [f64; 7]) {
    for k in 0..7 {
        assert!(
            close(got[k], want[k]),
            "{what}: component {k}: got {} want {} (all: {got:?} vs {want:?})",
            got[k],
            want[k]
        );
    }
}

/// The piece "every tied face of `a` bounds the overlap" for concentric boxes with equal
/// headings whose extents are compared per axis: on each axis the overlap length is the
/// smaller extent, `a`'s at a tie. With `len = (l_x, l_y, l_z)`, `I = l_x l_y l_z`,
/// `U = V_a + V_b − I`, `IoU = I / U`, `∂IoU/∂I = 1/U + I/U²`, `∂IoU/∂V = −I/U²`, and
/// `∂I/∂(extent)` is `I / l` for the box that owns that axis. Centre and heading
/// derivatives are 0 (the overlap is symmetric about the common centre).
fn concentric_piece(a: &Box3d, b: &Box3d) -> ([f64; 7], [f64; 7]) {
    let ea = [a.dx, a.dy, a.dz];
    let eb = [b.dx, b.dy, b.dz];
    let owner_a = [ea[0] <= eb[0], ea[1] <= eb[1], ea[2] <= eb[2]];
    let len: Vec<f64> = (0..3)
        .map(|k| if owner_a[k] { ea[k] } else { eb[k] })
        .collect();
    let inter = len[0] * len[1] * len[2];
    let (va, vb) = (ea[0] * ea[1] * ea[2], eb[0] * eb[1] * eb[2]);
    let u = va + vb - inter;
    let d_inter = 1.0 / u + inter / (u * u);
    let d_vol = -inter / (u * u);
    let mut ga = [0.0; 7];
    let mut gb = [0.0; 7];
    for k in 0..3 {
        ga[3 + k] += d_vol * va / ea[k];
        gb[3 + k] += d_vol * vb / eb[k];
        let g = if owner_a[k] { &mut ga } else { &mut gb };
        g[3 + k] += d_inter * inter / len[k];
    }
    (ga, gb)
}

/// Fixture case 12, pair 2: the same box lengthened by 1e-9 at heading 0.2. The long
/// edges are exactly collinear; the promised piece (a's tied faces bound) has a zero
/// heading derivative. The old code read the tie off rounded corners and returned −1.139.
#[test]
fn lengthened_box_at_heading_0_2_gets_the_promised_piece() {
    let a = bx([10.0, 2.0, -1.0, 3.9, 1.6, 1.56, 0.2]);
    let mut b = a;
    b.dx += 1e-9;
    let (ga, gb) = iou_pair_backward(&paper(), &a, &b, 1.0);
    let (wa, wb) = concentric_piece(&a, &b);
    assert_grad("d_boxes_a", ga, wa);
    assert_grad("d_boxes_b", gb, wb);
    assert!(iou_pair(&paper(), &a, &b).nondifferentiable);
}

/// `iou_loss` case 3, row 0: the prediction decode(encode(g)) equals g up to rounding
/// (concentric, equal headings): the exact gradient of the IoU with respect to the
/// prediction has no heading term (old code: −0.92).
#[test]
fn perfect_prediction_has_no_heading_gradient() {
    let p = IouLossParams::for_profile(Profile::Upstream);
    let anchor = bx([20.0, -3.0, -1.0, 3.9, 1.6, 1.56, 0.0]);
    let g = bx([20.3, -2.8, -1.0, 4.0, 1.7, 1.5, 0.2]);
    let pred = decode_one(&p.coder, &encode_one(&p.coder, &g, &anchor), &anchor);
    assert_eq!(
        (pred.x, pred.y, pred.z, pred.heading),
        (g.x, g.y, g.z, g.heading),
        "precondition: the round trip keeps centre and heading"
    );
    let (ga, gb) = iou_pair_backward(&p.iou, &pred, &g, 1.0);
    let (wa, wb) = concentric_piece(&pred, &g);
    assert_grad("d_pred", ga, wa);
    assert_grad("d_gt", gb, wb);
}

/// The IoU is 0 in a whole neighbourhood of these pairs (far apart in BEV, or apart in
/// height), so it is differentiable although some z faces tie.
#[test]
fn zero_iou_in_a_neighbourhood_is_differentiable() {
    let car = bx([10.0, 2.0, -1.0, 3.9, 1.6, 1.56, 0.0]);
    let far = bx([40.0, -10.0, -1.0, 3.9, 1.6, 1.56, 1.0]);
    let near = bx([10.0 + 3.9 + 1e-3, 2.0, -1.0, 3.9, 1.6, 1.56, 0.0]);
    let mm = bx([0.0, 0.0, 0.0, 1e-3, 1e-3, 1e-3, 0.0]);
    let mm_far = bx([5e-3, 0.0, 0.0, 1e-3, 1e-3, 1e-3, 0.0]);
    let up3 = bx([10.0, 2.0, 2.0, 3.9, 1.6, 1.56, 0.0]);
    for profile in Profile::ALL {
        let p = Iou3dParams::for_profile(profile);
        for (what, a, b) in [
            ("30 m apart", car, far),
            ("1 mm apart", car, near),
            ("sub-mm, 5 mm apart", mm, mm_far),
            ("same footprint, 3 m apart in height", car, up3),
        ] {
            let d = iou_pair(&p, &a, &b);
            assert_eq!(d.iou, 0.0, "{what}");
            assert!(!d.nondifferentiable, "{what} ({profile}) is flagged");
        }
    }
}

fn committed(op: &str) -> FixtureFile {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures");
    read_suite(&dir)
        .unwrap()
        .into_iter()
        .find(|f| f.op == op)
        .unwrap()
}

/// Every pair of boxes in a fixture's cases, with whether the case has gradients.
fn fixture_pairs(file: &FixtureFile) -> Vec<(u32, Box3d, Box3d, bool)> {
    let mut out = Vec::new();
    for (_, case) in file.cases() {
        let t = tensors_from_json(&case.inputs, "inputs").unwrap();
        let (a, b) = (&t["boxes_a"], &t["boxes_b"]);
        let row = |m: &ndarray::ArrayD<f64>, i: usize| {
            let mut r = [0.0; 7];
            for (k, v) in r.iter_mut().enumerate() {
                *v = m[[i, k]];
            }
            bx(r)
        };
        for i in 0..a.shape()[0] {
            out.push((case.id, row(a, i), row(b, i), !case.gradients.is_empty()));
        }
    }
    out
}

/// Fixture case 6, pair 1 (a 2 m square against itself turned by fl(π/2), 6.1e-17 rad
/// short of a quarter turn) and case 12, pair 1 (boxes turned 1e-9 rad apart): f64 cannot
/// pin their gradients (an exact implementation disagrees with any f64 one beyond the
/// tolerance), so they must sit in forward-only cases (no gradients).
#[test]
fn ill_conditioned_fixture_pairs_are_forward_only() {
    let file = committed("iou3d_elementwise");
    let sq = bx([0.0, 0.0, 0.0, 2.0, 2.0, 1.0, 0.0]);
    let sq90 = bx([0.0, 0.0, 0.0, 2.0, 2.0, 1.0, FRAC_PI_2]);
    let a = bx([10.0, 2.0, -1.0, 3.9, 1.6, 1.56, 0.2]);
    let mut turned = a;
    turned.heading += 1e-9;
    for (what, x, y) in [("90 deg square", sq, sq90), ("turned by 1e-9", a, turned)] {
        let hits: Vec<_> = fixture_pairs(&file)
            .into_iter()
            .filter(|(_, p, q, _)| *p == x && *q == y)
            .collect();
        assert!(
            !hits.is_empty(),
            "{what}: the pair is no longer a fixture pair"
        );
        for (id, _, _, has_gradients) in hits {
            assert!(!has_gradients, "{what}: case {id} has gradients");
        }
    }
}

/// A heading near ±π against its neighbour across the cut, and headings π vs −π: the
/// relative rotation is 2e-9 and 2.4e-16 rad, so the polygon has crossings of nearly
/// parallel edges; forward-only as well.
#[test]
fn yaw_across_the_cut_is_forward_only() {
    let file = committed("iou3d_elementwise");
    let mut d = [10.0, 2.0, -1.0, 3.9, 1.6, 1.56, PI];
    let dd = bx(d);
    d[1] += 0.2;
    d[6] = -PI;
    let e = bx(d);
    for (id, p, q, has_gradients) in fixture_pairs(&file) {
        if p == dd && q == e {
            assert!(!has_gradients, "case {id} has gradients");
        }
    }
}

/// Random boxes 1e-12..1e-2 rad apart in heading: the oracle must not promise a gradient
/// it cannot pin. Two f64 evaluations that differ only by the order of the pair (IoU is
/// symmetric, so away from kinks the exact gradients swap) must agree to the gradient
/// tolerance whenever the gradient is promised.
#[test]
fn promised_gradients_survive_swapping_the_pair() {
    let mut rng = SeededRng::new(14);
    let tol = |g: f64| 1e-11 + 1e-9 * g.abs();
    let mut promised = 0;
    for _ in 0..400 {
        let a = bx([
            rng.uniform(-20.0, 20.0),
            rng.uniform(-20.0, 20.0),
            rng.uniform(-1.0, 1.0),
            rng.uniform(1.0, 4.5),
            rng.uniform(1.0, 2.5),
            rng.uniform(0.5, 2.0),
            rng.uniform(-PI, PI),
        ]);
        let mut b = a;
        b.x += rng.uniform(-1.0, 1.0);
        b.y += rng.uniform(-1.0, 1.0);
        b.z += rng.uniform(-0.3, 0.3);
        b.dx *= rng.uniform(0.8, 1.2);
        b.dy *= rng.uniform(0.8, 1.2);
        b.dz *= rng.uniform(0.8, 1.2);
        b.heading +=
            10f64.powf(rng.uniform(-12.0, -2.0)) * if rng.uniform01() < 0.5 { 1.0 } else { -1.0 };
        let (ga, gb) = iou_pair_backward(&paper(), &a, &b, 1.0);
        let (gb2, ga2) = iou_pair_backward(&paper(), &b, &a, 1.0);
        let agree = (0..7)
            .all(|k| (ga[k] - ga2[k]).abs() <= tol(ga[k]) && (gb[k] - gb2[k]).abs() <= tol(gb[k]));
        let d = iou_pair(&paper(), &a, &b);
        // At a kink the tie rule favours `a`, so swapping the pair picks the other piece.
        if !ill_conditioned(&d) && !d.nondifferentiable {
            promised += 1;
            assert!(
                agree,
                "promised gradient differs between orders: {a:?} {b:?}\n{ga:?}\n{ga2:?}"
            );
        }
    }
    assert!(promised > 100, "only {promised} promised");
}

fn ill_conditioned(d: &liga_ref::iou3d::IouDetail) -> bool {
    d.ill_conditioned
}
