//! Registry adapters for the rotated 3D IoU ([`crate::iou3d`]): `iou3d-pairwise` and
//! `iou3d-elementwise`.

use ndarray::{Array1, Ix1, Ix2};

use crate::boxes::{boxes_from_rows, boxes_to_rows, Box3d};
use crate::float32::F32Judgement;
use crate::gradcheck::Tolerance;
use crate::iou3d::f32_model;
use crate::iou3d::{
    iou_elementwise, iou_elementwise_backward, iou_pair, iou_pairwise, iou_pairwise_backward,
    Iou3dParams,
};
use crate::profile::Profile;
use crate::registry::{parse_params, reject_unknown_inputs, ExampleSize, Op, OpInfo, TensorDoc};
use crate::rng::SeededRng;
use crate::tensor::{take, to_dyn, TensorMap};
use crate::Result;

/// Tolerance for f64 candidates. The overlap of a careful f64 clipper agrees with this
/// one to ~1e-14 relative (parry agrees to 1e-12, tested); gradients at flagged
/// non-differentiable cases are a convention and may differ (filter them by flag).
pub const TOLERANCE: Tolerance = Tolerance::new(1e-12, 1e-10);

/// Gradient tolerance: sums of a few dozen products through the clipped polygon.
pub const GRADIENT_TOLERANCE: Tolerance = Tolerance::new(1e-11, 1e-9);

/// The pairwise IoU matrix in the registry.
pub struct Iou3dPairwiseOp;

/// The elementwise IoU in the registry.
pub struct Iou3dElementwiseOp;

const BOX_LAYOUT_N: &str = "(N, 7) [x, y, z, dx, dy, dz, heading], LiDAR frame, centred";
const BOX_LAYOUT_M: &str = "(M, 7) [x, y, z, dx, dy, dz, heading], LiDAR frame, centred";

/// A car-sized box in the detection range and another overlapping it in general.
pub fn random_overlapping_pair(rng: &mut SeededRng) -> (Box3d, Box3d) {
    let a = Box3d::from_array([
        rng.uniform(2.0, 59.6),
        rng.uniform(-30.4, 30.4),
        rng.uniform(-1.5, -0.5),
        rng.uniform(3.2, 4.7),
        rng.uniform(1.4, 1.9),
        rng.uniform(1.3, 1.8),
        rng.uniform(-core::f64::consts::PI, core::f64::consts::PI),
    ]);
    let b = Box3d::from_array([
        a.x + rng.uniform(-1.5, 1.5),
        a.y + rng.uniform(-1.0, 1.0),
        a.z + rng.uniform(-0.5, 0.5),
        a.dx * rng.uniform(0.8, 1.2),
        a.dy * rng.uniform(0.8, 1.2),
        a.dz * rng.uniform(0.8, 1.2),
        a.heading + rng.uniform(-0.6, 0.6),
    ]);
    (a, b)
}

/// `n` car-sized boxes (the first box of [`random_overlapping_pair`]) with centres uniform
/// in a square of side `side` metres at the origin, headings uniform in `[−π, π)`.
pub fn boxes_in_square(rng: &mut SeededRng, n: usize, side: f64) -> Vec<Box3d> {
    (0..n)
        .map(|_| {
            Box3d::from_array([
                rng.uniform(0.0, side),
                rng.uniform(0.0, side),
                rng.uniform(-1.5, -0.5),
                rng.uniform(3.2, 4.7),
                rng.uniform(1.4, 1.9),
                rng.uniform(1.3, 1.8),
                rng.uniform(-core::f64::consts::PI, core::f64::consts::PI),
            ])
        })
        .collect()
}

fn params_of(params: &serde_json::Value, source: &str) -> Result<Iou3dParams> {
    let p: Iou3dParams = parse_params(params, source)?;
    p.validate()?;
    Ok(p)
}

/// `boxes_a` (`BOX_LAYOUT_N`) and `boxes_b` (`layout_b`) of `inputs` as boxes.
fn box_inputs(
    inputs: &TensorMap,
    layout_b: &str,
    source: &str,
) -> Result<(Vec<Box3d>, Vec<Box3d>)> {
    let a = boxes_from_rows(
        "boxes_a",
        take::<Ix2>(inputs, "boxes_a", BOX_LAYOUT_N, source)?.view(),
    )?;
    let b = boxes_from_rows(
        "boxes_b",
        take::<Ix2>(inputs, "boxes_b", layout_b, source)?.view(),
    )?;
    Ok((a, b))
}

