//! Every registered op, fed broken versions of its own example inputs, returns an
//! error — never a panic, never a silent result. This is the library side of "the CLI
//! exits non-zero and never panics"; `tests/suite/cli.rs` checks the process side.

use std::panic::{catch_unwind, AssertUnwindSafe};

use liga_ref::fixtures::tensors_from_json;
use liga_ref::profile::Profile;
use liga_ref::registry::{self, ElementKind, ExampleSize, Op, Role};
use liga_ref::tensor::TensorMap;
use ndarray::{ArrayD, IxDyn};

fn run_guarded(
    op: &dyn Op,
    params: &serde_json::Value,
    inputs: &TensorMap,
    what: &str,
) -> Option<liga_ref::Result<TensorMap>> {
    catch_unwind(AssertUnwindSafe(|| op.run(params, inputs, what))).ok()
}

/// Inputs whose extents are free by design, so that a changed last extent is a valid
/// input rather than an error: Eq. 2 samples each tensor at whatever resolution it has
/// (the index rules in the parameters carry the geometry; `spec/voxel_resample.md`).
const FREE_EXTENTS: &[(&str, &str)] = &[
    ("voxel-resample", "stereo_volume"),
    ("voxel-resample", "semantic_feature"),
    ("voxel-resample", "depth_probability"),
    // Any number of classes is legal.
    ("decode-detections", "cls_logits"),
    ("nms-bev", "scores"),
];

fn inputs_for(op: &dyn Op, profile: Profile) -> (serde_json::Value, TensorMap) {
    let params = op.default_params(profile);
    let inputs = op
        .example_inputs(&params, ExampleSize::Toy, 7, true)
        .unwrap_or_else(|e| panic!("{}: example inputs for {profile}: {e}", op.name()));
    (params, inputs)
}

/// The smallest golden case of `op` for `profile` (its parameters and inputs with
/// cotangents) that has exactly the tensors of the example inputs, or the example inputs
/// when no case does. The broken-input checks below need every input kind, not size:
/// some ops' example inputs keep the paper's grid (voxel-resample's 1.7 M voxels), which
/// made each of the few hundred broken variants a full-size evaluation.
fn small_inputs_for(op: &dyn Op, profile: Profile) -> (serde_json::Value, TensorMap) {
    let (params, example) = inputs_for(op, profile);
    let fixture =
        registry::fixture_of(op).unwrap_or_else(|e| panic!("{}: fixture: {e}", op.name()));
    let mut best: Option<(usize, serde_json::Value, TensorMap)> = None;
    for group in fixture.test_groups.iter().filter(|g| g.profile == profile) {
        for case in &group.cases {
            let mut tensors = tensors_from_json(&case.inputs, "inputs").unwrap();
            tensors.extend(tensors_from_json(&case.cotangents, "cotangents").unwrap());
            let same_kinds = tensors.keys().eq(example.keys());
            let size: usize = tensors.values().map(|t| t.len()).sum();
            if same_kinds && best.as_ref().is_none_or(|(s, _, _)| size < *s) {
                best = Some((size, group.params.clone(), tensors));
            }
        }
    }
    match best {
        Some((_, params, tensors)) => (params, tensors),
        None => (params, example),
    }
}

#[test]
fn example_inputs_run_cleanly_in_both_profiles() {
    for op in registry::all() {
        for profile in Profile::ALL {
            let (params, inputs) = inputs_for(op, profile);
            let out = run_guarded(op, &params, &inputs, "example")
                .unwrap_or_else(|| panic!("{} panicked", op.name()));
            let out = out.unwrap_or_else(|e| panic!("{} ({profile}): {e}", op.name()));
            for (name, t) in &out {
                assert!(
                    t.iter().all(|v| v.is_finite()),
                    "{} ({profile}): non-finite value in {name}",
                    op.name()
                );
            }
            // The table's element kinds hold: what it calls integer or mask is integral
            // (what `liga-ref run` writes as int64), a mask is 0 or 1.
            for (name, t) in inputs.iter().chain(&out) {
                let kind = op.tensors().iter().find(|d| d.name == name).map(|d| d.kind);
                let ok = |v: f64| match kind {
                    Some(ElementKind::Integer) => v.fract() == 0.0,
                    Some(ElementKind::Mask) => v == 0.0 || v == 1.0,
                    _ => true,
                };
                assert!(
                    t.iter().all(|&v| ok(v)),
                    "{} ({profile}): {name} is a {:?} tensor but holds other values",
                    op.name(),
                    kind
                );
            }
        }
    }
}

