//! Box encoding and decoding against anchors — supplementary Sec. 1, Eq. S1; spec page
//! `spec/box_coder.md`.
//!
//! ```text
//! x_t = (x_g − x_a)/d_a,  y_t = (y_g − y_a)/h_a,  z_t = (z_g − z_a)/d_a,
//! w_t = log(w_g/w_a),     l_t = log(l_g/l_a),     h_t = log(h_g/h_a),
//! θ_t = θ_g − θ_a                                                          (S1)
//! ```
//!
//! with `d_a = sqrt(l_a² + w_a²)` the anchor's BEV diagonal. The paper writes Eq. S1 in
//! the camera frame (y down, `y` the bottom of the box, `θ` the yaw about the camera y
//! axis); the authors' code (OpenPCDet's `ResidualCoder`, xy-guo/LIGA-Stereo@aee3731
//! `liga/utils/box_coder_utils.py`) applies the same formulas in the LiDAR frame to
//! centred boxes, clamps every size of box and anchor to `>= 1e-5` before encoding and
//! wraps the angle residual with `limit_period(θ_g − θ_a, offset 0.5, period 2π)`
//! (`liga/utils/common_utils.py`). [`BoxCoderParams::for_profile`] pins both readings;
//! `spec/box_coder.md` lists the differences.
//!
//! Boxes and anchors are canonical [`Box3d`]s in both profiles; the paper profile converts
//! them to the camera form ([`crate::boxes::CameraBox`]) internally. Codes are `(N, 7)`:
//!
//! * [`CoderFrame::Lidar`]: `[x_t, y_t, z_t, dx_t, dy_t, dz_t, r_t]` (LiDAR axes),
//!   `x_t = (x_g − x_a)/d_a`, `y_t = (y_g − y_a)/d_a`, `z_t = (z_g − z_a)/dz_a`.
//! * [`CoderFrame::Camera`]: `[x_t, y_t, z_t, w_t, l_t, h_t, θ_t]` exactly as Eq. S1.
//!
//! Backward: [`encode_backward`] returns `d_boxes` from `d_codes`, [`decode_backward`]
//! returns `d_codes` from `d_boxes`; anchors are constants (no gradient, as upstream,
//! where anchors do not require gradients).

pub mod cases;
pub mod f32_model;
pub mod op;

use ndarray::{Array2, ArrayView2};
use serde::{Deserialize, Serialize};

use crate::boxes::{Box3d, CameraBox};
use crate::profile::Profile;
use crate::{Error, Result};

/// Upstream's size floor before encoding: `torch.clamp_min(..., min=1e-5)` on columns
/// 3..6 of both boxes and anchors (`ResidualCoder.encode_torch`).
pub const UPSTREAM_SIZE_FLOOR: f64 = 1e-5;

/// The period of upstream's angle wrap, `np.pi * 2` (the same f64 as `TAU`).
pub const ANGLE_PERIOD: f64 = core::f64::consts::TAU;

/// The offset of upstream's angle wrap (`offset=0.5`): residuals land in `[−π, π)`.
pub const ANGLE_OFFSET: f64 = 0.5;

/// Which frame and field order the residuals are taken in.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CoderFrame {
    /// OpenPCDet's LiDAR-frame residuals of centred boxes.
    Lidar,
    /// The paper's camera-frame residuals of bottom-centred boxes (Eq. S1 as printed).
    Camera,
}

/// Parameters of Eq. S1.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoxCoderParams {
    /// The profile these values were taken from (provenance only).
    pub profile: Profile,
    /// The frame of the residuals.
    pub frame: CoderFrame,
    /// Encoding wraps the angle residual with `limit_period(v, 0.5, 2π)` into `[−π, π)`.
    /// Decoding never wraps (upstream `decode_torch` returns `r_t + r_a`).
    pub wrap_angle: bool,
    /// Encoding clamps every size of box and anchor to `>= size_floor`; `0` disables it.
    pub size_floor: f64,
}

