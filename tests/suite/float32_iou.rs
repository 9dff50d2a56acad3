//! The float32 error models of the rotated IoU ops, the IoU loss and the BEV NMS
//! (issue 15; `spec/iou3d.md` and `spec/evaluation.md`, "Float32 error model"): the
//! bounds hold for float32-rounded evaluations, decisions planted at their margin are
//! exempt and ones away from it are not, and `compare --precision f32` judges the
//! ops' example inputs.

use std::fs;
use std::path::{Path, PathBuf};

use liga_ref::boxes::Box3d;
use liga_ref::iou3d::f32_model::{pair_errors, rounding_errors};
use liga_ref::iou3d::{iou_pair, Iou3dParams};
use liga_ref::npz::{read_npz, write_npz};
use liga_ref::profile::Profile;
use liga_ref::registry;
use liga_ref::tensor::TensorMap;

use crate::common;
use common::{cli, text, to_f32};

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("liga-ref-f32c-{}-{name}", std::process::id()));
    let _ = fs::remove_dir_all(&dir);
    fs::create_dir_all(&dir).unwrap();
    dir
}

fn bx(a: [f64; 7]) -> Box3d {
    Box3d::from_array(a)
}

/// A pair's gradient piece is unstable exactly when a corner is within the float32
/// error of the other box's boundary (or z faces within their error): planted at the
/// margin (a tie; 1e-6 m from one) it is flagged, 1e-3 m away it is not.
#[test]
fn a_contact_within_the_float32_error_is_unstable_and_one_a_millimetre_away_is_not() {
    let p = Iou3dParams::for_profile(Profile::Paper);
    let a = bx([0.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0]);
    let judge = |b: &Box3d| pair_errors(&p, &a, b, &rounding_errors(&a), &rounding_errors(b));
    // Collinear long edges (an exact tie, a kink in f64).
    let tie = bx([1.0, 0.0, 0.3, 2.0, 2.0, 2.0, 0.0]);
    assert!(iou_pair(&p, &a, &tie).nondifferentiable);
    assert!(judge(&tie).unstable);
    // Not a kink in f64, but 1e-6 m from one: float32 (corner error ~2e-6 m) can flip it.
    let near = bx([1.0, 1e-6, 0.3, 2.0, 2.0, 2.0, 0.0]);
    assert!(!iou_pair(&p, &a, &near).nondifferentiable);
    let pe = judge(&near);
    assert!(
        pe.unstable && pe.corner > 1e-7 && pe.corner < 1e-5,
        "{pe:?}"
    );
    // A millimetre away: stable, and the IoU allowance is well below the millimetre's
    // effect on the IoU (1.7e-4 here; the allowance 1.6e-5).
    let away = bx([1.0, 1e-3, 0.3, 2.0, 2.0, 2.0, 0.0]);
    let pe = judge(&away);
    assert!(!pe.unstable && !pe.separated, "{pe:?}");
    let moved = iou_pair(&p, &a, &near).iou - iou_pair(&p, &a, &away).iou;
    assert!(4.0 * pe.iou < 0.2 * moved.abs(), "{pe:?} {moved}");
    // Tied top faces with a generic BEV overlap: unstable through the height; 1 cm
    // lower, stable.
    let tops = bx([0.5, 0.3, 0.5, 2.0, 1.0, 1.0, 0.4]);
    assert!(judge(&tops).unstable);
    let lower = bx([0.5, 0.3, 0.49, 2.0, 1.0, 1.0, 0.4]);
    assert!(!judge(&lower).unstable);
    // Separated by far more than the error: stable, zero gradient.
    let far = bx([2.1, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0]);
    let pe = judge(&far);
    assert!(pe.separated && !pe.unstable);
    // Separated by 1e-7 m: within the error, unstable.
    let close = bx([2.0 + 1e-7, 0.3, 0.0, 2.0, 1.0, 2.0, 0.0]);
    let pe = judge(&close);
    assert!(pe.unstable && !pe.separated, "{pe:?}");
}

