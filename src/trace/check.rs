//! `liga-ref trace check`: every node of the step in pipeline order, run on the trace's
//! own inputs to that node, every recorded output and gradient judged as `liga-ref
//! compare` judges it (`spec/trace.md`, "`liga-ref trace check`"); `--chain` adds the
//! distance of each recorded tensor from the oracle's chained value.

use std::collections::{BTreeMap, BTreeSet};
use std::time::Instant;

use ndarray::{ArrayD, ArrayViewD, IxDyn};
use serde_json::{json, Value};

use crate::registry::Role;
use crate::tensor::{TensorMap, TensorViews};
use crate::trace::format::{member, Trace};
use crate::trace::graph::{Graph, Node, Source, Transform};
use crate::verify::{
    analyse_errors_f32, analyse_errors_f64, compare_tensor, compare_tensor_f32, error_ratio,
    render_error_analysis, ErrorAnalysis, Precision, TensorComparison,
};
use crate::{Error, Result};

/// Options of `trace check`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct CheckOptions {
    /// How recorded tensors are judged.
    pub precision: Precision,
    /// Also chain the oracle through the graph and report the drift.
    pub chain: bool,
}

/// A node's verdict.
#[derive(Clone, Debug, PartialEq)]
pub enum Status {
    /// Every judged tensor within its allowance.
    Pass,
    /// Some judged tensor out of its allowance (or misshapen).
    Fail,
    /// Not checked: these inputs (or cotangents, for recorded gradients) are missing.
    Missing(Vec<String>),
    /// Not checked: no output or gradient of the node is recorded.
    NothingRecorded,
    /// Not checked: the op refused its inputs or parameters (the message says which).
    BadInput(String),
}

impl Status {
    /// The word in the table.
    pub fn label(&self) -> String {
        match self {
            Status::Pass => "pass".into(),
            Status::Fail => "FAIL".into(),
            Status::Missing(m) => format!("not checked (missing: {})", m.join(", ")),
            Status::NothingRecorded => "not checked (nothing recorded)".into(),
            Status::BadInput(why) => format!("bad input: {why}"),
        }
    }

    /// A one-word key for JSON.
    pub fn key(&self) -> &'static str {
        match self {
            Status::Pass => "pass",
            Status::Fail => "fail",
            Status::Missing(_) => "missing",
            Status::NothingRecorded => "nothing_recorded",
            Status::BadInput(_) => "bad_input",
        }
    }
}

/// How far a recorded tensor is from the oracle's chained value.
#[derive(Clone, Debug, PartialEq)]
pub struct Drift {
    /// Largest `|recorded − chained|`.
    pub max_abs: f64,
    /// Largest `|recorded − chained| / allowed`, the allowance of the chained inputs.
    pub worst_ratio: f64,
    /// Elements beyond the allowance.
    pub out_of_allowance: usize,
}

/// The judgement of one recorded tensor of a node.
#[derive(Clone, Debug, PartialEq)]
pub struct TensorVerdict {
    /// The op's tensor name.
    pub name: String,
    /// Its role (output, gradient, output (on request)).
    pub role: Role,
    /// The comparison, as `compare` makes it.
    pub comparison: TensorComparison,
    /// Elements exempt (float32-unstable).
    pub exempt: usize,
    /// `|err| / allowed` at the worst element (0 for a perfect match).
    pub worst_ratio: f64,
    /// Where the errors sit, for a failing tensor.
    pub analysis: Option<ErrorAnalysis>,
    /// For the report: `|err| / allowed` reduced by max onto the last two axes (rows,
    /// columns, values row-major), for a failing tensor of rank >= 2.
    pub heat: Option<(usize, usize, Vec<f64>)>,
    /// With `--chain`: the distance from the chained value.
    pub drift: Option<Drift>,
}

/// One row of the report.
#[derive(Clone, Debug, PartialEq)]
pub struct NodeVerdict {
    /// The node name.
    pub node: String,
    /// Its op.
    pub op: String,
    /// The verdict.
    pub status: Status,
    /// Every judged tensor.
    pub tensors: Vec<TensorVerdict>,
    /// Remarks: cotangents missing (forward only), recorded tensors not judged, edge
    /// mismatches.
    pub notes: Vec<String>,
    /// Seconds spent in the op (forward, backward, float32 model).
    pub run_seconds: f64,
    /// With `--chain`: why the node could not be chained, if it could not.
    pub chain_note: Option<String>,
}

impl NodeVerdict {
    /// The worst tensor verdict, if any tensor was judged.
    pub fn worst(&self) -> Option<&TensorVerdict> {
        self.tensors
            .iter()
            .fold(None, |best: Option<&TensorVerdict>, t| match best {
                Some(b) if b.worst_ratio >= t.worst_ratio => Some(b),
                _ => Some(t),
            })
    }
}

/// The whole report.
#[derive(Clone, Debug, PartialEq)]
pub struct TraceReport {
    /// The trace file.
    pub source: String,
    /// The header's profile and step.
    pub profile: String,
    /// `train` or `inference`.
    pub step: String,
    /// The implementation named in the header.
    pub implementation: Option<String>,
    /// `f64` or `f32`.
    pub precision: Precision,
    /// Whether the chain ran.
    pub chain: bool,
    /// One row per node, pipeline order.
    pub nodes: Vec<NodeVerdict>,
}

