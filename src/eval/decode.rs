//! Decoding the 3D head's predictions into scored boxes — the inference step of
//! supplementary Sec. 1: Eq. S1 inverted ([`crate::box_coder::decode`]), the direction
//! fix, and sigmoid class scores. Spec page `spec/evaluation.md` ("Decoding").
//!
//! ```text
//! b_i        = decode(t_i, a_i)                                   Eq. S1 inverted
//! k_i        = argmax_d dir_logits[i, d]          ties: the lowest bin index
//! P          = 2π / n_bins                        (π for the two bins)
//! r_i        = limit_period(θ_i − θ_0, ρ, P) = (θ_i − θ_0) − floor((θ_i − θ_0)/P + ρ) · P
//! θ'_i       = r_i + θ_0 + P · k_i                upstream: in [θ_0, θ_0 + 2π) when ρ = 0
//! θ''_i      = limit_period(θ'_i, 0.5, 2π)        paper profile only: in [−π, π)
//! s_i,c      = σ(cls_logits[i, c])       1 / (1 + exp(−x)) for x >= 0, eˣ / (1 + eˣ) below
//! ```
//!
//! `θ_0` is the direction offset (upstream `DIR_OFFSET: 0.78539`, the paper profile
//! `π/4` exactly), `ρ` the limit offset (`DIR_LIMIT_OFFSET: 0.0`). Upstream writes the
//! result unwrapped (`liga/models/dense_heads/anchor_head_template.py`,
//! `generate_predicted_boxes`); the paper profile wraps it. Upstream decodes under
//! `torch.no_grad`, but the op is differentiable almost everywhere and has a backward
//! ([`decode_detections_backward`]):
//!
//! ```text
//! d_box_codes  = (∂b/∂t)ᵀ d_boxes      Eq. S1's decode backward (crate::box_coder::decode_backward);
//!                                       the direction fix adds a piecewise-constant multiple
//!                                       of π (and 2π), so ∂θ''/∂θ = 1 on every piece
//! d_cls_logits = d_scores · s · (1 − s)
//! ```
//!
//! At a jump of the direction fix (a heading exactly at `θ_0 + kπ`, or the paper wrap at
//! `±π`) the heading is discontinuous; both one-sided derivatives are 1 and 1 is returned.

pub mod cases;
pub mod f32_model;
pub mod op;

use serde::{Deserialize, Serialize};

use crate::box_coder::{decode, limit_period, BoxCoderParams};
use crate::boxes::Box3d;
use crate::profile::Profile;
use crate::{Error, Result};

/// Upstream's direction offset `DIR_OFFSET: 0.78539` (configs/stereo/kitti_models/liga.3d-and-bev.yaml).
// Upstream's literal, deliberately not `FRAC_PI_4` (it differs from π/4 by 1.6e-6).
#[allow(clippy::approx_constant)]
pub const UPSTREAM_DIR_OFFSET: f64 = 0.78539;
/// Upstream's `DIR_LIMIT_OFFSET: 0.0`.
pub const UPSTREAM_DIR_LIMIT_OFFSET: f64 = 0.0;
/// Upstream's `NUM_DIR_BINS: 2`.
pub const NUM_DIR_BINS: usize = 2;

/// Parameters of the decoding.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DecodeParams {
    /// The profile these values were taken from (provenance only).
    pub profile: Profile,
    /// Eq. S1's decoding.
    pub coder: BoxCoderParams,
    /// `θ_0`, radians.
    pub dir_offset: f64,
    /// `ρ`.
    pub dir_limit_offset: f64,
    /// The number of direction bins (the columns of `dir_logits`).
    pub num_dir_bins: usize,
    /// Wrap the final heading to `[−π, π)` with `limit_period(θ, 0.5, 2π)`.
    pub wrap_heading: bool,
}

impl DecodeParams {
    /// Upstream: offset 0.78539, no final wrap. Paper: offset π/4, wrap to [−π, π).
    pub fn for_profile(profile: Profile) -> Self {
        DecodeParams {
            profile,
            coder: BoxCoderParams::for_profile(profile),
            dir_offset: match profile {
                Profile::Paper => core::f64::consts::FRAC_PI_4,
                Profile::Upstream => UPSTREAM_DIR_OFFSET,
            },
            dir_limit_offset: UPSTREAM_DIR_LIMIT_OFFSET,
            num_dir_bins: NUM_DIR_BINS,
            wrap_heading: profile == Profile::Paper,
        }
    }

    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        self.coder.validate()?;
        // Offsets within their period: `θ_0` within one turn, `ρ` a fraction of the
        // bin period (`limit_period`'s offset).
        let two_pi = 2.0 * core::f64::consts::PI;
        crate::domain::closed("dir_offset", self.dir_offset, -two_pi, two_pi)?;
        crate::domain::closed("dir_limit_offset", self.dir_limit_offset, 0.0, 1.0)?;
        if self.num_dir_bins == 0 {
            return Err(Error::param("num_dir_bins", "must be >= 1"));
        }
        Ok(())
    }
}

/// The first index of the largest value (ties: the lowest index; upstream's
/// `torch.max(dim=-1)` leaves ties unspecified on CUDA).
pub fn argmax_first(v: &[f64]) -> usize {
    let mut best = 0;
    for d in 1..v.len() {
        if v[d] > v[best] {
            best = d;
        }
    }
    best
}