/// Breaks one input tensor at a time and expects an `Err`.
#[test]
fn broken_inputs_are_errors_not_panics() {
    let mut checked = 0;
    for op in registry::all() {
        let docs = op.tensors();
        for profile in Profile::ALL {
            let (params, inputs) = small_inputs_for(op, profile);
            for (name, tensor) in &inputs {
                let role = docs.iter().find(|d| d.name == name).map(|d| d.role);
                let mut variants: Vec<(String, TensorMap)> = Vec::new();
                // A required input removed (cotangents are optional: removing one is legal).
                if role != Some(Role::Cotangent) {
                    let mut m = inputs.clone();
                    m.remove(name);
                    variants.push((format!("without {name}"), m));
                }
                // One more axis (for a scalar two: shape (1,) is a legal way to give a
                // scalar, see `a_scalar_may_be_given_as_a_one_element_vector`).
                let mut shape = tensor.shape().to_vec();
                shape.insert(0, 1);
                if tensor.ndim() == 0 {
                    shape.insert(0, 1);
                }
                let mut m = inputs.clone();
                m.insert(
                    name.clone(),
                    tensor.clone().into_shape_clone(IxDyn(&shape)).unwrap(),
                );
                variants.push((format!("{name} with an extra axis"), m));
                // A wrong extent on the last axis (when there is one).
                let free = FREE_EXTENTS.contains(&(op.name(), name.as_str()));
                if !tensor.shape().is_empty() && !free {
                    let mut shape = tensor.shape().to_vec();
                    *shape.last_mut().unwrap() += 3;
                    let mut m = inputs.clone();
                    m.insert(name.clone(), ArrayD::from_elem(IxDyn(&shape), 0.5));
                    variants.push((format!("{name} with a wrong last extent"), m));
                }
                // NaN and infinity in the first element.
                for bad in [f64::NAN, f64::INFINITY] {
                    if !tensor.is_empty() {
                        let mut t = tensor.clone();
                        *t.iter_mut().next().unwrap() = bad;
                        let mut m = inputs.clone();
                        m.insert(name.clone(), t);
                        variants.push((format!("{name} with {bad} at index 0"), m));
                    }
                }
                for (what, m) in variants {
                    let r = run_guarded(op, &params, &m, &what)
                        .unwrap_or_else(|| panic!("{} ({profile}) panicked on {what}", op.name()));
                    assert!(r.is_err(), "{} ({profile}) accepted {what}", op.name());
                    checked += 1;
                }
            }
            // An unknown tensor name is rejected as a typo.
            let mut m = inputs.clone();
            m.insert("no_such_tensor".into(), ArrayD::zeros(IxDyn(&[1])));
            let r = run_guarded(op, &params, &m, "typo")
                .unwrap_or_else(|| panic!("{} panicked on a typo", op.name()));
            assert!(r.is_err(), "{} accepted an unknown tensor", op.name());
        }
    }
    assert!(checked > 20, "only {checked} variants checked");
}

/// Zero extents and garbage parameters: an error or a clean result, never a panic.
#[test]
fn zero_extents_and_bad_parameters_never_panic() {
    for op in registry::all() {
        let (params, inputs) = small_inputs_for(op, Profile::Upstream);
        for (name, tensor) in &inputs {
            for axis in 0..tensor.ndim() {
                let mut shape = tensor.shape().to_vec();
                shape[axis] = 0;
                let mut m = inputs.clone();
                m.insert(name.clone(), ArrayD::zeros(IxDyn(&shape)));
                let what = format!("{name} with extent 0 on axis {axis}");
                let _ = run_guarded(op, &params, &m, &what)
                    .unwrap_or_else(|| panic!("{} panicked on {what}", op.name()));
            }
        }
        let garbage = [
            serde_json::json!({}),
            serde_json::json!(null),
            serde_json::json!([1, 2, 3]),
            serde_json::json!({"profile": "paper", "unexpected": true}),
        ];
        for g in garbage {
            let r = run_guarded(op, &g, &inputs, "garbage params")
                .unwrap_or_else(|| panic!("{} panicked on params {g}", op.name()));
            assert!(r.is_err(), "{} accepted params {g}", op.name());
        }
        // Every numeric field of the parameters set to NaN, 0, -1 and 1e308 in turn.
        let mut paths = Vec::new();
        collect_numeric_paths(&params, &mut Vec::new(), &mut paths);
        for path in paths {
            for v in [f64::NAN, 0.0, -1.0, 1e308] {
                let mut p = params.clone();
                set_path(&mut p, &path, v);
                let what = format!("param {} = {v}", path.join("."));
                let _ = run_guarded(op, &p, &inputs, &what)
                    .unwrap_or_else(|| panic!("{} panicked on {what}", op.name()));
            }
        }
    }
}

