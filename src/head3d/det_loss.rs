//! The 3D detection loss `L_det` of Eq. 5 — paper Sec. 3.4 and "Training Details",
//! supplementary Sec. 1; spec page `spec/detection_head.md`, section "Detection loss".
//!
//! ```text
//! L_det = λ_cls L_cls + λ_reg^L1 L_reg^L1 + λ_reg^IoU L_reg^IoU + λ_dir L_dir          (5)
//! ```
//!
//! over a batch of `B` samples, `A` anchors each, `K` classes (`labels` from
//! [`crate::head3d::target_assign`]: −1 ignored, 0 negative, `1..=K` positive):
//!
//! ```text
//! L_cls     = (1/n_cls) Σ_b Σ_a w_a Σ_k FL(x[b,a,k], z[b,a,k])   w_a = [label ≥ 0], z = [label = k+1]
//! FL(x, 1)  = α (1−p)^γ · (−log p),      FL(x, 0) = (1−α) p^γ · (−log(1−p)),    p = σ(x)
//! L_reg^L1  = (1/n_reg) Σ_{positives} Σ_k ρ(cw_k · d_k),  d_k = δ_k − t_k (k < 6),  d_6 = sin(δ_6 − t_6)
//! L_reg^IoU = (1/n_reg) Σ_{positives} (1 − IoU_3d(decode(δ, ξ_a), decode(t, ξ_a)))          (S2)
//! L_dir     = (1/n_reg) Σ_{positives} (logsumexp(ℓ) − ℓ_{bin}),
//!             bin = clamp(floor(limit_period(θ_g − θ_off, 0, 2π) / π), 0, 1),  θ_g = decode(t, ξ_a).heading
//! ```
//!
//! `ρ` is `|d|` (paper, "L1") or smooth-L1 with `β` (upstream: `0.5 d²/β` if `|d| < β`,
//! else `|d| − 0.5 β`). Normalisers, with `N_b` the positives of sample `b`:
//! paper `n_cls = n_reg = max(Σ_b N_b, 1)` (the average over positives);
//! upstream `P = Σ_b N_b / B`, `n_cls = (P + 10) · B`, `n_reg = max(P, 10) · B`.
//!
//! **Evaluation order.** Each term is one f64 sum from +0.0, over `b`, then `a`, then `k`
//! ascending (the IoU term over the positives in `(b, a)` order), divided once by its
//! normaliser. With `e = exp(−|x|)` (`libm`, once per logit): `p = 1/(1+e)` and
//! `1 − p = e/(1+e)` for `x >= 0` (swapped for `x < 0`); `−log p = max(−x, 0) + log1p(e)`
//! and `−log(1−p) = max(x, 0) + log1p(e)` (the stable log-sigmoid form). `q^γ` is `q · q`
//! when `γ = 2`, else `libm::pow`.
//!
//! **Backward.** Analytic and smooth in `x` (no kink at `x = 0`):
//! `∂FL(x,1)/∂x = −α (1−p)^γ (γ p (−log p) + (1−p))`,
//! `∂FL(x,0)/∂x = (1−α) p^γ (γ (1−p) (−log(1−p)) + p)`; the regression terms through
//! `ρ'` (`ρ'(0) = 0`; smooth-L1 `d/β` below `β`, `sign(d)` from `β` on) and
//! `∂d_6/∂δ_6 = cos(δ_6 − t_6)`; the IoU term through [`crate::iou_loss::backward_exact`];
//! the direction term `softmax(ℓ) − onehot(bin)`. Targets, labels and anchors are constants.

pub mod cases;
pub mod f32_model;
pub mod op;

use ndarray::{Array2, Array3, ArrayView2, ArrayView3};
use serde::{Deserialize, Serialize};

use crate::box_coder::{decode_one, limit_period, BoxCoderParams};
use crate::boxes::Box3d;
use crate::iou3d::Iou3dParams;
use crate::iou_loss::IouLossParams;
use crate::profile::Profile;
use crate::{Error, Result};

/// Upstream's direction offset, the literal `DIR_OFFSET: 0.78539` of
/// `liga.3d-and-bev.yaml` (π/4 truncated).
#[allow(clippy::approx_constant)] // upstream's truncated literal, deliberately not FRAC_PI_4
pub const UPSTREAM_DIR_OFFSET: f64 = 0.78539;

