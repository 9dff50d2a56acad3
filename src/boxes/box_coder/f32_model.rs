//! The float32 error model of supplementary Eq. S1 (`spec/box_coder.md`, "Float32 error
//! model"): first-order bounds for an implementation that rounds boxes, anchors, codes
//! and cotangents to float32 and evaluates the coder in float32, and the decisions it can
//! flip (the angle wrap at `±π`, the size floor's gradient at the floor, a decoded size
//! float32 cannot hold).
//!
//! With `u = 2⁻²⁴`, `e(·)` the absolute error of a quantity and `ε(·) = e(·)/|·|`:
//!
//! ```text
//! coder form   Lidar: e(v) = u|v|;  Camera: e(x_c) = u|y|, e(z_c) = u|x|,
//!              e(y_c) = u(|z| + |dz|/2 + |y_c|), e(θ) = u(|heading| + π/2 + |θ|)
//! size floor   e(max(s, F)) = max(e(s), uF)                       (continuous)
//! d_a          ε(d_a) = max(ε(l_a), ε(w_a)) + 2u
//! encode       bev:  (e(g) + e(a))/d_a + |t| (2u + ε(d_a))
//!              vert: (e(g) + e(a))/h_a + |t| (2u + ε(h_a))
//!              size: ε(g) + ε(a) + u + 2u|t|                          (log of a ratio)
//!              angle: e(r) = e(θ_g) + e(θ_a) + u|r|, wrapped: + 4πu|k| + u|t|
//! d_boxes      bev: |d|(2u + ε(d_a)), vert: |d|(2u + ε(h_a)), size: |d|(2u + ε(g)),
//!              angle: u|d|; then the frame's transpose (+ u|·| where it adds)
//! decode       bev:  u|t| d_a + |t d_a| (ε(d_a) + u) + e(a) + u|g|
//!              vert: u|t| h_a + |t h_a| (ε(h_a) + u) + e(a) + u|g|
//!              size: |g| (u|t| + 3u + ε(a)),  angle: u|t| + e(θ_a) + u|g|
//!              then the inverse frame map (+ u|·| where it adds)
//! d_codes      the transpose's errors e(d_g), then bev: e(d_g) d_a + |d_t|(ε(d_a) + u),
//!              vert: e(d_g) h_a + |d_t|(ε(h_a) + u), size: e(d_g) |g| + |d_t|(u|t| + 5u + ε(a))
//! ```
//!
//! times [`SAFETY`]. Decisions: the wrap `floor(r/2π + 0.5)` with the distance of `r`
//! to the jump `π + 2πk` at most `SAFETY · (e(r) + 2u(|r| + π + |r/2π + 0.5| 2π))`: that
//! `codes[i, 6]` is exempt (the jump is 2π; the gradient is 1 on both sides). The size
//! floor's gradient test `s >= F` with `|s − F| <= SAFETY · (e(s) + uF)`: that size's
//! `d_boxes` element is exempt (the value is continuous across the floor). A decoded
//! size above `f32::MAX` (float32 gives infinity): that `boxes` and `d_codes` element
//! is exempt.

use ndarray::{Array2, ArrayView2};

use super::{
    coder_form, coder_form_backward, decode_one_backward, layout, BoxCoderParams, CoderFrame,
};
use super::{ANGLE_OFFSET, ANGLE_PERIOD};
use crate::boxes::Box3d;
use crate::float32::{Arithmetic, F32Judgement, SAFETY, UNIT_ROUNDOFF};
use crate::tensor::to_dyn;

const U: f64 = UNIT_ROUNDOFF;
const HALF_PI: f64 = core::f64::consts::FRAC_PI_2;

/// The coder form of `b` and the error of each of its seven quantities in the arithmetic
/// `arith`: the input's own rounding (`u |p|` in float32, 0 in f64) and the frame
/// conversion's operations (`u` each).
fn form_with_error(arith: Arithmetic, frame: CoderFrame, b: &Box3d) -> ([f64; 7], [f64; 7]) {
    let (u, inp) = (arith.u, |x: f64| arith.input(x));
    let v = coder_form(frame, b);
    let e = match frame {
        CoderFrame::Lidar => v.map(inp),
        // x_c = −y, y_c = −(z − dz/2), z_c = x, w = dy, l = dx, h = dz,
        // θ = −heading − π/2 (π/2 rounded, one subtraction).
        CoderFrame::Camera => [
            inp(b.y),
            inp(b.z) + inp(b.dz) / 2.0 + u * v[1].abs(),
            inp(b.x),
            inp(b.dy),
            inp(b.dx),
            inp(b.dz),
            inp(b.heading) + u * HALF_PI + u * v[6].abs(),
        ],
    };
    (v, e)
}