fn collect_numeric_paths(
    v: &serde_json::Value,
    prefix: &mut Vec<String>,
    out: &mut Vec<Vec<String>>,
) {
    match v {
        serde_json::Value::Number(_) => out.push(prefix.clone()),
        serde_json::Value::Object(map) => {
            for (k, child) in map {
                prefix.push(k.clone());
                collect_numeric_paths(child, prefix, out);
                prefix.pop();
            }
        }
        _ => {}
    }
}

fn set_path(v: &mut serde_json::Value, path: &[String], x: f64) {
    let mut cur = v;
    for k in path {
        cur = cur.get_mut(k).expect("path exists");
    }
    // serde_json cannot hold NaN; a NaN parameter reaches an op as the string "NaN",
    // which must be a parse error, not a panic.
    *cur = serde_json::Number::from_f64(x)
        .map(serde_json::Value::Number)
        .unwrap_or_else(|| "NaN".into());
}

/// Every numeric leaf of the parameters (object fields and array elements), as a path of
/// keys (array elements by their index).
fn numeric_leaves(v: &serde_json::Value, prefix: &mut Vec<String>, out: &mut Vec<Vec<String>>) {
    match v {
        serde_json::Value::Number(_) => out.push(prefix.clone()),
        serde_json::Value::Object(map) => {
            for (k, child) in map {
                prefix.push(k.clone());
                numeric_leaves(child, prefix, out);
                prefix.pop();
            }
        }
        serde_json::Value::Array(items) => {
            for (i, child) in items.iter().enumerate() {
                prefix.push(i.to_string());
                numeric_leaves(child, prefix, out);
                prefix.pop();
            }
        }
        _ => {}
    }
}

/// The value at `path` (object keys and array indices).
fn leaf_mut<'a>(v: &'a mut serde_json::Value, path: &[String]) -> &'a mut serde_json::Value {
    let mut cur = v;
    for k in path {
        cur = match cur {
            serde_json::Value::Array(items) => &mut items[k.parse::<usize>().unwrap()],
            other => other.get_mut(k).expect("path exists"),
        };
    }
    cur
}

/// Every op in both profiles with its parameters, its smallest golden case's inputs
/// and the paths of its numeric parameter leaves: what the parameter probes walk.
fn probe_sites() -> Vec<(
    &'static dyn registry::Op,
    Profile,
    serde_json::Value,
    TensorMap,
    Vec<Vec<String>>,
)> {
    let mut sites = Vec::new();
    for op in registry::all() {
        for profile in Profile::ALL {
            let (params, inputs) = small_inputs_for(op, profile);
            let mut paths = Vec::new();
            numeric_leaves(&params, &mut Vec::new(), &mut paths);
            sites.push((op, profile, params, inputs, paths));
        }
    }
    sites
}

/// Sets the leaf at `path` to `x`: as a JSON integer when the leaf holds an integer and
/// `x` is one (a count set to 0 or −1 is probed as a count), else as a float.
fn set_leaf(v: &mut serde_json::Value, path: &[String], x: f64) {
    let cur = leaf_mut(v, path);
    let integer_leaf = cur.as_i64().is_some() || cur.as_u64().is_some();
    *cur = if integer_leaf && (x == 0.0 || x == -1.0) {
        serde_json::Value::from(x as i64)
    } else {
        serde_json::Value::Number(serde_json::Number::from_f64(x).unwrap())
    };
}

