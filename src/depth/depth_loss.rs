//! The uni-modal depth loss — paper Sec. 3.4, Eq. 6, and its variants from supplementary
//! Sec. 2.1, Eq. S3 and Table 4; spec page `spec/depth_loss.md`.
//!
//! ```text
//! L_depth = (1 / N_gt) Σ_{(u,v) valid} Σ_w [ −p*_w · log P_st(u, v, w) ]           (S3)
//! p*_w    = max(1 − |d* − d(w)| / v_d, 0)                        (bilinear, Eq. 6)
//! P_st(u, v, :) = softmax over w of the cost (logits) at pixel (u, v)
//! ```
//!
//! `d*` is the ground-truth depth at the pixel, `d(w)` the depth of level `w`
//! ([`crate::depth_bins`]), and a pixel is *valid* when `valid_min < d* < valid_max`
//! (strict; `d* = 0` means "no LiDAR point" and is never valid). `N_gt` is the number of
//! valid pixels over the whole batch. The target `p*` is one of the [`Target`] variants.
//!
//! Evaluation order, per pixel, fixed (sums run over `w` ascending from +0.0):
//!
//! ```text
//! m      = max_w x_w                 (x = cost[n, :, v, u])
//! z_w    = x_w − m
//! S      = Σ_w exp(z_w)
//! logP_w = z_w − log(S)
//! ℓ      = −(Σ_w p*_w · logP_w)
//! L      = (Σ_{valid pixels, (n, v, u) row-major} ℓ) / N_gt
//! ```
//!
//! Backward (the cost only; the target is a constant), in the order PyTorch's autograd
//! evaluates the same graph:
//!
//! ```text
//! c        = d_loss / N_gt
//! g_w      = (−c) · p*_w                 (∂L/∂logP_w)
//! G        = Σ_w g_w
//! d_cost_w = g_w − exp(logP_w) · G      (log-softmax backward)
//! ```
//!
//! so `d_cost_w = c · (Σ p* · P_w − p*_w)`; invalid pixels get exactly +0.0. With no
//! valid pixel, `L = +0.0` and `d_cost = 0` ([`EMPTY_LOSS`]).
//!
//! Layouts: `cost` `(N, D, H, W)`; `depth_gt` `(N, H, W)`; the loss is a scalar.
//! `exp` and `log` are `libm::exp` and `libm::log`.

pub mod cases;
pub mod f32_model;
pub mod op;

use ndarray::{Array4, ArrayView3, ArrayView4};
use serde::{Deserialize, Serialize};

use crate::depth_bins::DepthBins;
use crate::profile::Profile;
use crate::tensor::{ensure_finite, ensure_shape};
use crate::{Error, Result};

/// The loss when no pixel is valid. Upstream (`depth_loss_head.py`, `get_loss`) returns
/// `depth_preds.mean() * 0.0`, which is +0.0 for the positive soft-argmin depths it
/// averages and has a zero gradient; the oracle returns +0.0 and a zero `d_cost`.
pub const EMPTY_LOSS: f64 = 0.0;

/// Upstream's threshold of the hard-assigned target: a bilinear weight `>= 0.5` becomes
/// 1, anything smaller 0 (`depth_loss_head.py`, `loss_type == "hard_ce"`).
pub const HARD_THRESHOLD: f64 = 0.5;

/// Upstream's clamp of the target sum: Gaussian and Laplacian weights are divided by
/// `max(Σ_w p_w, 1)` (`depth_loss_head.py`, `torch.clamp(..., min=1.0)`).
pub const CLAMP_SUM_MIN: f64 = 1.0;

/// Default valid range, metres: the detection range along the optical axis in both
/// profiles (paper Sec. 4.1: Z in [2, 59.6]; upstream `POINT_CLOUD_RANGE` x in
/// [2, 59.6], used as `min_depth`, `max_depth` in `depth_loss_head.py`).
pub const DEFAULT_VALID_RANGE: (f64, f64) = (2.0, 59.6);