/// Upstream's `CLAMP_VALUE: 10.0` (`liga.3d-and-bev.yaml`, `anchor_head_template.py`).
pub const UPSTREAM_CLAMP: f64 = 10.0;

/// Upstream's smooth-L1 `β = 1/9` (`WeightedSmoothL1Loss` default, `loss_utils.py`).
pub const UPSTREAM_BETA: f64 = 1.0 / 9.0;

/// The box-regression penalty `ρ`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum RegLoss {
    /// `|d|` (the paper's "L1").
    L1,
    /// `0.5 d²/β` if `|d| < β`, else `|d| − 0.5 β` (upstream).
    SmoothL1 {
        /// `β > 0`.
        beta: f64,
    },
}

/// How the terms are normalised.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum Normaliser {
    /// Every term divided by `max(Σ_b N_b, 1)`: the average over the batch's positives.
    Positives,
    /// Upstream: `P = Σ_b N_b / B`; cls by `(P + clamp) · B`, the others by `max(P, clamp) · B`.
    Upstream {
        /// `CLAMP_VALUE`, 10.
        clamp: f64,
    },
}

/// The λs of Eq. 5 (`λ_cls` is 1 in the paper; upstream `cls_weight: 1.0`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LossWeights {
    /// `λ_cls`.
    pub cls: f64,
    /// `λ_reg^L1`.
    pub reg_l1: f64,
    /// `λ_reg^IoU`.
    pub reg_iou: f64,
    /// `λ_dir`.
    pub dir: f64,
}

/// Parameters of `L_det`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetLossParams {
    /// The profile these values were taken from (provenance only).
    pub profile: Profile,
    /// Focal `α` (0.25).
    pub alpha: f64,
    /// Focal `γ` (2).
    pub gamma: f64,
    /// The regression penalty.
    pub reg_loss: RegLoss,
    /// Per-code weights `cw_k` (all 1).
    pub code_weights: [f64; 7],
    /// The direction-bin offset `θ_off`, radians.
    pub dir_offset: f64,
    /// The normalisers.
    pub normaliser: Normaliser,
    /// The λs.
    pub weights: LossWeights,
    /// The box coder (decoding for the IoU term and the direction target).
    pub coder: BoxCoderParams,
    /// The 3D IoU of the IoU term.
    pub iou: Iou3dParams,
}

impl DetLossParams {
    /// Paper: L1, offset `π/4`, average over positives. Upstream: smooth-L1 `β = 1/9`,
    /// offset 0.78539, upstream normalisers. Both: `α = 0.25`, `γ = 2`, code weights 1,
    /// λ = (1, 0.5, 1.0, 0.2), the profile's coder and IoU.
    pub fn for_profile(profile: Profile) -> Self {
        let weights = LossWeights {
            cls: 1.0,
            reg_l1: 0.5,
            reg_iou: 1.0,
            dir: 0.2,
        };
        let (reg_loss, dir_offset, normaliser) = match profile {
            Profile::Paper => (
                RegLoss::L1,
                core::f64::consts::FRAC_PI_4,
                Normaliser::Positives,
            ),
            Profile::Upstream => (
                RegLoss::SmoothL1 {
                    beta: UPSTREAM_BETA,
                },
                UPSTREAM_DIR_OFFSET,
                Normaliser::Upstream {
                    clamp: UPSTREAM_CLAMP,
                },
            ),
        };
        DetLossParams {
            profile,
            alpha: 0.25,
            gamma: 2.0,
            reg_loss,
            code_weights: [1.0; 7],
            dir_offset,
            normaliser,
            weights,
            coder: BoxCoderParams::for_profile(profile),
            iou: Iou3dParams::for_profile(profile),
        }
    }

    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        self.coder.validate()?;
        self.iou.validate()?;
        let finite = |name: &str, v: f64| -> Result<()> {
            if v.is_finite() {
                Ok(())
            } else {
                Err(Error::param(name, format!("must be finite, got {v}")))
            }
        };
        finite("alpha", self.alpha)?;
        if !(0.0..=1.0).contains(&self.alpha) {
            return Err(Error::param(
                "alpha",
                format!("must be in [0, 1], got {:?}", self.alpha),
            ));
        }
        finite("gamma", self.gamma)?;
        if self.gamma < 0.0 {
            return Err(Error::param(
                "gamma",
                format!("must be >= 0, got {:?}", self.gamma),
            ));
        }
        if let RegLoss::SmoothL1 { beta } = self.reg_loss {
            if !(beta.is_finite() && beta > 0.0) {
                return Err(Error::param(
                    "reg_loss.smooth_l1.beta",
                    format!("must be finite and > 0, got {beta}"),
                ));
            }
        }
        for (k, &w) in self.code_weights.iter().enumerate() {
            crate::domain::weight(&format!("code_weights[{k}]"), w)?;
        }
        // An offset within its period: the bins repeat every 2π.
        let two_pi = 2.0 * core::f64::consts::PI;
        crate::domain::closed("dir_offset", self.dir_offset, -two_pi, two_pi)?;
        if let Normaliser::Upstream { clamp } = self.normaliser {
            if !(clamp.is_finite() && clamp > 0.0) {
                return Err(Error::param(
                    "normaliser.upstream.clamp",
                    format!("must be finite and > 0, got {clamp}"),
                ));
            }
        }
        let w = &self.weights;
        for (name, v) in [
            ("weights.cls", w.cls),
            ("weights.reg_l1", w.reg_l1),
            ("weights.reg_iou", w.reg_iou),
            ("weights.dir", w.dir),
        ] {
            crate::domain::weight(name, v)?;
        }
        Ok(())
    }

    fn iou_loss_params(&self) -> IouLossParams {
        IouLossParams {
            profile: self.profile,
            coder: self.coder,
            iou: self.iou,
            fd_step: crate::iou_loss::UPSTREAM_FD_STEP,
        }
    }
}

