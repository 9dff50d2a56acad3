//! The native extension `liga_ref._liga_ref` of the Python package `liga_ref` (crate
//! `liga-ref-python` of this workspace, built on the public API of the `liga_ref` crate;
//! built by maturin from `pyproject.toml`, whose `python-source` is `python/`): the oracle in process, NumPy arrays in and out. The package
//! (`python/liga_ref/__init__.py`) re-exports these functions and adds
//! `liga_ref.testing`.
//!
//! ```python
//! import numpy as np, liga_ref
//! p = liga_ref.params("plane-sweep", "paper")            # dict
//! out = liga_ref.run("plane-sweep", p, {"feat_left": fl, "feat_right": fr,
//!                                       "focal_baseline": np.array([384.38])})
//! out["volume"]                                          # float64 ndarray
//! ```
//!
//! * `ops()` — the op names, in paper order.
//! * `params(op, profile)` — the full default parameters, a dict.
//! * `tensors(op)` — the tensor table (name, layout, role, kind, meaning).
//! * `run(op, params, tensors)` — the primary results (outputs, and gradients when
//!   the cotangents are given); `outputs=[...]` names the results wanted, intermediates
//!   included.
//! * `compare(op, params, tensors, candidate, atol=None, rtol=None,
//!   forward_only=False, precision="f64")` — the per-tensor report `liga-ref compare
//!   [--precision f32]` prints, as a dict (with its text under `"text"`).
//! * `verify(op, results, precision="f64", ...)` — judges per-case results against the
//!   golden cases, as `liga-ref verify` judges a candidate file.
//! * `fixtures(op)` — the golden cases, as dicts of arrays, with their float32
//!   allowances (`f32_tolerance`) and exempt elements (`f32_unstable`).
//! * `inputs(op, params, size, seed, cotangents)` — the seeded random inputs of
//!   `liga-ref inputs`, the same values bit for bit.
//! * `_check(...)` — the conformance driver ([`liga_ref::conformance::check`]) on a Python
//!   callable; `liga_ref.testing.check` wraps it.
//! * `Error` — every error of the oracle (a subclass of `ValueError`), carrying its
//!   message; a panic inside the oracle (a bug) also becomes `Error`, never a crash.
//!
//! Arrays in: float64 and float32 (widened exactly), integer arrays of any width
//! (exactly, each element checked to be within ±2^53, where float64 stops holding every
//! integer), `bool` arrays for the tensors the table calls masks, Python numbers and
//! lists. Any other dtype (float16, complex, objects, strings) is an error naming the
//! tensor. Arrays out: float64, except that the tensors whose table kind is integer or
//! mask (class ids, labels, indices, counts, masks) are int64, so that they compare
//! with `==` against a PyTorch implementation's.
//!
//! Copies: a C-contiguous float64 input is borrowed (no copy) by the ops whose adapters
//! borrow their inputs (plane sweep, depth loss, voxel resampling) and copied once by
//! the others; float32 (widened exactly), integers, other layouts and Python scalars or
//! lists are converted once by NumPy. Float64 results are handed to NumPy without a
//! copy (the arrays own the oracle's buffers); int64 results cost one conversion.
//! `compare` borrows the candidate's tensors alike. The GIL is released while the
//! oracle computes (not while `_check` runs: it calls back into Python).

use std::panic::{catch_unwind, AssertUnwindSafe};

use ndarray::ArrayD;
use numpy::{IntoPyArray, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::create_exception;
use pyo3::exceptions::{PyKeyboardInterrupt, PySystemExit, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use liga_ref::conformance::{self, golden_cases, CheckOptions, Precision, Sizes};
use liga_ref::float32::Allowance;
use liga_ref::profile::Profile;
use liga_ref::registry::{self, ElementKind, ExampleSize, Role};
use liga_ref::tensor::{TensorMap, TensorViews};
use liga_ref::verify::{
    compare_results, compare_results_f32, render_compare, render_reports, CaseFailure,
    CompareReport, OpReport,
};

create_exception!(
    liga_ref,
    Error,
    PyValueError,
    "An error of the oracle (shape, non-finite value, parameter, unknown op): the message is the oracle's."
);

fn to_py_err(e: liga_ref::Error) -> PyErr {
    Error::new_err(e.to_string())
}

/// Runs `f`, turning an oracle error into `liga_ref.Error` and a panic (a bug) too.
fn guarded<T>(f: impl FnOnce() -> liga_ref::Result<T>) -> PyResult<T> {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(Ok(v)) => Ok(v),
        Ok(Err(e)) => Err(to_py_err(e)),
        Err(panic) => {
            let what = panic
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown panic".into());
            Err(Error::new_err(format!(
                "internal error in liga-ref (a bug, please report it): {what}"
            )))
        }
    }
}

fn profile_of(name: &str) -> PyResult<Profile> {
    match name {
        "paper" => Ok(Profile::Paper),
        "upstream" => Ok(Profile::Upstream),
        other => Err(Error::new_err(format!(
            "unknown profile `{other}` (use \"paper\" or \"upstream\")"
        ))),
    }
}

/// Python object → JSON, through Python's `json` module (floats round-trip exactly:
/// `json.dumps` writes `repr`).
fn json_of(py: Python<'_>, obj: &Bound<'_, PyAny>, what: &str) -> PyResult<serde_json::Value> {
    let text: String = if let Ok(s) = obj.extract::<String>() {
        s
    } else {
        py.import("json")?
            .call_method1("dumps", (obj,))
            .map_err(|e| Error::new_err(format!("{what}: not JSON-serialisable ({e})")))?
            .extract()?
    };
    serde_json::from_str(&text).map_err(|e| Error::new_err(format!("{what}: {e}")))
}

fn py_of_json<'py>(py: Python<'py>, v: &serde_json::Value) -> PyResult<Bound<'py, PyAny>> {
    let text = serde_json::to_string(v).map_err(|e| Error::new_err(e.to_string()))?;
    py.import("json")?.call_method1("loads", (text,))
}

