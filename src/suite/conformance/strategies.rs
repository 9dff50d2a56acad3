//! proptest strategies of valid random cases, per op, for differential testing
//! (cargo feature `conformance`), and the random half of [`super::check`].
//!
//! Each op's [`OpStrategy`] draws, nested in this order: a profile (both are covered),
//! the op's parameters for it with small extents ([`OpStrategy::params`]), then the
//! shapes of the inputs and their values for those parameters
//! ([`OpStrategy::inputs`]), cotangents included. Values land on the op's edge
//! positions often: border columns, exact depth levels, ties (dyadic values, exact in
//! f64), identical, touching and disjoint boxes, thresholds. proptest shrinks the
//! nesting's outer draws with the inner ones: a failure ends on small shapes with
//! simple values. Given fixed parameters ([`cases`] with `params`), only the inputs
//! are drawn. [`super::check`] runs these strategies for a Rust closure and for a
//! Python function alike.
//!
//! ```
//! use liga_ref::conformance::strategies;
//! use proptest::strategy::{Strategy, ValueTree};
//!
//! let op = liga_ref::registry::by_name("plane-sweep").unwrap();
//! let mut runner = strategies::runner(7);
//! let case = strategies::for_op("plane-sweep").unwrap()
//!     .new_tree(&mut runner).unwrap().current();
//! // Every generated case is valid input for the oracle.
//! op.run(&case.params, &case.inputs, "generated").unwrap();
//! ```
//!
//! To add an op: implement [`OpStrategy`] and add it to [`STRATEGIES`]
//! (`tests/suite/conformance.rs` requires one per registered op).

use ndarray::ArrayD;
use proptest::collection::vec;
use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};

mod boxes;
mod depth;
mod head2d;
mod head3d;
mod imitation;
mod volume;

pub use self::boxes::{BoxDecodeStrategy, Iou3dPairwiseStrategy, IouLossStrategy};
pub use depth::{DepthEstimateStrategy, DepthMetricsStrategy};
pub use head2d::{Anchors2dStrategy, Assign2dStrategy, Loss2dStrategy, Targets2dStrategy};
pub use head3d::{
    AnchorsStrategy, DecodeDetectionsStrategy, DetLossStrategy, KittiEvalStrategy, NmsBevStrategy,
    TargetAssignStrategy, TotalLossStrategy,
};
pub use imitation::{
    ImitationAdapterStrategy, ImitationMaskStrategy, ImitationScaleUpdateStrategy,
    ImitationStrategy,
};
pub use volume::{BevStrategy, ProbVolumeStrategy, VoxelResampleStrategy};

use super::Sizes;
use crate::depth_loss::{DepthLossParams, Target};
use crate::plane_sweep::PlaneSweepParams;
use crate::profile::Profile;
use crate::registry::{parse_params, Op};
use crate::tensor::TensorMap;
use crate::{Error, Result};

/// One generated call of an op: its parameters and its inputs, cotangents included.
#[derive(Clone, Debug)]
pub struct RandomCase {
    /// The profile the parameters follow.
    pub profile: Profile,
    /// The op's full parameters.
    pub params: serde_json::Value,
    /// Inputs and cotangents, by name.
    pub inputs: TensorMap,
}

/// A source of valid random cases for one op.
pub trait OpStrategy: Sync {
    /// The op's command-line name (e.g. `plane-sweep`).
    fn op(&self) -> &'static str;
    /// Random parameters for `profile` with small extents; the default is the
    /// profile's own parameters.
    fn params(&self, profile: Profile, sizes: Sizes) -> BoxedStrategy<serde_json::Value> {
        let _ = sizes;
        Just(
            crate::registry::by_name(self.op())
                .expect("registered op")
                .default_params(profile),
        )
        .boxed()
    }
    /// Valid random inputs, cotangents included, for `params` (the op's full
    /// parameters): shapes drawn first, then values. `Err` if `params` are not valid
    /// parameters of the op.
    fn inputs(&self, params: &serde_json::Value, sizes: Sizes) -> Result<BoxedStrategy<TensorMap>>;
}