impl BoxCoderParams {
    /// Paper: camera frame, no wrap, no floor. Upstream: LiDAR frame, wrap, floor 1e-5.
    pub fn for_profile(profile: Profile) -> Self {
        match profile {
            Profile::Paper => BoxCoderParams {
                profile,
                frame: CoderFrame::Camera,
                wrap_angle: false,
                size_floor: 0.0,
            },
            Profile::Upstream => BoxCoderParams {
                profile,
                frame: CoderFrame::Lidar,
                wrap_angle: true,
                size_floor: UPSTREAM_SIZE_FLOOR,
            },
        }
    }

    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        if !(self.size_floor.is_finite() && self.size_floor >= 0.0) {
            return Err(Error::param(
                "size_floor",
                format!("must be finite and >= 0, got {:?}", self.size_floor),
            ));
        }
        Ok(())
    }
}

/// Upstream's `limit_period(v, offset, period) = v − floor(v/period + offset) · period`.
pub fn limit_period(v: f64, offset: f64, period: f64) -> f64 {
    v - libm::floor(v / period + offset) * period
}

/// The seven quantities Eq. S1 works on, in the frame of `params.frame`, in the order of
/// the codes: Lidar `[x, y, z, dx, dy, dz, heading]`; Camera `[x, y, z, w, l, h, θ]`.
fn coder_form(frame: CoderFrame, b: &Box3d) -> [f64; 7] {
    match frame {
        CoderFrame::Lidar => b.to_array(),
        CoderFrame::Camera => b.to_camera().to_array(),
    }
}

fn from_coder_form(frame: CoderFrame, a: [f64; 7]) -> Box3d {
    match frame {
        CoderFrame::Lidar => Box3d::from_array(a),
        CoderFrame::Camera => Box3d::from_camera(&CameraBox::from_array(a)),
    }
}

/// Indices, in the coder form, of: the two BEV position terms divided by `d_a`, the
/// vertical term divided by the anchor height, the three sizes, the angle; and which
/// sizes make the diagonal.
struct Layout {
    bev: [usize; 2],
    vertical: usize,
    /// Sizes `(length, width)` making `d_a`.
    diag: [usize; 2],
    height: usize,
}

fn layout(frame: CoderFrame) -> Layout {
    match frame {
        // [x, y, z, dx, dy, dz, h]: x, y over d_a = sqrt(dx² + dy²); z over dz.
        CoderFrame::Lidar => Layout {
            bev: [0, 1],
            vertical: 2,
            diag: [3, 4],
            height: 5,
        },
        // [x, y, z, w, l, h, θ]: x, z over d_a = sqrt(l² + w²); y over h.
        CoderFrame::Camera => Layout {
            bev: [0, 2],
            vertical: 1,
            diag: [4, 3],
            height: 5,
        },
    }
}

fn diagonal(a: &[f64; 7], lay: &Layout) -> f64 {
    let (l, w) = (a[lay.diag[0]], a[lay.diag[1]]);
    (l * l + w * w).sqrt()
}

/// Encodes one box against one anchor (both valid). Returns the code.
pub fn encode_one(params: &BoxCoderParams, g: &Box3d, a: &Box3d) -> [f64; 7] {
    let lay = layout(params.frame);
    let mut gv = coder_form(params.frame, g);
    let mut av = coder_form(params.frame, a);
    for k in 3..6 {
        gv[k] = gv[k].max(params.size_floor);
        av[k] = av[k].max(params.size_floor);
    }
    let d_a = diagonal(&av, &lay);
    let mut t = [0.0; 7];
    for &k in &lay.bev {
        t[k] = (gv[k] - av[k]) / d_a;
    }
    t[lay.vertical] = (gv[lay.vertical] - av[lay.vertical]) / av[lay.height];
    for k in 3..6 {
        t[k] = libm::log(gv[k] / av[k]);
    }
    let r = gv[6] - av[6];
    t[6] = if params.wrap_angle {
        limit_period(r, ANGLE_OFFSET, ANGLE_PERIOD)
    } else {
        r
    };
    t
}