/// The inputs of one evaluation (layouts in the field docs).
#[derive(Clone, Copy, Debug)]
pub struct DetLossInputs<'a> {
    /// `(B, A, K)` class logits `x`.
    pub cls_logits: ArrayView3<'a, f64>,
    /// `(B, A, 7)` box codes `δ` (the coder's column order).
    pub box_codes: ArrayView3<'a, f64>,
    /// `(B, A, 2)` direction logits `ℓ`.
    pub dir_logits: ArrayView3<'a, f64>,
    /// `A` anchors in flat order.
    pub anchors: &'a [Box3d],
    /// `(B, A)` labels.
    pub labels: ArrayView2<'a, f64>,
    /// `(B, A, 7)` encoded targets `t` (read at positives only).
    pub box_targets: ArrayView3<'a, f64>,
}

/// The forward outputs.
#[derive(Clone, Debug, PartialEq)]
pub struct DetLossForward {
    /// `L_cls`.
    pub l_cls: f64,
    /// `L_reg^L1`.
    pub l_reg_l1: f64,
    /// `L_reg^IoU`.
    pub l_reg_iou: f64,
    /// `L_dir`.
    pub l_dir: f64,
    /// `L_det` (Eq. 5 with the λs).
    pub l_det: f64,
    /// `(B)`: positives per sample `N_b`.
    pub num_pos: Vec<usize>,
    /// `(n_cls, n_reg)`: the normalisers used.
    pub normalisers: (f64, f64),
    /// `(B, A)`: the direction bin of each positive, −1 elsewhere.
    pub dir_targets: Array2<f64>,
}

/// Seeds of the five scalar outputs.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct DetLossCotangents {
    /// Seed of `L_cls`.
    pub d_l_cls: f64,
    /// Seed of `L_reg^L1`.
    pub d_l_reg_l1: f64,
    /// Seed of `L_reg^IoU`.
    pub d_l_reg_iou: f64,
    /// Seed of `L_dir`.
    pub d_l_dir: f64,
    /// Seed of `L_det`.
    pub d_l_det: f64,
}

/// The gradients with respect to the three prediction tensors.
#[derive(Clone, Debug, PartialEq)]
pub struct DetLossGrads {
    /// `(B, A, K)`.
    pub d_cls_logits: Array3<f64>,
    /// `(B, A, 7)`.
    pub d_box_codes: Array3<f64>,
    /// `(B, A, 2)`.
    pub d_dir_logits: Array3<f64>,
}

/// The focal term of one logit and its derivative (shared with the 2D head).
pub use crate::common::logistic::focal;

