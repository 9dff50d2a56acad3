//! The 2D head's loss `L_2d` — paper Sec. 3.3 and Eq. 5 (the ATSS head's loss);
//! spec page `spec/head2d.md`, section "loss-2d".
//!
//! With `A` anchors, `K` classes, anchor labels `y_a ∈ {0..K−1, K = background}`, the
//! positives `P = {a : y_a < K}` with assigned ground truth `g(a)`:
//!
//! ```text
//! N   = max(|P|, 1)                                   (one image, one GPU)
//! L_cls = w_cls · (Σ_a Σ_k FL(x_ak, [y_a = k])) / N
//!     FL(x, 1) = α (1 − p)^γ softplus(−x),  FL(x, 0) = (1 − α) p^γ softplus(x),  p = σ(x)
//! B_a = decode(anchor_a, δ_a[:, y_a])               (DeltaXYWH, stds (0.1, 0.1, 0.2, 0.2))
//!     (dx, dy, dw, dh) = δ ⊙ stds;  dw, dh clamped to ±|ln r| (upstream, r = 0.016)
//!     centre (p_x + p_w dx, p_y + p_h dy),  size (p_w e^{dw}, p_h e^{dh})
//! T_a = the ground-truth box of g(a); upstream: a side below r or above 1/r times the
//!       anchor side is set to that bound about the box centre (the encode/decode round trip)
//! c_a = sqrt(min(l, r)/max(l, r) · min(t, b)/max(t, b))   (anchor centre to T_a's sides)
//! S   = Σ_{a∈P} c_a,  replaced by 1 if S < 1e-12
//! L_bbox = w_bbox · (Σ_{a∈P} c_a (1 − GIoU(B_a, T_a))) / S
//!     GIoU = I/U − (E − U)/E,  U = max(area_B + area_T − I, ε),  E = max(enclosure, ε)
//! L_ctr = w_ctr · (Σ_{a∈P} BCE(z_a, c_a)) / N,  BCE(z, c) = softplus(z) − c z
//! L_2d = L_cls + L_bbox + L_ctr                       (upstream: the three, no λ)
//! ```
//!
//! Sums run over anchors in index order (classes inside, in class order), from 0.0; then
//! the weight multiplies and the normaliser divides, in the order written. Upstream sums
//! per level first (`ATSSAdvHead.loss_single`, then `ATSSHead.loss`): rounding only.
//!
//! Backward (exact, hand-written), for cotangents `ḡ_cls, ḡ_bbox, ḡ_ctr, ḡ_2d`
//! (`ḡ_t + ḡ_2d` multiplies term `t`):
//!
//! ```text
//! ∂FL(x,1)/∂x = −α (1 − p)^γ (γ p softplus(−x) + (1 − p))
//! ∂FL(x,0)/∂x = (1 − α) p^γ (γ (1 − p) softplus(x) + p)
//! ∂BCE/∂z     = σ(z) − c
//! ∂L_bbox/∂GIoU_a = −w_bbox c_a / S;  GIoU → B by the chain of `giou_and_gradient`;
//! B → δ: ∂x1/∂δ0 = ∂x2/∂δ0 = p_w s0,  ∂x2/∂δ2 = −∂x1/∂δ2 = ½ w_B s2  (0 if clamped)
//! ```
//!
//! Kinks (the derivative returned): a `min`/`max` of a predicted and a target edge that
//! tie passes the gradient to the target (so none to the prediction); `max(·, 0)` of the
//! overlap and enclosure sides, `max(U, ε)`, `max(E, ε)` and the `dw`/`dh` clamp pass the
//! gradient when the argument equals the bound (PyTorch's `clamp` rule). The targets
//! `T_a`, `c_a` and the normalisers `N`, `S` carry no gradient (as upstream).
//! `softplus(x) = max(x, 0) + log1p(exp(−|x|))`, `σ` by its two-sided stable form; both
//! with `libm`. The exact log-sigmoid forms do not saturate (mmcv's float32 kernel does).

use serde::{Deserialize, Serialize};

use crate::head2d::anchors::Box2d;
use crate::head2d::assign::centre;
use crate::profile::Profile;
use crate::{Error, Result};

