//! Registry adapters of the 2D head (paper Sec. 3.3): `targets-2d`, `anchors-2d`,
//! `assign-2d`, `loss-2d` ([`crate::head2d`]).

use nalgebra::Matrix3x4;
use ndarray::{Array0, Array1, Array2, Array3, ArrayBase, ArrayView1, Data, Ix0, Ix1, Ix2, Ix3};

use crate::boxes::{boxes_from_rows, boxes_to_rows, Box3d};
use crate::float32::F32Judgement;
use crate::gradcheck::Tolerance;
use crate::head2d::anchors::{generate, AnchorParams, Box2d};
use crate::head2d::assign::{assign, AssignParams};
use crate::head2d::f32_model;
use crate::head2d::loss::{backward, forward, Loss2dCotangents, Loss2dInputs, Loss2dParams};
use crate::head2d::targets::{targets, TargetParams};
use crate::profile::Profile;
use crate::registry::{parse_params, result, ExampleSize, Inputs, Op, OpInfo, TensorDoc};
use crate::rng::SeededRng;
use crate::tensor::{ensure_finite, to_dyn, views_of, TensorMap, TensorSource, TensorViews};
use crate::{Error, Result};

/// Output tolerance of the 2D head's fixtures (f64 candidates): sums of a few thousand
/// terms in another order differ by far less.
pub const TOLERANCE: Tolerance = Tolerance::new(1e-12, 1e-10);
/// Gradient tolerance.
pub const GRADIENT_TOLERANCE: Tolerance = Tolerance::new(1e-12, 1e-9);

const SPEC: &str = "spec/head2d.md";
const BOX_LAYOUT: &str = "(M, 7) [x, y, z, dx, dy, dz, heading], LiDAR frame, centred";

/// A KITTI-like left projection `P2` for a 1242 × 375 frame cropped to its bottom 320
/// rows (row 1 minus 55 × row 2), used by the example inputs.
pub fn example_projection() -> Matrix3x4<f64> {
    let (fx, cx, cy, tx, ty, tz) = (
        721.5377,
        609.5593,
        172.854,
        44.85728,
        0.2163791,
        0.002745884,
    );
    Matrix3x4::new(
        fx,
        0.0,
        cx,
        tx, //
        0.0,
        fx,
        cy - 55.0,
        ty - 55.0 * tz, //
        0.0,
        0.0,
        1.0,
        tz,
    )
}

/// Reads boxes, one `[x1, y1, x2, y2]` row each (an op's tables state the layout; its
/// inputs are checked against them before they get here).
pub fn boxes_2d<S: Data<Elem = f64>>(name: &str, t: &ArrayBase<S, Ix2>) -> Result<Vec<Box2d>> {
    ensure_finite(name, t)?;
    if t.ncols() != 4 {
        return Err(Error::shape(
            name,
            "4 columns [x1, y1, x2, y2] per box",
            t.shape(),
        ));
    }
    Ok(t.rows()
        .into_iter()
        .map(|r| [r[0], r[1], r[2], r[3]])
        .collect())
}

/// Writes `(N, 4)` boxes.
pub fn boxes_2d_to_array(b: &[Box2d]) -> Array2<f64> {
    Array2::from_shape_fn((b.len(), 4), |(i, j)| b[i][j])
}

/// An integer stored as f64 (labels, indices): finite, integral, in `[lo, hi)`.
pub fn index_value(name: &str, i: usize, v: f64, lo: i64, hi: i64) -> Result<i64> {
    if !(v.is_finite() && v == v.floor() && v >= lo as f64 && v < hi as f64) {
        return Err(Error::param(
            format!("{name}[{i}]"),
            format!("expected an integer in {lo}..{hi}, got {v}"),
        ));
    }
    Ok(v as i64)
}

/// The elements of an integer-valued vector (labels, indices, counts held as f64), each
/// checked by [`index_value`] to lie in `[lo, hi)`.
fn integers(name: &str, t: &ArrayView1<f64>, lo: i64, hi: i64) -> Result<Vec<i64>> {
    t.iter()
        .enumerate()
        .map(|(i, &v)| index_value(name, i, v, lo, hi))
        .collect()
}

fn scalar(v: f64) -> ndarray::ArrayD<f64> {
    to_dyn(Array0::from_elem((), v))
}