/// Backward of [`encode_one`] with respect to the box: `d_box` from `d_code`.
///
/// The size floor passes the gradient where the size is `>= size_floor` (as
/// `torch.clamp_min`), and the angle wrap has derivative 1 (its jumps are at
/// `θ_g − θ_a = π + 2πk`, where the one-sided derivatives are both 1).
pub fn encode_one_backward(
    params: &BoxCoderParams,
    g: &Box3d,
    a: &Box3d,
    d_code: &[f64; 7],
) -> [f64; 7] {
    let lay = layout(params.frame);
    let gv = coder_form(params.frame, g);
    let mut av = coder_form(params.frame, a);
    for v in av.iter_mut().take(6).skip(3) {
        *v = v.max(params.size_floor);
    }
    let d_a = diagonal(&av, &lay);
    // Gradient with respect to the coder form of g.
    let mut d_gv = [0.0; 7];
    for &k in &lay.bev {
        d_gv[k] = d_code[k] / d_a;
    }
    d_gv[lay.vertical] = d_code[lay.vertical] / av[lay.height];
    for k in 3..6 {
        if gv[k] >= params.size_floor {
            // log(g/a): 1/g.
            d_gv[k] = d_code[k] / gv[k];
        }
    }
    d_gv[6] = d_code[6];
    coder_form_backward(params.frame, d_gv)
}

/// The transpose of the Jacobian of [`coder_form`] (a fixed linear map): the gradient
/// with respect to the canonical box from the gradient with respect to the coder form.
fn coder_form_backward(frame: CoderFrame, d: [f64; 7]) -> [f64; 7] {
    match frame {
        CoderFrame::Lidar => d,
        // Camera form of a canonical box: x_c = −y, y_c = −(z − dz/2), z_c = x,
        // w = dy, l = dx, h = dz, θ = −heading − π/2.
        CoderFrame::Camera => {
            let [dxc, dyc, dzc, dw, dl, dh, dth] = d;
            [dzc, -dxc, -dyc, dl, dw, dh + 0.5 * dyc, -dth]
        }
    }
}

/// Decodes one code against one anchor: the inverse of [`encode_one`] (without the wrap,
/// and for boxes whose sizes are above the floor).
pub fn decode_one(params: &BoxCoderParams, t: &[f64; 7], a: &Box3d) -> Box3d {
    let lay = layout(params.frame);
    let av = coder_form(params.frame, a);
    let d_a = diagonal(&av, &lay);
    let mut gv = [0.0; 7];
    for &k in &lay.bev {
        gv[k] = t[k] * d_a + av[k];
    }
    gv[lay.vertical] = t[lay.vertical] * av[lay.height] + av[lay.vertical];
    for k in 3..6 {
        gv[k] = libm::exp(t[k]) * av[k];
    }
    gv[6] = t[6] + av[6];
    from_coder_form(params.frame, gv)
}

/// Backward of [`decode_one`]: `d_code` from `d_box` (canonical order).
pub fn decode_one_backward(
    params: &BoxCoderParams,
    t: &[f64; 7],
    a: &Box3d,
    d_box: &[f64; 7],
) -> [f64; 7] {
    let lay = layout(params.frame);
    let av = coder_form(params.frame, a);
    let d_a = diagonal(&av, &lay);
    // Gradient with respect to the decoded coder form: the transpose of the inverse
    // conversion (from_coder_form).
    let d_gv = from_coder_form_backward(params.frame, d_box);
    let mut d_t = [0.0; 7];
    for &k in &lay.bev {
        d_t[k] = d_gv[k] * d_a;
    }
    d_t[lay.vertical] = d_gv[lay.vertical] * av[lay.height];
    for k in 3..6 {
        // g = exp(t) · a: ∂g/∂t = exp(t) · a.
        d_t[k] = d_gv[k] * (libm::exp(t[k]) * av[k]);
    }
    d_t[6] = d_gv[6];
    d_t
}

