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

/// Which box's face bounds the overlap, per face: `[u_lo, u_hi, v_lo, v_hi, z_lo, z_hi]`,
/// `true` for `a`.
type Owners = [bool; 6];

fn line_crossing(p: [f64; 2], p2: [f64; 2], q: [f64; 2], q2: [f64; 2]) -> [f64; 2] {
    let (ex, ey) = (p2[0] - p[0], p2[1] - p[1]);
    let (fx, fy) = (q2[0] - q[0], q2[1] - q[1]);
    let t = ((q[0] - p[0]) * fy - (q[1] - p[1]) * fx) / (ex * fy - ey * fx);
    [p[0] + t * ex, p[1] + t * ey]
}

/// An independent evaluation of one smooth piece of the IoU: the BEV overlap is the
/// quadrilateral bounded by the four chosen edge lines (edge 3 / 1 of the owner for
/// `u_lo` / `u_hi`, edge 0 / 2 for `v_lo` / `v_hi`, corners from `Box3d::bev_corners`),
/// the height `top − bottom` of the chosen faces. Valid near configurations where the
/// two boxes have equal headings; smooth in all 14 parameters.
fn piece_iou(x: &[f64; 14], own: &Owners) -> f64 {
    let a = bx(x[..7].try_into().unwrap());
    let b = bx(x[7..].try_into().unwrap());
    let (ca, cb) = (a.bev_corners(), b.bev_corners());
    let edge = |owner_a: bool, k: usize| {
        let c = if owner_a { ca } else { cb };
        (c[k], c[(k + 1) % 4])
    };
    let (ulo, uhi, vlo, vhi) = (
        edge(own[0], 3),
        edge(own[1], 1),
        edge(own[2], 0),
        edge(own[3], 2),
    );
    let pts = [
        line_crossing(ulo.0, ulo.1, vlo.0, vlo.1),
        line_crossing(uhi.0, uhi.1, vlo.0, vlo.1),
        line_crossing(uhi.0, uhi.1, vhi.0, vhi.1),
        line_crossing(ulo.0, ulo.1, vhi.0, vhi.1),
    ];
    let mut twice = 0.0;
    for k in 0..4 {
        let (p, q) = (pts[k], pts[(k + 1) % 4]);
        twice += p[0] * q[1] - q[0] * p[1];
    }
    let bottom = if own[4] { a.z_bottom() } else { b.z_bottom() };
    let top = if own[5] { a.z_top() } else { b.z_top() };
    let inter = twice / 2.0 * (top - bottom);
    inter / (a.dx * a.dy * a.dz + b.dx * b.dy * b.dz - inter)
}

/// Central differences of [`piece_iou`], step 1e-6.
fn piece_gradient(a: &Box3d, b: &Box3d, own: &Owners) -> ([f64; 7], [f64; 7]) {
    let mut x = [0.0; 14];
    x[..7].copy_from_slice(&a.to_array());
    x[7..].copy_from_slice(&b.to_array());
    let h = 1e-6;
    let mut g = [0.0; 14];
    for k in 0..14 {
        let (mut p, mut m) = (x, x);
        p[k] += h;
        m[k] -= h;
        g[k] = (piece_iou(&p, own) - piece_iou(&m, own)) / (2.0 * h);
    }
    (g[..7].try_into().unwrap(), g[7..].try_into().unwrap())
}

fn assert_piece(what: &str, a: &Box3d, b: &Box3d, own: &Owners) {
    let p = paper();
    let d = iou_pair(&p, a, b);
    assert!(
        !d.ill_conditioned,
        "{what}: exact degeneracy reported ill-conditioned"
    );
    let x: [f64; 14] = [a.to_array(), b.to_array()].concat().try_into().unwrap();
    assert!(
        (piece_iou(&x, own) - d.iou).abs() < 1e-12,
        "{what}: piece value {} vs {}",
        piece_iou(&x, own),
        d.iou
    );
    let (ga, gb) = iou_pair_backward(&p, a, b, 1.0);
    // The IoU depends only on the boxes' relative position, so the reference differences
    // are taken with both boxes moved by -(a.x, a.y, a.z): far from the origin, the
    // piece's shoelace terms would otherwise cancel to ~1e-13, i.e. ~1e-7 after the
    // division by 2h (seen at |x|, |y| ~ 27 m).
    let shift = |b: &Box3d| {
        let mut t = *b;
        t.x -= a.x;
        t.y -= a.y;
        t.z -= a.z;
        t
    };
    let (wa, wb) = piece_gradient(&shift(a), &shift(b), own);
    for k in 0..7 {
        for (g, w, which) in [(ga[k], wa[k], "a"), (gb[k], wb[k], "b")] {
            assert!(
                (g - w).abs() <= 2e-7 * (1.0 + w.abs()),
                "{what}: d_boxes_{which}[{k}] = {g}, piece {w}\n a = {a:?}\n b = {b:?}"
            );
        }
    }
}

