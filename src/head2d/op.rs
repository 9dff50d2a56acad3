//! Registry adapters of the 2D head (paper Sec. 3.3): `targets-2d`, `anchors-2d`,
//! `assign-2d`, `loss-2d` ([`crate::head2d`]).

use nalgebra::Matrix3x4;
use ndarray::{Array0, Array1, Array2, Array3, Ix0, Ix1, Ix2, Ix3};

use crate::boxes::{boxes_from_rows, boxes_to_rows, Box3d};
use crate::float32::F32Judgement;
use crate::gradcheck::Tolerance;
use crate::head2d::anchors::{generate, AnchorParams, Box2d};
use crate::head2d::assign::{assign, AssignParams};
use crate::head2d::f32_model;
use crate::head2d::loss::{backward, forward, Loss2dCotangents, Loss2dInputs, Loss2dParams};
use crate::head2d::targets::{targets, TargetParams};
use crate::profile::Profile;
use crate::registry::{parse_params, reject_unknown_inputs, ExampleSize, Op, OpInfo, TensorDoc};
use crate::rng::SeededRng;
use crate::tensor::{ensure_finite, take, to_dyn, TensorMap};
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

/// Reads `(N, 4)` boxes.
pub fn boxes_2d(name: &str, t: &Array2<f64>) -> Result<Vec<Box2d>> {
    ensure_finite(name, t)?;
    if t.ncols() != 4 {
        return Err(Error::shape(name, "(N, 4) [x1, y1, x2, y2]", t.shape()));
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
    ),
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
        reject_unknown_inputs(self, inputs, source)?;
        let rows = take::<Ix2>(inputs, "gt_boxes", BOX_LAYOUT, source)?;
        ensure_finite("gt_boxes", &rows)?;
        let boxes = boxes_from_rows("gt_boxes", rows.view())?;
        let proj = take::<Ix2>(inputs, "projection", "(3, 4)", source)?;
        ensure_finite("projection", &proj)?;
        if proj.dim() != (3, 4) {
            return Err(Error::shape("projection", "(3, 4)", proj.shape()));
        }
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
        let rows = take::<Ix2>(inputs, "gt_boxes", BOX_LAYOUT, source)?;
        let proj = take::<Ix2>(inputs, "projection", "(3, 4)", source)?;
        if rows.ncols() != 7 || proj.dim() != (3, 4) {
            return Err(Error::shape(
                "gt_boxes / projection",
                "(M, 7) / (3, 4)",
                rows.shape(),
            ));
        }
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
    TensorDoc::output("num_level_anchors", "(L)", "anchors per level"),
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
        reject_unknown_inputs(self, inputs, source)?;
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
    TensorDoc::fixed_input("num_level_anchors", "(L)", "anchors per level, each > 0"),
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
    TensorDoc::fixed_input("gt_labels", "(M)", "class 0..K-1 of each ground truth"),
    TensorDoc::output(
        "labels",
        "(A)",
        "class of the assigned ground truth, K = background",
    ),
    TensorDoc::output(
        "assigned_gt",
        "(A)",
        "index of the assigned ground truth, -1 = background",
    ),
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

/// Parses `assign-2d`'s inputs (also used by `loss-2d`'s example inputs).
pub fn parse_assign_inputs(
    p: &AssignParams,
    inputs: &TensorMap,
    source: &str,
) -> Result<AssignInputs> {
    let anchors = boxes_2d(
        "anchors",
        &take::<Ix2>(inputs, "anchors", "(A, 4)", source)?,
    )?;
    let nl = take::<Ix1>(inputs, "num_level_anchors", "(L)", source)?;
    let num_level = nl
        .iter()
        .enumerate()
        .map(|(i, &v)| index_value("num_level_anchors", i, v, 0, 1 << 40).map(|x| x as usize))
        .collect::<Result<Vec<_>>>()?;
    let gt_boxes = boxes_2d(
        "gt_boxes_2d",
        &take::<Ix2>(inputs, "gt_boxes_2d", "(M, 4)", source)?,
    )?;
    let c = take::<Ix2>(inputs, "gt_centers_2d", "(M, 2)", source)?;
    ensure_finite("gt_centers_2d", &c)?;
    if c.dim() != (gt_boxes.len(), 2) {
        return Err(Error::shape(
            "gt_centers_2d",
            format!("(M, 2) = ({}, 2)", gt_boxes.len()),
            c.shape(),
        ));
    }
    let gt_centers = c.rows().into_iter().map(|r| [r[0], r[1]]).collect();
    let l = take::<Ix1>(inputs, "gt_labels", "(M)", source)?;
    if l.len() != gt_boxes.len() {
        return Err(Error::shape(
            "gt_labels",
            format!("(M) = ({})", gt_boxes.len()),
            l.shape(),
        ));
    }
    let gt_labels = l
        .iter()
        .enumerate()
        .map(|(i, &v)| index_value("gt_labels", i, v, 0, p.num_classes as i64).map(|x| x as usize))
        .collect::<Result<Vec<_>>>()?;
    Ok(AssignInputs {
        anchors,
        num_level,
        gt_boxes,
        gt_centers,
        gt_labels,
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
    fn default_tolerance(&self) -> (Tolerance, Tolerance) {
        (TOLERANCE, GRADIENT_TOLERANCE)
    }
    fn run(
        &self,
        params: &serde_json::Value,
        inputs: &TensorMap,
        source: &str,
    ) -> Result<TensorMap> {
        let p: AssignParams = parse_params(params, source)?;
        p.validate()?;
        reject_unknown_inputs(self, inputs, source)?;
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
        let t = take::<Ix1>(results, "iou_threshold", "(M)", source)?;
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
    ),
    TensorDoc::fixed_input(
        "assigned_gt",
        "(A)",
        "ground-truth index per anchor, -1 = background (assign-2d)",
    ),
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
    TensorDoc::output("num_pos", "()", "N = max(number of positives, 1)"),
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
        let p: Loss2dParams = parse_params(params, source)?;
        p.validate()?;
        reject_unknown_inputs(self, inputs, source)?;
        let k = p.num_classes;
        let cls = take::<Ix2>(inputs, "cls_logits", "(A, K)", source)?;
        ensure_finite("cls_logits", &cls)?;
        let a = cls.nrows();
        if cls.ncols() != k {
            return Err(Error::shape(
                "cls_logits",
                format!("(A, K) with K = {k}"),
                cls.shape(),
            ));
        }
        let deltas = take::<Ix3>(inputs, "box_deltas", "(A, 4, K)", source)?;
        ensure_finite("box_deltas", &deltas)?;
        if deltas.dim() != (a, 4, k) {
            return Err(Error::shape(
                "box_deltas",
                format!("(A, 4, K) = ({a}, 4, {k})"),
                deltas.shape(),
            ));
        }
        let ctr = take::<Ix1>(inputs, "centerness_logits", "(A)", source)?;
        ensure_finite("centerness_logits", &ctr)?;
        let anchors = boxes_2d(
            "anchors",
            &take::<Ix2>(inputs, "anchors", "(A, 4)", source)?,
        )?;
        let gt = boxes_2d(
            "gt_boxes_2d",
            &take::<Ix2>(inputs, "gt_boxes_2d", "(M, 4)", source)?,
        )?;
        let lab = take::<Ix1>(inputs, "labels", "(A)", source)?;
        let asg = take::<Ix1>(inputs, "assigned_gt", "(A)", source)?;
        for (name, len) in [
            ("centerness_logits", ctr.len()),
            ("anchors", anchors.len()),
            ("labels", lab.len()),
            ("assigned_gt", asg.len()),
        ] {
            if len != a {
                return Err(Error::shape(
                    name,
                    format!("A = {a} (rows of cls_logits)"),
                    &[len],
                ));
            }
        }
        let labels = lab
            .iter()
            .enumerate()
            .map(|(i, &v)| index_value("labels", i, v, 0, k as i64 + 1).map(|x| x as usize))
            .collect::<Result<Vec<_>>>()?;
        let assigned = asg
            .iter()
            .enumerate()
            .map(|(i, &v)| {
                index_value("assigned_gt", i, v, -1, gt.len() as i64)
                    .map(|x| usize::try_from(x).ok())
            })
            .collect::<Result<Vec<_>>>()?;
        let cls_flat: Vec<f64> = cls.iter().copied().collect();
        let deltas_flat: Vec<f64> = deltas.iter().copied().collect();
        let ctr_flat: Vec<f64> = ctr.iter().copied().collect();
        let x = Loss2dInputs {
            cls_logits: &cls_flat,
            box_deltas: &deltas_flat,
            centerness_logits: &ctr_flat,
            anchors: &anchors,
            gt_boxes: &gt,
            labels: &labels,
            assigned_gt: &assigned,
        };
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
        if COTANGENTS.iter().all(|c| inputs.contains_key(*c)) {
            let mut g = [0.0; 4];
            for (i, c) in COTANGENTS.iter().enumerate() {
                let t = take::<Ix0>(inputs, c, "()", source)?;
                ensure_finite(c, &t)?;
                g[i] = t[()];
            }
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
        } else if COTANGENTS.iter().any(|c| inputs.contains_key(*c)) {
            return Err(Error::param(
                "cotangents",
                format!("give all of {} or none", COTANGENTS.join(", ")),
            ));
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
        let k = p.num_classes as i64;
        let flat = |name: &str, t: &TensorMap| -> Result<Vec<f64>> {
            t.get(name)
                .map(|a| a.iter().copied().collect())
                .ok_or_else(|| Error::param(name, format!("missing in {source}")))
        };
        let anchors = boxes_2d(
            "anchors",
            &take::<Ix2>(inputs, "anchors", "(A, 4)", source)?,
        )?;
        let gt = boxes_2d(
            "gt_boxes_2d",
            &take::<Ix2>(inputs, "gt_boxes_2d", "(M, 4)", source)?,
        )?;
        let labels = flat("labels", inputs)?
            .iter()
            .enumerate()
            .map(|(i, &v)| index_value("labels", i, v, 0, k + 1).map(|x| x as usize))
            .collect::<Result<Vec<_>>>()?;
        let assigned = flat("assigned_gt", inputs)?
            .iter()
            .enumerate()
            .map(|(i, &v)| {
                index_value("assigned_gt", i, v, -1, gt.len() as i64)
                    .map(|x| usize::try_from(x).ok())
            })
            .collect::<Result<Vec<_>>>()?;
        let cotangents = if COTANGENTS.iter().all(|c| inputs.contains_key(*c)) {
            let mut g = [0.0; 4];
            for (i, c) in COTANGENTS.iter().enumerate() {
                g[i] = take::<Ix0>(inputs, c, "()", source)?[()];
            }
            Some(g)
        } else {
            None
        };
        let (cls, deltas, ctr) = (
            flat("cls_logits", inputs)?,
            flat("box_deltas", inputs)?,
            flat("centerness_logits", inputs)?,
        );
        let scalar_of =
            |name: &str| -> Result<f64> { Ok(take::<Ix0>(results, name, "()", source)?[()]) };
        let boxes_of = |name: &str| -> Result<Vec<Box2d>> {
            boxes_2d(name, &take::<Ix2>(results, name, "(A, 4)", source)?)
        };
        let (targets, preds) = (boxes_of("target_boxes")?, boxes_of("pred_boxes")?);
        let (ct, giou) = (flat("centerness_targets", results)?, flat("giou", results)?);
        let grads = match (
            flat("d_cls_logits", results),
            flat("d_box_deltas", results),
            flat("d_centerness_logits", results),
        ) {
            (Ok(a), Ok(b), Ok(c)) => Some((a, b, c)),
            _ => None,
        };
        let x = f32_model::LossModelInputs {
            cls_logits: &cls,
            box_deltas: &deltas,
            centerness_logits: &ctr,
            anchors: &anchors,
            gt_boxes: &gt,
            labels: &labels,
            assigned_gt: &assigned,
            cotangents,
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
