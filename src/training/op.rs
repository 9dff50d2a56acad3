//! Registry adapter for Eq. 5, the total loss ([`crate::training::total_loss`]).

use ndarray::{Array0, Ix0};

use crate::float32::F32Judgement;
use crate::gradcheck::Tolerance;
use crate::profile::Profile;
use crate::registry::{parse_params, ExampleSize, Inputs, Op, OpInfo, TensorDoc};
use crate::rng::SeededRng;
use crate::tensor::{to_dyn, TensorMap};
use crate::training::total_loss::{
    forward, gradient, Terms, TotalLossParams, LOG_KEYS, TERM_NAMES,
};
use crate::Result;

/// Outputs: f64 sums of ten terms.
pub const TOLERANCE: Tolerance = Tolerance::new(1e-14, 1e-13);
/// Gradients are the λs themselves.
pub const GRADIENT_TOLERANCE: Tolerance = Tolerance::new(0.0, 1e-15);

/// Eq. 5 in the registry.
pub struct TotalLossOp;

const TENSORS: &[TensorDoc] = &[
    TensorDoc::input("L_depth", "()", "L_depth (depth-loss: loss)"),
    TensorDoc::input("L_cls", "()", "L_cls, unweighted (det-loss: l_cls)"),
    TensorDoc::input(
        "L_reg_l1",
        "()",
        "L_reg^L1, unweighted (det-loss: l_reg_l1)",
    ),
    TensorDoc::input(
        "L_reg_iou",
        "()",
        "L_reg^IoU, unweighted (det-loss: l_reg_iou)",
    ),
    TensorDoc::input("L_dir", "()", "L_dir, unweighted (det-loss: l_dir)"),
    TensorDoc::input("L_im_bev", "()", "Eq. 4, BEV pair (imitation: loss_bev)"),
    TensorDoc::input(
        "L_im_volume",
        "()",
        "Eq. 4, volume pair (imitation: loss_volume)",
    ),
    TensorDoc::input("L_2d_cls", "()", "loss-2d: loss_cls"),
    TensorDoc::input("L_2d_bbox", "()", "loss-2d: loss_bbox"),
    TensorDoc::input("L_2d_centerness", "()", "loss-2d: loss_centerness"),
    TensorDoc::cotangent("d_L", "()", "seed gradient of L"),
    TensorDoc::output("L", "()", "Eq. 5, the total loss"),
    TensorDoc::output(
        "L_det",
        "()",
        "L_cls + weighted L1, IoU and direction terms",
    ),
    TensorDoc::output("L_im", "()", "lambda_im L_im (both pairs)"),
    TensorDoc::output("L_2d", "()", "lambda_2d L_2d"),
    TensorDoc::output("weighted_L_depth", "()", "lambda_depth L_depth"),
    TensorDoc::output("weighted_L_cls", "()", "lambda_cls L_cls"),
    TensorDoc::output("weighted_L_reg_l1", "()", "lambda_reg^L1 L_reg^L1"),
    TensorDoc::output("weighted_L_reg_iou", "()", "lambda_reg^IoU L_reg^IoU"),
    TensorDoc::output("weighted_L_dir", "()", "lambda_dir L_dir"),
    TensorDoc::output("weighted_L_im_bev", "()", "lambda_im L_im_bev"),
    TensorDoc::output("weighted_L_im_volume", "()", "lambda_im L_im_volume"),
    TensorDoc::output("weighted_L_2d_cls", "()", "lambda_2d L_2d_cls"),
    TensorDoc::output("weighted_L_2d_bbox", "()", "lambda_2d L_2d_bbox"),
    TensorDoc::output(
        "weighted_L_2d_centerness",
        "()",
        "lambda_2d L_2d_centerness",
    ),
    TensorDoc::output("log_loss", "()", "upstream training log: loss"),
    TensorDoc::output("log_loss_rpn", "()", "upstream log: loss_rpn"),
    TensorDoc::output("log_rpn_loss", "()", "upstream log: rpn_loss"),
    TensorDoc::output("log_loss_depth", "()", "upstream log: loss_depth"),
    TensorDoc::output("log_loss_depth_0_ce", "()", "upstream log: loss_depth_0_ce"),
    TensorDoc::output("log_rpn_loss_cls", "()", "upstream log: rpn_loss_cls"),
    TensorDoc::output("log_rpn_loss_loc", "()", "upstream log: rpn_loss_loc"),
    TensorDoc::output(
        "log_rpn_loss_iou",
        "()",
        "upstream log: rpn_loss_iou (before its weight)",
    ),
    TensorDoc::output("log_rpn_loss_dir", "()", "upstream log: rpn_loss_dir"),
    TensorDoc::output(
        "log_rpn_loss_imitation_spatial_features_2d",
        "()",
        "upstream log key of the BEV pair",
    ),
    TensorDoc::output(
        "log_rpn_loss_imitation_volume_features",
        "()",
        "upstream log key of the volume pair",
    ),
    TensorDoc::output("log_rpn2d_loss_cls", "()", "upstream log: rpn2d_loss_cls"),
    TensorDoc::output("log_rpn2d_loss_bbox", "()", "upstream log: rpn2d_loss_bbox"),
    TensorDoc::output(
        "log_rpn2d_loss_centerness",
        "()",
        "upstream log: rpn2d_loss_centerness",
    ),
    TensorDoc::output("log_loss_rpn2d", "()", "upstream log: loss_rpn2d"),
    TensorDoc::gradient("d_L_depth", "()", "dL/dL_depth"),
    TensorDoc::gradient("d_L_cls", "()", "dL/dL_cls"),
    TensorDoc::gradient("d_L_reg_l1", "()", "dL/dL_reg_l1"),
    TensorDoc::gradient("d_L_reg_iou", "()", "dL/dL_reg_iou"),
    TensorDoc::gradient("d_L_dir", "()", "dL/dL_dir"),
    TensorDoc::gradient("d_L_im_bev", "()", "dL/dL_im_bev"),
    TensorDoc::gradient("d_L_im_volume", "()", "dL/dL_im_volume"),
    TensorDoc::gradient("d_L_2d_cls", "()", "dL/dL_2d_cls"),
    TensorDoc::gradient("d_L_2d_bbox", "()", "dL/dL_2d_bbox"),
    TensorDoc::gradient("d_L_2d_centerness", "()", "dL/dL_2d_centerness"),
];