mod properties {
    use super::*;
    use proptest::prelude::*;

    fn arb_box() -> impl Strategy<Value = Box3d> {
        (
            -30.0..30.0f64,
            -30.0..30.0f64,
            -2.0..1.0f64,
            0.5..4.5f64,
            0.5..2.5f64,
            0.5..2.0f64,
            -PI..PI,
        )
            .prop_map(|(x, y, z, dx, dy, dz, h)| bx([x, y, z, dx, dy, dz, h]))
    }

    /// A dyadic value `k / 16` in `[lo, hi]`: exact sums, for heading-0 ties.
    fn dyadic(lo: f64, hi: f64) -> impl Strategy<Value = f64> {
        ((lo * 16.0) as i64..(hi * 16.0) as i64).prop_map(|k| k as f64 / 16.0)
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

        /// The same box twice: every face ties, a's faces bound (IoU 1, the piece for
        /// shrinking a).
        #[test]
        fn same_box(a in arb_box()) {
            assert_piece("same box", &a, &a, &[true; 6]);
        }

        /// A box extended (or shortened) along its own axes about its centre, at any
        /// heading: the unchanged extents tie exactly, the changed ones are strictly
        /// inside one box.
        #[test]
        fn extended_along_its_own_axes(a in arb_box(), fx in 0.5..1.5f64, which in 0..3usize, fz in 0.5..1.5f64) {
            prop_assume!((fx - 1.0).abs() > 1e-3 && (fz - 1.0).abs() > 1e-3);
            let mut b = a;
            match which {
                0 => b.dx *= fx,
                1 => b.dy *= fx,
                _ => { b.dx *= fx; b.dy *= fx; }
            }
            b.dz *= fz;
            let (ua, va, za) = (a.dx <= b.dx, a.dy <= b.dy, a.dz <= b.dz);
            assert_piece("extended", &a, &b, &[ua, ua, va, va, za, za]);
        }

        /// Heading 0, dyadic parameters: faces placed flush (tied) or apart by at least
        /// 1/16 in x, y and z independently.
        #[test]
        fn axis_aligned_flush_faces(
            x in dyadic(-8.0, 8.0), y in dyadic(-8.0, 8.0), z in dyadic(-1.0, 1.0),
            dxa in dyadic(1.0, 4.0), dya in dyadic(1.0, 3.0), dza in dyadic(1.0, 2.0),
            dxb in dyadic(1.0, 4.0), dyb in dyadic(1.0, 3.0), dzb in dyadic(1.0, 2.0),
            flush in proptest::array::uniform3(0..3usize),
        ) {
            let a = bx([x, y, z, dxa, dya, dza, 0.0]);
            // flush = 0: low faces tie; 1: high faces tie; 2: concentric.
            let place = |c: f64, ea: f64, eb: f64, f: usize| match f {
                0 => c - ea / 2.0 + eb / 2.0,
                1 => c + ea / 2.0 - eb / 2.0,
                _ => c,
            };
            let b = bx([place(x, dxa, dxb, flush[0]), place(y, dya, dyb, flush[1]), place(z, dza, dzb, flush[2]), dxb, dyb, dzb, 0.0]);
            let own = |ca: f64, ea: f64, cb: f64, eb: f64| {
                ((ca - ea / 2.0) >= (cb - eb / 2.0), (ca + ea / 2.0) <= (cb + eb / 2.0))
            };
            let (ul, uh) = own(a.x, a.dx, b.x, b.dx);
            let (vl, vh) = own(a.y, a.dy, b.y, b.dy);
            let (zl, zh) = own(a.z, a.dz, b.z, b.dz);
            let d = iou_pair(&paper(), &a, &b);
            prop_assert!(d.nondifferentiable || (dxa != dxb && dya != dyb && dza != dzb && flush == [2, 2, 2]));
            assert_piece("flush", &a, &b, &[ul, uh, vl, vh, zl, zh]);
        }

        /// A square turned by fl(π/2) about its centre: 6.1e-17 rad (times the rounding
        /// of h + fl(π/2)) away from the quarter turn that would make it the same
        /// rectangle, never exactly on it (π/2 is irrational). The value is 1 to
        /// rounding; the gradient is not promised.
        #[test]
        fn square_turned_by_a_rounded_quarter_turn(a in arb_box()) {
            let mut a = a;
            a.dy = a.dx;
            let mut b = a;
            b.heading += FRAC_PI_2;
            let d = iou_pair(&paper(), &a, &b);
            prop_assert!((d.iou - 1.0).abs() < 1e-14, "{}", d.iou);
            prop_assert!(d.ill_conditioned);
        }
    }
}

