//! The Python module `liga_ref` (cargo feature `python`; built by maturin from
//! `pyproject.toml`): the oracle in process, NumPy arrays in and out.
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
//! * `run(op, params, tensors)` — the primary results (outputs, and gradients when
//!   the cotangents are given); `outputs=[...]` names the results wanted, intermediates
//!   included.
//! * `compare(op, params, tensors, candidate, atol=None, rtol=None,
//!   forward_only=False)` — the per-tensor report `liga-ref compare` prints, as a dict
//!   (with its text under `"text"`).
//! * `fixtures(op)` — the golden cases, as dicts of arrays.
//! * `Error` — every error of the oracle (a subclass of `ValueError`), carrying its
//!   message; a panic inside the oracle (a bug) also becomes `Error`, never a crash.
//!
//! Copies: a C-contiguous float64 input is borrowed (no copy) by the ops whose adapters
//! borrow their inputs (plane sweep, depth loss, voxel resampling) and copied once by
//! the others; float32 (widened exactly), other layouts and Python scalars or lists
//! are converted once by NumPy. Results are handed to NumPy without a copy (the
//! arrays own the oracle's buffers). `compare` borrows the candidate's tensors alike.
//! The GIL is released while the oracle computes.

use std::panic::{catch_unwind, AssertUnwindSafe};

use numpy::{IntoPyArray, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::create_exception;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use crate::conformance::golden_cases;
use crate::profile::Profile;
use crate::registry::{self, Role};
use crate::tensor::{TensorMap, TensorViews};
use crate::verify::{compare_results, render_compare, CompareReport};

create_exception!(
    liga_ref,
    Error,
    PyValueError,
    "An error of the oracle (shape, non-finite value, parameter, unknown op): the message is the oracle's."
);

fn to_py_err(e: crate::Error) -> PyErr {
    Error::new_err(e.to_string())
}

/// Runs `f`, turning an oracle error into `liga_ref.Error` and a panic (a bug) too.
fn guarded<T>(f: impl FnOnce() -> crate::Result<T>) -> PyResult<T> {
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

/// Each value as a float64 C-contiguous NumPy array: the same object when it already is
/// one (then borrowed, no copy), else `numpy.asarray(value, float64, order="C")` for
/// float64 and float32 arrays and Python numbers or lists; other dtypes are an error.
fn arrays_of<'py>(
    py: Python<'py>,
    tensors: &Bound<'py, PyDict>,
    what: &str,
) -> PyResult<Vec<(String, Bound<'py, PyArrayDyn<f64>>)>> {
    let np = py.import("numpy")?;
    let mut out = Vec::new();
    for (key, value) in tensors.iter() {
        let name: String = key
            .extract()
            .map_err(|_| Error::new_err(format!("{what}: tensor names must be strings")))?;
        if let Ok(a) = value.cast::<PyArrayDyn<f64>>() {
            if a.is_c_contiguous() {
                out.push((name, a.clone()));
                continue;
            }
        }
        let asarray = np.call_method1("asarray", (&value,))?;
        let kind: String = asarray.getattr("dtype")?.getattr("kind")?.extract()?;
        let itemsize: usize = asarray.getattr("dtype")?.getattr("itemsize")?.extract()?;
        let is_float = kind == "f" && (itemsize == 8 || itemsize == 4);
        let is_python_number = value.is_instance_of::<pyo3::types::PyFloat>()
            || value.is_instance_of::<pyo3::types::PyInt>()
            || value.is_instance_of::<PyList>();
        if !(is_float || is_python_number) {
            let dtype: String = asarray.getattr("dtype")?.str()?.extract()?;
            return Err(Error::new_err(format!(
                "{what}: tensor `{name}` has dtype {dtype}; expected float64 or float32"
            )));
        }
        let options = PyDict::new(py);
        options.set_item("dtype", np.getattr("float64")?)?;
        options.set_item("order", "C")?;
        let converted = np
            .call_method("asarray", (asarray,), Some(&options))?
            .cast_into::<PyArrayDyn<f64>>()
            .map_err(|e| Error::new_err(format!("{what}: tensor `{name}`: {e}")))?;
        out.push((name, converted));
    }
    Ok(out)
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

fn dict_of_arrays<'py>(py: Python<'py>, map: TensorMap) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    for (k, v) in map {
        d.set_item(k, v.into_pyarray(py))?;
    }
    Ok(d)
}

/// The op names, in paper order.
#[pyfunction]
fn ops() -> Vec<&'static str> {
    registry::all().iter().map(|op| op.name()).collect()
}

/// The op's full default parameters for `profile` (`"paper"` or `"upstream"`).
#[pyfunction]
#[pyo3(signature = (op, profile = "paper"))]
fn params<'py>(py: Python<'py>, op: &str, profile: &str) -> PyResult<Bound<'py, PyAny>> {
    let op = guarded(|| registry::by_name(op))?;
    let p = op.default_params(profile_of(profile)?);
    py_of_json(py, &p)
}