/// The parameter probe (issue 20): every numeric parameter leaf of every op, both
/// profiles, set in turn to ±1e308, −1, 0 and 1e-300, on the op's smallest golden case.
/// Each run either passes with finite results (the registry's last guard,
/// `registry::run_checked`, refuses any other) or is refused with a parameter error that
/// names the parameter — never a result that only the last guard stopped, never a panic.
#[test]
fn parameter_probe_never_yields_non_finite_results() {
    let mut runs = 0;
    let mut refused = 0;
    let mut failures = Vec::new();
    for (op, profile, params, inputs, paths) in probe_sites() {
        for path in &paths {
            for v in [1e308, -1e308, -1.0, 0.0, 1e-300] {
                let mut p = params.clone();
                set_leaf(&mut p, path, v);
                let what = format!("{} ({profile}) {} = {v:e}", op.name(), path.join("."));
                let r = catch_unwind(AssertUnwindSafe(|| {
                    registry::run_checked_owned(op, &p, &inputs, &what)
                }));
                runs += 1;
                let leaf = path
                    .iter()
                    .rev()
                    .find(|k| k.parse::<usize>().is_err())
                    .unwrap();
                match r {
                    Err(_) => failures.push(format!("{what}: panicked")),
                    Ok(Ok(_)) => {}
                    Ok(Err(liga_ref::Error::Param { name, reason })) => {
                        refused += 1;
                        if !name.contains(leaf.as_str()) && !reason.contains(leaf.as_str()) {
                            failures.push(format!(
                                "{what}: refused without naming `{leaf}`: `{name}`: {reason}"
                            ));
                        }
                    }
                    Ok(Err(e)) => failures.push(format!("{what}: not a parameter error: {e}")),
                }
            }
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {runs} probe runs failed:\n{}",
        failures.len(),
        failures.join("\n")
    );
    assert!(runs > 1500, "only {runs} probe runs");
    assert!(refused > 0, "no probe run was refused");
    eprintln!("parameter probe: {runs} runs, {refused} refused with a parameter error");
}

/// A parameter's path as the errors name it: `decode.num_dir_bins`, `grid.shape[2]`.
fn path_display(path: &[String]) -> String {
    let mut out = String::new();
    for k in path {
        if k.parse::<usize>().is_ok() {
            out += &format!("[{k}]");
        } else {
            if !out.is_empty() {
                out.push('.');
            }
            out += k;
        }
    }
    out
}

/// Every integer parameter (a count, an index, a size) written as a float, `2.5` or
/// `0.0` (what a hand-written JSON or Python's `json.dumps(float(n))` gives), is refused
/// with an error named by that parameter's exact path, never by another field that
/// happens to hold the same value.
#[test]
fn an_integer_parameter_written_as_a_float_is_named_by_its_path() {
    let mut runs = 0;
    let mut failures = Vec::new();
    for (op, profile, params, inputs, paths) in probe_sites() {
        for path in &paths {
            let leaf = leaf_mut(&mut params.clone(), path).clone();
            if leaf.as_u64().is_none() && leaf.as_i64().is_none() {
                continue;
            }
            let want = path_display(path);
            for x in [2.5, 0.0] {
                let mut p = params.clone();
                *leaf_mut(&mut p, path) =
                    serde_json::Value::Number(serde_json::Number::from_f64(x).unwrap());
                runs += 1;
                let what = format!("{} ({profile}) {want} = {x:?}", op.name());
                match registry::run_checked_owned(op, &p, &inputs, &what) {
                    Err(liga_ref::Error::Param { name, .. }) if name == want => {}
                    Err(e) => failures.push(format!("{what}: {e}")),
                    Ok(_) => failures.push(format!("{what}: accepted")),
                }
            }
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {runs}:\n{}",
        failures.len(),
        failures.join("\n")
    );
    assert!(runs > 100, "only {runs} runs");
}

/// A rank-0 tensor given as a one-element vector (what NumPy's `ascontiguousarray`
/// makes of a scalar) is read as the scalar, by every op that reads its inputs through
/// its table (`registry::Inputs`): the results are bit for bit those of the rank-0
/// input. A two-element vector stays an error.
#[test]
fn a_scalar_may_be_given_as_a_one_element_vector() {
    let mut checked = 0;
    for op in registry::all() {
        let (params, inputs) = small_inputs_for(op, Profile::Upstream);
        let Ok(expected) = op.run(&params, &inputs, "scalar") else {
            panic!("{}: the small inputs fail", op.name());
        };
        for (name, t) in &inputs {
            if t.ndim() != 0 || matches!(op.name(), "imitation" | "imitation-adapter") {
                continue;
            }
            let mut m = inputs.clone();
            m.insert(
                name.clone(),
                t.clone().into_shape_clone(IxDyn(&[1])).unwrap(),
            );
            let got = op
                .run(&params, &m, "scalar as (1,)")
                .unwrap_or_else(|e| panic!("{}: {name} as shape (1,): {e}", op.name()));
            assert_eq!(got, expected, "{}: {name} as shape (1,)", op.name());
            let mut m = inputs.clone();
            m.insert(name.clone(), ArrayD::from_elem(IxDyn(&[2]), t[[]]));
            let e = op
                .run(&params, &m, "scalar as (2,)")
                .unwrap_err()
                .to_string();
            assert!(
                e.contains(name.as_str()) && e.contains("scalar"),
                "{}: {e}",
                op.name()
            );
            checked += 1;
        }
    }
    assert!(checked >= 10, "only {checked} scalars checked");
}