impl TraceReport {
    /// The first failing node in pipeline order.
    pub fn first_divergent(&self) -> Option<&NodeVerdict> {
        self.nodes.iter().find(|n| n.status == Status::Fail)
    }

    /// Counts: (pass, fail, not checked, bad input).
    pub fn counts(&self) -> (usize, usize, usize, usize) {
        let mut c = (0, 0, 0, 0);
        for n in &self.nodes {
            match n.status {
                Status::Pass => c.0 += 1,
                Status::Fail => c.1 += 1,
                Status::Missing(_) | Status::NothingRecorded => c.2 += 1,
                Status::BadInput(_) => c.3 += 1,
            }
        }
        c
    }
}

/// Where a resolved input's value lives.
enum Origin {
    /// A tensor of the store (trace or chain), reshaped to `shape` if given.
    Stored(String, Option<Vec<usize>>),
    /// Built here (zeros, derived loss gradients, the seed 1).
    Owned(ArrayD<f64>),
}

/// A node's inputs, resolved.
struct Plan {
    inputs: Vec<(&'static str, Origin)>,
    missing: Vec<String>,
    missing_cotangents: Vec<String>,
    notes: Vec<String>,
}

/// The `total-loss` gradients with `d_L = 1` under the trace's `total-loss` parameters:
/// the loss-gradient sources when the trace records neither the node's cotangent nor the
/// gradient (the total loss is linear in its terms, so the values do not matter).
fn derived_loss_gradients(graph: &Graph, params: &Value) -> Result<TensorMap> {
    let node = graph
        .node("total-loss")
        .ok_or_else(|| Error::param("trace", "the graph has no total-loss node"))?;
    let mut inputs = TensorMap::new();
    for i in &node.inputs {
        let v = if i.tensor == "d_L" { 1.0 } else { 0.0 };
        inputs.insert(i.tensor.to_string(), ArrayD::from_elem(IxDyn(&[]), v));
    }
    node.op.run(params, &inputs, "derived loss gradients")
}

/// The shape after an edge's transform, or an error naming what does not fit.
fn transformed_shape(
    transform: Transform,
    shape: &[usize],
    columns: Option<usize>,
) -> std::result::Result<Option<Vec<usize>>, String> {
    match transform {
        Transform::None => Ok(None),
        Transform::FlattenRows7 => {
            let n: usize = shape.iter().product();
            if shape.last() != Some(&7) {
                return Err(format!("shape {shape:?} does not end in 7"));
            }
            Ok(Some(vec![n / 7, 7]))
        }
        Transform::SplitChannels { by_columns_of } => {
            let c = columns.ok_or_else(|| format!("needs `{by_columns_of}` to split channels"))?;
            if shape.len() != 4 || c == 0 || shape[1] % c != 0 {
                return Err(format!(
                    "shape {shape:?} cannot be split into (N, {c}, H', Y, X)"
                ));
            }
            Ok(Some(vec![shape[0], c, shape[1] / c, shape[2], shape[3]]))
        }
    }
}

/// Resolves a node's inputs (`spec/trace.md`, "Resolution rule"). `own` says whether the
/// node's own members are consulted first (the check) or not (the chain); `lookup` finds
/// an edge's source; `external` finds a cut, data or state tensor.
fn plan_node(
    node: &Node,
    own: &dyn Fn(&str) -> Option<Vec<usize>>,
    lookup: &dyn Fn(&str) -> Option<Vec<usize>>,
    loss_gradient: &mut dyn FnMut(&str) -> std::result::Result<ArrayD<f64>, String>,
    use_own: bool,
) -> Plan {
    let mut plan = Plan {
        inputs: Vec::new(),
        missing: Vec::new(),
        missing_cotangents: Vec::new(),
        notes: Vec::new(),
    };
    let mut shapes: BTreeMap<&str, Vec<usize>> = BTreeMap::new();
    // Two passes: sources that need another input's shape (zero like, split by columns)
    // come after the others.
    let needs_other = |s: &Source| {
        matches!(
            s,
            Source::ZeroLike(_)
                | Source::Edge {
                    transform: Transform::SplitChannels { .. },
                    ..
                }
        )
    };
    let order: Vec<_> = node
        .inputs
        .iter()
        .filter(|i| !needs_other(&i.source))
        .chain(node.inputs.iter().filter(|i| needs_other(&i.source)))
        .collect();
    for i in order {
        let is_cot = node.role_of(i.tensor) == Some(Role::Cotangent);
        let own_member = member(node.name, i.tensor);
        let mut origin: Option<Origin> = None;
        if use_own || i.source.is_external() {
            if let Some(shape) = own(&own_member) {
                shapes.insert(i.tensor, shape);
                origin = Some(Origin::Stored(own_member.clone(), None));
            }
        }
        if origin.is_none() {
            match i.source {
                Source::Cut(_) | Source::Data(_) | Source::State(_) => {}
                Source::Edge {
                    node: src,
                    tensor,
                    transform,
                } => {
                    let m = member(src, tensor);
                    if let Some(shape) = lookup(&m) {
                        let columns = match transform {
                            Transform::SplitChannels { by_columns_of } => {
                                shapes.get(by_columns_of).and_then(|s| s.get(1).copied())
                            }
                            _ => None,
                        };
                        match transformed_shape(transform, &shape, columns) {
                            Ok(new) => {
                                shapes.insert(i.tensor, new.clone().unwrap_or(shape));
                                origin = Some(Origin::Stored(m, new));
                            }
                            Err(why) => {
                                plan.notes.push(format!("`{}` from `{m}`: {why}", i.tensor))
                            }
                        }
                    }
                }
                Source::LossGradient(term) => match loss_gradient(term) {
                    Ok(v) => {
                        shapes.insert(i.tensor, v.shape().to_vec());
                        origin = Some(Origin::Owned(v));
                    }
                    Err(why) => plan.notes.push(format!("`{}`: {why}", i.tensor)),
                },
                Source::ZeroLike(like) => {
                    if let Some(shape) = shapes.get(like).cloned() {
                        origin = Some(Origin::Owned(ArrayD::zeros(IxDyn(&shape))));
                        shapes.insert(i.tensor, shape);
                    }
                }
                Source::One => {
                    shapes.insert(i.tensor, vec![]);
                    origin = Some(Origin::Owned(ArrayD::from_elem(IxDyn(&[]), 1.0)));
                }
            }
        }
        match origin {
            Some(o) => plan.inputs.push((i.tensor, o)),
            None if is_cot => plan.missing_cotangents.push(i.tensor.to_string()),
            None => plan.missing.push(i.tensor.to_string()),
        }
    }
    // Inputs back in the op's order (the order of the node's list).
    plan.inputs
        .sort_by_key(|(t, _)| node.inputs.iter().position(|i| i.tensor == *t));
    plan.missing
        .sort_by_key(|t| node.inputs.iter().position(|i| i.tensor == t.as_str()));
    plan.missing_cotangents
        .sort_by_key(|t| node.inputs.iter().position(|i| i.tensor == t.as_str()));
    plan
}

/// The views of a plan's inputs; cotangents are dropped unless all resolved.
fn views_of_plan<'a>(node: &Node, plan: &'a Plan, store: &'a TensorMap) -> Result<TensorViews<'a>> {
    let with_cotangents = plan.missing_cotangents.is_empty();
    let mut views = TensorViews::new();
    for (tensor, origin) in &plan.inputs {
        if !with_cotangents && node.role_of(tensor) == Some(Role::Cotangent) {
            continue;
        }
        let v: ArrayViewD<'a, f64> = match origin {
            Origin::Stored(m, None) => store
                .get(m)
                .ok_or_else(|| Error::param(m.clone(), "vanished from the store"))?
                .view(),
            Origin::Stored(m, Some(shape)) => store
                .get(m)
                .ok_or_else(|| Error::param(m.clone(), "vanished from the store"))?
                .view()
                .into_shape_with_order(IxDyn(shape))
                .map_err(|e| Error::param(m.clone(), e.to_string()))?,
            Origin::Owned(a) => a.view(),
        };
        views.insert(tensor.to_string(), v);
    }
    Ok(views)
}