/// How the hard-assigned target picks its bins.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HardRule {
    /// Paper (supplementary Sec. 2.1): `p_w = 1` for the one level `d(w)` closest to
    /// `d*`, 0 elsewhere; at an exact tie the lower `w` wins. Always sums to 1.
    Nearest,
    /// Upstream: the bilinear weight thresholded, `p_w = 1` if
    /// `1 − min(|d* − d(w)| / v_d, 1) >= 0.5`. Exactly halfway between two levels both
    /// get 1 (sum 2); more than half an interval outside the levels none does (sum 0).
    Threshold,
}

/// The smallest σ or λ, metres (`spec/depth_loss.md`, "Parameter domains").
pub const MIN_TARGET_WIDTH: f64 = 1e-6;

/// How the Gaussian and Laplacian weights `e_w` are turned into `p*_w`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Normalisation {
    /// Paper ("p_w ∝ exp(...)"): `p_w = e_w / Σ e`. Evaluated stably: the exponents are
    /// shifted by their maximum before `exp`, so `Σ e >= 1` and nothing underflows to
    /// 0/0. Always sums to 1 (up to rounding).
    Sum,
    /// Upstream: `p_w = e_w / max(Σ e, 1)` with the unshifted `e_w`; sums to
    /// `min(Σ e, 1)`.
    ClampedSum,
}

/// The target distribution `p*` over depth levels.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Target {
    /// Eq. 6: `p_w = max(1 − |d* − d(w)| / v_d, 0)`, not normalised, in both profiles
    /// (upstream `ce`). Sums to 1 when `d*` lies between two levels, to less outside.
    Bilinear,
    /// Table 4 "Hard-assigned" (upstream `hard_ce`).
    HardAssigned {
        /// Which reading.
        rule: HardRule,
    },
    /// Table 4 "Gaussian σ" (upstream `gaussian_<σ>`):
    /// `e_w = exp(−0.5 · |d* − d(w)|² / σ²)`, evaluated as `(−0.5 · (t · t)) / (σ · σ)`.
    Gaussian {
        /// σ, metres, > 0.
        sigma: f64,
        /// Which normalisation.
        normalisation: Normalisation,
    },
    /// Table 4 "Laplacian λ" (upstream `laplacian_<λ>`): `e_w = exp(−|d* − d(w)| / λ)`,
    /// evaluated as `(−t) / λ`.
    Laplacian {
        /// λ, metres, > 0.
        lambda: f64,
        /// Which normalisation.
        normalisation: Normalisation,
    },
}

impl Target {
    /// The hard-assigned target as `profile` reads it.
    pub fn hard_assigned(profile: Profile) -> Self {
        Target::HardAssigned {
            rule: match profile {
                Profile::Paper => HardRule::Nearest,
                Profile::Upstream => HardRule::Threshold,
            },
        }
    }

    /// The Gaussian target with `sigma`, normalised as `profile` reads it.
    pub fn gaussian(profile: Profile, sigma: f64) -> Self {
        Target::Gaussian {
            sigma,
            normalisation: Normalisation::for_profile(profile),
        }
    }

    /// The Laplacian target with `lambda`, normalised as `profile` reads it.
    pub fn laplacian(profile: Profile, lambda: f64) -> Self {
        Target::Laplacian {
            lambda,
            normalisation: Normalisation::for_profile(profile),
        }
    }

    /// Checks σ or λ.
    pub fn validate(&self) -> Result<()> {
        let (name, value) = match *self {
            Target::Gaussian { sigma, .. } => ("target.sigma", sigma),
            Target::Laplacian { lambda, .. } => ("target.lambda", lambda),
            _ => return Ok(()),
        };
        // A width in metres: from a micrometre (so that the exponents |d* − d(w)|² / σ²
        // of depth levels within a million metres stay finite) to a million metres.
        crate::domain::closed(name, value, MIN_TARGET_WIDTH, crate::domain::MAX_EXTENT)
    }
}

impl Normalisation {
    /// Paper: [`Normalisation::Sum`]; upstream: [`Normalisation::ClampedSum`].
    pub fn for_profile(profile: Profile) -> Self {
        match profile {
            Profile::Paper => Normalisation::Sum,
            Profile::Upstream => Normalisation::ClampedSum,
        }
    }
}

