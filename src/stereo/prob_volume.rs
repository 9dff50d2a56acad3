//! The depth probability volume P_st that Eq. 2 samples — paper Sec. 3.1 and
//! supplementary Table 1 (`st_prob` → "Upsample 4×; Softmax"); spec page
//! `spec/voxel_resample.md`, "The probability volume".
//!
//! ```text
//! c̃ = Upsample_trilinear(cost; scale s, align_corners = True)     (N, s_d·D, s_h·H, s_w·W)
//! P_st[n, w, y, x] = exp(c̃[n, w, y, x] − m) / Σ_w' exp(c̃[n, w', y, x] − m),
//!                    m = max_w' c̃[n, w', y, x]
//! ```
//!
//! The paper does not say how it upsamples; the authors' code (`liga_backbone.py`,
//! `build_depth_pred_module` and `pred_depth`) uses `nn.Upsample(scale_factor=4,
//! mode="trilinear", align_corners=True)` on the single-channel cost and a softmax over
//! depth: both profiles follow it.
//!
//! Upsampling, per axis, as ATen computes it: `scale = (in − 1)/(out − 1)` (0 when
//! `out = 1`), source index `x = scale · o`, `i₀ = min(floor(x), in − 1)`,
//! `i₁ = min(i₀ + 1, in − 1)`, `λ = x − i₀` clamped to [0, 1], weights `1 − λ` and `λ`.
//! The three axes nest with depth outermost and width innermost:
//! `c̃ = Σ_a w_a (Σ_b w_b (Σ_c w_c cost[a, b, c]))`, each sum `t₀·w₀ + t₁·w₁` (this
//! oracle's association; another nesting differs in the last bits, within the
//! tolerance). This module evaluates the nest stage by stage (width, then height, then
//! depth), which gives the same bits as the nest.
//!
//! Layouts: `cost` `(N, D, H, W)`; `upsampled_cost`, `depth_probability`
//! `(N, s_d·D, s_h·H, s_w·W)`.

pub mod cases;
pub mod f32_model;
pub mod op;

use ndarray::{Array4, ArrayView4};
use serde::{Deserialize, Serialize};

use crate::profile::Profile;
use crate::tensor::{ensure_finite, ensure_shape};
use crate::{Error, Result};

/// Parameters of the probability volume.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProbVolumeParams {
    /// Provenance only.
    pub profile: Profile,
    /// Upsampling factors `(s_d, s_h, s_w)`, each >= 1.
    pub scale: [usize; 3],
}

impl ProbVolumeParams {
    /// Both profiles: factor 4 on every axis (`downsample_disp = 4`; Table 1).
    pub fn for_profile(profile: Profile) -> Self {
        ProbVolumeParams {
            profile,
            scale: [4, 4, 4],
        }
    }

    /// Checks the factors.
    pub fn validate(&self) -> Result<()> {
        for (a, &s) in self.scale.iter().enumerate() {
            if s == 0 {
                return Err(Error::param(format!("scale[{a}]"), "must be at least 1"));
            }
        }
        Ok(())
    }
}

/// The two source nodes and weights of one output index along one axis.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LinearTap {
    /// `i₀`.
    pub i0: usize,
    /// `i₁ = min(i₀ + 1, in − 1)`.
    pub i1: usize,
    /// `1 − λ`.
    pub w0: f64,
    /// `λ`.
    pub w1: f64,
}

/// The taps of every output index for an axis upsampled from `input` to `output` nodes
/// with `align_corners = True`.
///
/// ```
/// use liga_ref::prob_volume::align_corners_taps;
/// let t = align_corners_taps(2, 4); // sources 0, 1/3, 2/3, 1
/// assert_eq!((t[0].i0, t[0].w1), (0, 0.0));
/// assert_eq!((t[3].i0, t[3].i1, t[3].w0), (1, 1, 1.0));
/// ```
pub fn align_corners_taps(input: usize, output: usize) -> Vec<LinearTap> {
    let scale = if output > 1 {
        (input as f64 - 1.0) / (output as f64 - 1.0)
    } else {
        0.0
    };
    (0..output)
        .map(|o| {
            let x = scale * o as f64;
            let i0 = (x.floor() as usize).min(input - 1);
            let i1 = (i0 + 1).min(input - 1);
            let lambda = (x - i0 as f64).clamp(0.0, 1.0);
            LinearTap {
                i0,
                i1,
                w0: 1.0 - lambda,
                w1: lambda,
            }
        })
        .collect()
}

/// Upsamples rows of length `len` (`rows` of them, contiguous) along their last axis.
fn upsample_last(src: &[f64], rows: usize, taps: &[LinearTap], len: usize) -> Vec<f64> {
    let out_len = taps.len();
    let mut out = vec![0.0; rows * out_len];
    for r in 0..rows {
        let s = &src[r * len..(r + 1) * len];
        for (dst, t) in out[r * out_len..(r + 1) * out_len].iter_mut().zip(taps) {
            *dst = s[t.i0] * t.w0 + s[t.i1] * t.w1;
        }
    }
    out
}

