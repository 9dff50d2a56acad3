//! Registry adapters for supplementary Eq. S1 ([`crate::box_coder`]): `box-encode` and
//! `box-decode`.

use ndarray::{Array2, Ix2};

use crate::box_coder::{
    decode, decode_backward, encode, encode_backward, f32_model, BoxCoderParams,
};
use crate::boxes::{boxes_from_rows, boxes_to_rows, Box3d};
use crate::float32::F32Judgement;
use crate::gradcheck::Tolerance;
use crate::profile::Profile;
use crate::registry::{parse_params, ExampleSize, Inputs, Op, OpInfo, Reproducibility, TensorDoc};
use crate::rng::SeededRng;
use crate::tensor::{to_dyn, TensorMap};
use crate::Result;

/// Tolerance for f64 candidates: each code is one subtraction and one division (or a
/// log of a ratio), each box one multiply-add (or an exp times a size); a different
/// evaluation order moves a few ulp.
pub const TOLERANCE: Tolerance = Tolerance::new(1e-13, 1e-12);

/// Eq. S1, encoding, in the registry.
pub struct BoxEncodeOp;

/// Eq. S1, decoding, in the registry.
pub struct BoxDecodeOp;

/// Car-sized anchors and ground truth near them in the detection range (LiDAR frame,
/// x in [2, 59.6], y in [-30.4, 30.4]); anchors at 0 or 1.57 rad as upstream.
pub fn random_anchor_and_box(rng: &mut SeededRng) -> (Box3d, Box3d) {
    let a = Box3d::from_array([
        rng.uniform(2.0, 59.6),
        rng.uniform(-30.4, 30.4),
        -1.78 + 1.56 / 2.0,
        3.9,
        1.6,
        1.56,
        if rng.uniform01() < 0.5 { 0.0 } else { 1.57 },
    ]);
    let g = Box3d::from_array([
        a.x + rng.uniform(-1.0, 1.0),
        a.y + rng.uniform(-1.0, 1.0),
        a.z + rng.uniform(-0.3, 0.3),
        a.dx * rng.uniform(0.8, 1.2),
        a.dy * rng.uniform(0.8, 1.2),
        a.dz * rng.uniform(0.8, 1.2),
        a.heading + rng.uniform(-0.8, 0.8),
    ]);
    (a, g)
}

fn example_sizes(size: ExampleSize) -> usize {
    match size {
        ExampleSize::Toy => 4,
        // The number of positive anchors in a KITTI batch is of the order of 10^3-10^4;
        // the benchmark size.
        ExampleSize::Paper => 10_000,
    }
}

fn rows(t: Array2<f64>) -> ndarray::ArrayD<f64> {
    to_dyn(t)
}

const BOX_LAYOUT: &str = "(N, 7) [x, y, z, dx, dy, dz, heading], LiDAR frame, centred";

/// The tensors of [`BoxEncodeOp`].
const BOX_ENCODE_TENSORS: &[TensorDoc] = &[
    TensorDoc::input(
        "boxes",
        BOX_LAYOUT,
        "ground-truth boxes xi_g (canonical form)",
    ),
    TensorDoc::fixed_input("anchors", BOX_LAYOUT, "anchors xi_a, one per box"),
    TensorDoc::cotangent("d_codes", "(N, 7)", "seed gradient of codes"),
    TensorDoc::output(
        "codes",
        "(N, 7)",
        "regression targets; order per params.frame (spec/box_coder.md)",
    ),
    TensorDoc::gradient("d_boxes", "(N, 7)", "dL/dboxes"),
];

