//! Strategies of the 2D head (Sec. 3.3): anchors, targets, ATSS assignment, loss.

use ndarray::{Array1, Array2, ArrayD};
use proptest::collection::vec;
use proptest::prelude::*;

use super::{check_params, map_of, params_json, scalar, value, values, OpStrategy};
use crate::conformance::Sizes;
use crate::head2d::anchors::{generate, AnchorParams};
use crate::head2d::assign::AssignParams;
use crate::head2d::loss::Loss2dParams;
use crate::head2d::op::{boxes_2d_to_array, example_projection};
use crate::profile::Profile;
use crate::registry::{by_name, parse_params};
use crate::tensor::TensorMap;
use crate::Result;

/// Anchors on 1–3 levels of strides 4, 8, 16 over an image of 8–32 × 8–64 pixels
/// (multiples of 8, so that some levels divide the image and some do not); the
/// profile's scale and centre offset, or scale 2 and offset 0 or 0.5.
pub struct Anchors2dStrategy;

impl OpStrategy for Anchors2dStrategy {
    fn op(&self) -> &'static str {
        "anchors-2d"
    }
    fn params(&self, profile: Profile, sizes: Sizes) -> BoxedStrategy<serde_json::Value> {
        (
            sizes.extent(1, 4),
            sizes.extent(1, 8),
            1usize..=3,
            prop_oneof![Just(None), Just(Some((2.0, 0.0))), Just(Some((2.0, 0.5)))],
        )
            .prop_map(move |(h, w, levels, scale)| {
                let mut p = AnchorParams::for_profile(profile);
                p.image_size = [8 * h, 8 * w];
                p.strides = [4, 8, 16][..levels].to_vec();
                if let Some((s, o)) = scale {
                    p.anchor_scale = s;
                    p.center_offset = o;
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
        Ok(Just(TensorMap::new()).boxed())
    }
}

/// A LiDAR-frame car `(x, y, z, dx, dy, dz, heading)` on quarter steps or generic,
/// its centre in front of the camera: 6–40 m ahead, or 1–3 m (corners behind the near
/// plane), in view or far to the side (outside the image).
fn car() -> impl Strategy<Value = [f64; 7]> {
    (
        prop_oneof![value(6.0, 40.0), value(1.0, 3.0)],
        prop_oneof![value(-8.0, 8.0), value(-40.0, 40.0)],
        value(-1.25, -0.5),
        value(3.5, 4.5),
        value(1.5, 1.75),
        value(1.5, 1.75),
        prop_oneof![Just(0.0), Just(std::f64::consts::FRAC_PI_2), -3.1..3.1f64],
    )
        .prop_map(|(x, y, z, dx, dy, dz, r)| [x, y, z, dx, dy, dz, r])
}

/// The profile's 2D targets for 1–3 cars in view, straddling the near plane or outside
/// the image (degenerate after clipping), with the KITTI-like example camera.
pub struct Targets2dStrategy;

impl OpStrategy for Targets2dStrategy {
    fn op(&self) -> &'static str {
        "targets-2d"
    }
    fn inputs(&self, params: &serde_json::Value, sizes: Sizes) -> Result<BoxedStrategy<TensorMap>> {
        check_params(self.op(), params)?;
        let p = example_projection();
        let projection = Array2::from_shape_fn((3, 4), |(r, c)| p[(r, c)]).into_dyn();
        Ok(vec(car(), sizes.extent(1, 3))
            .prop_map(move |cars| {
                let m = cars.len();
                let rows = ArrayD::from_shape_vec(
                    ndarray::IxDyn(&[m, 7]),
                    cars.into_iter().flatten().collect(),
                )
                .expect("shape");
                map_of([("gt_boxes", rows), ("projection", projection.clone())])
            })
            .boxed())
    }
}

/// Small anchor sets for the assignment and the loss: an image of 16 × 32 or 32 × 64
/// pixels, strides 8 and 16, anchor side 4 strides, offset 0 (10 or 40 anchors).
fn small_anchors() -> impl Strategy<Value = (ArrayD<f64>, ArrayD<f64>, [f64; 2])> {
    prop_oneof![Just([16usize, 32]), Just([32, 64])].prop_map(|size| {
        let ap = AnchorParams {
            profile: Profile::Upstream,
            image_size: size,
            strides: vec![8, 16],
            anchor_scale: 4.0,
            center_offset: 0.0,
        };
        let a = generate(&ap).expect("valid anchor parameters");
        let boxes = boxes_2d_to_array(&a.boxes).into_dyn();
        let num = Array1::from_iter(a.num_level.iter().map(|&n| n as f64)).into_dyn();
        (boxes, num, [size[0] as f64, size[1] as f64])
    })
}

/// 1–3 ground-truth boxes inside an `h × w` image on 2-pixel steps (IoU and distance
/// ties between anchors) with their projected centres (the box centre or generic
/// inside it) and classes `0..k`.
fn gt_2d(
    m: std::ops::RangeInclusive<usize>,
    h: f64,
    w: f64,
    k: usize,
) -> impl Strategy<Value = (ArrayD<f64>, ArrayD<f64>, ArrayD<f64>)> {
    let one = (
        0.0..(w - 4.0),
        0.0..(h - 4.0),
        0.0..1.0f64,
        0.0..1.0f64,
        prop_oneof![Just(None), (0.2..0.8f64, 0.2..0.8f64).prop_map(Some)],
        0..k,
        any::<bool>(),
    )
        .prop_map(move |(x1, y1, fw, fh, c, label, snap)| {
            let s = |v: f64| if snap { (v / 2.0).floor() * 2.0 } else { v };
            let (x1, y1) = (s(x1), s(y1));
            let x2 = (x1 + 4.0 + s(fw * (w - x1 - 4.0))).min(w);
            let y2 = (y1 + 4.0 + s(fh * (h - y1 - 4.0))).min(h);
            let (cx, cy) = match c {
                None => (0.5 * (x1 + x2), 0.5 * (y1 + y2)),
                Some((a, b)) => (x1 + a * (x2 - x1), y1 + b * (y2 - y1)),
            };
            ([x1, y1, x2, y2], [cx, cy], label as f64)
        });
    vec(one, m).prop_map(|rows| {
        let m = rows.len();
        let boxes = Array2::from_shape_fn((m, 4), |(i, j)| rows[i].0[j]).into_dyn();
        let centres = Array2::from_shape_fn((m, 2), |(i, j)| rows[i].1[j]).into_dyn();
        let labels = Array1::from_iter(rows.iter().map(|r| r.2)).into_dyn();
        (boxes, centres, labels)
    })
}

/// ATSS around the projected centres: the profile's rules with top-k 1, 2 or 9 and
/// 1–3 classes; a small anchor set, 1–3 boxes on 2-pixel steps.
pub struct Assign2dStrategy;

impl OpStrategy for Assign2dStrategy {
    fn op(&self) -> &'static str {
        "assign-2d"
    }
    fn params(&self, profile: Profile, _sizes: Sizes) -> BoxedStrategy<serde_json::Value> {
        (prop_oneof![Just(1usize), Just(2), Just(9)], 1usize..=3)
            .prop_map(move |(topk, k)| {
                let mut p = AssignParams::for_profile(profile);
                p.topk = topk;
                p.num_classes = k;
                params_json(&p)
            })
            .boxed()
    }
    fn inputs(&self, params: &serde_json::Value, sizes: Sizes) -> Result<BoxedStrategy<TensorMap>> {
        check_params(self.op(), params)?;
        let p: AssignParams = parse_params(params, "params")?;
        let k = p.num_classes;
        Ok(small_anchors()
            .prop_flat_map(move |(anchors, num, [h, w])| {
                (Just(anchors), Just(num), gt_2d(sizes.extent(1, 3), h, w, k))
            })
            .prop_map(|(anchors, num, (boxes, centres, labels))| {
                map_of([
                    ("anchors", anchors),
                    ("num_level_anchors", num),
                    ("gt_boxes_2d", boxes),
                    ("gt_centers_2d", centres),
                    ("gt_labels", labels),
                ])
            })
            .boxed())
    }
}