/// The first non-finite element of any input, as a message.
fn non_finite_input(node: &Node, views: &TensorViews, plan: &Plan) -> Option<String> {
    for (name, v) in views {
        if let Some(flat) = v.iter().position(|x| !x.is_finite()) {
            let index = crate::gradcheck::unravel(flat, v.shape());
            let from = plan
                .inputs
                .iter()
                .find(|(t, _)| t == name)
                .map(|(_, o)| match o {
                    Origin::Stored(m, _) => format!(" (member `{m}`)"),
                    Origin::Owned(_) => String::new(),
                })
                .unwrap_or_default();
            return Some(format!(
                "input `{name}`{from} of `{}` has a non-finite value {} at {index:?}",
                node.name,
                v[IxDyn(&index)]
            ));
        }
    }
    None
}

/// Reduces `ratio` over every axis but the last two, by max.
fn heat_of(shape: &[usize], ratios: &[f64]) -> Option<(usize, usize, Vec<f64>)> {
    if shape.len() < 2 {
        return None;
    }
    let rows = shape[shape.len() - 2];
    let cols = shape[shape.len() - 1];
    let mut heat = vec![0.0f64; rows * cols];
    let plane = rows * cols;
    if plane == 0 {
        return None;
    }
    for (flat, &r) in ratios.iter().enumerate() {
        let k = flat % plane;
        if r > heat[k] {
            heat[k] = r;
        }
    }
    Some((rows, cols, heat))
}