/// Parameters of `loss-2d`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Loss2dParams {
    /// Provenance of the values.
    pub profile: Profile,
    /// Number of classes `K`; background is `K`.
    pub num_classes: usize,
    /// Focal `α` (0.25).
    pub alpha: f64,
    /// Focal `γ` (2).
    pub gamma: f64,
    /// Weight of `L_cls` (1.0).
    pub cls_weight: f64,
    /// Weight of `L_bbox` (2.0, the GIoU `loss_weight` of ATSS and upstream).
    pub bbox_weight: f64,
    /// Weight of `L_ctr` (1.0).
    pub centerness_weight: f64,
    /// DeltaXYWH stds `(s0, s1, s2, s3)` (means are 0).
    pub target_stds: [f64; 4],
    /// The `dw`/`dh` clamp ratio `r` (bound `|ln r|`): upstream `Some(0.016)`
    /// (mmdetection's `wh_ratio_clip = 16/1000`), paper `None` (no clamp).
    pub wh_ratio_clip: Option<f64>,
    /// Floor `ε` of the GIoU's union and enclosure (1e-6, mmdetection's `GIoULoss`).
    pub giou_eps: f64,
    /// `S` below this is replaced by 1 (1e-12, upstream `ATSSHead.loss`).
    pub centerness_sum_floor: f64,
}

impl Loss2dParams {
    /// The profile's values.
    pub fn for_profile(profile: Profile) -> Self {
        Loss2dParams {
            profile,
            num_classes: 3,
            alpha: 0.25,
            gamma: 2.0,
            cls_weight: 1.0,
            bbox_weight: 2.0,
            centerness_weight: 1.0,
            target_stds: [0.1, 0.1, 0.2, 0.2],
            wh_ratio_clip: match profile {
                Profile::Paper => None,
                Profile::Upstream => Some(16.0 / 1000.0),
            },
            giou_eps: 1e-6,
            centerness_sum_floor: 1e-12,
        }
    }

    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        if self.num_classes == 0 {
            return Err(Error::param("num_classes", "must be >= 1"));
        }
        let finite_nonneg = [
            ("alpha", self.alpha),
            ("gamma", self.gamma),
            ("cls_weight", self.cls_weight),
            ("bbox_weight", self.bbox_weight),
            ("centerness_weight", self.centerness_weight),
        ];
        for (name, v) in finite_nonneg {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Error::param(
                    name,
                    format!("must be finite and >= 0, got {v}"),
                ));
            }
        }
        for (name, v) in [
            ("cls_weight", self.cls_weight),
            ("bbox_weight", self.bbox_weight),
            ("centerness_weight", self.centerness_weight),
        ] {
            crate::domain::weight(name, v)?;
        }
        if self.alpha > 1.0 {
            return Err(Error::param("alpha", "must lie in [0, 1]"));
        }
        for (i, &s) in self.target_stds.iter().enumerate() {
            if !(s.is_finite() && s > 0.0) {
                return Err(Error::param(
                    format!("target_stds[{i}]"),
                    "must be finite and > 0",
                ));
            }
        }
        if let Some(r) = self.wh_ratio_clip {
            if !(r.is_finite() && r > 0.0 && r < 1.0) {
                return Err(Error::param("wh_ratio_clip", "must lie in (0, 1)"));
            }
        }
        for (name, v) in [
            ("giou_eps", self.giou_eps),
            ("centerness_sum_floor", self.centerness_sum_floor),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::param(name, "must be finite and > 0"));
            }
        }
        Ok(())
    }

    /// The clamp bound `|ln r|`, if any.
    pub fn clamp_bound(&self) -> Option<f64> {
        self.wh_ratio_clip.map(|r| libm::log(r).abs())
    }
}

/// The inputs of `loss-2d`, borrowed.
#[derive(Clone, Copy, Debug)]
pub struct Loss2dInputs<'a> {
    /// `(A, K)` class logits, row-major.
    pub cls_logits: &'a [f64],
    /// `(A, 4, K)` box deltas, row-major: `δ[a, r, k]` at `(a·4 + r)·K + k`
    /// (upstream's `reshape(-1, 4, num_classes)` of the class-specific regression map).
    pub box_deltas: &'a [f64],
    /// `(A)` centerness logits.
    pub centerness_logits: &'a [f64],
    /// `(A)` anchors.
    pub anchors: &'a [Box2d],
    /// `(M)` ground-truth 2D boxes.
    pub gt_boxes: &'a [Box2d],
    /// `(A)` labels, `K` = background.
    pub labels: &'a [usize],
    /// `(A)` assigned ground truth (`None` = background).
    pub assigned_gt: &'a [Option<usize>],
}

