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

use serde::de::DeserializeOwned;

use crate::fixtures::FixtureFile;
use crate::float32::F32Judgement;
use crate::gradcheck::Tolerance;
use crate::profile::Profile;
use crate::tensor::{TensorMap, TensorViews};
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

/// One tensor of an op's interface.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TensorDoc {
    /// The name in `.npz` files and fixtures.
    pub name: &'static str,
    /// Its layout, e.g. `(N, C, H, W)`.
    pub layout: &'static str,
    /// Its role.
    pub role: Role,
    /// One line on its meaning.
    pub meaning: &'static str,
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
            meaning,
        }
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
    /// The decisions a correct f64 implementation can take the other way (`f64_unstable`,
    /// `spec/fixtures.md`, "Reproducibility"): the op's float32 model run with
    /// [`crate::float32::Arithmetic::F64`] (`u = 2⁻⁵³`, inputs exact); only its unstable
    /// sets are used (exempt in f64 `verify` and `compare`, and counted). `Ok(None)`, the
    /// default: the op's decisions are exact in f64 on every input it accepts, or it has
    /// none (the spec page says which).
    /// Whether [`Op::f64_model`] is overridden (lets a caller skip copying borrowed
    /// inputs for an op without one).
    fn has_f64_model(&self) -> bool {
        false
    }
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

/// The per-op hook of the fixture reproducibility check (`tests/reproducibility.rs`,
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

/// Parses an op's parameter struct from JSON. The error is an [`Error::Param`] named
/// `parameters` (the command line names the parameters file in it, see
/// [`name_parameters_source`]); `_source` is where the inputs came from, which a
/// parameter error is not about.
pub fn parse_params<T: DeserializeOwned>(params: &serde_json::Value, _source: &str) -> Result<T> {
    serde_json::from_value(params.clone()).map_err(|e| Error::param("parameters", e.to_string()))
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
    let known: Vec<&str> = op
        .tensors()
        .iter()
        .filter(|t| {
            matches!(
                t.role,
                Role::Input | Role::NonDifferentiableInput | Role::Cotangent
            )
        })
        .map(|t| t.name)
        .collect();
    for name in inputs.keys() {
        if !known.contains(&name.as_str()) {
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
