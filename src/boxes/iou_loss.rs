//! The rotated-IoU regression loss — supplementary Eq. S2; spec page `spec/iou3d.md`
//! (section "IoU loss").
//!
//! ```text
//! L_reg^IoU = 1 − IoU_3d(decode(δ_p, ξ_a), ξ_g)                                  (S2)
//! ```
//!
//! over the positive anchors, each weighted: `loss[i] = w[i] · (1 − IoU_3d(decode(δ_p[i],
//! a[i]), g[i]))`. The decoder is [`crate::box_coder`], the IoU [`crate::iou3d`]. The
//! exact gradient flows back through the IoU and the decoder to `δ_p`; `g`, `a` and `w`
//! are constants.
//!
//! Besides the exact gradient, [`backward`] also returns **upstream's gradient**: the
//! authors' IoU has no analytic backward; it takes central differences of the IoU with
//! respect to the seven parameters of the decoded prediction with step `1e-3`
//! (xy-guo/LIGA-Stereo@aee3731, `liga/ops/iou3d_nms/iou3d_nms_utils.py`
//! `BoxesIou3dDifferentiableFunction.backward` and `numerical_jaccobian.py`), and
//! autograd carries that through the decoder. The oracle evaluates those central
//! differences in f64 on the exact IoU (see `spec/iou3d.md` for why not float32), so this
//! output shows the step's truncation error and the kinks it straddles, not the float32
//! noise or the 1 cm margin.
//!
//! Batch normalisation (`/ batch_size`) and the loss weight `λ_reg^IoU` are outside this
//! op; upstream's replacement of NaN targets by the prediction is not reproduced (a NaN
//! target is an error).

pub mod cases;
pub mod f32_model;
pub mod op;

use ndarray::{Array1, Array2, ArrayView2};
use serde::{Deserialize, Serialize};

use crate::box_coder::{decode_one, decode_one_backward, BoxCoderParams};
use crate::boxes::Box3d;
use crate::iou3d::{iou_pair, iou_pair_backward, Iou3dParams};
use crate::profile::Profile;
use crate::{Error, Result};

/// Upstream's central-difference step, `eps=1e-3` in `get_numerical_jacobian`
/// (`liga/ops/iou3d_nms/numerical_jaccobian.py`, called from `iou3d_nms_utils.py`).
pub const UPSTREAM_FD_STEP: f64 = 1e-3;

/// Parameters of Eq. S2.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IouLossParams {
    /// The profile these values were taken from (provenance only).
    pub profile: Profile,
    /// The decoder.
    pub coder: BoxCoderParams,
    /// The IoU.
    pub iou: Iou3dParams,
    /// The step of the upstream-style central difference (an output beside the exact
    /// gradient; it does not change the loss or the exact gradient).
    pub fd_step: f64,
}

impl IouLossParams {
    /// The profile's decoder and IoU; `fd_step = 1e-3` in both (upstream's gradient is
    /// reported in both profiles).
    pub fn for_profile(profile: Profile) -> Self {
        IouLossParams {
            profile,
            coder: BoxCoderParams::for_profile(profile),
            iou: Iou3dParams::for_profile(profile),
            fd_step: UPSTREAM_FD_STEP,
        }
    }

    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        self.coder.validate()?;
        self.iou.validate()?;
        if !(self.fd_step.is_finite() && self.fd_step > 0.0) {
            return Err(Error::param(
                "fd_step",
                format!("must be finite and > 0, got {:?}", self.fd_step),
            ));
        }
        Ok(())
    }
}

/// Forward outputs.
#[derive(Clone, Debug, PartialEq)]
pub struct IouLossForward {
    /// `loss[i] = w[i] (1 − IoU_i)`, `(N)`.
    pub loss: Array1<f64>,
    /// `IoU_i`, `(N)`.
    pub iou: Array1<f64>,
    /// The decoded predictions `(N, 7)`.
    pub pred_boxes: Array2<f64>,
}

/// Backward outputs.
#[derive(Clone, Debug, PartialEq)]
pub struct IouLossGrads {
    /// The exact `∂L/∂δ_p`, `(N, 7)`.
    pub d_deltas: Array2<f64>,
    /// Upstream's gradient: central differences (step `fd_step`) of the IoU with respect
    /// to the decoded prediction, times `−w d_loss`, then exactly through the decoder,
    /// `(N, 7)`.
    pub d_deltas_upstream_fd: Array2<f64>,
}