/// The anchor's two scales with their relative errors: the BEV diagonal `d_a` and the
/// height `h_a`.
#[derive(Clone, Copy)]
struct Scales {
    d_a: f64,
    rel_da: f64,
    h_a: f64,
    rel_h: f64,
}

/// The scales of an anchor of coder form `v` with errors `e`: `ε(d_a) = max(ε(l), ε(w))
/// + 2u`, `ε(h_a) = ε(h)`.
fn anchor_scales(u: f64, frame: CoderFrame, v: &[f64; 7], e: &[f64; 7]) -> Scales {
    let lay = layout(frame);
    let (l, w) = (v[lay.diag[0]], v[lay.diag[1]]);
    let rel_da = (e[lay.diag[0]] / l).max(e[lay.diag[1]] / w) + 2.0 * u;
    let h_a = v[lay.height];
    Scales {
        d_a: (l * l + w * w).sqrt(),
        rel_da,
        h_a,
        rel_h: e[lay.height] / h_a,
    }
}

/// The canonical index a coder-form index `k` ends up in (the frame maps are
/// permutations up to sign, plus `y_c` feeding `dz`).
fn canonical_index(frame: CoderFrame, k: usize) -> usize {
    let mut unit = [0.0; 7];
    unit[k] = 1.0;
    let back = coder_form_backward(frame, unit);
    // The permutation part: the entry of magnitude 1.
    back.iter()
        .position(|x| x.abs() == 1.0)
        .expect("a signed permutation")
}

/// What a float32 encoder computes for one pair `(g, a)`, with the errors: the box's
/// coder form before (`g_raw`, `eg_raw`) the size floor, the anchor's scales, the codes
/// and their errors, and whether the angle code's wrap is unstable.
struct EncodeTerms {
    g_raw: [f64; 7],
    eg_raw: [f64; 7],
    scales: Scales,
    codes_err: [f64; 7],
    wrap_unstable: bool,
}

fn encode_terms(arith: Arithmetic, params: &BoxCoderParams, g: &Box3d, a: &Box3d) -> EncodeTerms {
    let u = arith.u;
    let lay = layout(params.frame);
    let floor = params.size_floor;
    let e_floor = arith.input(floor);
    let (g_raw, eg_raw) = form_with_error(arith, params.frame, g);
    let (mut gv, mut eg) = (g_raw, eg_raw);
    let (mut av, mut ea) = form_with_error(arith, params.frame, a);
    for k in 3..6 {
        gv[k] = gv[k].max(floor);
        av[k] = av[k].max(floor);
        eg[k] = eg[k].max(e_floor);
        ea[k] = ea[k].max(e_floor);
    }
    let sc = anchor_scales(u, params.frame, &av, &ea);
    let mut t = [0.0; 7];
    let mut et = [0.0; 7];
    for &k in &lay.bev {
        t[k] = (gv[k] - av[k]) / sc.d_a;
        et[k] = (eg[k] + ea[k]) / sc.d_a + t[k].abs() * (2.0 * u + sc.rel_da);
    }
    let k = lay.vertical;
    t[k] = (gv[k] - av[k]) / sc.h_a;
    et[k] = (eg[k] + ea[k]) / sc.h_a + t[k].abs() * (2.0 * u + sc.rel_h);
    for k in 3..6 {
        t[k] = libm::log(gv[k] / av[k]);
        et[k] = eg[k] / gv[k] + ea[k] / av[k] + u + 2.0 * u * t[k].abs();
    }
    let r = gv[6] - av[6];
    let e_r = eg[6] + ea[6] + u * r.abs();
    et[6] = e_r;
    let mut wrap_unstable = false;
    if params.wrap_angle {
        let q = r / ANGLE_PERIOD + ANGLE_OFFSET;
        let turns = libm::floor(q);
        let wrapped = r - turns * ANGLE_PERIOD;
        et[6] = e_r + 2.0 * u * turns.abs() * ANGLE_PERIOD + u * wrapped.abs();
        // Distance of r from the nearest jump (q an integer), in radians.
        let margin = (q - libm::round(q)).abs() * ANGLE_PERIOD;
        let e_q = e_r + 2.0 * u * (r.abs() + HALF_PI * 2.0 + q.abs() * ANGLE_PERIOD);
        wrap_unstable = margin <= SAFETY * e_q;
    }
    EncodeTerms {
        g_raw,
        eg_raw,
        scales: sc,
        codes_err: et,
        wrap_unstable,
    }
}

