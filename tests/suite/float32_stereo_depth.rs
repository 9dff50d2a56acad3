//! The float32 error models of `prob_volume`, `voxel_resample`, `depth_estimate` and
//! `depth_metrics` (issue 15): each holds for float32 evaluations of the op, flags the
//! decisions planted at their margin (and not those well away), and `compare
//! --precision f32` judges the op's toy example inputs through the CLI.

use std::fs;
use std::path::{Path, PathBuf};

use liga_ref::fixtures::{tensors_from_json, Case};
use liga_ref::float32::{F32Judgement, UNIT_ROUNDOFF};
use liga_ref::registry;
use liga_ref::tensor::TensorMap;
use liga_ref::verify::{compare_tensor_f32, read_suite};
use ndarray::{ArrayD, IxDyn};

use crate::common;
use common::{cli, committed, judgement_of, text, to_f32};

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("liga-ref-f32a-{}-{name}", std::process::id()));
    let _ = fs::remove_dir_all(&dir);
    fs::create_dir_all(&dir).unwrap();
    dir
}

/// Failing tensors of `got` (all of the case's results) against `j`.
fn failures_against(j: &F32Judgement, expected: &TensorMap, got: &TensorMap) -> Vec<String> {
    let mut out = Vec::new();
    for (name, e) in expected {
        let t = &j.tensors[name];
        let (cmp, _) = compare_tensor_f32(name, e, &got[name], &t.allowed, &t.unstable);
        if !cmp.passed {
            out.push(cmp.describe());
        }
    }
    out
}

fn expected_of(case: &Case) -> TensorMap {
    let mut expected = tensors_from_json(&case.outputs, "outputs").unwrap();
    expected.extend(tensors_from_json(&case.gradients, "gradients").unwrap());
    expected
}

fn inputs_of(case: &Case) -> TensorMap {
    let mut inputs = tensors_from_json(&case.inputs, "inputs").unwrap();
    inputs.extend(tensors_from_json(&case.cotangents, "cotangents").unwrap());
    inputs
}

/// `params` with every non-integer number rounded to float32 (as a float32 candidate
/// reads them).
fn params_f32(params: &serde_json::Value) -> serde_json::Value {
    use serde_json::Value;
    match params {
        Value::Number(x) if x.is_f64() => serde_json::json!(x.as_f64().unwrap() as f32 as f64),
        Value::Array(a) => Value::Array(a.iter().map(params_f32).collect()),
        Value::Object(o) => {
            Value::Object(o.iter().map(|(k, v)| (k.clone(), params_f32(v))).collect())
        }
        other => other.clone(),
    }
}

/// (a), the general part: every golden case of `op` carries float32 tolerances, and the
/// oracle run on float32-rounded inputs and parameters, its results rounded to float32,
/// passes them.
fn rounded_oracle_passes_every_case(op_name: &str) {
    let file = read_suite(&committed())
        .unwrap()
        .into_iter()
        .find(|f| f.op == op_name)
        .unwrap();
    let op = registry::by_name(op_name).unwrap();
    for (group, case) in file.cases() {
        assert!(case.f32_tolerance.is_some(), "{op_name} case {}", case.id);
        let params = params_f32(&group.params);
        let got = to_f32(&op.run(&params, &to_f32(&inputs_of(case)), "f32").unwrap());
        let bad = failures_against(&judgement_of(case), &expected_of(case), &got);
        assert!(
            bad.is_empty(),
            "{op_name} case {} ({}): {}",
            case.id,
            case.name,
            bad.join("; ")
        );
    }
}