/// Judges the recorded results of `node` against the oracle's `results`.
fn judge(
    node: &Node,
    results: &TensorMap,
    recorded: &[(&str, Role, &ArrayD<f64>)],
    f32: Option<&crate::float32::F32Judgement>,
    notes: &mut Vec<String>,
) -> Vec<TensorVerdict> {
    let (out_tol, grad_tol) = node.op.default_tolerance();
    let mut verdicts = Vec::new();
    for &(name, role, got) in recorded {
        let Some(expected) = results.get(name) else {
            notes.push(format!(
                "recorded `{name}` is not a result of `{}` for these inputs: not judged",
                node.op.name()
            ));
            continue;
        };
        let tol = if role == Role::Gradient {
            grad_tol
        } else {
            out_tol
        };
        let (comparison, exempt, rule): (
            TensorComparison,
            usize,
            Box<dyn Fn(usize, f64) -> (f64, bool)>,
        ) = match f32 {
            None => (
                compare_tensor(name, expected, got, tol),
                0,
                Box::new(move |_, e| (tol.allowed(e), false)),
            ),
            Some(j) => match j.tensors.get(name) {
                None => (
                    TensorComparison::problem(name, "no float32 allowance in the model".into()),
                    0,
                    Box::new(|_, _| (0.0, false)),
                ),
                Some(t) => {
                    let (c, ex) = compare_tensor_f32(name, expected, got, &t.allowed, &t.unstable);
                    let allowed = match &t.allowed {
                        crate::float32::Allowance::PerElement(a) => {
                            crate::float32::Allowance::PerElement(
                                a.as_standard_layout().into_owned(),
                            )
                        }
                        other => other.clone(),
                    };
                    let unstable = t.unstable.clone();
                    (
                        c,
                        ex,
                        Box::new(move |flat, _| (allowed.at(flat), unstable.contains(&flat))),
                    )
                }
            },
        };
        let worst_ratio = match (&comparison.problem, &comparison.worst) {
            (Some(_), _) => f64::INFINITY,
            (None, Some(w)) => error_ratio(w.expected, w.got, w.allowed),
            (None, None) => 0.0,
        };
        let (analysis, heat) = if !comparison.passed && comparison.problem.is_none() {
            let analysis = match f32.and_then(|j| j.tensors.get(name)) {
                Some(t) => analyse_errors_f32(expected, got, &t.allowed, &t.unstable),
                None => analyse_errors_f64(expected, got, tol),
            };
            let ratios: Vec<f64> = expected
                .iter()
                .zip(got.iter())
                .enumerate()
                .map(|(flat, (&e, &g))| {
                    let (a, ex) = rule(flat, e);
                    if ex {
                        0.0
                    } else {
                        error_ratio(e, g, a)
                    }
                })
                .collect();
            (analysis, heat_of(expected.shape(), &ratios))
        } else {
            (None, None)
        };
        verdicts.push(TensorVerdict {
            name: name.to_string(),
            role,
            comparison,
            exempt,
            worst_ratio,
            analysis,
            heat,
            drift: None,
        });
    }
    verdicts
}

/// What one node's run gave.
struct NodeRun {
    status: Status,
    tensors: Vec<TensorVerdict>,
    notes: Vec<String>,
    run_seconds: f64,
    /// The oracle's results and the resolved inputs (for the chain), when it ran.
    results: Option<TensorMap>,
}

/// Runs `node` on the resolved inputs and judges `recorded`.
fn run_node(
    node: &Node,
    params: &Value,
    plan: &Plan,
    store: &TensorMap,
    recorded: &[(&str, Role, &ArrayD<f64>)],
    precision: Precision,
    keep_inputs: bool,
) -> NodeRun {
    let mut notes = plan.notes.clone();
    let fail = |status: Status, notes: Vec<String>| NodeRun {
        status,
        tensors: Vec::new(),
        notes,
        run_seconds: 0.0,
        results: None,
    };
    if !plan.missing.is_empty() {
        return fail(Status::Missing(plan.missing.clone()), notes);
    }
    let forward_only = !plan.missing_cotangents.is_empty();
    // The recorded results that can be judged.
    let judged: Vec<(&str, Role, &ArrayD<f64>)> = recorded
        .iter()
        .copied()
        .filter(|(_, role, _)| !(forward_only && *role == Role::Gradient))
        .collect();
    if forward_only && recorded.iter().any(|(_, r, _)| *r == Role::Gradient) {
        notes.push(format!(
            "cotangents missing ({}): gradients not judged, forward only",
            plan.missing_cotangents.join(", ")
        ));
    }
    if judged.is_empty() && !keep_inputs {
        return fail(
            if recorded.is_empty() {
                Status::NothingRecorded
            } else {
                Status::Missing(plan.missing_cotangents.clone())
            },
            notes,
        );
    }
    let views = match views_of_plan(node, plan, store) {
        Ok(v) => v,
        Err(e) => return fail(Status::BadInput(e.to_string()), notes),
    };
    if let Some(why) = non_finite_input(node, &views, plan) {
        return fail(Status::BadInput(why), notes);
    }
    let intermediates = judged
        .iter()
        .any(|(_, role, _)| *role == Role::Intermediate);
    let source = format!("trace node `{}`", node.name);
    let start = Instant::now();
    let results = match node
        .op
        .run_views_selected(params, &views, &source, intermediates)
    {
        Ok(r) => r,
        Err(e) => {
            let e =
                crate::registry::name_parameters_source(e, &format!("params of `{}`", node.name));
            return fail(Status::BadInput(e.to_string()), notes);
        }
    };
    let f32 = if precision == Precision::F32 && !judged.is_empty() {
        let owned: TensorMap = views
            .iter()
            .map(|(k, v)| (k.clone(), v.to_owned()))
            .collect();
        match node.op.f32_model(params, &owned, &results) {
            Ok(Some(j)) => Some(j),
            Ok(None) => {
                return fail(
                    Status::BadInput(crate::float32::no_model_message(node.op.id())),
                    notes,
                )
            }
            Err(e) => return fail(Status::BadInput(format!("float32 model: {e}")), notes),
        }
    } else {
        None
    };
    let run_seconds = start.elapsed().as_secs_f64();
    let tensors = judge(node, &results, &judged, f32.as_ref(), &mut notes);
    let status = if tensors.is_empty() {
        if recorded.is_empty() {
            Status::NothingRecorded
        } else {
            Status::Missing(plan.missing_cotangents.clone())
        }
    } else if tensors.iter().all(|t| t.comparison.passed) {
        Status::Pass
    } else {
        Status::Fail
    };
    let mut results = results;
    if keep_inputs {
        for (k, v) in views {
            results.insert(format!("input:{k}"), v.to_owned());
        }
    }
    NodeRun {
        status,
        tensors,
        notes,
        run_seconds,
        results: Some(results),
    }
}