fn vector(v: Vec<f64>) -> ndarray::ArrayD<f64> {
    to_dyn(Array1::from_vec(v))
}

// ---------------------------------------------------------------- targets-2d

/// `targets-2d` in the registry.
pub struct Targets2dOp;

const TARGETS_TENSORS: &[TensorDoc] = &[
    TensorDoc::fixed_input("gt_boxes", BOX_LAYOUT, "3D ground truth"),
    TensorDoc::fixed_input(
        "projection",
        "(3, 4)",
        "camera projection P (KITTI P2 of the cropped image)",
    ),
    TensorDoc::output(
        "boxes_2d",
        "(M, 4) [x1, y1, x2, y2]",
        "projected extent, clipped to [0, W-1] x [0, H-1]",
    ),
    TensorDoc::output(
        "centers_2d",
        "(M, 2) [u, v]",
        "projected 3D centre, not clipped",
    ),
    TensorDoc::output(
        "degenerate",
        "(M)",
        "1 if the clipped box has zero width or height (outside the image)",
    )
    .mask(),
];

impl Op for Targets2dOp {
    fn info(&self) -> OpInfo {
        OpInfo {
            name: "targets-2d",
            id: "targets_2d",
            equation: "Sec. 3.3",
            title: "2D targets: projected 3D box extent and 3D centre",
            spec_page: SPEC,
            module: "liga_ref::head2d::targets",
            tensors: TARGETS_TENSORS,
        }
    }
    fn default_params(&self, profile: Profile) -> serde_json::Value {
        serde_json::to_value(TargetParams::for_profile(profile)).expect("params serialize")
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
        let p: TargetParams = parse_params(params, source)?;
        let x = Inputs::of(self, inputs, source)?;
        let boxes = boxes_from_rows("gt_boxes", x.get::<Ix2>("gt_boxes")?)?;
        let proj = x.get::<Ix2>("projection")?;
        let m = Matrix3x4::from_fn(|r, c| proj[[r, c]]);
        let t = targets(&p, &m, &boxes)?;
        let mut out = TensorMap::new();
        out.insert(
            "boxes_2d".into(),
            to_dyn(boxes_2d_to_array(
                &t.iter().map(|x| x.bbox).collect::<Vec<_>>(),
            )),
        );
        out.insert(
            "centers_2d".into(),
            to_dyn(Array2::from_shape_fn((t.len(), 2), |(i, j)| t[i].center[j])),
        );
        out.insert(
            "degenerate".into(),
            vector(
                t.iter()
                    .map(|x| if x.degenerate { 1.0 } else { 0.0 })
                    .collect(),
            ),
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
        let p: TargetParams = parse_params(params, "params")?;
        p.validate()?;
        let m = match size {
            ExampleSize::Toy => 3,
            ExampleSize::Paper => 20,
        };
        let mut rng = SeededRng::new(seed);
        let boxes: Vec<Box3d> = (0..m).map(|_| random_car(&mut rng)).collect();
        let mut map = TensorMap::new();
        map.insert("gt_boxes".into(), to_dyn(boxes_to_rows(&boxes)));
        map.insert(
            "projection".into(),
            projection_tensor(&example_projection()),
        );
        Ok(map)
    }
    fn f32_model(
        &self,
        params: &serde_json::Value,
        inputs: &TensorMap,
        _results: &TensorMap,
    ) -> Result<Option<F32Judgement>> {
        let source = "float32 model";
        let p: TargetParams = parse_params(params, source)?;
        let x = Inputs::of(self, inputs, source)?;
        let rows = x.get::<Ix2>("gt_boxes")?;
        let proj = x.get::<Ix2>("projection")?;
        let boxes: Vec<[f64; 7]> = rows
            .rows()
            .into_iter()
            .map(|r| std::array::from_fn(|k| r[k]))
            .collect();
        let pm: [[f64; 4]; 3] = std::array::from_fn(|r| std::array::from_fn(|c| proj[[r, c]]));
        Ok(Some(f32_model::judge_targets(&p, &boxes, &pm)))
    }
}

/// A projection as a `(3, 4)` tensor.
pub fn projection_tensor(p: &Matrix3x4<f64>) -> ndarray::ArrayD<f64> {
    to_dyn(Array2::from_shape_fn((3, 4), |(r, c)| p[(r, c)]))
}

/// A car-sized box in front of the camera, in view.
pub fn random_car(rng: &mut SeededRng) -> Box3d {
    let x = rng.uniform(6.0, 45.0);
    Box3d::from_array([
        x,
        rng.uniform(-0.35, 0.35) * x,
        rng.uniform(-1.2, -0.6),
        rng.uniform(3.4, 4.4),
        rng.uniform(1.5, 1.8),
        rng.uniform(1.4, 1.7),
        rng.uniform(-3.1, 3.1),
    ])
}

// ---------------------------------------------------------------- anchors-2d

/// `anchors-2d` in the registry.
pub struct Anchors2dOp;

const ANCHORS_TENSORS: &[TensorDoc] = &[
    TensorDoc::output(
        "anchors",
        "(A, 4) [x1, y1, x2, y2]",
        "one square anchor per location and level, level-major, row-major",
    ),
    TensorDoc::output("num_level_anchors", "(L)", "anchors per level").integer(),
];

impl Op for Anchors2dOp {
    fn info(&self) -> OpInfo {
        OpInfo {
            name: "anchors-2d",
            id: "anchors_2d",
            equation: "Sec. 3.3, supp. Sec. 1",
            title: "2D head anchors on the five pyramid levels",
            spec_page: SPEC,
            module: "liga_ref::head2d::anchors",
            tensors: ANCHORS_TENSORS,
        }
    }
    fn default_params(&self, profile: Profile) -> serde_json::Value {
        serde_json::to_value(AnchorParams::for_profile(profile)).expect("params serialize")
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
        let p: AnchorParams = parse_params(params, source)?;
        // No inputs: the table's empty input list rejects any tensor given.
        Inputs::of(self, inputs, source)?;
        let a = generate(&p)?;
        let mut out = TensorMap::new();
        out.insert("anchors".into(), to_dyn(boxes_2d_to_array(&a.boxes)));
        out.insert(
            "num_level_anchors".into(),
            vector(a.num_level.iter().map(|&n| n as f64).collect()),
        );
        Ok(out)
    }
    fn example_inputs(
        &self,
        params: &serde_json::Value,
        _size: ExampleSize,
        _seed: u64,
        _with_cotangents: bool,
    ) -> Result<TensorMap> {
        let p: AnchorParams = parse_params(params, "params")?;
        p.validate()?;
        Ok(TensorMap::new())
    }
    fn f32_model(
        &self,
        params: &serde_json::Value,
        _inputs: &TensorMap,
        _results: &TensorMap,
    ) -> Result<Option<F32Judgement>> {
        let p: AnchorParams = parse_params(params, "float32 model")?;
        let a = generate(&p)?;
        Ok(Some(f32_model::judge_anchors(
            &p,
            &a.boxes,
            a.num_level.len(),
        )))
    }
}

// ---------------------------------------------------------------- assign-2d

/// `assign-2d` in the registry.
pub struct Assign2dOp;

const ASSIGN_TENSORS: &[TensorDoc] = &[
    TensorDoc::fixed_input("anchors", "(A, 4) [x1, y1, x2, y2]", "anchors (anchors-2d)"),
    TensorDoc::fixed_input("num_level_anchors", "(L)", "anchors per level, each > 0").integer(),
    TensorDoc::fixed_input(
        "gt_boxes_2d",
        "(M, 4) [x1, y1, x2, y2]",
        "2D ground truth (targets-2d's boxes_2d)",
    ),
    TensorDoc::fixed_input(
        "gt_centers_2d",
        "(M, 2) [u, v]",
        "projected 3D centres (targets-2d's centers_2d)",
    ),
    TensorDoc::fixed_input("gt_labels", "(M)", "class 0..K-1 of each ground truth").integer(),
    TensorDoc::output(
        "labels",
        "(A)",
        "class of the assigned ground truth, K = background",
    )
    .integer(),
    TensorDoc::output(
        "assigned_gt",
        "(A)",
        "index of the assigned ground truth, -1 = background",
    )
    .integer(),
    TensorDoc::output(
        "iou_threshold",
        "(M)",
        "mean + std of the candidates' IoUs (NaN if only one candidate)",
    ),
];

/// The inputs of `assign-2d`, parsed.
pub struct AssignInputs {
    /// Anchors.
    pub anchors: Vec<Box2d>,
    /// Anchors per level.
    pub num_level: Vec<usize>,
    /// Ground-truth boxes.
    pub gt_boxes: Vec<Box2d>,
    /// Projected centres.
    pub gt_centers: Vec<[f64; 2]>,
    /// Classes.
    pub gt_labels: Vec<usize>,
}

/// Parses `assign-2d`'s inputs through its table (also used by `loss-2d`'s example
/// inputs and the benchmarks): a name the table does not list is an error, and `M` is
/// the row count of `gt_boxes_2d`, `gt_centers_2d` and `gt_labels` alike.
pub fn parse_assign_inputs<S: TensorSource>(
    p: &AssignParams,
    inputs: &S,
    source: &str,
) -> Result<AssignInputs> {
    let x = Inputs::of(&Assign2dOp, inputs, source)?;
    let anchors = boxes_2d("anchors", &x.get::<Ix2>("anchors")?)?;
    let num_level = integers(
        "num_level_anchors",
        &x.get::<Ix1>("num_level_anchors")?,
        0,
        1 << 40,
    )?;
    let gt_boxes = boxes_2d("gt_boxes_2d", &x.get::<Ix2>("gt_boxes_2d")?)?;
    let gt_centers = x
        .get::<Ix2>("gt_centers_2d")?
        .rows()
        .into_iter()
        .map(|r| [r[0], r[1]])
        .collect();
    let gt_labels = integers(
        "gt_labels",
        &x.get::<Ix1>("gt_labels")?,
        0,
        p.num_classes as i64,
    )?;
    Ok(AssignInputs {
        anchors,
        num_level: num_level.into_iter().map(|n| n as usize).collect(),
        gt_boxes,
        gt_centers,
        gt_labels: gt_labels.into_iter().map(|l| l as usize).collect(),
    })
}

impl Op for Assign2dOp {
    fn info(&self) -> OpInfo {
        OpInfo {
            name: "assign-2d",
            id: "assign_2d",
            equation: "Sec. 3.3",
            title: "ATSS assignment around the re-projected 3D centres",
            spec_page: SPEC,
            module: "liga_ref::head2d::assign",
            tensors: ASSIGN_TENSORS,
        }
    }
    fn default_params(&self, profile: Profile) -> serde_json::Value {
        serde_json::to_value(AssignParams::for_profile(profile)).expect("params serialize")
    }
    fn nan_results(&self) -> &'static [&'static str] {
        // One candidate: the unbiased std, hence the threshold, is NaN (upstream's outcome).
        &["iou_threshold"]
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
        self.run_views(params, &views_of(inputs), source)
    }
    fn run_views(
        &self,
        params: &serde_json::Value,
        inputs: &TensorViews,
        source: &str,
    ) -> Result<TensorMap> {
        let p: AssignParams = parse_params(params, source)?;
        p.validate()?;
        let x = parse_assign_inputs(&p, inputs, source)?;
        let r = assign(
            &p,
            &x.anchors,
            &x.num_level,
            &x.gt_boxes,
            &x.gt_centers,
            &x.gt_labels,
        )?;
        let mut out = TensorMap::new();
        out.insert(
            "labels".into(),
            vector(r.labels.iter().map(|&l| l as f64).collect()),
        );
        out.insert(
            "assigned_gt".into(),
            vector(
                r.assigned_gt
                    .iter()
                    .map(|g| g.map_or(-1.0, |j| j as f64))
                    .collect(),
            ),
        );
        out.insert("iou_threshold".into(), vector(r.thresholds));
        Ok(out)
    }
    fn example_inputs(
        &self,
        params: &serde_json::Value,
        size: ExampleSize,
        seed: u64,
        _with_cotangents: bool,
    ) -> Result<TensorMap> {
        let p: AssignParams = parse_params(params, "params")?;
        p.validate()?;
        let mut rng = SeededRng::new(seed);
        example_assign_inputs(&p, size, &mut rng)
    }
    fn f32_model(
        &self,
        params: &serde_json::Value,
        inputs: &TensorMap,
        results: &TensorMap,
    ) -> Result<Option<F32Judgement>> {
        let source = "float32 model";
        let p: AssignParams = parse_params(params, source)?;
        let x = parse_assign_inputs(&p, inputs, source)?;
        let t = result::<Ix1>(self, results, "iou_threshold")?;
        Ok(Some(f32_model::judge_assign(
            &p,
            &x.anchors,
            &x.num_level,
            &x.gt_boxes,
            &x.gt_centers,
            &t.to_vec(),
        )))
    }
    /// `inside_margin_boundary` cases put an anchor centre exactly on the margin boundary: an exact decision that a perturbation of the inputs moves
    /// (`spec/fixtures.md`, "Reproducibility"; added by issue 14).
    fn reproducibility(&self) -> crate::registry::Reproducibility {
        crate::registry::Reproducibility {
            exempt_flags: &["inside_margin_boundary"],
            exact_inputs: &[],
        }
    }
}