/// (c): `compare --precision f32` on the op's toy example inputs (upstream profile, or
/// `params` when given) passes a float32-rounded oracle run, naming the op's model, and
/// fails the same results with `spoil` applied.
fn compare_judges_toy_inputs(
    op_name: &str,
    id: &str,
    params: Option<serde_json::Value>,
    spoil: &dyn Fn(&mut TensorMap),
) {
    let dir = scratch(&format!("compare-{id}"));
    let (inp, good, bad) = (
        dir.join("in.npz"),
        dir.join("good.npz"),
        dir.join("bad.npz"),
    );
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let op = registry::by_name(op_name).unwrap();
    let params = params.unwrap_or_else(|| op.default_params(liga_ref::profile::Profile::Upstream));
    let params_file = dir.join("params.json");
    fs::write(&params_file, serde_json::to_string(&params).unwrap()).unwrap();
    let o = cli(&[
        "inputs",
        op_name,
        "--params",
        &s(&params_file),
        "--seed",
        "5",
        "--out",
        &s(&inp),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let inputs = liga_ref::npz::read_npz(&inp).unwrap();
    let mut rounded = to_f32(&op.run(&params, &to_f32(&inputs), "f32").unwrap());
    liga_ref::npz::write_npz(&good, &rounded).unwrap();
    spoil(&mut rounded);
    liga_ref::npz::write_npz(&bad, &rounded).unwrap();
    let run = |cand: &Path| {
        cli(&[
            "compare",
            op_name,
            "--params",
            &s(&params_file),
            "--inputs",
            &s(&inp),
            "--candidate",
            &s(cand),
            "--precision",
            "f32",
        ])
    };
    let o = run(&good);
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        text(&o).contains(&format!("float32 error model of `{id}`")),
        "{}",
        text(&o)
    );
    let o = run(&bad);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    let _ = fs::remove_dir_all(&dir);
}

fn model(
    op_name: &str,
    params: &serde_json::Value,
    inputs: &TensorMap,
) -> (TensorMap, F32Judgement) {
    let op = registry::by_name(op_name).unwrap();
    let results = op.run(params, inputs, "test").unwrap();
    let j = op.f32_model(params, inputs, &results).unwrap().unwrap();
    j.check_covers(op_name, &results).unwrap();
    (results, j)
}

fn tensor(shape: &[usize], data: Vec<f64>) -> ArrayD<f64> {
    ArrayD::from_shape_vec(IxDyn(shape), data).unwrap()
}

// ------------------------------------------------------------------ prob-volume

/// Float32 linear upsampling of one row along depth (`align_corners = True`), the source
/// position nudged by `nudge` float32 ulps: ATen's formula in f32 arithmetic.
fn upsample_f32(c: &[f32], out: usize, nudge: i32) -> Vec<f32> {
    let n = c.len();
    let scale = if out > 1 {
        (n as f32 - 1.0) / (out as f32 - 1.0)
    } else {
        0.0
    };
    (0..out)
        .map(|o| {
            let mut x = scale * o as f32;
            for _ in 0..if x > 0.0 { nudge.abs() } else { 0 } {
                x = if nudge > 0 {
                    f32::from_bits(x.to_bits() + 1)
                } else {
                    f32::from_bits(x.to_bits() - 1)
                };
            }
            let i0 = (x.floor() as usize).min(n - 1);
            let i1 = (i0 + 1).min(n - 1);
            let l = (x - i0 as f32).clamp(0.0, 1.0);
            c[i0] * (1.0 - l) + c[i1] * l
        })
        .collect()
}

fn softmax_f32(x: &[f32]) -> Vec<f32> {
    let m = x.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
    let e: Vec<f32> = x.iter().map(|v| (v - m).exp()).collect();
    let s: f32 = e.iter().sum();
    e.iter().map(|v| v / s).collect()
}

#[test]
fn prob_volume_rounded_oracle_passes_every_case() {
    rounded_oracle_passes_every_case("prob_volume");
}

/// (a) with f32 arithmetic, and (b): D = 4 upsampled 4x puts output 5 at source
/// position exactly 1 (an interior integer, `floor` at its decision); float32 positions
/// one ulp either side read the other pair of nodes, and both pass, since the sample is
/// continuous there. No element is ever exempt (the op has no flippable decision).
#[test]
fn prob_volume_float32_positions_either_side_of_an_integer_pass() {
    let params = serde_json::json!({"profile": "upstream", "scale": [4, 1, 1]});
    let cost = vec![0.3, -2.1, 1.7, 2.9];
    let mut inputs = TensorMap::new();
    inputs.insert("cost".into(), tensor(&[1, 4, 1, 1], cost.clone()));
    let (results, j) = model("prob-volume", &params, &inputs);
    assert_eq!(j.unstable_count(), 0);
    let c32: Vec<f32> = cost.iter().map(|&v| v as f32).collect();
    for nudge in [-2, -1, 0, 1, 2] {
        let up = upsample_f32(&c32, 16, nudge);
        let p = softmax_f32(&up);
        let mut got = TensorMap::new();
        got.insert(
            "upsampled_cost".into(),
            tensor(&[1, 16, 1, 1], up.iter().map(|&v| v as f64).collect()),
        );
        got.insert(
            "depth_probability".into(),
            tensor(&[1, 16, 1, 1], p.iter().map(|&v| v as f64).collect()),
        );
        let bad = failures_against(&j, &results, &got);
        assert!(bad.is_empty(), "nudge {nudge}: {}", bad.join("; "));
    }
    // A position off by 1e-3 of a node interval is far outside the allowance.
    let mut shifted = results.clone();
    let up = shifted.get_mut("upsampled_cost").unwrap();
    up[[0, 5, 0, 0]] += 1e-3 * (cost[2] - cost[1]);
    assert!(!failures_against(&j, &results, &shifted).is_empty());
    // The allowance is not vacuous: far below 1e-3 relative everywhere.
    let allowed = &j.tensors["upsampled_cost"].allowed;
    for k in 0..16 {
        let v = results["upsampled_cost"].as_slice().unwrap()[k];
        assert!(
            allowed.at(k) <= 1e-5 * v.abs().max(1.0),
            "{k}: {}",
            allowed.at(k)
        );
    }
    assert!(allowed.at(5) > 4.0 * UNIT_ROUNDOFF * 1.0);
}

#[test]
fn prob_volume_compare_in_float32_mode() {
    compare_judges_toy_inputs("prob-volume", "prob_volume", None, &|r| {
        r.get_mut("depth_probability")
            .unwrap()
            .mapv_inplace(|p| p * (1.0 + 1e-3));
    });
}

// ------------------------------------------------------------------ voxel-resample

#[test]
fn voxel_resample_rounded_oracle_passes_every_case() {
    rounded_oracle_passes_every_case("voxel_resample");
}

/// One camera-frame voxel at `(x, 0, 3)` under the upstream validity rule of a 16 x 8
/// image: `u = 4x/3 + 8`, `v = 4`, `z_n = 0`, so only the test `u <= 16` can be near.
fn one_voxel_inputs(x: f64) -> (serde_json::Value, TensorMap) {
    use liga_ref::voxel_grid::{Frame, VoxelGrid};
    use liga_ref::voxel_resample::{
        AxisRule, DepthRule, PixelIndex, Validity, VolumeIndex, VoxelResampleParams,
    };
    let u = AxisRule::AlignCorners { lo: 0.0, hi: 15.0 };
    let v = AxisRule::AlignCorners { lo: 0.0, hi: 7.0 };
    let depth = DepthRule::AlignCorners { lo: 2.0, hi: 4.0 };
    let params = VoxelResampleParams {
        profile: liga_ref::profile::Profile::Upstream,
        grid: VoxelGrid {
            frame: Frame::Camera,
            origin: [x - 0.5, -0.5, 2.5],
            voxel_size: [1.0, 1.0, 1.0],
            shape: [1, 1, 1],
        },
        stereo: VolumeIndex { u, v, depth },
        semantic: PixelIndex { u, v },
        probability: VolumeIndex { u, v, depth },
        validity: Validity::Upstream {
            width: 16.0,
            height: 8.0,
            z_lo: 2.0,
            z_hi: 4.0,
        },
    };
    let mut inputs = TensorMap::new();
    let ramp = |n: usize| {
        (0..n)
            .map(|i| 0.25 + (i % 7) as f64 * 0.125)
            .collect::<Vec<_>>()
    };
    inputs.insert("stereo_volume".into(), tensor(&[1, 1, 3, 4, 8], ramp(96)));
    inputs.insert("semantic_feature".into(), tensor(&[1, 1, 4, 8], ramp(32)));
    inputs.insert("depth_probability".into(), tensor(&[1, 3, 4, 8], ramp(96)));
    inputs.insert(
        "projection".into(),
        tensor(
            &[1, 3, 4],
            vec![4.0, 0.0, 8.0, 0.0, 0.0, 4.0, 4.0, 0.0, 0.0, 0.0, 1.0, 0.0],
        ),
    );
    inputs.insert(
        "d_volume_3d".into(),
        tensor(&[1, 2, 1, 1, 1], vec![0.5, -0.75]),
    );
    (serde_json::to_value(params).unwrap(), inputs)
}

/// (b): a voxel exactly on the closed limit `u = 16`, or beyond it by less than the
/// float32 error of `u`, can be accepted or rejected by float32: its `valid`, every
/// channel and the gradient nodes it reaches are exempt. Well inside (u = 15.67) or
/// well beyond (u = 16.01) nothing is.
#[test]
fn voxel_resample_validity_at_its_limit_is_unstable_and_away_from_it_is_not() {
    let at = |u: f64| {
        let (params, inputs) = one_voxel_inputs((u - 8.0) * 3.0 / 4.0);
        let (results, j) = model("voxel-resample", &params, &inputs);
        (results["valid"].as_slice().unwrap()[0], j)
    };
    for (u, valid, unstable) in [
        (16.0, 1.0, true),
        (16.0 + 1e-6, 0.0, true),
        (15.67, 1.0, false),
        (16.01, 0.0, false),
    ] {
        let (v, j) = at(u);
        assert_eq!(v, valid, "u = {u}");
        let t = |name: &str| j.tensors[name].unstable.len();
        assert_eq!(t("valid") == 1, unstable, "u = {u}");
        assert_eq!(t("volume_3d"), if unstable { 2 } else { 0 }, "u = {u}");
        for g in [
            "d_stereo_volume",
            "d_semantic_feature",
            "d_depth_probability",
        ] {
            assert_eq!(t(g) > 0, unstable, "u = {u}, {g}");
        }
    }
    // Inside, the allowance of the sample is small but not zero, and a float32
    // evaluation of the same voxel (inputs rounded) passes it.
    let (params, inputs) = one_voxel_inputs((15.67 - 8.0) * 3.0 / 4.0);
    let (results, j) = model("voxel-resample", &params, &inputs);
    let op = registry::by_name("voxel-resample").unwrap();
    let got = to_f32(&op.run(&params, &to_f32(&inputs), "f32").unwrap());
    assert!(failures_against(&j, &results, &got).is_empty());
    let a = j.tensors["volume_3d"].allowed.at(0);
    assert!(a > 0.0 && a < 1e-4, "{a}");
}

#[test]
fn voxel_resample_compare_in_float32_mode() {
    // The upstream defaults on a 8 x 16 x 4 grid in front of the camera (the default
    // grid has 1.75 million voxels, too many for a fast test).
    let mut params = registry::by_name("voxel-resample")
        .unwrap()
        .default_params(liga_ref::profile::Profile::Upstream);
    params["grid"]["origin"] = serde_json::json!([10.0, -1.6, -1.0]);
    params["grid"]["shape"] = serde_json::json!([8, 16, 4]);
    compare_judges_toy_inputs("voxel-resample", "voxel_resample", Some(params), &|r| {
        // A sample 1e-2 off in one channel of every voxel.
        r.get_mut("volume_3d")
            .unwrap()
            .mapv_inplace(|v| if v != 0.0 { v + 1e-2 } else { v });
    });
}

// ------------------------------------------------------------------ depth-estimate

#[test]
fn depth_estimate_rounded_oracle_passes_every_case() {
    rounded_oracle_passes_every_case("depth_estimate");
}

/// (b): one pixel of 8 levels whose two largest logits (levels 2 and 5) differ by
/// `gap`: a gap far below the float32 error of the probabilities is flagged (window and
/// local estimate exempt), an exact tie (equal logits, equal probabilities in float32
/// too: the lowest index wins everywhere) and a gap of 0.1 are not.
#[test]
fn depth_estimate_window_near_a_tie_is_unstable_and_an_exact_tie_is_not() {
    for rule in ["centred_on_argmax", "best_sum"] {
        let params = serde_json::json!({
            "profile": "paper",
            "depth_bins": {"z_min": 2.0, "v_d": 0.5, "count": 8, "offset": 0.0},
            "window": 5,
            "window_rule": rule,
        });
        for (gap, unstable) in [(1e-9, true), (0.0, false), (0.1, false)] {
            let mut x = vec![0.0, 0.0, 3.0, -2.0, -2.0, 3.0 + gap, 0.0, 0.0];
            if rule == "best_sum" {
                // Period 3: the windows starting at 0 and 3 hold the same logits (an
                // exact tie, summed the same way) unless level 6 is raised by `gap`.
                x = vec![3.0, 0.0, -2.0, 3.0, 0.0, -2.0, 3.0 + gap, 0.0];
            }
            let mut inputs = TensorMap::new();
            inputs.insert("cost".into(), tensor(&[1, 8, 1, 1], x));
            inputs.insert("d_depth_global".into(), tensor(&[1, 1, 1], vec![0.75]));
            let (results, j) = model("depth-estimate", &params, &inputs);
            let t = |name: &str| j.tensors[name].unstable.len();
            assert_eq!(t("window_start") == 1, unstable, "{rule}, gap {gap}");
            assert_eq!(t("depth_local") == 1, unstable, "{rule}, gap {gap}");
            assert_eq!(t("depth_global") + t("d_cost"), 0);
            if !unstable {
                // Window start, exactly: a float32 evaluation must take the same one.
                let op = registry::by_name("depth-estimate").unwrap();
                let got = to_f32(&op.run(&params, &to_f32(&inputs), "f32").unwrap());
                assert_eq!(
                    got["window_start"], results["window_start"],
                    "{rule}, gap {gap}"
                );
                assert!(
                    failures_against(&j, &results, &got).is_empty(),
                    "{rule}, gap {gap}"
                );
            }
        }
    }
}

#[test]
fn depth_estimate_compare_in_float32_mode() {
    compare_judges_toy_inputs("depth-estimate", "depth_estimate", None, &|r| {
        // One local window one level too far; and the global estimate 1 cm too far (the
        // allowance of a 288-level sum of ~30 m depths is a few mm).
        r.get_mut("window_start").unwrap()[[0, 0, 0]] += 1.0;
        r.get_mut("depth_global")
            .unwrap()
            .mapv_inplace(|d| d + 1e-2);
    });
}

// ------------------------------------------------------------------ depth-metrics

#[test]
fn depth_metrics_rounded_oracle_passes_every_case() {
    rounded_oracle_passes_every_case("depth_metrics");
}

/// Six pixels of one box (upstream rules, counted), errors 0.1 and 0.3 (clear of
/// every threshold) except pixel 0, whose error is `e0`, at ground truth `gt0`.
fn metrics_inputs(gt0: f64, e0: f64) -> (serde_json::Value, TensorMap) {
    let params = registry::by_name("depth-metrics")
        .unwrap()
        .default_params(liga_ref::profile::Profile::Upstream);
    let gt = vec![gt0, 10.0, 12.0, 14.0, 16.0, 18.0, 20.0];
    let e = [e0, 0.1, 0.3, 0.1, 0.3, 0.1, 0.3];
    let pred: Vec<f64> = gt.iter().zip(&e).map(|(g, e)| g + e).collect();
    let mut inputs = TensorMap::new();
    inputs.insert("depth_pred".into(), tensor(&[1, 1, 7], pred));
    inputs.insert("depth_gt".into(), tensor(&[1, 1, 7], gt));
    inputs.insert("box_id".into(), tensor(&[1, 1, 7], vec![1.0; 7]));
    (params, inputs)
}

/// (b): an error within float32 rounding of the 0.8 m threshold exempts that fraction
/// (in every set and the box mean), one 5 cm away does not; a ground truth that float32
/// rounds onto `valid_min` (so its validity flips) exempts the counts, one exactly on
/// `valid_min` (invalid in both) does not.
#[test]
fn depth_metrics_threshold_and_validity_at_their_margin_are_unstable() {
    let flagged = |gt0: f64, e0: f64| {
        let (params, inputs) = metrics_inputs(gt0, e0);
        let (_, j) = model("depth-metrics", &params, &inputs);
        let list = |name: &str| j.tensors[name].unstable.iter().copied().collect::<Vec<_>>();
        (
            list("all_stats"),
            list("fg_stats"),
            list("box_stats"),
            list("box_mean"),
        )
    };
    // Pixel 0 at 30 m with an error of 0.8 m up to f64 rounding: fraction index 4 (0.8 m).
    let (all, fg, boxes, mean) = flagged(30.0, 0.8);
    assert_eq!((all, fg, boxes, mean), (vec![4], vec![4], vec![6], vec![4]));
    let (all, fg, boxes, mean) = flagged(30.0, 0.85);
    assert!(all.is_empty() && fg.is_empty() && boxes.is_empty() && mean.is_empty());
    // valid_min = 2: 2 + 1e-12 is valid in f64, rounds to 2.0 (invalid) in float32.
    let (all, fg, boxes, mean) = flagged(2.0 + 1e-12, 0.1);
    assert_eq!(all, (0..6).collect::<Vec<_>>());
    assert_eq!(fg, (0..6).collect::<Vec<_>>());
    assert_eq!(boxes, (0..8).collect::<Vec<_>>());
    assert_eq!(mean, (0..6).collect::<Vec<_>>());
    let (all, fg, boxes, mean) = flagged(2.0, 0.1);
    assert!(all.is_empty() && fg.is_empty() && boxes.is_empty() && mean.is_empty());
}

#[test]
fn depth_metrics_compare_in_float32_mode() {
    compare_judges_toy_inputs("depth-metrics", "depth_metrics", None, &|r| {
        // The median error of the first sample 1 mm too large.
        r.get_mut("all_stats").unwrap()[[0, 1]] += 1e-3;
    });
}

// ------------------------------------------------------------------ the normalised grid

/// `grid_round_trip_error` bounds what float32 does to a position sent through a
/// normalised `align_corners=True` grid and back (both ways a port normalises: times a
/// rounded `2/(W − 1)`, or `2x` divided by `W − 1`), on every quarter-pixel position of
/// rows of 8, 312 and 1248 columns; and the round trip does move positions near the left
/// border by far more than a direct float32 position's own rounding `u |x|` (the gap the
/// plane-sweep model had).
#[test]
fn the_normalised_grid_round_trip_is_within_its_bound_and_needed() {
    use liga_ref::float32::grid_round_trip_error;
    for width in [8usize, 312, 1248] {
        let s = (width - 1) as f32;
        let mut beyond_direct = 0usize;
        for q in -4..(4 * width as i64) {
            let x = q as f64 / 4.0 - 0.013;
            let xf = x as f32;
            let by_product = xf * (2.0f32 / s) - 1.0;
            let by_division = (2.0f32 * xf) / s - 1.0;
            for xn in [by_product, by_division] {
                let back = ((xn + 1.0) / 2.0) * s;
                let moved = (back as f64 - xf as f64).abs();
                let bound = grid_round_trip_error(x, width);
                assert!(
                    moved <= bound * (1.0 + 1e-6),
                    "W = {width}, x = {x}: moved {moved:e} > bound {bound:e}"
                );
                if moved > 4.0 * UNIT_ROUNDOFF * x.abs() {
                    beyond_direct += 1;
                }
            }
        }
        if width > 8 {
            assert!(
                beyond_direct > 0,
                "W = {width}: the round trip never exceeded 4u|x|"
            );
        }
    }
}