/// The transpose of the Jacobian of [`from_coder_form`].
fn from_coder_form_backward(frame: CoderFrame, d: &[f64; 7]) -> [f64; 7] {
    match frame {
        CoderFrame::Lidar => *d,
        // Canonical from camera form: x = z_c, y = −x_c, z = −y_c + h/2, dx = l,
        // dy = w, dz = h, heading = −(θ + π/2).
        CoderFrame::Camera => {
            let [dx, dy, dz, ddx, ddy, ddz, dh] = *d;
            [-dy, -dz, dx, ddy, ddx, ddz + 0.5 * dz, -dh]
        }
    }
}

fn check_rows(name: &str, t: ArrayView2<f64>, n: usize) -> Result<()> {
    if t.shape() != [n, 7] {
        return Err(Error::shape(
            name,
            format!("(N, 7) with N = {n}"),
            t.shape(),
        ));
    }
    crate::tensor::ensure_finite(name, &t)
}

fn validate_boxes(name: &str, boxes: &[Box3d]) -> Result<()> {
    for (i, b) in boxes.iter().enumerate() {
        b.validate(&format!("{name}[{i}]"))?;
    }
    Ok(())
}

fn same_len(boxes: &[Box3d], anchors: &[Box3d]) -> Result<()> {
    if boxes.len() != anchors.len() {
        return Err(Error::shape(
            "anchors",
            format!("(N, 7) with N = {} (one anchor per box)", boxes.len()),
            &[anchors.len(), 7],
        ));
    }
    Ok(())
}

/// Encodes `boxes` `(N)` against `anchors` `(N)`: codes `(N, 7)`.
///
/// ```
/// use liga_ref::boxes::Box3d;
/// use liga_ref::box_coder::{encode, BoxCoderParams};
/// use liga_ref::profile::Profile;
/// let anchor = Box3d::from_array([10.0, 2.0, -1.0, 3.9, 1.6, 1.56, 0.0]);
/// let codes = encode(&BoxCoderParams::for_profile(Profile::Upstream), &[anchor], &[anchor]).unwrap();
/// assert!(codes.iter().all(|&c| c == 0.0));
/// ```
pub fn encode(params: &BoxCoderParams, boxes: &[Box3d], anchors: &[Box3d]) -> Result<Array2<f64>> {
    params.validate()?;
    same_len(boxes, anchors)?;
    validate_boxes("boxes", boxes)?;
    validate_boxes("anchors", anchors)?;
    let mut out = Array2::zeros((boxes.len(), 7));
    for (i, (g, a)) in boxes.iter().zip(anchors).enumerate() {
        for (k, v) in encode_one(params, g, a).into_iter().enumerate() {
            out[[i, k]] = v;
        }
    }
    Ok(out)
}

/// Backward of [`encode`]: `d_codes` `(N, 7)` gives `d_boxes` `(N, 7)`.
///
/// ```
/// use liga_ref::boxes::Box3d;
/// use liga_ref::box_coder::{encode_backward, BoxCoderParams};
/// use liga_ref::profile::Profile;
/// let a = Box3d::from_array([10.0, 2.0, -1.0, 3.0, 4.0, 1.5, 0.0]);
/// let d = ndarray::Array2::from_shape_vec((1, 7), vec![1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]).unwrap();
/// let g = encode_backward(&BoxCoderParams::for_profile(Profile::Upstream), &[a], &[a], d.view()).unwrap();
/// assert_eq!(g[[0, 0]], 1.0 / 5.0); // x_t = (x_g − x_a) / d_a, d_a = 5
/// ```
pub fn encode_backward(
    params: &BoxCoderParams,
    boxes: &[Box3d],
    anchors: &[Box3d],
    d_codes: ArrayView2<f64>,
) -> Result<Array2<f64>> {
    params.validate()?;
    same_len(boxes, anchors)?;
    validate_boxes("boxes", boxes)?;
    validate_boxes("anchors", anchors)?;
    check_rows("d_codes", d_codes, boxes.len())?;
    let mut out = Array2::zeros((boxes.len(), 7));
    for (i, (g, a)) in boxes.iter().zip(anchors).enumerate() {
        let d = row(d_codes, i);
        for (k, v) in encode_one_backward(params, g, a, &d)
            .into_iter()
            .enumerate()
        {
            out[[i, k]] = v;
        }
    }
    Ok(out)
}