/// The tensors the op reads and writes: a list of dicts `name`, `layout`, `role`,
/// `meaning`.
#[pyfunction]
fn tensors<'py>(py: Python<'py>, op: &str) -> PyResult<Bound<'py, PyList>> {
    let op = guarded(|| registry::by_name(op))?;
    let list = PyList::empty(py);
    for t in op.tensors() {
        let d = PyDict::new(py);
        d.set_item("name", t.name)?;
        d.set_item("layout", t.layout)?;
        d.set_item("role", t.role.label())?;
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
    let arrays = arrays_of(py, tensors, "tensors")?;
    let borrowed = readonly(&arrays)?;
    let inputs = views(&borrowed);
    py.detach(|| guarded(|| op.run_views_selected(params, &inputs, "tensors", intermediates)))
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

/// Runs `op` on `tensors` (a dict of arrays) with `params` (a dict, JSON text, or a
/// profile name). Returns the primary outputs and, when every cotangent is given, the
/// gradients, as float64 arrays; `outputs` names the results wanted instead
/// (intermediates included).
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
    dict_of_arrays(py, results)
}

fn report_dict<'py>(py: Python<'py>, report: &CompareReport) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("passed", report.all_passed())?;
    let rows = PyList::empty(py);
    for row in &report.rows {
        let c = &row.comparison;
        let r = PyDict::new(py);
        r.set_item("name", &c.name)?;
        r.set_item("shape", row.shape.clone())?;
        r.set_item("is_gradient", row.is_gradient)?;
        r.set_item("passed", c.passed)?;
        r.set_item("failed_elements", c.failed_elements)?;
        r.set_item("exempt", row.exempt)?;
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
    d.set_item("text", render_compare(report))?;
    Ok(d)
}

/// Runs `op` and compares `candidate` (a dict of arrays named like the oracle's
/// results) with its results: the report `liga-ref compare` prints, as a dict with
/// `passed`, `tensors` (one dict per tensor), the tolerances, and `text`.
#[pyfunction]
#[pyo3(signature = (op, params, tensors, candidate, atol = None, rtol = None, forward_only = false))]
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
) -> PyResult<Bound<'py, PyDict>> {
    let op = guarded(|| registry::by_name(op))?;
    let p = params_of(py, op, params)?;
    let arrays = arrays_of(py, candidate, "candidate")?;
    let borrowed = readonly(&arrays)?;
    let got = views(&borrowed);
    // Intermediates are compared only when the candidate has them.
    let intermediates = names_an_intermediate(op, got.keys().map(String::as_str));
    let expected = run_oracle(py, op, &p, tensors, intermediates)?;
    // The decisions a correct f64 implementation can take the other way: exempt, counted.
    let f64_unstable = if op.has_f64_model() {
        let arrays = arrays_of(py, tensors, "tensors")?;
        let borrowed = readonly(&arrays)?;
        let inputs: TensorMap = views(&borrowed)
            .iter()
            .map(|(k, v)| (k.clone(), v.to_owned()))
            .collect();
        py.detach(|| guarded(|| op.f64_model(&p, &inputs, &expected)))?
    } else {
        None
    };
    let report = py.detach(|| {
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
    })?;
    report_dict(py, &report)
}

/// The golden cases of `op`, in fixture order: a list of dicts with `id`, `name`,
/// `comment`, `flags`, `group`, `profile`, `params`, `inputs`, `cotangents`, `outputs`,
/// `gradients` (dicts of arrays), `tolerance` and `gradient_tolerance` (`(atol, rtol)`).
#[pyfunction]
fn fixtures<'py>(py: Python<'py>, op: &str) -> PyResult<Bound<'py, PyList>> {
    let name = op.to_string();
    let cases = py.detach(|| guarded(|| golden_cases(&name)))?;
    let list = PyList::empty(py);
    for c in cases {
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
        d.set_item("inputs", dict_of_arrays(py, c.inputs)?)?;
        d.set_item("cotangents", dict_of_arrays(py, c.cotangents)?)?;
        d.set_item("outputs", dict_of_arrays(py, c.outputs)?)?;
        d.set_item("gradients", dict_of_arrays(py, c.gradients)?)?;
        list.append(d)?;
    }
    Ok(list)
}

/// The module.
#[pymodule]
fn liga_ref(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("Error", m.py().get_type::<Error>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_function(wrap_pyfunction!(ops, m)?)?;
    m.add_function(wrap_pyfunction!(params, m)?)?;
    m.add_function(wrap_pyfunction!(tensors, m)?)?;
    m.add_function(wrap_pyfunction!(run, m)?)?;
    m.add_function(wrap_pyfunction!(compare, m)?)?;
    m.add_function(wrap_pyfunction!(fixtures, m)?)?;
    Ok(())
}
