//! Registry adapter for `L_det` ([`crate::head3d::det_loss`]).

use ndarray::{Array0, Array1, Array3, ArrayD, Ix0, Ix2, Ix3, Ix5};

use crate::float32::F32Judgement;
use crate::gradcheck::Tolerance;
use crate::head3d::anchors::{anchors_from_tensor, generate, AnchorParams};
use crate::head3d::det_loss::{backward, forward, DetLossCotangents, DetLossInputs, DetLossParams};
use crate::head3d::target_assign::op::random_gt;
use crate::head3d::target_assign::{assign, gt_from_tensors, TargetAssignParams};
use crate::profile::Profile;
use crate::registry::{parse_params, reject_unknown_inputs, ExampleSize, Op, OpInfo, TensorDoc};
use crate::rng::SeededRng;
use crate::tensor::{take, to_dyn, TensorMap};
use crate::{Error, Result};

/// `L_det` in the registry.
pub struct DetLossOp;

/// Sums of up to millions of terms in a fixed order: 1e-12 relative for an f64
/// implementation summing in another order; gradients are per-element closed forms.
pub const TOLERANCE: Tolerance = Tolerance::new(1e-13, 1e-11);
/// Gradients: per-element closed forms, plus the IoU term's exact gradient.
pub const GRADIENT_TOLERANCE: Tolerance = Tolerance::new(1e-13, 1e-10);

const ANCHOR_LAYOUT: &str = "(n_y, n_x, C, R, 7) [x, y, z, dx, dy, dz, heading]";

/// The five scalar outputs, in the order of [`DetLossCotangents`].
pub const TERMS: [&str; 5] = ["l_cls", "l_reg_l1", "l_reg_iou", "l_dir", "l_det"];

const TENSORS: &[TensorDoc] = &[
    TensorDoc::input(
        "cls_logits",
        "(B, A, K)",
        "class logits x (the head's (B, n_y, n_x, C R K) reshaped)",
    ),
    TensorDoc::input(
        "box_codes",
        "(B, A, 7)",
        "box regression delta_p, coder column order",
    ),
    TensorDoc::input("dir_logits", "(B, A, 2)", "direction logits"),
    TensorDoc::fixed_input("anchors", ANCHOR_LAYOUT, "the anchor set xi_a"),
    TensorDoc::fixed_input(
        "labels",
        "(B, A)",
        "-1 ignored, 0 negative, 1..=K positive (op `target-assign`)",
    )
    .integer(),
    TensorDoc::fixed_input(
        "box_targets",
        "(B, A, 7)",
        "encoded targets t (read at positives)",
    ),
    TensorDoc::cotangent("d_l_cls", "()", "seed gradient of l_cls"),
    TensorDoc::cotangent("d_l_reg_l1", "()", "seed gradient of l_reg_l1"),
    TensorDoc::cotangent("d_l_reg_iou", "()", "seed gradient of l_reg_iou"),
    TensorDoc::cotangent("d_l_dir", "()", "seed gradient of l_dir"),
    TensorDoc::cotangent("d_l_det", "()", "seed gradient of l_det"),
    TensorDoc::output("l_cls", "()", "L_cls, normalised, before lambda_cls"),
    TensorDoc::output(
        "l_reg_l1",
        "()",
        "L_reg^L1, normalised, before lambda_reg^L1",
    ),
    TensorDoc::output(
        "l_reg_iou",
        "()",
        "L_reg^IoU, normalised, before lambda_reg^IoU",
    ),
    TensorDoc::output("l_dir", "()", "L_dir, normalised, before lambda_dir"),
    TensorDoc::output("l_det", "()", "L_det = sum of lambda_t L_t (Eq. 5)"),
    TensorDoc::output("num_pos", "(B)", "positive anchors per sample N_b").integer(),
    TensorDoc::output(
        "dir_targets",
        "(B, A)",
        "direction bin of each positive, -1 elsewhere",
    )
    .integer(),
    TensorDoc::gradient("d_cls_logits", "(B, A, K)", "d(sum_t d_t L_t)/dx"),
    TensorDoc::gradient("d_box_codes", "(B, A, 7)", "d(sum_t d_t L_t)/d delta_p"),
    TensorDoc::gradient("d_dir_logits", "(B, A, 2)", "d(sum_t d_t L_t)/d logits"),
];

fn scalar(v: f64) -> ArrayD<f64> {
    Array0::from_elem((), v).into_dyn()
}

