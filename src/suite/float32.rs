//! Judging float32 implementations (`verify --precision f32`, `compare --precision f32`):
//! tolerances derived from each computation, and the decisions float32 can flip.
//!
//! An op's float32 error model ([`crate::registry::Op::f32_model`]) reads the case's own
//! inputs, parameters and the oracle's results and returns an [`F32Judgement`]: for every
//! output and gradient tensor, the absolute error an implementation computing the same
//! formula in float32 may make at each element ([`Allowance`]), and the elements whose
//! value depends on a decision whose margin is smaller than the float32 error of its
//! inputs (`unstable`: a tap entering at a border, a validity test at its limit, a
//! threshold, a tie). Unstable elements are exempt in float32 mode and counted.
//!
//! The models are first-order running-error bounds in the unit roundoff
//! [`UNIT_ROUNDOFF`] `u = 2⁻²⁴`, written as if the candidate rounds every input to
//! float32 and then evaluates the op's formula with one rounding per operation; they
//! are multiplied by [`SAFETY`], and every allowance gets [`UNDERFLOW`] on top. `spec/fixtures.md` ("float32") states the rules and
//! each op's spec page its model.

use std::collections::{BTreeMap, BTreeSet};

use ndarray::ArrayD;

use crate::fixtures::{F32ToleranceJson, JsonF64, TensorJson};
use crate::gradcheck::unravel;
use crate::tensor::TensorMap;
use crate::{Error, Result};

/// The unit roundoff of float32 (round to nearest): `2⁻²⁴ ≈ 5.96e-8`, half of
/// `f32::EPSILON`.
pub const UNIT_ROUNDOFF: f64 = 1.0 / 16_777_216.0;

/// The unit roundoff of f64 (round to nearest): `2⁻⁵³ ≈ 1.11e-16`. The f64 judgement
/// ([`Arithmetic::F64`]) runs an op's float32 model with it to find the decisions a
/// correct f64 implementation can take the other way (`f64_unstable`).
pub const F64_UNIT_ROUNDOFF: f64 = f64::EPSILON / 2.0;

/// The arithmetic a model judges: the unit roundoff `u` of the candidate's operations,
/// and whether the candidate rounds the (f64) inputs and parameters to its precision.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Arithmetic {
    /// The unit roundoff of one operation.
    pub u: f64,
    /// Whether inputs and parameters (thresholds) are rounded first (float32: yes; f64:
    /// no, they are the candidate's own numbers).
    pub rounds_inputs: bool,
}

impl Arithmetic {
    /// float32 (`f32_tolerance`, `f32_unstable`).
    pub const F32: Arithmetic = Arithmetic {
        u: UNIT_ROUNDOFF,
        rounds_inputs: true,
    };
    /// f64 (`f64_unstable`): `u = 2⁻⁵³`, inputs exact.
    pub const F64: Arithmetic = Arithmetic {
        u: F64_UNIT_ROUNDOFF,
        rounds_inputs: false,
    };
    /// The rounding error of an input or parameter `x` (0 in f64).
    pub fn input(&self, x: f64) -> f64 {
        if self.rounds_inputs {
            self.u * x.abs()
        } else {
            0.0
        }
    }
}

/// A case's `f64_unstable` field: exempt multi-indices by tensor.
pub type F64UnstableFields = BTreeMap<String, Vec<Vec<usize>>>;

/// The exempt positions of a judgement, by tensor, as multi-indices (the `f64_unstable`
/// field; only tensors with an exempt element).
pub fn unstable_fields(j: &F32Judgement, results: &TensorMap) -> F64UnstableFields {
    let mut out = BTreeMap::new();
    for (name, t) in &j.tensors {
        if t.unstable.is_empty() {
            continue;
        }
        let shape = results
            .get(name)
            .map(|r| r.shape().to_vec())
            .unwrap_or_default();
        out.insert(
            name.clone(),
            t.unstable.iter().map(|&f| unravel(f, &shape)).collect(),
        );
    }
    out
}