/// The anchors of the toy examples and fixtures: a 48 × 96 image, strides 8, 16, 32
/// (maps 6 × 12, 3 × 6, 2 × 3: 96 anchors), sides 32, 64, 128, centres at `i · stride`
/// (upstream's offset).
pub fn toy_anchor_params() -> AnchorParams {
    AnchorParams {
        profile: Profile::Upstream,
        image_size: [48, 96],
        strides: vec![8, 16, 32],
        anchor_scale: 4.0,
        center_offset: 0.0,
    }
}

/// Random 2D ground truth inside an `h × w` image, centres near the box centres.
pub fn random_gt_2d(
    rng: &mut SeededRng,
    m: usize,
    h: f64,
    w: f64,
    k: usize,
) -> (Vec<Box2d>, Vec<[f64; 2]>, Vec<usize>) {
    let mut boxes = Vec::with_capacity(m);
    let mut centres = Vec::with_capacity(m);
    let mut labels = Vec::with_capacity(m);
    for _ in 0..m {
        let bw = rng.uniform(0.08, 0.4) * w.min(4.0 * h);
        let bh = rng.uniform(0.2, 0.8) * h;
        let x1 = rng.uniform(0.0, w - bw);
        let y1 = rng.uniform(0.0, h - bh);
        boxes.push([x1, y1, x1 + bw, y1 + bh]);
        centres.push([
            x1 + bw * rng.uniform(0.35, 0.65),
            y1 + bh * rng.uniform(0.35, 0.65),
        ]);
        labels.push(rng.below(k as u64) as usize);
    }
    (boxes, centres, labels)
}