/// The tensors of [`Iou3dPairwiseOp`].
const IOU3D_PAIRWISE_TENSORS: &[TensorDoc] = &[
    TensorDoc::input("boxes_a", BOX_LAYOUT_N, "first boxes (canonical form)"),
    TensorDoc::input("boxes_b", BOX_LAYOUT_M, "second boxes (canonical form)"),
    TensorDoc::cotangent("d_iou", "(N, M)", "seed gradient of iou"),
    TensorDoc::output(
        "iou",
        "(N, M)",
        "IoU_3d(boxes_a[i], boxes_b[j]), rows over a",
    ),
    TensorDoc::gradient("d_boxes_a", "(N, 7)", "dL/dboxes_a (sum over j)"),
    TensorDoc::gradient("d_boxes_b", "(M, 7)", "dL/dboxes_b (sum over i)"),
];

/// The tensors of [`Iou3dElementwiseOp`].
const IOU3D_ELEMENTWISE_TENSORS: &[TensorDoc] = &[
    TensorDoc::input("boxes_a", BOX_LAYOUT_N, "first boxes (canonical form)"),
    TensorDoc::input("boxes_b", BOX_LAYOUT_N, "second boxes (canonical form)"),
    TensorDoc::cotangent("d_iou", "(N)", "seed gradient of iou"),
    TensorDoc::output("iou", "(N)", "IoU_3d(boxes_a[i], boxes_b[i])"),
    TensorDoc::output("bev_overlap", "(N)", "BEV intersection area, m^2"),
    TensorDoc::output("height_overlap", "(N)", "vertical overlap, m"),
    TensorDoc::output(
        "nondifferentiable",
        "(N)",
        "1 where the IoU is not differentiable (spec/iou3d.md), else 0",
    )
    .mask(),
    TensorDoc::gradient("d_boxes_a", "(N, 7)", "dL/dboxes_a"),
    TensorDoc::gradient("d_boxes_b", "(N, 7)", "dL/dboxes_b"),
];