/// The parameters argument: a dict, JSON text, or a profile name for its defaults.
fn params_of(
    py: Python<'_>,
    op: &dyn registry::Op,
    params: &Bound<'_, PyAny>,
) -> PyResult<serde_json::Value> {
    if let Ok(name) = params.extract::<String>() {
        if name == "paper" || name == "upstream" {
            return Ok(op.default_params(profile_of(&name)?));
        }
    }
    json_of(py, params, "params")
}

/// The element kind the op's table gives tensor `name` (`None`: not in the table).
fn kind_of(op: &dyn registry::Op, name: &str) -> Option<ElementKind> {
    op.tensors().iter().find(|d| d.name == name).map(|d| d.kind)
}

/// The largest integer magnitude up to which float64 holds every integer: 2^53.
const MAX_EXACT_INTEGER: f64 = 9_007_199_254_740_992.0;

/// Each value as a float64 C-contiguous NumPy array: the same object when it already is
/// one (then borrowed, no copy), else converted once by NumPy: float64 and float32
/// arrays and Python numbers or lists as they are (float32 widens exactly), integer
/// arrays exactly (every element within ±2^53, else an error naming the first one
/// beyond), `bool` arrays for a tensor the table calls a mask (0 and 1; for another
/// tensor an error). Other dtypes (float16, complex, objects, strings) are an error.
fn arrays_of<'py>(
    py: Python<'py>,
    op: &dyn registry::Op,
    tensors: &Bound<'py, PyDict>,
    what: &str,
) -> PyResult<Vec<(String, Bound<'py, PyArrayDyn<f64>>)>> {
    let mut out = Vec::new();
    for (key, value) in tensors.iter() {
        let name: String = key
            .extract()
            .map_err(|_| Error::new_err(format!("{what}: tensor names must be strings")))?;
        let converted = float64_array(py, op, &name, &value, what)?;
        out.push((name, converted));
    }
    Ok(out)
}

/// One value as a float64 C-contiguous array, by [`arrays_of`]'s rules.
fn float64_array<'py>(
    py: Python<'py>,
    op: &dyn registry::Op,
    name: &str,
    value: &Bound<'py, PyAny>,
    what: &str,
) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    if let Ok(a) = value.cast::<PyArrayDyn<f64>>() {
        if a.is_c_contiguous() {
            return Ok(a.clone());
        }
    }
    let np = py.import("numpy")?;
    let asarray = np
        .call_method1("asarray", (value,))
        .map_err(|e| Error::new_err(format!("{what}: tensor `{name}` is not an array ({e})")))?;
    let dtype = asarray.getattr("dtype")?;
    let kind: String = dtype.getattr("kind")?.extract()?;
    let itemsize: usize = dtype.getattr("itemsize")?.extract()?;
    let dtype_name: String = dtype.str()?.extract()?;
    let table_kind = kind_of(op, name);
    match kind.as_str() {
        "f" if itemsize == 8 || itemsize == 4 => {}
        "i" | "u" => {
            // Exact only within ±2^53: find the first element beyond (compared as
            // Python integers by NumPy, so int64 and uint64 extremes are caught too).
            let beyond = asarray
                .call_method1("__gt__", (1u64 << 53,))?
                .call_method1(
                    "__or__",
                    (asarray.call_method1("__lt__", (-(1i64 << 53),))?,),
                )?;
            if beyond.call_method0("any")?.extract::<bool>()? {
                let index: Vec<usize> = np
                    .call_method1("argwhere", (&beyond,))?
                    .get_item(0)?
                    .call_method0("tolist")?
                    .extract()?;
                let v = asarray.get_item(pyo3::types::PyTuple::new(py, index.iter())?)?;
                return Err(Error::new_err(format!(
                    "{what}: tensor `{name}` ({dtype_name}): integer {v} at index {index:?} is beyond ±2^53, where float64 stops holding every integer"
                )));
            }
        }
        "b" => {
            if table_kind.is_some_and(|k| k != ElementKind::Mask) {
                return Err(Error::new_err(format!(
                    "{what}: tensor `{name}` has dtype bool, but `{name}` is a {} tensor of `{}` (bool is accepted for masks only)",
                    table_kind.map_or("real", ElementKind::label),
                    op.name()
                )));
            }
        }
        _ => {
            return Err(Error::new_err(format!(
                "{what}: tensor `{name}` has dtype {dtype_name}; expected float64 or float32 (integer arrays for integer-valued tensors, bool for masks){}",
                if dtype_name == "float16" {
                    " — float16 cannot carry the precision the oracle judges"
                } else {
                    ""
                }
            )));
        }
    }
    let options = PyDict::new(py);
    options.set_item("dtype", np.getattr("float64")?)?;
    options.set_item("order", "C")?;
    np.call_method("asarray", (asarray,), Some(&options))?
        .cast_into::<PyArrayDyn<f64>>()
        .map_err(|e| Error::new_err(format!("{what}: tensor `{name}`: {e}")))
}

