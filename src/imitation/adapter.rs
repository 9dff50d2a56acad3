//! The imitation adapter `g` of Eq. 4 — paper Sec. 3.2; spec page `spec/imitation.md`.
//!
//! ```text
//! g(F)[n, o, s] = act( Σ_i W[o, i] · F[n, i, s] + b[o] )
//! ```
//!
//! a convolution with kernel size 1 (weight `W` `(C_out, C_in)`, bias `b` `(C_out)`)
//! followed by an optional ReLU (`act = max(·, 0)`, else the identity). `s` runs over
//! every spatial position: the feature is `(N, C_in, Y, X)` (2D, upstream
//! `nn.Conv2d(k=1)`) or `(N, C_in, Z, Y, X)` (3D, `nn.Conv3d(k=1)`); the output has the
//! same layout with `C_out` channels. (Upstream builds it in
//! `liga/models/dense_heads/anchor_head_template.py`, xy-guo/LIGA-Stereo@aee3731.)
//!
//! Evaluation order, fixed: `acc = +0`, then `acc += W[o, i] · F[n, i, s]` for `i`
//! ascending, then `acc + b[o]`, then the ReLU.
//!
//! ReLU at exactly 0: the value is 0 and the derivative is taken as **0** (PyTorch's
//! convention, `threshold_backward` passes the gradient only where the input is `> 0`).

use ndarray::{ArrayD, ArrayView1, ArrayView2, ArrayViewD, IxDyn};

use crate::tensor::{ensure_finite, ensure_shape};
use crate::{Error, Result};

/// The sizes of an adapter call: `(N, C_in, spatial…)` in, `(N, C_out, spatial…)` out.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct AdapterLayout {
    /// `N`.
    pub batch: usize,
    /// `C_in`.
    pub c_in: usize,
    /// `C_out`.
    pub c_out: usize,
    /// The spatial extents, `[Y, X]` or `[Z, Y, X]`.
    pub spatial: Vec<usize>,
    /// Their product `S`: the number of cells per sample and channel.
    pub cells: usize,
}

impl AdapterLayout {
    /// The output shape `(N, C_out, spatial…)`.
    pub fn output_shape(&self) -> Vec<usize> {
        let mut s = vec![self.batch, self.c_out];
        s.extend_from_slice(&self.spatial);
        s
    }
}

/// Checks `feature` `(N, C_in, Y, X)` or `(N, C_in, Z, Y, X)`, `weight` `(C_out, C_in)`,
/// `bias` `(C_out)`, all finite; `name` is the feature's tensor name for errors.
pub fn check(
    name: &str,
    feature: &ArrayViewD<f64>,
    weight: &ArrayView2<f64>,
    bias: &ArrayView1<f64>,
) -> Result<AdapterLayout> {
    let shape = feature.shape();
    if !(shape.len() == 4 || shape.len() == 5) || shape.contains(&0) {
        return Err(Error::shape(
            name,
            "(N, C, Y, X) or (N, C, Z, Y, X) with every extent >= 1",
            shape,
        ));
    }
    let (c_out, c_in) = weight.dim();
    ensure_shape(
        "weight",
        weight,
        &[c_out.max(1), shape[1]],
        "(C_out, C_in) with C_out >= 1",
    )?;
    ensure_shape("bias", bias, &[c_out], "(C_out)")?;
    ensure_finite(name, feature)?;
    ensure_finite("weight", weight)?;
    ensure_finite("bias", bias)?;
    let spatial = shape[2..].to_vec();
    Ok(AdapterLayout {
        batch: shape[0],
        c_in,
        c_out,
        cells: spatial.iter().product(),
        spatial,
    })
}

/// The pre-activation `Σ_i W[o, i] · F[n, i, s] + b[o]` at one cell, in the documented
/// order. `f`, `w`, `b` are the row-major data of feature, weight and bias.
#[inline]
pub(crate) fn pre_activation(
    f: &[f64],
    w: &[f64],
    b: &[f64],
    lay: &AdapterLayout,
    n: usize,
    o: usize,
    s: usize,
) -> f64 {
    let mut acc = 0.0;
    let base = n * lay.c_in * lay.cells + s;
    for i in 0..lay.c_in {
        acc += w[o * lay.c_in + i] * f[base + i * lay.cells];
    }
    acc + b[o]
}

/// The activation.
#[inline]
pub(crate) fn activate(z: f64, relu: bool) -> f64 {
    if relu && z <= 0.0 {
        0.0
    } else {
        z
    }
}

/// The activation's derivative factor (0 at and below 0 for the ReLU).
#[inline]
pub(crate) fn activation_passes(z: f64, relu: bool) -> bool {
    !relu || z > 0.0
}