/// Every op's strategy, in registry order.
pub static STRATEGIES: &[&dyn OpStrategy] = &[
    &PlaneSweepStrategy,
    &ProbVolumeStrategy,
    &VoxelResampleStrategy,
    &BevStrategy,
    &ImitationAdapterStrategy,
    &ImitationMaskStrategy,
    &ImitationStrategy,
    &ImitationScaleUpdateStrategy,
    &Targets2dStrategy,
    &Anchors2dStrategy,
    &Assign2dStrategy,
    &Loss2dStrategy,
    &DepthLossStrategy,
    &DepthEstimateStrategy,
    &DepthMetricsStrategy,
    &BoxEncodeStrategy,
    &BoxDecodeStrategy,
    &Iou3dPairwiseStrategy,
    &Iou3dElementwiseStrategy,
    &IouLossStrategy,
    &AnchorsStrategy,
    &TargetAssignStrategy,
    &DetLossStrategy,
    &TotalLossStrategy,
    &DecodeDetectionsStrategy,
    &NmsBevStrategy,
    &KittiEvalStrategy,
];

/// The strategy of the op called `name` (CLI name or id).
pub fn strategy_of(name: &str) -> Result<&'static dyn OpStrategy> {
    let op = crate::registry::by_name(name)?;
    STRATEGIES
        .iter()
        .copied()
        .find(|s| s.op() == op.name())
        .ok_or_else(|| Error::param("op", format!("`{}` has no random-case strategy", op.name())))
}

/// Random cases of `name`: of `profile` (both if `None`), with exactly the parameters
/// `params` if given (then `profile` names their profile, paper if `None`), else
/// random parameters; extents by `sizes`.
pub fn cases(
    name: &str,
    profile: Option<Profile>,
    params: Option<&serde_json::Value>,
    sizes: Sizes,
) -> Result<BoxedStrategy<RandomCase>> {
    let s = strategy_of(name)?;
    if let Some(params) = params {
        let profile = profile.unwrap_or(Profile::Paper);
        let params = params.clone();
        let inputs = s.inputs(&params, sizes)?;
        return Ok(inputs
            .prop_map(move |inputs| RandomCase {
                profile,
                params: params.clone(),
                inputs,
            })
            .boxed());
    }
    let profiles = match profile {
        Some(p) => Just(p).boxed(),
        None => self::profile().boxed(),
    };
    Ok(profiles
        .prop_flat_map(move |p| (Just(p), s.params(p, sizes)))
        .prop_flat_map(move |(p, params)| {
            let inputs = s
                .inputs(&params, sizes)
                .expect("a strategy's own parameters are valid");
            (Just(p), Just(params), inputs)
        })
        .prop_map(|(profile, params, inputs)| RandomCase {
            profile,
            params,
            inputs,
        })
        .boxed())
}

/// The strategy of the op called `name` (CLI name or id), both profiles, default
/// sizes, if it has one.
pub fn for_op(name: &str) -> Option<BoxedStrategy<RandomCase>> {
    cases(name, None, None, Sizes::default()).ok()
}

/// The runner [`super::check`] draws case `seed` with: proptest's ChaCha generator
/// seeded by `seed` (little-endian in the first 8 of its 32 seed bytes), no
/// regression files.
pub fn runner(seed: u64) -> TestRunner {
    let mut bytes = [0u8; 32];
    bytes[..8].copy_from_slice(&seed.to_le_bytes());
    TestRunner::new_with_rng(
        Config {
            failure_persistence: None,
            ..Config::default()
        },
        TestRng::from_seed(RngAlgorithm::ChaCha, &bytes),
    )
}

/// A tensor of `shape` whose elements are each either a multiple of 1/4 in
/// `[lo, hi]` (ties, zeros and the range's ends, exact in f64) or uniform in
/// `[lo, hi)`; shrinking moves elements to quarter steps, then towards `lo`. `lo` and
/// `hi` must be multiples of 1/4.
pub fn values(shape: Vec<usize>, lo: f64, hi: f64) -> impl Strategy<Value = ArrayD<f64>> {
    let len = shape.iter().product::<usize>();
    vec(value(lo, hi), len).prop_map(move |data| {
        ArrayD::from_shape_vec(ndarray::IxDyn(&shape), data).expect("length matches shape")
    })
}