/// Upsamples a `(outer, len, inner)` array along its middle axis.
fn upsample_middle(
    src: &[f64],
    outer: usize,
    len: usize,
    inner: usize,
    taps: &[LinearTap],
) -> Vec<f64> {
    let out_len = taps.len();
    let mut out = vec![0.0; outer * out_len * inner];
    for a in 0..outer {
        for (o, t) in taps.iter().enumerate() {
            let s0 = &src[(a * len + t.i0) * inner..][..inner];
            let s1 = &src[(a * len + t.i1) * inner..][..inner];
            let dst = &mut out[(a * out_len + o) * inner..][..inner];
            for ((d, &x0), &x1) in dst.iter_mut().zip(s0).zip(s1) {
                *d = x0 * t.w0 + x1 * t.w1;
            }
        }
    }
    out
}

/// The transpose of [`upsample_middle`]: `(outer, out_len, inner)` → `(outer, len, inner)`,
/// contributions added in output-index order, tap `i₀` before `i₁`.
fn upsample_middle_transpose(
    g: &[f64],
    outer: usize,
    len: usize,
    inner: usize,
    taps: &[LinearTap],
) -> Vec<f64> {
    let out_len = taps.len();
    let mut d = vec![0.0; outer * len * inner];
    for a in 0..outer {
        for (o, t) in taps.iter().enumerate() {
            let src = &g[(a * out_len + o) * inner..][..inner];
            for (c, &x) in src.iter().enumerate() {
                d[(a * len + t.i0) * inner + c] += x * t.w0;
                d[(a * len + t.i1) * inner + c] += x * t.w1;
            }
        }
    }
    d
}

/// The outputs of [`forward`].
#[derive(Clone, Debug, PartialEq)]
pub struct ProbVolumeOutput {
    /// `c̃`, `(N, s_d·D, s_h·H, s_w·W)`.
    pub upsampled_cost: Array4<f64>,
    /// `P_st`, same shape; sums to 1 over axis 1 up to rounding.
    pub depth_probability: Array4<f64>,
}

fn check(cost: &ArrayView4<f64>, params: &ProbVolumeParams) -> Result<[usize; 4]> {
    params.validate()?;
    let (n, d, h, w) = cost.dim();
    if [n, d, h, w].contains(&0) {
        return Err(Error::shape(
            "cost",
            "(N, D, H, W) with every extent >= 1",
            cost.shape(),
        ));
    }
    ensure_finite("cost", cost)?;
    let [sd, sh, sw] = params.scale;
    Ok([n, d * sd, h * sh, w * sw])
}

/// Upsampling then softmax over depth, forward.
///
/// * `cost` — the low-resolution single-channel cost, `(N, D, H, W)`, finite.
///
/// ```
/// use liga_ref::prob_volume::{forward, ProbVolumeParams};
/// use liga_ref::profile::Profile;
/// use ndarray::Array4;
/// let params = ProbVolumeParams { profile: Profile::Upstream, scale: [2, 1, 1] };
/// let cost = Array4::from_shape_vec((1, 2, 1, 1), vec![0.0, 3.0]).unwrap();
/// let out = forward(cost.view(), &params).unwrap();
/// // Depth 2 → 4 with align_corners: sources 0, 1/3, 2/3, 1 → costs 0, 1, 2, 3.
/// assert_eq!(out.upsampled_cost.as_slice().unwrap(), &[0.0, 1.0, 2.0, 3.0]);
/// let total: f64 = out.depth_probability.iter().sum();
/// assert!((total - 1.0).abs() < 1e-15);
/// ```
pub fn forward(cost: ArrayView4<f64>, params: &ProbVolumeParams) -> Result<ProbVolumeOutput> {
    let [n, d_out, h_out, w_out] = check(&cost, params)?;
    let (_, d, h, w) = cost.dim();
    let cost = cost.as_standard_layout();
    let src = cost.as_slice().expect("standard layout");
    let (td, th, tw) = (
        align_corners_taps(d, d_out),
        align_corners_taps(h, h_out),
        align_corners_taps(w, w_out),
    );
    // Width (innermost of the nest), then height, then depth.
    let t1 = upsample_last(src, n * d * h, &tw, w);
    let t2 = upsample_middle(&t1, n * d, h, w_out, &th);
    let up = upsample_middle(&t2, n, d, h_out * w_out, &td);
    let prob = softmax_depth(&up, n, d_out, h_out * w_out);
    let shape = (n, d_out, h_out, w_out);
    Ok(ProbVolumeOutput {
        upsampled_cost: Array4::from_shape_vec(shape, up).expect("shape matches length"),
        depth_probability: Array4::from_shape_vec(shape, prob).expect("shape matches length"),
    })
}

