//! One float32 bound per quantity (issue 19): the ops that decode a box state the
//! decoder's own bound for it, so `iou-loss`'s `pred_boxes` allowance is `box-decode`'s
//! `boxes` allowance for the same codes and anchors, element for element, in both
//! profiles (LiDAR and camera coder frames).

use liga_ref::box_coder::f32_model::{decoded_box_errors, judge_decode};
use liga_ref::boxes::Box3d;
use liga_ref::float32::{Allowance, SAFETY, UNDERFLOW};
use liga_ref::iou_loss::{f32_model, IouLossParams};
use liga_ref::profile::Profile;
use liga_ref::rng::SeededRng;
use ndarray::Array2;

fn scene(seed: u64, n: usize) -> (Vec<[f64; 7]>, Vec<Box3d>, Vec<Box3d>) {
    let mut rng = SeededRng::new(seed);
    let mut boxes = || {
        Box3d::from_array([
            rng.uniform(-40.0, 40.0),
            rng.uniform(-40.0, 40.0),
            rng.uniform(-2.0, 1.0),
            rng.uniform(1.0, 5.0),
            rng.uniform(0.5, 2.5),
            rng.uniform(1.0, 2.0),
            rng.uniform(-3.0, 3.0),
        ])
    };
    let anchors: Vec<Box3d> = (0..n).map(|_| boxes()).collect();
    let gt: Vec<Box3d> = (0..n).map(|_| boxes()).collect();
    let mut rng = SeededRng::new(seed + 1);
    let deltas = (0..n)
        .map(|_| std::array::from_fn(|_| rng.uniform(-0.3, 0.3)))
        .collect();
    (deltas, anchors, gt)
}

#[test]
fn iou_loss_pred_boxes_allowance_is_box_decodes_boxes_allowance() {
    for profile in [Profile::Upstream, Profile::Paper] {
        let params = IouLossParams::for_profile(profile);
        let (deltas, anchors, gt) = scene(19, 12);
        let weights = vec![1.0; anchors.len()];
        let loss = f32_model::judge(&params, &deltas, &anchors, &gt, &weights, None);
        let codes = Array2::from_shape_fn((deltas.len(), 7), |(i, k)| deltas[i][k]);
        let decode = judge_decode(&params.coder, codes.view(), &anchors, None);
        let (Allowance::PerElement(a), Allowance::PerElement(b)) = (
            &loss.tensors["pred_boxes"].allowed,
            &decode.tensors["boxes"].allowed,
        ) else {
            panic!("per-element allowances expected");
        };
        assert_eq!(
            a, b,
            "{profile:?}: iou-loss and box-decode bound a decoded box differently"
        );
        // And both are the decoder's one bound, scaled.
        for (i, t) in deltas.iter().enumerate() {
            let e = decoded_box_errors(&params.coder, t, &anchors[i]);
            for k in 0..7 {
                assert_eq!(
                    a[[i, k]],
                    SAFETY * e[k] + UNDERFLOW,
                    "{profile:?} [{i}, {k}]"
                );
            }
        }
    }
}

/// `decode-detections` decodes its boxes with the decoder's one bound too: its `boxes`
/// allowance is `box-decode`'s for the same codes and anchors in every parameter but the
/// heading, whose allowance adds the direction fix's error to the decoder's (so it is
/// never smaller), in both profiles (LiDAR and camera coder frames).
#[test]
fn decode_detections_boxes_allowance_is_box_decodes_before_the_direction_fix() {
    use liga_ref::box_coder::BoxCoderParams;
    use liga_ref::boxes::boxes_from_rows;
    use liga_ref::registry::{self, ExampleSize};
    let op = registry::by_name("decode-detections").unwrap();
    for profile in [Profile::Upstream, Profile::Paper] {
        let params = op.default_params(profile);
        let inputs = op
            .example_inputs(&params, ExampleSize::Toy, 19, false)
            .unwrap();
        let results = op.run(&params, &inputs, "test").unwrap();
        let judged = op.f32_model(&params, &inputs, &results).unwrap().unwrap();
        let coder: BoxCoderParams = serde_json::from_value(params["coder"].clone()).unwrap();
        let codes = inputs["box_codes"].view().into_dimensionality().unwrap();
        let anchors = boxes_from_rows(
            "anchors",
            inputs["anchors"].view().into_dimensionality().unwrap(),
        )
        .unwrap();
        let decode = judge_decode(&coder, codes, &anchors, None);
        let (Allowance::PerElement(a), Allowance::PerElement(b)) = (
            &judged.tensors["boxes"].allowed,
            &decode.tensors["boxes"].allowed,
        ) else {
            panic!("per-element allowances expected");
        };
        assert!(!anchors.is_empty());
        for i in 0..anchors.len() {
            for k in 0..6 {
                assert_eq!(a[[i, k]], b[[i, k]], "{profile:?} [{i}, {k}]");
            }
            assert!(a[[i, 6]] >= b[[i, 6]], "{profile:?} heading of box {i}");
        }
    }
}