/// One element of [`values`].
pub fn value(lo: f64, hi: f64) -> impl Strategy<Value = f64> {
    let steps = ((hi - lo) * 4.0).floor() as u32;
    prop_oneof![
        (0..=steps).prop_map(move |k| lo + f64::from(k) * 0.25),
        (lo..hi),
    ]
}

/// A [`TensorMap`] of named tensors.
pub fn map_of<const K: usize>(tensors: [(&str, ArrayD<f64>); K]) -> TensorMap {
    tensors
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect()
}

/// A 0-d tensor.
pub fn scalar(v: f64) -> ArrayD<f64> {
    ndarray::arr0(v).into_dyn()
}

/// Either profile.
pub fn profile() -> impl Strategy<Value = Profile> {
    prop_oneof![Just(Profile::Paper), Just(Profile::Upstream)]
}

/// A tensor of `shape` with values uniform in `[lo, hi)`.
pub fn tensor(shape: Vec<usize>, lo: f64, hi: f64) -> impl Strategy<Value = ArrayD<f64>> {
    let len = shape.iter().product::<usize>();
    vec(lo..hi, len).prop_map(move |data| {
        ArrayD::from_shape_vec(ndarray::IxDyn(&shape), data).expect("length matches shape")
    })
}

pub(crate) fn params_json<T: serde::Serialize>(p: &T) -> serde_json::Value {
    serde_json::to_value(p).expect("params serialize")
}

/// Eq. 1: 1–2 samples, 1–2 channels, 1–4 depth levels, 1–2 volume rows, 2–6 volume
/// columns; `f·L` either random or such that level 0's sample columns are whole
/// feature pixels `m` (`1 <= m <= W + 1`; `f·L > 0`), so samples land on columns, on
/// the last column and in the zero padding.
pub struct PlaneSweepStrategy;

impl OpStrategy for PlaneSweepStrategy {
    fn op(&self) -> &'static str {
        "plane-sweep"
    }
    fn params(&self, profile: Profile, sizes: Sizes) -> BoxedStrategy<serde_json::Value> {
        sizes
            .extent(1, 4)
            .prop_map(move |d| {
                let mut p = PlaneSweepParams::for_profile(profile);
                p.depth_bins.count = d;
                params_json(&p)
            })
            .boxed()
    }
    fn inputs(&self, params: &serde_json::Value, sizes: Sizes) -> Result<BoxedStrategy<TensorMap>> {
        let p: PlaneSweepParams = parse_params(params, "params")?;
        p.validate()?;
        let d = p.depth_bins.count;
        Ok((
            sizes.extent(1, 2),
            sizes.extent(1, 2),
            sizes.extent(1, 2),
            sizes.extent(2, 6),
        )
            .prop_flat_map(move |(n, c, rows, cols)| {
                let k = p.subsample;
                let (h, w) = (rows * k, cols * k);
                // Level 0 is the nearest, hence the largest disparity.
                let unit = p.depth_bins.depth(0) * p.feature_stride;
                let fl = prop_oneof![
                    (0.01..(w as f64 + 2.0)).prop_map(move |x| x * unit),
                    (1usize..=w + 1).prop_map(move |m| m as f64 * unit),
                ];
                (
                    tensor(vec![n, c, h, w], -1.0, 1.0),
                    tensor(vec![n, c, h, w], -1.0, 1.0),
                    vec(fl, n),
                    tensor(vec![n, 2 * c, d, rows, cols], -1.0, 1.0),
                )
            })
            .prop_map(|(left, right, fl, d_volume)| {
                let mut inputs = TensorMap::new();
                inputs.insert("feat_left".into(), left);
                inputs.insert("feat_right".into(), right);
                inputs.insert(
                    "focal_baseline".into(),
                    ndarray::Array1::from(fl).into_dyn(),
                );
                inputs.insert("d_volume".into(), d_volume);
                inputs
            })
            .boxed())
    }
}

