//! The op registry behind the command line and the fixture generator.
//!
//! Each op of the paper has, besides its math module (e.g. [`crate::plane_sweep`]), an
//! adapter beside it (`<module>/op.rs`, e.g. [`crate::plane_sweep::op`]) that names its
//! tensors, parses its parameters from JSON, runs forward (and backward when a cotangent
//! is given) on a [`TensorMap`], and makes example inputs; and its golden cases
//! (`<module>/cases.rs`). `liga-ref run`/`compare`/`list`/`params`/`inputs` and the case
//! generator in [`crate::cases`] all go through [`Op::run`], so the golden fixtures are
//! produced by the very code path a user runs.
//!
//! [`REGISTRY`] pairs each adapter with its case list, so that neither imports the other:
//! the cases run the adapter, and the adapter knows nothing of its cases.
//!
//! Naming rule: a cotangent for output `y` is called `d_y`; the gradient for input `x`
//! is called `d_x`. `run` returns the outputs, plus the gradients of every
//! differentiable input when every cotangent is given.

use std::cell::RefCell;

use ndarray::{ArrayView, Dimension, Ix0, IxDyn};
use serde::de::DeserializeOwned;

use crate::fixtures::FixtureFile;
use crate::float32::F32Judgement;
use crate::gradcheck::Tolerance;
use crate::profile::Profile;
use crate::tensor::{ensure_finite, TensorMap, TensorSource, TensorViews};
use crate::{
    anchors, bev, box_coder, depth_estimate, depth_loss, depth_metrics, det_loss, eval, imitation,
    iou3d, iou_loss, plane_sweep, prob_volume, target_assign, voxel_resample,
};
use crate::{head2d, training};
use crate::{Error, Result};

/// What a tensor is to an op.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Role {
    /// Always required.
    Input,
    /// An input that no gradient is returned for (e.g. calibration).
    NonDifferentiableInput,
    /// The seed gradient of an output; optional, and when given `run` also returns the
    /// gradients.
    Cotangent,
    /// Returned by `run`.
    Output,
    /// Returned by `run` when the cotangents are given.
    Gradient,
    /// An output kept for diagnosis (e.g. the depth loss's target distribution): in the
    /// fixtures like any output, but `liga-ref run` writes it only when asked for by
    /// name (`--outputs`), since at paper size it can dwarf the primary results.
    Intermediate,
}

impl Role {
    /// A word for tables.
    pub fn label(self) -> &'static str {
        match self {
            Role::Input => "input",
            Role::NonDifferentiableInput => "input (no gradient)",
            Role::Cotangent => "cotangent (optional)",
            Role::Output => "output",
            Role::Gradient => "gradient",
            Role::Intermediate => "output (on request)",
        }
    }

    /// Whether `run` returns a tensor of this role (an output, gradient or intermediate).
    pub fn is_result(self) -> bool {
        matches!(self, Role::Output | Role::Gradient | Role::Intermediate)
    }

    /// Whether `liga-ref run` writes a tensor of this role by default.
    pub fn is_primary_result(self) -> bool {
        matches!(self, Role::Output | Role::Gradient)
    }
}

/// What the elements of a tensor are. Every tensor is held as `f64`; the kind says which
/// values it takes, so that the `.npz` boundary ([`crate::npz`]) and the Python module
/// can accept integer and boolean arrays for it and hand integer results back as
/// integers (`spec/fixtures.md`, "Element kinds").
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ElementKind {
    /// Real numbers (the default).
    Real,
    /// Integer values: class ids, labels, indices, counts (exact in f64 up to 2^53).
    Integer,
    /// A 0/1 mask or flag.
    Mask,
}

impl ElementKind {
    /// A word for tables.
    pub fn label(self) -> &'static str {
        match self {
            ElementKind::Real => "real",
            ElementKind::Integer => "integer",
            ElementKind::Mask => "mask",
        }
    }

    /// Whether results of this kind are written as int64 by `liga-ref run`.
    pub fn is_integral(self) -> bool {
        matches!(self, ElementKind::Integer | ElementKind::Mask)
    }
}