/// Parameters of the depth loss.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DepthLossParams {
    /// The profile these values were taken from (provenance only).
    pub profile: Profile,
    /// The levels `d(w)` of the cost's depth axis.
    pub depth_bins: DepthBins,
    /// A pixel is valid when `valid_min < d* < valid_max`.
    pub valid_min: f64,
    /// See `valid_min`.
    pub valid_max: f64,
    /// The target distribution.
    pub target: Target,
}

/// The depth levels of the supervised cost at the paper's size: 288 levels over
/// [2 m, 59.6 m], interval 0.2 m. Upstream supervises the cost after its 4× trilinear
/// upsampling (`liga_backbone.py`, `build_depth_pred_module`, `prepare_depth`:
/// `self.depth[i] = (i + 0.5) · interval + CV_DEPTH_MIN`); the paper's
/// `d(w) = w · v_d + z_min` has offset 0.
pub fn full_resolution_bins(profile: Profile) -> DepthBins {
    DepthBins {
        z_min: 2.0,
        v_d: 0.2,
        count: 288,
        offset: match profile {
            Profile::Paper => 0.0,
            Profile::Upstream => 0.5,
        },
    }
}

impl DepthLossParams {
    /// Each profile's defaults: [`full_resolution_bins`], the valid range
    /// [`DEFAULT_VALID_RANGE`], and the bilinear target of Eq. 6 (the final model's
    /// `ce` loss). Swap `target` for the other variants (see [`Target::hard_assigned`],
    /// [`Target::gaussian`], [`Target::laplacian`]).
    pub fn for_profile(profile: Profile) -> Self {
        DepthLossParams {
            profile,
            depth_bins: full_resolution_bins(profile),
            valid_min: DEFAULT_VALID_RANGE.0,
            valid_max: DEFAULT_VALID_RANGE.1,
            target: Target::Bilinear,
        }
    }

    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        self.depth_bins.validate("depth_bins")?;
        if !(self.valid_min.is_finite()
            && self.valid_max.is_finite()
            && self.valid_min < self.valid_max)
        {
            return Err(Error::param(
                "valid_min",
                format!(
                    "need finite valid_min < valid_max, got {:?} and {:?}",
                    self.valid_min, self.valid_max
                ),
            ));
        }
        self.target.validate()
    }

    /// Whether a ground-truth depth is supervised: `valid_min < d* < valid_max`.
    pub fn is_valid(&self, d_star: f64) -> bool {
        d_star > self.valid_min && d_star < self.valid_max
    }
}

/// Writes the target `p*_w` for ground-truth depth `d_star` into `p_star` (length `D`).
///
/// `t_w = |d(w) − d*|` throughout. See [`Target`] for each variant's formula.
///
/// ```
/// use liga_ref::depth_bins::DepthBins;
/// use liga_ref::depth_loss::{target_distribution, Target};
/// let bins = DepthBins { z_min: 2.0, v_d: 0.5, count: 4, offset: 0.0 };
/// let mut p = [0.0; 4];
/// target_distribution(&Target::Bilinear, &bins, 2.75, &mut p); // between d(1) and d(2)
/// assert_eq!(p, [0.0, 0.5, 0.5, 0.0]);
/// ```
pub fn target_distribution(target: &Target, bins: &DepthBins, d_star: f64, p_star: &mut [f64]) {
    debug_assert_eq!(p_star.len(), bins.count);
    let t = |w: usize| (bins.depth(w) - d_star).abs();
    let bilinear = |w: usize| 1.0 - (t(w) / bins.v_d).min(1.0);
    match *target {
        Target::Bilinear => {
            for (w, p) in p_star.iter_mut().enumerate() {
                *p = bilinear(w);
            }
        }
        Target::HardAssigned {
            rule: HardRule::Threshold,
        } => {
            for (w, p) in p_star.iter_mut().enumerate() {
                *p = if bilinear(w) >= HARD_THRESHOLD {
                    1.0
                } else {
                    0.0
                };
            }
        }
        Target::HardAssigned {
            rule: HardRule::Nearest,
        } => {
            let mut best = 0;
            for w in 1..bins.count {
                if t(w) < t(best) {
                    best = w;
                }
            }
            for (w, p) in p_star.iter_mut().enumerate() {
                *p = if w == best { 1.0 } else { 0.0 };
            }
        }
        Target::Gaussian {
            sigma,
            normalisation,
        } => {
            for (w, p) in p_star.iter_mut().enumerate() {
                let tw = t(w);
                *p = (-0.5 * (tw * tw)) / (sigma * sigma);
            }
            normalise_exponents(p_star, normalisation);
        }
        Target::Laplacian {
            lambda,
            normalisation,
        } => {
            for (w, p) in p_star.iter_mut().enumerate() {
                *p = (-t(w)) / lambda;
            }
            normalise_exponents(p_star, normalisation);
        }
    }
}