/// Eq. 6: 1–2 samples, 2–6 depth levels, up to 3 × 3 pixels, each of the four
/// targets; ground truth 0 (no point), exactly on a level, halfway between two, at
/// the valid range's ends (excluded: the range is open), or uniform in it.
pub struct DepthLossStrategy;

impl OpStrategy for DepthLossStrategy {
    fn op(&self) -> &'static str {
        "depth-loss"
    }
    fn params(&self, profile: Profile, sizes: Sizes) -> BoxedStrategy<serde_json::Value> {
        (sizes.extent(2, 6), 0usize..4)
            .prop_map(move |(d, target)| {
                let mut p = DepthLossParams::for_profile(profile);
                p.depth_bins.count = d;
                p.depth_bins.v_d = 1.0;
                p.valid_min = p.depth_bins.z_min;
                p.valid_max = p.depth_bins.depth(d - 1) + 0.5;
                p.target = match target {
                    0 => Target::Bilinear,
                    1 => Target::hard_assigned(profile),
                    2 => Target::gaussian(profile, 0.7),
                    _ => Target::laplacian(profile, 0.7),
                };
                params_json(&p)
            })
            .boxed()
    }
    fn inputs(&self, params: &serde_json::Value, sizes: Sizes) -> Result<BoxedStrategy<TensorMap>> {
        let p: DepthLossParams = parse_params(params, "params")?;
        p.validate()?;
        let d = p.depth_bins.count;
        let bins = p.depth_bins;
        let (lo, hi) = (p.valid_min, p.valid_max);
        Ok((sizes.extent(1, 2), sizes.extent(1, 3), sizes.extent(1, 3))
            .prop_flat_map(move |(n, h, w)| {
                let gt = prop_oneof![
                    Just(0.0),
                    (0..d).prop_map(move |i| bins.depth(i)),
                    (0..d.max(2) - 1).prop_map(move |i| bins.depth(i) + 0.5 * bins.v_d),
                    Just(lo),
                    Just(hi),
                    (lo..hi),
                ];
                (
                    tensor(vec![n, d, h, w], -4.0, 4.0),
                    vec(gt, n * h * w),
                    -2.0..2.0,
                    Just((n, h, w)),
                )
            })
            .prop_map(|(cost, gt, d_loss, (n, h, w))| {
                let mut inputs = TensorMap::new();
                inputs.insert("cost".into(), cost);
                inputs.insert(
                    "depth_gt".into(),
                    ArrayD::from_shape_vec(ndarray::IxDyn(&[n, h, w]), gt).expect("shape"),
                );
                inputs.insert("d_loss".into(), ndarray::arr0(d_loss).into_dyn());
                inputs
            })
            .boxed())
    }
}

/// A box `(x, y, z, dx, dy, dz, heading)` near the origin with extents in [0.5, 3).
pub(crate) fn a_box() -> impl Strategy<Value = [f64; 7]> {
    (
        -2.0..2.0f64,
        -2.0..2.0f64,
        -1.0..1.0f64,
        0.5..3.0f64,
        0.5..3.0f64,
        0.5..3.0f64,
        -3.1..3.1f64,
    )
        .prop_map(|(x, y, z, dx, dy, dz, r)| [x, y, z, dx, dy, dz, r])
}

/// A second box for `a`: independent, identical, moved by exactly its length along
/// its heading's x (touching when unrotated), or far away (disjoint).
pub(crate) fn a_partner(a: [f64; 7]) -> impl Strategy<Value = [f64; 7]> {
    prop_oneof![
        a_box(),
        Just(a),
        Just([a[0] + a[3], a[1], a[2], a[3], a[4], a[5], 0.0]),
        Just([a[0] + 50.0, a[1], a[2], a[3], a[4], a[5], a[6]]),
    ]
}