/// One tensor of an op's interface.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TensorDoc {
    /// The name in `.npz` files and fixtures.
    pub name: &'static str,
    /// Its layout, e.g. `(N, C, H, W)`. It is the contract: the rank and the named axes
    /// checked across tensors are read from it ([`TensorDoc::layout_axes`]).
    pub layout: &'static str,
    /// Its role.
    pub role: Role,
    /// What its elements are (real unless the table says [`TensorDoc::integer`] or
    /// [`TensorDoc::mask`]).
    pub kind: ElementKind,
    /// One line on its meaning.
    pub meaning: &'static str,
}

/// The axes of a layout string, as [`TensorDoc::layout_axes`] reads them.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum LayoutAxes {
    /// One or more alternative axis lists (`(N, Y, X) or (N, Z, Y, X)`); an axis `...`
    /// stands for any number of trailing axes.
    Axes(Vec<Vec<&'static str>>),
    /// The layout names no axes of its own (e.g. `layout of feature`): the adapter
    /// checks it against the tensor it names.
    Free,
}

impl LayoutAxes {
    /// Whether a tensor of rank `ndim` fits one of the alternatives.
    pub fn accepts_rank(&self, ndim: usize) -> bool {
        match self {
            LayoutAxes::Free => true,
            LayoutAxes::Axes(alts) => alts.iter().any(|axes| fits_rank(axes, ndim)),
        }
    }
}

/// Whether rank `ndim` fits one axis list (a last axis `...` stands for any number).
fn fits_rank(axes: &[&str], ndim: usize) -> bool {
    match axes.last() {
        Some(&"...") => ndim + 1 >= axes.len(),
        _ => ndim == axes.len(),
    }
}

impl TensorDoc {
    /// A required input that gets a gradient.
    pub const fn input(name: &'static str, layout: &'static str, meaning: &'static str) -> Self {
        Self::new(name, layout, Role::Input, meaning)
    }
    /// A required input that gets no gradient (calibration, masks, ground truth).
    pub const fn fixed_input(
        name: &'static str,
        layout: &'static str,
        meaning: &'static str,
    ) -> Self {
        Self::new(name, layout, Role::NonDifferentiableInput, meaning)
    }
    /// The seed gradient of an output.
    pub const fn cotangent(
        name: &'static str,
        layout: &'static str,
        meaning: &'static str,
    ) -> Self {
        Self::new(name, layout, Role::Cotangent, meaning)
    }
    /// An output.
    pub const fn output(name: &'static str, layout: &'static str, meaning: &'static str) -> Self {
        Self::new(name, layout, Role::Output, meaning)
    }
    /// The gradient of an input.
    pub const fn gradient(name: &'static str, layout: &'static str, meaning: &'static str) -> Self {
        Self::new(name, layout, Role::Gradient, meaning)
    }
    /// An intermediate output: stored in fixtures, written by `run` only on request.
    pub const fn intermediate(
        name: &'static str,
        layout: &'static str,
        meaning: &'static str,
    ) -> Self {
        Self::new(name, layout, Role::Intermediate, meaning)
    }
    const fn new(
        name: &'static str,
        layout: &'static str,
        role: Role,
        meaning: &'static str,
    ) -> Self {
        TensorDoc {
            name,
            layout,
            role,
            kind: ElementKind::Real,
            meaning,
        }
    }
    /// The same tensor, integer-valued (labels, indices, counts).
    pub const fn integer(self) -> Self {
        TensorDoc {
            kind: ElementKind::Integer,
            ..self
        }
    }
    /// The same tensor, a 0/1 mask or flag.
    pub const fn mask(self) -> Self {
        TensorDoc {
            kind: ElementKind::Mask,
            ..self
        }
    }
    /// The axes of the layout, derived from the layout string: the first parenthesised
    /// list, split at commas (`(N, 2C, D, H/k, W/k)` has five axes, `()` none), with
    /// ` or ` separating alternatives; text after the list (`(A, 4) [x1, y1, x2, y2]`) is
    /// commentary. A layout that does not start with `(` is [`LayoutAxes::Free`].
    pub fn layout_axes(&self) -> LayoutAxes {
        let mut alts = Vec::new();
        for alt in self.layout.split(" or ") {
            let alt = alt.trim_start();
            let Some(rest) = alt.strip_prefix('(') else {
                return LayoutAxes::Free;
            };
            let Some(end) = rest.find(')') else {
                return LayoutAxes::Free;
            };
            let inner = rest[..end].trim();
            let axes: Vec<&'static str> = if inner.is_empty() {
                Vec::new()
            } else {
                inner.split(',').map(str::trim).collect()
            };
            alts.push(axes);
        }
        LayoutAxes::Axes(alts)
    }
}

