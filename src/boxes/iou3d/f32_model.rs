//! The float32 error model of the rotated 3D IoU (`spec/iou3d.md`, "Float32 error
//! model"): first-order bounds for an implementation that rounds the boxes to float32
//! and evaluates the IoU of the spec (corners relative to `a`'s centre, a clipped
//! polygon, the shoelace sum, the height overlap, `I / max(U, floor)`) in float32, and
//! the pairs whose gradient piece float32 can flip.
//!
//! Per pair, with `u = 2⁻²⁴`, `e_k` the error of box parameter `k` as the candidate sees
//! it (`u |p_k|` for a rounded input; the decoder's error in the IoU loss),
//! `Δ = (x_b − x_a, y_b − y_a)`, `r = dx/2 + dy/2` and `L = |Δx| + |Δy| + max(dx + dy)`:
//!
//! ```text
//! corner  δ     = e_xa + e_xb + e_ya + e_yb + 2u (|Δx| + |Δy|)
//!                 + Σ_boxes [ r (e_h + 8u) + (e_dx + e_dy)/2 ] + 4u L
//! area    err(A) = δ · (perimeter(a ∩ b) + [near contact] · min(perimeter a, perimeter b))
//!                 + (n + 2) u Σ_k (|x_k y_k+1| + |y_k x_k+1|) / 2 + u A
//! height  err(t) = e_z + e_dz/2 + 2u (|z| + dz/2)   (a top or bottom face)
//!         err(h) = max(err(t_a), err(t_b)) + max(err(b_a), err(b_b)) + u h
//! volume  err(V) = V (e_dx/dx + e_dy/dy + e_dz/dz + 2u)
//!         err(I) = err(A) h + A err(h) + u I
//!         err(U) = err(V_a) + err(V_b) + err(I) + 2u (V_a + V_b + I)
//! IoU     err    = err(I)/D + IoU · err(D)/D + u IoU,  D = max(U, floor)
//! ```
//!
//! The overlap is Lipschitz in the corners (moving every corner by at most `δ` moves
//! each edge by at most `δ`, which changes the overlap by at most `δ` times the length
//! of the boundary of `a ∩ b`, to first order); near contact a parallel sliver of
//! width `2δ` may appear or vanish along a shared edge, hence the extra perimeter. The
//! value is continuous across every decision (which faces bound the overlap, which
//! vertices the polygon has, the union floor), so no value is unstable.
//!
//! **Gradients.** First order, the gradient moves by `Σ_k |∂g/∂p_k| e_k` under the
//! parameter errors; the model evaluates that sensitivity by central secants of the
//! oracle's own f64 gradient with steps of the corner error expressed per parameter
//! (`δ` for `x, y`, `2δ` for `dx, dy`, `δ / ρ` for the heading, `ρ` the circumradius,
//! `err(t)` for `z`, `2 err(t)` for `dz`, on both boxes):
//! `err(g) = Σ_k |g(p + s_k) − g(p − s_k)| / 2 + (n + 16) u (1 + κ) G + u |g|`, with `κ`
//! the largest crossing condition of the polygon and `G` the largest gradient
//! magnitude of the same unit (per metre for positions and sizes; per radian, plus
//! `ρ` times the per-metre one, for headings).
//!
//! **Decisions.** The gradient piece depends on which faces bound the overlap; it
//! changes (a kink, `nondifferentiable`) only where a corner of one rectangle meets the
//! boundary of the other, where two z faces meet, or at the union floor. A pair is
//! unstable, with its `nondifferentiable` flag and every gradient element it feeds,
//! when a margin is within `SAFETY` times its float32 error: the smallest distance of a
//! corner to the other rectangle's boundary against `2δ`, the smallest distance between
//! a z face of one box and one of the other against the two faces' errors, `|U − floor|`
//! against `err(U)`. Pairs separated (in BEV or in height) by more than that are stable
//! with a zero gradient.

use ndarray::{ArrayD, IxDyn};