fn readonly<'py>(
    arrays: &[(String, Bound<'py, PyArrayDyn<f64>>)],
) -> PyResult<Vec<(String, PyReadonlyArrayDyn<'py, f64>)>> {
    arrays
        .iter()
        .map(|(k, a)| {
            a.try_readonly()
                .map(|r| (k.clone(), r))
                .map_err(|e| Error::new_err(format!("tensor `{k}`: {e}")))
        })
        .collect()
}

fn views<'a>(borrowed: &'a [(String, PyReadonlyArrayDyn<'_, f64>)]) -> TensorViews<'a> {
    borrowed
        .iter()
        .map(|(k, r)| (k.clone(), r.as_array()))
        .collect()
}

/// One tensor handed to Python: int64 when the op's table calls it integer-valued or a
/// mask (each value checked to be an integer within ±2^53 first), else float64 without
/// a copy.
fn py_array<'py>(
    py: Python<'py>,
    op: &dyn registry::Op,
    name: &str,
    v: ArrayD<f64>,
) -> PyResult<Bound<'py, PyAny>> {
    if kind_of(op, name).is_some_and(ElementKind::is_integral) {
        if let Some((flat, x)) = v
            .iter()
            .enumerate()
            .find(|(_, x)| !(x.fract() == 0.0 && x.abs() <= MAX_EXACT_INTEGER))
        {
            return Err(Error::new_err(format!(
                "internal error in liga-ref (a bug, please report it): `{name}` of `{}` is integer-valued but holds {x:?} at index {:?}",
                op.name(),
                liga_ref::gradcheck::unravel(flat, v.shape())
            )));
        }
        return Ok(v.mapv(|x| x as i64).into_pyarray(py).into_any());
    }
    Ok(v.into_pyarray(py).into_any())
}

fn dict_of_arrays<'py>(
    py: Python<'py>,
    op: &dyn registry::Op,
    map: TensorMap,
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    for (k, v) in map {
        let a = py_array(py, op, &k, v)?;
        d.set_item(k, a)?;
    }
    Ok(d)
}

/// The op names, in paper order.
///
/// >>> liga_ref.ops()[:3]
/// ['plane-sweep', 'prob-volume', 'voxel-resample']
#[pyfunction]
fn ops() -> Vec<&'static str> {
    registry::all().iter().map(|op| op.name()).collect()
}

/// The op's full default parameters for `profile` (`"paper"` or `"upstream"`), as
/// `liga-ref params` prints them.
///
/// >>> p = liga_ref.params("depth-loss", "paper")
/// >>> p["depth_bins"]["count"]
/// 288
#[pyfunction]
#[pyo3(signature = (op, profile = "paper"))]
fn params<'py>(py: Python<'py>, op: &str, profile: &str) -> PyResult<Bound<'py, PyAny>> {
    let op = guarded(|| registry::by_name(op))?;
    let p = op.default_params(profile_of(profile)?);
    py_of_json(py, &p)
}

/// The tensors the op reads and writes, as `liga-ref list` shows them: a list of dicts
/// `name`, `layout`, `role`, `kind` (`"real"`, `"integer"` or `"mask"`; integer and
/// mask tensors are handed out as int64 and accepted as integer, bool or float
/// arrays), `meaning`.
///
/// >>> [t["name"] for t in liga_ref.tensors("plane-sweep")][:2]
/// ['feat_left', 'feat_right']
#[pyfunction]
fn tensors<'py>(py: Python<'py>, op: &str) -> PyResult<Bound<'py, PyList>> {
    let op = guarded(|| registry::by_name(op))?;
    let list = PyList::empty(py);
    for t in op.tensors() {
        let d = PyDict::new(py);
        d.set_item("name", t.name)?;
        d.set_item("layout", t.layout)?;
        d.set_item("role", t.role.label())?;
        d.set_item(
            "kind",
            kind_of(op, t.name).map_or("real", ElementKind::label),
        )?;
        d.set_item("meaning", t.meaning)?;
        list.append(d)?;
    }
    Ok(list)
}

/// Runs the oracle; the intermediate results are built only when `intermediates`.
fn run_oracle(
    py: Python<'_>,
    op: &'static dyn registry::Op,
    params: &serde_json::Value,
    tensors: &Bound<'_, PyDict>,
    intermediates: bool,
) -> PyResult<TensorMap> {
    let arrays = arrays_of(py, op, tensors, "tensors")?;
    let borrowed = readonly(&arrays)?;
    let inputs = views(&borrowed);
    py.detach(|| guarded(|| registry::run_checked(op, params, &inputs, "tensors", intermediates)))
}

/// Whether any of `names` is one of `op`'s intermediate results.
fn names_an_intermediate<'a>(
    op: &dyn registry::Op,
    mut names: impl Iterator<Item = &'a str>,
) -> bool {
    names.any(|name| {
        op.tensors()
            .iter()
            .any(|d| d.name == name && d.role == Role::Intermediate)
    })
}

/// Runs `op` on `tensors` (a dict of arrays; float64, float32, integer arrays, bool for
/// masks) with `params` (a dict, JSON text, or a profile name for the defaults).
/// Returns the primary outputs and, when every cotangent `d_<output>` is given, the
/// gradients `d_<input>`: float64 arrays, int64 for integer-valued results (labels,
/// indices, counts, masks). `outputs` names the results wanted instead (intermediates
/// included).
///
/// >>> x = {"feat_left": np.zeros((1, 2, 3, 8)), "feat_right": np.zeros((1, 2, 3, 8)),
/// ...      "focal_baseline": np.array([37.5])}
/// >>> liga_ref.run("plane-sweep", "paper", x)["volume"].shape
/// (1, 4, 72, 3, 8)
#[pyfunction]
#[pyo3(signature = (op, params, tensors, outputs = None))]
fn run<'py>(
    py: Python<'py>,
    op: &str,
    params: &Bound<'py, PyAny>,
    tensors: &Bound<'py, PyDict>,
    outputs: Option<Vec<String>>,
) -> PyResult<Bound<'py, PyDict>> {
    let op = guarded(|| registry::by_name(op))?;
    let p = params_of(py, op, params)?;
    let intermediates = outputs
        .as_ref()
        .is_some_and(|wanted| names_an_intermediate(op, wanted.iter().map(String::as_str)));
    let mut results = run_oracle(py, op, &p, tensors, intermediates)?;
    let role = |name: &str| op.tensors().iter().find(|d| d.name == name).map(|d| d.role);
    match outputs {
        None => results.retain(|k, _| role(k) != Some(Role::Intermediate)),
        Some(wanted) => {
            for w in &wanted {
                if !results.contains_key(w) {
                    let have: Vec<&str> = results.keys().map(|k| k.as_str()).collect();
                    return Err(Error::new_err(format!(
                        "`{w}` is not a result of `{}` for these tensors; it returned: {}",
                        op.name(),
                        have.join(", ")
                    )));
                }
            }
            results.retain(|k, _| wanted.contains(k));
        }
    }
    dict_of_arrays(py, op, results)
}