/// Sizes for generated example inputs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ExampleSize {
    /// A few elements per axis: quick to run and read.
    Toy,
    /// The sizes the paper trains with (KITTI, 320 × 1248 input).
    Paper,
}

/// An op's descriptor: names, paper reference, spec page and module.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct OpInfo {
    /// The command-line name, kebab-case (e.g. `plane-sweep`).
    pub name: &'static str,
    /// The fixture identifier and file stem, snake_case (e.g. `plane_sweep`).
    pub id: &'static str,
    /// The paper reference (e.g. `Eq. 1`).
    pub equation: &'static str,
    /// What it computes, in a few words.
    pub title: &'static str,
    /// The spec page, relative to the repository root.
    pub spec_page: &'static str,
    /// The math module, e.g. `liga_ref::plane_sweep`.
    pub module: &'static str,
    /// The tensors it reads and writes, in the order `liga-ref list` shows them.
    pub tensors: &'static [TensorDoc],
}

/// An op of the paper, as the command line and the generator see it.
pub trait Op: Sync {
    /// What the op is and where it is defined: its names, paper reference, spec page
    /// module and tensors. The getters below read it.
    fn info(&self) -> OpInfo;
    /// The command-line name, kebab-case (e.g. `plane-sweep`).
    fn name(&self) -> &'static str {
        self.info().name
    }
    /// The fixture identifier and file stem, snake_case (e.g. `plane_sweep`).
    fn id(&self) -> &'static str {
        self.info().id
    }
    /// The paper reference (e.g. `Eq. 1`).
    fn equation(&self) -> &'static str {
        self.info().equation
    }
    /// What it computes, in a few words.
    fn title(&self) -> &'static str {
        self.info().title
    }
    /// The spec page, relative to the repository root.
    fn spec_page(&self) -> &'static str {
        self.info().spec_page
    }
    /// The math module, e.g. `liga_ref::plane_sweep`.
    fn module(&self) -> &'static str {
        self.info().module
    }
    /// The tensors it reads and writes.
    fn tensors(&self) -> &'static [TensorDoc] {
        self.info().tensors
    }
    /// Its full parameter struct for `profile`, as JSON.
    fn default_params(&self, profile: Profile) -> serde_json::Value;
    /// The default tolerance `compare` applies to outputs and to gradients, for an f64
    /// candidate.
    fn default_tolerance(&self) -> (Tolerance, Tolerance);
    /// Runs forward, and backward if the cotangents are present. `source` names where
    /// the inputs came from, for error messages.
    fn run(
        &self,
        params: &serde_json::Value,
        inputs: &TensorMap,
        source: &str,
    ) -> Result<TensorMap>;
    /// [`Op::run`] on borrowed tensors. The default copies them into a [`TensorMap`];
    /// an op whose adapter only borrows its inputs overrides it, so that the Python
    /// module hands NumPy arrays over without a copy.
    fn run_views(
        &self,
        params: &serde_json::Value,
        inputs: &TensorViews,
        source: &str,
    ) -> Result<TensorMap> {
        let owned: TensorMap = inputs
            .iter()
            .map(|(k, v)| (k.clone(), v.to_owned()))
            .collect();
        self.run(params, &owned, source)
    }
    /// [`Op::run_views`], told whether the intermediate results ([`Role::Intermediate`])
    /// are wanted: an op whose intermediates cost time or memory to build (the depth
    /// loss's `target` and `log_prob`, two tensors the size of the cost) leaves them out
    /// when `intermediates` is false. The default builds everything.
    fn run_views_selected(
        &self,
        params: &serde_json::Value,
        inputs: &TensorViews,
        source: &str,
        intermediates: bool,
    ) -> Result<TensorMap> {
        let _ = intermediates;
        self.run_views(params, inputs, source)
    }
    /// Seeded random inputs of the given size (with cotangents if asked).
    fn example_inputs(
        &self,
        params: &serde_json::Value,
        size: ExampleSize,
        seed: u64,
        with_cotangents: bool,
    ) -> Result<TensorMap>;
    /// The op's float32 error model ([`crate::float32`]): from the case's parameters,
    /// its inputs (with the cotangents, if given) and the oracle's `results` of
    /// [`Op::run`], the absolute error a float32 implementation may make in every output
    /// and gradient element, and the elements whose value float32 can flip (exempt).
    /// `Ok(None)`, the default, means the op has no model yet: `--precision f32` then
    /// fails with "op X has no float32 error model yet" instead of passing silently.
    fn f32_model(
        &self,
        params: &serde_json::Value,
        inputs: &TensorMap,
        results: &TensorMap,
    ) -> Result<Option<F32Judgement>> {
        let _ = (params, inputs, results);
        Ok(None)
    }
    /// Results in which NaN is a documented value rather than an overflow (e.g. the ATSS
    /// threshold of a ground truth with one candidate, whose unbiased std is undefined).
    /// The last guard, [`ensure_finite_results`], lets NaN (never an infinity) through in
    /// these and nowhere else. The default is none.
    fn nan_results(&self) -> &'static [&'static str] {
        &[]
    }
    /// Whether [`Op::f64_model`] is overridden (lets a caller skip copying borrowed
    /// inputs for an op without one).
    fn has_f64_model(&self) -> bool {
        false
    }
    /// The decisions a correct f64 implementation can take the other way (`f64_unstable`,
    /// `spec/fixtures.md`, "Reproducibility"): the op's float32 model run with
    /// [`crate::float32::Arithmetic::F64`] (`u = 2⁻⁵³`, inputs exact); only its unstable
    /// sets are used (exempt in f64 `verify` and `compare`, and counted). `Ok(None)`, the
    /// default: the op's decisions are exact in f64 on every input it accepts, or it has
    /// none (the spec page says which).
    fn f64_model(
        &self,
        params: &serde_json::Value,
        inputs: &TensorMap,
        results: &TensorMap,
    ) -> Result<Option<F32Judgement>> {
        let _ = (params, inputs, results);
        Ok(None)
    }
    /// How the fixture reproducibility check treats this op's cases (`spec/fixtures.md`,
    /// "Reproducibility"). The default perturbs every case; override it only to exempt
    /// cases flagged as sitting exactly at a decision, or inputs that are exact data.
    fn reproducibility(&self) -> Reproducibility {
        Reproducibility::DEFAULT
    }
}