/// The float32 error (before [`SAFETY`]) of each code of `encode(g, a)`, and whether
/// the angle code's wrap is unstable (then `codes[6]` is exempt): the bound of
/// `box-encode`'s `codes`, which the target assignment uses for its `box_targets`.
pub fn encoded_code_errors(params: &BoxCoderParams, g: &Box3d, a: &Box3d) -> ([f64; 7], bool) {
    encoded_code_errors_in(Arithmetic::F32, params, g, a)
}

/// [`encoded_code_errors`] in the arithmetic `arith`: the inputs' and the size floor's
/// own rounding where `arith` rounds its inputs (float32; 0 in f64), every operation by
/// `arith.u`. The target assignment's `f64_unstable` runs it with [`Arithmetic::F64`].
pub fn encoded_code_errors_in(
    arith: Arithmetic,
    params: &BoxCoderParams,
    g: &Box3d,
    a: &Box3d,
) -> ([f64; 7], bool) {
    let e = encode_terms(arith, params, g, a);
    (e.codes_err, e.wrap_unstable)
}

/// The float32 judgement of `box-encode`: `boxes`, `anchors` `(N)`, the cotangent
/// `d_codes` `(N, 7)` if given.
pub fn judge_encode(
    params: &BoxCoderParams,
    boxes: &[Box3d],
    anchors: &[Box3d],
    d_codes: Option<ArrayView2<f64>>,
) -> F32Judgement {
    let n = boxes.len();
    let lay = layout(params.frame);
    let floor = params.size_floor;
    let e_floor = U * floor;
    let mut codes_bound = Array2::zeros((n, 7));
    let mut grad_bound = Array2::zeros((n, 7));
    let mut j = F32Judgement::new();
    for (i, (g, a)) in boxes.iter().zip(anchors).enumerate() {
        let terms = encode_terms(Arithmetic::F32, params, g, a);
        if terms.wrap_unstable {
            j.unstable("codes", i * 7 + 6);
        }
        for (kk, &e) in terms.codes_err.iter().enumerate() {
            codes_bound[[i, kk]] = e;
        }
        let Some(d) = d_codes else {
            continue;
        };
        let (g_raw, eg_raw) = (terms.g_raw, terms.eg_raw);
        let sc = terms.scales;
        let dc = |k: usize| d[[i, k]];
        let mut e_dg = [0.0; 7];
        for &k in &lay.bev {
            e_dg[k] = (dc(k) / sc.d_a).abs() * (2.0 * U + sc.rel_da);
        }
        let k = lay.vertical;
        e_dg[k] = (dc(k) / sc.h_a).abs() * (2.0 * U + sc.rel_h);
        for k in 3..6 {
            if g_raw[k] >= floor {
                e_dg[k] = (dc(k) / g_raw[k]).abs() * (2.0 * U + eg_raw[k] / g_raw[k]);
            }
            if floor > 0.0 && (g_raw[k] - floor).abs() <= SAFETY * (eg_raw[k] + e_floor) {
                j.unstable("d_boxes", i * 7 + canonical_index(params.frame, k));
            }
        }
        e_dg[6] = U * dc(6).abs();
        // The frame's transpose: a signed permutation, plus dz += ½ d(y_c) (camera).
        let mut e_box = coder_form_backward(params.frame, e_dg).map(f64::abs);
        if params.frame == CoderFrame::Camera {
            let mut d_gv = [0.0; 7];
            for &k in &lay.bev {
                d_gv[k] = dc(k) / sc.d_a;
            }
            d_gv[lay.vertical] = dc(lay.vertical) / sc.h_a;
            for k in 3..6 {
                if g_raw[k] >= floor {
                    d_gv[k] = dc(k) / g_raw[k];
                }
            }
            e_box[5] += U * coder_form_backward(params.frame, d_gv)[5].abs();
        }
        for (kk, &e) in e_box.iter().enumerate() {
            grad_bound[[i, kk]] = e;
        }
    }
    j.bound("codes", to_dyn(codes_bound));
    if d_codes.is_some() {
        j.bound("d_boxes", to_dyn(grad_bound));
    }
    j
}