use super::{iou_pair, iou_pair_backward, Frame, Iou3dParams, Prepared};
use crate::boxes::Box3d;
use crate::float32::{sum_error, Arithmetic, F32Judgement, SAFETY, UNIT_ROUNDOFF};

/// The first-order float32 errors of one pair (before [`SAFETY`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PairF32 {
    /// The corner error `δ` (m).
    pub corner: f64,
    /// Of the BEV overlap (m²).
    pub area: f64,
    /// Of the height overlap (m).
    pub height: f64,
    /// Of the IoU.
    pub iou: f64,
    /// Some decision of the gradient piece is within `SAFETY` times its error.
    pub unstable: bool,
    /// Separated (in BEV or height) by more than `SAFETY` times the error: IoU 0 and a
    /// zero gradient in float32 too.
    pub separated: bool,
}

/// Errors of a box's parameters from rounding them to float32: `u |p_k|`.
pub fn rounding_errors(b: &Box3d) -> [f64; 7] {
    rounding_errors_in(Arithmetic::F32, b)
}

/// Errors of a box's parameters as inputs of the arithmetic `arith`: `u |p_k|` where it
/// rounds its inputs (float32), 0 where they are exact (f64).
pub fn rounding_errors_in(arith: Arithmetic, b: &Box3d) -> [f64; 7] {
    b.to_array().map(|v| arith.input(v))
}

fn local(bx: &Box3d, s: f64, c: f64, origin: [f64; 2]) -> [[f64; 2]; 4] {
    let (hx, hy) = (bx.dx / 2.0, bx.dy / 2.0);
    let (cx, cy) = (bx.x - origin[0], bx.y - origin[1]);
    [[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]]
        .map(|[u, v]| [cx + (u * c - v * s), cy + (u * s + v * c)])
}

/// Distance of point `p` (relative to `origin`) to the boundary of `bx`'s rectangle.
fn boundary_distance(bx: &Box3d, s: f64, c: f64, origin: [f64; 2], p: [f64; 2]) -> f64 {
    let (dx, dy) = (p[0] - (bx.x - origin[0]), p[1] - (bx.y - origin[1]));
    let u = (dx * c + dy * s).abs() - bx.dx / 2.0;
    let v = (-dx * s + dy * c).abs() - bx.dy / 2.0;
    if u <= 0.0 && v <= 0.0 {
        (-u).min(-v)
    } else {
        libm::hypot(u.max(0.0), v.max(0.0))
    }
}

/// The float32 errors of `IoU(a, b)` given the parameter errors `ea`, `eb`.
pub fn pair_errors(
    params: &Iou3dParams,
    a: &Box3d,
    b: &Box3d,
    ea: &[f64; 7],
    eb: &[f64; 7],
) -> PairF32 {
    pair_errors_in(Arithmetic::F32, params, a, b, ea, eb)
}