/// The forward results.
#[derive(Clone, Debug, PartialEq)]
pub struct Loss2d {
    /// `L_cls`.
    pub loss_cls: f64,
    /// `L_bbox`.
    pub loss_bbox: f64,
    /// `L_ctr`.
    pub loss_centerness: f64,
    /// `L_2d = L_cls + L_bbox + L_ctr`.
    pub loss_2d: f64,
    /// `N = max(|P|, 1)`.
    pub num_pos: f64,
    /// `S` as used (after the floor rule).
    pub centerness_sum: f64,
    /// `(A)` `c_a` (0 off the positives).
    pub centerness_targets: Vec<f64>,
    /// `(A)` `T_a` (zeros off the positives).
    pub target_boxes: Vec<Box2d>,
    /// `(A)` `B_a` (zeros off the positives).
    pub pred_boxes: Vec<Box2d>,
    /// `(A)` `GIoU(B_a, T_a)` (0 off the positives).
    pub giou: Vec<f64>,
}

/// The gradients.
#[derive(Clone, Debug, PartialEq)]
pub struct Loss2dGrad {
    /// `(A, K)`.
    pub d_cls_logits: Vec<f64>,
    /// `(A, 4, K)`.
    pub d_box_deltas: Vec<f64>,
    /// `(A)`.
    pub d_centerness_logits: Vec<f64>,
}

/// The cotangents of the four outputs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Loss2dCotangents {
    /// Of `L_cls`.
    pub d_loss_cls: f64,
    /// Of `L_bbox`.
    pub d_loss_bbox: f64,
    /// Of `L_ctr`.
    pub d_loss_centerness: f64,
    /// Of `L_2d`.
    pub d_loss_2d: f64,
}

/// The stable softplus and sigmoid, and the focal term (shared with the 3D head).
pub use crate::common::logistic::{focal, sigmoid, softplus};

/// The binary cross-entropy with logits `softplus(z) − c z` and `∂/∂z = σ(z) − c`.
pub fn bce_with_logits(z: f64, c: f64) -> (f64, f64) {
    (
        z.max(0.0) - z * c + libm::log1p(libm::exp(-z.abs())),
        sigmoid(z) - c,
    )
}

/// `max(a, b)` with "the target wins ties": returns the value and whether the gradient goes
/// to `a` (the prediction).
fn max_pred(a: f64, b: f64) -> (f64, bool) {
    if a > b {
        (a, true)
    } else {
        (b, false)
    }
}

/// `min(a, b)`, ties to the target `b`.
fn min_pred(a: f64, b: f64) -> (f64, bool) {
    if a < b {
        (a, true)
    } else {
        (b, false)
    }
}