/// Softmax over the middle axis of `(n, depth, pixels)`: per pixel, `m = max`, then
/// `e_w = exp(x_w − m)` (libm), `s = Σ_w e_w` (w ascending), `p_w = e_w / s`.
pub fn softmax_depth(x: &[f64], n: usize, depth: usize, pixels: usize) -> Vec<f64> {
    let mut p = vec![0.0; x.len()];
    let mut m = vec![0.0; pixels];
    let mut s = vec![0.0; pixels];
    for b in 0..n {
        let xb = &x[b * depth * pixels..(b + 1) * depth * pixels];
        let pb = &mut p[b * depth * pixels..(b + 1) * depth * pixels];
        m.copy_from_slice(&xb[..pixels]);
        for w in 1..depth {
            for (mi, &xi) in m.iter_mut().zip(&xb[w * pixels..(w + 1) * pixels]) {
                *mi = mi.max(xi);
            }
        }
        s.fill(0.0);
        for w in 0..depth {
            let plane = w * pixels..(w + 1) * pixels;
            for ((e, &xi), (&mi, si)) in pb[plane.clone()]
                .iter_mut()
                .zip(&xb[plane])
                .zip(m.iter().zip(s.iter_mut()))
            {
                *e = libm::exp(xi - mi);
                *si += *e;
            }
        }
        for w in 0..depth {
            for (e, &si) in pb[w * pixels..(w + 1) * pixels].iter_mut().zip(&s) {
                *e /= si;
            }
        }
    }
    p
}

/// Upsampling then softmax, backward. Same argument as [`forward`], then the cotangents
/// `d_upsampled_cost` and `d_depth_probability`, both `(N, s_d·D, s_h·H, s_w·W)`.
/// Returns a fresh `d_cost` `(N, D, H, W)`.
///
/// Softmax: `d_c̃_w = d_up_w + p_w · (g_w − Σ_w' p_w' g_w')` (sum over w' ascending).
/// Upsampling: the transpose of each stage in reverse order (depth, height, width).
pub fn backward(
    cost: ArrayView4<f64>,
    params: &ProbVolumeParams,
    d_upsampled_cost: ArrayView4<f64>,
    d_depth_probability: ArrayView4<f64>,
) -> Result<Array4<f64>> {
    let [n, d_out, h_out, w_out] = check(&cost, params)?;
    let layout = "(N, s_d·D, s_h·H, s_w·W)";
    ensure_shape(
        "d_upsampled_cost",
        &d_upsampled_cost,
        &[n, d_out, h_out, w_out],
        layout,
    )?;
    ensure_shape(
        "d_depth_probability",
        &d_depth_probability,
        &[n, d_out, h_out, w_out],
        layout,
    )?;
    ensure_finite("d_upsampled_cost", &d_upsampled_cost)?;
    ensure_finite("d_depth_probability", &d_depth_probability)?;
    let (_, d, h, w) = cost.dim();
    let out = forward(cost, params)?;
    let p = out.depth_probability.as_slice().expect("standard layout");
    let g_up = d_upsampled_cost.as_standard_layout();
    let g_p = d_depth_probability.as_standard_layout();
    let g_up = g_up.as_slice().expect("standard layout");
    let g_p = g_p.as_slice().expect("standard layout");
    let pixels = h_out * w_out;
    let mut g = vec![0.0; g_up.len()];
    let mut dot = vec![0.0; pixels];
    for b in 0..n {
        let base = b * d_out * pixels;
        dot.fill(0.0);
        for wl in 0..d_out {
            let at = base + wl * pixels;
            for (k, acc) in dot.iter_mut().enumerate() {
                *acc += p[at + k] * g_p[at + k];
            }
        }
        for wl in 0..d_out {
            let at = base + wl * pixels;
            for k in 0..pixels {
                g[at + k] = g_up[at + k] + p[at + k] * (g_p[at + k] - dot[k]);
            }
        }
    }
    let (td, th, tw) = (
        align_corners_taps(d, d_out),
        align_corners_taps(h, h_out),
        align_corners_taps(w, w_out),
    );
    let g2 = upsample_middle_transpose(&g, n, d, pixels, &td);
    let g1 = upsample_middle_transpose(&g2, n * d, h, w_out, &th);
    // Width stage transpose: rows of w_out → rows of w.
    let rows = n * d * h;
    let mut d_cost = vec![0.0; rows * w];
    for r in 0..rows {
        let src = &g1[r * w_out..(r + 1) * w_out];
        let dst = &mut d_cost[r * w..(r + 1) * w];
        for (t, &x) in tw.iter().zip(src) {
            dst[t.i0] += x * t.w0;
            dst[t.i1] += x * t.w1;
        }
    }
    Ok(Array4::from_shape_vec((n, d, h, w), d_cost).expect("shape matches length"))
}