/// Reads an `f64_unstable` field back as row-major positions by tensor, for the tensors
/// of shape `shapes`; `what` names the case in errors.
pub fn unstable_positions(
    fields: &F64UnstableFields,
    shapes: &BTreeMap<String, Vec<usize>>,
    what: &str,
) -> Result<BTreeMap<String, BTreeSet<usize>>> {
    let mut out: BTreeMap<String, BTreeSet<usize>> = BTreeMap::new();
    for (name, list) in fields {
        let shape = shapes.get(name).ok_or_else(|| {
            Error::format(what, format!("f64_unstable names unknown tensor `{name}`"))
        })?;
        let set = out.entry(name.clone()).or_default();
        for index in list {
            let flat = ravel(index, shape).ok_or_else(|| {
                Error::format(
                    what,
                    format!("f64_unstable.{name}: index {index:?} outside shape {shape:?}"),
                )
            })?;
            set.insert(flat);
        }
    }
    Ok(out)
}

/// The factor every first-order bound is multiplied by, and the factor a decision's
/// margin must exceed its inputs' error by to count as stable. Why 4: the bounds drop
/// second-order terms and count one rounding per operation of the oracle's evaluation
/// order; an equivalent float32 formula (`a + λ(b − a)` for `(1 − λ)a + λb`, fused
/// multiply-adds, a depth computed as `z_min + w·v_d` or from a float32 `linspace`)
/// changes the operation count by at most a factor of about 2 to 3.
pub const SAFETY: f64 = 4.0;

/// The absolute allowance every element gets on top of its bound: float32's smallest
/// normal number `2⁻¹²⁶ ≈ 1.18e-38`. Below it float32 has no relative precision (a
/// value under `2⁻¹⁵⁰` rounds to 0, and an `exp` of less than about −87 underflows), so
/// a first-order relative bound cannot resolve such values.
pub const UNDERFLOW: f64 = f32::MIN_POSITIVE as f64;

/// A case's `f32_tolerance` field: one allowance per output and gradient tensor.
pub type F32ToleranceFields = BTreeMap<String, F32ToleranceJson>;
/// A case's `f32_unstable` field: exempt multi-indices by tensor.
pub type F32UnstableFields = BTreeMap<String, Vec<Vec<usize>>>;

/// How much error a float32 candidate may make in one tensor.
#[derive(Clone, Debug, PartialEq)]
pub enum Allowance {
    /// The same absolute allowance for every element.
    Uniform(f64),
    /// One absolute allowance per element (same shape as the tensor).
    PerElement(ArrayD<f64>),
}

impl Allowance {
    /// The allowance at row-major position `flat`.
    pub fn at(&self, flat: usize) -> f64 {
        match self {
            Allowance::Uniform(a) => *a,
            Allowance::PerElement(a) => a.as_slice_memory_order().map_or_else(
                || a.iter().nth(flat).copied().unwrap_or(0.0),
                |s| s.get(flat).copied().unwrap_or(0.0),
            ),
        }
    }
}

/// One tensor's float32 judgement.
#[derive(Clone, Debug, PartialEq)]
pub struct F32Tensor {
    /// The absolute error allowed (the safety factor already applied).
    pub allowed: Allowance,
    /// Row-major positions whose value float32 may flip: exempt from comparison.
    pub unstable: BTreeSet<usize>,
}

/// An op's float32 judgement of one case: every output and gradient tensor.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct F32Judgement {
    /// By tensor name.
    pub tensors: BTreeMap<String, F32Tensor>,
}

impl F32Judgement {
    /// An empty judgement.
    pub fn new() -> Self {
        Self::default()
    }

    /// Records a first-order bound per element for `name`; stores
    /// `SAFETY · bound + UNDERFLOW`.
    pub fn bound(&mut self, name: &str, bound: ArrayD<f64>) {
        let allowed = bound.mapv(|b| SAFETY * b + UNDERFLOW);
        self.entry(name).allowed = Allowance::PerElement(allowed);
    }

    /// Records a first-order bound per element plus a fixed allowance `extra` (the
    /// largest jump a flipped decision can cause in a sum, not scaled); stores
    /// `SAFETY · bound + extra + UNDERFLOW`.
    pub fn bound_plus(&mut self, name: &str, bound: ArrayD<f64>, extra: &ArrayD<f64>) {
        let allowed = ndarray::Zip::from(&bound)
            .and(extra)
            .map_collect(|&b, &e| SAFETY * b + e + UNDERFLOW);
        self.entry(name).allowed = Allowance::PerElement(allowed);
    }