/// The recorded results (outputs, gradients, intermediates) of a node in the trace.
fn recorded_results<'a>(
    node: &Node,
    trace: &'a Trace,
) -> Vec<(&'static str, Role, &'a ArrayD<f64>)> {
    node.op
        .tensors()
        .iter()
        .filter(|d| d.role.is_result())
        .filter_map(|d| trace.get(node.name, d.name).map(|a| (d.name, d.role, a)))
        .collect()
}

/// Notes for inputs recorded at the node and at their edge's source that differ.
fn edge_mismatches(node: &Node, trace: &Trace) -> Vec<String> {
    let mut notes = Vec::new();
    for i in &node.inputs {
        let Source::Edge {
            node: src,
            tensor,
            transform,
        } = i.source
        else {
            continue;
        };
        let (Some(own), Some(from)) = (trace.get(node.name, i.tensor), trace.get(src, tensor))
        else {
            continue;
        };
        let same_len = own.len() == from.len();
        let ok_shape = match transform {
            Transform::None => own.shape() == from.shape(),
            _ => same_len,
        };
        if !ok_shape {
            notes.push(format!(
                "edge mismatch: `{}/{}` has shape {:?}, its source `{src}/{tensor}` {:?}",
                node.name,
                i.tensor,
                own.shape(),
                from.shape()
            ));
            continue;
        }
        let mut max = 0.0f64;
        let mut differ = 0usize;
        for (a, b) in own.iter().zip(from.iter()) {
            if a.to_bits() != b.to_bits() && !(a.is_nan() && b.is_nan()) {
                differ += 1;
                let d = (a - b).abs();
                if d.is_nan() || d > max {
                    max = if d.is_nan() { f64::INFINITY } else { d };
                }
            }
        }
        if differ > 0 {
            notes.push(format!(
                "edge mismatch: `{}/{}` differs from its source `{src}/{tensor}` in {differ} element(s), max |diff| {max:e} (the node's own member is used)",
                node.name, i.tensor
            ));
        }
    }
    notes
}

/// Members that some edge reads (the chain keeps only these).
fn edge_sources(graph: &Graph) -> BTreeSet<String> {
    graph
        .nodes
        .iter()
        .flat_map(|n| n.inputs.iter())
        .filter_map(|i| match i.source {
            Source::Edge { node, tensor, .. } => Some(member(node, tensor)),
            _ => None,
        })
        .collect()
}

/// The node's own members (its inputs, cotangents and results).
fn own_members(node: &Node) -> Vec<String> {
    node.op
        .tensors()
        .iter()
        .map(|d| member(node.name, d.name))
        .collect()
}

/// The members the check of `node` reads: its own, its edges' sources, and the loss
/// gradients recorded at `total-loss`.
fn touched_members(node: &Node) -> Vec<String> {
    let mut out = own_members(node);
    for i in &node.inputs {
        match i.source {
            Source::Edge {
                node: src, tensor, ..
            } => out.push(member(src, tensor)),
            Source::LossGradient(term) => out.push(member("total-loss", &format!("d_{term}"))),
            _ => {}
        }
    }
    out
}

/// The check's plan for `node` from the trace's members (read by now): its own members
/// first, then its edges' sources, the recorded or derived loss gradients, and zeros.
/// `derived` caches the derived loss gradients across nodes.
fn plan_in_trace(
    trace: &Trace,
    node: &Node,
    total_params: &Value,
    derived: &mut Option<std::result::Result<TensorMap, String>>,
) -> Plan {
    let own = |m: &str| trace.shape_of(m).map(<[usize]>::to_vec);
    let mut loss_gradient = |term: &str| -> std::result::Result<ArrayD<f64>, String> {
        if let Some(a) = trace.get("total-loss", &format!("d_{term}")) {
            return Ok(a.clone());
        }
        let d = derived.get_or_insert_with(|| {
            derived_loss_gradients(&trace.graph, total_params).map_err(|e| e.to_string())
        });
        match d {
            Ok(map) => map
                .get(&format!("d_{term}"))
                .cloned()
                .ok_or_else(|| format!("total-loss gives no d_{term}")),
            Err(e) => Err(format!("cannot derive d_{term}: {e}")),
        }
    };
    plan_node(node, &own, &own, &mut loss_gradient, true)
}