/// Example inputs of `assign-2d`: toy anchors and 3 boxes, or the profile's own anchors at
/// paper size (`anchors-2d` of the profile: 33 250 of them; paper: scale 8, centre offset
/// 0.5; upstream: 16, 0) and 20 boxes.
pub fn example_assign_inputs(
    p: &AssignParams,
    size: ExampleSize,
    rng: &mut SeededRng,
) -> Result<TensorMap> {
    let (ap, m) = match size {
        ExampleSize::Toy => (toy_anchor_params(), 3),
        // The profile's own anchors (paper: scale 8, offset 0.5; upstream: 16, 0).
        ExampleSize::Paper => (AnchorParams::for_profile(p.profile), 20),
    };
    let a = generate(&ap)?;
    let (h, w) = (ap.image_size[0] as f64, ap.image_size[1] as f64);
    let (boxes, centres, labels) = random_gt_2d(rng, m, h, w, p.num_classes);
    let mut map = TensorMap::new();
    map.insert("anchors".into(), to_dyn(boxes_2d_to_array(&a.boxes)));
    map.insert(
        "num_level_anchors".into(),
        vector(a.num_level.iter().map(|&n| n as f64).collect()),
    );
    map.insert("gt_boxes_2d".into(), to_dyn(boxes_2d_to_array(&boxes)));
    map.insert(
        "gt_centers_2d".into(),
        to_dyn(Array2::from_shape_fn((m, 2), |(i, j)| centres[i][j])),
    );
    map.insert(
        "gt_labels".into(),
        vector(labels.iter().map(|&l| l as f64).collect()),
    );
    Ok(map)
}