impl Op for DetLossOp {
    fn info(&self) -> OpInfo {
        OpInfo {
            name: "det-loss",
            id: "det_loss",
            equation: "Eq. 5 (L_det)",
            title: "3D detection loss: focal L_cls, L1 / smooth-L1, IoU and direction terms",
            spec_page: "spec/detection_head.md",
            module: "liga_ref::det_loss",
            tensors: TENSORS,
        }
    }
    fn default_params(&self, profile: Profile) -> serde_json::Value {
        serde_json::to_value(DetLossParams::for_profile(profile)).expect("params serialize")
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
        let p: DetLossParams = parse_params(params, source)?;
        reject_unknown_inputs(self, inputs, source)?;
        let cls = take::<Ix3>(inputs, "cls_logits", "(B, A, K)", source)?;
        let codes = take::<Ix3>(inputs, "box_codes", "(B, A, 7)", source)?;
        let dir = take::<Ix3>(inputs, "dir_logits", "(B, A, 2)", source)?;
        let anchors = take::<Ix5>(inputs, "anchors", ANCHOR_LAYOUT, source)?;
        let labels = take::<Ix2>(inputs, "labels", "(B, A)", source)?;
        let targets = take::<Ix3>(inputs, "box_targets", "(B, A, 7)", source)?;
        let (flat, n_c, _) = anchors_from_tensor(anchors.view())?;
        if cls.shape()[2] != n_c {
            return Err(Error::shape(
                "cls_logits",
                format!("(B, A, K) with K = {n_c}, the anchors' class count"),
                cls.shape(),
            ));
        }
        let x = DetLossInputs {
            cls_logits: cls.view(),
            box_codes: codes.view(),
            dir_logits: dir.view(),
            anchors: &flat,
            labels: labels.view(),
            box_targets: targets.view(),
        };
        let f = forward(&p, &x)?;
        let mut out = TensorMap::new();
        for (name, v) in TERMS
            .iter()
            .zip([f.l_cls, f.l_reg_l1, f.l_reg_iou, f.l_dir, f.l_det])
        {
            out.insert((*name).into(), scalar(v));
        }
        out.insert(
            "num_pos".into(),
            to_dyn(Array1::from_iter(f.num_pos.iter().map(|&n| n as f64))),
        );
        out.insert("dir_targets".into(), to_dyn(f.dir_targets));
        let given: Vec<&str> = TERMS
            .iter()
            .copied()
            .filter(|t| inputs.contains_key(&format!("d_{t}")))
            .collect();
        if given.is_empty() {
            return Ok(out);
        }
        if given.len() != TERMS.len() {
            let missing: Vec<String> = TERMS
                .iter()
                .filter(|t| !given.contains(t))
                .map(|t| format!("d_{t}"))
                .collect();
            return Err(Error::MissingTensor {
                name: missing.join(", "),
                file: format!("{source} (the backward needs all five cotangents)"),
            });
        }
        let mut seeds = [0.0; 5];
        for (s, t) in seeds.iter_mut().zip(TERMS) {
            *s = *take::<Ix0>(inputs, &format!("d_{t}"), "()", source)?
                .first()
                .expect("scalar");
        }
        let d = DetLossCotangents {
            d_l_cls: seeds[0],
            d_l_reg_l1: seeds[1],
            d_l_reg_iou: seeds[2],
            d_l_dir: seeds[3],
            d_l_det: seeds[4],
        };
        let g = backward(&p, &x, &d)?;
        out.insert("d_cls_logits".into(), to_dyn(g.d_cls_logits));
        out.insert("d_box_codes".into(), to_dyn(g.d_box_codes));
        out.insert("d_dir_logits".into(), to_dyn(g.d_dir_logits));
        Ok(out)
    }
    fn example_inputs(
        &self,
        params: &serde_json::Value,
        size: ExampleSize,
        seed: u64,
        with_cotangents: bool,
    ) -> Result<TensorMap> {
        let p: DetLossParams = parse_params(params, "params")?;
        p.validate()?;
        let mut ap = AnchorParams::for_profile(p.profile);
        let count = match size {
            ExampleSize::Toy => {
                ap.range = [2.0, -6.0, -3.0, 14.0, 6.0, 1.0];
                ap.grid = [4, 4];
                3
            }
            ExampleSize::Paper => 40,
        };
        let anchors = generate(&ap)?;
        let mut rng = SeededRng::new(seed);
        let (boxes, classes) = random_gt(&mut rng, 1, count, &ap.range);
        let (flat, n_c, n_r) = anchors_from_tensor(anchors.view())?;
        let mut tp = TargetAssignParams::for_profile(p.profile);
        tp.coder = p.coder;
        let gt = gt_from_tensors(boxes.view(), classes.view(), n_c)?;
        let a = assign(&tp, &flat, n_c, n_r, &gt)?;
        let inputs = predictions_near_targets(&mut rng, &a.labels, &a.box_targets, n_c);
        let mut map = TensorMap::new();
        map.insert("cls_logits".into(), to_dyn(inputs.0));
        map.insert("box_codes".into(), to_dyn(inputs.1));
        map.insert("dir_logits".into(), to_dyn(inputs.2));
        map.insert("anchors".into(), to_dyn(anchors));
        map.insert("labels".into(), to_dyn(a.labels));
        map.insert("box_targets".into(), to_dyn(a.box_targets));
        if with_cotangents {
            for t in TERMS {
                map.insert(
                    format!("d_{t}"),
                    scalar(if t == "l_det" { 1.0 } else { 0.0 }),
                );
            }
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
        let p: DetLossParams = parse_params(params, source)?;
        p.validate()?;
        let cls = take::<Ix3>(inputs, "cls_logits", "(B, A, K)", source)?;
        let codes = take::<Ix3>(inputs, "box_codes", "(B, A, 7)", source)?;
        let dir = take::<Ix3>(inputs, "dir_logits", "(B, A, 2)", source)?;
        let anchors = take::<Ix5>(inputs, "anchors", ANCHOR_LAYOUT, source)?;
        let labels = take::<Ix2>(inputs, "labels", "(B, A)", source)?;
        let targets = take::<Ix3>(inputs, "box_targets", "(B, A, 7)", source)?;
        let (flat, _, _) = anchors_from_tensor(anchors.view())?;
        let x = DetLossInputs {
            cls_logits: cls.view(),
            box_codes: codes.view(),
            dir_logits: dir.view(),
            anchors: &flat,
            labels: labels.view(),
            box_targets: targets.view(),
        };
        // The oracle's run validates everything the model reads.
        let f = forward(&p, &x)?;
        let l = [f.l_cls, f.l_reg_l1, f.l_reg_iou, f.l_dir, f.l_det];
        let d = if results.contains_key("d_box_codes") {
            let mut s = [0.0; 5];
            for (v, t) in s.iter_mut().zip(TERMS) {
                *v = take::<Ix0>(inputs, &format!("d_{t}"), "()", source)?[()];
            }
            Some(DetLossCotangents {
                d_l_cls: s[0],
                d_l_reg_l1: s[1],
                d_l_reg_iou: s[2],
                d_l_dir: s[3],
                d_l_det: s[4],
            })
        } else {
            None
        };
        let j = crate::head3d::det_loss::f32_model::judge(
            &p,
            &x,
            d.as_ref(),
            l,
            results.get("d_box_codes"),
        )?;
        Ok(Some(j))
    }
    /// `dir_bin_boundary` cases put headings exactly on a direction-bin boundary: an exact decision that a perturbation of the inputs moves
    /// (`spec/fixtures.md`, "Reproducibility"; added by issue 14).
    fn reproducibility(&self) -> crate::registry::Reproducibility {
        crate::registry::Reproducibility {
            exempt_flags: &["dir_bin_boundary"],
            exact_inputs: &[],
        }
    }
}

/// Random head outputs: class logits in `[−4, 2]`, direction logits in `[−2, 2]`, and box
/// codes within `±[0.02, 0.2]` of the target on positives (`±0.2` of 0 elsewhere), so that
/// no regression residual sits on a kink.
pub fn predictions_near_targets(
    rng: &mut SeededRng,
    labels: &ndarray::Array2<f64>,
    targets: &Array3<f64>,
    n_class: usize,
) -> (Array3<f64>, Array3<f64>, Array3<f64>) {
    let (n_b, n_a) = labels.dim();
    let mut cls = Array3::zeros((n_b, n_a, n_class));
    let mut codes = Array3::zeros((n_b, n_a, 7));
    let mut dir = Array3::zeros((n_b, n_a, 2));
    for b in 0..n_b {
        for a in 0..n_a {
            for k in 0..n_class {
                cls[[b, a, k]] = rng.uniform(-4.0, 2.0);
            }
            for k in 0..7 {
                let off = rng.uniform(0.02, 0.2) * if rng.below(2) == 0 { -1.0 } else { 1.0 };
                codes[[b, a, k]] = if labels[[b, a]] > 0.0 {
                    targets[[b, a, k]] + off
                } else {
                    off
                };
            }
            for k in 0..2 {
                dir[[b, a, k]] = rng.uniform(-2.0, 2.0);
            }
        }
    }
    (cls, codes, dir)
}
