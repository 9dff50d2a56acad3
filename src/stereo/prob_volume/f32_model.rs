//! The float32 error model of the probability volume (`spec/voxel_resample.md`, "Float32
//! error model"): what an implementation that rounds the cost and the cotangents to
//! float32 and upsamples and normalises in float32 may differ from the oracle by.
//!
//! Per axis, output index `o` reads the source position `x = scale · o`, which float32
//! computes with two roundings (`scale = (in − 1)/(out − 1)`, then the product), so
//! `err(x) = 2u · x`; `λ = x − floor(x)` is exact, `1 − λ` rounds once. One stage
//! `t = (1 − λ) a + λ b` (width, then height, then depth) errs by
//!
//! ```text
//! err(t) = (1 − λ) err(a) + λ err(b) + err(x) · slope + 3u · ((1 − λ)|a| + λ|b|)
//! ```
//!
//! with `slope` the largest `|v[i+1] − v[i]|` over the nodes a float32 position within
//! `SAFETY · err(x)` of `x` can read (so a `floor` that float32 moves across an interior
//! integer, or past the clamped last node, is covered: the sample is continuous there),
//! starting from `err(cost) = u |cost|`. The softmax over depth
//! ([`crate::float32::softmax_error`]), `e_w = err(c̃_w) + u|c̃_w − m|`:
//!
//! ```text
//! err(P_w) = P_w · (e_w + Σ_j P_j e_j + (D + 4) u)
//! ```
//!
//! (the first-order softmax perturbation, `exp` counted as two roundings, the sum of `D`
//! terms and the division). Backward, `g̃_w = g_up,w + P_w (g_P,w − Σ_j P_j g_P,j)` term
//! by term, then each transposed stage: every node `i` a float32 position can reach gets
//! `err(g_o) w_i + |g_o| (err(x_o) + 2u w_i)` per term plus the sum bound
//! `(m − 1) u Σ |g_o| max(w_i, SAFETY err(x_o))` over its `m` terms. Every bound is then
//! multiplied by [`SAFETY`]. No decision is unstable: the upsampling is continuous in
//! its positions and the softmax in its logits.

use ndarray::{Array4, ArrayView4, IxDyn};

use crate::float32::{softmax_error, sum_error, F32Judgement, SAFETY, UNIT_ROUNDOFF};
use crate::prob_volume::{align_corners_taps, LinearTap, ProbVolumeParams};

/// One upsampled axis: the oracle's taps, and per output index the f64 source position,
/// its float32 error and the nodes a float32 position can read.
struct Axis {
    taps: Vec<LinearTap>,
    err: Vec<f64>,
    reach: Vec<(usize, usize)>,
}

impl Axis {
    fn new(input: usize, output: usize) -> Axis {
        let u = UNIT_ROUNDOFF;
        let taps = align_corners_taps(input, output);
        let scale = if output > 1 {
            (input as f64 - 1.0) / (output as f64 - 1.0)
        } else {
            0.0
        };
        let mut err = Vec::with_capacity(output);
        let mut reach = Vec::with_capacity(output);
        for o in 0..output {
            let x = scale * o as f64;
            let e = 2.0 * u * x.abs();
            let r = SAFETY * e;
            let lo = libm::floor(x - r).max(0.0) as usize;
            let hi = ((libm::floor(x + r) + 1.0) as usize).min(input - 1);
            err.push(e);
            reach.push((lo.min(input - 1), hi));
        }
        Axis { taps, err, reach }
    }

    /// The oracle's weight of node `i` for output `o` (both taps added when they coincide).
    fn weight(&self, o: usize, i: usize) -> f64 {
        let t = &self.taps[o];
        let mut w = 0.0;
        if t.i0 == i {
            w += t.w0;
        }
        if t.i1 == i {
            w += t.w1;
        }
        w
    }
}

/// One forward stage along the middle axis of `(outer, len, inner)`: values and errors.
fn stage(
    v: &[f64],
    e: &[f64],
    (outer, len, inner): (usize, usize, usize),
    ax: &Axis,
) -> (Vec<f64>, Vec<f64>) {
    let u = UNIT_ROUNDOFF;
    let out_len = ax.taps.len();
    let mut val = vec![0.0; outer * out_len * inner];
    let mut err = vec![0.0; outer * out_len * inner];
    for a in 0..outer {
        for (o, t) in ax.taps.iter().enumerate() {
            let (lo, hi) = ax.reach[o];
            for c in 0..inner {
                let at = |i: usize| (a * len + i) * inner + c;
                let (a0, a1) = (v[at(t.i0)], v[at(t.i1)]);
                let mut slope = 0.0f64;
                for i in lo..hi {
                    slope = slope.max((v[at(i + 1)] - v[at(i)]).abs());
                }
                let k = (a * out_len + o) * inner + c;
                val[k] = a0 * t.w0 + a1 * t.w1;
                err[k] = t.w0 * e[at(t.i0)]
                    + t.w1 * e[at(t.i1)]
                    + ax.err[o] * slope
                    + 3.0 * u * (t.w0 * a0.abs() + t.w1 * a1.abs());
            }
        }
    }
    (val, err)
}

