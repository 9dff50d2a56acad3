//! proptest strategies of valid random cases, per op, for differential testing
//! (cargo feature `conformance`).
//!
//! Each [`OpStrategy`] draws a profile (both are covered), the op's parameters for it
//! with small extents, and inputs (with cotangents) of small random shapes, with
//! values chosen to land on the op's edge positions often: samples exactly on pixel
//! columns and at the borders (plane sweep), ground truth exactly on depth levels and
//! at the valid range's ends (depth loss), identical, touching and disjoint boxes
//! (IoU), anchors equal to the box (box encoding). Shrinking reduces the shapes first
//! (they are drawn first), then the values.
//!
//! ```
//! use liga_ref::conformance::strategies;
//! use proptest::strategy::{Strategy, ValueTree};
//! use proptest::test_runner::TestRunner;
//!
//! let op = liga_ref::registry::by_name("plane-sweep").unwrap();
//! let mut runner = TestRunner::deterministic();
//! let case = strategies::for_op("plane-sweep").unwrap()
//!     .new_tree(&mut runner).unwrap().current();
//! // Every generated case is valid input for the oracle.
//! op.run(&case.params, &case.inputs, "generated").unwrap();
//! ```
//!
//! To add an op: implement [`OpStrategy`] (in this module or beside the op) and add it
//! to [`STRATEGIES`].

use ndarray::ArrayD;
use proptest::collection::vec;
use proptest::prelude::*;

use crate::depth_loss::{DepthLossParams, Target};
use crate::plane_sweep::PlaneSweepParams;
use crate::profile::Profile;
use crate::registry::Op;
use crate::tensor::TensorMap;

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
    /// Valid random cases, both profiles, small shapes, edge positions included.
    fn cases(&self) -> BoxedStrategy<RandomCase>;
}

/// Every op that has a strategy.
pub static STRATEGIES: &[&dyn OpStrategy] = &[
    &PlaneSweepStrategy,
    &DepthLossStrategy,
    &Iou3dElementwiseStrategy,
    &BoxEncodeStrategy,
];