/// `compare --precision f32` on an op's toy example inputs: a float32-rounded oracle
/// run passes; the run on inputs whose `input` has every `field` moved by `shift`
/// fails (exit 1). Returns the passing run's output.
fn compare_round_trip(
    op_name: &str,
    profile: &str,
    input: &str,
    field: usize,
    shift: f64,
) -> String {
    let dir = scratch(op_name);
    let (inp, good, bad) = (
        dir.join("in.npz"),
        dir.join("good.npz"),
        dir.join("bad.npz"),
    );
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let o = cli(&[
        "inputs",
        op_name,
        "--profile",
        profile,
        "--seed",
        "3",
        "--out",
        &s(&inp),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let op = registry::by_name(op_name).unwrap();
    let prof = if profile == "paper" {
        Profile::Paper
    } else {
        Profile::Upstream
    };
    let params = op.default_params(prof);
    let inputs = read_npz(&inp).unwrap();
    write_npz(
        &good,
        &to_f32(&op.run(&params, &to_f32(&inputs), "f32").unwrap()),
    )
    .unwrap();
    let mut shifted = inputs.clone();
    let t = shifted.get_mut(input).unwrap();
    let cols = t.shape()[1];
    for (k, v) in t.iter_mut().enumerate() {
        if k % cols == field {
            *v += shift;
        }
    }
    write_npz(&bad, &op.run(&params, &shifted, "shifted").unwrap()).unwrap();
    let args = |cand: &Path| {
        let c = s(cand);
        let i = s(&inp);
        cli(&[
            "compare",
            op_name,
            "--profile",
            profile,
            "--inputs",
            &i,
            "--candidate",
            &c,
            "--precision",
            "f32",
        ])
    };
    let o = args(&good);
    assert!(o.status.success(), "{}", text(&o));
    let ok = text(&o);
    let o = args(&bad);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    let _ = fs::remove_dir_all(&dir);
    ok
}

#[test]
fn compare_in_float32_mode_judges_the_iou_examples() {
    for op in ["iou3d-pairwise", "iou3d-elementwise"] {
        for profile in ["paper", "upstream"] {
            // A millimetre along x of every first box.
            let out = compare_round_trip(op, profile, "boxes_a", 0, 1e-3);
            assert!(out.contains("float32 error model of `iou3d_"), "{out}");
        }
    }
}

/// The IoU loss: a prediction equal to its ground truth (a kink: every face tied) has
/// its `d_deltas` row exempt; one 2 cm, 5 cm and 0.1 rad off has not, and upstream's central
/// difference is never exempt (the IoU it differences is continuous).
#[test]
fn the_loss_exempts_the_exact_gradient_of_a_perfect_prediction_only() {
    use liga_ref::box_coder::encode;
    use liga_ref::tensor::to_dyn;
    let op = registry::by_name("iou-loss").unwrap();
    for profile in [Profile::Paper, Profile::Upstream] {
        let params = op.default_params(profile);
        let coder: liga_ref::box_coder::BoxCoderParams =
            serde_json::from_value(params["coder"].clone()).unwrap();
        let anchor = bx([20.0, 3.0, -1.0, 3.9, 1.6, 1.56, 0.0]);
        let gt = bx([20.3, 3.2, -0.9, 4.1, 1.7, 1.5, 0.3]);
        let off = bx([20.32, 3.2, -0.95, 4.1, 1.7, 1.5, 0.4]);
        let deltas = encode(&coder, &[gt, off], &[anchor, anchor]).unwrap();
        let mut inputs = TensorMap::new();
        inputs.insert("deltas".into(), to_dyn(deltas));
        let rows = liga_ref::boxes::boxes_to_rows;
        inputs.insert("anchors".into(), to_dyn(rows(&[anchor, anchor])));
        inputs.insert("gt_boxes".into(), to_dyn(rows(&[gt, gt])));
        inputs.insert("weights".into(), to_dyn(ndarray::arr1(&[1.0, 0.5])));
        inputs.insert("d_loss".into(), to_dyn(ndarray::arr1(&[1.0, 1.0])));
        let results = op.run(&params, &inputs, "test").unwrap();
        let j = op.f32_model(&params, &inputs, &results).unwrap().unwrap();
        j.check_covers("iou_loss", &results).unwrap();
        // decode(encode(g)) equals g to rounding, so the first prediction is at the kink
        // to within far less than the float32 error.
        let exempt: Vec<usize> = j.tensors["d_deltas"].unstable.iter().copied().collect();
        assert_eq!(exempt, (0..7).collect::<Vec<_>>(), "{profile:?}");
        assert!(j.tensors["d_deltas_upstream_fd"].unstable.is_empty());
        assert!(j.tensors["loss"].unstable.is_empty());
    }
}

#[test]
fn compare_in_float32_mode_judges_the_loss_example() {
    for profile in ["paper", "upstream"] {
        // 1e-2 of the anchor diagonal (about 4 cm) along the first code.
        let out = compare_round_trip("iou-loss", profile, "deltas", 0, 1e-2);
        assert!(out.contains("float32 error model of `iou_loss`"), "{out}");
    }
}

/// Unstable NMS positions of boxes `rows` with `scores` (one class, or `(N, C)`
/// row-major with `C = scores.len() / rows.len()`).
fn nms_unstable(rows: &[[f64; 7]], scores: &[f64]) -> (usize, Vec<usize>) {
    let classes = scores.len() / rows.len();
    use liga_ref::tensor::to_dyn;
    let op = registry::by_name("nms-bev").unwrap();
    let params = op.default_params(Profile::Upstream);
    let boxes: Vec<Box3d> = rows.iter().map(|r| bx(*r)).collect();
    let mut inputs = TensorMap::new();
    inputs.insert(
        "boxes".into(),
        to_dyn(liga_ref::boxes::boxes_to_rows(&boxes)),
    );
    inputs.insert(
        "scores".into(),
        to_dyn(ndarray::Array2::from_shape_vec((rows.len(), classes), scores.to_vec()).unwrap()),
    );
    let results = op.run(&params, &inputs, "test").unwrap();
    let j = op.f32_model(&params, &inputs, &results).unwrap().unwrap();
    j.check_covers("nms_bev", &results).unwrap();
    let u: Vec<usize> = j.tensors["kept_index"].unstable.iter().copied().collect();
    assert_eq!(
        u,
        j.tensors["kept_score"]
            .unstable
            .iter()
            .copied()
            .collect::<Vec<_>>()
    );
    (results["kept_index"].len(), u)
}

/// NMS: an IoU exactly at the threshold makes its position and every later one
/// unstable, an IoU of 0.3 does not; two different scores that round to the same
/// float32 number in the order the index tie-break reverses are unstable, equal scores
/// are not.
#[test]
fn nms_decisions_at_their_margin_are_unstable_and_clear_ones_are_not() {
    let big = [10.0, 0.0, -1.0, 2.0, 2.0, 1.5, 0.0];
    let at = [10.25, 0.25, -1.0, 1.0, 1.0, 1.5, 0.0]; // IoU 1 / (4 + 1 − 1) = 0.25
    let far = [30.0, 0.0, -1.0, 2.0, 2.0, 1.5, 0.3];
    assert_eq!(
        nms_unstable(&[big, at, far], &[0.9, 0.8, 0.7]),
        (3, vec![1, 2])
    );
    let over = [10.5, 0.25, -1.0, 1.2, 1.0, 1.5, 0.0]; // IoU 1.2 / 4 = 0.3: suppressed
    assert_eq!(
        nms_unstable(&[big, over, far], &[0.9, 0.8, 0.7]),
        (2, vec![])
    );
    // 0.5 + 1e-9 and 0.5 are one float32 number: float32 puts box 0 first. Boxes that
    // cannot suppress each other only swap their two output positions; boxes that
    // overlap beyond the threshold make the whole tail unstable.
    let near = [20.0, 0.0, -1.0, 2.0, 2.0, 1.5, 0.0];
    assert_eq!(
        nms_unstable(&[big, near], &[0.5, 0.5 + 1e-9]),
        (2, vec![0, 1])
    );
    let later = [40.0, 0.0, -1.0, 2.0, 2.0, 1.5, 0.0];
    assert_eq!(
        nms_unstable(&[big, near, later], &[0.5, 0.5 + 1e-9, 0.4]),
        (3, vec![0, 1])
    );
    assert_eq!(
        nms_unstable(&[big, over, later], &[0.5, 0.5 + 1e-9, 0.4]),
        (2, vec![0, 1])
    );
    assert_eq!(nms_unstable(&[big, near], &[0.5, 0.5]), (2, vec![]));
    // A score just below the threshold that rounds onto it: float32 keeps box 1 in
    // class 1, which moves every output of class 2 (box 0 at 0.6): position 1 on.
    assert_eq!(
        nms_unstable(&[big, far], &[0.9, 0.6, 0.1 - 1e-10, 0.0]),
        (2, vec![1])
    );
    // Alone, that flip would lengthen the output: no position exists to exempt, and
    // `verify` reports the float32 candidate's longer output as a shape mismatch
    // (spec/evaluation.md, "Float32 error model": a limitation of position-wise
    // exemption for outputs of data-dependent length).
    assert_eq!(nms_unstable(&[big, far], &[0.9, 0.1 - 1e-10]), (1, vec![]));
}

#[test]
fn compare_in_float32_mode_judges_the_nms_example() {
    // Every score of the first class moved by 1e-3.
    let out = compare_round_trip("nms-bev", "upstream", "scores", 0, 1e-3);
    assert!(out.contains("float32 error model of `nms_bev`"), "{out}");
}