/// `GIoU(B, T)` and `∂GIoU/∂B` (module doc; kink rules there).
pub fn giou_and_gradient(b: &Box2d, t: &Box2d, eps: f64) -> (f64, [f64; 4]) {
    let area_b = (b[2] - b[0]) * (b[3] - b[1]);
    let area_t = (t[2] - t[0]) * (t[3] - t[1]);
    // Overlap.
    let (lt_x, lt_x_b) = max_pred(b[0], t[0]);
    let (lt_y, lt_y_b) = max_pred(b[1], t[1]);
    let (rb_x, rb_x_b) = min_pred(b[2], t[2]);
    let (rb_y, rb_y_b) = min_pred(b[3], t[3]);
    let (iw_raw, ih_raw) = (rb_x - lt_x, rb_y - lt_y);
    let (iw, ih) = (iw_raw.max(0.0), ih_raw.max(0.0));
    let overlap = iw * ih;
    let union_raw = area_b + area_t - overlap;
    let union_pass = union_raw >= eps;
    let union = if union_pass { union_raw } else { eps };
    let iou = overlap / union;
    // Enclosure.
    let (el_x, el_x_b) = min_pred(b[0], t[0]);
    let (el_y, el_y_b) = min_pred(b[1], t[1]);
    let (er_x, er_x_b) = max_pred(b[2], t[2]);
    let (er_y, er_y_b) = max_pred(b[3], t[3]);
    let (ew_raw, eh_raw) = (er_x - el_x, er_y - el_y);
    let (ew, eh) = (ew_raw.max(0.0), eh_raw.max(0.0));
    let enclose_raw = ew * eh;
    let enclose_pass = enclose_raw >= eps;
    let enclose = if enclose_pass { enclose_raw } else { eps };
    let giou = iou - (enclose - union) / enclose;

    // Backward, in reverse order of the lines above, for a unit cotangent of GIoU.
    let mut d = [0.0; 4];
    let g_enclose = -union / (enclose * enclose);
    let g_union = -overlap / (union * union) + 1.0 / enclose;
    let mut g_overlap = 1.0 / union;
    if enclose_pass {
        let (g_ew, g_eh) = (g_enclose * eh, g_enclose * ew);
        if ew_raw >= 0.0 {
            if er_x_b {
                d[2] += g_ew;
            }
            if el_x_b {
                d[0] -= g_ew;
            }
        }
        if eh_raw >= 0.0 {
            if er_y_b {
                d[3] += g_eh;
            }
            if el_y_b {
                d[1] -= g_eh;
            }
        }
    }
    if union_pass {
        // U = area_B + area_T − I.
        let (wb, hb) = (b[2] - b[0], b[3] - b[1]);
        d[2] += g_union * hb;
        d[0] -= g_union * hb;
        d[3] += g_union * wb;
        d[1] -= g_union * wb;
        g_overlap -= g_union;
    }
    let (g_iw, g_ih) = (g_overlap * ih, g_overlap * iw);
    if iw_raw >= 0.0 {
        if rb_x_b {
            d[2] += g_iw;
        }
        if lt_x_b {
            d[0] -= g_iw;
        }
    }
    if ih_raw >= 0.0 {
        if rb_y_b {
            d[3] += g_ih;
        }
        if lt_y_b {
            d[1] -= g_ih;
        }
    }
    (giou, d)
}

/// Whether a side `s` of a box on an anchor side `a` is outside `[r a, a / r]` (the clamp
/// of upstream's encode/decode round trip), and the side it becomes.
fn round_trip_side(side: f64, anchor_side: f64, bound: Option<f64>) -> Option<f64> {
    let b = bound?;
    let lw = libm::log(side / anchor_side);
    if lw < -b {
        Some(anchor_side * libm::exp(-b))
    } else if lw > b {
        Some(anchor_side * libm::exp(b))
    } else {
        None
    }
}

/// `T_a` of the module doc.
pub fn target_box(p: &Loss2dParams, anchor: &Box2d, gt: &Box2d) -> Box2d {
    let bound = p.clamp_bound();
    let mut t = *gt;
    for (lo, hi) in [(0, 2), (1, 3)] {
        let side = gt[hi] - gt[lo];
        if let Some(s) = round_trip_side(side, anchor[hi] - anchor[lo], bound) {
            let c = (gt[lo] + gt[hi]) * 0.5;
            t[lo] = c - s * 0.5;
            t[hi] = c + s * 0.5;
        }
    }
    t
}

/// `c_a` for the anchor centre and `T_a`; errors if the centre is not strictly inside.
pub fn centerness_target(anchor: &Box2d, t: &Box2d, a: usize) -> Result<f64> {
    let c = centre(anchor);
    let (l, tp, r, b) = (c[0] - t[0], c[1] - t[1], t[2] - c[0], t[3] - c[1]);
    if !(l > 0.0 && tp > 0.0 && r > 0.0 && b > 0.0) {
        return Err(Error::value(
            format!("anchors[{a}]"),
            format!("positive anchor's centre {c:?} is not inside its target box {t:?}"),
        ));
    }
    Ok(libm::sqrt((l.min(r) / l.max(r)) * (tp.min(b) / tp.max(b))))
}

