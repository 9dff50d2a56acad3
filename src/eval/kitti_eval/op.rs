//! Registry adapter for [`crate::eval::kitti_eval`]: `kitti-eval`, plus the row form of
//! frames it reads and the synthetic KITTI-like scenes its example inputs (and the
//! benchmark) use.

use ndarray::{Array2, ArrayD, Ix2, IxDyn};

use crate::boxes::KittiLabel;
use crate::error::Error;
use crate::eval::kitti_eval::{evaluate, EvalParams, EvalResult, Frame, NUM_SAMPLE_PTS};
use crate::eval::kitti_label::{alpha_of, image_box, Calib, KittiObject};
use crate::eval::overlap::Metric;
use crate::gradcheck::Tolerance;
use crate::profile::Profile;
use crate::registry::{parse_params, ExampleSize, Inputs, Op, OpInfo, TensorDoc};
use crate::rng::SeededRng;
use crate::tensor::{to_dyn, TensorMap};
use crate::Result;

/// Tolerance for f64 candidates: APs are sums of at most 41 ratios of integers; an
/// implementation with the same decisions agrees to rounding.
pub const TOLERANCE: Tolerance = Tolerance::new(1e-12, 1e-12);

/// The class codes of the row form, in code order (6 = any other class).
pub const CLASS_CODES: [&str; 7] = [
    "Car",
    "Pedestrian",
    "Cyclist",
    "Van",
    "Person_sitting",
    "DontCare",
    "Misc",
];

/// Columns of a GT row: `[frame, class, truncated, occluded, alpha, x1, y1, x2, y2, h, w, l, x, y, z, ry]`.
pub const GT_COLUMNS: usize = 16;
/// Columns of a detection row: the GT columns plus `score`.
pub const DET_COLUMNS: usize = 17;

/// The KITTI metric in the registry.
pub struct KittiEvalOp;

/// The layout of the `gt` rows (the table's, and [`frames_from_rows`]'s check).
const GT_LAYOUT: &str =
    "(G, 16) [frame, class, trunc, occ, alpha, x1, y1, x2, y2, h, w, l, x, y, z, ry]";
/// The layout of the `det` rows.
const DET_LAYOUT: &str = "(D, 17) the gt columns + score";

const TENSORS: &[TensorDoc] = &[
    TensorDoc::fixed_input(
        "gt",
        GT_LAYOUT,
        "ground-truth objects (class codes in spec/evaluation.md)",
    ),
    TensorDoc::fixed_input("det", DET_LAYOUT, "detections"),
    TensorDoc::output(
        "ap_r11",
        "(C, 3, M, K)",
        "AP R11 per class, difficulty, metric, overlap set, percent",
    ),
    TensorDoc::output("ap_r40", "(C, 3, M, K)", "AP R40, percent"),
    TensorDoc::output(
        "num_thresholds",
        "(C, 3, M, K)",
        "number of score thresholds (<= 41)",
    )
    .integer(),
    TensorDoc::output(
        "precision",
        "(C, 3, M, K, 41)",
        "interpolated precision per slot",
    ),
    TensorDoc::output(
        "aos_r11",
        "(C, 3, K)",
        "AOS R11 (bbox), percent; 0 unless computed",
    ),
    TensorDoc::output(
        "aos_r40",
        "(C, 3, K)",
        "AOS R40 (bbox), percent; 0 unless computed",
    ),
    TensorDoc::output("aos", "(C, 3, K, 41)", "interpolated AOS per slot"),
    TensorDoc::output(
        "aos_computed",
        "(1)",
        "1 if AOS was computed (alpha != -10 and bbox listed)",
    )
    .mask(),
];

/// The class code of a name (6 for any name outside the list).
pub fn class_code(name: &str) -> usize {
    CLASS_CODES[..6]
        .iter()
        .position(|&c| c == name)
        .unwrap_or(6)
}

/// One object as a row (`det` adds the score).
pub fn object_row(frame: usize, o: &KittiObject) -> Vec<f64> {
    let k = &o.label;
    let mut r = vec![
        frame as f64,
        class_code(&o.name) as f64,
        o.truncated,
        o.occluded as f64,
        o.alpha,
        o.bbox[0],
        o.bbox[1],
        o.bbox[2],
        o.bbox[3],
        k.h,
        k.w,
        k.l,
        k.x,
        k.y,
        k.z,
        k.ry,
    ];
    if let Some(s) = o.score {
        r.push(s);
    }
    r
}