/// `ρ(d)` and `ρ'(d)`.
pub fn reg_penalty(reg: RegLoss, d: f64) -> (f64, f64) {
    let n = d.abs();
    let sign = if d > 0.0 {
        1.0
    } else if d < 0.0 {
        -1.0
    } else {
        0.0
    };
    match reg {
        RegLoss::L1 => (n, sign),
        RegLoss::SmoothL1 { beta } => {
            if n < beta {
                (0.5 * n * n / beta, d / beta)
            } else {
                (n - 0.5 * beta, sign)
            }
        }
    }
}

/// The target heading `θ_g = decode(t, ξ_a).heading` (LiDAR frame) of a target code.
pub fn target_heading(params: &DetLossParams, t: &[f64; 7], anchor: &Box3d) -> f64 {
    decode_one(&params.coder, t, anchor).heading
}

/// The direction bin of a heading: `clamp(floor(limit_period(θ − θ_off, 0, 2π) / π), 0, 1)`.
pub fn direction_bin(heading: f64, dir_offset: f64) -> usize {
    let two_pi = 2.0 * core::f64::consts::PI;
    let v = limit_period(heading - dir_offset, 0.0, two_pi);
    let bin = libm::floor(v / core::f64::consts::PI);
    if bin < 1.0 {
        0
    } else {
        1
    }
}

struct Checked {
    n_b: usize,
    n_a: usize,
    n_k: usize,
    /// Positives `(b, a, class)` in `(b, a)` order.
    positives: Vec<(usize, usize)>,
    num_pos: Vec<usize>,
    n_cls: f64,
    n_reg: f64,
    /// Per positive: the decoded target box.
    target_boxes: Vec<Box3d>,
}

fn row7(t: &ArrayView3<f64>, b: usize, a: usize) -> [f64; 7] {
    let mut r = [0.0; 7];
    for (k, v) in r.iter_mut().enumerate() {
        *v = t[[b, a, k]];
    }
    r
}

fn check(params: &DetLossParams, x: &DetLossInputs) -> Result<Checked> {
    params.validate()?;
    let s = x.cls_logits.shape();
    let (n_b, n_a, n_k) = (s[0], s[1], s[2]);
    if n_b == 0 {
        return Err(Error::shape("cls_logits", "(B, A, K) with B >= 1", s));
    }
    if n_a != x.anchors.len() || n_k == 0 {
        return Err(Error::shape(
            "cls_logits",
            format!(
                "(B, A, K) with A = {} anchors and K >= 1 classes",
                x.anchors.len()
            ),
            s,
        ));
    }
    for (name, t, last) in [
        ("box_codes", &x.box_codes, 7usize),
        ("dir_logits", &x.dir_logits, 2),
        ("box_targets", &x.box_targets, 7),
    ] {
        if t.shape() != [n_b, n_a, last] {
            return Err(Error::shape(
                name,
                format!("(B, A, {last}) = [{n_b}, {n_a}, {last}]"),
                t.shape(),
            ));
        }
    }
    if x.labels.shape() != [n_b, n_a] {
        return Err(Error::shape(
            "labels",
            format!("(B, A) = [{n_b}, {n_a}]"),
            x.labels.shape(),
        ));
    }
    crate::tensor::ensure_finite("cls_logits", &x.cls_logits)?;
    crate::tensor::ensure_finite("box_codes", &x.box_codes)?;
    crate::tensor::ensure_finite("dir_logits", &x.dir_logits)?;
    crate::tensor::ensure_finite("labels", &x.labels)?;
    crate::tensor::ensure_finite("box_targets", &x.box_targets)?;
    let mut positives = Vec::new();
    let mut num_pos = vec![0usize; n_b];
    for b in 0..n_b {
        for a in 0..n_a {
            let l = x.labels[[b, a]];
            if l.fract() != 0.0 || l < -1.0 || l > n_k as f64 {
                return Err(Error::value(
                    format!("labels[{b}, {a}]"),
                    format!("must be an integer in -1..={n_k}, got {l}"),
                ));
            }
            if l > 0.0 {
                positives.push((b, a));
                num_pos[b] += 1;
            }
        }
    }
    let total: usize = num_pos.iter().sum();
    let (n_cls, n_reg) = match params.normaliser {
        Normaliser::Positives => {
            let n = (total as f64).max(1.0);
            (n, n)
        }
        Normaliser::Upstream { clamp } => {
            let p = total as f64 / n_b as f64;
            ((p + clamp) * n_b as f64, p.max(clamp) * n_b as f64)
        }
    };
    let mut target_boxes = Vec::with_capacity(positives.len());
    for &(b, a) in &positives {
        let g = decode_one(&params.coder, &row7(&x.box_targets, b, a), &x.anchors[a]);
        g.validate(&format!("box_targets[{b}, {a}] (decoded)"))?;
        let p = decode_one(&params.coder, &row7(&x.box_codes, b, a), &x.anchors[a]);
        p.validate(&format!("box_codes[{b}, {a}] (decoded)"))?;
        target_boxes.push(g);
    }
    Ok(Checked {
        n_b,
        n_a,
        n_k,
        positives,
        num_pos,
        n_cls,
        n_reg,
        target_boxes,
    })
}