    /// Records one first-order bound for every element of `name`; stores
    /// `SAFETY · bound + UNDERFLOW`.
    pub fn bound_uniform(&mut self, name: &str, bound: f64) {
        self.entry(name).allowed = Allowance::Uniform(SAFETY * bound + UNDERFLOW);
    }

    /// Exempts row-major position `flat` of `name`.
    pub fn unstable(&mut self, name: &str, flat: usize) {
        self.entry(name).unstable.insert(flat);
    }

    /// Exempts every element of `name` (of `len` elements).
    pub fn unstable_all(&mut self, name: &str, len: usize) {
        let t = self.entry(name);
        t.unstable.extend(0..len);
    }

    /// The number of exempt elements over all tensors.
    pub fn unstable_count(&self) -> usize {
        self.tensors.values().map(|t| t.unstable.len()).sum()
    }

    fn entry(&mut self, name: &str) -> &mut F32Tensor {
        self.tensors
            .entry(name.to_string())
            .or_insert_with(|| F32Tensor {
                allowed: Allowance::Uniform(0.0),
                unstable: BTreeSet::new(),
            })
    }

    /// Checks that the judgement names exactly the tensors of `results`, with
    /// matching shapes and finite, non-negative allowances (a model bug otherwise).
    pub fn check_covers(&self, op: &str, results: &TensorMap) -> Result<()> {
        let bad = |what: String| Error::param(format!("float32 model of `{op}`"), what);
        for (name, t) in results {
            let j = self
                .tensors
                .get(name)
                .ok_or_else(|| bad(format!("no allowance for tensor `{name}`")))?;
            if let Allowance::PerElement(a) = &j.allowed {
                if a.shape() != t.shape() {
                    return Err(bad(format!(
                        "allowance for `{name}` has shape {:?}, the tensor {:?}",
                        a.shape(),
                        t.shape()
                    )));
                }
            }
            let ok = match &j.allowed {
                Allowance::Uniform(a) => a.is_finite() && *a >= 0.0,
                Allowance::PerElement(a) => a.iter().all(|v| v.is_finite() && *v >= 0.0),
            };
            if !ok {
                return Err(bad(format!(
                    "allowance for `{name}` is negative or not finite"
                )));
            }
            if let Some(&last) = j.unstable.iter().next_back() {
                if last >= t.len() {
                    return Err(bad(format!("unstable position {last} outside `{name}`")));
                }
            }
        }
        if let Some(name) = self.tensors.keys().find(|k| !results.contains_key(*k)) {
            return Err(bad(format!(
                "allowance for `{name}`, which is not a result"
            )));
        }
        Ok(())
    }

    /// The fixture fields `f32_tolerance` and `f32_unstable`. Per-element allowances are
    /// rounded up to two significant digits (short to write, never smaller).
    pub fn to_json(&self, results: &TensorMap) -> (F32ToleranceFields, F32UnstableFields) {
        let mut tol = BTreeMap::new();
        let mut unstable = BTreeMap::new();
        for (name, t) in &self.tensors {
            let entry = match &t.allowed {
                Allowance::Uniform(a) => F32ToleranceJson {
                    atol: Some(JsonF64(round_up_2_digits(*a))),
                    allowed: None,
                },
                Allowance::PerElement(a) => F32ToleranceJson {
                    atol: None,
                    allowed: Some(TensorJson::from_array(&a.mapv(round_up_2_digits))),
                },
            };
            tol.insert(name.clone(), entry);
            if !t.unstable.is_empty() {
                let shape = results.get(name).map(|r| r.shape().to_vec());
                let shape = shape.unwrap_or_default();
                unstable.insert(
                    name.clone(),
                    t.unstable.iter().map(|&f| unravel(f, &shape)).collect(),
                );
            }
        }
        (tol, unstable)
    }