/// The frames as `(gt, det)` row tensors.
pub fn frames_to_rows(frames: &[Frame]) -> (Array2<f64>, Array2<f64>) {
    let mut g = Vec::new();
    let mut d = Vec::new();
    for (f, fr) in frames.iter().enumerate() {
        for o in &fr.gt {
            let mut r = object_row(f, o);
            r.truncate(GT_COLUMNS);
            g.extend(r);
        }
        for o in &fr.det {
            let mut r = object_row(f, o);
            r.resize(DET_COLUMNS, 0.0);
            d.extend(r);
        }
    }
    (
        Array2::from_shape_vec((g.len() / GT_COLUMNS, GT_COLUMNS), g).expect("shape"),
        Array2::from_shape_vec((d.len() / DET_COLUMNS, DET_COLUMNS), d).expect("shape"),
    )
}

fn row_object(name: &str, r: &[f64], what: &str) -> Result<(usize, KittiObject)> {
    if let Some(c) = r.iter().position(|v| !v.is_finite()) {
        return Err(Error::NonFinite {
            tensor: name.into(),
            index: vec![c],
            value: r[c],
        });
    }
    let int = |v: f64, field: &str, max: f64| -> Result<i64> {
        if v.fract() != 0.0 || v < -1.0 || v > max {
            return Err(Error::param(
                format!("{what}.{field}"),
                format!("must be an integer in [-1, {max}], got {v}"),
            ));
        }
        Ok(v as i64)
    };
    let frame = int(r[0], "frame", 1e9)?;
    if frame < 0 {
        return Err(Error::param(format!("{what}.frame"), "must be >= 0"));
    }
    let class = int(r[1], "class", 6.0)?;
    if class < 0 {
        return Err(Error::param(format!("{what}.class"), "must be in 0..=6"));
    }
    let o = KittiObject {
        name: CLASS_CODES[class as usize].to_string(),
        truncated: r[2],
        occluded: int(r[3], "occluded", 3.0)?,
        alpha: r[4],
        bbox: [r[5], r[6], r[7], r[8]],
        label: KittiLabel::from_array([r[9], r[10], r[11], r[12], r[13], r[14], r[15]]),
        score: r.get(16).copied(),
    };
    Ok((frame as usize, o))
}

/// Frames from the row tensors: rows group by `frame` in ascending frame order, keeping
/// their order within a frame; frame numbers without rows are skipped.
pub fn frames_from_rows(
    gt: ndarray::ArrayView2<f64>,
    det: ndarray::ArrayView2<f64>,
) -> Result<Vec<Frame>> {
    if gt.ncols() != GT_COLUMNS {
        return Err(Error::shape("gt", GT_LAYOUT, gt.shape()));
    }
    if det.ncols() != DET_COLUMNS {
        return Err(Error::shape("det", DET_LAYOUT, det.shape()));
    }
    let mut tagged: Vec<(usize, bool, KittiObject)> = Vec::new();
    for (i, r) in gt.outer_iter().enumerate() {
        let (f, o) = row_object("gt", &r.to_vec(), &format!("gt[{i}]"))?;
        tagged.push((f, false, o));
    }
    for (i, r) in det.outer_iter().enumerate() {
        let (f, o) = row_object("det", &r.to_vec(), &format!("det[{i}]"))?;
        tagged.push((f, true, o));
    }
    // Stable: file order is kept within a frame.
    tagged.sort_by_key(|t| t.0);
    let mut frames: Vec<Frame> = Vec::new();
    let mut last = None;
    for (f, is_det, o) in tagged {
        if last != Some(f) {
            frames.push(Frame::default());
            last = Some(f);
        }
        let fr = frames.last_mut().expect("pushed");
        if is_det {
            fr.det.push(o);
        } else {
            fr.gt.push(o);
        }
    }
    Ok(frames)
}

fn params_of(params: &serde_json::Value, source: &str) -> Result<EvalParams> {
    let p: EvalParams = parse_params(params, source)?;
    p.validate()?;
    Ok(p)
}