/// The per-op hook of the fixture reproducibility check (`tests/suite/reproducibility.rs`,
/// `spec/fixtures.md`, "Reproducibility"). That check re-runs every golden case on inputs
/// perturbed by a few ulps and requires every output and gradient to stay within the
/// case's tolerance.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Reproducibility {
    /// Cases carrying any of these flags are not perturbed: they sit exactly at a decision
    /// (a tie, a threshold, a kink) that an exact implementation reproduces from the
    /// inputs but that a perturbation of the inputs moves. The op's own tests must check
    /// these cases' values independently; the flag's note must say so.
    pub exempt_flags: &'static [&'static str],
    /// Inputs that are never perturbed: exact data the op compares or indexes with (ids,
    /// labels, masks, counts) that are not already integers or short dyadic values (those
    /// are never perturbed).
    pub exact_inputs: &'static [&'static str],
}

impl Reproducibility {
    /// Every case perturbed, every input except integers and short dyadic values.
    pub const DEFAULT: Reproducibility = Reproducibility {
        exempt_flags: &[],
        exact_inputs: &[],
    };
}

/// An op and the function that builds its golden fixture file from its named cases.
pub struct Entry {
    /// The adapter.
    pub op: &'static dyn Op,
    /// Its fixture file, built by its case functions (`<module>/cases.rs`).
    pub fixture: fn() -> Result<FixtureFile>,
}