/// Turns exponents `a_w` (in place) into `p_w = exp(a_w) / norm`.
fn normalise_exponents(a: &mut [f64], normalisation: Normalisation) {
    match normalisation {
        Normalisation::Sum => {
            let m = max_value(a);
            let mut sum = 0.0;
            for v in a.iter_mut() {
                *v = libm::exp(*v - m);
                sum += *v;
            }
            for v in a.iter_mut() {
                *v /= sum;
            }
        }
        Normalisation::ClampedSum => {
            let mut sum = 0.0;
            for v in a.iter_mut() {
                *v = libm::exp(*v);
                sum += *v;
            }
            let norm = sum.max(CLAMP_SUM_MIN);
            for v in a.iter_mut() {
                *v /= norm;
            }
        }
    }
}

/// The first maximum of a non-empty slice by an ascending scan with `>` (the value
/// only is used, so ties do not matter).
fn max_value(x: &[f64]) -> f64 {
    let mut m = x[0];
    for &v in &x[1..] {
        if v > m {
            m = v;
        }
    }
    m
}

/// Log-softmax of one pixel's logits, forward: `log_p_w = (x_w − m) − log Σ exp(x_j − m)`
/// with `m = max x`, sums ascending. Errors if some `x_w − m` is not finite (logits more
/// than ~1.8e308 apart), naming bin `w`.
///
/// ```
/// use liga_ref::depth_loss::log_softmax_forward;
/// let mut lp = [0.0; 2];
/// log_softmax_forward(&[1000.0, -1000.0], &mut lp).unwrap();
/// assert_eq!(lp, [0.0, -2000.0]);
/// ```
pub fn log_softmax_forward(x: &[f64], log_p: &mut [f64]) -> std::result::Result<(), usize> {
    let m = max_value(x);
    let mut sum = 0.0;
    for (w, (&xw, lp)) in x.iter().zip(log_p.iter_mut()).enumerate() {
        let z = xw - m;
        if !z.is_finite() {
            return Err(w);
        }
        *lp = z;
        sum += libm::exp(z);
    }
    let lse = libm::log(sum);
    for lp in log_p.iter_mut() {
        *lp -= lse;
    }
    Ok(())
}

/// Log-softmax backward for one pixel: `d_x_j = g_j − exp(log_p_j) · Σ_w g_w`, the
/// sum ascending. Same order as [`log_softmax_forward`]'s output, then `d_log_p`.
pub fn log_softmax_backward(log_p: &[f64], d_log_p: &[f64], d_x: &mut [f64]) {
    let mut total = 0.0;
    for &g in d_log_p {
        total += g;
    }
    for ((dx, &lp), &g) in d_x.iter_mut().zip(log_p).zip(d_log_p) {
        *dx = g - libm::exp(lp) * total;
    }
}

/// Checks the inputs and returns `(N, D, H, W)`.
fn check_inputs(
    cost: &ArrayView4<f64>,
    depth_gt: &ArrayView3<f64>,
    params: &DepthLossParams,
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
    ensure_shape("depth_gt", depth_gt, &[n, h, w], "(N, H, W) of cost")?;
    ensure_finite("cost", cost)?;
    ensure_finite("depth_gt", depth_gt)?;
    Ok((n, d, h, w))
}

