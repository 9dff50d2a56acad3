//! Strategies of the 3D head (supp. Sec. 1), the total loss (Eq. 5) and inference
//! (decoding, NMS, KITTI evaluation).

use ndarray::{Array2, Array3, ArrayD};
use proptest::collection::vec;
use proptest::prelude::*;

use super::{
    a_box, a_partner, boxes, check_params, map_of, params_json, scalar, value, values, OpStrategy,
};
use crate::anchors::AnchorParams;
use crate::conformance::Sizes;
use crate::det_loss::DetLossParams;
use crate::eval::kitti_eval::op::{frames_to_rows, synthetic_frames};
use crate::eval::nms::NmsParams;
use crate::profile::Profile;
use crate::registry::{by_name, parse_params};
use crate::rng::SeededRng;
use crate::target_assign::TargetAssignParams;
use crate::tensor::TensorMap;
use crate::training::total_loss::{TotalLossParams, TERM_NAMES};
use crate::Result;

/// The anchor parameters of a small patch: [2, 14] × [−6, 6] m (the profile's
/// classes, heights and rotations) on an `n_y × n_x` grid.
fn patch(profile: Profile, n_y: usize, n_x: usize) -> AnchorParams {
    let mut p = AnchorParams::for_profile(profile);
    p.range = [2.0, -6.0, -3.0, 14.0, 6.0, 1.0];
    p.grid = [n_y, n_x];
    p
}

/// The anchor tensor of `p`, by the oracle's own `anchors` op.
fn anchors_of(p: &AnchorParams) -> ArrayD<f64> {
    by_name("anchors")
        .and_then(|op| op.run(&params_json(p), &TensorMap::new(), "strategy"))
        .expect("anchors of a small patch")["anchors"]
        .clone()
}

/// The 3D anchors: a patch of 1–3 × 1–3 cells over [2, 14] × [−6, 6] m, the profile's
/// first 1–3 classes, one or both rotations.
pub struct AnchorsStrategy;

impl OpStrategy for AnchorsStrategy {
    fn op(&self) -> &'static str {
        "anchors"
    }
    fn params(&self, profile: Profile, sizes: Sizes) -> BoxedStrategy<serde_json::Value> {
        (
            sizes.extent(1, 3),
            sizes.extent(1, 3),
            1usize..=3,
            1usize..=2,
        )
            .prop_map(move |(n_y, n_x, c, r)| {
                let mut p = patch(profile, n_y, n_x);
                p.classes.truncate(c);
                p.rotations.truncate(r);
                params_json(&p)
            })
            .boxed()
    }
    fn inputs(
        &self,
        params: &serde_json::Value,
        _sizes: Sizes,
    ) -> Result<BoxedStrategy<TensorMap>> {
        check_params(self.op(), params)?;
        Ok(Just(TensorMap::new()).boxed())
    }
}

/// Ground truth for anchors `anchors` (flat rows of 7) of 3 classes: per sample 1–3
/// rows, each a copy of an anchor (IoU exactly 1, ties between samples' forced
/// matches), a box at quarter-step positions with the class's anchor size, or
/// all-zero padding (class 0).
fn gt_for(
    anchors: ArrayD<f64>,
    b: std::ops::RangeInclusive<usize>,
    m: std::ops::RangeInclusive<usize>,
) -> impl Strategy<Value = (ArrayD<f64>, ArrayD<f64>)> {
    let rows = anchors.len() / 7;
    let (n_c, n_r) = (anchors.shape()[2], anchors.shape()[3]);
    let flat: Vec<f64> = anchors.iter().copied().collect();
    let row = (
        0usize..3,
        0..rows,
        (
            value(4.0, 12.0),
            value(-4.0, 4.0),
            prop_oneof![Just(0.0), -3.1..3.1f64],
        ),
    )
        .prop_map(move |(kind, i, (x, y, h))| {
            let anchor: [f64; 7] = flat[7 * i..7 * i + 7].try_into().expect("7 values");
            // Flat anchor index ((iy n_x + ix) C + c) R + r.
            let class = ((i / n_r) % n_c + 1) as f64;
            match kind {
                0 => (anchor, class),
                1 => ([x, y, anchor[2], anchor[3], anchor[4], anchor[5], h], class),
                _ => ([0.0; 7], 0.0),
            }
        })
        .boxed();
    (b, m).prop_flat_map(move |(b, m)| {
        vec(row.clone(), b * m).prop_map(move |rows| {
            let boxes = Array3::from_shape_fn((b, m, 7), |(i, j, k)| rows[i * m + j].0[k]);
            let classes = Array2::from_shape_fn((b, m), |(i, j)| rows[i * m + j].1);
            (boxes.into_dyn(), classes.into_dyn())
        })
    })
}