/// [`pair_errors`] in the arithmetic `arith`: every operation rounds by `arith.u`
/// (`2⁻²⁴` in float32, `2⁻⁵³` in f64), the parameter errors `ea`, `eb` as given, the
/// union floor rounded only where `arith` rounds its inputs.
pub fn pair_errors_in(
    arith: Arithmetic,
    params: &Iou3dParams,
    a: &Box3d,
    b: &Box3d,
    ea: &[f64; 7],
    eb: &[f64; 7],
) -> PairF32 {
    let u = arith.u;
    let (ddx, ddy) = (b.x - a.x, b.y - a.y);
    let big_l = ddx.abs() + ddy.abs() + (a.dx + a.dy).max(b.dx + b.dy);
    let rot = |bx: &Box3d, e: &[f64; 7]| {
        (bx.dx / 2.0 + bx.dy / 2.0) * (e[6] + 8.0 * u) + (e[3] + e[4]) / 2.0
    };
    let delta = ea[0]
        + eb[0]
        + ea[1]
        + eb[1]
        + 2.0 * u * (ddx.abs() + ddy.abs())
        + rot(a, ea)
        + rot(b, eb)
        + 4.0 * u * big_l;
    let d = iou_pair(params, a, b);
    // Contact margin: the smallest distance of a corner to the other's boundary.
    let origin = [a.x, a.y];
    let (sa, ca) = (libm::sin(a.heading), libm::cos(a.heading));
    let (sb, cb) = (libm::sin(b.heading), libm::cos(b.heading));
    let corners_a = local(a, sa, ca, origin);
    let corners_b = local(b, sb, cb, origin);
    let margin_bev = corners_a
        .iter()
        .map(|&p| boundary_distance(b, sb, cb, origin, p))
        .chain(
            corners_b
                .iter()
                .map(|&p| boundary_distance(a, sa, ca, origin, p)),
        )
        .fold(f64::INFINITY, f64::min);
    let near_bev = margin_bev <= SAFETY * 2.0 * delta;
    // The overlap polygon (relative to a's centre).
    let clipped = super::clip_bev(a, b);
    let pts = &clipped.points;
    let n = pts.len();
    let mut perimeter = 0.0;
    let mut terms = 0.0;
    for k in 0..n {
        let (p, q) = (pts[k], pts[(k + 1) % n]);
        perimeter += libm::hypot(q[0] - p[0], q[1] - p[1]);
        terms += (p[0] * q[1]).abs() + (p[1] * q[0]).abs();
    }
    let contact = if near_bev {
        2.0 * (a.dx + a.dy).min(b.dx + b.dy)
    } else {
        0.0
    };
    let area = d.bev_overlap;
    let err_area = delta * (perimeter + contact) + (n + 2) as f64 * u * terms / 2.0 + u * area;
    // Height.
    let face = |bx: &Box3d, e: &[f64; 7]| e[2] + e[5] / 2.0 + 2.0 * u * (bx.z.abs() + bx.dz / 2.0);
    let (fa, fb) = (face(a, ea), face(b, eb));
    let h = d.height_overlap;
    let err_h = 2.0 * fa.max(fb) + u * h;
    let (ta, ba, tb, bb) = (a.z_top(), a.z_bottom(), b.z_top(), b.z_bottom());
    let margin_h = [
        (ta - tb).abs(),
        (ba - bb).abs(),
        (ta - bb).abs(),
        (tb - ba).abs(),
    ]
    .into_iter()
    .fold(f64::INFINITY, f64::min);
    let near_h = margin_h <= SAFETY * (fa + fb);
    // Volumes, intersection, union.
    let vol = |bx: &Box3d, e: &[f64; 7]| {
        let v = bx.dx * bx.dy * bx.dz;
        (
            v,
            v * (e[3] / bx.dx + e[4] / bx.dy + e[5] / bx.dz + 2.0 * u),
        )
    };
    let ((va, eva), (vb, evb)) = (vol(a, ea), vol(b, eb));
    let inter = area * h;
    let err_i = err_area * h + area * err_h + u * inter;
    let union = va + vb - inter;
    let err_u = eva + evb + err_i + 2.0 * u * (va + vb + inter);
    let floored = union < params.union_floor;
    let (den, err_den) = if floored {
        (params.union_floor, arith.input(params.union_floor))
    } else {
        (union, err_u)
    };
    let near_floor =
        params.union_floor > 0.0 && (union - params.union_floor).abs() <= SAFETY * err_u;
    let err_iou = err_i / den + d.iou * err_den / den + u * d.iou;
    let bev_apart = area == 0.0 && margin_bev > SAFETY * 2.0 * delta;
    let height_apart = h == 0.0 && margin_h > SAFETY * (fa + fb);
    let separated = bev_apart || height_apart;
    PairF32 {
        corner: delta,
        area: err_area,
        height: err_h,
        iou: err_iou,
        unstable: !separated && (near_bev || near_h || near_floor),
        separated,
    }
}

