//! One finite-difference harness and one adjoint (dot-product) test for the whole crate.
//!
//! Every differentiable op's backward is checked two ways, on inputs kept away from its
//! non-differentiable points:
//!
//! 1. **Gradient check.** For a scalar `L(x) = <f(x), g>` with a fixed seed cotangent
//!    `g`, the analytic gradient `J(x)ᵀ g` (the op's backward) is compared element by
//!    element with the central difference `(L(x + h eᵢ) − L(x − h eᵢ)) / 2h`. An element
//!    passes when `|analytic − numeric| <= atol + rtol · |numeric|`.
//! 2. **Adjoint test.** For random directions `u` (input space) and `v` (output space),
//!    `<J u, v> = <u, Jᵀ v>`. `J u` comes from the op's forward by a central difference
//!    in the direction `u` ([`jvp_by_central_difference`]) where the crate has no
//!    forward mode; for an op linear in its inputs, `J u = f(u)` exactly.
//!
//! Both return `Err(GradcheckFailure)` naming the worst element (tensor name and
//! multi-index, thanks to [`Blocks`]); tests call `.unwrap()` or `?`, so a failure fails
//! the test. Nothing here prints instead of failing.

use std::fmt;

/// `|value − reference| <= atol + rtol · |reference|`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Tolerance {
    /// Absolute part.
    pub atol: f64,
    /// Relative part, scaled by the reference's magnitude.
    pub rtol: f64,
}

impl Tolerance {
    /// Builds a tolerance.
    pub const fn new(atol: f64, rtol: f64) -> Self {
        Tolerance { atol, rtol }
    }

    /// The largest admissible `|value − reference|`.
    pub fn allowed(&self, reference: f64) -> f64 {
        self.atol + self.rtol * reference.abs()
    }

    /// Whether `value` is within tolerance of `reference`. NaN never passes.
    pub fn accepts(&self, reference: f64, value: f64) -> bool {
        (value - reference).abs() <= self.allowed(reference)
    }
}

/// Settings of the central-difference check.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FiniteDifference {
    /// The step `h`.
    pub step: f64,
    /// How close analytic and numeric must be.
    pub tol: Tolerance,
    /// If set, check only this many elements, evenly spaced over the input (always
    /// including the first and the last); `None` checks every element.
    pub max_elements: Option<usize>,
}

impl Default for FiniteDifference {
    /// `h = 1e-6`, `atol = 1e-8`, `rtol = 1e-6`: for smooth f64 functions of O(1)
    /// inputs the central difference's truncation error is O(h²) ≈ 1e-12 and its
    /// rounding error O(ε/h) ≈ 1e-10, so these bounds leave two orders of margin.
    /// (`torch.autograd.gradcheck` uses eps 1e-6, atol 1e-5, rtol 1e-3.)
    fn default() -> Self {
        FiniteDifference {
            step: 1e-6,
            tol: Tolerance::new(1e-8, 1e-6),
            max_elements: None,
        }
    }
}

/// Names the pieces of a flat vector: several tensors concatenated in a fixed order,
/// each row-major. Used to report `feat_right[0, 1, 2, 3]` rather than `x[91]`.
#[derive(Clone, Debug, Default)]
pub struct Blocks {
    entries: Vec<(String, Vec<usize>, usize)>,
    len: usize,
}

impl Blocks {
    /// One block per `(name, shape)`, concatenated in the order given.
    pub fn new(blocks: &[(&str, &[usize])]) -> Self {
        let mut out = Blocks::default();
        for (name, shape) in blocks {
            let size: usize = shape.iter().product();
            out.entries
                .push((name.to_string(), shape.to_vec(), out.len));
            out.len += size;
        }
        out
    }

    /// A single block called `name`.
    pub fn single(name: &str, shape: &[usize]) -> Self {
        Blocks::new(&[(name, shape)])
    }