fn row(t: ArrayView2<f64>, i: usize) -> [f64; 7] {
    let mut r = [0.0; 7];
    for (k, v) in r.iter_mut().enumerate() {
        *v = t[[i, k]];
    }
    r
}

fn check_inputs(
    params: &IouLossParams,
    deltas: ArrayView2<f64>,
    anchors: &[Box3d],
    gt: &[Box3d],
    weights: &[f64],
) -> Result<usize> {
    params.validate()?;
    let n = anchors.len();
    if deltas.shape() != [n, 7] {
        return Err(Error::shape(
            "deltas",
            format!("(N, 7) with N = {n} (the number of anchors)"),
            deltas.shape(),
        ));
    }
    crate::tensor::ensure_finite("deltas", &deltas)?;
    if gt.len() != n {
        return Err(Error::shape(
            "gt_boxes",
            format!("(N, 7) with N = {n}"),
            &[gt.len(), 7],
        ));
    }
    if weights.len() != n {
        return Err(Error::shape(
            "weights",
            format!("(N) with N = {n}"),
            &[weights.len()],
        ));
    }
    for (i, &w) in weights.iter().enumerate() {
        if !w.is_finite() {
            return Err(Error::NonFinite {
                tensor: "weights".into(),
                index: vec![i],
                value: w,
            });
        }
    }
    for (i, a) in anchors.iter().enumerate() {
        a.validate(&format!("anchors[{i}]"))?;
    }
    for (i, g) in gt.iter().enumerate() {
        g.validate(&format!("gt_boxes[{i}]"))?;
    }
    Ok(n)
}

/// Decodes and validates the predictions.
fn decode_all(
    params: &IouLossParams,
    deltas: ArrayView2<f64>,
    anchors: &[Box3d],
) -> Result<Vec<Box3d>> {
    let mut out = Vec::with_capacity(anchors.len());
    for (i, a) in anchors.iter().enumerate() {
        let p = decode_one(&params.coder, &row(deltas, i), a);
        p.validate(&format!("pred_boxes[{i}]"))?;
        out.push(p);
    }
    Ok(out)
}

/// Eq. S2 over `N` positive anchors: `deltas` `(N, 7)`, `anchors`, `gt` `(N)`, `weights`
/// `(N)`.
///
/// ```
/// use liga_ref::boxes::Box3d;
/// use liga_ref::iou_loss::{forward, IouLossParams};
/// use liga_ref::profile::Profile;
/// let a = Box3d::from_array([10.0, 2.0, -1.0, 3.9, 1.6, 1.56, 0.0]);
/// let out = forward(&IouLossParams::for_profile(Profile::Upstream),
///     ndarray::Array2::zeros((1, 7)).view(), &[a], &[a], &[0.5]).unwrap();
/// assert_eq!(out.loss[0], 0.0);
/// ```
pub fn forward(
    params: &IouLossParams,
    deltas: ArrayView2<f64>,
    anchors: &[Box3d],
    gt: &[Box3d],
    weights: &[f64],
) -> Result<IouLossForward> {
    let n = check_inputs(params, deltas, anchors, gt, weights)?;
    let preds = decode_all(params, deltas, anchors)?;
    let mut loss = Array1::zeros(n);
    let mut iou = Array1::zeros(n);
    for i in 0..n {
        let v = iou_pair(&params.iou, &preds[i], &gt[i]).iou;
        iou[i] = v;
        loss[i] = weights[i] * (1.0 - v);
    }
    Ok(IouLossForward {
        loss,
        iou,
        pred_boxes: crate::boxes::boxes_to_rows(&preds),
    })
}