/// The first-order float32 error (before [`SAFETY`]) of the rotated BEV IoU
/// `A / max(A_a + A_b − A, floor)`, `A` the BEV overlap and `iou` its value, given the
/// parameter errors `ea`, `eb`: `err(A)/D + IoU err(D)/D + u IoU`, with `err(A)` the
/// overlap bound of [`pair_errors`], `err(D) = err(A_a) + err(A_b) + err(A) +
/// 2u (A_a + A_b + A)`, `err(A_box) = A_box (e_dx/dx + e_dy/dy + u)`, `D = max(U,
/// floor)` (the floor exact: `u · floor`). The BEV IoU of the target assignment and of
/// the NMS.
pub fn bev_iou_error(
    params: &Iou3dParams,
    a: &Box3d,
    b: &Box3d,
    ea: &[f64; 7],
    eb: &[f64; 7],
    iou: f64,
) -> f64 {
    bev_iou_error_in(Arithmetic::F32, params, a, b, ea, eb, iou)
}

/// [`bev_iou_error`] in the arithmetic `arith` (as [`pair_errors_in`]): the bound of the
/// target assignment's `f64_unstable` with [`Arithmetic::F64`].
pub fn bev_iou_error_in(
    arith: Arithmetic,
    params: &Iou3dParams,
    a: &Box3d,
    b: &Box3d,
    ea: &[f64; 7],
    eb: &[f64; 7],
    iou: f64,
) -> f64 {
    let u = arith.u;
    let pe = pair_errors_in(arith, params, a, b, ea, eb);
    let area = super::bev_overlap(a, b);
    let rect = |x: &Box3d, e: &[f64; 7]| {
        let r = x.dx * x.dy;
        (r, r * (e[3] / x.dx + e[4] / x.dy + u))
    };
    let ((ra, era), (rb, erb)) = (rect(a, ea), rect(b, eb));
    let union = ra + rb - area;
    let err_u = era + erb + pe.area + 2.0 * u * (ra + rb + area);
    let (den, err_den) = if union < params.union_floor {
        (params.union_floor, arith.input(params.union_floor))
    } else {
        (union, err_u)
    };
    pe.area / den + iou * err_den / den + u * iou
}

/// The largest crossing condition `κ` of the pair's overlap polygon (0 without crossings).
fn max_condition(a: &Box3d, b: &Box3d) -> f64 {
    let frame = Frame::new(&Prepared::new(a), &Prepared::new(b));
    super::clip_bev(a, b)
        .vertices
        .iter()
        .map(|&v| frame.condition(v))
        .fold(0.0, f64::max)
}

