//! Registry adapter for the depth loss, Eq. 6 / S3 ([`crate::depth_loss`]).

use ndarray::{Array0, Array3, Array4, Ix0, Ix3, Ix4};

use crate::depth_loss::{
    f32_model, forward, forward_backward, forward_backward_with_intermediates,
    forward_with_intermediates, DepthLossIntermediates, DepthLossParams,
};
use crate::float32::F32Judgement;
use crate::gradcheck::Tolerance;
use crate::profile::Profile;
use crate::registry::{parse_params, reject_unknown_inputs, ExampleSize, Op, OpInfo, TensorDoc};
use crate::rng::SeededRng;
use crate::tensor::{take, to_dyn, view, views_of, TensorMap, TensorViews};
use crate::Result;

/// The depth loss in the registry.
pub struct DepthLossOp;

/// Image size at which the paper supervises depth (full resolution of the KITTI crop).
pub const PAPER_DEPTH_SIZE: (usize, usize) = (320, 1248);

/// Roughly how many pixels of a KITTI crop carry a projected LiDAR point in range.
pub const PAPER_VALID_PIXELS: usize = 20_000;

/// Tolerance for f64 candidates: the loss and its gradient are sums of `D` products of
/// `exp`/`log` results; a different summation order or a correctly rounded `exp`
/// differs by a few ulp per term, relative to the magnitude of the largest term.
pub const TOLERANCE: Tolerance = Tolerance::new(1e-13, 1e-12);

/// Draws a ground-truth map: each pixel valid with probability `fraction`, its depth
/// uniform in `(valid_min, valid_max)`; the others 0.
pub fn sparse_depth_gt(
    rng: &mut SeededRng,
    (n, h, w): (usize, usize, usize),
    fraction: f64,
    (lo, hi): (f64, f64),
) -> Array3<f64> {
    let mut data = Vec::with_capacity(n * h * w);
    for _ in 0..n * h * w {
        let keep = rng.uniform01() < fraction;
        let d = rng.uniform(lo, hi);
        data.push(if keep && d > lo { d } else { 0.0 });
    }
    Array3::from_shape_vec((n, h, w), data).expect("shape")
}

/// The tensors of [`DepthLossOp`].
const DEPTH_LOSS_TENSORS: &[TensorDoc] = &[
    TensorDoc::input(
        "cost",
        "(N, D, H, W)",
        "logits over depth (the cost before softmax)",
    ),
    TensorDoc::fixed_input(
        "depth_gt",
        "(N, H, W)",
        "LiDAR depth d*, metres; 0 = no point",
    ),
    TensorDoc::cotangent("d_loss", "()", "seed gradient of loss"),
    TensorDoc::output("loss", "()", "L_depth"),
    TensorDoc::output("num_valid", "()", "N_gt, the number of valid pixels").integer(),
    TensorDoc::intermediate("target", "(N, D, H, W)", "p*, 0 at invalid pixels"),
    TensorDoc::intermediate("log_prob", "(N, D, H, W)", "log P_st at every pixel"),
    TensorDoc::gradient("d_cost", "(N, D, H, W)", "dL/dcost"),
];