pub(crate) fn boxes(rows: Vec<[f64; 7]>) -> ArrayD<f64> {
    let n = rows.len();
    ArrayD::from_shape_vec(
        ndarray::IxDyn(&[n, 7]),
        rows.into_iter().flatten().collect(),
    )
    .expect("shape")
}

/// Supp. Eq. S2, elementwise: 1–3 pairs of boxes, independent, identical, touching
/// or disjoint.
pub struct Iou3dElementwiseStrategy;

impl OpStrategy for Iou3dElementwiseStrategy {
    fn op(&self) -> &'static str {
        "iou3d-elementwise"
    }
    fn inputs(&self, params: &serde_json::Value, sizes: Sizes) -> Result<BoxedStrategy<TensorMap>> {
        check_params(self.op(), params)?;
        Ok(sizes
            .extent(1, 3)
            .prop_flat_map(|n| {
                (
                    vec(a_box().prop_flat_map(|a| (Just(a), a_partner(a))), n),
                    vec(-1.0..1.0f64, n),
                )
            })
            .prop_map(|(pairs, d_iou)| {
                let (a, b): (Vec<_>, Vec<_>) = pairs.into_iter().unzip();
                let mut inputs = TensorMap::new();
                inputs.insert("boxes_a".into(), boxes(a));
                inputs.insert("boxes_b".into(), boxes(b));
                inputs.insert("d_iou".into(), ndarray::Array1::from(d_iou).into_dyn());
                inputs
            })
            .boxed())
    }
}

/// Supp. Eq. S1, encoding: 1–3 boxes with their anchors (independent, or equal to
/// the box: zero codes).
pub struct BoxEncodeStrategy;

impl OpStrategy for BoxEncodeStrategy {
    fn op(&self) -> &'static str {
        "box-encode"
    }
    fn inputs(&self, params: &serde_json::Value, sizes: Sizes) -> Result<BoxedStrategy<TensorMap>> {
        check_params(self.op(), params)?;
        Ok(sizes
            .extent(1, 3)
            .prop_flat_map(|n| {
                (
                    vec(
                        a_box().prop_flat_map(|b| (Just(b), prop_oneof![a_box(), Just(b)])),
                        n,
                    ),
                    vec(-1.0..1.0f64, n * 7),
                )
            })
            .prop_map(|(pairs, d_codes)| {
                let n = pairs.len();
                let (b, a): (Vec<_>, Vec<_>) = pairs.into_iter().unzip();
                let mut inputs = TensorMap::new();
                inputs.insert("boxes".into(), boxes(b));
                inputs.insert("anchors".into(), boxes(a));
                inputs.insert(
                    "d_codes".into(),
                    ArrayD::from_shape_vec(ndarray::IxDyn(&[n, 7]), d_codes).expect("shape"),
                );
                inputs
            })
            .boxed())
    }
}

/// Checks that `params` parse and validate as `op`'s parameters, by running the op's
/// own example-input generator on them (it parses and validates first).
pub(crate) fn check_params(op: &str, params: &serde_json::Value) -> Result<()> {
    crate::registry::by_name(op)?
        .example_inputs(params, crate::registry::ExampleSize::Toy, 0, false)
        .map(|_| ())
}

/// Runs `op` (the oracle) and `candidate` on `case` and compares the primary results
/// with the op's default f64 tolerances: `Err(description)` if they differ, for
/// `prop_assert!`-style use (`.map_err(TestCaseError::fail)?`).
pub fn differential<F>(
    op: &dyn Op,
    case: &RandomCase,
    candidate: F,
) -> std::result::Result<(), String>
where
    F: FnOnce(&RandomCase) -> crate::Result<TensorMap>,
{
    let got = candidate(case).map_err(|e| format!("the candidate returned an error: {e}"))?;
    match super::check_against_oracle(op, &case.params, &case.inputs, &got) {
        Ok(None) => Ok(()),
        Ok(Some(problems)) => Err(problems),
        Err(e) => Err(format!("the oracle rejected the generated case: {e}")),
    }
}