/// Every op with its case list, in paper order.
pub static REGISTRY: &[Entry] = &[
    Entry {
        op: &plane_sweep::op::PlaneSweepOp,
        fixture: plane_sweep::cases::fixture,
    },
    Entry {
        op: &prob_volume::op::ProbVolumeOp,
        fixture: prob_volume::cases::fixture,
    },
    Entry {
        op: &voxel_resample::op::VoxelResampleOp,
        fixture: voxel_resample::cases::fixture,
    },
    Entry {
        op: &bev::op::BevOp,
        fixture: bev::cases::fixture,
    },
    Entry {
        op: &imitation::op::ImitationAdapterOp,
        fixture: imitation::cases::adapter_fixture,
    },
    Entry {
        op: &imitation::op::ImitationMaskOp,
        fixture: imitation::cases::mask_fixture,
    },
    Entry {
        op: &imitation::op::ImitationLossOp,
        fixture: imitation::cases::loss_fixture,
    },
    Entry {
        op: &imitation::op::ImitationScaleUpdateOp,
        fixture: imitation::cases::scale_update_fixture,
    },
    Entry {
        op: &head2d::op::Targets2dOp,
        fixture: head2d::cases::targets_fixture,
    },
    Entry {
        op: &head2d::op::Anchors2dOp,
        fixture: head2d::cases::anchors_fixture,
    },
    Entry {
        op: &head2d::op::Assign2dOp,
        fixture: head2d::cases::assign_fixture,
    },
    Entry {
        op: &head2d::op::Loss2dOp,
        fixture: head2d::cases::loss_fixture,
    },
    Entry {
        op: &depth_loss::op::DepthLossOp,
        fixture: depth_loss::cases::fixture,
    },
    Entry {
        op: &depth_estimate::op::DepthEstimateOp,
        fixture: depth_estimate::cases::fixture,
    },
    Entry {
        op: &depth_metrics::op::DepthMetricsOp,
        fixture: depth_metrics::cases::fixture,
    },
    Entry {
        op: &box_coder::op::BoxEncodeOp,
        fixture: box_coder::cases::encode_fixture,
    },
    Entry {
        op: &box_coder::op::BoxDecodeOp,
        fixture: box_coder::cases::decode_fixture,
    },
    Entry {
        op: &iou3d::op::Iou3dPairwiseOp,
        fixture: iou3d::cases::pairwise_fixture,
    },
    Entry {
        op: &iou3d::op::Iou3dElementwiseOp,
        fixture: iou3d::cases::elementwise_fixture,
    },
    Entry {
        op: &iou_loss::op::IouLossOp,
        fixture: iou_loss::cases::fixture,
    },
    Entry {
        op: &anchors::op::AnchorsOp,
        fixture: anchors::cases::fixture,
    },
    Entry {
        op: &target_assign::op::TargetAssignOp,
        fixture: target_assign::cases::fixture,
    },
    Entry {
        op: &det_loss::op::DetLossOp,
        fixture: det_loss::cases::fixture,
    },
    Entry {
        op: &training::op::TotalLossOp,
        fixture: training::cases::fixture,
    },
    Entry {
        op: &eval::decode::op::DecodeDetectionsOp,
        fixture: eval::decode::cases::fixture,
    },
    Entry {
        op: &eval::nms::op::NmsBevOp,
        fixture: eval::nms::cases::fixture,
    },
    Entry {
        op: &eval::kitti_eval::op::KittiEvalOp,
        fixture: eval::kitti_eval::cases::fixture,
    },
];

/// Every op, in paper order.
pub fn all() -> Vec<&'static dyn Op> {
    REGISTRY.iter().map(|e| e.op).collect()
}

/// The golden fixture file of `op`, built by its case functions.
pub fn fixture_of(op: &dyn Op) -> Result<FixtureFile> {
    let entry = REGISTRY
        .iter()
        .find(|e| e.op.id() == op.id())
        .ok_or_else(|| Error::UnknownOp(op.id().to_string()))?;
    (entry.fixture)()
}

/// The op called `name` (kebab-case or snake_case).
pub fn by_name(name: &str) -> Result<&'static dyn Op> {
    all()
        .into_iter()
        .find(|op| op.name() == name || op.id() == name)
        .ok_or_else(|| Error::UnknownOp(name.to_string()))
}

/// Parses an op's parameter struct from JSON. A value of the wrong type (e.g. `1e308`,
/// `-1` or `2.5` for a count) is an [`Error::Param`] named by its path in the JSON
/// (`decode.num_dir_bins`, `grid.shape[2]`); an error about the whole (a missing or
/// unknown field) is named `parameters` (the command line names the parameters file in
/// it, see [`name_parameters_source`]). `_source` is where the inputs came from, which a
/// parameter error is not about.
pub fn parse_params<T: DeserializeOwned>(params: &serde_json::Value, _source: &str) -> Result<T> {
    serde_path_to_error::deserialize(params).map_err(|e| {
        let message = e.inner().to_string().replace("usize", "an integer >= 0");
        let path = e.path().to_string();
        // A missing or unknown field is reported at the struct that lacks or refuses it.
        let whole = message.starts_with("missing field") || message.starts_with("unknown field");
        if path == "." || whole {
            let at = if path == "." {
                String::new()
            } else {
                format!(" (in `{path}`)")
            };
            Error::param("parameters", format!("{message}{at}"))
        } else {
            Error::param(path, message)
        }
    })
}