impl Op for DepthLossOp {
    fn info(&self) -> OpInfo {
        OpInfo {
            name: "depth-loss",
            id: "depth_loss",
            equation: "Eq. 6 (supp. Eq. S3)",
            title: "uni-modal depth loss (bilinear, hard, Gaussian, Laplacian targets)",
            spec_page: "spec/depth_loss.md",
            module: "liga_ref::depth_loss",
            tensors: DEPTH_LOSS_TENSORS,
        }
    }
    fn default_params(&self, profile: Profile) -> serde_json::Value {
        serde_json::to_value(DepthLossParams::for_profile(profile)).expect("params serialize")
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
        self.run_views(params, &views_of(inputs), source)
    }
    fn run_views(
        &self,
        params: &serde_json::Value,
        inputs: &TensorViews,
        source: &str,
    ) -> Result<TensorMap> {
        self.run_views_selected(params, inputs, source, true)
    }
    fn run_views_selected(
        &self,
        params: &serde_json::Value,
        inputs: &TensorViews,
        source: &str,
        intermediates: bool,
    ) -> Result<TensorMap> {
        let p: DepthLossParams = parse_params(params, source)?;
        reject_unknown_inputs(self, inputs, source)?;
        let cost = view::<Ix4>(inputs, "cost", "(N, D, H, W)", source)?;
        let gt = view::<Ix3>(inputs, "depth_gt", "(N, H, W)", source)?;
        let d_loss = match inputs.contains_key("d_loss") {
            true => Some(view::<Ix0>(inputs, "d_loss", "()", source)?[()]),
            false => None,
        };
        // Loss and gradient in one pass (the same bits as `forward` then `backward`).
        let (out, d_cost, mid): (_, _, Option<DepthLossIntermediates>) =
            match (d_loss, intermediates) {
                (Some(g), true) => {
                    let (out, d_cost, mid) =
                        forward_backward_with_intermediates(cost.view(), gt.view(), &p, g)?;
                    (out, Some(d_cost), Some(mid))
                }
                (Some(g), false) => {
                    let (out, d_cost) = forward_backward(cost.view(), gt.view(), &p, g)?;
                    (out, Some(d_cost), None)
                }
                (None, true) => {
                    let (out, mid) = forward_with_intermediates(cost.view(), gt.view(), &p)?;
                    (out, None, Some(mid))
                }
                (None, false) => (forward(cost.view(), gt.view(), &p)?, None, None),
            };
        let mut map = TensorMap::new();
        if let Some(d_cost) = d_cost {
            map.insert("d_cost".into(), to_dyn(d_cost));
        }
        map.insert("loss".into(), to_dyn(Array0::from_elem((), out.loss)));
        map.insert(
            "num_valid".into(),
            to_dyn(Array0::from_elem((), out.num_valid as f64)),
        );
        if let Some(mid) = mid {
            map.insert("target".into(), to_dyn(mid.target));
            map.insert("log_prob".into(), to_dyn(mid.log_prob));
        }
        Ok(map)
    }
    fn example_inputs(
        &self,
        params: &serde_json::Value,
        size: ExampleSize,
        seed: u64,
        with_cotangents: bool,
    ) -> Result<TensorMap> {
        let p: DepthLossParams = parse_params(params, "params")?;
        p.validate()?;
        let d = p.depth_bins.count;
        let ((h, w), fraction) = match size {
            ExampleSize::Toy => ((2, 3), 0.5),
            ExampleSize::Paper => {
                let (h, w) = PAPER_DEPTH_SIZE;
                ((h, w), PAPER_VALID_PIXELS as f64 / (h * w) as f64)
            }
        };
        let mut rng = SeededRng::new(seed);
        let cost = Array4::from_shape_vec((1, d, h, w), rng.uniform_vec(d * h * w, -4.0, 4.0))
            .expect("shape");
        let gt = sparse_depth_gt(&mut rng, (1, h, w), fraction, (p.valid_min, p.valid_max));
        let mut map = TensorMap::new();
        map.insert("cost".into(), to_dyn(cost));
        map.insert("depth_gt".into(), to_dyn(gt));
        if with_cotangents {
            map.insert("d_loss".into(), to_dyn(Array0::from_elem((), 1.0)));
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
        let p: DepthLossParams = parse_params(params, source)?;
        let cost = take::<Ix4>(inputs, "cost", "(N, D, H, W)", source)?;
        let gt = take::<Ix3>(inputs, "depth_gt", "(N, H, W)", source)?;
        let d_loss = match inputs.contains_key("d_loss") {
            true => Some(take::<Ix0>(inputs, "d_loss", "()", source)?[()]),
            false => None,
        };
        let loss = take::<Ix0>(results, "loss", "()", source)?[()];
        Ok(Some(f32_model::judge(
            &p,
            cost.view(),
            gt.view(),
            d_loss,
            loss,
            results.get("d_cost"),
        )))
    }
}