/// One node of a trace as `liga-ref run` and `liga-ref compare` take it
/// ([`extract_node`]).
#[derive(Clone, Debug)]
pub struct ExtractedNode {
    /// The node's name in the graph.
    pub node: String,
    /// Its op (`liga-ref list`).
    pub op: &'static str,
    /// Its parameters (the trace header's, else the graph's defaults).
    pub params: Value,
    /// The inputs `trace check` feeds the op, named as the op names them.
    pub inputs: TensorMap,
    /// The node's recorded results (outputs, gradients, intermediates).
    pub recorded: TensorMap,
    /// Inputs the trace cannot supply: the node cannot run.
    pub missing: Vec<String>,
    /// Cotangents the trace cannot supply: the node runs forward only.
    pub missing_cotangents: Vec<String>,
}

/// The node `name` of a trace, resolved as `trace check` resolves it, so that
/// `liga-ref compare <op> --inputs … --params … --candidate …` on the result judges
/// the node exactly as the check does (`liga-ref trace extract`).
pub fn extract_node(trace: &mut Trace, name: &str) -> Result<ExtractedNode> {
    let node = trace.graph.node(name).cloned().ok_or_else(|| {
        Error::param(
            "--node",
            format!(
                "`{name}` is not a node of this trace's graph; nodes: {}",
                trace
                    .graph
                    .nodes
                    .iter()
                    .map(|n| n.name)
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        )
    })?;
    let names = touched_members(&node);
    trace.load(names.iter().map(String::as_str))?;
    let total_params = trace.params_of("total-loss").unwrap_or(Value::Null);
    let plan = plan_in_trace(trace, &node, &total_params, &mut None);
    let inputs: TensorMap = views_of_plan(&node, &plan, &trace.tensors)?
        .into_iter()
        .map(|(k, v)| (k, v.to_owned()))
        .collect();
    let recorded: TensorMap = recorded_results(&node, trace)
        .into_iter()
        .map(|(k, _, v)| (k.to_string(), v.clone()))
        .collect();
    let extracted = ExtractedNode {
        node: node.name.to_string(),
        op: node.op.name(),
        params: trace
            .params_of(node.name)
            .ok_or_else(|| Error::param(node.name, "no parameters"))?,
        inputs,
        recorded,
        missing: plan.missing.clone(),
        missing_cotangents: plan.missing_cotangents.clone(),
    };
    trace.release(|_| false);
    Ok(extracted)
}

/// Checks a trace (see the module doc). A trace opened with
/// [`open_trace`](crate::trace::format::open_trace) is read node by node: before each node
/// the members it reads, after it those no later node reads are freed, so memory holds
/// about one node's tensors, not the whole file.
pub fn check_trace(trace: &mut Trace, source: &str, options: CheckOptions) -> Result<TraceReport> {
    let graph = trace.graph.clone();
    let touched: Vec<Vec<String>> = graph.nodes.iter().map(touched_members).collect();
    let mut last_use: BTreeMap<String, usize> = BTreeMap::new();
    for (k, names) in touched.iter().enumerate() {
        for name in names {
            last_use.insert(name.clone(), k);
        }
    }
    let total_params = trace.params_of("total-loss").unwrap_or(Value::Null);
    let mut derived: Option<std::result::Result<TensorMap, String>> = None;
    let mut nodes = Vec::new();
    for (k, node) in graph.nodes.iter().enumerate() {
        trace.load(touched[k].iter().map(String::as_str))?;
        let trace_now: &Trace = trace;
        let params = trace_now
            .params_of(node.name)
            .ok_or_else(|| Error::param(node.name, "no parameters"))?;
        let plan = plan_in_trace(trace_now, node, &total_params, &mut derived);
        let recorded = recorded_results(node, trace_now);
        let run = run_node(
            node,
            &params,
            &plan,
            &trace_now.tensors,
            &recorded,
            options.precision,
            false,
        );
        let mut notes = run.notes;
        notes.extend(edge_mismatches(node, trace_now));
        nodes.push(NodeVerdict {
            node: node.name.to_string(),
            op: node.op.name().to_string(),
            status: run.status,
            tensors: run.tensors,
            notes,
            run_seconds: run.run_seconds,
            chain_note: None,
        });
        trace.release(|m| last_use.get(m).is_some_and(|&last| last > k));
    }
    if options.chain {
        chain(trace, options.precision, &mut nodes)?;
    }
    Ok(TraceReport {
        source: source.to_string(),
        profile: trace.header.profile.to_string(),
        step: trace.header.step.name().to_string(),
        implementation: trace.header.implementation.clone(),
        precision: options.precision,
        chain: options.chain,
        nodes,
    })
}

/// `--chain`: runs the oracle forward (and backward) through the graph from the trace's
/// cut, data and state tensors, each edge fed by the oracle's chained value, and records
/// in each recorded tensor's verdict its distance from the chained value.
fn chain(trace: &mut Trace, precision: Precision, nodes: &mut [NodeVerdict]) -> Result<()> {
    let graph = trace.graph.clone();
    let keep = edge_sources(&graph);
    // The store the chain reads: the trace's external tensors under their members, and
    // the chained values of edge sources.
    let mut store: TensorMap = TensorMap::new();
    let total_params = trace.params_of("total-loss").unwrap_or(Value::Null);
    let derived = derived_loss_gradients(&graph, &total_params).map_err(|e| e.to_string());
    // Two sweeps, as in `trace generate`: the forward in pipeline order, then every node
    // again in reverse order with the cotangents its later nodes' gradients give.
    for backward in [false, true] {
        let order: Vec<usize> = if backward {
            (0..graph.nodes.len()).rev().collect()
        } else {
            (0..graph.nodes.len()).collect()
        };
        for k in order {
            let node = &graph.nodes[k];
            // The chain reads only the node's own members (external inputs, results).
            trace.load(own_members(node).iter().map(String::as_str))?;
            let params = trace.params_of(node.name).unwrap_or(Value::Null);
            for i in &node.inputs {
                if i.source.is_external() {
                    if let Some(a) = trace.get(node.name, i.tensor) {
                        store.insert(member(node.name, i.tensor), a.clone());
                    }
                }
            }
            let plan = {
                let own = |m: &str| store.get(m).map(|a| a.shape().to_vec());
                let mut loss_gradient = |term: &str| -> std::result::Result<ArrayD<f64>, String> {
                    match &derived {
                        Ok(map) => map
                            .get(&format!("d_{term}"))
                            .cloned()
                            .ok_or_else(|| format!("total-loss gives no d_{term}")),
                        Err(e) => Err(e.clone()),
                    }
                };
                plan_node(node, &own, &own, &mut loss_gradient, false)
            };
            let recorded = recorded_results(node, trace);
            let run = run_node(node, &params, &plan, &store, &recorded, precision, true);
            trace.release(|_| false);
            if !backward {
                if let Some(results) = run.results {
                    for (name, value) in results {
                        let key = match name.strip_prefix("input:") {
                            Some(input) => member(node.name, input),
                            None => member(node.name, &name),
                        };
                        if keep.contains(&key) {
                            store.insert(key, value);
                        }
                    }
                }
                continue;
            }
            let verdict = &mut nodes[k];
            match run.results {
                None => {
                    verdict.chain_note = Some(match &run.status {
                        Status::Missing(m) => format!("not chained (missing: {})", m.join(", ")),
                        other => format!("not chained ({})", other.label()),
                    });
                }
                Some(results) => {
                    for t in &run.tensors {
                        if let Some(v) = verdict.tensors.iter_mut().find(|v| v.name == t.name) {
                            v.drift = Some(Drift {
                                max_abs: t.comparison.max_abs,
                                worst_ratio: t.worst_ratio,
                                out_of_allowance: t
                                    .analysis
                                    .as_ref()
                                    .map_or(0, |a| a.out_of_allowance),
                            });
                        }
                    }
                    if !plan.missing_cotangents.is_empty() {
                        verdict.chain_note = Some(format!(
                            "chained forward only (missing: {})",
                            plan.missing_cotangents.join(", ")
                        ));
                    }
                    for (name, value) in results {
                        let key = match name.strip_prefix("input:") {
                            Some(input) => member(node.name, input),
                            None => member(node.name, &name),
                        };
                        if keep.contains(&key) {
                            store.insert(key, value);
                        }
                    }
                }
            }
        }
    }
    Ok(())
}

fn fmt_ratio(r: f64) -> String {
    if r.is_infinite() {
        "inf".into()
    } else {
        format!("{r:.3e}")
    }
}

/// The text `trace check` prints.
pub fn render_text(report: &TraceReport) -> String {
    use std::fmt::Write as _;
    let mut out = String::new();
    let precision = match report.precision {
        Precision::F64 => "f64",
        Precision::F32 => "f32",
    };
    let _ = writeln!(
        out,
        "trace {}: {} profile, {} step, {} nodes; precision {precision}{}",
        report.source,
        report.profile,
        report.step,
        report.nodes.len(),
        report
            .implementation
            .as_deref()
            .map(|i| format!("; implementation: {i}"))
            .unwrap_or_default()
    );
    match report.first_divergent() {
        Some(n) => {
            let worst = n.worst();
            let _ = writeln!(
                out,
                "first divergent op: {} ({}){}",
                n.node,
                n.op,
                worst
                    .map(|t| format!(
                        ": `{}` {}",
                        t.name,
                        t.analysis
                            .as_ref()
                            .map(|a| format!("{} element(s) out of allowance", a.out_of_allowance))
                            .or_else(|| t.comparison.problem.clone())
                            .unwrap_or_default()
                    ))
                    .unwrap_or_default()
            );
        }
        None => {
            let _ = writeln!(out, "first divergent op: none");
        }
    }
    let _ = writeln!(
        out,
        "{:<30} {:<34} {:>12}  worst element{}",
        "node",
        "status",
        "err/allowed",
        if report.chain {
            "   (chained drift err/allowed)"
        } else {
            ""
        }
    );
    for n in &report.nodes {
        let worst = n.worst();
        let (ratio, element) = match worst {
            Some(t) => (
                fmt_ratio(t.worst_ratio),
                match (&t.comparison.problem, &t.comparison.worst) {
                    (Some(p), _) => format!("{}: {p}", t.name),
                    (None, Some(w)) => format!("{}{:?}", t.name, w.index),
                    (None, None) => format!("{} (empty)", t.name),
                },
            ),
            None => ("-".into(), "-".into()),
        };
        let drift = if report.chain {
            let worst_drift = n
                .tensors
                .iter()
                .filter_map(|t| t.drift.as_ref().map(|d| d.worst_ratio))
                .fold(None, |m: Option<f64>, r| Some(m.map_or(r, |m| m.max(r))));
            match (&n.chain_note, worst_drift) {
                (_, Some(d)) => format!("   (chain {})", fmt_ratio(d)),
                (Some(note), None) => format!("   ({note})"),
                (None, None) => String::new(),
            }
        } else {
            String::new()
        };
        let mut label = n.status.label();
        if label.len() > 34 && !matches!(n.status, Status::Pass | Status::Fail) {
            // Long statuses get their own line below the row.
            label = match n.status {
                Status::Missing(_) | Status::NothingRecorded => "not checked".into(),
                _ => "bad input".into(),
            };
        }
        let _ = writeln!(
            out,
            "{:<30} {:<34} {:>12}  {element}{drift}",
            n.node, label, ratio
        );
        if n.status.label().len() > 34 && !matches!(n.status, Status::Pass | Status::Fail) {
            let _ = writeln!(out, "    {}", n.status.label());
        }
    }
    for n in &report.nodes {
        let failing: Vec<&TensorVerdict> =
            n.tensors.iter().filter(|t| !t.comparison.passed).collect();
        if failing.is_empty() && n.notes.is_empty() {
            continue;
        }
        if !failing.is_empty() {
            let _ = writeln!(out, "FAIL {} ({}):", n.node, n.op);
        } else {
            let _ = writeln!(out, "{} ({}):", n.node, n.op);
        }
        for t in failing {
            match &t.analysis {
                Some(a) => out.push_str(&render_error_analysis(&t.name, a)),
                None => {
                    let _ = writeln!(out, "  {}", t.comparison.describe());
                }
            }
        }
        for note in &n.notes {
            let _ = writeln!(out, "  note: {note}");
        }
    }
    let exempt: usize = report
        .nodes
        .iter()
        .flat_map(|n| n.tensors.iter())
        .map(|t| t.exempt)
        .sum();
    if exempt > 0 {
        let _ = writeln!(
            out,
            "float32: {exempt} element(s) exempt as float32-unstable (not judged)"
        );
    }
    let (p, f, nc, b) = report.counts();
    let _ = writeln!(
        out,
        "nodes: {p} pass, {f} FAIL, {nc} not checked, {b} bad input"
    );
    out
}

fn finite_or_null(x: f64) -> Value {
    if x.is_finite() {
        json!(x)
    } else if x.is_nan() {
        json!("nan")
    } else if x > 0.0 {
        json!("inf")
    } else {
        json!("-inf")
    }
}

/// The report as JSON (`--json`, and the Python dict).
pub fn render_json(report: &TraceReport) -> Value {
    let nodes: Vec<Value> = report
        .nodes
        .iter()
        .map(|n| {
            let tensors: Vec<Value> = n
                .tensors
                .iter()
                .map(|t| {
                    let c = &t.comparison;
                    json!({
                        "tensor": t.name,
                        "role": t.role.label(),
                        "passed": c.passed,
                        "problem": c.problem,
                        "max_abs": finite_or_null(c.max_abs),
                        "max_rel": finite_or_null(c.max_rel),
                        "worst_ratio": finite_or_null(t.worst_ratio),
                        "worst_index": c.worst.as_ref().map(|w| w.index.clone()),
                        "exempt": t.exempt,
                        "analysis": t.analysis.as_ref().map(|a| json!({
                            "shape": a.shape,
                            "out_of_allowance": a.out_of_allowance,
                            "exempt": a.exempt,
                            "first": a.first.iter().map(|e| json!({
                                "index": e.index,
                                "expected": finite_or_null(e.expected),
                                "got": finite_or_null(e.got),
                                "allowed": finite_or_null(e.allowed),
                            })).collect::<Vec<_>>(),
                            "axis_profiles": a.axis_profiles.iter().map(|p| p.iter().map(|&r| finite_or_null(r)).collect::<Vec<_>>()).collect::<Vec<_>>(),
                        })),
                        "drift": t.drift.as_ref().map(|d| json!({
                            "max_abs": finite_or_null(d.max_abs),
                            "worst_ratio": finite_or_null(d.worst_ratio),
                            "out_of_allowance": d.out_of_allowance,
                        })),
                    })
                })
                .collect();
            let worst = n.worst();
            json!({
                "node": n.node,
                "op": n.op,
                "status": n.status.key(),
                "status_text": n.status.label(),
                "missing": match &n.status { Status::Missing(m) => m.clone(), _ => vec![] },
                "worst_ratio": worst.map(|t| finite_or_null(t.worst_ratio)),
                "worst_tensor": worst.map(|t| t.name.clone()),
                "tensors": tensors,
                "notes": n.notes,
                "chain_note": n.chain_note,
                "run_seconds": n.run_seconds,
            })
        })
        .collect();
    let (p, f, nc, b) = report.counts();
    json!({
        "format": "liga-ref-trace-report",
        "version": 1,
        "trace": report.source,
        "profile": report.profile,
        "step": report.step,
        "implementation": report.implementation,
        "precision": match report.precision { Precision::F64 => "f64", Precision::F32 => "f32" },
        "chain": report.chain,
        "first_divergent": report.first_divergent().map(|n| n.node.clone()),
        "counts": {"pass": p, "fail": f, "not_checked": nc, "bad_input": b},
        "nodes": nodes,
    })
}