/// The first-order float32 error of `∂IoU/∂a` and `∂IoU/∂b` (per unit cotangent, before
/// [`SAFETY`]), and the gradient itself, for a pair that is neither separated nor
/// unstable (`pe` from [`pair_errors`] with the same `ea`, `eb`).
pub fn gradient_errors(
    params: &Iou3dParams,
    a: &Box3d,
    b: &Box3d,
    ea: &[f64; 7],
    eb: &[f64; 7],
    pe: &PairF32,
) -> ([f64; 7], [f64; 7], [f64; 7], [f64; 7]) {
    let u = UNIT_ROUNDOFF;
    let (ga, gb) = iou_pair_backward(params, a, b, 1.0);
    if pe.separated {
        return ([0.0; 7], [0.0; 7], ga, gb);
    }
    let face = |bx: &Box3d, e: &[f64; 7]| e[2] + e[5] / 2.0 + 2.0 * u * (bx.z.abs() + bx.dz / 2.0);
    let rho = |bx: &Box3d| 0.5 * libm::hypot(bx.dx, bx.dy);
    let steps = |bx: &Box3d, e: &[f64; 7]| {
        let f = face(bx, e);
        let dl = pe.corner;
        [dl, dl, f, 2.0 * dl, 2.0 * dl, 2.0 * f, dl / rho(bx)]
    };
    let (sa, sb) = (steps(a, ea), steps(b, eb));
    let mut err_a = [0.0; 7];
    let mut err_b = [0.0; 7];
    let mut secant = |which: usize, k: usize, s: f64| {
        let (mut ap, mut am, mut bp, mut bm) =
            (a.to_array(), a.to_array(), b.to_array(), b.to_array());
        if which == 0 {
            ap[k] += s;
            am[k] -= s;
        } else {
            bp[k] += s;
            bm[k] -= s;
        }
        let (gap, gbp) =
            iou_pair_backward(params, &Box3d::from_array(ap), &Box3d::from_array(bp), 1.0);
        let (gam, gbm) =
            iou_pair_backward(params, &Box3d::from_array(am), &Box3d::from_array(bm), 1.0);
        for m in 0..7 {
            err_a[m] += (gap[m] - gam[m]).abs() / 2.0;
            err_b[m] += (gbp[m] - gbm[m]).abs() / 2.0;
        }
    };
    for k in 0..7 {
        secant(0, k, sa[k]);
        secant(1, k, sb[k]);
    }
    // Internal rounding: sums over the polygon's vertices through the crossings.
    let n = super::clip_bev(a, b).vertices.len() as f64;
    let kappa = max_condition(a, b);
    let per_m = ga[..6]
        .iter()
        .chain(&gb[..6])
        .fold(0.0f64, |m, g| m.max(g.abs()));
    let per_rad = ga[6].abs().max(gb[6].abs()) + per_m * rho(a).max(rho(b));
    let c = (n + 16.0) * u * (1.0 + kappa);
    for m in 0..7 {
        let scale = if m == 6 { per_rad } else { per_m };
        err_a[m] += c * scale + u * ga[m].abs();
        err_b[m] += c * scale + u * gb[m].abs();
    }
    (err_a, err_b, ga, gb)
}

/// The float32 judgement of an `iou3d-elementwise` case: `d_iou` the cotangent, if the
/// case has gradients.
pub fn judge_elementwise(
    params: &Iou3dParams,
    a: &[Box3d],
    b: &[Box3d],
    d_iou: Option<&[f64]>,
) -> F32Judgement {
    let n = a.len();
    let mut j = F32Judgement::new();
    let (mut e_iou, mut e_area, mut e_h) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
    let mut e_da = ArrayD::<f64>::zeros(IxDyn(&[n, 7]));
    let mut e_db = ArrayD::<f64>::zeros(IxDyn(&[n, 7]));
    for i in 0..n {
        let (ea, eb) = (rounding_errors(&a[i]), rounding_errors(&b[i]));
        let pe = pair_errors(params, &a[i], &b[i], &ea, &eb);
        e_iou[i] = pe.iou;
        e_area[i] = pe.area;
        e_h[i] = pe.height;
        if pe.unstable {
            j.unstable("nondifferentiable", i);
        }
        if let Some(d) = d_iou {
            if pe.unstable {
                for m in 0..7 {
                    j.unstable("d_boxes_a", i * 7 + m);
                    j.unstable("d_boxes_b", i * 7 + m);
                }
                continue;
            }
            let (ga_err, gb_err, ga, gb) = gradient_errors(params, &a[i], &b[i], &ea, &eb, &pe);
            let w = d[i].abs();
            for m in 0..7 {
                // The cotangent's rounding and the product's.
                e_da[[i, m]] = w * (ga_err[m] + 2.0 * UNIT_ROUNDOFF * ga[m].abs());
                e_db[[i, m]] = w * (gb_err[m] + 2.0 * UNIT_ROUNDOFF * gb[m].abs());
            }
        }
    }
    let vec1 = |v: Vec<f64>| ArrayD::from_shape_vec(IxDyn(&[n]), v).expect("shape");
    j.bound("iou", vec1(e_iou));
    j.bound("bev_overlap", vec1(e_area));
    j.bound("height_overlap", vec1(e_h));
    j.bound_uniform("nondifferentiable", 0.0);
    if d_iou.is_some() {
        j.bound("d_boxes_a", e_da);
        j.bound("d_boxes_b", e_db);
    }
    j
}