/// The loss and its normaliser.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DepthLoss {
    /// `L_depth`, a scalar.
    pub loss: f64,
    /// `N_gt`, the number of valid pixels.
    pub num_valid: usize,
}

/// The per-element intermediates of the forward, for fixtures and debugging.
#[derive(Clone, Debug, PartialEq)]
pub struct DepthLossIntermediates {
    /// `p*`, `(N, D, H, W)`; exactly 0 at invalid pixels.
    pub target: Array4<f64>,
    /// `log P_st`, `(N, D, H, W)`, at every pixel (valid or not).
    pub log_prob: Array4<f64>,
}

/// The log-softmax of a batch of pixels of one image row, walking the depth axis in
/// memory order: `x_w` of pixel `k` is `cost[base + w · plane + us[k]]`, so for each level
/// `w` the pixels are read along the contiguous row. Per pixel the operations and their
/// order are exactly those of [`log_softmax_forward`] (`m` by an ascending scan with `>`,
/// `S` ascending from +0.0, `log P_w = (x_w − m) − log S`), so the bits are the same as
/// gathering each pixel's logits first.
struct RowSoftmax {
    /// `m` per pixel.
    max: Vec<f64>,
    /// `min_w x_w` per pixel (for the finiteness check).
    min: Vec<f64>,
    /// `log S` per pixel.
    lse: Vec<f64>,
}

impl RowSoftmax {
    fn new(capacity: usize) -> Self {
        RowSoftmax {
            max: Vec::with_capacity(capacity),
            min: Vec::with_capacity(capacity),
            lse: Vec::with_capacity(capacity),
        }
    }

    /// Computes `m` and `log S` for the pixels `us` of the row starting at `base`. Errors
    /// at the first pixel (in `us` order) whose `x_w − m` is
    /// not finite, naming its first such level (as [`log_softmax_forward`] would, pixel by
    /// pixel); `at(k)` gives pixel `k`'s `[n, v, u]`.
    fn compute(
        &mut self,
        x_all: &[f64],
        base: usize,
        plane: usize,
        levels: usize,
        us: &[usize],
        at: impl Fn(usize) -> [usize; 3],
    ) -> Result<()> {
        let (m, lo, lse) = (&mut self.max, &mut self.min, &mut self.lse);
        m.clear();
        m.extend(us.iter().map(|&u| x_all[base + u]));
        lo.clear();
        lo.extend_from_slice(m);
        for w in 1..levels {
            let row = &x_all[base + w * plane..];
            for ((mk, lk), &u) in m.iter_mut().zip(lo.iter_mut()).zip(us) {
                let v = row[u];
                // `m` as the ascending scan with `>` takes it (a select, not a branch).
                *mk = if v > *mk { v } else { *mk };
                *lk = if v < *lk { v } else { *lk };
            }
        }
        // Rounding is monotone, so every x_w − m lies in [min_w x_w − m, 0]: it is
        // finite at every level if and only if it is finite at the smallest logit. Only
        // then is the per-level scan for the first non-finite x_w − m needed.
        if let Some(k) = (0..us.len()).find(|&k| !(lo[k] - m[k]).is_finite()) {
            let u = us[k];
            let w = (0..levels)
                .find(|&w| !(x_all[base + w * plane + u] - m[k]).is_finite())
                .expect("the smallest logit's difference is not finite");
            let [n, v, u] = at(k);
            return Err(Error::NonFinite {
                tensor: "cost − max over depth (logits too far apart)".to_string(),
                index: vec![n, w, v, u],
                value: f64::NEG_INFINITY,
            });
        }
        // S = Σ_w exp(x_w − m), ascending from +0.0.
        lse.clear();
        lse.resize(us.len(), 0.0);
        for w in 0..levels {
            let row = &x_all[base + w * plane..];
            for ((sum, &mk), &u) in lse.iter_mut().zip(m.iter()).zip(us) {
                *sum += libm::exp(row[u] - mk);
            }
        }
        for sum in lse.iter_mut() {
            *sum = libm::log(*sum);
        }
        Ok(())
    }