/// The positives' codes `(P, 7)` and anchors, for the IoU loss.
fn positive_codes(x: &DetLossInputs, c: &Checked) -> (Array2<f64>, Vec<Box3d>) {
    let mut codes = Array2::zeros((c.positives.len(), 7));
    let mut anchors = Vec::with_capacity(c.positives.len());
    for (i, &(b, a)) in c.positives.iter().enumerate() {
        for k in 0..7 {
            codes[[i, k]] = x.box_codes[[b, a, k]];
        }
        anchors.push(x.anchors[a]);
    }
    (codes, anchors)
}

fn reg_diff(params: &DetLossParams, x: &DetLossInputs, b: usize, a: usize, k: usize) -> (f64, f64) {
    // (cw_k d_k, ∂(cw_k d_k)/∂δ_k)
    let (p, t) = (x.box_codes[[b, a, k]], x.box_targets[[b, a, k]]);
    let cw = params.code_weights[k];
    if k == 6 {
        (cw * libm::sin(p - t), cw * libm::cos(p - t))
    } else {
        (cw * (p - t), cw)
    }
}

/// `L_det` and its terms.
pub fn forward(params: &DetLossParams, x: &DetLossInputs) -> Result<DetLossForward> {
    let c = check(params, x)?;
    let mut s_cls = 0.0;
    for b in 0..c.n_b {
        for a in 0..c.n_a {
            let l = x.labels[[b, a]];
            if l < 0.0 {
                continue; // ignored: weight 0
            }
            for k in 0..c.n_k {
                let z = l == (k + 1) as f64;
                s_cls += focal(x.cls_logits[[b, a, k]], z, params.alpha, params.gamma).0;
            }
        }
    }
    let mut s_l1 = 0.0;
    let mut s_dir = 0.0;
    let mut dir_targets = Array2::from_elem((c.n_b, c.n_a), -1.0);
    for (i, &(b, a)) in c.positives.iter().enumerate() {
        for k in 0..7 {
            s_l1 += reg_penalty(params.reg_loss, reg_diff(params, x, b, a, k).0).0;
        }
        let bin = direction_bin(c.target_boxes[i].heading, params.dir_offset);
        dir_targets[[b, a]] = bin as f64;
        s_dir += softmax_ce(x.dir_logits[[b, a, 0]], x.dir_logits[[b, a, 1]], bin).0;
    }
    let (codes, anchors) = positive_codes(x, &c);
    let ones = vec![1.0; c.positives.len()];
    let iou = crate::iou_loss::forward(
        &params.iou_loss_params(),
        codes.view(),
        &anchors,
        &c.target_boxes,
        &ones,
    )?;
    let s_iou: f64 = iou.loss.iter().fold(0.0, |acc, v| acc + v);
    let l_cls = s_cls / c.n_cls;
    let l_reg_l1 = s_l1 / c.n_reg;
    let l_reg_iou = s_iou / c.n_reg;
    let l_dir = s_dir / c.n_reg;
    let w = &params.weights;
    let l_det = w.cls * l_cls + w.reg_l1 * l_reg_l1 + w.reg_iou * l_reg_iou + w.dir * l_dir;
    Ok(DetLossForward {
        l_cls,
        l_reg_l1,
        l_reg_iou,
        l_dir,
        l_det,
        num_pos: c.num_pos,
        normalisers: (c.n_cls, c.n_reg),
        dir_targets,
    })
}

