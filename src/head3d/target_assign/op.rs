//! Registry adapter for the target assignment ([`crate::head3d::target_assign`]).

use ndarray::{Array2, Array3, Ix2, Ix3, Ix5};

use crate::float32::F32Judgement;
use crate::gradcheck::Tolerance;
use crate::head3d::anchors::{anchors_from_tensor, generate, AnchorParams};
use crate::head3d::target_assign::{assign, gt_from_tensors, TargetAssignParams};
use crate::profile::Profile;
use crate::registry::{parse_params, ExampleSize, Inputs, Op, OpInfo, TensorDoc};
use crate::rng::SeededRng;
use crate::tensor::{to_dyn, TensorMap};
use crate::Result;

/// The assignment in the registry.
pub struct TargetAssignOp;

/// Labels, indices and flags are exact; IoUs and targets are f64 formulas of the inputs.
pub const TOLERANCE: Tolerance = Tolerance::new(1e-13, 1e-12);

const ANCHOR_LAYOUT: &str = "(n_y, n_x, C, R, 7) [x, y, z, dx, dy, dz, heading]";

const TENSORS: &[TensorDoc] = &[
    TensorDoc::fixed_input("anchors", ANCHOR_LAYOUT, "the anchor set (op `anchors`)"),
    TensorDoc::fixed_input(
        "gt_boxes",
        "(B, M, 7)",
        "ground-truth boxes, canonical; padding rows all zero",
    ),
    TensorDoc::fixed_input(
        "gt_classes",
        "(B, M)",
        "class id 1..=C per row, 0 = padding",
    )
    .integer(),
    TensorDoc::output("labels", "(B, A)", "-1 ignored, 0 negative, 1..=C positive").integer(),
    TensorDoc::output(
        "gt_index",
        "(B, A)",
        "row of gt_boxes[b] matched by a positive anchor, -1 elsewhere",
    )
    .integer(),
    TensorDoc::output(
        "box_targets",
        "(B, A, 7)",
        "encode(gt, anchor) for positives, 0 elsewhere",
    ),
    TensorDoc::output(
        "max_iou",
        "(B, A)",
        "the anchor's best BEV IoU with a box of its class",
    ),
    TensorDoc::output("forced", "(B, A)", "1 where the anchor is a forced match").mask(),
];

impl Op for TargetAssignOp {
    fn info(&self) -> OpInfo {
        OpInfo {
            name: "target-assign",
            id: "target_assign",
            equation: "supp. Sec. 1",
            title:
                "anchor labels, matched boxes and encoded targets (IoU thresholds, forced matches)",
            spec_page: "spec/detection_head.md",
            module: "liga_ref::target_assign",
            tensors: TENSORS,
        }
    }
    fn default_params(&self, profile: Profile) -> serde_json::Value {
        serde_json::to_value(TargetAssignParams::for_profile(profile)).expect("params serialize")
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
        let a = self.model_inputs(params, inputs, source)?.assignment;
        let mut out = TensorMap::new();
        out.insert("labels".into(), to_dyn(a.labels));
        out.insert("gt_index".into(), to_dyn(a.gt_index));
        out.insert("box_targets".into(), to_dyn(a.box_targets));
        out.insert("max_iou".into(), to_dyn(a.max_iou));
        out.insert("forced".into(), to_dyn(a.forced));
        Ok(out)
    }
    fn example_inputs(
        &self,
        params: &serde_json::Value,
        size: ExampleSize,
        seed: u64,
        _with_cotangents: bool,
    ) -> Result<TensorMap> {
        let p: TargetAssignParams = parse_params(params, "params")?;
        let mut ap = AnchorParams::for_profile(p.profile);
        let count = match size {
            // A 12 m × 12 m patch at 1.5 m cells: 8 × 8 × 3 × 2 = 384 anchors, 3 boxes.
            ExampleSize::Toy => {
                ap.range = [2.0, -6.0, -3.0, 14.0, 6.0, 1.0];
                ap.grid = [8, 8];
                3
            }
            // The profile's own grid (300 × 288 or 304 × 288) and 40 boxes.
            ExampleSize::Paper => 40,
        };
        let anchors = generate(&ap)?;
        let mut rng = SeededRng::new(seed);
        let (boxes, classes) = random_gt(&mut rng, 1, count, &ap.range);
        let mut map = TensorMap::new();
        map.insert("anchors".into(), to_dyn(anchors));
        map.insert("gt_boxes".into(), to_dyn(boxes));
        map.insert("gt_classes".into(), to_dyn(classes));
        Ok(map)
    }
    fn f32_model(
        &self,
        params: &serde_json::Value,
        inputs: &TensorMap,
        _results: &TensorMap,
    ) -> Result<Option<F32Judgement>> {
        let c = self.model_inputs(params, inputs, "float32 model")?;
        Ok(Some(crate::head3d::target_assign::f32_model::judge(
            &c.params,
            &c.anchors,
            c.n_class,
            c.n_rot,
            &c.gt,
            &c.assignment,
        )))
    }
    fn has_f64_model(&self) -> bool {
        true
    }
    fn f64_model(
        &self,
        params: &serde_json::Value,
        inputs: &TensorMap,
        _results: &TensorMap,
    ) -> Result<Option<F32Judgement>> {
        let c = self.model_inputs(params, inputs, "f64 model")?;
        Ok(Some(crate::head3d::target_assign::f32_model::judge_in(
            crate::float32::Arithmetic::F64,
            &c.params,
            &c.anchors,
            c.n_class,
            c.n_rot,
            &c.gt,
            &c.assignment,
        )))
    }
    /// `tie_forced` cases put an IoU tie that forces a match: an exact decision that a perturbation of the inputs moves
    /// (`spec/fixtures.md`, "Reproducibility"; added by issue 14).
    fn reproducibility(&self) -> crate::registry::Reproducibility {
        crate::registry::Reproducibility {
            exempt_flags: &["tie_forced"],
            exact_inputs: &[],
        }
    }
}