// ---------------------------------------------------------------- loss-2d

/// `loss-2d` in the registry.
pub struct Loss2dOp;

const LOSS_TENSORS: &[TensorDoc] = &[
    TensorDoc::input("cls_logits", "(A, K)", "class logits"),
    TensorDoc::input(
        "box_deltas",
        "(A, 4, K)",
        "class-specific DeltaXYWH deltas, delta[a, r, k]",
    ),
    TensorDoc::input("centerness_logits", "(A)", "centerness logits"),
    TensorDoc::fixed_input("anchors", "(A, 4) [x1, y1, x2, y2]", "anchors (anchors-2d)"),
    TensorDoc::fixed_input("gt_boxes_2d", "(M, 4) [x1, y1, x2, y2]", "2D ground truth"),
    TensorDoc::fixed_input(
        "labels",
        "(A)",
        "class per anchor, K = background (assign-2d)",
    )
    .integer(),
    TensorDoc::fixed_input(
        "assigned_gt",
        "(A)",
        "ground-truth index per anchor, -1 = background (assign-2d)",
    )
    .integer(),
    TensorDoc::cotangent("d_loss_cls", "()", "seed gradient of loss_cls"),
    TensorDoc::cotangent("d_loss_bbox", "()", "seed gradient of loss_bbox"),
    TensorDoc::cotangent(
        "d_loss_centerness",
        "()",
        "seed gradient of loss_centerness",
    ),
    TensorDoc::cotangent("d_loss_2d", "()", "seed gradient of loss_2d"),
    TensorDoc::output("loss_cls", "()", "focal term (upstream log rpn2d_loss_cls)"),
    TensorDoc::output(
        "loss_bbox",
        "()",
        "2.0 x centerness-weighted GIoU term (rpn2d_loss_bbox)",
    ),
    TensorDoc::output(
        "loss_centerness",
        "()",
        "centerness BCE term (rpn2d_loss_centerness)",
    ),
    TensorDoc::output("loss_2d", "()", "L_2d, the sum of the three (loss_rpn2d)"),
    TensorDoc::output("num_pos", "()", "N = max(number of positives, 1)").integer(),
    TensorDoc::output(
        "centerness_sum",
        "()",
        "S, the sum of centerness targets (1 if < 1e-12)",
    ),
    TensorDoc::output("centerness_targets", "(A)", "c_a, 0 off the positives"),
    TensorDoc::output("target_boxes", "(A, 4)", "T_a, zeros off the positives"),
    TensorDoc::output(
        "pred_boxes",
        "(A, 4)",
        "decoded B_a, zeros off the positives",
    ),
    TensorDoc::output("giou", "(A)", "GIoU(B_a, T_a), 0 off the positives"),
    TensorDoc::gradient("d_cls_logits", "(A, K)", "dL/dcls_logits"),
    TensorDoc::gradient("d_box_deltas", "(A, 4, K)", "dL/dbox_deltas"),
    TensorDoc::gradient("d_centerness_logits", "(A)", "dL/dcenterness_logits"),
];