/// The op's outputs for a result.
pub fn result_tensors(r: &EvalResult) -> Result<TensorMap> {
    let (c, m, k) = (
        r.params.classes.len(),
        r.params.metrics.len(),
        r.params.overlap_sets.len(),
    );
    let bbox = r.params.metrics.iter().position(|&x| x == Metric::Bbox);
    let with_aos = r.aos && bbox.is_some();
    let mut ap11 = Vec::new();
    let mut ap40 = Vec::new();
    let mut nt = Vec::new();
    let mut prec = Vec::new();
    let mut aos11 = Vec::new();
    let mut aos40 = Vec::new();
    let mut aos = Vec::new();
    for ci in 0..c {
        for l in 0..3 {
            for mi in 0..m {
                for ki in 0..k {
                    let cv = r.get(ci, l, mi, ki);
                    ap11.push(cv.ap_r11);
                    ap40.push(cv.ap_r40);
                    nt.push(cv.num_thresholds as f64);
                    prec.extend_from_slice(&cv.precision);
                }
            }
            for ki in 0..k {
                match (with_aos, bbox) {
                    (true, Some(b)) => {
                        let cv = r.get(ci, l, b, ki);
                        aos11.push(cv.aos_r11.unwrap_or(0.0));
                        aos40.push(cv.aos_r40.unwrap_or(0.0));
                        aos.extend_from_slice(cv.aos.as_deref().unwrap_or(&[0.0; NUM_SAMPLE_PTS]));
                    }
                    _ => {
                        aos11.push(0.0);
                        aos40.push(0.0);
                        aos.extend_from_slice(&[0.0; NUM_SAMPLE_PTS]);
                    }
                }
            }
        }
    }
    let t = |shape: &[usize], v: Vec<f64>| -> Result<ArrayD<f64>> {
        crate::tensor::from_flat(shape, v)
    };
    let mut out = TensorMap::new();
    out.insert("ap_r11".into(), t(&[c, 3, m, k], ap11)?);
    out.insert("ap_r40".into(), t(&[c, 3, m, k], ap40)?);
    out.insert("num_thresholds".into(), t(&[c, 3, m, k], nt)?);
    out.insert("precision".into(), t(&[c, 3, m, k, NUM_SAMPLE_PTS], prec)?);
    out.insert("aos_r11".into(), t(&[c, 3, k], aos11)?);
    out.insert("aos_r40".into(), t(&[c, 3, k], aos40)?);
    out.insert("aos".into(), t(&[c, 3, k, NUM_SAMPLE_PTS], aos)?);
    out.insert(
        "aos_computed".into(),
        ArrayD::from_elem(IxDyn(&[1]), if with_aos { 1.0 } else { 0.0 }),
    );
    Ok(out)
}

/// A KITTI-like `P2` (round values of our own choosing with KITTI's magnitudes: focal
/// length 720 px, principal point (610, 173), camera 2 offset 45 px; the shipped sample
/// `tests/data/kitti_sample/calib/` uses the same).
pub fn kitti_like_calib() -> Calib {
    Calib {
        p2: [
            [720.0, 0.0, 610.0, 45.0],
            [0.0, 720.0, 173.0, 0.2],
            [0.0, 0.0, 1.0, 0.003],
        ],
        r0_rect: None,
        tr_velo_to_cam: None,
    }
}

/// KITTI's image size `[W, H]` for the synthetic scenes.
pub const KITTI_IMAGE_SIZE: [f64; 2] = [1242.0, 375.0];