/// What a float32 decoder computes for one pair `(t, a)`, with the errors: the anchor's
/// coder form `av`, `ea`, its scales, the decoded coder form `gv`, and the decoded box's
/// errors in canonical order.
struct DecodeTerms {
    av: [f64; 7],
    ea: [f64; 7],
    scales: Scales,
    gv: [f64; 7],
    box_err: [f64; 7],
}

fn decode_terms(params: &BoxCoderParams, t: &[f64; 7], a: &Box3d) -> DecodeTerms {
    let lay = layout(params.frame);
    let (av, ea) = form_with_error(Arithmetic::F32, params.frame, a);
    let sc = anchor_scales(U, params.frame, &av, &ea);
    let mut gv = [0.0; 7];
    let mut eg = [0.0; 7];
    for &k in &lay.bev {
        gv[k] = t[k] * sc.d_a + av[k];
        eg[k] = U * t[k].abs() * sc.d_a
            + (t[k] * sc.d_a).abs() * (sc.rel_da + U)
            + ea[k]
            + U * gv[k].abs();
    }
    let k = lay.vertical;
    gv[k] = t[k] * sc.h_a + av[k];
    eg[k] =
        U * t[k].abs() * sc.h_a + (t[k] * sc.h_a).abs() * (sc.rel_h + U) + ea[k] + U * gv[k].abs();
    for k in 3..6 {
        gv[k] = libm::exp(t[k]) * av[k];
        eg[k] = gv[k].abs() * (U * t[k].abs() + 3.0 * U + ea[k] / av[k]);
    }
    gv[6] = t[6] + av[6];
    eg[6] = U * t[6].abs() + ea[6] + U * gv[6].abs();
    // The inverse frame map: canonical from the coder form.
    let box_err = if params.frame == CoderFrame::Camera {
        // x = z_c, y = −x_c, z = −y_c + h/2, dx = l, dy = w, dz = h,
        // heading = −(θ + π/2).
        let z = -gv[1] + gv[5] / 2.0;
        let heading = -(gv[6] + HALF_PI);
        [
            eg[2],
            eg[0],
            eg[1] + eg[5] / 2.0 + U * z.abs(),
            eg[4],
            eg[3],
            eg[5],
            eg[6] + U * HALF_PI + U * heading.abs(),
        ]
    } else {
        eg
    };
    DecodeTerms {
        av,
        ea,
        scales: sc,
        gv,
        box_err,
    }
}

/// The float32 error (before [`SAFETY`]) of each parameter, in canonical order, of the
/// box `decode(t, a)` computed from the rounded code and anchor: the bound of
/// `box-decode`'s `boxes`, and the one bound of a decoded box that the IoU loss, `L_det`
/// and the detection decoding use (`spec/box_coder.md`, "Float32 error model").
pub fn decoded_box_errors(params: &BoxCoderParams, t: &[f64; 7], a: &Box3d) -> [f64; 7] {
    decode_terms(params, t, a).box_err
}

/// `|J|` of the decoder at `(t, a)`: `jac[m][k] = |∂box_m/∂t_k|` (canonical box order
/// `m`, code order `k`).
pub fn decoder_abs_jacobian(params: &BoxCoderParams, t: &[f64; 7], a: &Box3d) -> [[f64; 7]; 7] {
    let mut jac = [[0.0; 7]; 7];
    for (m, row) in jac.iter_mut().enumerate() {
        let mut e = [0.0; 7];
        e[m] = 1.0;
        // decode_one_backward(e_m) = Jᵀ e_m = row m of J.
        let r = decode_one_backward(params, t, a, &e);
        for k in 0..7 {
            row[k] = r[k].abs();
        }
    }
    jac
}