fn precision_of(name: &str) -> PyResult<Precision> {
    match name {
        "f64" | "float64" => Ok(Precision::F64),
        "f32" | "float32" => Ok(Precision::F32),
        other => Err(Error::new_err(format!(
            "unknown precision `{other}` (use \"f64\" or \"f32\")"
        ))),
    }
}

fn precision_name(p: Precision) -> &'static str {
    match p {
        Precision::F64 => "f64",
        Precision::F32 => "f32",
    }
}

fn report_dict<'py>(py: Python<'py>, report: &CompareReport) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("passed", report.all_passed())?;
    d.set_item(
        "precision",
        if report.float32.is_some() {
            "f32"
        } else {
            "f64"
        },
    )?;
    let rows = PyList::empty(py);
    for row in &report.rows {
        let c = &row.comparison;
        let r = PyDict::new(py);
        r.set_item("name", &c.name)?;
        r.set_item("shape", row.shape.clone())?;
        r.set_item("is_gradient", row.is_gradient)?;
        r.set_item("passed", c.passed)?;
        r.set_item("failed_elements", c.failed_elements)?;
        r.set_item("exempt", row.exempt.clone())?;
        r.set_item("max_abs", c.max_abs)?;
        r.set_item("max_rel", c.max_rel)?;
        match &c.worst {
            Some(w) => {
                let wd = PyDict::new(py);
                wd.set_item("index", w.index.clone())?;
                wd.set_item("expected", w.expected)?;
                wd.set_item("got", w.got)?;
                wd.set_item("allowed", w.allowed)?;
                r.set_item("worst", wd)?;
            }
            None => r.set_item("worst", py.None())?,
        }
        r.set_item("problem", c.problem.clone())?;
        r.set_item("exempt", row.exempt.len())?;
        r.set_item("exempt_elements", row.exempt.clone())?;
        rows.append(r)?;
    }
    d.set_item("tensors", rows)?;
    for (key, t) in [
        ("tolerance", report.tolerance),
        ("gradient_tolerance", report.gradient_tolerance),
    ] {
        let td = PyDict::new(py);
        td.set_item("atol", t.atol)?;
        td.set_item("rtol", t.rtol)?;
        d.set_item(key, td)?;
    }
    match &report.float32 {
        Some(f) => {
            let fd = PyDict::new(py);
            fd.set_item("model", &f.op)?;
            fd.set_item("spec", &f.spec_page)?;
            fd.set_item("exempt", f.exempt)?;
            d.set_item("float32", fd)?;
        }
        None => d.set_item("float32", py.None())?,
    }
    d.set_item("text", render_compare(report))?;
    Ok(d)
}

/// Runs `op` on `tensors` and judges `candidate` (a dict of arrays named like the
/// oracle's results: every output and, when the cotangents are given, every gradient;
/// intermediates optional) against its results, as `liga-ref compare` does.
///
/// `precision="f64"` (default): each element within the op's f64 tolerance
/// (`atol`/`rtol` override it). `precision="f32"`: each element within the allowance
/// the op's float32 error model derives from these inputs (as `liga-ref compare
/// --precision f32`; `atol`/`rtol` are refused), the elements whose value float32 can
/// flip (a decision with a margin below float32's error) exempt and listed.
///
/// Returns a dict: `passed`, `precision`, `tensors` (per tensor: `name`, `shape`,
/// `passed`, `failed_elements`, `max_abs`, `max_rel`, `worst` {`index`, `expected`,
/// `got`, `allowed`}, `problem`, `exempt`, `exempt_elements`), `tolerance`,
/// `gradient_tolerance`, `float32` (the model, its spec page, the exempt count; `None`
/// in f64) and `text` (the CLI's table).
///
/// >>> x = liga_ref.inputs("plane-sweep", "paper")
/// >>> mine = {k: v.astype(np.float32) for k, v in liga_ref.run("plane-sweep", "paper", x).items()}
/// >>> liga_ref.compare("plane-sweep", "paper", x, mine, precision="f32")["passed"]
/// True
#[pyfunction]
#[pyo3(signature = (op, params, tensors, candidate, atol = None, rtol = None, forward_only = false, precision = "f64"))]
#[allow(clippy::too_many_arguments)]
fn compare<'py>(
    py: Python<'py>,
    op: &str,
    params: &Bound<'py, PyAny>,
    tensors: &Bound<'py, PyDict>,
    candidate: &Bound<'py, PyDict>,
    atol: Option<f64>,
    rtol: Option<f64>,
    forward_only: bool,
    precision: &str,
) -> PyResult<Bound<'py, PyDict>> {
    let op = guarded(|| registry::by_name(op))?;
    let precision = precision_of(precision)?;
    if precision == Precision::F32 && (atol.is_some() || rtol.is_some()) {
        return Err(Error::new_err(
            "atol/rtol apply to the f64 tolerances only; precision=\"f32\" derives each element's allowance from the op's float32 error model",
        ));
    }
    let p = params_of(py, op, params)?;
    let arrays = arrays_of(py, op, candidate, "candidate")?;
    let borrowed = readonly(&arrays)?;
    let got = views(&borrowed);
    // Intermediates are compared only when the candidate has them.
    let intermediates = names_an_intermediate(op, got.keys().map(String::as_str));
    let report = match precision {
        Precision::F64 => {
            let expected = run_oracle(py, op, &p, tensors, intermediates)?;
            // The decisions a correct f64 implementation can take the other way: exempt,
            // counted.
            let f64_unstable = if op.has_f64_model() {
                let arrays = arrays_of(py, op, tensors, "tensors")?;
                let borrowed = readonly(&arrays)?;
                let inputs: TensorMap = views(&borrowed)
                    .iter()
                    .map(|(k, v)| (k.clone(), v.to_owned()))
                    .collect();
                py.detach(|| guarded(|| op.f64_model(&p, &inputs, &expected)))?
            } else {
                None
            };
            py.detach(|| {
                guarded(|| {
                    compare_results(
                        op,
                        &expected,
                        &got,
                        "the candidate",
                        atol,
                        rtol,
                        forward_only,
                        f64_unstable.as_ref(),
                    )
                })
            })?
        }
        Precision::F32 => {
            // The float32 model reads the inputs as an owned map (one copy).
            let input_arrays = arrays_of(py, op, tensors, "tensors")?;
            let input_borrowed = readonly(&input_arrays)?;
            let inputs = views(&input_borrowed);
            py.detach(|| {
                guarded(|| {
                    let expected =
                        liga_ref::registry::run_checked(op, &p, &inputs, "tensors", intermediates)?;
                    let owned: TensorMap = inputs
                        .iter()
                        .map(|(k, v)| (k.clone(), v.to_owned()))
                        .collect();
                    let mut judgement = op.f32_model(&p, &owned, &expected)?.ok_or_else(|| {
                        liga_ref::Error::param(
                            "precision",
                            liga_ref::float32::no_model_message(op.id()),
                        )
                    })?;
                    // The model also judges the intermediates; only those computed (the
                    // candidate has them) are compared.
                    judgement
                        .tensors
                        .retain(|name, _| expected.contains_key(name));
                    judgement.check_covers(op.id(), &expected)?;
                    compare_results_f32(
                        op,
                        &expected,
                        &got,
                        "the candidate",
                        &judgement,
                        forward_only,
                    )
                })
            })?
        }
    };
    report_dict(py, &report)
}