const COTANGENTS: [&str; 4] = [
    "d_loss_cls",
    "d_loss_bbox",
    "d_loss_centerness",
    "d_loss_2d",
];

/// `loss-2d`'s inputs read through its table: what `run` and the float32 model take.
/// `A` is shared by every per-anchor tensor and `K` by the logits and the deltas.
struct LossTensors {
    cls_logits: Vec<f64>,
    box_deltas: Vec<f64>,
    centerness_logits: Vec<f64>,
    anchors: Vec<Box2d>,
    gt_boxes: Vec<Box2d>,
    labels: Vec<usize>,
    assigned_gt: Vec<Option<usize>>,
    /// The seeds `[d_loss_cls, d_loss_bbox, d_loss_centerness, d_loss_2d]`: all four
    /// or none.
    cotangents: Option<[f64; 4]>,
}

impl LossTensors {
    fn read<S: TensorSource>(p: &Loss2dParams, x: &Inputs<S>) -> Result<Self> {
        let k = p.num_classes;
        let cls = x.get::<Ix2>("cls_logits")?;
        if cls.ncols() != k {
            return Err(Error::shape(
                "cls_logits",
                format!("K = num_classes = {k}"),
                cls.shape(),
            ));
        }
        let deltas = x.get::<Ix3>("box_deltas")?;
        let ctr = x.get::<Ix1>("centerness_logits")?;
        let anchors = boxes_2d("anchors", &x.get::<Ix2>("anchors")?)?;
        let gt_boxes = boxes_2d("gt_boxes_2d", &x.get::<Ix2>("gt_boxes_2d")?)?;
        let labels = integers("labels", &x.get::<Ix1>("labels")?, 0, k as i64 + 1)?;
        let assigned = integers(
            "assigned_gt",
            &x.get::<Ix1>("assigned_gt")?,
            -1,
            gt_boxes.len() as i64,
        )?;
        let seeds = COTANGENTS
            .iter()
            .map(|c| x.optional_scalar(c))
            .collect::<Result<Vec<_>>>()?;
        let cotangents = match seeds.iter().flatten().count() {
            0 => None,
            4 => Some(std::array::from_fn(|i| seeds[i].unwrap_or_default())),
            _ => {
                return Err(Error::param(
                    "cotangents",
                    format!("give all of {} or none", COTANGENTS.join(", ")),
                ))
            }
        };
        Ok(LossTensors {
            cls_logits: cls.iter().copied().collect(),
            box_deltas: deltas.iter().copied().collect(),
            centerness_logits: ctr.to_vec(),
            anchors,
            gt_boxes,
            labels: labels.into_iter().map(|l| l as usize).collect(),
            assigned_gt: assigned
                .into_iter()
                .map(|g| usize::try_from(g).ok())
                .collect(),
            cotangents,
        })
    }