/// The strategy of the op called `name` (CLI name or id), if it has one.
pub fn for_op(name: &str) -> Option<BoxedStrategy<RandomCase>> {
    let op = crate::registry::by_name(name).ok()?;
    STRATEGIES
        .iter()
        .find(|s| s.op() == op.name())
        .map(|s| s.cases())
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

fn params_json<T: serde::Serialize>(p: &T) -> serde_json::Value {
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
    fn cases(&self) -> BoxedStrategy<RandomCase> {
        (
            profile(),
            1usize..=2,
            1usize..=2,
            1usize..=4,
            1usize..=2,
            2usize..=6,
        )
            .prop_flat_map(|(profile, n, c, d, rows, cols)| {
                let mut p = PlaneSweepParams::for_profile(profile);
                p.depth_bins.count = d;
                let k = p.subsample;
                let (h, w) = (rows * k, cols * k);
                // Level 0 is the nearest, hence the largest disparity.
                let unit = p.depth_bins.depth(0) * p.feature_stride;
                let fl = prop_oneof![
                    (0.01..(w as f64 + 2.0)).prop_map(move |x| x * unit),
                    (1usize..=w + 1).prop_map(move |m| m as f64 * unit),
                ];
                (
                    Just(profile),
                    Just(p),
                    tensor(vec![n, c, h, w], -1.0, 1.0),
                    tensor(vec![n, c, h, w], -1.0, 1.0),
                    vec(fl, n),
                    tensor(vec![n, 2 * c, d, rows, cols], -1.0, 1.0),
                )
            })
            .prop_map(|(profile, p, left, right, fl, d_volume)| {
                let mut inputs = TensorMap::new();
                inputs.insert("feat_left".into(), left);
                inputs.insert("feat_right".into(), right);
                inputs.insert(
                    "focal_baseline".into(),
                    ndarray::Array1::from(fl).into_dyn(),
                );
                inputs.insert("d_volume".into(), d_volume);
                RandomCase {
                    profile,
                    params: params_json(&p),
                    inputs,
                }
            })
            .boxed()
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
    fn cases(&self) -> BoxedStrategy<RandomCase> {
        (
            profile(),
            1usize..=2,
            2usize..=6,
            1usize..=3,
            1usize..=3,
            0usize..4,
        )
            .prop_flat_map(|(profile, n, d, h, w, target)| {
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
                let bins = p.depth_bins;
                let (lo, hi) = (p.valid_min, p.valid_max);
                let gt = prop_oneof![
                    Just(0.0),
                    (0..d).prop_map(move |i| bins.depth(i)),
                    (0..d - 1).prop_map(move |i| bins.depth(i) + 0.5 * bins.v_d),
                    Just(lo),
                    Just(hi),
                    (lo..hi),
                ];
                (
                    Just(profile),
                    Just(p),
                    tensor(vec![n, d, h, w], -4.0, 4.0),
                    vec(gt, n * h * w),
                    -2.0..2.0,
                    Just((n, h, w)),
                )
            })
            .prop_map(|(profile, p, cost, gt, d_loss, (n, h, w))| {
                let mut inputs = TensorMap::new();
                inputs.insert("cost".into(), cost);
                inputs.insert(
                    "depth_gt".into(),
                    ArrayD::from_shape_vec(ndarray::IxDyn(&[n, h, w]), gt).expect("shape"),
                );
                inputs.insert("d_loss".into(), ndarray::arr0(d_loss).into_dyn());
                RandomCase {
                    profile,
                    params: params_json(&p),
                    inputs,
                }
            })
            .boxed()
    }
}

/// A box `(x, y, z, dx, dy, dz, heading)` near the origin with extents in [0.5, 3).
fn a_box() -> impl Strategy<Value = [f64; 7]> {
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
fn a_partner(a: [f64; 7]) -> impl Strategy<Value = [f64; 7]> {
    prop_oneof![
        a_box(),
        Just(a),
        Just([a[0] + a[3], a[1], a[2], a[3], a[4], a[5], 0.0]),
        Just([a[0] + 50.0, a[1], a[2], a[3], a[4], a[5], a[6]]),
    ]
}

fn boxes(rows: Vec<[f64; 7]>) -> ArrayD<f64> {
    let n = rows.len();
    ArrayD::from_shape_vec(
        ndarray::IxDyn(&[n, 7]),
        rows.into_iter().flatten().collect(),
    )
    .expect("shape")
}

fn box_op_params(op: &str, profile: Profile) -> serde_json::Value {
    crate::registry::by_name(op)
        .expect("registered op")
        .default_params(profile)
}

/// Supp. Eq. S2, elementwise: 1–3 pairs of boxes, independent, identical, touching
/// or disjoint.
pub struct Iou3dElementwiseStrategy;

impl OpStrategy for Iou3dElementwiseStrategy {
    fn op(&self) -> &'static str {
        "iou3d-elementwise"
    }
    fn cases(&self) -> BoxedStrategy<RandomCase> {
        (
            profile(),
            vec(a_box().prop_flat_map(|a| (Just(a), a_partner(a))), 1..=3),
        )
            .prop_flat_map(|(profile, pairs)| {
                let n = pairs.len();
                (Just(profile), Just(pairs), vec(-1.0..1.0f64, n))
            })
            .prop_map(|(profile, pairs, d_iou)| {
                let (a, b): (Vec<_>, Vec<_>) = pairs.into_iter().unzip();
                let mut inputs = TensorMap::new();
                inputs.insert("boxes_a".into(), boxes(a));
                inputs.insert("boxes_b".into(), boxes(b));
                inputs.insert("d_iou".into(), ndarray::Array1::from(d_iou).into_dyn());
                RandomCase {
                    profile,
                    params: box_op_params("iou3d-elementwise", profile),
                    inputs,
                }
            })
            .boxed()
    }
}

/// Supp. Eq. S1, encoding: 1–3 boxes with their anchors (independent, or equal to
/// the box: zero codes).
pub struct BoxEncodeStrategy;

impl OpStrategy for BoxEncodeStrategy {
    fn op(&self) -> &'static str {
        "box-encode"
    }
    fn cases(&self) -> BoxedStrategy<RandomCase> {
        (
            profile(),
            vec(
                a_box().prop_flat_map(|b| (Just(b), prop_oneof![a_box(), Just(b)])),
                1..=3,
            ),
        )
            .prop_flat_map(|(profile, pairs)| {
                let n = pairs.len();
                (Just(profile), Just(pairs), vec(-1.0..1.0f64, n * 7))
            })
            .prop_map(|(profile, pairs, d_codes)| {
                let n = pairs.len();
                let (b, a): (Vec<_>, Vec<_>) = pairs.into_iter().unzip();
                let mut inputs = TensorMap::new();
                inputs.insert("boxes".into(), boxes(b));
                inputs.insert("anchors".into(), boxes(a));
                inputs.insert(
                    "d_codes".into(),
                    ArrayD::from_shape_vec(ndarray::IxDyn(&[n, 7]), d_codes).expect("shape"),
                );
                RandomCase {
                    profile,
                    params: box_op_params("box-encode", profile),
                    inputs,
                }
            })
            .boxed()
    }
}

/// Runs `op` (the oracle) and `candidate` on `case` and compares the primary results
/// with the op's default f64 tolerances: `Err(description)` if they differ, for
/// `prop_assert!`-style use (`.map_err(TestCaseError::fail)?`).
pub fn differential<F>(op: &dyn Op, case: &RandomCase, candidate: F) -> Result<(), String>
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