/// The exact disjointness tests that run before any clipping (bounding circles, then
/// separating axes) never drop an overlapping pair: on random pairs and on pairs built to
/// touch or nearly touch (corners meeting on the line of centres, edges 1e-15..1e-6 m
/// apart or overlapping), `iou_pair`'s BEV overlap has the same bits as the clipper's
/// (`bev_overlap`, which does not use them), and the pairwise matrix the same bits as
/// `iou_pair`.
#[test]
fn disjointness_tests_never_drop_an_overlapping_pair() {
    use liga_ref::iou3d::{
        bev_overlap, circumradius_bound, disjoint_by_bounding_circles, iou_pairwise,
    };
    let mut rng = SeededRng::new(1414);
    let mut pairs = Vec::new();
    for _ in 0..3000 {
        let a = bx([
            rng.uniform(-5.0, 5.0),
            rng.uniform(-5.0, 5.0),
            0.0,
            rng.uniform(0.5, 4.5),
            rng.uniform(0.5, 2.5),
            1.0,
            rng.uniform(-PI, PI),
        ]);
        let mut b = bx([
            0.0,
            0.0,
            rng.uniform(-0.5, 0.5),
            rng.uniform(0.5, 4.5),
            rng.uniform(0.5, 2.5),
            1.0,
            rng.uniform(-PI, PI),
        ]);
        let gap = [-1e-6, -1e-12, -1e-15, 0.0, 1e-15, 1e-12, 1e-6][rng.below(7) as usize];
        match rng.below(3) {
            // Random placement.
            0 => {
                b.x = a.x + rng.uniform(-6.0, 6.0);
                b.y = a.y + rng.uniform(-6.0, 6.0);
            }
            // Corner to corner along the line of centres: the circumscribed circles are
            // tangent up to `gap` and both rectangles reach their circle there.
            1 => {
                let ra = 0.5 * (a.dx * a.dx + a.dy * a.dy).sqrt();
                let rb = 0.5 * (b.dx * b.dx + b.dy * b.dy).sqrt();
                let phi_a = a.heading + (a.dy).atan2(a.dx);
                b.heading = phi_a + PI - (b.dy).atan2(b.dx);
                let d = ra + rb + gap;
                b.x = a.x + d * phi_a.cos();
                b.y = a.y + d * phi_a.sin();
            }
            // b's edge parallel to a's edge, `gap` beyond it (equal headings).
            _ => {
                b.heading = a.heading;
                let d = a.dx / 2.0 + b.dx / 2.0 + gap;
                let t = rng.uniform(-1.0, 1.0);
                b.x = a.x + d * a.heading.cos() - t * a.heading.sin();
                b.y = a.y + d * a.heading.sin() + t * a.heading.cos();
            }
        }
        pairs.push((a, b));
    }
    let mut rejected_by_circles = 0;
    for (a, b) in &pairs {
        let full = bev_overlap(a, b);
        let d = iou_pair(&paper(), a, b);
        assert_eq!(d.bev_overlap.to_bits(), full.to_bits(), "{a:?} {b:?}");
        if disjoint_by_bounding_circles(a, b, circumradius_bound(a), circumradius_bound(b)) {
            rejected_by_circles += 1;
            assert_eq!(
                full, 0.0,
                "circles rejected an overlapping pair {a:?} {b:?}"
            );
        }
    }
    assert!(rejected_by_circles > 300, "{rejected_by_circles}");
    let (a, b): (Vec<Box3d>, Vec<Box3d>) = pairs.iter().take(300).copied().unzip();
    let m = iou_pairwise(&paper(), &a, &b).unwrap();
    for i in 0..a.len() {
        for j in 0..b.len() {
            assert_eq!(
                m[[i, j]].to_bits(),
                iou_pair(&paper(), &a[i], &b[j]).iou.to_bits()
            );
        }
    }
}
