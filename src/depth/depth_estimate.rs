//! Depth estimates from a depth distribution: the global soft-argmin and the local
//! soft-argmin of supplementary Sec. 2.1, Eq. S4; spec page `spec/depth_loss.md`
//! (section "Depth estimates").
//!
//! ```text
//! P_w   = softmax_w(cost)                       (per pixel; exp(x_w − m) / Σ exp(x_j − m))
//! d̂     = Σ_w P_w · d(w)                        (global soft-argmin)
//! d̃     = Σ_{w=k−2}^{k+2} d(w) · P_w / Σ_{w'=k−2}^{k+2} P_w'     (local, Eq. S4)
//! ```
//!
//! The paper takes `k = argmax_w P_w` and leaves the first and last two levels open; the
//! authors' code instead picks the window of 5 consecutive levels whose probability sum
//! is largest. Both are a [`WindowRule`]; see the rule for ties and borders. The local
//! estimate is evaluated as one division `(Σ d(w) · P_w) / (Σ P_w)`, both sums over
//! the window in ascending `w` from +0.0.
//!
//! The global estimate is differentiable:
//! `∂d̂/∂cost_j = P_j · (d(j) − d̂)`; the backward evaluates
//! `d_cost_j = P_j · (g · d(j) − Σ_w P_w · g · d(w))` for cotangent `g` (softmax
//! backward applied to `g · d(w)`). The local estimate is evaluation only (upstream
//! computes it under `torch.no_grad()`), with no backward.
//!
//! Layouts: `cost` `(N, D, H, W)`; estimates `(N, H, W)`.

pub mod cases;
pub mod f32_model;
pub mod op;

use ndarray::{Array3, Array4, ArrayView3, ArrayView4};
use serde::{Deserialize, Serialize};

use crate::depth_bins::DepthBins;
use crate::depth_loss::full_resolution_bins;
use crate::profile::Profile;
use crate::tensor::{ensure_finite, ensure_shape};
use crate::{Error, Result};

/// The local window of Eq. S4 and of upstream (`liga_backbone.py`, `get_local_depth`,
/// `local_window = 5`).
pub const LOCAL_WINDOW: usize = 5;

/// How the local soft-argmin chooses its window.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WindowRule {
    /// Paper, Eq. S4: centred on `k = argmax_w P_w` (the lowest `w` on ties), covering
    /// `[k − h, k + h] ∩ [0, D − 1]` with `h = (window − 1) / 2`: truncated, not shifted,
    /// at the first and last levels. Needs an odd window.
    CentredOnArgmax,
    /// Upstream: the start `s ∈ [0, D − window]` maximising
    /// `Σ_{o=0}^{window−1} P_{s+o}` (summed with `o` ascending; the lowest `s` on ties,
    /// as `torch.max` returns the first maximal index); the window `[s, s + window − 1]`
    /// always lies inside. Needs `D >= window`.
    BestSum,
}

/// Parameters of the depth estimates.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DepthEstimateParams {
    /// Provenance only.
    pub profile: Profile,
    /// The levels `d(w)`.
    pub depth_bins: DepthBins,
    /// Number of levels in the local window (5 in both profiles).
    pub window: usize,
    /// How the window is placed.
    pub window_rule: WindowRule,
}

impl DepthEstimateParams {
    /// Paper: [`WindowRule::CentredOnArgmax`]; upstream: [`WindowRule::BestSum`]; both
    /// with window 5 over [`full_resolution_bins`].
    pub fn for_profile(profile: Profile) -> Self {
        DepthEstimateParams {
            profile,
            depth_bins: full_resolution_bins(profile),
            window: LOCAL_WINDOW,
            window_rule: match profile {
                Profile::Paper => WindowRule::CentredOnArgmax,
                Profile::Upstream => WindowRule::BestSum,
            },
        }
    }

    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        self.depth_bins.validate("depth_bins")?;
        if self.window == 0 {
            return Err(Error::param("window", "must be at least 1"));
        }
        match self.window_rule {
            WindowRule::CentredOnArgmax if self.window % 2 == 0 => Err(Error::param(
                "window",
                format!(
                    "a window centred on the argmax must be odd, got {}",
                    self.window
                ),
            )),
            WindowRule::BestSum if self.window > self.depth_bins.count => Err(Error::param(
                "window",
                format!(
                    "the best-sum window needs D >= window, got D = {} < {}",
                    self.depth_bins.count, self.window
                ),
            )),
            _ => Ok(()),
        }
    }
}

/// Softmax of one pixel's logits: `P_w = exp(x_w − m) / Σ_j exp(x_j − m)`, sums
/// ascending (as `torch.softmax`).
pub fn softmax(x: &[f64], p: &mut [f64]) {
    let mut m = x[0];
    for &v in &x[1..] {
        if v > m {
            m = v;
        }
    }
    let mut sum = 0.0;
    for (pw, &xw) in p.iter_mut().zip(x) {
        *pw = libm::exp(xw - m);
        sum += *pw;
    }
    for pw in p.iter_mut() {
        *pw /= sum;
    }
}

/// The first and last level `[lo, hi]` of the local window for probabilities `p`.
///
/// ```
/// use liga_ref::depth_estimate::{local_window, WindowRule};
/// let p = [0.5, 0.1, 0.1, 0.1, 0.1, 0.1];
/// assert_eq!(local_window(&p, 5, WindowRule::CentredOnArgmax), (0, 2));
/// assert_eq!(local_window(&p, 5, WindowRule::BestSum), (0, 4));
/// ```
pub fn local_window(p: &[f64], window: usize, rule: WindowRule) -> (usize, usize) {
    let d = p.len();
    match rule {
        WindowRule::CentredOnArgmax => {
            let mut k = 0;
            for w in 1..d {
                if p[w] > p[k] {
                    k = w;
                }
            }
            let h = (window - 1) / 2;
            (k.saturating_sub(h), (k + h).min(d - 1))
        }
        WindowRule::BestSum => {
            let window_sum = |s: usize| {
                let mut acc = 0.0;
                for &pw in &p[s..s + window] {
                    acc += pw;
                }
                acc
            };
            let mut best = 0;
            let mut best_sum = window_sum(0);
            for s in 1..=d - window {
                let sum = window_sum(s);
                if sum > best_sum {
                    best = s;
                    best_sum = sum;
                }
            }
            (best, best + window - 1)
        }
    }
}