    /// Keeps the pixels at positions `keep` (ascending), in that order.
    fn retain(&mut self, keep: &[usize]) {
        for (j, &k) in keep.iter().enumerate() {
            self.max[j] = self.max[k];
            self.lse[j] = self.lse[k];
        }
        self.max.truncate(keep.len());
        self.lse.truncate(keep.len());
    }

    /// `log P_w` of pixel `k` (at row position `u`), as [`log_softmax_forward`] computes it.
    fn log_p(&self, x_all: &[f64], base: usize, plane: usize, w: usize, k: usize, u: usize) -> f64 {
        (x_all[base + w * plane + u] - self.max[k]) - self.lse[k]
    }
}

/// The targets `p*` of the valid pixels of one row, level-major: `p_t[w · len + j]` for
/// the `j`-th of the `len = d_stars.len()` pixels; `p` is scratch of length `levels`.
fn row_targets(
    params: &DepthLossParams,
    d_stars: &[f64],
    levels: usize,
    p: &mut [f64],
    p_t: &mut Vec<f64>,
) {
    let len = d_stars.len();
    p_t.clear();
    p_t.resize(levels * len, 0.0);
    for (j, &d_star) in d_stars.iter().enumerate() {
        target_distribution(&params.target, &params.depth_bins, d_star, p);
        for (w, &pw) in p.iter().enumerate() {
            p_t[w * len + j] = pw;
        }
    }
}

/// Eq. 6 / S3, forward.
///
/// * `cost` — logits over depth, `(N, D, H, W)`, finite, `D = depth_bins.count`.
/// * `depth_gt` — `d*` in metres, `(N, H, W)`, finite; 0 (or anything outside
///   `(valid_min, valid_max)`) marks a pixel without supervision.
///
/// Only valid pixels are evaluated (and checked for logits too far apart);
/// [`forward_with_intermediates`] also returns `p*` and `log P_st` everywhere.
///
/// ```
/// use liga_ref::depth_bins::DepthBins;
/// use liga_ref::depth_loss::{forward, DepthLossParams, Target};
/// use liga_ref::profile::Profile;
/// use ndarray::{Array3, Array4};
///
/// let params = DepthLossParams {
///     profile: Profile::Paper,
///     depth_bins: DepthBins { z_min: 2.0, v_d: 1.0, count: 2, offset: 0.0 },
///     valid_min: 2.0,
///     valid_max: 4.0,
///     target: Target::Bilinear,
/// };
/// // Flat logits, d* halfway between the two levels: loss = log 2.
/// let cost = Array4::<f64>::zeros((1, 2, 1, 1));
/// let gt = Array3::from_elem((1, 1, 1), 2.5);
/// let out = forward(cost.view(), gt.view(), &params).unwrap();
/// assert_eq!(out.num_valid, 1);
/// assert!((out.loss - 2f64.ln()).abs() < 1e-15);
/// ```
pub fn forward(
    cost: ArrayView4<f64>,
    depth_gt: ArrayView3<f64>,
    params: &DepthLossParams,
) -> Result<DepthLoss> {
    Ok(evaluate(cost, depth_gt, params, None, false)?.loss)
}

/// [`forward`], plus `p*` and `log P_st` at every pixel (the latter checked at every
/// pixel too).
pub fn forward_with_intermediates(
    cost: ArrayView4<f64>,
    depth_gt: ArrayView3<f64>,
    params: &DepthLossParams,
) -> Result<(DepthLoss, DepthLossIntermediates)> {
    let e = evaluate(cost, depth_gt, params, None, true)?;
    Ok((e.loss, e.intermediates.expect("recorded")))
}