/// The direction fix of one heading given its bin.
pub fn fix_direction(params: &DecodeParams, heading: f64, bin: usize) -> f64 {
    let period = 2.0 * core::f64::consts::PI / params.num_dir_bins as f64;
    let r = limit_period(heading - params.dir_offset, params.dir_limit_offset, period);
    let h = r + params.dir_offset + period * bin as f64;
    if params.wrap_heading {
        limit_period(h, 0.5, 2.0 * core::f64::consts::PI)
    } else {
        h
    }
}

/// The logistic sigmoid, the stable form the losses use ([`crate::common::logistic::sigmoid`]:
/// `1 / (1 + exp(−x))` for `x >= 0`, `exp(x) / (1 + exp(x))` below; `x → −∞` gives
/// exactly 0), re-exported so the scores and the focal terms share one function.
pub use crate::common::logistic::sigmoid;

/// The decoded detections.
#[derive(Clone, Debug, PartialEq)]
pub struct Decoded {
    /// Boxes `(N)`, heading direction-fixed.
    pub boxes: Vec<Box3d>,
    /// The chosen direction bin per box.
    pub dir_bins: Vec<usize>,
    /// Class scores `(N, C)` row-major.
    pub scores: Vec<f64>,
}

/// Backward of [`decode_detections`]: from `d_boxes (N, 7)` and `d_scores (N, C)` (row
/// major) and the forward's `scores`, returns `(d_codes (N, 7), d_cls_logits (N, C))`.
/// `dir_logits` and `anchors` get no gradient.
pub fn decode_detections_backward(
    params: &DecodeParams,
    codes: ndarray::ArrayView2<f64>,
    anchors: &[Box3d],
    scores: &[f64],
    d_boxes: ndarray::ArrayView2<f64>,
    d_scores: &[f64],
) -> Result<(ndarray::Array2<f64>, Vec<f64>)> {
    params.validate()?;
    if d_scores.len() != scores.len() {
        return Err(Error::shape(
            "d_scores",
            format!("(N, C) like scores ({} values)", scores.len()),
            &[d_scores.len()],
        ));
    }
    let d_codes = crate::box_coder::decode_backward(&params.coder, codes, anchors, d_boxes)?;
    let d_cls = scores
        .iter()
        .zip(d_scores)
        .map(|(&s, &d)| d * s * (1.0 - s))
        .collect();
    Ok((d_codes, d_cls))
}

/// Decodes `codes (N, 7)` against `anchors (N)` with `dir_logits (N, n_bins)` and
/// `cls_logits (N, C)` (row-major slices).
///
/// ```
/// use liga_ref::boxes::Box3d;
/// use liga_ref::eval::decode::{decode_detections, DecodeParams};
/// use liga_ref::profile::Profile;
/// let a = Box3d::from_array([10.0, 0.0, -1.0, 3.9, 1.6, 1.56, 0.0]);
/// let codes = ndarray::Array2::zeros((1, 7));
/// let p = DecodeParams::for_profile(Profile::Upstream);
/// // Bin 0 covers [θ_0, θ_0 + π): the heading 0 is moved there, to π.
/// let d = decode_detections(&p, codes.view(), &[a], &[1.0, 0.0], &[0.0]).unwrap();
/// assert!((d.boxes[0].heading - std::f64::consts::PI).abs() < 1e-14);
/// assert_eq!(d.dir_bins, vec![0]);
/// assert_eq!(d.scores, vec![0.5]);
/// ```
pub fn decode_detections(
    params: &DecodeParams,
    codes: ndarray::ArrayView2<f64>,
    anchors: &[Box3d],
    dir_logits: &[f64],
    cls_logits: &[f64],
) -> Result<Decoded> {
    params.validate()?;
    let n = anchors.len();
    let nb = params.num_dir_bins;
    if dir_logits.len() != n * nb {
        return Err(Error::shape(
            "dir_logits",
            format!("(N, {nb}) with N = {n}"),
            &[dir_logits.len()],
        ));
    }
    // Zero anchors decode to zero detections (as `nms-bev` and `kitti-eval` accept empty
    // inputs); otherwise C = len / N must be a whole number >= 1.
    let classes_fit = if n == 0 {
        cls_logits.is_empty()
    } else {
        !cls_logits.is_empty() && cls_logits.len() % n == 0
    };
    if !classes_fit {
        return Err(Error::shape(
            "cls_logits",
            format!("(N, C) with N = {n}, C >= 1"),
            &[cls_logits.len()],
        ));
    }
    for (name, v) in [("dir_logits", dir_logits), ("cls_logits", cls_logits)] {
        if let Some(i) = v.iter().position(|x| x.is_nan()) {
            return Err(Error::NonFinite {
                tensor: name.into(),
                index: vec![i],
                value: v[i],
            });
        }
    }
    crate::tensor::ensure_finite("box_codes", &codes)?;
    let mut boxes = decode(&params.coder, codes, anchors)?;
    let mut dir_bins = Vec::with_capacity(n);
    for i in 0..n {
        let bin = argmax_first(&dir_logits[i * nb..(i + 1) * nb]);
        boxes[i].heading = fix_direction(params, boxes[i].heading, bin);
        dir_bins.push(bin);
    }
    Ok(Decoded {
        boxes,
        dir_bins,
        scores: cls_logits.iter().map(|&x| sigmoid(x)).collect(),
    })
}