/// The decoded prediction and what backward needs: `(B, [gw, gh], [pass_w, pass_h])`.
fn decode(p: &Loss2dParams, anchor: &Box2d, d: [f64; 4]) -> (Box2d, [f64; 2], [bool; 2]) {
    let s = p.target_stds;
    let (px, py) = ((anchor[0] + anchor[2]) * 0.5, (anchor[1] + anchor[3]) * 0.5);
    let (pw, ph) = (anchor[2] - anchor[0], anchor[3] - anchor[1]);
    let (dx, dy) = (d[0] * s[0], d[1] * s[1]);
    let mut dwh = [d[2] * s[2], d[3] * s[3]];
    let mut pass = [true, true];
    if let Some(b) = p.clamp_bound() {
        for k in 0..2 {
            pass[k] = dwh[k] >= -b && dwh[k] <= b;
            dwh[k] = dwh[k].clamp(-b, b);
        }
    }
    let gw = pw * libm::exp(dwh[0]);
    let gh = ph * libm::exp(dwh[1]);
    let gx = px + pw * dx;
    let gy = py + ph * dy;
    (
        [gx - gw * 0.5, gy - gh * 0.5, gx + gw * 0.5, gy + gh * 0.5],
        [gw, gh],
        pass,
    )
}

/// Checks shapes and the consistency of labels and assignments.
fn validate(p: &Loss2dParams, x: &Loss2dInputs) -> Result<()> {
    p.validate()?;
    let n = x.anchors.len();
    let k = p.num_classes;
    let checks = [
        ("cls_logits", x.cls_logits.len(), n * k),
        ("box_deltas", x.box_deltas.len(), n * 4 * k),
        ("centerness_logits", x.centerness_logits.len(), n),
        ("labels", x.labels.len(), n),
        ("assigned_gt", x.assigned_gt.len(), n),
    ];
    for (name, got, want) in checks {
        if got != want {
            return Err(Error::param(name, format!("{got} values, expected {want}")));
        }
    }
    for (a, b) in x.anchors.iter().enumerate() {
        if !(b[2] > b[0] && b[3] > b[1]) {
            return Err(Error::value(
                format!("anchors[{a}]"),
                format!("anchor must have x2 > x1 and y2 > y1, got {b:?}"),
            ));
        }
    }
    for (j, g) in x.gt_boxes.iter().enumerate() {
        if !(g[2] >= g[0] && g[3] >= g[1]) {
            return Err(Error::param(
                format!("gt_boxes_2d[{j}]"),
                format!("box must have x2 >= x1 and y2 >= y1, got {g:?}"),
            ));
        }
    }
    for a in 0..n {
        match (x.labels[a] < k, x.assigned_gt[a]) {
            (true, Some(j)) if j < x.gt_boxes.len() => {}
            (false, None) if x.labels[a] == k => {}
            _ => {
                return Err(Error::value(
                    format!("labels[{a}] / assigned_gt[{a}]"),
                    format!(
                        "label {} with assigned ground truth {:?}: a positive needs a label < {k} and a box index < {}, background needs label {k} and −1",
                        x.labels[a],
                        x.assigned_gt[a],
                        x.gt_boxes.len()
                    ),
                ))
            }
        }
    }
    Ok(())
}

/// The forward pass of the module doc.
pub fn forward(p: &Loss2dParams, x: &Loss2dInputs) -> Result<Loss2d> {
    forward_impl(p, x, true)
}

/// The forward pass; `with_cls = false` skips the focal sum (backward needs only `N`).
fn forward_impl(p: &Loss2dParams, x: &Loss2dInputs, with_cls: bool) -> Result<Loss2d> {
    validate(p, x)?;
    let n = x.anchors.len();
    let k = p.num_classes;
    let mut n_pos = 0usize;
    let mut cls_sum = 0.0;
    for a in 0..n {
        if x.labels[a] < k {
            n_pos += 1;
        }
        if with_cls {
            for c in 0..k {
                cls_sum += focal(x.cls_logits[a * k + c], x.labels[a] == c, p.alpha, p.gamma).0;
            }
        }
    }
    let num_pos = n_pos.max(1) as f64;
    let mut centerness_targets = vec![0.0; n];
    let mut target_boxes = vec![[0.0; 4]; n];
    let mut pred_boxes = vec![[0.0; 4]; n];
    let mut giou = vec![0.0; n];
    let mut c_sum = 0.0;
    let mut box_sum = 0.0;
    let mut ctr_sum = 0.0;
    for a in 0..n {
        let Some(j) = x.assigned_gt[a] else { continue };
        let cls = x.labels[a];
        let t = target_box(p, &x.anchors[a], &x.gt_boxes[j]);
        let c = centerness_target(&x.anchors[a], &t, a)?;
        let d = std::array::from_fn(|r| x.box_deltas[(a * 4 + r) * k + cls]);
        let (b, _, _) = decode(p, &x.anchors[a], d);
        let (g, _) = giou_and_gradient(&b, &t, p.giou_eps);
        if !g.is_finite() {
            return Err(Error::value(
                format!("box_deltas[{a}]"),
                format!("the decoded box {b:?} gives a non-finite GIoU"),
            ));
        }
        centerness_targets[a] = c;
        target_boxes[a] = t;
        pred_boxes[a] = b;
        giou[a] = g;
        c_sum += c;
        box_sum += c * (1.0 - g);
        ctr_sum += bce_with_logits(x.centerness_logits[a], c).0;
    }
    let centerness_sum = if c_sum < p.centerness_sum_floor {
        1.0
    } else {
        c_sum
    };
    let loss_cls = p.cls_weight * (cls_sum / num_pos);
    let loss_bbox = (p.bbox_weight * box_sum) / centerness_sum;
    let loss_centerness = p.centerness_weight * (ctr_sum / num_pos);
    Ok(Loss2d {
        loss_cls,
        loss_bbox,
        loss_centerness,
        loss_2d: loss_cls + loss_bbox + loss_centerness,
        num_pos,
        centerness_sum,
        centerness_targets,
        target_boxes,
        pred_boxes,
        giou,
    })
}