/// One transposed stage: `(outer, out_len, inner)` → `(outer, len, inner)`, values and
/// errors (the sum bound over each node's terms included).
fn stage_transpose(
    g: &[f64],
    e: &[f64],
    (outer, len, inner): (usize, usize, usize),
    ax: &Axis,
) -> (Vec<f64>, Vec<f64>) {
    let u = UNIT_ROUNDOFF;
    let out_len = ax.taps.len();
    let size = outer * len * inner;
    let (mut val, mut first, mut sum_abs) = (vec![0.0; size], vec![0.0; size], vec![0.0; size]);
    let mut count = vec![0usize; size];
    for a in 0..outer {
        for o in 0..out_len {
            let (lo, hi) = ax.reach[o];
            for c in 0..inner {
                let k = (a * out_len + o) * inner + c;
                let (go, eo) = (g[k], e[k]);
                for i in lo..=hi {
                    let w = ax.weight(o, i);
                    let at = (a * len + i) * inner + c;
                    val[at] += go * w;
                    first[at] += eo * w + go.abs() * (ax.err[o] + 2.0 * u * w);
                    sum_abs[at] += go.abs() * w.max(SAFETY * ax.err[o]).min(1.0);
                    count[at] += 1;
                }
            }
        }
    }
    for ((f, &s), &m) in first.iter_mut().zip(&sum_abs).zip(&count) {
        *f += sum_error(m, s);
    }
    (val, first)
}

/// The float32 judgement of one probability-volume case: `cost`, the oracle's
/// `depth_probability`, and the cotangents `(d_upsampled_cost, d_depth_probability)` if
/// given.
pub fn judge(
    params: &ProbVolumeParams,
    cost: ArrayView4<f64>,
    prob: ArrayView4<f64>,
    cotangents: Option<(ArrayView4<f64>, ArrayView4<f64>)>,
) -> F32Judgement {
    let u = UNIT_ROUNDOFF;
    let (n, d, h, w) = cost.dim();
    let [sd, sh, sw] = params.scale;
    let (d_out, h_out, w_out) = (d * sd, h * sh, w * sw);
    let (ad, ah, aw) = (
        Axis::new(d, d_out),
        Axis::new(h, h_out),
        Axis::new(w, w_out),
    );
    let cost = cost.as_standard_layout();
    let c: Vec<f64> = cost.iter().copied().collect();
    let e0: Vec<f64> = c.iter().map(|x| u * x.abs()).collect();
    let (v1, e1) = stage(&c, &e0, (n * d * h, w, 1), &aw);
    let (v2, e2) = stage(&v1, &e1, (n * d, h, w_out), &ah);
    let (up, e_up) = stage(&v2, &e2, (n, d, h_out * w_out), &ad);
    let pixels = h_out * w_out;
    let shape = [n, d_out, h_out, w_out];
    let prob = prob.as_standard_layout();
    let p: Vec<f64> = prob.iter().copied().collect();
    // Softmax over depth.
    let mut e_p = vec![0.0; up.len()];
    let (mut x, mut ex, mut px, mut out) = (
        vec![0.0; d_out],
        vec![0.0; d_out],
        vec![0.0; d_out],
        vec![0.0; d_out],
    );
    for b in 0..n {
        for k in 0..pixels {
            let at = |wl: usize| (b * d_out + wl) * pixels + k;
            for wl in 0..d_out {
                (x[wl], ex[wl], px[wl]) = (up[at(wl)], e_up[at(wl)], p[at(wl)]);
            }
            softmax_error(&x, &ex, &px, &mut out);
            for wl in 0..d_out {
                e_p[at(wl)] = out[wl];
            }
        }
    }
    let mut j = F32Judgement::new();
    let dyn_of = |v: Vec<f64>| {
        ndarray::ArrayD::from_shape_vec(IxDyn(&shape), v).expect("shape matches length")
    };
    j.bound("upsampled_cost", dyn_of(e_up));
    j.bound("depth_probability", dyn_of(e_p.clone()));
    let Some((g_up, g_p)) = cotangents else {
        return j;
    };
    let (g_up, g_p) = (g_up.as_standard_layout(), g_p.as_standard_layout());
    let (g_up, g_p): (Vec<f64>, Vec<f64>) = (
        g_up.iter().copied().collect(),
        g_p.iter().copied().collect(),
    );
    let mut g = vec![0.0; up.len()];
    let mut e_g = vec![0.0; up.len()];
    for b in 0..n {
        for k in 0..pixels {
            let at = |wl: usize| (b * d_out + wl) * pixels + k;
            let (mut dot, mut dot_abs, mut dot_err) = (0.0, 0.0, 0.0);
            for wl in 0..d_out {
                let i = at(wl);
                dot += p[i] * g_p[i];
                dot_abs += (p[i] * g_p[i]).abs();
                dot_err += e_p[i] * g_p[i].abs() + 2.0 * u * (p[i] * g_p[i]).abs();
            }
            dot_err += sum_error(d_out, dot_abs);
            for wl in 0..d_out {
                let i = at(wl);
                let diff = g_p[i] - dot;
                let e_diff = u * g_p[i].abs() + dot_err + u * diff.abs();
                let prod = p[i] * diff;
                let e_prod = e_p[i] * diff.abs() + p[i] * e_diff + u * prod.abs();
                g[i] = g_up[i] + prod;
                e_g[i] = u * g_up[i].abs() + e_prod + u * g[i].abs();
            }
        }
    }
    let (g2, e2) = stage_transpose(&g, &e_g, (n, d, pixels), &ad);
    let (g1, e1) = stage_transpose(&g2, &e2, (n * d, h, w_out), &ah);
    let (_, e0) = stage_transpose(&g1, &e1, (n * d * h, w, 1), &aw);
    j.bound(
        "d_cost",
        Array4::from_shape_vec((n, d, h, w), e0)
            .expect("shape matches length")
            .into_dyn(),
    );
    j
}