    /// Reads the fixture fields back, for the tensors of shape `shapes`; `what` names the
    /// case in errors.
    pub fn from_json(
        tol: &BTreeMap<String, F32ToleranceJson>,
        unstable: &BTreeMap<String, Vec<Vec<usize>>>,
        shapes: &BTreeMap<String, Vec<usize>>,
        what: &str,
    ) -> Result<Self> {
        let mut j = F32Judgement::new();
        for (name, t) in tol {
            let allowed = match (&t.atol, &t.allowed) {
                (Some(a), None) => Allowance::Uniform(a.0),
                (None, Some(a)) => {
                    Allowance::PerElement(a.to_array(&format!("{what} f32_tolerance.{name}"))?)
                }
                _ => {
                    return Err(Error::format(
                        what,
                        format!("f32_tolerance.{name} must hold exactly one of `atol`, `allowed`"),
                    ))
                }
            };
            j.entry(name).allowed = allowed;
        }
        for (name, list) in unstable {
            let shape = shapes.get(name).ok_or_else(|| {
                Error::format(what, format!("f32_unstable names unknown tensor `{name}`"))
            })?;
            for index in list {
                let flat = ravel(index, shape).ok_or_else(|| {
                    Error::format(
                        what,
                        format!("f32_unstable.{name}: index {index:?} outside shape {shape:?}"),
                    )
                })?;
                j.unstable(name, flat);
            }
        }
        Ok(j)
    }
}

/// Row-major position of `index` in `shape`, if inside.
pub fn ravel(index: &[usize], shape: &[usize]) -> Option<usize> {
    if index.len() != shape.len() {
        return None;
    }
    let mut flat = 0usize;
    for (&i, &n) in index.iter().zip(shape) {
        if i >= n {
            return None;
        }
        flat = flat * n + i;
    }
    Some(flat)
}

/// `v` rounded up to two significant decimal digits (0 stays 0).
pub fn round_up_2_digits(v: f64) -> f64 {
    if !(v.is_finite() && v > 0.0) {
        return v;
    }
    let e = libm::floor(libm::log10(v)) as i32 - 1;
    let mut m = libm::ceil(v / libm::pow(10.0, e as f64));
    loop {
        let r: f64 = format!("{m}e{e}")
            .parse()
            .expect("a decimal literal parses");
        if r >= v {
            return r;
        }
        m += 1.0;
    }
}

/// Float32 error of rounding an input value: `u · |x|`.
pub fn rounding(x: f64) -> f64 {
    UNIT_ROUNDOFF * x.abs()
}

/// Float32 error of a sum of `n` terms whose absolute values sum to `sum_abs`, in any
/// order: `(n − 1) · u · Σ|term|` (the worst-case bound for recursive or pairwise sums;
/// at least one rounding of the result, `u · Σ|term|`).
pub fn sum_error(n: usize, sum_abs: f64) -> f64 {
    (n.max(2) - 1) as f64 * UNIT_ROUNDOFF * sum_abs
}

/// Float32 error added to a pixel index `x` of an axis of `size` nodes when the index
/// goes through a normalised `align_corners=True` grid (the way a `grid_sample`-based
/// port writes a resampling): `x_n = 2x / (size − 1) − 1` (`2 / (size − 1)` rounded
/// once, or `2x` divided once: `2u` relative, then the subtraction `u |x_n|`), and the
/// sampler's `i = ((x_n + 1) / 2) · (size − 1)` (the addition `u |x_n + 1|`, the exact
/// halving, the product `u |i|`). To first order, with `(size − 1)/2 · |x_n + 1| = |x|`
/// and `(size − 1)/2 · |x_n| = |x − (size − 1)/2|`:
///
/// ```text
/// round_trip(x) = (size − 1)/2 · (2u · 2|x|/(size − 1) + u |x_n| + u |x_n + 1|) + u |x|
///               = 4u |x| + u |x − (size − 1)/2|
/// ```
///
/// (`u · (size − 1)/2` at `x = 0`: half a float32 ulp of 1 times the half width, however
/// small `x` is). An axis of one node normalises nothing (`0` from the sampler).
pub fn grid_round_trip_error(x: f64, size: usize) -> f64 {
    if size <= 1 {
        return 0.0;
    }
    let half = (size as f64 - 1.0) / 2.0;
    UNIT_ROUNDOFF * (4.0 * x.abs() + (x - half).abs())
}