/// The estimates at every pixel.
#[derive(Clone, Debug, PartialEq)]
pub struct DepthEstimates {
    /// `d̂`, the global soft-argmin, `(N, H, W)`.
    pub depth_global: Array3<f64>,
    /// `d̃`, the local soft-argmin, `(N, H, W)`.
    pub depth_local: Array3<f64>,
    /// The first level of each pixel's local window, `(N, H, W)` (integers as f64).
    pub window_start: Array3<f64>,
}

fn check_inputs(
    cost: &ArrayView4<f64>,
    params: &DepthEstimateParams,
) -> Result<(usize, usize, usize, usize)> {
    params.validate()?;
    let (n, d, h, w) = cost.dim();
    if n == 0 || h == 0 || w == 0 || d != params.depth_bins.count {
        return Err(Error::shape(
            "cost",
            format!(
                "(N, D, H, W) with N, H, W >= 1 and D = depth_bins.count = {}",
                params.depth_bins.count
            ),
            cost.shape(),
        ));
    }
    ensure_finite("cost", cost)?;
    Ok((n, d, h, w))
}

/// Global and local soft-argmin, forward.
///
/// * `cost` — logits over depth, `(N, D, H, W)`, finite.
///
/// ```
/// use liga_ref::depth_bins::DepthBins;
/// use liga_ref::depth_estimate::{forward, DepthEstimateParams, WindowRule};
/// use liga_ref::profile::Profile;
/// use ndarray::Array4;
/// let params = DepthEstimateParams {
///     profile: Profile::Upstream,
///     depth_bins: DepthBins { z_min: 0.0, v_d: 1.0, count: 5, offset: 0.5 },
///     window: 5,
///     window_rule: WindowRule::BestSum,
/// };
/// let cost = Array4::<f64>::zeros((1, 5, 1, 1)); // flat: both give the mean depth 2.5
/// let e = forward(cost.view(), &params).unwrap();
/// assert_eq!(e.depth_global[[0, 0, 0]], 2.5);
/// assert_eq!(e.depth_local[[0, 0, 0]], 2.5);
/// ```
pub fn forward(cost: ArrayView4<f64>, params: &DepthEstimateParams) -> Result<DepthEstimates> {
    let (n_batch, levels, height, width) = check_inputs(&cost, params)?;
    let depths = params.depth_bins.depths();
    let mut x = vec![0.0; levels];
    let mut p = vec![0.0; levels];
    let shape = (n_batch, height, width);
    let mut global = Array3::zeros(shape);
    let mut local = Array3::zeros(shape);
    let mut start = Array3::zeros(shape);
    for n in 0..n_batch {
        for v in 0..height {
            for u in 0..width {
                for (w, xw) in x.iter_mut().enumerate() {
                    *xw = cost[[n, w, v, u]];
                }
                softmax(&x, &mut p);
                let mut d_hat = 0.0;
                for (&pw, &dw) in p.iter().zip(&depths) {
                    d_hat += pw * dw;
                }
                let (lo, hi) = local_window(&p, params.window, params.window_rule);
                let mut num = 0.0;
                let mut den = 0.0;
                for w in lo..=hi {
                    num += depths[w] * p[w];
                    den += p[w];
                }
                global[[n, v, u]] = d_hat;
                local[[n, v, u]] = num / den;
                start[[n, v, u]] = lo as f64;
            }
        }
    }
    Ok(DepthEstimates {
        depth_global: global,
        depth_local: local,
        window_start: start,
    })
}

/// Global soft-argmin, backward: `d_cost` `(N, D, H, W)` from `d_depth_global`
/// `(N, H, W)`, fresh. Same arguments as [`forward`], then the cotangent.
///
/// Per pixel: `a_w = g · d(w)`, `A = Σ_w P_w · a_w`, `d_cost_w = P_w · (a_w − A)`.
pub fn backward(
    cost: ArrayView4<f64>,
    params: &DepthEstimateParams,
    d_depth_global: ArrayView3<f64>,
) -> Result<Array4<f64>> {
    let (n_batch, levels, height, width) = check_inputs(&cost, params)?;
    ensure_shape(
        "d_depth_global",
        &d_depth_global,
        &[n_batch, height, width],
        "(N, H, W)",
    )?;
    ensure_finite("d_depth_global", &d_depth_global)?;
    let depths = params.depth_bins.depths();
    let mut x = vec![0.0; levels];
    let mut p = vec![0.0; levels];
    let mut d_cost = Array4::zeros((n_batch, levels, height, width));
    for n in 0..n_batch {
        for v in 0..height {
            for u in 0..width {
                for (w, xw) in x.iter_mut().enumerate() {
                    *xw = cost[[n, w, v, u]];
                }
                softmax(&x, &mut p);
                let g = d_depth_global[[n, v, u]];
                let mut total = 0.0;
                for (&pw, &dw) in p.iter().zip(&depths) {
                    total += pw * (g * dw);
                }
                for w in 0..levels {
                    d_cost[[n, w, v, u]] = p[w] * (g * depths[w] - total);
                }
            }
        }
    }
    Ok(d_cost)
}
