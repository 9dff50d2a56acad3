//! Registry adapter for the depth estimates, global soft-argmin and supp. Eq. S4
//! ([`crate::depth_estimate`]).

use ndarray::{Array3, Array4, Ix3, Ix4};

use crate::depth_estimate::{backward, f32_model, forward, DepthEstimateParams};
use crate::depth_loss::op::PAPER_DEPTH_SIZE;
use crate::float32::F32Judgement;
use crate::gradcheck::Tolerance;
use crate::profile::Profile;
use crate::registry::{parse_params, reject_unknown_inputs, ExampleSize, Op, OpInfo, TensorDoc};
use crate::rng::SeededRng;
use crate::tensor::{take, to_dyn, TensorMap};
use crate::Result;

/// The depth estimates in the registry.
pub struct DepthEstimateOp;

/// Tolerance for f64 candidates: estimates are sums of `D` (or 5) products of softmax
/// values with depths of tens of metres; `window_start` must match exactly (it is an
/// integer, and 0.5 apart from its neighbours at worst).
pub const TOLERANCE: Tolerance = Tolerance::new(1e-12, 1e-12);

/// The tensors of [`DepthEstimateOp`].
const DEPTH_ESTIMATE_TENSORS: &[TensorDoc] = &[
    TensorDoc::input("cost", "(N, D, H, W)", "logits over depth"),
    TensorDoc::cotangent(
        "d_depth_global",
        "(N, H, W)",
        "seed gradient of depth_global",
    ),
    TensorDoc::output(
        "depth_global",
        "(N, H, W)",
        "global soft-argmin sum_w P_w d(w)",
    ),
    TensorDoc::output(
        "depth_local",
        "(N, H, W)",
        "local soft-argmin (Eq. S4), no gradient",
    ),
    TensorDoc::output(
        "window_start",
        "(N, H, W)",
        "first level of the local window",
    )
    .integer(),
    TensorDoc::gradient(
        "d_cost",
        "(N, D, H, W)",
        "d depth_global / d cost applied to the cotangent",
    ),
];

impl Op for DepthEstimateOp {
    fn info(&self) -> OpInfo {
        OpInfo {
            name: "depth-estimate",
            id: "depth_estimate",
            equation: "supp. Eq. S4",
            title: "global and local soft-argmin depth",
            spec_page: "spec/depth_loss.md",
            module: "liga_ref::depth_estimate",
            tensors: DEPTH_ESTIMATE_TENSORS,
        }
    }
    fn default_params(&self, profile: Profile) -> serde_json::Value {
        serde_json::to_value(DepthEstimateParams::for_profile(profile)).expect("params serialize")
    }
    fn default_tolerance(&self) -> (Tolerance, Tolerance) {
        (TOLERANCE, TOLERANCE)
    }
    fn run(
        &self,
        params: &serde_json::Value,
        inputs: &TensorMap,
        source: &str,
    ) -> Result<TensorMap> {
        let p: DepthEstimateParams = parse_params(params, source)?;
        reject_unknown_inputs(self, inputs, source)?;
        let cost = take::<Ix4>(inputs, "cost", "(N, D, H, W)", source)?;
        let e = forward(cost.view(), &p)?;
        let mut map = TensorMap::new();
        if inputs.contains_key("d_depth_global") {
            let g = take::<Ix3>(inputs, "d_depth_global", "(N, H, W)", source)?;
            map.insert(
                "d_cost".into(),
                to_dyn(backward(cost.view(), &p, g.view())?),
            );
        }
        map.insert("depth_global".into(), to_dyn(e.depth_global));
        map.insert("depth_local".into(), to_dyn(e.depth_local));
        map.insert("window_start".into(), to_dyn(e.window_start));
        Ok(map)
    }
    fn f32_model(
        &self,
        params: &serde_json::Value,
        inputs: &TensorMap,
        results: &TensorMap,
    ) -> Result<Option<F32Judgement>> {
        let source = "float32 model";
        let p: DepthEstimateParams = parse_params(params, source)?;
        let cost = take::<Ix4>(inputs, "cost", "(N, D, H, W)", source)?;
        let start = take::<Ix3>(results, "window_start", "(N, H, W)", source)?;
        let g = match inputs.contains_key("d_depth_global") {
            true => Some(take::<Ix3>(inputs, "d_depth_global", "(N, H, W)", source)?),
            false => None,
        };
        Ok(Some(f32_model::judge(
            &p,
            cost.view(),
            start.view(),
            g.as_ref().map(|g| g.view()),
        )))
    }
    fn example_inputs(
        &self,
        params: &serde_json::Value,
        size: ExampleSize,
        seed: u64,
        with_cotangents: bool,
    ) -> Result<TensorMap> {
        let p: DepthEstimateParams = parse_params(params, "params")?;
        p.validate()?;
        let d = p.depth_bins.count;
        let (h, w) = match size {
            ExampleSize::Toy => (2, 3),
            ExampleSize::Paper => PAPER_DEPTH_SIZE,
        };
        let mut rng = SeededRng::new(seed);
        let cost = Array4::from_shape_vec((1, d, h, w), rng.uniform_vec(d * h * w, -4.0, 4.0))
            .expect("shape");
        let mut map = TensorMap::new();
        map.insert("cost".into(), to_dyn(cost));
        if with_cotangents {
            let g = Array3::from_shape_vec((1, h, w), rng.uniform_vec(h * w, -1.0, 1.0))
                .expect("shape");
            map.insert("d_depth_global".into(), to_dyn(g));
        }
        Ok(map)
    }
}