/// A message for ops without a model.
pub fn no_model_message(op: &str) -> String {
    format!(
        "op `{op}` has no float32 error model yet: --precision f32 cannot judge it \
         (compare it with --precision f64 and an explicit --tolerance-scale, at your own risk)"
    )
}

// --- helpers added for prob_volume, depth_estimate (helper f32a)

/// First-order float32 error of a softmax over `D = x.len()` logits,
/// `P_w = exp(x_w − m) / Σ_j exp(x_j − m)`, `m = max x`, whose logits carry the errors
/// `err_x` (the input's own rounding included): with `e_w = err_x[w] + u |x_w − m|`
/// (the shift's rounding), `err(P_w) = P_w (e_w + Σ_j P_j e_j + (D + 4) u)` (the
/// first-order softmax perturbation; `exp` counted as two roundings, the sum of `D`
/// terms, the division). `p` holds the oracle's `P`; the bounds go to `out`. An error
/// common to every logit cancels in a softmax; the bound does not use that.
pub fn softmax_error(x: &[f64], err_x: &[f64], p: &[f64], out: &mut [f64]) {
    let u = UNIT_ROUNDOFF;
    let m = x.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let e = |w: usize| err_x[w] + u * (x[w] - m).abs();
    let mean: f64 = (0..x.len()).map(|w| p[w] * e(w)).sum();
    for (w, o) in out.iter_mut().enumerate() {
        *o = p[w] * (e(w) + mean + (x.len() as f64 + 4.0) * u);
    }
}

// --- helpers added for anchors-2d, targets-2d, assign-2d, loss-2d, decode-detections

/// `x` rounded to float32, as f64.
pub fn r32(x: f64) -> f64 {
    x as f32 as f64
}

/// Whether every value is a float32 number (then an operation on them whose f64 result
/// is also one is exact in float32).
pub fn exact32(values: &[f64]) -> bool {
    values.iter().all(|&v| r32(v) == v)
}

/// `max |f(x (1 ± u)) − f(x)|`: the effect of rounding the input `x` to float32 on a
/// smooth scalar function, evaluated in f64.
pub fn input_envelope(f: impl Fn(f64) -> f64, x: f64) -> f64 {
    let y = f(x);
    let a = (f(x * (1.0 + UNIT_ROUNDOFF)) - y).abs();
    let b = (f(x * (1.0 - UNIT_ROUNDOFF)) - y).abs();
    a.max(b)
}

/// A value with its first-order float32 error (running-error arithmetic: each operation
/// adds the propagated errors of its operands and one rounding `u |result|`).
#[derive(Clone, Copy, Debug)]
pub struct E {
    /// The value.
    pub v: f64,
    /// Its first-order float32 error bound.
    pub e: f64,
}

// Named methods rather than operator traits: each call is one float32 operation of the
// model, spelled out.
#[allow(clippy::should_implement_trait)]
impl E {
    /// A rounded input: error `u |v|`.
    pub fn input(v: f64) -> E {
        E {
            v,
            e: UNIT_ROUNDOFF * v.abs(),
        }
    }
    /// `self + o`, one rounding.
    pub fn add(self, o: E) -> E {
        let v = self.v + o.v;
        E {
            v,
            e: self.e + o.e + UNIT_ROUNDOFF * v.abs(),
        }
    }
    /// `self − o`, one rounding.
    pub fn sub(self, o: E) -> E {
        let v = self.v - o.v;
        E {
            v,
            e: self.e + o.e + UNIT_ROUNDOFF * v.abs(),
        }
    }
    /// `self · o`, one rounding.
    pub fn mul(self, o: E) -> E {
        let v = self.v * o.v;
        E {
            v,
            e: self.e * o.v.abs() + o.e * self.v.abs() + UNIT_ROUNDOFF * v.abs(),
        }
    }
    /// `self / o`, one rounding.
    pub fn div(self, o: E) -> E {
        let v = self.v / o.v;
        E {
            v,
            e: (self.e + v.abs() * o.e) / o.v.abs() + UNIT_ROUNDOFF * v.abs(),
        }
    }
}