/// Names the parameters' source (a file, or `paper defaults`) in an error about the
/// parameters as a whole, so that it does not point at the inputs file.
pub fn name_parameters_source(e: Error, params_source: &str) -> Error {
    match e {
        Error::Param { name, reason } if name == "parameters" => {
            Error::format(params_source, format!("parameters: {reason}"))
        }
        e => e,
    }
}

/// Errors if `inputs` holds a tensor the op does not read (a typo guard).
pub fn reject_unknown_inputs<T>(
    op: &dyn Op,
    inputs: &std::collections::BTreeMap<String, T>,
    source: &str,
) -> Result<()> {
    reject_unknown_names(op, inputs.keys().map(String::as_str), source)
}

/// Whether a tensor of this role is read by `run` (an input or a cotangent).
fn is_read(role: Role) -> bool {
    matches!(
        role,
        Role::Input | Role::NonDifferentiableInput | Role::Cotangent
    )
}

fn reject_unknown_names<'n>(
    op: &dyn Op,
    names: impl IntoIterator<Item = &'n str>,
    source: &str,
) -> Result<()> {
    let known: Vec<&str> = op
        .tensors()
        .iter()
        .filter(|t| is_read(t.role))
        .map(|t| t.name)
        .collect();
    for name in names {
        if !known.contains(&name) {
            return Err(Error::format(
                source,
                format!(
                    "unexpected tensor `{name}` for op `{}` (it reads: {})",
                    op.name(),
                    known.join(", ")
                ),
            ));
        }
    }
    Ok(())
}

/// Runs `op` through [`Op::run_views_selected`] and applies the last guard,
/// [`ensure_finite_results`]. Every way in (the command line's `run` and `compare`, the
/// fixture generator, the Python module) runs an op through here, so that no result with
/// an infinity or a NaN is ever handed back as a value.
pub fn run_checked(
    op: &dyn Op,
    params: &serde_json::Value,
    inputs: &TensorViews,
    source: &str,
    intermediates: bool,
) -> Result<TensorMap> {
    let results = op.run_views_selected(params, inputs, source, intermediates)?;
    ensure_finite_results(op, &results)?;
    Ok(results)
}

/// [`run_checked`] on owned tensors, with every intermediate built.
pub fn run_checked_owned(
    op: &dyn Op,
    params: &serde_json::Value,
    inputs: &TensorMap,
    source: &str,
) -> Result<TensorMap> {
    let results = op.run(params, inputs, source)?;
    ensure_finite_results(op, &results)?;
    Ok(results)
}

/// The last guard: every element of every result is finite. Each op validates its inputs
/// and parameters against stated domains first (its spec page, "Parameter domains"); this
/// catches what those domains let through (e.g. finite inputs whose product overflows),
/// with an error naming the op, the result and its first non-finite index in row-major
/// order. Results are checked in name order. NaN is let through only in the results an op
/// documents it in ([`Op::nan_results`]).
pub fn ensure_finite_results(op: &dyn Op, results: &TensorMap) -> Result<()> {
    for (name, tensor) in results {
        let nan_documented = op.nan_results().contains(&name.as_str());
        let bad = |v: &f64| !v.is_finite() && !(nan_documented && v.is_nan());
        if let Some((flat, value)) = tensor.iter().enumerate().find(|(_, v)| bad(v)) {
            return Err(Error::NonFiniteResult {
                op: op.name().to_string(),
                output: name.clone(),
                index: crate::gradcheck::unravel(flat, tensor.shape()),
                value: *value,
            });
        }
    }
    Ok(())
}