    /// Total length of the flat vector.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether the vector is empty.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The slice of `flat` that holds block `i`.
    pub fn slice<'a>(&self, flat: &'a [f64], i: usize) -> &'a [f64] {
        let (_, shape, offset) = &self.entries[i];
        let size: usize = shape.iter().product();
        &flat[*offset..*offset + size]
    }

    /// `name[i, j, …]` for a flat position.
    pub fn locate(&self, flat: usize) -> String {
        for (name, shape, offset) in &self.entries {
            let size: usize = shape.iter().product();
            if flat >= *offset && flat < offset + size {
                let index = unravel(flat - offset, shape);
                let parts: Vec<String> = index.iter().map(|i| i.to_string()).collect();
                return format!("{name}[{}]", parts.join(", "));
            }
        }
        format!("x[{flat}]")
    }
}

/// Row-major multi-index of a flat offset.
pub fn unravel(mut flat: usize, shape: &[usize]) -> Vec<usize> {
    let mut index = vec![0; shape.len()];
    for axis in (0..shape.len()).rev() {
        let extent = shape[axis].max(1);
        index[axis] = flat % extent;
        flat /= extent;
    }
    index
}

/// The element of a gradient check that was furthest from passing.
#[derive(Clone, Debug, PartialEq)]
pub struct WorstElement {
    /// Flat position in the input vector.
    pub flat: usize,
    /// `name[i, j, …]`.
    pub location: String,
    /// The backward's value.
    pub analytic: f64,
    /// The central difference.
    pub numeric: f64,
    /// `|analytic − numeric|`.
    pub abs_err: f64,
    /// What the tolerance allowed there.
    pub allowed: f64,
}

/// The outcome of a passing gradient check (kept for reporting).
#[derive(Clone, Debug)]
pub struct GradientReport {
    /// What was checked.
    pub label: String,
    /// How many elements were compared.
    pub checked: usize,
    /// The element with the largest `abs_err / allowed`.
    pub worst: Option<WorstElement>,
}

/// A failed check; its `Display` names the worst element.
#[derive(Clone, Debug)]
pub struct GradcheckFailure {
    /// What was checked.
    pub label: String,
    /// The explanation, with the worst element.
    pub message: String,
}

impl fmt::Display for GradcheckFailure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.label, self.message)
    }
}

impl std::error::Error for GradcheckFailure {}

pub fn selected_elements(len: usize, max: Option<usize>) -> Vec<usize> {
    match max {
        Some(m) if m >= 2 && m < len => (0..m).map(|k| k * (len - 1) / (m - 1)).collect(),
        Some(1) if len > 1 => vec![0],
        _ => (0..len).collect(),
    }
}

