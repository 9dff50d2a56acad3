//! Registry adapter for [`crate::eval::decode`]: `decode-detections`.

use ndarray::{Array1, Array2, Ix2};

use crate::boxes::{boxes_from_rows, boxes_to_rows, Box3d};
use crate::eval::decode::{decode_detections, decode_detections_backward, DecodeParams};
use crate::float32::F32Judgement;
use crate::gradcheck::Tolerance;
use crate::profile::Profile;
use crate::registry::{parse_params, reject_unknown_inputs, ExampleSize, Op, OpInfo, TensorDoc};
use crate::rng::SeededRng;
use crate::tensor::{ensure_finite, take, to_dyn, TensorMap};
use crate::Result;

/// Tolerance for f64 candidates: Eq. S1's decoding (an `exp` per size) and one
/// `limit_period`; bins are exact.
pub const TOLERANCE: Tolerance = Tolerance::new(1e-13, 1e-13);

/// Gradient tolerance: Eq. S1's decode backward (products with `exp` of the codes) and
/// `s (1 − s)`.
pub const GRADIENT_TOLERANCE: Tolerance = Tolerance::new(1e-12, 1e-12);

/// The decoding in the registry.
pub struct DecodeDetectionsOp;

const TENSORS: &[TensorDoc] = &[
    TensorDoc::fixed_input(
        "anchors",
        "(N, 7) [x, y, z, dx, dy, dz, heading]",
        "anchor boxes (canonical form)",
    ),
    TensorDoc::input(
        "box_codes",
        "(N, 7)",
        "regression output t (Eq. S1 codes, the profile's frame)",
    ),
    TensorDoc::fixed_input("dir_logits", "(N, n_bins)", "direction classifier logits"),
    TensorDoc::input("cls_logits", "(N, C)", "class logits"),
    TensorDoc::cotangent("d_boxes", "(N, 7)", "seed gradient of boxes"),
    TensorDoc::cotangent("d_scores", "(N, C)", "seed gradient of scores"),
    TensorDoc::output("boxes", "(N, 7)", "decoded boxes, direction-fixed heading"),
    TensorDoc::output("dir_bins", "(N)", "argmax direction bin (ties: lowest)").integer(),
    TensorDoc::output("scores", "(N, C)", "sigmoid class scores"),
    TensorDoc::gradient(
        "d_box_codes",
        "(N, 7)",
        "dL/dbox_codes (Eq. S1 decode backward)",
    ),
    TensorDoc::gradient(
        "d_cls_logits",
        "(N, C)",
        "dL/dcls_logits = d_scores s (1 - s)",
    ),
];

fn params_of(params: &serde_json::Value, source: &str) -> Result<DecodeParams> {
    let p: DecodeParams = parse_params(params, source)?;
    p.validate()?;
    Ok(p)
}

/// Random anchors (car-sized, headings 0 and π/2 as upstream) with codes, direction
/// and class logits.
pub fn random_inputs(rng: &mut SeededRng, n: usize, classes: usize) -> TensorMap {
    let anchors: Vec<Box3d> = (0..n)
        .map(|i| {
            Box3d::from_array([
                rng.uniform(2.0, 59.6),
                rng.uniform(-30.0, 30.0),
                -1.0,
                3.9,
                1.6,
                1.56,
                if i % 2 == 0 { 0.0 } else { 1.57 },
            ])
        })
        .collect();
    let mut map = TensorMap::new();
    map.insert("anchors".into(), to_dyn(boxes_to_rows(&anchors)));
    let codes = Array2::from_shape_vec((n, 7), rng.uniform_vec(n * 7, -0.5, 0.5)).expect("shape");
    map.insert("box_codes".into(), to_dyn(codes));
    let dir = Array2::from_shape_vec((n, 2), rng.uniform_vec(n * 2, -3.0, 3.0)).expect("shape");
    map.insert("dir_logits".into(), to_dyn(dir));
    let cls = Array2::from_shape_vec((n, classes), rng.uniform_vec(n * classes, -6.0, 3.0))
        .expect("shape");
    map.insert("cls_logits".into(), to_dyn(cls));
    map
}

/// Random seed gradients `d_boxes (N, 7)` and `d_scores (N, C)` in [-1, 1].
pub fn add_cotangents(rng: &mut SeededRng, map: &mut TensorMap, n: usize, classes: usize) {
    let db = Array2::from_shape_vec((n, 7), rng.uniform_vec(n * 7, -1.0, 1.0)).expect("shape");
    let ds = Array2::from_shape_vec((n, classes), rng.uniform_vec(n * classes, -1.0, 1.0))
        .expect("shape");
    map.insert("d_boxes".into(), to_dyn(db));
    map.insert("d_scores".into(), to_dyn(ds));
}

