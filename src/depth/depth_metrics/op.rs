//! Registry adapter for the depth metrics of supp. Table 4 ([`crate::depth_metrics`]).

use ndarray::{Array3, Ix1, Ix2, Ix3};

use crate::depth_loss::op::{sparse_depth_gt, PAPER_DEPTH_SIZE, PAPER_VALID_PIXELS};
use crate::depth_metrics::f32_model::{self, OracleStats};
use crate::depth_metrics::{forward, DepthMetricsParams};
use crate::float32::F32Judgement;
use crate::gradcheck::Tolerance;
use crate::profile::Profile;
use crate::registry::{
    parse_params, reject_unknown_inputs, ExampleSize, Op, OpInfo, Reproducibility, TensorDoc,
};
use crate::rng::SeededRng;
use crate::tensor::{take, to_dyn, TensorMap};
use crate::Result;

/// The depth metrics in the registry.
pub struct DepthMetricsOp;

/// Tolerance for f64 candidates: medians and counts are exact selections; fractions
/// and means are single divisions or short sums.
pub const TOLERANCE: Tolerance = Tolerance::new(1e-14, 1e-14);

/// The tensors of [`DepthMetricsOp`].
const DEPTH_METRICS_TENSORS: &[TensorDoc] = &[
    TensorDoc::fixed_input("depth_pred", "(N, H, W)", "predicted depth, metres"),
    TensorDoc::fixed_input(
        "depth_gt",
        "(N, H, W)",
        "LiDAR depth d*, metres; 0 = no point",
    ),
    TensorDoc::fixed_input("box_id", "(N, H, W)", "0 = background, b + 1 = box b").integer(),
    TensorDoc::output(
        "all_stats",
        "(N, 6)",
        "[count, median, frac>0.2, >0.4, >0.8, >1.6] over valid pixels",
    ),
    TensorDoc::output(
        "fg_stats",
        "(N, 6)",
        "the same over valid pixels with box_id > 0",
    ),
    TensorDoc::output(
        "box_stats",
        "(N, B, 8)",
        "[count, counted, median d*, median err, frac x4] per box",
    ),
    TensorDoc::output(
        "box_mean",
        "(6)",
        "[boxes counted, mean median err, mean frac x4]",
    ),
];

impl Op for DepthMetricsOp {
    fn info(&self) -> OpInfo {
        OpInfo {
            name: "depth-metrics",
            id: "depth_metrics",
            equation: "supp. Table 4",
            title: "depth-error medians and threshold fractions (all, fg, per box)",
            spec_page: "spec/depth_loss.md",
            module: "liga_ref::depth_metrics",
            tensors: DEPTH_METRICS_TENSORS,
        }
    }
    fn default_params(&self, profile: Profile) -> serde_json::Value {
        serde_json::to_value(DepthMetricsParams::for_profile(profile)).expect("params serialize")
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
        let p: DepthMetricsParams = parse_params(params, source)?;
        reject_unknown_inputs(self, inputs, source)?;
        let pred = take::<Ix3>(inputs, "depth_pred", "(N, H, W)", source)?;
        let gt = take::<Ix3>(inputs, "depth_gt", "(N, H, W)", source)?;
        let ids = take::<Ix3>(inputs, "box_id", "(N, H, W)", source)?;
        let m = forward(pred.view(), gt.view(), ids.view(), &p)?;
        let mut map = TensorMap::new();
        map.insert("all_stats".into(), to_dyn(m.all_stats));
        map.insert("fg_stats".into(), to_dyn(m.fg_stats));
        map.insert("box_stats".into(), to_dyn(m.box_stats));
        map.insert("box_mean".into(), to_dyn(m.box_mean));
        Ok(map)
    }
    fn f32_model(
        &self,
        params: &serde_json::Value,
        inputs: &TensorMap,
        results: &TensorMap,
    ) -> Result<Option<F32Judgement>> {
        let source = "float32 model";
        let p: DepthMetricsParams = parse_params(params, source)?;
        let pred = take::<Ix3>(inputs, "depth_pred", "(N, H, W)", source)?;
        let gt = take::<Ix3>(inputs, "depth_gt", "(N, H, W)", source)?;
        let ids = take::<Ix3>(inputs, "box_id", "(N, H, W)", source)?;
        let all = take::<Ix2>(results, "all_stats", "(N, 6)", source)?;
        let fg = take::<Ix2>(results, "fg_stats", "(N, 6)", source)?;
        let boxes = take::<Ix3>(results, "box_stats", "(N, B, 8)", source)?;
        let mean = take::<Ix1>(results, "box_mean", "(6)", source)?;
        let oracle = OracleStats {
            all_stats: all.view(),
            fg_stats: fg.view(),
            box_stats: boxes.view(),
            box_mean: mean.view(),
        };
        Ok(Some(f32_model::judge(
            &p,
            pred.view(),
            gt.view(),
            ids.view(),
            &oracle,
        )))
    }
    fn example_inputs(
        &self,
        params: &serde_json::Value,
        size: ExampleSize,
        seed: u64,
        _with_cotangents: bool,
    ) -> Result<TensorMap> {
        let p: DepthMetricsParams = parse_params(params, "params")?;
        p.validate()?;
        let ((h, w), fraction) = match size {
            ExampleSize::Toy => ((4, 6), 0.75),
            ExampleSize::Paper => {
                let (h, w) = PAPER_DEPTH_SIZE;
                ((h, w), PAPER_VALID_PIXELS as f64 / (h * w) as f64)
            }
        };
        let mut rng = SeededRng::new(seed);
        let gt = sparse_depth_gt(&mut rng, (1, h, w), fraction, (p.valid_min, p.valid_max));
        let pred = gt.mapv(|d| if d > 0.0 { d } else { 20.0 });
        let noise = rng.uniform_vec(h * w, -1.0, 1.0);
        let pred = Array3::from_shape_vec(
            (1, h, w),
            pred.iter().zip(&noise).map(|(d, e)| d + e).collect(),
        )
        .expect("shape");
        // Two boxes: a block in the left third (id 1) and one in the right third (id 2).
        let ids = Array3::from_shape_fn((1, h, w), |(_, _, u)| {
            if u < w / 3 {
                1.0
            } else if u >= w - w / 3 {
                2.0
            } else {
                0.0
            }
        });
        let mut map = TensorMap::new();
        map.insert("depth_pred".into(), to_dyn(pred));
        map.insert("depth_gt".into(), to_dyn(gt));
        map.insert("box_id".into(), to_dyn(ids));
        Ok(map)
    }
    /// Every case is built with errors exactly at the thresholds (`threshold_exact`) and
    /// pixels exactly at the validity bounds: the counts are decided by exact comparisons
    /// that a perturbation of the depths moves.
    fn reproducibility(&self) -> Reproducibility {
        Reproducibility {
            exempt_flags: &["threshold_exact"],
            exact_inputs: &[],
        }
    }
}