/// The float32 error of a cotangent `g` (box order) taken through the decoder's
/// transpose, `Jᵀ g`, when `g` errs by `err`: `|J|ᵀ err + (5u + u |t_k|) |J|ᵀ |g|` (the
/// rounding of `J`'s entries, `d_a`, `h_a` and `exp(t_k) a_k`, and of the products and
/// the sum of at most two terms).
pub fn through_decoder(
    jac: &[[f64; 7]; 7],
    t: &[f64; 7],
    err: &[f64; 7],
    g: &[f64; 7],
) -> [f64; 7] {
    let mut out = [0.0; 7];
    for (k, o) in out.iter_mut().enumerate() {
        let (mut e, mut s) = (0.0, 0.0);
        for m in 0..7 {
            e += jac[m][k] * err[m];
            s += jac[m][k] * g[m].abs();
        }
        *o = e + (5.0 * U + U * t[k].abs()) * s;
    }
    out
}

/// The float32 judgement of `box-decode`: `codes` `(N, 7)`, `anchors` `(N)`, the
/// cotangent `d_boxes` `(N, 7)` if given.
pub fn judge_decode(
    params: &BoxCoderParams,
    codes: ArrayView2<f64>,
    anchors: &[Box3d],
    d_boxes: Option<ArrayView2<f64>>,
) -> F32Judgement {
    let n = anchors.len();
    let lay = layout(params.frame);
    let mut box_bound = Array2::zeros((n, 7));
    let mut grad_bound = Array2::zeros((n, 7));
    let mut j = F32Judgement::new();
    let camera = params.frame == CoderFrame::Camera;
    for (i, a) in anchors.iter().enumerate() {
        let code: [f64; 7] = core::array::from_fn(|k| codes[[i, k]]);
        let t = |k: usize| code[k];
        let DecodeTerms {
            av,
            ea,
            scales: sc,
            gv,
            box_err,
        } = decode_terms(params, &code, a);
        for (kk, &e) in box_err.iter().enumerate() {
            box_bound[[i, kk]] = e;
        }
        for k in 3..6 {
            if gv[k] > f32::MAX as f64 {
                let c = canonical_index(params.frame, k);
                j.unstable("boxes", i * 7 + c);
                if d_boxes.is_some() {
                    j.unstable("d_codes", i * 7 + k);
                }
            }
        }
        let Some(d) = d_boxes else {
            continue;
        };
        let db = |k: usize| d[[i, k]];
        // The transpose of the inverse map and its errors.
        let (d_gv, e_dgv) = if camera {
            let sum = db(5) + 0.5 * db(2);
            (
                [-db(1), -db(2), db(0), db(4), db(3), sum, -db(6)],
                [
                    U * db(1).abs(),
                    U * db(2).abs(),
                    U * db(0).abs(),
                    U * db(4).abs(),
                    U * db(3).abs(),
                    U * (db(5).abs() + 0.5 * db(2).abs()) + U * sum.abs(),
                    U * db(6).abs(),
                ],
            )
        } else {
            let v = [db(0), db(1), db(2), db(3), db(4), db(5), db(6)];
            (v, v.map(|x| U * x.abs()))
        };
        let mut e_dt = [0.0; 7];
        for &k in &lay.bev {
            e_dt[k] = e_dgv[k] * sc.d_a + (d_gv[k] * sc.d_a).abs() * (sc.rel_da + U);
        }
        let k = lay.vertical;
        e_dt[k] = e_dgv[k] * sc.h_a + (d_gv[k] * sc.h_a).abs() * (sc.rel_h + U);
        for k in 3..6 {
            let dt = d_gv[k] * gv[k];
            e_dt[k] =
                e_dgv[k] * gv[k].abs() + dt.abs() * (U * t(k).abs() + 5.0 * U + ea[k] / av[k]);
        }
        e_dt[6] = e_dgv[6];
        for (kk, &e) in e_dt.iter().enumerate() {
            grad_bound[[i, kk]] = e;
        }
    }
    // Elements float32 cannot hold get no finite bound worth stating: they are exempt.
    let cap = |b: Array2<f64>| b.mapv(|v| if v.is_finite() { v } else { 0.0 });
    j.bound("boxes", to_dyn(cap(box_bound)));
    if d_boxes.is_some() {
        j.bound("d_codes", to_dyn(cap(grad_bound)));
    }
    j
}