/// An op's inputs read through its table: the one place an adapter takes its tensors
/// from. [`Inputs::of`] rejects names the table does not list (a typo guard); each read
/// ([`Inputs::get`], [`Inputs::optional`], [`Inputs::scalar`]) checks, from the table
/// row of the name, that the tensor is present, has the layout's rank, that its named
/// axes agree with the tensors read before it (`N` of `(N, C, H, W)` is the `N` of every
/// other input that has one; an axis written as a number, the `4` of `(A, 4)`, must
/// have that extent; compound axes such as `2C` or `H/k` are left to the op), and that
/// every element is finite. The tensors are borrowed, never copied, from a
/// [`TensorMap`] or from [`crate::tensor::TensorViews`] (the Python module's zero-copy
/// path). A rank-0 tensor may be given as a one-element vector (shape `(1,)`, what
/// NumPy's `ascontiguousarray` makes of a scalar).
pub struct Inputs<'a, S: TensorSource> {
    op: &'static str,
    tensors: &'static [TensorDoc],
    map: &'a S,
    source: &'a str,
    /// The named axes bound so far: axis, extent, the tensor that bound it.
    axes: RefCell<Vec<(&'static str, usize, &'static str)>>,
    /// Whether each read checks that every element is finite.
    check_finite: bool,
}

impl<'a, S: TensorSource> Inputs<'a, S> {
    /// The inputs of `op` in `map` (from `source`, named in errors); errors on a name
    /// the op's table does not list as an input or cotangent.
    pub fn of(op: &dyn Op, map: &'a S, source: &'a str) -> Result<Self> {
        reject_unknown_names(op, map.names(), source)?;
        Ok(Inputs {
            op: op.name(),
            tensors: op.tensors(),
            map,
            source,
            axes: RefCell::new(Vec::new()),
            check_finite: true,
        })
    }

    /// The same inputs, read without the finiteness check, for an op whose math
    /// function checks every element of the tensors it is given itself (its `forward`
    /// and `backward` are public and check on their own): the adapter then does not
    /// make a second pass over paper-sized data. The error is the same
    /// ([`Error::NonFinite`], naming the tensor and the index).
    pub fn finiteness_checked_by_math(self) -> Self {
        Inputs {
            check_finite: false,
            ..self
        }
    }

    /// The same inputs with no axis bound yet: for a group of tensors whose axes are
    /// their own (each pair of the imitation loss has its own `C_in`, `Y`, `X`).
    pub fn fresh_axes(&self) -> Self {
        Inputs {
            op: self.op,
            tensors: self.tensors,
            map: self.map,
            source: self.source,
            axes: RefCell::new(Vec::new()),
            check_finite: self.check_finite,
        }
    }

    /// Whether the tensor called `name` was given.
    pub fn has(&self, name: &str) -> bool {
        self.map.tensor(name).is_some()
    }