/// A synthetic KITTI-like scene generator: `gt_per_frame` objects per frame on average
/// (Car 70 %, Pedestrian 12 %, Cyclist 5 %, Van 6 %, Person_sitting 1 %, DontCare 6 %), in
/// front of the camera, 2D boxes from the projection; detections: each non-DontCare GT
/// found with probability 0.8 (perturbed, score in [0.3, 1)), plus false positives
/// (score in [0, 0.7)) up to `det_per_frame` on average.
pub fn synthetic_frames(
    rng: &mut SeededRng,
    frames: usize,
    gt_per_frame: f64,
    det_per_frame: f64,
) -> Vec<Frame> {
    let calib = kitti_like_calib();
    let mut out = Vec::with_capacity(frames);
    let classes: [(&str, f64, [f64; 3]); 6] = [
        ("Car", 0.70, [1.53, 1.63, 3.88]),
        ("Pedestrian", 0.82, [1.76, 0.66, 0.84]),
        ("Cyclist", 0.87, [1.74, 0.6, 1.76]),
        ("Van", 0.93, [2.2, 1.9, 5.1]),
        ("Person_sitting", 0.94, [1.3, 0.6, 0.8]),
        ("DontCare", 1.0, [1.0, 1.0, 1.0]),
    ];
    let pick = |u: f64| classes.iter().position(|c| u < c.1).unwrap_or(0);
    let make =
        |rng: &mut SeededRng, class: usize, jitter: Option<&KittiLabel>| -> Option<KittiObject> {
            let dims = classes[class].2;
            let label = match jitter {
                None => {
                    let z = rng.uniform(4.0, 60.0);
                    KittiLabel {
                        h: dims[0] * rng.uniform(0.9, 1.1),
                        w: dims[1] * rng.uniform(0.9, 1.1),
                        l: dims[2] * rng.uniform(0.9, 1.1),
                        x: rng.uniform(-0.55, 0.55) * z,
                        y: 1.65 + rng.uniform(-0.15, 0.15),
                        z,
                        ry: rng.uniform(-core::f64::consts::PI, core::f64::consts::PI),
                    }
                }
                Some(g) => KittiLabel {
                    h: g.h * rng.uniform(0.95, 1.05),
                    w: g.w * rng.uniform(0.95, 1.05),
                    l: g.l * rng.uniform(0.95, 1.05),
                    x: g.x + rng.uniform(-0.3, 0.3),
                    y: g.y + rng.uniform(-0.1, 0.1),
                    z: g.z + rng.uniform(-0.6, 0.6),
                    ry: g.ry + rng.uniform(-0.2, 0.2),
                },
            };
            let bbox = image_box(&calib, &label, Some(KITTI_IMAGE_SIZE), "synthetic").ok()?;
            if bbox[2] - bbox[0] < 1.0 || bbox[3] - bbox[1] < 1.0 {
                return None;
            }
            Some(KittiObject {
                name: classes[class].0.to_string(),
                truncated: if rng.uniform01() < 0.8 {
                    0.0
                } else {
                    rng.uniform(0.0, 0.6)
                },
                occluded: rng.below(3) as i64,
                alpha: alpha_of(&label),
                bbox,
                label,
                score: None,
            })
        };
    for _ in 0..frames {
        let mut fr = Frame::default();
        let n_gt = rng.below((2.0 * gt_per_frame) as u64 + 1) as usize;
        for _ in 0..n_gt {
            let class = pick(rng.uniform01());
            if let Some(o) = make(rng, class, None) {
                fr.gt.push(o);
            }
        }
        for g in fr.gt.clone() {
            if g.name == "DontCare" || rng.uniform01() >= 0.8 {
                continue;
            }
            let class = classes.iter().position(|c| c.0 == g.name).unwrap_or(0);
            // Van and Person_sitting are detected as their neighbour class.
            let det_class = match class {
                3 => 0,
                4 => 1,
                c => c,
            };
            if let Some(mut d) = make(rng, class, Some(&g.label)) {
                d.name = classes[det_class].0.to_string();
                d.alpha = g.alpha + rng.uniform(-0.2, 0.2);
                d.score = Some(rng.uniform(0.3, 1.0));
                fr.det.push(d);
            }
        }
        let n_fp =
            rng.below((2.0 * (det_per_frame - 0.8 * gt_per_frame).max(0.0)) as u64 + 1) as usize;
        for _ in 0..n_fp {
            let class = pick(rng.uniform01() * 0.87);
            if let Some(mut d) = make(rng, class, None) {
                d.score = Some(rng.uniform(0.0, 0.7));
                fr.det.push(d);
            }
        }
        out.push(fr);
    }
    out
}

impl Op for KittiEvalOp {
    fn info(&self) -> OpInfo {
        OpInfo {
            name: "kitti-eval",
            id: "kitti_eval",
            equation: "Sec. 4 (Evaluation Metric): KITTI AP R11/R40, 2D/BEV/3D, AOS",
            title: "KITTI AP R11 and R40 for 2D, BEV and 3D boxes, and AOS",
            spec_page: "spec/evaluation.md",
            module: "liga_ref::eval::kitti_eval",
            tensors: TENSORS,
        }
    }
    fn default_params(&self, profile: Profile) -> serde_json::Value {
        serde_json::to_value(EvalParams::for_profile(profile)).expect("params serialize")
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
        let x = Inputs::of(self, inputs, source)?;
        let gt = x.get::<Ix2>("gt")?;
        let det = x.get::<Ix2>("det")?;
        let frames = frames_from_rows(gt.view(), det.view())?;
        result_tensors(&evaluate(&p, &frames)?)
    }
    fn f32_model(
        &self,
        params: &serde_json::Value,
        inputs: &TensorMap,
        _results: &TensorMap,
    ) -> Result<Option<crate::float32::F32Judgement>> {
        let source = "float32 model";
        let x = Inputs::of(self, inputs, source)?;
        let p = params_of(params, source)?;
        let gt = x.get::<Ix2>("gt")?;
        let det = x.get::<Ix2>("det")?;
        let frames = frames_from_rows(gt.view(), det.view())?;
        Ok(Some(super::f32_model::judge(&p, &frames)?))
    }
    fn example_inputs(
        &self,
        params: &serde_json::Value,
        size: ExampleSize,
        seed: u64,
        _with_cotangents: bool,
    ) -> Result<TensorMap> {
        params_of(params, "params")?;
        // Paper size: the KITTI validation split (3,769 frames, ~18,000 GT, ~50,000
        // scored detections).
        let (n, g, d) = match size {
            ExampleSize::Toy => (3, 3.0, 5.0),
            ExampleSize::Paper => (3769, 4.8, 13.3),
        };
        let frames = synthetic_frames(&mut SeededRng::new(seed), n, g, d);
        let (gt, det) = frames_to_rows(&frames);
        let mut map = TensorMap::new();
        map.insert("gt".into(), to_dyn(gt));
        map.insert("det".into(), to_dyn(det));
        Ok(map)
    }
}