/// A tensor's float32 allowance as an array of its shape (a uniform one broadcast).
fn allowance_array(allowed: &Allowance, shape: &[usize]) -> ArrayD<f64> {
    match allowed {
        Allowance::Uniform(a) => ArrayD::from_elem(ndarray::IxDyn(shape), *a),
        Allowance::PerElement(a) => a.as_standard_layout().into_owned(),
    }
}

/// The golden cases of `op` (the contents of `fixtures/<op>.json`, generated in
/// memory), in fixture order: a list of dicts with `op`, `id`, `name`, `comment`,
/// `flags`, `group`, `profile`, `params`, `inputs`, `cotangents`, `outputs`, `gradients`
/// (dicts of arrays; integer-valued tensors int64), `tolerance` and
/// `gradient_tolerance` (`(atol, rtol)`, the f64 rule `|got − expected| <= atol + rtol
/// · |expected|`), `f32_tolerance` (per output and gradient, an array of its shape: the
/// absolute error a float32 implementation may make at each element; `None` for an op
/// without a float32 model) and `f32_unstable` (per tensor, the multi-indices exempt in
/// float32: decisions float32 can flip). Any further per-case field of the fixture
/// file (e.g. a future `f64_unstable`) is passed through as it is in the file.
///
/// >>> c = liga_ref.fixtures("plane-sweep")[0]
/// >>> got = my_plane_sweep(c["inputs"], c["params"])   # float32
/// >>> bool(np.all(np.abs(got - c["outputs"]["volume"]) <= c["f32_tolerance"]["volume"]))
/// True
#[pyfunction]
fn fixtures<'py>(py: Python<'py>, op: &str) -> PyResult<Bound<'py, PyList>> {
    let the_op = guarded(|| registry::by_name(op))?;
    let name = op.to_string();
    let (cases, raw) = py.detach(|| {
        guarded(|| {
            let cases = golden_cases(&name)?;
            let file = registry::fixture_of(the_op)?;
            let raw: Vec<serde_json::Value> = file
                .cases()
                .map(|(_, c)| serde_json::to_value(c).unwrap_or(serde_json::Value::Null))
                .collect();
            Ok((cases, raw))
        })
    })?;
    const KNOWN: &[&str] = &[
        "id",
        "name",
        "comment",
        "flags",
        "inputs",
        "cotangents",
        "outputs",
        "gradients",
        "f32_tolerance",
    ];
    let list = PyList::empty(py);
    for (c, raw) in cases.into_iter().zip(raw) {
        let d = PyDict::new(py);
        d.set_item("op", &c.op)?;
        d.set_item("id", c.id)?;
        d.set_item("name", &c.name)?;
        d.set_item("comment", &c.comment)?;
        d.set_item("flags", c.flags.clone())?;
        d.set_item("group", &c.group)?;
        d.set_item("profile", c.profile.to_string())?;
        d.set_item("params", py_of_json(py, &c.params)?)?;
        d.set_item("tolerance", (c.tolerance.atol, c.tolerance.rtol))?;
        d.set_item(
            "gradient_tolerance",
            (c.gradient_tolerance.atol, c.gradient_tolerance.rtol),
        )?;
        match &c.f32 {
            Some(j) => {
                let t = PyDict::new(py);
                for (name, tensor) in &j.tensors {
                    let shape = c
                        .outputs
                        .get(name)
                        .or_else(|| c.gradients.get(name))
                        .map(|a| a.shape().to_vec())
                        .unwrap_or_default();
                    t.set_item(
                        name,
                        allowance_array(&tensor.allowed, &shape).into_pyarray(py),
                    )?;
                }
                d.set_item("f32_tolerance", t)?;
            }
            None => d.set_item("f32_tolerance", py.None())?,
        }
        d.set_item("f32_unstable", PyDict::new(py))?;
        // Every further field of the case as the file has it (`f32_unstable`, and any
        // field a later schema adds).
        if let serde_json::Value::Object(fields) = &raw {
            for (key, value) in fields {
                if !KNOWN.contains(&key.as_str()) {
                    d.set_item(key, py_of_json(py, value)?)?;
                }
            }
        }
        d.set_item("inputs", dict_of_arrays(py, the_op, c.inputs)?)?;
        d.set_item("cotangents", dict_of_arrays(py, the_op, c.cotangents)?)?;
        d.set_item("outputs", dict_of_arrays(py, the_op, c.outputs)?)?;
        d.set_item("gradients", dict_of_arrays(py, the_op, c.gradients)?)?;
        list.append(d)?;
    }
    Ok(list)
}