/// Anchor labels and targets: the profile's thresholds and coder; a patch of 2–4 ×
/// 2–4 cells (the profile's three classes, two rotations); 1–2 samples of 1–3 boxes
/// (copies of anchors, quarter-step boxes, padding rows).
pub struct TargetAssignStrategy;

impl OpStrategy for TargetAssignStrategy {
    fn op(&self) -> &'static str {
        "target-assign"
    }
    fn inputs(&self, params: &serde_json::Value, sizes: Sizes) -> Result<BoxedStrategy<TensorMap>> {
        check_params(self.op(), params)?;
        let p: TargetAssignParams = parse_params(params, "params")?;
        let profile = p.profile;
        Ok((sizes.extent(2, 4), sizes.extent(2, 4))
            .prop_flat_map(move |(n_y, n_x)| {
                let anchors = anchors_of(&patch(profile, n_y, n_x));
                (
                    Just(anchors.clone()),
                    gt_for(anchors, sizes.extent(1, 2), sizes.extent(1, 3)),
                )
            })
            .prop_map(|(anchors, (gt, classes))| {
                map_of([
                    ("anchors", anchors),
                    ("gt_boxes", gt),
                    ("gt_classes", classes),
                ])
            })
            .boxed())
    }
}

/// The detection loss: the profile's parameters; anchors of a 2–3 × 2–3 patch, labels
/// and targets from the oracle's own `target-assign` on random ground truth (as
/// above); class and direction logits with ties, box codes at the targets plus
/// quarter-step offsets (0 included: the L1 kink) or generic; five cotangents.
pub struct DetLossStrategy;

impl OpStrategy for DetLossStrategy {
    fn op(&self) -> &'static str {
        "det-loss"
    }
    fn inputs(&self, params: &serde_json::Value, sizes: Sizes) -> Result<BoxedStrategy<TensorMap>> {
        check_params(self.op(), params)?;
        let p: DetLossParams = parse_params(params, "params")?;
        let profile = p.profile;
        let mut tp = TargetAssignParams::for_profile(profile);
        tp.coder = p.coder;
        let tp = params_json(&tp);
        Ok((sizes.extent(2, 3), sizes.extent(2, 3), sizes.extent(1, 2))
            .prop_flat_map(move |(n_y, n_x, b)| {
                let anchors = anchors_of(&patch(profile, n_y, n_x));
                let a = anchors.len() / 7;
                let k = anchors.shape()[2];
                (
                    Just(anchors.clone()),
                    gt_for(anchors, b..=b, sizes.extent(1, 3)),
                    values(vec![b, a, k], -4.0, 2.0),
                    values(vec![b, a, 7], -0.25, 0.25),
                    values(vec![b, a, 2], -2.0, 2.0),
                    vec(-1.0..1.0f64, 5),
                )
            })
            .prop_map(move |(anchors, (gt, classes), cls, offsets, dir, d)| {
                let assigned = by_name("target-assign")
                    .and_then(|op| {
                        op.run(
                            &tp,
                            &map_of([
                                ("anchors", anchors.clone()),
                                ("gt_boxes", gt),
                                ("gt_classes", classes),
                            ]),
                            "det-loss strategy",
                        )
                    })
                    .expect("the assignment of a generated case runs");
                let labels = assigned["labels"].clone();
                let targets = assigned["box_targets"].clone();
                let codes = &targets + &offsets;
                let mut map = map_of([
                    ("cls_logits", cls),
                    ("box_codes", codes),
                    ("dir_logits", dir),
                    ("anchors", anchors),
                    ("labels", labels),
                    ("box_targets", targets),
                ]);
                for (t, v) in ["l_cls", "l_reg_l1", "l_reg_iou", "l_dir", "l_det"]
                    .iter()
                    .zip(d)
                {
                    map.insert(format!("d_{t}"), scalar(v));
                }
                map
            })
            .boxed())
    }
}

/// Eq. 5: the profile's assembly with its weights or quarter-step ones (0 included);
/// every term 0, a quarter step or generic in [0, 4].
pub struct TotalLossStrategy;

impl OpStrategy for TotalLossStrategy {
    fn op(&self) -> &'static str {
        "total-loss"
    }
    fn params(&self, profile: Profile, _sizes: Sizes) -> BoxedStrategy<serde_json::Value> {
        prop_oneof![Just(None), vec(value(0.0, 2.0), 7).prop_map(Some)]
            .prop_map(move |lambdas| {
                let mut p = TotalLossParams::for_profile(profile);
                if let Some(l) = lambdas {
                    p.lambda_depth = l[0];
                    p.lambda_cls = l[1];
                    p.lambda_reg_l1 = l[2];
                    p.lambda_reg_iou = l[3];
                    p.lambda_dir = l[4];
                    p.lambda_im = l[5];
                    p.lambda_2d = l[6];
                }
                params_json(&p)
            })
            .boxed()
    }
    fn inputs(
        &self,
        params: &serde_json::Value,
        _sizes: Sizes,
    ) -> Result<BoxedStrategy<TensorMap>> {
        check_params(self.op(), params)?;
        Ok((vec(value(0.0, 4.0), TERM_NAMES.len()), -2.0..2.0f64)
            .prop_map(|(terms, d)| {
                let mut map: TensorMap = TERM_NAMES
                    .iter()
                    .zip(terms)
                    .map(|(n, v)| (n.to_string(), scalar(v)))
                    .collect();
                map.insert("d_L".into(), scalar(d));
                map
            })
            .boxed())
    }
}