/// The adapter, forward.
///
/// * `feature` — `F`, `(N, C_in, Y, X)` or `(N, C_in, Z, Y, X)`, finite.
/// * `weight` — `W`, `(C_out, C_in)`; `bias` — `b`, `(C_out)`.
/// * `relu` — whether the ReLU follows the convolution.
/// * returns `g(F)`, `(N, C_out, …)` with the spatial extents of `feature`.
///
/// ```
/// use liga_ref::adapter::forward;
/// use ndarray::{arr1, arr2, ArrayD, IxDyn};
///
/// // Two input channels, one output channel, a 1 x 1 x 2 map.
/// let f = ArrayD::from_shape_vec(IxDyn(&[1, 2, 1, 2]), vec![1.0, 2.0, 10.0, 20.0]).unwrap();
/// let w = arr2(&[[0.5, -1.0]]);
/// let b = arr1(&[3.0]);
/// let g = forward(f.view(), w.view(), b.view(), false).unwrap();
/// assert_eq!(g.as_slice().unwrap(), &[0.5 - 10.0 + 3.0, 1.0 - 20.0 + 3.0]);
/// let g = forward(f.view(), w.view(), b.view(), true).unwrap();
/// assert_eq!(g.as_slice().unwrap(), &[0.0, 0.0]);
/// ```
pub fn forward(
    feature: ArrayViewD<f64>,
    weight: ArrayView2<f64>,
    bias: ArrayView1<f64>,
    relu: bool,
) -> Result<ArrayD<f64>> {
    let lay = check("feature", &feature, &weight, &bias)?;
    let f = feature.as_standard_layout();
    let f = f.as_slice().expect("standard layout");
    let w = weight.as_standard_layout();
    let w = w.as_slice().expect("standard layout");
    let b = bias.to_vec();
    let mut out = vec![0.0; lay.batch * lay.c_out * lay.cells];
    for n in 0..lay.batch {
        for o in 0..lay.c_out {
            let row = (n * lay.c_out + o) * lay.cells;
            for s in 0..lay.cells {
                out[row + s] = activate(pre_activation(f, w, &b, &lay, n, o, s), relu);
            }
        }
    }
    Ok(ArrayD::from_shape_vec(IxDyn(&lay.output_shape()), out).expect("shape matches length"))
}

/// Gradients of the adapter.
#[derive(Clone, Debug, PartialEq)]
pub struct AdapterGrads {
    /// `∂L/∂F`, the layout of `feature`.
    pub d_feature: ArrayD<f64>,
    /// `∂L/∂W`, `(C_out, C_in)`.
    pub d_weight: ndarray::Array2<f64>,
    /// `∂L/∂b`, `(C_out)`.
    pub d_bias: ndarray::Array1<f64>,
}

/// Accumulates the gradient of one cell: given `dz[o]` (the gradient with respect to the
/// pre-activation at `(n, ·, s)`), adds `Σ_o W[o, i] dz[o]` into `d_f` (the sum over `o`
/// ascending is formed first, from +0, then stored: each `(n, i, s)` is visited once),
/// `dz[o] · F[n, i, s]` into `d_w[o, i]` and `dz[o]` into `d_b[o]`.
#[allow(clippy::too_many_arguments)]
#[inline]
pub(crate) fn backward_cell(
    f: &[f64],
    w: &[f64],
    lay: &AdapterLayout,
    n: usize,
    s: usize,
    dz: &[f64],
    d_f: &mut [f64],
    d_w: &mut [f64],
    d_b: &mut [f64],
) {
    let base = n * lay.c_in * lay.cells + s;
    for i in 0..lay.c_in {
        let mut acc = 0.0;
        for (o, &g) in dz.iter().enumerate() {
            acc += w[o * lay.c_in + i] * g;
        }
        d_f[base + i * lay.cells] = acc;
    }
    for (o, &g) in dz.iter().enumerate() {
        for i in 0..lay.c_in {
            d_w[o * lay.c_in + i] += g * f[base + i * lay.cells];
        }
        d_b[o] += g;
    }
}

/// The adapter, backward. Same arguments as [`forward`], then `d_out` (the layout of
/// the output), finite. Returns fresh gradients.
///
/// With `dz = d_out · act'(z)` at every output element:
/// `d_feature[n, i, s] = Σ_o W[o, i] dz[n, o, s]` (o ascending, from +0);
/// `d_weight[o, i] = Σ_n Σ_s dz[n, o, s] F[n, i, s]` and `d_bias[o] = Σ_n Σ_s dz[n, o, s]`,
/// accumulated from +0 for `n` ascending, then `s` ascending (row-major over the spatial
/// axes).
pub fn backward(
    feature: ArrayViewD<f64>,
    weight: ArrayView2<f64>,
    bias: ArrayView1<f64>,
    relu: bool,
    d_out: ArrayViewD<f64>,
) -> Result<AdapterGrads> {
    let lay = check("feature", &feature, &weight, &bias)?;
    ensure_shape(
        "d_out",
        &d_out,
        &lay.output_shape(),
        "(N, C_out, …) of g(F)",
    )?;
    ensure_finite("d_out", &d_out)?;
    let f = feature.as_standard_layout();
    let f = f.as_slice().expect("standard layout");
    let w = weight.as_standard_layout();
    let w = w.as_slice().expect("standard layout");
    let b = bias.to_vec();
    let g = d_out.as_standard_layout();
    let g = g.as_slice().expect("standard layout");
    let mut d_f = vec![0.0; f.len()];
    let mut d_w = vec![0.0; w.len()];
    let mut d_b = vec![0.0; lay.c_out];
    let mut dz = vec![0.0; lay.c_out];
    for n in 0..lay.batch {
        for s in 0..lay.cells {
            for (o, dz_o) in dz.iter_mut().enumerate() {
                let go = g[(n * lay.c_out + o) * lay.cells + s];
                let z = pre_activation(f, w, &b, &lay, n, o, s);
                *dz_o = if activation_passes(z, relu) { go } else { 0.0 };
            }
            backward_cell(f, w, &lay, n, s, &dz, &mut d_f, &mut d_w, &mut d_b);
        }
    }
    Ok(AdapterGrads {
        d_feature: ArrayD::from_shape_vec(IxDyn(feature.shape()), d_f)
            .expect("shape matches length"),
        d_weight: ndarray::Array2::from_shape_vec((lay.c_out, lay.c_in), d_w)
            .expect("shape matches length"),
        d_bias: ndarray::Array1::from_vec(d_b),
    })
}