impl Op for Iou3dPairwiseOp {
    fn info(&self) -> OpInfo {
        OpInfo {
            name: "iou3d-pairwise",
            id: "iou3d_pairwise",
            equation: "supp. Eq. S2 (IoU_3d)",
            title: "rotated 3D IoU, all pairs",
            spec_page: "spec/iou3d.md",
            module: "liga_ref::iou3d",
            tensors: IOU3D_PAIRWISE_TENSORS,
        }
    }
    fn default_params(&self, profile: Profile) -> serde_json::Value {
        serde_json::to_value(Iou3dParams::for_profile(profile)).expect("params serialize")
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
        let (a, b) = box_inputs(inputs, BOX_LAYOUT_M, source)?;
        let mut out = TensorMap::new();
        out.insert("iou".into(), to_dyn(iou_pairwise(&p, &a, &b)?));
        if inputs.contains_key("d_iou") {
            let d = take::<Ix2>(inputs, "d_iou", "(N, M)", source)?;
            let (da, db) = iou_pairwise_backward(&p, &a, &b, d.view())?;
            out.insert("d_boxes_a".into(), to_dyn(da));
            out.insert("d_boxes_b".into(), to_dyn(db));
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
        params_of(params, "params")?;
        // Toy: three overlapping pairs. Paper: the benchmark size of issues 6 and 14, a
        // 1000 x 1000 matrix of car-sized boxes in a 20 m square (a crowded scene: most
        // pairs are disjoint, about 6 % overlap).
        let mut rng = SeededRng::new(seed);
        let (a, b): (Vec<Box3d>, Vec<Box3d>) = match size {
            ExampleSize::Toy => (0..3).map(|_| random_overlapping_pair(&mut rng)).unzip(),
            ExampleSize::Paper => (
                boxes_in_square(&mut rng, 1000, 20.0),
                boxes_in_square(&mut rng, 1000, 20.0),
            ),
        };
        let n = a.len();
        let mut map = TensorMap::new();
        map.insert("boxes_a".into(), to_dyn(boxes_to_rows(&a)));
        map.insert("boxes_b".into(), to_dyn(boxes_to_rows(&b)));
        if with_cotangents {
            map.insert(
                "d_iou".into(),
                crate::tensor::from_flat(&[n, n], rng.uniform_vec(n * n, -1.0, 1.0))?,
            );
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
        let p = params_of(params, source)?;
        let (a, b) = box_inputs(inputs, BOX_LAYOUT_M, source)?;
        let d = match inputs.contains_key("d_iou") {
            true => Some(take::<Ix2>(inputs, "d_iou", "(N, M)", source)?),
            false => None,
        };
        let flat: Option<Vec<f64>> = d.map(|d| d.iter().copied().collect());
        Ok(Some(f32_model::judge_pairwise(&p, &a, &b, flat.as_deref())))
    }
}

impl Op for Iou3dElementwiseOp {
    fn info(&self) -> OpInfo {
        OpInfo {
            name: "iou3d-elementwise",
            id: "iou3d_elementwise",
            equation: "supp. Eq. S2 (IoU_3d)",
            title: "rotated 3D IoU, pair by pair",
            spec_page: "spec/iou3d.md",
            module: "liga_ref::iou3d",
            tensors: IOU3D_ELEMENTWISE_TENSORS,
        }
    }
    fn default_params(&self, profile: Profile) -> serde_json::Value {
        serde_json::to_value(Iou3dParams::for_profile(profile)).expect("params serialize")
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
        let (a, b) = box_inputs(inputs, BOX_LAYOUT_N, source)?;
        let iou = iou_elementwise(&p, &a, &b)?;
        let details: Vec<_> = a.iter().zip(&b).map(|(x, y)| iou_pair(&p, x, y)).collect();
        let mut out = TensorMap::new();
        out.insert("iou".into(), to_dyn(Array1::from_vec(iou)));
        out.insert(
            "bev_overlap".into(),
            to_dyn(
                details
                    .iter()
                    .map(|d| d.bev_overlap)
                    .collect::<Array1<f64>>(),
            ),
        );
        out.insert(
            "height_overlap".into(),
            to_dyn(
                details
                    .iter()
                    .map(|d| d.height_overlap)
                    .collect::<Array1<f64>>(),
            ),
        );
        out.insert(
            "nondifferentiable".into(),
            to_dyn(
                details
                    .iter()
                    .map(|d| if d.nondifferentiable { 1.0 } else { 0.0 })
                    .collect::<Array1<f64>>(),
            ),
        );
        if inputs.contains_key("d_iou") {
            let d = take::<Ix1>(inputs, "d_iou", "(N)", source)?;
            let (da, db) =
                iou_elementwise_backward(&p, &a, &b, d.as_slice().expect("standard layout"))?;
            out.insert("d_boxes_a".into(), to_dyn(da));
            out.insert("d_boxes_b".into(), to_dyn(db));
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
        params_of(params, "params")?;
        let n = match size {
            ExampleSize::Toy => 4,
            ExampleSize::Paper => 10_000,
        };
        let mut rng = SeededRng::new(seed);
        let (a, b): (Vec<Box3d>, Vec<Box3d>) =
            (0..n).map(|_| random_overlapping_pair(&mut rng)).unzip();
        let mut map = TensorMap::new();
        map.insert("boxes_a".into(), to_dyn(boxes_to_rows(&a)));
        map.insert("boxes_b".into(), to_dyn(boxes_to_rows(&b)));
        if with_cotangents {
            map.insert(
                "d_iou".into(),
                to_dyn(Array1::from_vec(rng.uniform_vec(n, -1.0, 1.0))),
            );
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
        let p = params_of(params, source)?;
        let (a, b) = box_inputs(inputs, BOX_LAYOUT_N, source)?;
        let d = match inputs.contains_key("d_iou") {
            true => Some(take::<Ix1>(inputs, "d_iou", "(N)", source)?),
            false => None,
        };
        let flat: Option<Vec<f64>> = d.map(|d| d.iter().copied().collect());
        Ok(Some(f32_model::judge_elementwise(
            &p,
            &a,
            &b,
            flat.as_deref(),
        )))
    }
}
