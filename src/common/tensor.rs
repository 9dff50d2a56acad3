//! Tensor conventions and checks shared by every op.
//!
//! Tensors are `f64`, row-major (C order), batch-first, in PyTorch's layouts:
//! `(N, C, H, W)` for feature maps and `(N, C, D, H, W)` for volumes. A tensor `t` of
//! shape `(A, B, C)` stores `t[a, b, c]` at flat offset `(a · B + b) · C + c`.
//! Ops take `ndarray` views and return owned arrays in standard layout.

use std::collections::BTreeMap;

use ndarray::{ArrayBase, ArrayD, ArrayViewD, Data, Dimension, IxDyn};

use crate::gradcheck::unravel;
use crate::{Error, Result};

/// Named tensors, ordered by name (so iteration order is fixed).
pub type TensorMap = BTreeMap<String, ArrayD<f64>>;

/// Named borrowed tensors (e.g. NumPy arrays handed over by the Python module without
/// a copy), ordered by name.
pub type TensorViews<'a> = BTreeMap<String, ArrayViewD<'a, f64>>;

/// Borrows every tensor of `map`.
pub fn views_of(map: &TensorMap) -> TensorViews<'_> {
    map.iter().map(|(k, v)| (k.clone(), v.view())).collect()
}

/// Named tensors, owned ([`TensorMap`]) or borrowed ([`TensorViews`]), that [`view`]
/// can read.
pub trait TensorSource {
    /// The tensor called `name`, borrowed.
    fn tensor(&self, name: &str) -> Option<ArrayViewD<'_, f64>>;
    /// The names of the tensors, in order.
    fn names(&self) -> Vec<&str>;
}

impl TensorSource for TensorMap {
    fn tensor(&self, name: &str) -> Option<ArrayViewD<'_, f64>> {
        self.get(name).map(|t| t.view())
    }
    fn names(&self) -> Vec<&str> {
        self.keys().map(String::as_str).collect()
    }
}

impl TensorSource for TensorViews<'_> {
    fn tensor(&self, name: &str) -> Option<ArrayViewD<'_, f64>> {
        self.get(name).map(|t| t.view())
    }
    fn names(&self) -> Vec<&str> {
        self.keys().map(String::as_str).collect()
    }
}

/// Errors with [`Error::NonFinite`] at the first NaN or infinity, in row-major order.
pub fn ensure_finite<S, D>(name: &str, t: &ArrayBase<S, D>) -> Result<()>
where
    S: Data<Elem = f64>,
    D: Dimension,
{
    // Fast path: one pass over contiguous memory; locate only when something is wrong.
    if let Some(slice) = t.as_slice_memory_order() {
        if slice.iter().all(|v| v.is_finite()) {
            return Ok(());
        }
    }
    for (flat, &value) in t.iter().enumerate() {
        if !value.is_finite() {
            return Err(Error::NonFinite {
                tensor: name.to_string(),
                index: unravel(flat, t.shape()),
                value,
            });
        }
    }
    Ok(())
}

/// Errors with [`Error::Shape`] unless `t` has exactly `expected` as its shape.
pub fn ensure_shape<S, D>(
    name: &str,
    t: &ArrayBase<S, D>,
    expected: &[usize],
    layout: &str,
) -> Result<()>
where
    S: Data<Elem = f64>,
    D: Dimension,
{
    if t.shape() != expected {
        return Err(Error::shape(
            name,
            format!("{layout} = {expected:?}"),
            t.shape(),
        ));
    }
    Ok(())
}

/// Takes the tensor called `name` out of `map` and checks its rank, converting it to
/// the static dimension `D` (e.g. `Ix4` for `(N, C, H, W)`).
pub fn take<D: Dimension>(
    map: &TensorMap,
    name: &str,
    layout: &str,
    file: &str,
) -> Result<ndarray::Array<f64, D>> {
    let t = map.get(name).ok_or_else(|| Error::MissingTensor {
        name: name.to_string(),
        file: file.to_string(),
    })?;
    let rank = D::NDIM.unwrap_or(t.ndim());
    if t.ndim() != rank {
        return Err(Error::shape(
            name,
            format!("rank {rank}: {layout}"),
            t.shape(),
        ));
    }
    t.clone()
        .into_dimensionality::<D>()
        .map_err(|_| Error::shape(name, layout.to_string(), t.shape()))
}

/// Borrows the tensor called `name` from `map` (owned tensors or views) and checks its
/// rank, as a view of the static dimension `D`: like [`take`], without copying the
/// data (what the paper-size paths use).
pub fn view<'a, D: Dimension>(
    map: &'a impl TensorSource,
    name: &str,
    layout: &str,
    file: &str,
) -> Result<ndarray::ArrayView<'a, f64, D>> {
    let t = map.tensor(name).ok_or_else(|| Error::MissingTensor {
        name: name.to_string(),
        file: file.to_string(),
    })?;
    let rank = D::NDIM.unwrap_or(t.ndim());
    if t.ndim() != rank {
        return Err(Error::shape(
            name,
            format!("rank {rank}: {layout}"),
            t.shape(),
        ));
    }
    let shape = t.shape().to_vec();
    t.into_dimensionality::<D>()
        .map_err(|_| Error::shape(name, layout.to_string(), &shape))
}

/// Converts an owned array of any static rank to the dynamic form stored in maps.
pub fn to_dyn<D: Dimension>(a: ndarray::Array<f64, D>) -> ArrayD<f64> {
    a.into_dyn()
}

/// A row-major tensor of the given shape from flat data (lengths must agree).
pub fn from_flat(shape: &[usize], data: Vec<f64>) -> Result<ArrayD<f64>> {
    let expected: usize = shape.iter().product();
    if expected != data.len() {
        return Err(Error::shape(
            "data",
            format!("{expected} elements for shape {shape:?}"),
            &[data.len()],
        ));
    }
    ArrayD::from_shape_vec(IxDyn(shape), data)
        .map_err(|e| Error::shape("data", e.to_string(), shape))
}

/// The row-major flat data of a tensor (copied if it is not in standard layout).
pub fn flat<S, D>(t: &ArrayBase<S, D>) -> Vec<f64>
where
    S: Data<Elem = f64>,
    D: Dimension,
{
    t.iter().copied().collect()
}
