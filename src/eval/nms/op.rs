//! Registry adapter for [`crate::eval::nms`]: `nms-bev`.

use ndarray::{Array1, Array2, Ix1, Ix2};

use crate::boxes::{boxes_from_rows, boxes_to_rows, Box3d};
use crate::eval::nms::{nms_bev, NmsParams};
use crate::gradcheck::Tolerance;
use crate::profile::Profile;
use crate::registry::{parse_params, reject_unknown_inputs, ExampleSize, Op, OpInfo, TensorDoc};
use crate::rng::SeededRng;
use crate::tensor::{ensure_finite, take, to_dyn, TensorMap};
use crate::Result;

/// Tolerance: the outputs are indices, labels and copied scores, exact.
pub const TOLERANCE: Tolerance = Tolerance::new(0.0, 0.0);

/// The NMS in the registry.
pub struct NmsBevOp;

const TENSORS: &[TensorDoc] = &[
    TensorDoc::fixed_input(
        "boxes",
        "(N, 7) [x, y, z, dx, dy, dz, heading]",
        "candidate boxes (canonical form)",
    ),
    TensorDoc::fixed_input("scores", "(N, C)", "class scores"),
    TensorDoc::output(
        "kept_index",
        "(K)",
        "input index of each kept box, in output order",
    )
    .integer(),
    TensorDoc::output("kept_label", "(K)", "its class label 1..C").integer(),
    TensorDoc::output("kept_score", "(K)", "its score for that class"),
];

fn params_of(params: &serde_json::Value, source: &str) -> Result<NmsParams> {
    let p: NmsParams = parse_params(params, source)?;
    p.validate()?;
    Ok(p)
}

/// `n` car-sized boxes in clusters of about 8 around random centres (so that many
/// overlap) with random scores for `classes` classes.
pub fn clustered_boxes(rng: &mut SeededRng, n: usize, classes: usize) -> (Vec<Box3d>, Vec<f64>) {
    let mut boxes = Vec::with_capacity(n);
    let mut centre = (0.0, 0.0);
    for i in 0..n {
        if i % 8 == 0 {
            centre = (rng.uniform(2.0, 59.6), rng.uniform(-30.0, 30.0));
        }
        boxes.push(Box3d::from_array([
            centre.0 + rng.uniform(-1.5, 1.5),
            centre.1 + rng.uniform(-1.0, 1.0),
            rng.uniform(-1.2, -0.8),
            rng.uniform(3.4, 4.4),
            rng.uniform(1.5, 1.8),
            rng.uniform(1.4, 1.7),
            rng.uniform(-core::f64::consts::PI, core::f64::consts::PI),
        ]));
    }
    let scores = rng.uniform_vec(n * classes, 0.0, 1.0);
    (boxes, scores)
}

impl Op for NmsBevOp {
    fn info(&self) -> OpInfo {
        OpInfo {
            name: "nms-bev",
            id: "nms_bev",
            equation: "supp. Sec. 1 (inference: rotated BEV NMS per class)",
            title: "per-class greedy NMS by exact rotated BEV IoU",
            spec_page: "spec/evaluation.md",
            module: "liga_ref::eval::nms",
            tensors: TENSORS,
        }
    }
    fn default_params(&self, profile: Profile) -> serde_json::Value {
        serde_json::to_value(NmsParams::for_profile(profile)).expect("params serialize")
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
        let p = params_of(params, source)?;
        reject_unknown_inputs(self, inputs, source)?;
        let rows = take::<Ix2>(inputs, "boxes", "(N, 7)", source)?;
        let scores = take::<Ix2>(inputs, "scores", "(N, C)", source)?;
        ensure_finite("boxes", &rows)?;
        ensure_finite("scores", &scores)?;
        if scores.nrows() != rows.nrows() || scores.ncols() == 0 {
            return Err(crate::Error::shape(
                "scores",
                format!("(N, C) with N = {} and C >= 1", rows.nrows()),
                scores.shape(),
            ));
        }
        let boxes = boxes_from_rows("boxes", rows.view())?;
        let flat: Vec<f64> = scores.iter().copied().collect();
        let kept = nms_bev(&p, &boxes, &flat, scores.ncols())?;
        let mut out = TensorMap::new();
        out.insert(
            "kept_index".into(),
            to_dyn(Array1::from_iter(kept.iter().map(|k| k.index as f64))),
        );
        out.insert(
            "kept_label".into(),
            to_dyn(Array1::from_iter(kept.iter().map(|k| k.label as f64))),
        );
        out.insert(
            "kept_score".into(),
            to_dyn(Array1::from_iter(kept.iter().map(|k| k.score))),
        );
        Ok(out)
    }
    fn example_inputs(
        &self,
        params: &serde_json::Value,
        size: ExampleSize,
        seed: u64,
        _with_cotangents: bool,
    ) -> Result<TensorMap> {
        params_of(params, "params")?;
        // Paper size: the benchmark, 4096 candidates per class (3 classes).
        let n = match size {
            ExampleSize::Toy => 12,
            ExampleSize::Paper => 4096,
        };
        let (boxes, scores) = clustered_boxes(&mut SeededRng::new(seed), n, 3);
        let mut map = TensorMap::new();
        map.insert("boxes".into(), to_dyn(boxes_to_rows(&boxes)));
        map.insert(
            "scores".into(),
            to_dyn(Array2::from_shape_vec((n, 3), scores).expect("shape")),
        );
        Ok(map)
    }
    fn f32_model(
        &self,
        params: &serde_json::Value,
        inputs: &TensorMap,
        results: &TensorMap,
    ) -> Result<Option<crate::float32::F32Judgement>> {
        let source = "float32 model";
        let p = params_of(params, source)?;
        let rows = take::<Ix2>(inputs, "boxes", "(N, 7)", source)?;
        let scores = take::<Ix2>(inputs, "scores", "(N, C)", source)?;
        let boxes = boxes_from_rows("boxes", rows.view())?;
        let flat: Vec<f64> = scores.iter().copied().collect();
        let kept = take::<Ix1>(results, "kept_score", "(K)", source)?;
        let kept: Vec<f64> = kept.iter().copied().collect();
        Ok(Some(crate::eval::nms::f32_model::judge(
            &p,
            &boxes,
            &flat,
            scores.ncols(),
            &kept,
        )))
    }
    /// NMS only compares and copies its inputs: its outputs are selected rows of
    /// `boxes` and `scores`, which an implementation in any order reproduces exactly
    /// (tolerance 0), and its decisions (score threshold, IoU threshold, order of equal
    /// scores) are stated rules decided on these exact inputs. Perturbing them would only
    /// move the copies and the at-threshold cases, so neither is perturbed; the BEV
    /// overlaps behind the decisions are checked by the `iou3d` cases.
    fn reproducibility(&self) -> crate::registry::Reproducibility {
        crate::registry::Reproducibility {
            exempt_flags: &[],
            exact_inputs: &["boxes", "scores"],
        }
    }
}
