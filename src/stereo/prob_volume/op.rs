//! Registry adapter for the probability volume ([`crate::prob_volume`]).

use ndarray::Ix4;

use crate::float32::F32Judgement;
use crate::gradcheck::Tolerance;
use crate::prob_volume::{backward, f32_model, forward, ProbVolumeParams};
use crate::profile::Profile;
use crate::registry::{parse_params, result, ExampleSize, Inputs, Op, OpInfo, TensorDoc};
use crate::rng::SeededRng;
use crate::tensor::{from_flat, to_dyn, TensorMap};
use crate::{Error, Result};

/// P_st in the registry.
pub struct ProbVolumeOp;

/// Tolerance for f64 candidates: upsampled values are nests of 2-tap sums; the softmax
/// goes through `exp`, whose correctly rounded and libm results differ by an ulp.
pub const TOLERANCE: Tolerance = Tolerance::new(1e-13, 1e-12);

/// The tensors of [`ProbVolumeOp`].
const PROB_VOLUME_TENSORS: &[TensorDoc] = &[
    TensorDoc::input("cost", "(N, D, H, W)", "low-resolution single-channel cost"),
    TensorDoc::cotangent(
        "d_upsampled_cost",
        "(N, sD, sH, sW)",
        "seed gradient of upsampled_cost",
    ),
    TensorDoc::cotangent(
        "d_depth_probability",
        "(N, sD, sH, sW)",
        "seed gradient of depth_probability",
    ),
    TensorDoc::output(
        "upsampled_cost",
        "(N, sD, sH, sW)",
        "trilinear upsampling, align_corners=True",
    ),
    TensorDoc::output(
        "depth_probability",
        "(N, sD, sH, sW)",
        "P_st = softmax over depth",
    ),
    TensorDoc::gradient("d_cost", "(N, D, H, W)", "dL/dcost"),
];

impl Op for ProbVolumeOp {
    fn info(&self) -> OpInfo {
        OpInfo {
            name: "prob-volume",
            id: "prob_volume",
            equation: "P_st (Sec. 3.1, Table 1)",
            title: "depth probability: trilinear upsampling + softmax over depth",
            spec_page: "spec/voxel_resample.md",
            module: "liga_ref::prob_volume",
            tensors: PROB_VOLUME_TENSORS,
        }
    }
    fn default_params(&self, profile: Profile) -> serde_json::Value {
        serde_json::to_value(ProbVolumeParams::for_profile(profile)).expect("params serialize")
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
        let p: ProbVolumeParams = parse_params(params, source)?;
        let x = Inputs::of(self, inputs, source)?.finiteness_checked_by_math();
        let cost = x.get::<Ix4>("cost")?;
        let g_up = x.cotangent::<Ix4>("d_upsampled_cost")?;
        let g_p = x.cotangent::<Ix4>("d_depth_probability")?;
        let out = forward(cost.view(), &p)?;
        let mut map = TensorMap::new();
        if g_up.is_some() != g_p.is_some() {
            let missing = if g_up.is_some() {
                "d_depth_probability"
            } else {
                "d_upsampled_cost"
            };
            return Err(Error::MissingTensor {
                name: missing.into(),
                file: format!("{source} (both cotangents or neither)"),
            });
        }
        if let (Some(g_up), Some(g_p)) = (g_up, g_p) {
            let d_cost = backward(cost.view(), &p, g_up, g_p)?;
            map.insert("d_cost".into(), to_dyn(d_cost));
        }
        map.insert("upsampled_cost".into(), to_dyn(out.upsampled_cost));
        map.insert("depth_probability".into(), to_dyn(out.depth_probability));
        Ok(map)
    }
    fn example_inputs(
        &self,
        params: &serde_json::Value,
        size: ExampleSize,
        seed: u64,
        with_cotangents: bool,
    ) -> Result<TensorMap> {
        let p: ProbVolumeParams = parse_params(params, "params")?;
        p.validate()?;
        let (d, h, w) = match size {
            ExampleSize::Toy => (3, 2, 4),
            ExampleSize::Paper => (72, 80, 312),
        };
        let mut rng = SeededRng::new(seed);
        let mut map = TensorMap::new();
        map.insert(
            "cost".into(),
            from_flat(&[1, d, h, w], rng.uniform_vec(d * h * w, -3.0, 3.0))?,
        );
        if with_cotangents {
            let [sd, sh, sw] = p.scale;
            let shape = [1, d * sd, h * sh, w * sw];
            let len = shape.iter().product();
            map.insert(
                "d_upsampled_cost".into(),
                from_flat(&shape, rng.uniform_vec(len, -1.0, 1.0))?,
            );
            map.insert(
                "d_depth_probability".into(),
                from_flat(&shape, rng.uniform_vec(len, -1.0, 1.0))?,
            );
        }
        Ok(map)
    }
    fn f32_model(
        &self,
        params: &serde_json::Value,
        inputs: &TensorMap,
        results: &TensorMap,
    ) -> Result<Option<F32Judgement>> {
        let source = "float32 model";
        let p: ProbVolumeParams = parse_params(params, source)?;
        p.validate()?;
        let x = Inputs::of(self, inputs, source)?.finiteness_checked_by_math();
        let cost = x.get::<Ix4>("cost")?;
        let prob = result::<Ix4>(self, results, "depth_probability")?;
        let cotangents = match x.cotangent::<Ix4>("d_upsampled_cost")? {
            Some(g_up) => Some((g_up, x.get::<Ix4>("d_depth_probability")?)),
            None => None,
        };
        Ok(Some(f32_model::judge(
            &p,
            cost.view(),
            prob.view(),
            cotangents,
        )))
    }
}