/// Checks the trace file at `path` (`liga-ref trace check`, spec/trace.md): returns
/// `(report, text)`, the report as a dict (what `trace check --json` prints) and the
/// text `trace check` prints. `precision` is `"f64"` or `"f32"`; `chain=True` adds the
/// drift from the oracle's chained values; `report_dir` also writes the HTML report.
/// The Python wrapper `liga_ref.trace.check` calls this.
#[pyfunction]
#[pyo3(signature = (path, precision = "f64", chain = false, report_dir = None))]
fn trace_check<'py>(
    py: Python<'py>,
    path: &str,
    precision: &str,
    chain: bool,
    report_dir: Option<&str>,
) -> PyResult<(Bound<'py, PyAny>, String)> {
    let precision = match precision {
        "f64" => liga_ref::verify::Precision::F64,
        "f32" => liga_ref::verify::Precision::F32,
        other => {
            return Err(Error::new_err(format!(
                "precision must be \"f64\" or \"f32\", got {other:?}"
            )))
        }
    };
    let path = std::path::PathBuf::from(path);
    let report_dir = report_dir.map(std::path::PathBuf::from);
    let (json, text) = py.detach(|| {
        guarded(|| {
            let options = liga_ref::trace::CheckOptions { precision, chain };
            let report = liga_ref::trace::check_file(&path, options)?;
            if let Some(dir) = &report_dir {
                liga_ref::trace::report::write_report(dir, &report)?;
            }
            Ok((
                liga_ref::trace::render_json(&report),
                liga_ref::trace::render_text(&report),
            ))
        })
    })?;
    Ok((py_of_json(py, &json)?, text))
}

/// One node of the trace file at `path`, as `liga-ref trace extract` writes it: a dict
/// with `node`, `op`, `params`, `inputs` (what `trace check` feeds the op), `recorded`
/// (the node's recorded results), `missing` and `missing_cotangents`. `liga_ref.run(op,
/// inputs, params)` on it gives the oracle's values the check judges `recorded` against.
/// The Python wrapper `liga_ref.trace.extract` calls this.
#[pyfunction]
fn trace_extract<'py>(py: Python<'py>, path: &str, node: &str) -> PyResult<Bound<'py, PyDict>> {
    let path = std::path::PathBuf::from(path);
    let node = node.to_string();
    let n = py.detach(|| {
        guarded(|| {
            let mut t = liga_ref::trace::open_trace(&path)?;
            liga_ref::trace::check::extract_node(&mut t, &node)
        })
    })?;
    let op = guarded(|| registry::by_name(n.op))?;
    let d = PyDict::new(py);
    d.set_item("node", &n.node)?;
    d.set_item("op", n.op)?;
    d.set_item("params", py_of_json(py, &n.params)?)?;
    d.set_item("inputs", dict_of_arrays(py, op, n.inputs)?)?;
    d.set_item("recorded", dict_of_arrays(py, op, n.recorded)?)?;
    d.set_item("missing", n.missing)?;
    d.set_item("missing_cotangents", n.missing_cotangents)?;
    Ok(d)
}

/// Seeded random inputs for `op`, the same values bit for bit as `liga-ref inputs op
/// --size SIZE --seed SEED [--no-cotangents]` writes (integer-valued tensors as
/// int64; the `.npz` file holds the same values as float64). `params`: a dict, JSON
/// text or a profile name; `size`: `"toy"` (a few elements per axis) or `"paper"` (the
/// paper's training sizes); `cotangents`: also the seed cotangents `d_<output>`, so
/// that `run` returns the gradients.
///
/// >>> x = liga_ref.inputs("depth-loss", "paper", size="toy", seed=3)
/// >>> sorted(x)
/// ['cost', 'd_loss', 'depth_gt']
#[pyfunction]
#[pyo3(signature = (op, params = None, size = "toy", seed = 0, cotangents = true))]
fn inputs<'py>(
    py: Python<'py>,
    op: &str,
    params: Option<&Bound<'py, PyAny>>,
    size: &str,
    seed: u64,
    cotangents: bool,
) -> PyResult<Bound<'py, PyDict>> {
    let op = guarded(|| registry::by_name(op))?;
    let p = match params {
        None => op.default_params(Profile::Paper),
        Some(params) => params_of(py, op, params)?,
    };
    let size = match size {
        "toy" => ExampleSize::Toy,
        "paper" => ExampleSize::Paper,
        other => {
            return Err(Error::new_err(format!(
                "unknown size `{other}` (use \"toy\" or \"paper\")"
            )))
        }
    };
    let tensors = py.detach(|| guarded(|| op.example_inputs(&p, size, seed, cotangents)))?;
    dict_of_arrays(py, op, tensors)
}

/// One per-case result of `verify`'s `results` list: `{"id": int, "outputs": {...},
/// "gradients": {...}}` (gradients optional), tensors as arrays.
fn case_results<'py>(
    py: Python<'py>,
    op: &dyn registry::Op,
    item: &Bound<'py, PyAny>,
    n: usize,
) -> PyResult<(u32, TensorMap)> {
    let what = format!("results[{n}]");
    let d = item.cast::<PyDict>().map_err(|_| {
        Error::new_err(format!(
            "{what}: expected a dict with `id`, `outputs`, `gradients`"
        ))
    })?;
    let id: u32 = d
        .get_item("id")?
        .ok_or_else(|| Error::new_err(format!("{what}: no `id`")))?
        .extract()
        .map_err(|_| Error::new_err(format!("{what}: `id` must be a non-negative integer")))?;
    for key in d.keys() {
        let key: String = key.extract()?;
        if !matches!(key.as_str(), "id" | "outputs" | "gradients") {
            return Err(Error::new_err(format!(
                "{what}: unknown field `{key}` (a result has `id`, `outputs`, `gradients`)"
            )));
        }
    }
    let mut map = TensorMap::new();
    for part in ["outputs", "gradients"] {
        let Some(tensors) = d.get_item(part)? else {
            continue;
        };
        let tensors = tensors
            .cast::<PyDict>()
            .map_err(|_| Error::new_err(format!("{what}.{part}: expected a dict of arrays")))?;
        for (name, a) in arrays_of(py, op, tensors, &format!("{what}.{part}"))? {
            let owned = a.try_readonly()?.as_array().to_owned();
            map.insert(name, owned);
        }
    }
    Ok((id, map))
}