fn scalar(v: f64) -> ndarray::ArrayD<f64> {
    to_dyn(Array0::from_elem((), v))
}

impl Op for TotalLossOp {
    fn info(&self) -> OpInfo {
        OpInfo {
            name: "total-loss",
            id: "total_loss",
            equation: "Eq. 5",
            title: "total training loss from the term values, weighted terms, upstream log values",
            spec_page: "spec/total_loss.md",
            module: "liga_ref::training::total_loss",
            tensors: TENSORS,
        }
    }
    fn default_params(&self, profile: Profile) -> serde_json::Value {
        serde_json::to_value(TotalLossParams::for_profile(profile)).expect("params serialize")
    }
    fn default_tolerance(&self) -> (Tolerance, Tolerance) {
        (TOLERANCE, GRADIENT_TOLERANCE)
    }
    fn run(
        &self,
        params: &serde_json::Value,
        inputs: &TensorMap,
        source: &str,
    ) -> Result<TensorMap> {
        let p: TotalLossParams = parse_params(params, source)?;
        let x = Inputs::of(self, inputs, source)?;
        let mut v = [0.0; 10];
        for (i, name) in TERM_NAMES.iter().enumerate() {
            let t = x.get::<Ix0>(name)?;
            v[i] = t[()];
        }
        let r = forward(&p, &Terms::from_array(v))?;
        let mut out = TensorMap::new();
        out.insert("L".into(), scalar(r.l));
        out.insert("L_det".into(), scalar(r.l_det));
        out.insert("L_im".into(), scalar(r.l_im));
        out.insert("L_2d".into(), scalar(r.l_2d));
        for (name, w) in TERM_NAMES.iter().zip(r.weighted) {
            out.insert(format!("weighted_{name}"), scalar(w));
        }
        for (key, value) in LOG_KEYS.iter().zip(r.log) {
            out.insert(format!("log_{key}"), scalar(value));
        }
        if inputs.contains_key("d_L") {
            let d = x.get::<Ix0>("d_L")?;
            for (name, l) in TERM_NAMES.iter().zip(gradient(&p)) {
                out.insert(format!("d_{name}"), scalar(l * d[()]));
            }
        }
        Ok(out)
    }
    fn example_inputs(
        &self,
        params: &serde_json::Value,
        _size: ExampleSize,
        seed: u64,
        with_cotangents: bool,
    ) -> Result<TensorMap> {
        let p: TotalLossParams = parse_params(params, "params")?;
        p.validate()?;
        let mut rng = SeededRng::new(seed);
        let mut map = TensorMap::new();
        for name in TERM_NAMES {
            map.insert(name.into(), scalar(rng.uniform(0.01, 2.0)));
        }
        if with_cotangents {
            map.insert("d_L".into(), scalar(rng.uniform(0.5, 1.5)));
        }
        Ok(map)
    }
    fn f32_model(
        &self,
        params: &serde_json::Value,
        inputs: &TensorMap,
        _results: &TensorMap,
    ) -> Result<Option<F32Judgement>> {
        let source = "float32 model";
        let p: TotalLossParams = parse_params(params, source)?;
        p.validate()?;
        let x = Inputs::of(self, inputs, source)?;
        let mut v = [0.0; 10];
        for (i, name) in TERM_NAMES.iter().enumerate() {
            let t = x.get::<Ix0>(name)?;
            v[i] = t[()];
        }
        let d_l = match inputs.contains_key("d_L") {
            true => Some(x.get::<Ix0>("d_L")?[()]),
            false => None,
        };
        Ok(Some(crate::training::f32_model::judge(&p, &v, d_l)))
    }
}