fn row(t: ArrayView2<f64>, i: usize) -> [f64; 7] {
    let mut r = [0.0; 7];
    for (k, v) in r.iter_mut().enumerate() {
        *v = t[[i, k]];
    }
    r
}

/// Decodes `codes` `(N, 7)` against `anchors` `(N)`: boxes `(N)`. A decoded size that
/// overflows (`exp` of a large code) is an error naming `decoded[i].field`.
///
/// ```
/// use liga_ref::boxes::Box3d;
/// use liga_ref::box_coder::{decode, encode, BoxCoderParams};
/// use liga_ref::profile::Profile;
/// let p = BoxCoderParams::for_profile(Profile::Paper);
/// let a = Box3d::from_array([10.0, 2.0, -1.0, 3.9, 1.6, 1.56, 0.0]);
/// let g = Box3d::from_array([11.0, 1.5, -0.8, 4.2, 1.7, 1.5, 0.4]);
/// let back = decode(&p, encode(&p, &[g], &[a]).unwrap().view(), &[a]).unwrap();
/// assert!((back[0].x - g.x).abs() < 1e-14);
/// ```
pub fn decode(
    params: &BoxCoderParams,
    codes: ArrayView2<f64>,
    anchors: &[Box3d],
) -> Result<Vec<Box3d>> {
    params.validate()?;
    validate_boxes("anchors", anchors)?;
    check_rows("codes", codes, anchors.len())?;
    let mut out = Vec::with_capacity(anchors.len());
    for (i, a) in anchors.iter().enumerate() {
        let b = decode_one(params, &row(codes, i), a);
        b.validate(&format!("decoded[{i}]"))?;
        out.push(b);
    }
    Ok(out)
}

/// Backward of [`decode`]: `d_boxes` `(N, 7)` gives `d_codes` `(N, 7)`.
///
/// ```
/// use liga_ref::boxes::Box3d;
/// use liga_ref::box_coder::{decode_backward, BoxCoderParams};
/// use liga_ref::profile::Profile;
/// let a = Box3d::from_array([10.0, 2.0, -1.0, 3.0, 4.0, 1.5, 0.0]);
/// let codes = ndarray::Array2::zeros((1, 7));
/// let mut d = ndarray::Array2::zeros((1, 7));
/// d[[0, 3]] = 1.0;
/// let g = decode_backward(&BoxCoderParams::for_profile(Profile::Upstream), codes.view(), &[a], d.view()).unwrap();
/// assert_eq!(g[[0, 3]], 3.0); // dx_g = exp(dx_t) · dx_a
/// ```
pub fn decode_backward(
    params: &BoxCoderParams,
    codes: ArrayView2<f64>,
    anchors: &[Box3d],
    d_boxes: ArrayView2<f64>,
) -> Result<Array2<f64>> {
    params.validate()?;
    validate_boxes("anchors", anchors)?;
    check_rows("codes", codes, anchors.len())?;
    check_rows("d_boxes", d_boxes, anchors.len())?;
    let mut out = Array2::zeros((anchors.len(), 7));
    for (i, a) in anchors.iter().enumerate() {
        let d = decode_one_backward(params, &row(codes, i), a, &row(d_boxes, i));
        for (k, v) in d.into_iter().enumerate() {
            out[[i, k]] = v;
        }
    }
    Ok(out)
}