impl Op for DecodeDetectionsOp {
    fn info(&self) -> OpInfo {
        OpInfo {
            name: "decode-detections",
            id: "decode_detections",
            equation: "supp. Sec. 1 (inference: Eq. S1 decoding, direction fix, sigmoid)",
            title: "decoded, direction-fixed boxes and class scores",
            spec_page: "spec/evaluation.md",
            module: "liga_ref::eval::decode",
            tensors: TENSORS,
        }
    }
    fn default_params(&self, profile: Profile) -> serde_json::Value {
        serde_json::to_value(DecodeParams::for_profile(profile)).expect("params serialize")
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
        let p = params_of(params, source)?;
        reject_unknown_inputs(self, inputs, source)?;
        let anchors = take::<Ix2>(inputs, "anchors", "(N, 7)", source)?;
        let codes = take::<Ix2>(inputs, "box_codes", "(N, 7)", source)?;
        let dir = take::<Ix2>(inputs, "dir_logits", "(N, n_bins)", source)?;
        let cls = take::<Ix2>(inputs, "cls_logits", "(N, C)", source)?;
        for (name, t) in [
            ("anchors", &anchors),
            ("box_codes", &codes),
            ("dir_logits", &dir),
            ("cls_logits", &cls),
        ] {
            ensure_finite(name, t)?;
        }
        let n = anchors.nrows();
        if codes.shape() != [n, 7] {
            return Err(crate::Error::shape(
                "box_codes",
                format!("(N, 7) with N = {n}"),
                codes.shape(),
            ));
        }
        if dir.shape() != [n, p.num_dir_bins] {
            return Err(crate::Error::shape(
                "dir_logits",
                format!("(N, n_bins) = ({n}, {})", p.num_dir_bins),
                dir.shape(),
            ));
        }
        if cls.nrows() != n || cls.ncols() == 0 {
            return Err(crate::Error::shape(
                "cls_logits",
                format!("(N, C) with N = {n}, C >= 1"),
                cls.shape(),
            ));
        }
        let a = boxes_from_rows("anchors", anchors.view())?;
        let dir_flat: Vec<f64> = dir.iter().copied().collect();
        let cls_flat: Vec<f64> = cls.iter().copied().collect();
        let d = decode_detections(&p, codes.view(), &a, &dir_flat, &cls_flat)?;
        let mut out = TensorMap::new();
        out.insert("boxes".into(), to_dyn(boxes_to_rows(&d.boxes)));
        out.insert(
            "dir_bins".into(),
            to_dyn(Array1::from_iter(d.dir_bins.iter().map(|&b| b as f64))),
        );
        if inputs.contains_key("d_boxes") || inputs.contains_key("d_scores") {
            let db = take::<Ix2>(inputs, "d_boxes", "(N, 7)", source)?;
            let ds = take::<Ix2>(inputs, "d_scores", "(N, C)", source)?;
            ensure_finite("d_boxes", &db)?;
            ensure_finite("d_scores", &ds)?;
            if db.shape() != [n, 7] {
                return Err(crate::Error::shape(
                    "d_boxes",
                    format!("(N, 7) with N = {n}"),
                    db.shape(),
                ));
            }
            if ds.shape() != cls.shape() {
                return Err(crate::Error::shape(
                    "d_scores",
                    format!("(N, C) = {:?}, like cls_logits", cls.shape()),
                    ds.shape(),
                ));
            }
            let ds_flat: Vec<f64> = ds.iter().copied().collect();
            let (d_codes, d_cls) =
                decode_detections_backward(&p, codes.view(), &a, &d.scores, db.view(), &ds_flat)?;
            out.insert("d_box_codes".into(), to_dyn(d_codes));
            out.insert(
                "d_cls_logits".into(),
                to_dyn(Array2::from_shape_vec(cls.raw_dim(), d_cls).expect("shape")),
            );
        }
        out.insert(
            "scores".into(),
            to_dyn(Array2::from_shape_vec(cls.raw_dim(), d.scores).expect("shape")),
        );
        Ok(out)
    }
    fn example_inputs(
        &self,
        params: &serde_json::Value,
        size: ExampleSize,
        seed: u64,
        with_cotangents: bool,
    ) -> Result<TensorMap> {
        params_of(params, "params")?;
        // Paper size: the 3D head's anchors, 2 rotations x 3 classes on a 200 x 176 BEV
        // grid (upstream's 288 x 304 / 2 would be similar).
        let n = match size {
            ExampleSize::Toy => 4,
            ExampleSize::Paper => 200 * 176 * 6,
        };
        let mut rng = SeededRng::new(seed);
        let mut map = random_inputs(&mut rng, n, 3);
        if with_cotangents {
            add_cotangents(&mut rng, &mut map, n, 3);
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
        let p = params_of(params, source)?;
        let anchors = take::<Ix2>(inputs, "anchors", "(N, 7)", source)?;
        let codes = take::<Ix2>(inputs, "box_codes", "(N, 7)", source)?;
        let dir = take::<Ix2>(inputs, "dir_logits", "(N, n_bins)", source)?;
        let cls = take::<Ix2>(inputs, "cls_logits", "(N, C)", source)?;
        let boxes = take::<Ix2>(results, "boxes", "(N, 7)", source)?;
        let a = boxes_from_rows("anchors", anchors.view())?;
        let cot = if inputs.contains_key("d_boxes") {
            Some((
                take::<Ix2>(inputs, "d_boxes", "(N, 7)", source)?,
                take::<Ix2>(inputs, "d_scores", "(N, C)", source)?,
            ))
        } else {
            None
        };
        Ok(Some(super::f32_model::judge(
            &p,
            codes.view(),
            &a,
            dir.view(),
            cls.view(),
            boxes.view(),
            cot.as_ref().map(|(b, s)| (b.view(), s.view())),
        )))
    }
    /// Cases flagged `bin_boundary` put decoded headings exactly on a jump of the
    /// direction fix (`theta_0 + k pi`), where a perturbation of a few ulps moves the
    /// heading by pi. The decision is a stated rule on the exact inputs (the lower end,
    /// `r = 0`; `spec/evaluation.md`), which an exact implementation reproduces; only the
    /// perturbation check skips these cases.
    fn reproducibility(&self) -> crate::registry::Reproducibility {
        crate::registry::Reproducibility {
            exempt_flags: &["bin_boundary"],
            exact_inputs: &[],
        }
    }
}