/// Backward of [`forward`] given `d_loss` `(N)`: the exact gradient and upstream's
/// finite-difference gradient with respect to `deltas`.
///
/// ```
/// use liga_ref::boxes::Box3d;
/// use liga_ref::iou_loss::{backward, IouLossParams};
/// use liga_ref::profile::Profile;
/// let a = Box3d::from_array([10.0, 2.0, -1.0, 3.9, 1.6, 1.56, 0.0]);
/// let g = Box3d::from_array([10.4, 2.2, -0.9, 4.0, 1.7, 1.5, 0.2]);
/// let p = IouLossParams::for_profile(Profile::Upstream);
/// let grads = backward(&p, ndarray::Array2::zeros((1, 7)).view(), &[a], &[g], &[1.0], &[1.0]).unwrap();
/// // The upstream-style difference is close to the exact gradient away from kinks.
/// for (e, f) in grads.d_deltas.iter().zip(grads.d_deltas_upstream_fd.iter()) {
///     assert!((e - f).abs() < 1e-4);
/// }
/// ```
pub fn backward(
    params: &IouLossParams,
    deltas: ArrayView2<f64>,
    anchors: &[Box3d],
    gt: &[Box3d],
    weights: &[f64],
    d_loss: &[f64],
) -> Result<IouLossGrads> {
    let n = check_inputs(params, deltas, anchors, gt, weights)?;
    if d_loss.len() != n {
        return Err(Error::shape(
            "d_loss",
            format!("(N) with N = {n}"),
            &[d_loss.len()],
        ));
    }
    for (i, &g) in d_loss.iter().enumerate() {
        if !g.is_finite() {
            return Err(Error::NonFinite {
                tensor: "d_loss".into(),
                index: vec![i],
                value: g,
            });
        }
    }
    let preds = decode_all(params, deltas, anchors)?;
    let mut d_deltas = Array2::zeros((n, 7));
    let mut d_fd = Array2::zeros((n, 7));
    for i in 0..n {
        // loss = w (1 − IoU): ∂loss/∂IoU = −w.
        let d_iou = -weights[i] * d_loss[i];
        let (d_pred, _) = iou_pair_backward(&params.iou, &preds[i], &gt[i], d_iou);
        let t = row(deltas, i);
        let exact = decode_one_backward(&params.coder, &t, &anchors[i], &d_pred);
        let jac = upstream_fd_jacobian(params, &preds[i], &gt[i], i)?;
        let d_pred_fd = jac.map(|j| j * d_iou);
        let fd = decode_one_backward(&params.coder, &t, &anchors[i], &d_pred_fd);
        for k in 0..7 {
            d_deltas[[i, k]] = exact[k];
            d_fd[[i, k]] = fd[k];
        }
    }
    Ok(IouLossGrads {
        d_deltas,
        d_deltas_upstream_fd: d_fd,
    })
}

/// The exact gradient of [`backward`] alone (`d_deltas`, `(N, 7)`), without upstream's
/// finite differences: for callers that only need the exact gradient and whose boxes
/// may be smaller than the difference step (the detection loss, `crate::det_loss`).
pub fn backward_exact(
    params: &IouLossParams,
    deltas: ArrayView2<f64>,
    anchors: &[Box3d],
    gt: &[Box3d],
    weights: &[f64],
    d_loss: &[f64],
) -> Result<Array2<f64>> {
    let n = check_inputs(params, deltas, anchors, gt, weights)?;
    if d_loss.len() != n {
        return Err(Error::shape(
            "d_loss",
            format!("(N) with N = {n}"),
            &[d_loss.len()],
        ));
    }
    let preds = decode_all(params, deltas, anchors)?;
    let mut d_deltas = Array2::zeros((n, 7));
    for i in 0..n {
        let d_iou = -weights[i] * d_loss[i];
        let (d_pred, _) = iou_pair_backward(&params.iou, &preds[i], &gt[i], d_iou);
        let exact = decode_one_backward(&params.coder, &row(deltas, i), &anchors[i], &d_pred);
        for k in 0..7 {
            d_deltas[[i, k]] = exact[k];
        }
    }
    Ok(d_deltas)
}

/// Upstream's numerical Jacobian of `IoU(pred, gt)` with respect to the seven parameters
/// of `pred`: `(IoU(pred + h e_k) − IoU(pred − h e_k)) / (2h)`, evaluated in f64 on the
/// exact IoU. A perturbation that makes a size non-positive is an error naming the box.
pub fn upstream_fd_jacobian(
    params: &IouLossParams,
    pred: &Box3d,
    gt: &Box3d,
    index: usize,
) -> Result<[f64; 7]> {
    let h = params.fd_step;
    let x = pred.to_array();
    let mut jac = [0.0; 7];
    for k in 0..7 {
        let mut plus = x;
        let mut minus = x;
        plus[k] = x[k] + h;
        minus[k] = x[k] - h;
        if (3..6).contains(&k) && minus[k] <= 0.0 {
            return Err(Error::param(
                "fd_step",
                format!(
                    "the central-difference step {h} makes pred_boxes[{index}].{} non-positive ({})",
                    crate::boxes::BOX_FIELDS[k],
                    minus[k]
                ),
            ));
        }
        let (bp, bm) = (Box3d::from_array(plus), Box3d::from_array(minus));
        let up = iou_pair(&params.iou, &bp, gt).iou;
        let down = iou_pair(&params.iou, &bm, gt).iou;
        jac[k] = (up - down) / (2.0 * h);
    }
    Ok(jac)
}