/// Eq. 6 / S3, backward: `d_cost = ∂L/∂cost · d_loss`, `(N, D, H, W)`, fresh.
///
/// Same arguments as [`forward`], then the scalar cotangent `d_loss` (finite). See the
/// module doc for the evaluation order. Invalid pixels, and every pixel when none is
/// valid, get +0.0. The loss is smooth in the cost, so there are no kinks; it is not
/// differentiated with respect to `depth_gt`.
pub fn backward(
    cost: ArrayView4<f64>,
    depth_gt: ArrayView3<f64>,
    params: &DepthLossParams,
    d_loss: f64,
) -> Result<Array4<f64>> {
    Ok(evaluate(cost, depth_gt, params, Some(d_loss), false)?
        .d_cost
        .expect("asked for"))
}

/// [`forward`] and [`backward`] in one pass: the same loss and the same `d_cost`, bit
/// for bit, with the inputs checked once and each valid pixel's log-softmax evaluated
/// once instead of twice (two `libm::exp` per element instead of three).
pub fn forward_backward(
    cost: ArrayView4<f64>,
    depth_gt: ArrayView3<f64>,
    params: &DepthLossParams,
    d_loss: f64,
) -> Result<(DepthLoss, Array4<f64>)> {
    let e = evaluate(cost, depth_gt, params, Some(d_loss), false)?;
    Ok((e.loss, e.d_cost.expect("asked for")))
}

/// [`forward_backward`], plus `p*` and `log P_st` at every pixel (as
/// [`forward_with_intermediates`] returns them).
pub fn forward_backward_with_intermediates(
    cost: ArrayView4<f64>,
    depth_gt: ArrayView3<f64>,
    params: &DepthLossParams,
    d_loss: f64,
) -> Result<(DepthLoss, Array4<f64>, DepthLossIntermediates)> {
    let e = evaluate(cost, depth_gt, params, Some(d_loss), true)?;
    Ok((
        e.loss,
        e.d_cost.expect("asked for"),
        e.intermediates.expect("recorded"),
    ))
}

/// What [`evaluate`] computed.
struct Evaluation {
    loss: DepthLoss,
    /// With `d_loss`.
    d_cost: Option<Array4<f64>>,
    /// With `record`.
    intermediates: Option<DepthLossIntermediates>,
}