    /// The required tensor `name` as a view of rank `D`, checked against its table row.
    pub fn get<D: Dimension>(&self, name: &str) -> Result<ArrayView<'a, f64, D>> {
        self.optional(name)?.ok_or_else(|| Error::MissingTensor {
            name: name.to_string(),
            file: self.source.to_string(),
        })
    }

    /// The cotangent `name`, `None` when not given (cotangents are optional).
    pub fn cotangent<D: Dimension>(&self, name: &str) -> Result<Option<ArrayView<'a, f64, D>>> {
        self.optional(name)
    }

    /// The tensor `name` if given (a cotangent or an optional input), checked like
    /// [`Inputs::get`].
    pub fn optional<D: Dimension>(&self, name: &str) -> Result<Option<ArrayView<'a, f64, D>>> {
        let doc = self.doc(name)?;
        let Some(t) = self.map.tensor(name) else {
            return Ok(None);
        };
        let shape = t.shape().to_vec();
        let axes = doc.layout_axes();
        // A scalar given as a one-element vector.
        let t = if matches!(&axes, LayoutAxes::Axes(alts) if alts == &[Vec::<&str>::new()])
            && shape == [1]
        {
            t.into_shape_with_order(IxDyn(&[]))
                .map_err(|e| Error::shape(name, e.to_string(), &shape))?
        } else {
            t
        };
        let rank = D::NDIM.unwrap_or(t.ndim());
        if t.ndim() != rank || !axes.accepts_rank(t.ndim()) {
            let rank = match (&axes, D::NDIM) {
                (_, Some(r)) => r.to_string(),
                (LayoutAxes::Axes(alts), None) => alts
                    .iter()
                    .map(|a| a.len().to_string())
                    .collect::<Vec<_>>()
                    .join(" or "),
                (LayoutAxes::Free, None) => "any".to_string(),
            };
            let hint = if rank == "0" {
                " (a scalar: a 0-d array, or a 1-element vector)"
            } else {
                ""
            };
            return Err(Error::shape(
                name,
                format!("rank {rank}: {}{hint}", doc.layout),
                &shape,
            ));
        }
        if let LayoutAxes::Axes(alts) = &axes {
            if let Some(names) = alts.iter().find(|a| fits_rank(a, t.ndim())) {
                self.check_axes(doc, names, t.shape())?;
            }
        }
        if self.check_finite {
            ensure_finite(name, &t)?;
        }
        let t = t
            .into_dimensionality::<D>()
            .map_err(|_| Error::shape(name, doc.layout.to_string(), &shape))?;
        Ok(Some(t))
    }

    /// The rank-0 tensor `name` as a number.
    pub fn scalar(&self, name: &str) -> Result<f64> {
        Ok(self.get::<Ix0>(name)?.into_scalar().to_owned())
    }

    /// The rank-0 tensor `name` as a number, `None` when not given.
    pub fn optional_scalar(&self, name: &str) -> Result<Option<f64>> {
        Ok(self.optional::<Ix0>(name)?.map(|t| *t.into_scalar()))
    }

    /// The table row of `name` (an input or a cotangent).
    fn doc(&self, name: &str) -> Result<&'static TensorDoc> {
        self.tensors
            .iter()
            .find(|t| t.name == name && is_read(t.role))
            .ok_or_else(|| {
                Error::format(
                    self.source,
                    format!("op `{}` reads no tensor `{name}`", self.op),
                )
            })
    }

    /// Binds the plain named axes of `names` (and checks the numeric ones) against the
    /// extents `shape` of the tensor `doc`.
    fn check_axes(&self, doc: &TensorDoc, names: &[&'static str], shape: &[usize]) -> Result<()> {
        let mut bound = self.axes.borrow_mut();
        for (&axis, &extent) in names.iter().zip(shape) {
            if let Ok(fixed) = axis.parse::<usize>() {
                if fixed != extent {
                    return Err(Error::shape(
                        doc.name,
                        format!("{} with {axis} at that axis", doc.layout),
                        shape,
                    ));
                }
            } else if is_plain_axis(axis) {
                match bound.iter().find(|(a, _, _)| *a == axis) {
                    Some(&(_, size, from)) if size != extent => {
                        return Err(Error::shape(
                            doc.name,
                            format!(
                                "{} with {axis} = {size} (the {axis} of `{from}`)",
                                doc.layout
                            ),
                            shape,
                        ));
                    }
                    Some(_) => {}
                    None => bound.push((axis, extent, doc.name)),
                }
            }
        }
        Ok(())
    }
}

/// An axis name that is a plain identifier (`N`, `C_in`, `n_y`, `A2`): shared by every
/// tensor that has it. Compound axes (`2C`, `H/k`, `C*H'`, `C_st + C_sem`) are not.
fn is_plain_axis(axis: &str) -> bool {
    let mut chars = axis.chars();
    chars.next().is_some_and(|c| c.is_ascii_alphabetic())
        && chars.all(|c| c.is_ascii_alphanumeric() || c == '_')
}

/// The result `name` of `op` (an output, gradient or intermediate that [`Op::run`]
/// returned in `results`), as a view of rank `D`, its rank checked against the table
/// (what the float32 models read). Its values are not checked: a result may be NaN by
/// definition (e.g. `assign-2d`'s `iou_threshold`).
pub fn result<'a, D: Dimension>(
    op: &dyn Op,
    results: &'a TensorMap,
    name: &str,
) -> Result<ArrayView<'a, f64, D>> {
    let source = "the oracle's results";
    let doc = op
        .tensors()
        .iter()
        .find(|t| t.name == name && t.role.is_result())
        .ok_or_else(|| {
            Error::format(
                source,
                format!("op `{}` returns no tensor `{name}`", op.name()),
            )
        })?;
    let t = results.get(name).ok_or_else(|| Error::MissingTensor {
        name: name.to_string(),
        file: source.to_string(),
    })?;
    let rank = D::NDIM.unwrap_or(t.ndim());
    if t.ndim() != rank || !doc.layout_axes().accepts_rank(t.ndim()) {
        return Err(Error::shape(
            name,
            format!("rank {rank}: {}", doc.layout),
            t.shape(),
        ));
    }
    t.view()
        .into_dimensionality::<D>()
        .map_err(|_| Error::shape(name, doc.layout.to_string(), t.shape()))
}