/// Inference decoding: the profile's parameters; 1–3 anchors, codes and logits with
/// ties (direction bins tie: the lowest wins), 1–3 classes; both cotangents.
pub struct DecodeDetectionsStrategy;

impl OpStrategy for DecodeDetectionsStrategy {
    fn op(&self) -> &'static str {
        "decode-detections"
    }
    fn inputs(&self, params: &serde_json::Value, sizes: Sizes) -> Result<BoxedStrategy<TensorMap>> {
        check_params(self.op(), params)?;
        let bins = params["num_dir_bins"].as_u64().unwrap_or(2) as usize;
        Ok((sizes.extent(1, 3), sizes.extent(1, 3))
            .prop_flat_map(move |(n, c)| {
                (
                    vec(a_box(), n),
                    values(vec![n, 7], -1.0, 1.0),
                    values(vec![n, bins], -2.0, 2.0),
                    values(vec![n, c], -4.0, 4.0),
                    values(vec![n, 7], -1.0, 1.0),
                    values(vec![n, c], -1.0, 1.0),
                )
            })
            .prop_map(|(anchors, codes, dir, cls, db, ds)| {
                map_of([
                    ("anchors", boxes(anchors)),
                    ("box_codes", codes),
                    ("dir_logits", dir),
                    ("cls_logits", cls),
                    ("d_boxes", db),
                    ("d_scores", ds),
                ])
            })
            .boxed())
    }
}

/// Rotated BEV NMS: the profile's rule with the score threshold and IoU threshold on
/// quarter steps (so that scores and overlaps meet them exactly) and pre/post limits
/// of 1–6; 1–6 boxes (copies, touching and far-away partners of the first, or
/// independent), scores with ties, 1–3 classes.
pub struct NmsBevStrategy;

impl OpStrategy for NmsBevStrategy {
    fn op(&self) -> &'static str {
        "nms-bev"
    }
    fn params(&self, profile: Profile, _sizes: Sizes) -> BoxedStrategy<serde_json::Value> {
        (
            prop_oneof![Just(0.0), Just(0.25), Just(0.5)],
            prop_oneof![Just(0.25), Just(0.5), Just(1.0)],
            1usize..=6,
            1usize..=6,
        )
            .prop_map(move |(score, iou, pre, post)| {
                let mut p = NmsParams::for_profile(profile);
                p.score_thresh = score;
                p.iou_thresh = iou;
                p.pre_max_size = pre;
                p.post_max_size = post;
                params_json(&p)
            })
            .boxed()
    }
    fn inputs(&self, params: &serde_json::Value, sizes: Sizes) -> Result<BoxedStrategy<TensorMap>> {
        check_params(self.op(), params)?;
        Ok((a_box(), sizes.extent(1, 6), sizes.extent(1, 3))
            .prop_flat_map(|(first, n, c)| (vec(a_partner(first), n), values(vec![n, c], 0.0, 1.0)))
            .prop_map(|(b, scores)| map_of([("boxes", boxes(b)), ("scores", scores)]))
            .boxed())
    }
}

/// KITTI evaluation: the profile's classes, metrics and overlap sets; 1–3 synthetic
/// KITTI-like frames (the op's own scene generator under a drawn seed: objects of
/// every class, truncation and occlusion levels, DontCare regions, matched and false
/// detections), some detections dropped. Its values are drawn by the scene generator,
/// so shrinking reduces the frames and detections but not the values.
pub struct KittiEvalStrategy;

impl OpStrategy for KittiEvalStrategy {
    fn op(&self) -> &'static str {
        "kitti-eval"
    }
    fn inputs(&self, params: &serde_json::Value, sizes: Sizes) -> Result<BoxedStrategy<TensorMap>> {
        check_params(self.op(), params)?;
        Ok((any::<u64>(), sizes.extent(1, 3), vec(any::<bool>(), 16))
            .prop_map(|(seed, frames, drop)| {
                let frames = synthetic_frames(&mut SeededRng::new(seed), frames, 3.0, 5.0);
                let (gt, det) = frames_to_rows(&frames);
                let keep: Vec<usize> = (0..det.nrows())
                    .filter(|&i| !drop.get(i).copied().unwrap_or(false))
                    .collect();
                let det = det.select(ndarray::Axis(0), &keep);
                map_of([("gt", gt.into_dyn()), ("det", det.into_dyn())])
            })
            .boxed())
    }
}