/// Compares `analytic` (the backward's `Jᵀ g`) with central differences of the scalar
/// `loss(x) = <f(x), g>` at `x`, element by element.
///
/// `blocks` names the pieces of `x` for the report; it must have `x.len()` elements.
pub fn check_gradient<L>(
    label: &str,
    mut loss: L,
    x: &[f64],
    analytic: &[f64],
    blocks: &Blocks,
    fd: &FiniteDifference,
) -> Result<GradientReport, GradcheckFailure>
where
    L: FnMut(&[f64]) -> f64,
{
    let fail = |message: String| GradcheckFailure {
        label: label.to_string(),
        message,
    };
    if analytic.len() != x.len() || blocks.len() != x.len() {
        return Err(fail(format!(
            "length mismatch: x has {}, analytic {}, blocks {}",
            x.len(),
            analytic.len(),
            blocks.len()
        )));
    }
    let mut probe = x.to_vec();
    let mut worst: Option<(f64, WorstElement)> = None;
    let elements = selected_elements(x.len(), fd.max_elements);
    for &i in &elements {
        let x_i = probe[i];
        probe[i] = x_i + fd.step;
        let plus = loss(&probe);
        probe[i] = x_i - fd.step;
        let minus = loss(&probe);
        probe[i] = x_i;
        let numeric = (plus - minus) / (2.0 * fd.step);
        let abs_err = (analytic[i] - numeric).abs();
        let allowed = fd.tol.allowed(numeric);
        let ratio = if abs_err.is_nan() {
            f64::INFINITY
        } else {
            abs_err / allowed
        };
        if worst.as_ref().is_none_or(|(r, _)| ratio > *r) {
            worst = Some((
                ratio,
                WorstElement {
                    flat: i,
                    location: blocks.locate(i),
                    analytic: analytic[i],
                    numeric,
                    abs_err,
                    allowed,
                },
            ));
        }
    }
    if let Some((ratio, w)) = &worst {
        // NaN compares false both ways, so test it explicitly: a NaN never passes.
        if ratio.is_nan() || *ratio > 1.0 {
            return Err(fail(format!(
                "gradient mismatch at {}: analytic {:e}, central difference {:e} (h = {:e}), \
                 |diff| {:e} > allowed {:e} (atol {:e} + rtol {:e} · |numeric|); {} elements checked",
                w.location, w.analytic, w.numeric, fd.step, w.abs_err, w.allowed, fd.tol.atol, fd.tol.rtol,
                elements.len()
            )));
        }
    }
    Ok(GradientReport {
        label: label.to_string(),
        checked: elements.len(),
        worst: worst.map(|(_, w)| w),
    })
}

/// The two sides of an adjoint test.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdjointReport {
    /// `<J u, v>`.
    pub lhs: f64,
    /// `<u, Jᵀ v>`.
    pub rhs: f64,
}

/// `<a, b>`, summed in index order.
pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len(), "dot of vectors of different lengths");
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Checks `<J u, v> = <u, Jᵀ v>` to `|lhs − rhs| <= atol + rtol · max(|lhs|, |rhs|)`.
///
/// `j_u` is `J u` (from [`jvp_by_central_difference`], or exact for a linear op) and
/// `jt_v` is the backward applied to `v`.
pub fn check_adjoint(
    label: &str,
    j_u: &[f64],
    v: &[f64],
    u: &[f64],
    jt_v: &[f64],
    tol: Tolerance,
) -> Result<AdjointReport, GradcheckFailure> {
    let fail = |message: String| GradcheckFailure {
        label: label.to_string(),
        message,
    };
    if j_u.len() != v.len() || u.len() != jt_v.len() {
        return Err(fail(format!(
            "length mismatch: J u has {}, v {}, u {}, Jᵀ v {}",
            j_u.len(),
            v.len(),
            u.len(),
            jt_v.len()
        )));
    }
    let lhs = dot(j_u, v);
    let rhs = dot(u, jt_v);
    let scale = lhs.abs().max(rhs.abs());
    let allowed = tol.atol + tol.rtol * scale;
    let diff = (lhs - rhs).abs();
    if diff.is_nan() || diff > allowed {
        return Err(fail(format!(
            "adjoint mismatch: <J u, v> = {lhs:e}, <u, Jᵀ v> = {rhs:e}, |diff| {:e} > allowed {allowed:e}",
            (lhs - rhs).abs()
        )));
    }
    Ok(AdjointReport { lhs, rhs })
}

/// `J u ≈ (f(x + h u) − f(x − h u)) / 2h`, the directional derivative by a central
/// difference, for ops without a forward mode.
pub fn jvp_by_central_difference<F>(mut forward: F, x: &[f64], u: &[f64], step: f64) -> Vec<f64>
where
    F: FnMut(&[f64]) -> Vec<f64>,
{
    let plus: Vec<f64> = x.iter().zip(u).map(|(a, b)| a + step * b).collect();
    let minus: Vec<f64> = x.iter().zip(u).map(|(a, b)| a - step * b).collect();
    let f_plus = forward(&plus);
    let f_minus = forward(&minus);
    f_plus
        .iter()
        .zip(&f_minus)
        .map(|(p, m)| (p - m) / (2.0 * step))
        .collect()
}