/// The 2D loss: the profile's parameters with 1–3 classes; a small anchor set whose
/// labels and assigned boxes come from the oracle's own `assign-2d` on 1–3 random
/// boxes; logits and deltas with ties; four cotangents.
pub struct Loss2dStrategy;

impl OpStrategy for Loss2dStrategy {
    fn op(&self) -> &'static str {
        "loss-2d"
    }
    fn params(&self, profile: Profile, _sizes: Sizes) -> BoxedStrategy<serde_json::Value> {
        (1usize..=3)
            .prop_map(move |k| {
                let mut p = Loss2dParams::for_profile(profile);
                p.num_classes = k;
                params_json(&p)
            })
            .boxed()
    }
    fn inputs(&self, params: &serde_json::Value, sizes: Sizes) -> Result<BoxedStrategy<TensorMap>> {
        check_params(self.op(), params)?;
        let p: Loss2dParams = parse_params(params, "params")?;
        let k = p.num_classes;
        let mut ap = AssignParams::for_profile(p.profile);
        ap.num_classes = k;
        let assign_params = params_json(&ap);
        Ok(small_anchors()
            .prop_flat_map(move |(anchors, num, [h, w])| {
                let a = anchors.shape()[0];
                (
                    (Just(anchors), Just(num), gt_2d(sizes.extent(1, 3), h, w, k)),
                    values(vec![a, k], -2.0, 2.0),
                    values(vec![a, 4, k], -0.5, 0.5),
                    values(vec![a], -2.0, 2.0),
                    vec(-1.0..1.0f64, 4),
                )
            })
            .prop_map(
                move |((anchors, num, (boxes, centres, labels)), cls, deltas, ctr, d)| {
                    let assigned = by_name("assign-2d")
                        .and_then(|op| {
                            op.run(
                                &assign_params,
                                &map_of([
                                    ("anchors", anchors.clone()),
                                    ("num_level_anchors", num),
                                    ("gt_boxes_2d", boxes.clone()),
                                    ("gt_centers_2d", centres),
                                    ("gt_labels", labels),
                                ]),
                                "loss-2d strategy",
                            )
                        })
                        .expect("the assignment of a generated case runs");
                    map_of([
                        ("cls_logits", cls),
                        ("box_deltas", deltas),
                        ("centerness_logits", ctr),
                        ("anchors", anchors),
                        ("gt_boxes_2d", boxes),
                        ("labels", assigned["labels"].clone()),
                        ("assigned_gt", assigned["assigned_gt"].clone()),
                        ("d_loss_cls", scalar(d[0])),
                        ("d_loss_bbox", scalar(d[1])),
                        ("d_loss_centerness", scalar(d[2])),
                        ("d_loss_2d", scalar(d[3])),
                    ])
                },
            )
            .boxed())
    }
}