/// The forward pass, the backward pass when `d_loss` is given, and `p*`, `log P_st` at
/// every pixel when `record`: one image row at a time, the pixels of the row side by
/// side (see [`RowSoftmax`]). Per pixel the operations and their order are those of the
/// module doc whichever parts are asked for, so [`forward`], [`backward`] and
/// [`forward_backward`] give the same bits. Errors: the inputs ([`check_inputs`]), then
/// `d_loss`, then, row by row, logits too far apart.
fn evaluate(
    cost: ArrayView4<f64>,
    depth_gt: ArrayView3<f64>,
    params: &DepthLossParams,
    d_loss: Option<f64>,
    record: bool,
) -> Result<Evaluation> {
    let (n_batch, levels, height, width) = check_inputs(&cost, &depth_gt, params)?;
    if let Some(d_loss) = d_loss {
        if !d_loss.is_finite() {
            return Err(Error::NonFinite {
                tensor: "d_loss".into(),
                index: vec![],
                value: d_loss,
            });
        }
    }
    let cost_std = cost.as_standard_layout();
    let x_all = cost_std.as_slice().expect("standard layout");
    let plane = height * width;
    let numel = n_batch * levels * plane;
    let num_valid = depth_gt.iter().filter(|&&d| params.is_valid(d)).count();
    // c = d_loss / N_gt (unused when no pixel is valid: d_cost stays +0.0).
    let mut grad = d_loss.map(|d_loss| (d_loss / num_valid as f64, vec![0.0; numel]));
    // (p*, log P) at every pixel.
    let mut recorded = record.then(|| (vec![0.0; numel], vec![0.0; numel]));
    let mut softmax = RowSoftmax::new(width);
    // The row's pixels evaluated (the valid ones, or all when recording), then the
    // valid ones among them (`keep`: their positions in `us`) and their d*.
    let mut us: Vec<usize> = Vec::with_capacity(width);
    let mut keep: Vec<usize> = Vec::with_capacity(width);
    let mut d_stars: Vec<f64> = Vec::with_capacity(width);
    let mut p = vec![0.0; levels];
    let mut p_t: Vec<f64> = Vec::new();
    let mut sums: Vec<f64> = Vec::with_capacity(width);
    let mut big_g: Vec<f64> = Vec::with_capacity(width);
    let mut total = 0.0;
    for n in 0..n_batch {
        for v in 0..height {
            us.clear();
            keep.clear();
            d_stars.clear();
            for u in 0..width {
                let d_star = depth_gt[[n, v, u]];
                let valid = params.is_valid(d_star);
                if valid {
                    keep.push(us.len());
                    d_stars.push(d_star);
                }
                if valid || record {
                    us.push(u);
                }
            }
            if us.is_empty() {
                continue;
            }
            let base = n * levels * plane + v * width;
            softmax.compute(x_all, base, plane, levels, &us, |k| [n, v, us[k]])?;
            if let Some((_, log_prob)) = recorded.as_mut() {
                for w in 0..levels {
                    let out = &mut log_prob[base + w * plane..][..width];
                    for (k, &u) in us.iter().enumerate() {
                        out[u] = softmax.log_p(x_all, base, plane, w, k, u);
                    }
                }
            }
            // From here on the valid pixels only, in row order.
            if keep.len() < us.len() {
                softmax.retain(&keep);
                for (j, &k) in keep.iter().enumerate() {
                    us[j] = us[k];
                }
                us.truncate(keep.len());
            }
            if us.is_empty() {
                continue;
            }
            let len = us.len();
            row_targets(params, &d_stars, levels, &mut p, &mut p_t);
            let (m, lse) = (&softmax.max[..len], &softmax.lse[..len]);
            // s = Σ_w p*_w · log P_w and (backward) G = Σ_w g_w, g_w = (−c) · p*_w, both
            // ascending from +0.0.
            sums.clear();
            sums.resize(len, 0.0);
            let neg_c = grad.as_ref().map(|(c, _)| -c);
            for w in 0..levels {
                let x_row = &x_all[base + w * plane..][..width];
                let p_row = &p_t[w * len..][..len];
                for j in 0..len {
                    sums[j] += p_row[j] * ((x_row[us[j]] - m[j]) - lse[j]);
                }
            }
            if let Some((target, _)) = recorded.as_mut() {
                for w in 0..levels {
                    let out = &mut target[base + w * plane..][..width];
                    for (j, &u) in us.iter().enumerate() {
                        out[u] = p_t[w * len + j];
                    }
                }
            }
            for &s in &sums {
                total += -s;
            }
            if let (Some(neg_c), Some((_, d_cost))) = (neg_c, grad.as_mut()) {
                big_g.clear();
                big_g.resize(len, 0.0);
                for w in 0..levels {
                    for (gk, &pw) in big_g.iter_mut().zip(&p_t[w * len..][..len]) {
                        *gk += neg_c * pw;
                    }
                }
                // d_cost_w = g_w − exp(log P_w) · G.
                for w in 0..levels {
                    let x_row = &x_all[base + w * plane..][..width];
                    let p_row = &p_t[w * len..][..len];
                    let out = &mut d_cost[base + w * plane..][..width];
                    for j in 0..len {
                        let u = us[j];
                        let lp = (x_row[u] - m[j]) - lse[j];
                        out[u] = neg_c * p_row[j] - libm::exp(lp) * big_g[j];
                    }
                }
            }
        }
    }
    let loss = if num_valid == 0 {
        EMPTY_LOSS
    } else {
        total / num_valid as f64
    };
    let shape = (n_batch, levels, height, width);
    let array = |data: Vec<f64>| Array4::from_shape_vec(shape, data).expect("shape matches length");
    Ok(Evaluation {
        loss: DepthLoss { loss, num_valid },
        d_cost: grad.map(|(_, d_cost)| array(d_cost)),
        intermediates: recorded.map(|(target, log_prob)| DepthLossIntermediates {
            target: array(target),
            log_prob: array(log_prob),
        }),
    })
}