/// Softmax cross-entropy of two logits against `bin`: `(loss, [∂/∂ℓ_0, ∂/∂ℓ_1])`,
/// `loss = m + log(e^{ℓ_0 − m} + e^{ℓ_1 − m}) − ℓ_bin`, `m = max(ℓ_0, ℓ_1)`.
pub fn softmax_ce(l0: f64, l1: f64, bin: usize) -> (f64, [f64; 2]) {
    let m = l0.max(l1);
    let (e0, e1) = (libm::exp(l0 - m), libm::exp(l1 - m));
    let s = e0 + e1;
    let lb = if bin == 0 { l0 } else { l1 };
    let loss = (m + libm::log(s)) - lb;
    let mut g = [e0 / s, e1 / s];
    g[bin] -= 1.0;
    (loss, g)
}

/// The gradients of `Σ_t d_t · L_t` (the five outputs) with respect to the predictions.
pub fn backward(
    params: &DetLossParams,
    x: &DetLossInputs,
    d: &DetLossCotangents,
) -> Result<DetLossGrads> {
    let c = check(params, x)?;
    for (name, v) in [
        ("d_l_cls", d.d_l_cls),
        ("d_l_reg_l1", d.d_l_reg_l1),
        ("d_l_reg_iou", d.d_l_reg_iou),
        ("d_l_dir", d.d_l_dir),
        ("d_l_det", d.d_l_det),
    ] {
        if !v.is_finite() {
            return Err(Error::NonFinite {
                tensor: name.into(),
                index: vec![],
                value: v,
            });
        }
    }
    let w = &params.weights;
    // Seeds of the four terms: their own plus λ times the seed of L_det.
    let g_cls = (d.d_l_cls + w.cls * d.d_l_det) / c.n_cls;
    let g_l1 = (d.d_l_reg_l1 + w.reg_l1 * d.d_l_det) / c.n_reg;
    let g_iou = (d.d_l_reg_iou + w.reg_iou * d.d_l_det) / c.n_reg;
    let g_dir = (d.d_l_dir + w.dir * d.d_l_det) / c.n_reg;
    let mut d_cls = Array3::zeros((c.n_b, c.n_a, c.n_k));
    for b in 0..c.n_b {
        for a in 0..c.n_a {
            let l = x.labels[[b, a]];
            if l < 0.0 {
                continue;
            }
            for k in 0..c.n_k {
                let z = l == (k + 1) as f64;
                d_cls[[b, a, k]] =
                    g_cls * focal(x.cls_logits[[b, a, k]], z, params.alpha, params.gamma).1;
            }
        }
    }
    let mut d_box = Array3::zeros((c.n_b, c.n_a, 7));
    let mut d_dir = Array3::zeros((c.n_b, c.n_a, 2));
    for (i, &(b, a)) in c.positives.iter().enumerate() {
        for k in 0..7 {
            let (dk, jac) = reg_diff(params, x, b, a, k);
            d_box[[b, a, k]] = g_l1 * (reg_penalty(params.reg_loss, dk).1 * jac);
        }
        let bin = direction_bin(c.target_boxes[i].heading, params.dir_offset);
        let (_, gd) = softmax_ce(x.dir_logits[[b, a, 0]], x.dir_logits[[b, a, 1]], bin);
        d_dir[[b, a, 0]] = g_dir * gd[0];
        d_dir[[b, a, 1]] = g_dir * gd[1];
    }
    let (codes, anchors) = positive_codes(x, &c);
    let ones = vec![1.0; c.positives.len()];
    let seeds = vec![g_iou; c.positives.len()];
    let d_iou = crate::iou_loss::backward_exact(
        &params.iou_loss_params(),
        codes.view(),
        &anchors,
        &c.target_boxes,
        &ones,
        &seeds,
    )?;
    for (i, &(b, a)) in c.positives.iter().enumerate() {
        for k in 0..7 {
            d_box[[b, a, k]] += d_iou[[i, k]];
        }
    }
    Ok(DetLossGrads {
        d_cls_logits: d_cls,
        d_box_codes: d_box,
        d_dir_logits: d_dir,
    })
}