    fn inputs(&self) -> Loss2dInputs<'_> {
        Loss2dInputs {
            cls_logits: &self.cls_logits,
            box_deltas: &self.box_deltas,
            centerness_logits: &self.centerness_logits,
            anchors: &self.anchors,
            gt_boxes: &self.gt_boxes,
            labels: &self.labels,
            assigned_gt: &self.assigned_gt,
        }
    }
}

impl Op for Loss2dOp {
    fn info(&self) -> OpInfo {
        OpInfo {
            name: "loss-2d",
            id: "loss_2d",
            equation: "Sec. 3.3, Eq. 5 (L_2d)",
            title: "2D head loss: focal, centerness-weighted GIoU, centerness BCE",
            spec_page: SPEC,
            module: "liga_ref::head2d::loss",
            tensors: LOSS_TENSORS,
        }
    }
    fn default_params(&self, profile: Profile) -> serde_json::Value {
        serde_json::to_value(Loss2dParams::for_profile(profile)).expect("params serialize")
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
        self.run_views(params, &views_of(inputs), source)
    }
    fn run_views(
        &self,
        params: &serde_json::Value,
        inputs: &TensorViews,
        source: &str,
    ) -> Result<TensorMap> {
        let p: Loss2dParams = parse_params(params, source)?;
        p.validate()?;
        let t = LossTensors::read(&p, &Inputs::of(self, inputs, source)?)?;
        let x = t.inputs();
        let (a, k) = (t.anchors.len(), p.num_classes);
        let f = forward(&p, &x)?;
        let mut out = TensorMap::new();
        out.insert("loss_cls".into(), scalar(f.loss_cls));
        out.insert("loss_bbox".into(), scalar(f.loss_bbox));
        out.insert("loss_centerness".into(), scalar(f.loss_centerness));
        out.insert("loss_2d".into(), scalar(f.loss_2d));
        out.insert("num_pos".into(), scalar(f.num_pos));
        out.insert("centerness_sum".into(), scalar(f.centerness_sum));
        out.insert(
            "centerness_targets".into(),
            vector(f.centerness_targets.clone()),
        );
        out.insert(
            "target_boxes".into(),
            to_dyn(boxes_2d_to_array(&f.target_boxes)),
        );
        out.insert(
            "pred_boxes".into(),
            to_dyn(boxes_2d_to_array(&f.pred_boxes)),
        );
        out.insert("giou".into(), vector(f.giou.clone()));
        if let Some(g) = t.cotangents {
            let grads = backward(
                &p,
                &x,
                &Loss2dCotangents {
                    d_loss_cls: g[0],
                    d_loss_bbox: g[1],
                    d_loss_centerness: g[2],
                    d_loss_2d: g[3],
                },
            )?;
            out.insert(
                "d_cls_logits".into(),
                to_dyn(Array2::from_shape_vec((a, k), grads.d_cls_logits).expect("shape")),
            );
            out.insert(
                "d_box_deltas".into(),
                to_dyn(Array3::from_shape_vec((a, 4, k), grads.d_box_deltas).expect("shape")),
            );
            out.insert(
                "d_centerness_logits".into(),
                vector(grads.d_centerness_logits),
            );
        }
        Ok(out)
    }
    fn f32_model(
        &self,
        params: &serde_json::Value,
        inputs: &TensorMap,
        results: &TensorMap,
    ) -> Result<Option<F32Judgement>> {
        let source = "float32 model";
        let p: Loss2dParams = parse_params(params, source)?;
        let t = LossTensors::read(&p, &Inputs::of(self, inputs, source)?)?;
        let scalar_of = |name: &str| -> Result<f64> { Ok(result::<Ix0>(self, results, name)?[()]) };
        let vector_of =
            |name: &str| -> Result<Vec<f64>> { Ok(result::<Ix1>(self, results, name)?.to_vec()) };
        let boxes_of = |name: &str| -> Result<Vec<Box2d>> {
            boxes_2d(name, &result::<Ix2>(self, results, name)?)
        };
        let (targets, preds) = (boxes_of("target_boxes")?, boxes_of("pred_boxes")?);
        let (ct, giou) = (vector_of("centerness_targets")?, vector_of("giou")?);
        let grads = if results.contains_key("d_cls_logits") {
            Some((
                result::<Ix2>(self, results, "d_cls_logits")?
                    .iter()
                    .copied()
                    .collect::<Vec<_>>(),
                result::<Ix3>(self, results, "d_box_deltas")?
                    .iter()
                    .copied()
                    .collect::<Vec<_>>(),
                vector_of("d_centerness_logits")?,
            ))
        } else {
            None
        };
        let x = f32_model::LossModelInputs {
            cls_logits: &t.cls_logits,
            box_deltas: &t.box_deltas,
            centerness_logits: &t.centerness_logits,
            anchors: &t.anchors,
            gt_boxes: &t.gt_boxes,
            labels: &t.labels,
            assigned_gt: &t.assigned_gt,
            cotangents: t.cotangents,
        };
        let r = f32_model::LossModelResults {
            losses: [
                scalar_of("loss_cls")?,
                scalar_of("loss_bbox")?,
                scalar_of("loss_centerness")?,
                scalar_of("loss_2d")?,
            ],
            centerness_sum: scalar_of("centerness_sum")?,
            centerness_targets: &ct,
            target_boxes: &targets,
            pred_boxes: &preds,
            giou: &giou,
            grads: grads
                .as_ref()
                .map(|(a, b, c)| (a.as_slice(), b.as_slice(), c.as_slice())),
        };
        Ok(Some(f32_model::judge_loss(&p, &x, &r)))
    }
    fn example_inputs(
        &self,
        params: &serde_json::Value,
        size: ExampleSize,
        seed: u64,
        with_cotangents: bool,
    ) -> Result<TensorMap> {
        let p: Loss2dParams = parse_params(params, "params")?;
        p.validate()?;
        let mut rng = SeededRng::new(seed);
        let mut ap = AssignParams::for_profile(p.profile);
        ap.num_classes = p.num_classes;
        let assign_inputs = example_assign_inputs(&ap, size, &mut rng)?;
        let x = parse_assign_inputs(&ap, &assign_inputs, "example")?;
        let r = assign(
            &ap,
            &x.anchors,
            &x.num_level,
            &x.gt_boxes,
            &x.gt_centers,
            &x.gt_labels,
        )?;
        let a = x.anchors.len();
        let k = p.num_classes;
        let mut map = TensorMap::new();
        map.insert(
            "cls_logits".into(),
            to_dyn(
                Array2::from_shape_vec((a, k), rng.uniform_vec(a * k, -4.0, 2.0)).expect("shape"),
            ),
        );
        map.insert(
            "box_deltas".into(),
            to_dyn(
                Array3::from_shape_vec((a, 4, k), rng.uniform_vec(a * 4 * k, -1.0, 1.0))
                    .expect("shape"),
            ),
        );
        map.insert(
            "centerness_logits".into(),
            vector(rng.uniform_vec(a, -2.0, 2.0)),
        );
        map.insert("anchors".into(), assign_inputs["anchors"].clone());
        map.insert("gt_boxes_2d".into(), assign_inputs["gt_boxes_2d"].clone());
        map.insert(
            "labels".into(),
            vector(r.labels.iter().map(|&l| l as f64).collect()),
        );
        map.insert(
            "assigned_gt".into(),
            vector(
                r.assigned_gt
                    .iter()
                    .map(|g| g.map_or(-1.0, |j| j as f64))
                    .collect(),
            ),
        );
        if with_cotangents {
            for c in COTANGENTS {
                map.insert(c.into(), scalar(rng.uniform(0.5, 1.5)));
            }
        }
        Ok(map)
    }
}
