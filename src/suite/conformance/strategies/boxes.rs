//! Strategies of the box ops (supp. Eqs. S1, S2): decoding, pairwise IoU, IoU loss
//! (encoding and elementwise IoU are in the parent module).

use ndarray::Array1;
use proptest::collection::vec;
use proptest::prelude::*;

use super::{a_box, a_partner, boxes, check_params, map_of, values, OpStrategy};
use crate::conformance::Sizes;
use crate::registry::by_name;
use crate::tensor::TensorMap;
use crate::Result;

/// Supp. Eq. S1, decoding: 1–3 anchors with codes of quarter steps in [−1, 1]
/// (zero codes: the anchor itself) or generic.
pub struct BoxDecodeStrategy;

impl OpStrategy for BoxDecodeStrategy {
    fn op(&self) -> &'static str {
        "box-decode"
    }
    fn inputs(&self, params: &serde_json::Value, sizes: Sizes) -> Result<BoxedStrategy<TensorMap>> {
        check_params(self.op(), params)?;
        Ok(sizes
            .extent(1, 3)
            .prop_flat_map(|n| {
                (
                    vec(a_box(), n),
                    values(vec![n, 7], -1.0, 1.0),
                    values(vec![n, 7], -1.0, 1.0),
                )
            })
            .prop_map(|(anchors, codes, d)| {
                map_of([
                    ("codes", codes),
                    ("anchors", boxes(anchors)),
                    ("d_boxes", d),
                ])
            })
            .boxed())
    }
}

/// Supp. Eq. S2, pairwise: 1–3 × 1–3 boxes, the second set made of copies, touching
/// neighbours and far-away moves of the first (identical, touching and disjoint
/// pairs) or independent boxes.
pub struct Iou3dPairwiseStrategy;

impl OpStrategy for Iou3dPairwiseStrategy {
    fn op(&self) -> &'static str {
        "iou3d-pairwise"
    }
    fn inputs(&self, params: &serde_json::Value, sizes: Sizes) -> Result<BoxedStrategy<TensorMap>> {
        check_params(self.op(), params)?;
        Ok((vec(a_box(), sizes.extent(1, 3)), sizes.extent(1, 3))
            .prop_flat_map(|(a, m)| {
                let first = a[0];
                let n = a.len();
                (
                    Just(a),
                    vec(a_partner(first), m),
                    values(vec![n, m], -1.0, 1.0),
                )
            })
            .prop_map(|(a, b, d)| {
                map_of([("boxes_a", boxes(a)), ("boxes_b", boxes(b)), ("d_iou", d)])
            })
            .boxed())
    }
}

/// Supp. Eq. S2, the loss: 1–3 anchors and ground truths (independent, or the ground
/// truth equal to the anchor), predictions whose codes are those of the ground truth
/// (IoU 1), of a nearby box or generic; weights 0, 1 or generic.
pub struct IouLossStrategy;

impl OpStrategy for IouLossStrategy {
    fn op(&self) -> &'static str {
        "iou-loss"
    }
    fn inputs(&self, params: &serde_json::Value, sizes: Sizes) -> Result<BoxedStrategy<TensorMap>> {
        check_params(self.op(), params)?;
        // The loss's coder parameters are box-encode's.
        let coder = params["coder"].clone();
        Ok(sizes
            .extent(1, 3)
            .prop_flat_map(|n| {
                (
                    vec(
                        a_box().prop_flat_map(|b| (Just(b), prop_oneof![a_box(), Just(b)])),
                        n,
                    ),
                    vec((0usize..3, values(vec![7], -0.25, 0.25)), n),
                    vec(prop_oneof![Just(0.0), Just(1.0), 0.0..2.0f64], n),
                    values(vec![n], -1.0, 1.0),
                )
            })
            .prop_map(move |(pairs, moves, w, d)| {
                let (gt, anchors): (Vec<_>, Vec<_>) = pairs.into_iter().unzip();
                let (gt, anchors) = (boxes(gt), boxes(anchors));
                // The codes of the ground truth against its anchor, from the oracle's
                // own encoder, then moved.
                let codes = by_name("box-encode")
                    .and_then(|op| {
                        op.run(
                            &coder,
                            &map_of([("boxes", gt.clone()), ("anchors", anchors.clone())]),
                            "iou-loss strategy",
                        )
                    })
                    .expect("encoding a generated case runs")["codes"]
                    .clone();
                let mut deltas = codes;
                for (i, (kind, m)) in moves.iter().enumerate() {
                    for j in 0..7 {
                        deltas[[i, j]] = match kind {
                            0 => deltas[[i, j]],
                            1 => deltas[[i, j]] + m[j],
                            _ => m[j] * 4.0,
                        };
                    }
                }
                map_of([
                    ("deltas", deltas),
                    ("anchors", anchors),
                    ("gt_boxes", gt),
                    ("weights", Array1::from(w).into_dyn()),
                    ("d_loss", d),
                ])
            })
            .boxed())
    }
}