/// The dict of a golden-case report ([`OpReport`], as `liga-ref verify` prints it).
fn op_report_dict<'py>(py: Python<'py>, r: &OpReport) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("op", &r.op)?;
    d.set_item("passed", r.all_passed())?;
    d.set_item("cases", r.cases)?;
    d.set_item("passed_cases", r.passed)?;
    d.set_item("max_abs", r.max_abs)?;
    d.set_item("max_rel", r.max_rel)?;
    d.set_item("worst", r.worst.clone())?;
    let failures = PyList::empty(py);
    for f in &r.failures {
        let fd = PyDict::new(py);
        fd.set_item("id", f.id)?;
        fd.set_item("name", &f.name)?;
        fd.set_item("flags", f.flags.clone())?;
        fd.set_item("reasons", f.reasons.clone())?;
        failures.append(fd)?;
    }
    d.set_item("failures", failures)?;
    d.set_item("exempt_elements", r.exempt_elements)?;
    d.set_item("exempt_cases", r.exempt_cases)?;
    Ok(d)
}

/// Judges per-case results against the golden cases of `op`, as `liga-ref verify`
/// judges a candidate file: `results` is a list of `{"id": case id, "outputs": {name:
/// array}, "gradients": {name: array}}` (the fixture's case ids, `fixtures(op)[i]["id"]`).
/// `precision="f64"`: each group's f64 tolerance (times `tolerance_scale`);
/// `precision="f32"`: each case's `f32_tolerance`, its `f32_unstable` elements exempt
/// and counted. A case without a result, a missing tensor, a wrong shape, NaN where
/// a finite value is expected, or an id that is no case fails.
///
/// Returns a dict: `passed`, `cases`, `passed_cases`, `max_abs`, `max_rel`, `worst`,
/// `failures` (`id`, `name`, `flags`, `reasons`), `exempt_elements`, `exempt_cases`,
/// `text` (the CLI's table).
///
/// >>> results = [{"id": c["id"], "outputs": my_op(c["inputs"], c["params"])}
/// ...            for c in liga_ref.fixtures("iou3d")]
/// >>> liga_ref.verify("iou3d", results, precision="f32", forward_only=True)["passed"]
/// True
#[pyfunction]
#[pyo3(signature = (op, results, precision = "f64", forward_only = false, tolerance_scale = 1.0))]
fn verify<'py>(
    py: Python<'py>,
    op: &str,
    results: &Bound<'py, PyAny>,
    precision: &str,
    forward_only: bool,
    tolerance_scale: f64,
) -> PyResult<Bound<'py, PyDict>> {
    let the_op = guarded(|| registry::by_name(op))?;
    let options = CheckOptions {
        precision: precision_of(precision)?,
        forward_only,
        tolerance_scale,
        ..CheckOptions::default()
    };
    let mut by_id = std::collections::BTreeMap::new();
    for (n, item) in results.try_iter()?.enumerate() {
        let (id, map) = case_results(py, the_op, &item?, n)?;
        if by_id.insert(id, map).is_some() {
            return Err(Error::new_err(format!(
                "results: case id {id} appears more than once"
            )));
        }
    }
    let mut report = py.detach(|| {
        guarded(|| {
            conformance::check_golden(op, &options, |case| {
                by_id
                    .get(&case.id)
                    .cloned()
                    .ok_or_else(|| liga_ref::Error::param("results", "no result for this case"))
            })
        })
    })?;
    let ids: Vec<u32> = guarded(|| golden_cases(op))?.iter().map(|c| c.id).collect();
    for id in by_id.keys().filter(|id| !ids.contains(id)) {
        report.failures.push(CaseFailure {
            id: *id,
            name: String::new(),
            flags: Vec::new(),
            reasons: vec![format!("case {id} is not in the fixture file")],
        });
    }
    let d = op_report_dict(py, &report)?;
    d.set_item("precision", precision_name(options.precision))?;
    d.set_item("text", render_reports(std::slice::from_ref(&report)))?;
    Ok(d)
}

/// A Python exception that must stop the check (Ctrl-C, `sys.exit`), kept to be raised
/// again once the driver returns.
fn stops_the_check(py: Python<'_>, e: &PyErr) -> bool {
    e.is_instance_of::<PyKeyboardInterrupt>(py) || e.is_instance_of::<PySystemExit>(py)
}

/// The candidate's results as f64 tensors, by [`arrays_of`]'s dtype rules (float16,
/// complex, objects refused, naming the tensor); `Err` with the problem in words.
fn candidate_results(
    py: Python<'_>,
    op: &dyn registry::Op,
    returned: &Bound<'_, PyAny>,
) -> std::result::Result<TensorMap, String> {
    let Ok(d) = returned.cast::<PyDict>() else {
        let type_name = returned
            .get_type()
            .name()
            .map(|n| n.to_string())
            .unwrap_or_else(|_| "?".into());
        return Err(format!(
            "fn returned a {type_name}, not a dict of arrays named like `{}`'s results",
            op.name()
        ));
    };
    let arrays = arrays_of(py, op, d, "fn's results").map_err(|e| e.to_string())?;
    let mut map = TensorMap::new();
    for (name, a) in arrays {
        let r = a.try_readonly().map_err(|e| e.to_string())?;
        map.insert(name, r.as_array().to_owned());
    }
    Ok(map)
}