/// The float32 judgement of an `iou3d-pairwise` case: `d_iou` `(N, M)` row-major, if the
/// case has gradients. `d_boxes_a[i]` is a sum over `j` (and `d_boxes_b[j]` over `i`):
/// per term `|d_iou| (err(g) + 2u |g|)`, plus the sum bound.
pub fn judge_pairwise(
    params: &Iou3dParams,
    a: &[Box3d],
    b: &[Box3d],
    d_iou: Option<&[f64]>,
) -> F32Judgement {
    let (n, m) = (a.len(), b.len());
    let u = UNIT_ROUNDOFF;
    let mut j = F32Judgement::new();
    let mut e_iou = ArrayD::<f64>::zeros(IxDyn(&[n, m]));
    let mut e_da = ArrayD::<f64>::zeros(IxDyn(&[n, 7]));
    let mut e_db = ArrayD::<f64>::zeros(IxDyn(&[m, 7]));
    let mut abs_a = ArrayD::<f64>::zeros(IxDyn(&[n, 7]));
    let mut abs_b = ArrayD::<f64>::zeros(IxDyn(&[m, 7]));
    let mut unstable_a = vec![false; n];
    let mut unstable_b = vec![false; m];
    let ra: Vec<f64> = a.iter().map(|x| 0.5 * libm::hypot(x.dx, x.dy)).collect();
    let rb: Vec<f64> = b.iter().map(|x| 0.5 * libm::hypot(x.dx, x.dy)).collect();
    for i in 0..n {
        let ea = rounding_errors(&a[i]);
        for k in 0..m {
            // Far apart (the circumscribed circles separated by far more than any corner
            // error): IoU 0 and a zero gradient in float32 too; skip the model's work.
            let (p, q) = (&a[i], &b[k]);
            let dist = libm::hypot(q.x - p.x, q.y - p.y);
            let corner_bound = 4.0
                * u
                * (p.x.abs()
                    + q.x.abs()
                    + p.y.abs()
                    + q.y.abs()
                    + dist
                    + (p.dx + p.dy + q.dx + q.dy) * (p.heading.abs() + q.heading.abs() + 16.0));
            if dist - ra[i] - rb[k] > 4.0 * SAFETY * corner_bound {
                continue;
            }
            let eb = rounding_errors(&b[k]);
            let pe = pair_errors(params, &a[i], &b[k], &ea, &eb);
            e_iou[[i, k]] = pe.iou;
            let Some(d) = d_iou else { continue };
            if pe.unstable {
                unstable_a[i] = true;
                unstable_b[k] = true;
                continue;
            }
            if pe.separated {
                continue;
            }
            let (ga_err, gb_err, ga, gb) = gradient_errors(params, &a[i], &b[k], &ea, &eb, &pe);
            let w = d[i * m + k].abs();
            for c in 0..7 {
                e_da[[i, c]] += w * (ga_err[c] + 2.0 * u * ga[c].abs());
                e_db[[k, c]] += w * (gb_err[c] + 2.0 * u * gb[c].abs());
                abs_a[[i, c]] += w * ga[c].abs();
                abs_b[[k, c]] += w * gb[c].abs();
            }
        }
    }
    j.bound("iou", e_iou);
    if d_iou.is_some() {
        e_da.zip_mut_with(&abs_a, |e, &s| *e += sum_error(m, s));
        e_db.zip_mut_with(&abs_b, |e, &s| *e += sum_error(n, s));
        j.bound("d_boxes_a", e_da);
        j.bound("d_boxes_b", e_db);
        for (i, _) in unstable_a.iter().enumerate().filter(|(_, &f)| f) {
            for c in 0..7 {
                j.unstable("d_boxes_a", i * 7 + c);
            }
        }
        for (k, _) in unstable_b.iter().enumerate().filter(|(_, &f)| f) {
            for c in 0..7 {
                j.unstable("d_boxes_b", k * 7 + c);
            }
        }
    }
    j
}