/// What `run` and the float32 and f64 models of [`TargetAssignOp`] read: the case's
/// inputs through the table and the oracle's assignment of them.
struct ModelInputs {
    params: TargetAssignParams,
    anchors: Vec<crate::boxes::Box3d>,
    n_class: usize,
    n_rot: usize,
    gt: Vec<Vec<crate::head3d::target_assign::GtBox>>,
    assignment: crate::head3d::target_assign::Assignment,
}

impl TargetAssignOp {
    fn model_inputs(
        &self,
        params: &serde_json::Value,
        inputs: &TensorMap,
        source: &str,
    ) -> Result<ModelInputs> {
        let p: TargetAssignParams = parse_params(params, source)?;
        let x = Inputs::of(self, inputs, source)?;
        let anchors = x.get::<Ix5>("anchors")?;
        let gt_boxes = x.get::<Ix3>("gt_boxes")?;
        let gt_classes = x.get::<Ix2>("gt_classes")?;
        let (flat, n_class, n_rot) = anchors_from_tensor(anchors.view())?;
        let gt = gt_from_tensors(gt_boxes.view(), gt_classes.view(), n_class)?;
        let assignment = assign(&p, &flat, n_class, n_rot, &gt)?;
        Ok(ModelInputs {
            params: p,
            anchors: flat,
            n_class,
            n_rot,
            gt,
            assignment,
        })
    }
}

/// `count` boxes per sample (`n` samples): classes cycling Car, Pedestrian, Cyclist,
/// KITTI-like sizes (±15 %), centres inside `range` (1 m from its edges), bottoms near the
/// anchors' and any heading in `[−π, π)`.
pub fn random_gt(
    rng: &mut SeededRng,
    n: usize,
    count: usize,
    range: &[f64; 6],
) -> (Array3<f64>, Array2<f64>) {
    let mut boxes = Array3::zeros((n, count, 7));
    let mut classes = Array2::zeros((n, count));
    let sizes = [[3.9, 1.6, 1.56], [0.8, 0.6, 1.73], [1.76, 0.6, 1.73]];
    let z = [-1.0, 0.265, 0.265];
    for b in 0..n {
        for m in 0..count {
            let c = m % 3;
            let row = [
                rng.uniform(range[0] + 1.0, range[3] - 1.0),
                rng.uniform(range[1] + 1.0, range[4] - 1.0),
                z[c] + rng.uniform(-0.2, 0.2),
                sizes[c][0] * rng.uniform(0.85, 1.15),
                sizes[c][1] * rng.uniform(0.85, 1.15),
                sizes[c][2] * rng.uniform(0.85, 1.15),
                rng.uniform(-core::f64::consts::PI, core::f64::consts::PI),
            ];
            for (k, v) in row.into_iter().enumerate() {
                boxes[[b, m, k]] = v;
            }
            classes[[b, m]] = (c + 1) as f64;
        }
    }
    (boxes, classes)
}
