//! Registry adapter for supplementary Eq. S2, the IoU loss ([`crate::iou_loss`]).

use ndarray::{Array1, Ix1, Ix2};

use crate::box_coder::encode;
use crate::boxes::{boxes_from_rows, boxes_to_rows, Box3d};
use crate::gradcheck::Tolerance;
use crate::iou3d::op::{GRADIENT_TOLERANCE, TOLERANCE};
use crate::iou_loss::{backward, forward, IouLossParams};
use crate::profile::Profile;
use crate::registry::{parse_params, ExampleSize, Inputs, Op, OpInfo, Reproducibility, TensorDoc};
use crate::rng::SeededRng;
use crate::tensor::{to_dyn, TensorMap};
use crate::Result;

/// Eq. S2 in the registry.
pub struct IouLossOp;

const BOX_LAYOUT: &str = "(N, 7) [x, y, z, dx, dy, dz, heading], LiDAR frame, centred";

/// The tensors of [`IouLossOp`].
const IOU_LOSS_TENSORS: &[TensorDoc] = &[
    TensorDoc::input("deltas", "(N, 7)", "regression predictions delta_p (codes per params.coder.frame)"),
    TensorDoc::fixed_input("anchors", BOX_LAYOUT, "anchors xi_a"),
    TensorDoc::fixed_input("gt_boxes", BOX_LAYOUT, "assigned ground truth xi_g"),
    TensorDoc::fixed_input("weights", "(N)", "per-anchor weights w"),
    TensorDoc::cotangent("d_loss", "(N)", "seed gradient of loss"),
    TensorDoc::output("loss", "(N)", "w (1 - IoU_3d(decode(delta_p, xi_a), xi_g))"),
    TensorDoc::output("iou", "(N)", "IoU_3d of the decoded prediction and the ground truth"),
    TensorDoc::output("pred_boxes", BOX_LAYOUT, "decode(delta_p, xi_a)"),
    TensorDoc::gradient("d_deltas", "(N, 7)", "exact dL/ddeltas"),
    TensorDoc::gradient("d_deltas_upstream_fd", "(N, 7)", "upstream's gradient: central differences (step params.fd_step) w.r.t. pred_boxes, then through the decoder"),
];

impl Op for IouLossOp {
    fn info(&self) -> OpInfo {
        OpInfo {
            name: "iou-loss",
            id: "iou_loss",
            equation: "supp. Eq. S2",
            title: "rotated 3D IoU loss over positive anchors",
            spec_page: "spec/iou3d.md",
            module: "liga_ref::iou_loss",
            tensors: IOU_LOSS_TENSORS,
        }
    }
    fn default_params(&self, profile: Profile) -> serde_json::Value {
        serde_json::to_value(IouLossParams::for_profile(profile)).expect("params serialize")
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
        let p: IouLossParams = parse_params(params, source)?;
        let x = Inputs::of(self, inputs, source)?;
        let deltas = x.get::<Ix2>("deltas")?;
        let anchors = boxes_from_rows("anchors", x.get::<Ix2>("anchors")?.view())?;
        let gt = boxes_from_rows("gt_boxes", x.get::<Ix2>("gt_boxes")?.view())?;
        let w = x.get::<Ix1>("weights")?;
        let w = w.as_slice().expect("standard layout");
        let f = forward(&p, deltas.view(), &anchors, &gt, w)?;
        let mut out = TensorMap::new();
        out.insert("loss".into(), to_dyn(f.loss));
        out.insert("iou".into(), to_dyn(f.iou));
        out.insert("pred_boxes".into(), to_dyn(f.pred_boxes));
        if inputs.contains_key("d_loss") {
            let d = x.get::<Ix1>("d_loss")?;
            let g = backward(
                &p,
                deltas.view(),
                &anchors,
                &gt,
                w,
                d.as_slice().expect("standard layout"),
            )?;
            out.insert("d_deltas".into(), to_dyn(g.d_deltas));
            out.insert(
                "d_deltas_upstream_fd".into(),
                to_dyn(g.d_deltas_upstream_fd),
            );
        }
        Ok(out)
    }
    fn example_inputs(
        &self,
        params: &serde_json::Value,
        size: ExampleSize,
        seed: u64,
        with_cotangents: bool,
    ) -> Result<TensorMap> {
        let p: IouLossParams = parse_params(params, "params")?;
        p.validate()?;
        // The benchmark size: 10 000 positive pairs.
        let n = match size {
            ExampleSize::Toy => 4,
            ExampleSize::Paper => 10_000,
        };
        let mut rng = SeededRng::new(seed);
        let mut anchors = Vec::with_capacity(n);
        let mut gts = Vec::with_capacity(n);
        let mut preds = Vec::with_capacity(n);
        for _ in 0..n {
            let (a, g) = crate::box_coder::op::random_anchor_and_box(&mut rng);
            let pred = Box3d::from_array([
                g.x + rng.uniform(-0.5, 0.5),
                g.y + rng.uniform(-0.5, 0.5),
                g.z + rng.uniform(-0.2, 0.2),
                g.dx * rng.uniform(0.9, 1.1),
                g.dy * rng.uniform(0.9, 1.1),
                g.dz * rng.uniform(0.9, 1.1),
                g.heading + rng.uniform(-0.3, 0.3),
            ]);
            anchors.push(a);
            gts.push(g);
            preds.push(pred);
        }
        let mut map = TensorMap::new();
        map.insert("deltas".into(), to_dyn(encode(&p.coder, &preds, &anchors)?));
        map.insert("anchors".into(), to_dyn(boxes_to_rows(&anchors)));
        map.insert("gt_boxes".into(), to_dyn(boxes_to_rows(&gts)));
        map.insert(
            "weights".into(),
            to_dyn(Array1::from_vec(rng.uniform_vec(n, 0.1, 1.0))),
        );
        if with_cotangents {
            map.insert("d_loss".into(), to_dyn(Array1::from_elem(n, 1.0)));
        }
        Ok(map)
    }
    /// A `nondifferentiable` case has a decoded prediction exactly at a kink (e.g. equal
    /// headings and centres with the ground truth); a perturbation of the codes moves the
    /// prediction off it. Its piece is checked by `tests/suite/iou3d_degeneracies.rs`.
    fn f32_model(
        &self,
        params: &serde_json::Value,
        inputs: &TensorMap,
        _results: &TensorMap,
    ) -> Result<Option<crate::float32::F32Judgement>> {
        let source = "float32 model";
        let x = Inputs::of(self, inputs, source)?;
        let p: IouLossParams = parse_params(params, source)?;
        let deltas = x.get::<Ix2>("deltas")?;
        let anchors = boxes_from_rows("anchors", x.get::<Ix2>("anchors")?.view())?;
        let gt = boxes_from_rows("gt_boxes", x.get::<Ix2>("gt_boxes")?.view())?;
        let w = x.get::<Ix1>("weights")?;
        let rows: Vec<[f64; 7]> = deltas
            .rows()
            .into_iter()
            .map(|r| core::array::from_fn(|k| r[k]))
            .collect();
        let d = match inputs.contains_key("d_loss") {
            true => Some(x.get::<Ix1>("d_loss")?.to_vec()),
            false => None,
        };
        let w = w.to_vec();
        Ok(Some(crate::iou_loss::f32_model::judge(
            &p,
            &rows,
            &anchors,
            &gt,
            &w,
            d.as_deref(),
        )))
    }
    fn reproducibility(&self) -> Reproducibility {
        Reproducibility {
            exempt_flags: &["nondifferentiable"],
            exact_inputs: &[],
        }
    }
}