/// The exact gradients of `ḡ_cls L_cls + ḡ_bbox L_bbox + ḡ_ctr L_ctr + ḡ_2d L_2d`.
pub fn backward(p: &Loss2dParams, x: &Loss2dInputs, g: &Loss2dCotangents) -> Result<Loss2dGrad> {
    let f = forward_impl(p, x, false)?;
    let n = x.anchors.len();
    let k = p.num_classes;
    let g_cls = (g.d_loss_cls + g.d_loss_2d) * p.cls_weight / f.num_pos;
    let g_box = (g.d_loss_bbox + g.d_loss_2d) * p.bbox_weight / f.centerness_sum;
    let g_ctr = (g.d_loss_centerness + g.d_loss_2d) * p.centerness_weight / f.num_pos;
    let mut d_cls_logits = vec![0.0; n * k];
    let mut d_box_deltas = vec![0.0; n * 4 * k];
    let mut d_centerness_logits = vec![0.0; n];
    let s = p.target_stds;
    for a in 0..n {
        for c in 0..k {
            d_cls_logits[a * k + c] =
                g_cls * focal(x.cls_logits[a * k + c], x.labels[a] == c, p.alpha, p.gamma).1;
        }
        if x.assigned_gt[a].is_none() {
            continue;
        }
        let cls = x.labels[a];
        let c = f.centerness_targets[a];
        d_centerness_logits[a] = g_ctr * bce_with_logits(x.centerness_logits[a], c).1;
        // L_bbox = w Σ c (1 − G) / S  →  ∂/∂G = −w c / S.
        let d = std::array::from_fn(|r| x.box_deltas[(a * 4 + r) * k + cls]);
        let (b, wh, pass) = decode(p, &x.anchors[a], d);
        let (_, d_b) = giou_and_gradient(&b, &f.target_boxes[a], p.giou_eps);
        let g_giou = -g_box * c;
        let anchor = &x.anchors[a];
        let (pw, ph) = (anchor[2] - anchor[0], anchor[3] - anchor[1]);
        // x1 = gx − gw/2, x2 = gx + gw/2; gx = px + pw s0 δ0; gw = pw exp(clamp(s2 δ2)).
        let g_gx = g_giou * (d_b[0] + d_b[2]);
        let g_gy = g_giou * (d_b[1] + d_b[3]);
        let g_gw = g_giou * 0.5 * (d_b[2] - d_b[0]);
        let g_gh = g_giou * 0.5 * (d_b[3] - d_b[1]);
        let at = |r: usize| (a * 4 + r) * k + cls;
        d_box_deltas[at(0)] = g_gx * pw * s[0];
        d_box_deltas[at(1)] = g_gy * ph * s[1];
        d_box_deltas[at(2)] = if pass[0] { g_gw * wh[0] * s[2] } else { 0.0 };
        d_box_deltas[at(3)] = if pass[1] { g_gh * wh[1] * s[3] } else { 0.0 };
    }
    Ok(Loss2dGrad {
        d_cls_logits,
        d_box_deltas,
        d_centerness_logits,
    })
}