impl Op for BoxEncodeOp {
    fn info(&self) -> OpInfo {
        OpInfo {
            name: "box-encode",
            id: "box_encode",
            equation: "supp. Eq. S1",
            title: "box encoding against anchors",
            spec_page: "spec/box_coder.md",
            module: "liga_ref::box_coder",
            tensors: BOX_ENCODE_TENSORS,
        }
    }
    fn default_params(&self, profile: Profile) -> serde_json::Value {
        serde_json::to_value(BoxCoderParams::for_profile(profile)).expect("params serialize")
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
        let p: BoxCoderParams = parse_params(params, source)?;
        let x = Inputs::of(self, inputs, source)?;
        let boxes = boxes_from_rows("boxes", x.get::<Ix2>("boxes")?.view())?;
        let anchors = boxes_from_rows("anchors", x.get::<Ix2>("anchors")?.view())?;
        let mut out = TensorMap::new();
        out.insert("codes".into(), rows(encode(&p, &boxes, &anchors)?));
        if inputs.contains_key("d_codes") {
            let d = x.get::<Ix2>("d_codes")?;
            out.insert(
                "d_boxes".into(),
                rows(encode_backward(&p, &boxes, &anchors, d.view())?),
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
        let p: BoxCoderParams = parse_params(params, "params")?;
        p.validate()?;
        let n = example_sizes(size);
        let mut rng = SeededRng::new(seed);
        let (anchors, boxes): (Vec<Box3d>, Vec<Box3d>) =
            (0..n).map(|_| random_anchor_and_box(&mut rng)).unzip();
        let mut map = TensorMap::new();
        map.insert("boxes".into(), rows(boxes_to_rows(&boxes)));
        map.insert("anchors".into(), rows(boxes_to_rows(&anchors)));
        if with_cotangents {
            map.insert(
                "d_codes".into(),
                crate::tensor::from_flat(&[n, 7], rng.uniform_vec(n * 7, -1.0, 1.0))?,
            );
        }
        Ok(map)
    }
    /// The float32 model (`spec/box_coder.md`, "Float32 error model";
    /// [`crate::box_coder::f32_model::judge_encode`]): per-code bounds from the rounded
    /// boxes and anchors; the angle wrap within float32 error of its jump at `±π` exempts
    /// that angle code, a size within float32 error of the floor its `d_boxes` element.
    fn f32_model(
        &self,
        params: &serde_json::Value,
        inputs: &TensorMap,
        _results: &TensorMap,
    ) -> Result<Option<F32Judgement>> {
        let source = "float32 model";
        let x = Inputs::of(self, inputs, source)?;
        let p: BoxCoderParams = parse_params(params, source)?;
        let boxes = boxes_from_rows("boxes", x.get::<Ix2>("boxes")?.view())?;
        let anchors = boxes_from_rows("anchors", x.get::<Ix2>("anchors")?.view())?;
        let d = if inputs.contains_key("d_codes") {
            Some(x.get::<Ix2>("d_codes")?)
        } else {
            None
        };
        Ok(Some(f32_model::judge_encode(
            &p,
            &boxes,
            &anchors,
            d.as_ref().map(|d| d.view()),
        )))
    }
    /// `angle_wrap_boundary` cases put a heading difference exactly on the wrap at ±π.
    fn reproducibility(&self) -> Reproducibility {
        Reproducibility {
            exempt_flags: &["angle_wrap_boundary"],
            exact_inputs: &[],
        }
    }
}

/// The tensors of [`BoxDecodeOp`].
const BOX_DECODE_TENSORS: &[TensorDoc] = &[
    TensorDoc::input(
        "codes",
        "(N, 7)",
        "regression predictions delta_p; order per params.frame",
    ),
    TensorDoc::fixed_input("anchors", BOX_LAYOUT, "anchors xi_a, one per code"),
    TensorDoc::cotangent("d_boxes", "(N, 7)", "seed gradient of boxes"),
    TensorDoc::output("boxes", BOX_LAYOUT, "decoded boxes (canonical form)"),
    TensorDoc::gradient("d_codes", "(N, 7)", "dL/dcodes"),
];

impl Op for BoxDecodeOp {
    fn info(&self) -> OpInfo {
        OpInfo {
            name: "box-decode",
            id: "box_decode",
            equation: "supp. Eq. S1 (inverse)",
            title: "box decoding against anchors",
            spec_page: "spec/box_coder.md",
            module: "liga_ref::box_coder",
            tensors: BOX_DECODE_TENSORS,
        }
    }
    fn default_params(&self, profile: Profile) -> serde_json::Value {
        serde_json::to_value(BoxCoderParams::for_profile(profile)).expect("params serialize")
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
        let p: BoxCoderParams = parse_params(params, source)?;
        let x = Inputs::of(self, inputs, source)?;
        let codes = x.get::<Ix2>("codes")?;
        let anchors = boxes_from_rows("anchors", x.get::<Ix2>("anchors")?.view())?;
        let mut out = TensorMap::new();
        out.insert(
            "boxes".into(),
            rows(boxes_to_rows(&decode(&p, codes.view(), &anchors)?)),
        );
        if inputs.contains_key("d_boxes") {
            let d = x.get::<Ix2>("d_boxes")?;
            out.insert(
                "d_codes".into(),
                rows(decode_backward(&p, codes.view(), &anchors, d.view())?),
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
        let p: BoxCoderParams = parse_params(params, "params")?;
        p.validate()?;
        let n = example_sizes(size);
        let mut rng = SeededRng::new(seed);
        let (anchors, boxes): (Vec<Box3d>, Vec<Box3d>) =
            (0..n).map(|_| random_anchor_and_box(&mut rng)).unzip();
        let mut map = TensorMap::new();
        map.insert("codes".into(), rows(encode(&p, &boxes, &anchors)?));
        map.insert("anchors".into(), rows(boxes_to_rows(&anchors)));
        if with_cotangents {
            map.insert(
                "d_boxes".into(),
                crate::tensor::from_flat(&[n, 7], rng.uniform_vec(n * 7, -1.0, 1.0))?,
            );
        }
        Ok(map)
    }
    /// The float32 model (`spec/box_coder.md`, "Float32 error model";
    /// [`crate::box_coder::f32_model::judge_decode`]): per-element bounds from the
    /// rounded codes and anchors; no decisions (decoding never wraps), except that a
    /// decoded size above the float32 range is exempt.
    fn f32_model(
        &self,
        params: &serde_json::Value,
        inputs: &TensorMap,
        _results: &TensorMap,
    ) -> Result<Option<F32Judgement>> {
        let source = "float32 model";
        let x = Inputs::of(self, inputs, source)?;
        let p: BoxCoderParams = parse_params(params, source)?;
        let codes = x.get::<Ix2>("codes")?;
        let anchors = boxes_from_rows("anchors", x.get::<Ix2>("anchors")?.view())?;
        let d = if inputs.contains_key("d_boxes") {
            Some(x.get::<Ix2>("d_boxes")?)
        } else {
            None
        };
        Ok(Some(f32_model::judge_decode(
            &p,
            codes.view(),
            &anchors,
            d.as_ref().map(|d| d.view()),
        )))
    }
}