/// The conformance driver ([`liga_ref::conformance::check`]) on the Python callable
/// `fn(inputs, params) -> dict of arrays`: the golden cases and `random` seeded random
/// cases, judged by `precision`, the first failing random case shrunk. Returns a dict:
/// `passed`, `text` (the report), `golden` (the golden cases' report or `None`),
/// `random_cases`, `random_requested`, `random_exempt`, `failure` (the shrunk case:
/// `seed`, `case_index`, `profile`, `params`, `inputs`, `shapes`, `size`, `reasons`,
/// `original_shapes`, `original_reasons`, `shrink_steps`; or `None`).
/// `liga_ref.testing.check` is the documented way in.
#[pyfunction]
#[pyo3(name = "_check")]
#[pyo3(signature = (op, fn_, params = None, precision = "f64", golden = true, random = 200, seed = 0, sizes = 1, profile = None, forward_only = false, flags = None, max_shrink_steps = 2000))]
#[allow(clippy::too_many_arguments)]
fn check<'py>(
    py: Python<'py>,
    op: &str,
    fn_: &Bound<'py, PyAny>,
    params: Option<&Bound<'py, PyAny>>,
    precision: &str,
    golden: bool,
    random: u32,
    seed: u64,
    sizes: usize,
    profile: Option<&str>,
    forward_only: bool,
    flags: Option<Vec<String>>,
    max_shrink_steps: u32,
) -> PyResult<Bound<'py, PyDict>> {
    let the_op = guarded(|| registry::by_name(op))?;
    if !fn_.is_callable() {
        return Err(Error::new_err(
            "fn must be callable: fn(inputs, params) -> dict of arrays",
        ));
    }
    let fixed = match params {
        None => None,
        Some(p) => {
            if let Ok(name) = p.extract::<String>() {
                if name == "paper" || name == "upstream" {
                    return Err(Error::new_err(
                        "params: give a dict (fields to fix) or None (random parameters); for one profile use profile=\"paper\" or \"upstream\"",
                    ));
                }
            }
            Some(json_of(py, p, "params")?)
        }
    };
    let options = CheckOptions {
        precision: precision_of(precision)?,
        forward_only,
        tolerance_scale: 1.0,
        flags: flags.unwrap_or_default(),
        profile: profile.map(profile_of).transpose()?,
        params: fixed,
        golden,
        random,
        seed,
        sizes: Sizes { scale: sizes },
        max_shrink_steps,
    };
    let mut stop: Option<PyErr> = None;
    let mut candidate =
        |p: &serde_json::Value, inputs: &TensorMap| -> liga_ref::Result<TensorMap> {
            let fail = |msg: String| liga_ref::Error::param("fn", msg);
            if stop.is_some() {
                return Err(fail("interrupted".into()));
            }
            let to_py = || -> PyResult<(Bound<'py, PyDict>, Bound<'py, PyAny>)> {
                Ok((
                    dict_of_arrays(py, the_op, inputs.clone())?,
                    py_of_json(py, p)?,
                ))
            };
            let (py_inputs, py_params) = to_py().map_err(|e| fail(format!("(harness) {e}")))?;
            let returned = match fn_.call1((py_inputs, py_params)) {
                Ok(r) => r,
                Err(e) => {
                    let text = e.to_string();
                    if stops_the_check(py, &e) {
                        stop = Some(e);
                    }
                    return Err(fail(format!("fn raised {text}")));
                }
            };
            candidate_results(py, the_op, &returned).map_err(fail)
        };
    let result = guarded(|| conformance::check(op, &mut candidate, &options));
    if let Some(e) = stop {
        return Err(e);
    }
    let report = result?;
    let d = PyDict::new(py);
    d.set_item("op", &report.op)?;
    d.set_item("passed", report.passed())?;
    d.set_item("precision", precision_name(report.precision))?;
    d.set_item("text", report.render())?;
    match &report.golden {
        Some(g) => d.set_item("golden", op_report_dict(py, g)?)?,
        None => d.set_item("golden", py.None())?,
    }
    d.set_item("random_cases", report.random_cases)?;
    d.set_item("random_requested", report.random_requested)?;
    d.set_item("random_exempt", report.random_exempt)?;
    match &report.failure {
        None => d.set_item("failure", py.None())?,
        Some(f) => {
            let fd = PyDict::new(py);
            fd.set_item("seed", f.seed)?;
            fd.set_item("case_index", f.case_index)?;
            fd.set_item("profile", f.profile.name())?;
            fd.set_item("params", py_of_json(py, &f.params)?)?;
            fd.set_item("inputs", dict_of_arrays(py, the_op, f.inputs.clone())?)?;
            fd.set_item("shapes", f.shapes())?;
            fd.set_item("size", f.size())?;
            fd.set_item("reasons", f.reasons.clone())?;
            fd.set_item("original_shapes", f.original_shapes.clone())?;
            fd.set_item("original_reasons", f.original_reasons.clone())?;
            fd.set_item("shrink_steps", f.shrink_steps)?;
            d.set_item("failure", fd)?;
        }
    }
    Ok(d)
}

/// The native extension `liga_ref._liga_ref`; the package `liga_ref`
/// (python/liga_ref/__init__.py) re-exports its names.
#[pymodule]
#[pyo3(name = "_liga_ref")]
fn native_module(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("Error", m.py().get_type::<Error>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_function(wrap_pyfunction!(ops, m)?)?;
    m.add_function(wrap_pyfunction!(params, m)?)?;
    m.add_function(wrap_pyfunction!(tensors, m)?)?;
    m.add_function(wrap_pyfunction!(run, m)?)?;
    m.add_function(wrap_pyfunction!(compare, m)?)?;
    m.add_function(wrap_pyfunction!(verify, m)?)?;
    m.add_function(wrap_pyfunction!(fixtures, m)?)?;
    m.add_function(wrap_pyfunction!(trace_check, m)?)?;
    m.add_function(wrap_pyfunction!(trace_extract, m)?)?;
    m.add_function(wrap_pyfunction!(inputs, m)?)?;
    m.add_function(wrap_pyfunction!(check, m)?)?;
    Ok(())
}
