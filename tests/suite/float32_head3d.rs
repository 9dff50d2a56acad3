//! The float32 error models of the 3D head's training ops (`anchors`, `target-assign`,
//! `det-loss`) and of Eq. 5 (`total-loss`), issue 15: each model's bound holds for a
//! genuine float32 evaluation computed here, the decisions planted at their margin are
//! flagged and those well away from it are not, and `compare --precision f32` judges the
//! ops' example inputs through the CLI.

use std::path::{Path, PathBuf};

use ndarray::{Array0, ArrayD};

use liga_ref::float32::{Allowance, F32Judgement};
use liga_ref::head3d::anchors::{generate, AnchorParams, AnchorPositions};
use liga_ref::profile::Profile;
use liga_ref::registry::{self, ExampleSize};
use liga_ref::tensor::TensorMap;
use liga_ref::training::total_loss::{TotalLossParams, LOG_KEYS, TERM_NAMES};

use crate::common;
use common::{cli, committed, text, to_f32};

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("liga-ref-f32h3-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The names of the elements of `got` outside the judgement's allowance (unstable
/// elements exempt), with their error and allowance.
fn violations(j: &F32Judgement, expected: &TensorMap, got: &TensorMap) -> Vec<String> {
    let mut bad = Vec::new();
    for (name, e) in expected {
        let t = &j.tensors[name];
        let g = &got[name];
        assert_eq!(g.shape(), e.shape(), "{name}");
        for (flat, (a, b)) in e.iter().zip(g.iter()).enumerate() {
            if t.unstable.contains(&flat) {
                continue;
            }
            let allowed = t.allowed.at(flat);
            if (a - b).abs() > allowed {
                bad.push(format!("{name}[{flat}]: |{a} - {b}| > {allowed:e}"));
            }
        }
    }
    bad
}

fn model(op: &str, params: &serde_json::Value, inputs: &TensorMap) -> (TensorMap, F32Judgement) {
    let op = registry::by_name(op).unwrap();
    let results = op.run(params, inputs, "test").unwrap();
    let j = op.f32_model(params, inputs, &results).unwrap().unwrap();
    j.check_covers(op.id(), &results).unwrap();
    (results, j)
}

fn scalar(v: f64) -> ArrayD<f64> {
    Array0::from_elem((), v).into_dyn()
}

// ---------------------------------------------------------------- anchors

/// The anchor formulas in float32 arithmetic (the parameters rounded to float32, one
/// float32 rounding per operation), as upstream's generator computes them.
fn anchors_f32(p: &AnchorParams) -> ArrayD<f64> {
    let coords = |axis: usize| -> Vec<f32> {
        let n = p.grid[1 - axis];
        let (lo, hi) = (p.range[axis] as f32, p.range[axis + 3] as f32);
        match p.positions {
            AnchorPositions::CellCentres => {
                let v = (hi - lo) / n as f32;
                (0..n).map(|i| lo + (i as f32 + 0.5) * v).collect()
            }
            AnchorPositions::CornerAligned if n == 1 => vec![lo],
            AnchorPositions::CornerAligned => {
                let v = (hi - lo) / (n - 1) as f32;
                (0..n).map(|i| lo + i as f32 * v).collect()
            }
        }
    };
    let (xs, ys) = (coords(0), coords(1));
    let mut out = generate(p).unwrap().into_dyn();
    let shape = out.shape().to_vec();
    for iy in 0..shape[0] {
        for ix in 0..shape[1] {
            for (c, cls) in p.classes.iter().enumerate() {
                let s = cls.size.map(|v| v as f32);
                let z = cls.bottom_z as f32 + s[2] / 2.0;
                for (r, &rot) in p.rotations.iter().enumerate() {
                    let row = [xs[ix], ys[iy], z, s[0], s[1], s[2], rot as f32];
                    for (k, v) in row.into_iter().enumerate() {
                        out[[iy, ix, c, r, k].as_slice()] = v as f64;
                    }
                }
            }
        }
    }
    out
}

#[test]
fn anchors_computed_in_float32_stay_inside_the_model() {
    for profile in Profile::ALL {
        for (grid, range) in [
            ([4, 3], [2.0, -3.0, -3.0, 5.6, 3.4, 1.0]),
            ([1, 1], [0.1, -0.3, -3.0, 0.7, 0.3, 1.0]),
            ([40, 36], liga_ref::imitation::mask::UPSTREAM_RANGE),
        ] {
            let mut p = AnchorParams::for_profile(profile);
            p.grid = grid;
            p.range = range;
            let params = serde_json::to_value(&p).unwrap();
            let (expected, j) = model("anchors", &params, &TensorMap::new());
            let mut got = TensorMap::new();
            got.insert("anchors".into(), anchors_f32(&p));
            let bad = violations(&j, &expected, &got);
            assert!(
                bad.is_empty(),
                "{profile} {grid:?}: {}",
                bad[..bad.len().min(5)].join("; ")
            );
            // Not vacuous: the allowance stays within some tens of float32 ulps of each value.
            let a = &j.tensors["anchors"].allowed;
            // (relative to the range's extent: a coordinate near 0 inherits the error
            // of the range's ends).
            let scale = range.iter().fold(1.0f64, |m, v| m.max(v.abs()));
            for flat in 0..expected["anchors"].len() {
                assert!(a.at(flat) <= 1e-5 * scale, "{profile} {flat}");
            }
            assert!(j.tensors["anchors"].unstable.is_empty());
        }
    }
}

#[test]
fn anchors_shifted_by_a_millimetre_fail_the_model() {
    let p = AnchorParams::for_profile(Profile::Paper);
    let mut small = p.clone();
    small.grid = [4, 3];
    small.range = [2.0, -3.0, -3.0, 5.6, 3.4, 1.0];
    let params = serde_json::to_value(&small).unwrap();
    let (expected, j) = model("anchors", &params, &TensorMap::new());
    let mut got = TensorMap::new();
    got.insert("anchors".into(), anchors_f32(&small));
    got.get_mut("anchors").unwrap()[[0, 0, 0, 0, 0].as_slice()] += 1e-3;
    assert_eq!(violations(&j, &expected, &got).len(), 1);
}

// ---------------------------------------------------------------- total-loss

/// Eq. 5 in float32: every term and weight rounded, each product and sum one float32
/// rounding, in the paper's order.
fn total_loss_f32(p: &TotalLossParams, t: &[f64; 10], d_l: f64) -> TensorMap {
    let lam = liga_ref::training::total_loss::gradient(p).map(|v| v as f32);
    let v = t.map(|x| x as f32);
    let w: [f32; 10] = std::array::from_fn(|i| lam[i] * v[i]);
    let l_det = ((w[1] + w[2]) + w[3]) + w[4];
    let l_im = lam[5] * (v[5] + v[6]);
    let l_2d = lam[7] * ((v[7] + v[8]) + v[9]);
    let l = ((w[0] + l_det) + l_im) + l_2d;
    let rpn = (l_det + w[5]) + w[6];
    let log = [
        l,
        rpn,
        rpn,
        w[0],
        v[0],
        w[1],
        w[2],
        v[3],
        w[4],
        w[5],
        w[6],
        v[7],
        v[8],
        v[9],
        (v[7] + v[8]) + v[9],
    ];
    let mut out = TensorMap::new();
    for (name, x) in [("L", l), ("L_det", l_det), ("L_im", l_im), ("L_2d", l_2d)] {
        out.insert(name.into(), scalar(x as f64));
    }
    for (name, x) in TERM_NAMES.iter().zip(w) {
        out.insert(format!("weighted_{name}"), scalar(x as f64));
    }
    for (key, x) in LOG_KEYS.iter().zip(log) {
        out.insert(format!("log_{key}"), scalar(x as f64));
    }
    for (name, l) in TERM_NAMES.iter().zip(lam) {
        out.insert(format!("d_{name}"), scalar((l * d_l as f32) as f64));
    }
    out
}

#[test]
fn total_loss_computed_in_float32_stays_inside_the_model() {
    let op = registry::by_name("total-loss").unwrap();
    for profile in Profile::ALL {
        let p = TotalLossParams::for_profile(profile);
        let params = serde_json::to_value(p).unwrap();
        for seed in 0..20 {
            let inputs = op
                .example_inputs(&params, ExampleSize::Toy, seed, true)
                .unwrap();
            let t: [f64; 10] = std::array::from_fn(|i| inputs[TERM_NAMES[i]][[].as_slice()]);
            let d_l = inputs["d_L"][[].as_slice()];
            let (expected, j) = model("total-loss", &params, &inputs);
            let got = total_loss_f32(&p, &t, d_l);
            let bad = violations(&j, &expected, &got);
            assert!(bad.is_empty(), "{profile} seed {seed}: {}", bad.join("; "));
            // A term off by 1e-5 relative (a weight of 0.200002) is caught.
            let mut wrong = got.clone();
            let x = wrong["weighted_L_dir"][[].as_slice()];
            wrong.insert("weighted_L_dir".into(), scalar(x * (1.0 + 1e-5)));
            assert_eq!(
                violations(&j, &expected, &wrong).len(),
                1,
                "{profile} seed {seed}"
            );
            assert_eq!(j.unstable_count(), 0);
        }
    }
}

// ---------------------------------------------------------------- compare --precision f32

/// `compare --precision f32` on `op`'s example inputs (`inputs` written by the CLI):
/// `candidate(inputs)` must pass, and the same with `spoil` applied must fail.
fn compare_through_the_cli(
    op: &str,
    params: &Path,
    size: &str,
    candidate: impl Fn(&TensorMap) -> TensorMap,
    spoil: impl Fn(&mut TensorMap),
) {
    let dir = scratch(op);
    let (inp, good, bad) = (
        dir.join("in.npz"),
        dir.join("good.npz"),
        dir.join("bad.npz"),
    );
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let o = cli(&[
        "inputs",
        op,
        "--params",
        &s(params),
        "--size",
        size,
        "--seed",
        "2",
        "--out",
        &s(&inp),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let inputs = liga_ref::npz::read_npz(&inp).unwrap();
    let mut cand = candidate(&inputs);
    liga_ref::npz::write_npz(&good, &cand).unwrap();
    spoil(&mut cand);
    liga_ref::npz::write_npz(&bad, &cand).unwrap();
    let args = |c: &Path| {
        vec![
            "compare".to_string(),
            op.into(),
            "--params".into(),
            s(params),
            "--inputs".into(),
            s(&inp),
            "--candidate".into(),
            s(c),
            "--precision".into(),
            "f32".into(),
        ]
    };
    let run = |a: Vec<String>| cli(&a.iter().map(|x| x.as_str()).collect::<Vec<_>>());
    let o = run(args(&good));
    assert!(o.status.success(), "{op}: {}", text(&o));
    assert!(text(&o).contains("float32 error model of"), "{}", text(&o));
    let o = run(args(&bad));
    assert_eq!(o.status.code(), Some(1), "{op}: {}", text(&o));
    let _ = std::fs::remove_dir_all(&dir);
}

fn params_file(dir: &str, params: &serde_json::Value) -> PathBuf {
    let d = scratch(dir);
    let path = d.join("params.json");
    std::fs::write(&path, serde_json::to_string(params).unwrap()).unwrap();
    path
}

#[test]
fn compare_in_float32_mode_judges_anchors_and_total_loss() {
    let mut p = AnchorParams::for_profile(Profile::Upstream);
    p.grid = [30, 20];
    let path = params_file("anchors-params", &serde_json::to_value(&p).unwrap());
    compare_through_the_cli(
        "anchors",
        &path,
        "toy",
        |_| {
            let mut m = TensorMap::new();
            m.insert("anchors".into(), anchors_f32(&p));
            m
        },
        |m| m.get_mut("anchors").unwrap()[[3, 4, 1, 1, 1].as_slice()] += 1e-4,
    );
    let tp = TotalLossParams::for_profile(Profile::Paper);
    let path = params_file("total-params", &serde_json::to_value(tp).unwrap());
    compare_through_the_cli(
        "total-loss",
        &path,
        "toy",
        |i| {
            let t: [f64; 10] = std::array::from_fn(|k| i[TERM_NAMES[k]][[].as_slice()]);
            total_loss_f32(&tp, &t, i["d_L"][[].as_slice()])
        },
        |m| {
            let x = m["L"][[].as_slice()];
            m.insert("L".into(), scalar(x * (1.0 + 1e-5)));
        },
    );
}

#[allow(dead_code)]
fn uniform(j: &F32Judgement, name: &str) -> f64 {
    match &j.tensors[name].allowed {
        Allowance::Uniform(a) => *a,
        Allowance::PerElement(a) => a.iter().cloned().fold(0.0, f64::max),
    }
}

// ---------------------------------------------------------------- fixtures, all four ops

/// Every golden case of `op`: the oracle run on float32-rounded inputs, its results
/// rounded to float32, stays inside the case's stored allowances (the input-rounding
/// part of the model; the python variants add float32 arithmetic).
fn rounded_oracle_passes_every_case(op_name: &str) {
    use liga_ref::fixtures::tensors_from_json;
    let file = liga_ref::verify::read_suite(&committed())
        .unwrap()
        .into_iter()
        .find(|f| f.op == op_name)
        .unwrap();
    let op = registry::by_name(op_name).unwrap();
    for (group, case) in file.cases() {
        let mut inputs = tensors_from_json(&case.inputs, "inputs").unwrap();
        inputs.extend(tensors_from_json(&case.cotangents, "cotangents").unwrap());
        let got = to_f32(&op.run(&group.params, &to_f32(&inputs), "f32").unwrap());
        let shapes = case
            .outputs
            .iter()
            .chain(case.gradients.iter())
            .map(|(k, t)| (k.clone(), t.shape.clone()))
            .collect();
        let j = F32Judgement::from_json(
            case.f32_tolerance.as_ref().expect("a modelled op"),
            &case.f32_unstable,
            &shapes,
            "case",
        )
        .unwrap();
        let mut expected = tensors_from_json(&case.outputs, "outputs").unwrap();
        expected.extend(tensors_from_json(&case.gradients, "gradients").unwrap());
        let bad = violations(&j, &expected, &got);
        assert!(
            bad.is_empty(),
            "{op_name} case {} ({}): {}",
            case.id,
            case.name,
            bad.join("; ")
        );
    }
}

#[test]
fn a_float32_rounded_oracle_passes_every_golden_case() {
    for op in ["anchors", "total_loss", "det_loss"] {
        rounded_oracle_passes_every_case(op);
    }
}

// ---------------------------------------------------------------- det-loss decisions

fn det_loss_example(profile: Profile, seed: u64) -> (serde_json::Value, TensorMap, usize) {
    let op = registry::by_name("det-loss").unwrap();
    let params = op.default_params(profile);
    let inputs = op
        .example_inputs(&params, ExampleSize::Toy, seed, true)
        .unwrap();
    let first = inputs["labels"]
        .iter()
        .position(|&l| l > 0.0)
        .expect("a positive in the toy example");
    (params, inputs, first)
}

/// A target heading planted at `θ_off + π + gap` (upstream's LiDAR coder: `θ_g = t_6 + a_6`)
/// is flagged for `gap = 1e-9` (its bin, `l_dir`, `l_det`, its `d_dir_logits`) and not for
/// `gap = 1e-3`; the float32-rounded oracle passes either way.
#[test]
fn det_loss_flags_a_direction_bin_at_its_boundary_only() {
    let (params, mut inputs, a) = det_loss_example(Profile::Upstream, 4);
    let n_a = inputs["labels"].len();
    let anchors = inputs["anchors"].clone();
    let a_heading = anchors.as_slice().unwrap()[a * 7 + 6];
    let offset = params["dir_offset"].as_f64().unwrap();
    for (gap, flagged) in [(1e-9, true), (1e-3, false)] {
        inputs
            .get_mut("box_targets")
            .unwrap()
            .as_slice_mut()
            .unwrap()[a * 7 + 6] = offset + std::f64::consts::PI + gap - a_heading;
        let (expected, j) = model("det-loss", &params, &inputs);
        assert_eq!(
            j.tensors["dir_targets"].unstable.contains(&a),
            flagged,
            "gap {gap}"
        );
        assert_eq!(
            j.tensors["l_dir"].unstable.contains(&0),
            flagged,
            "gap {gap}"
        );
        assert_eq!(
            j.tensors["l_det"].unstable.contains(&0),
            flagged,
            "gap {gap}"
        );
        let d_dir = &j.tensors["d_dir_logits"].unstable;
        assert_eq!(
            d_dir.contains(&(2 * a)) && d_dir.contains(&(2 * a + 1)),
            flagged
        );
        // Only that positive's elements.
        assert_eq!(
            j.tensors["dir_targets"].unstable.len(),
            usize::from(flagged)
        );
        assert!(n_a > 1);
        let op = registry::by_name("det-loss").unwrap();
        let got = to_f32(&op.run(&params, &to_f32(&inputs), "f32").unwrap());
        let bad = violations(&j, &expected, &got);
        assert!(bad.is_empty(), "gap {gap}: {}", bad.join("; "));
    }
}

/// Paper profile (`ρ = |d|`): a residual `δ − t` that float32 rounds to zero (`δ = t (1 +
/// 2⁻⁴⁰)`) makes that element of `d_box_codes` unstable (`ρ' = sign d` flips to 0); an
/// exactly zero residual (float32 keeps it 0) and a residual of 0.05 do not.
#[test]
fn det_loss_flags_an_l1_sign_that_float32_loses() {
    let (params, mut inputs, a) = det_loss_example(Profile::Paper, 4);
    let t = inputs["box_targets"].as_slice().unwrap()[a * 7 + 3];
    assert!(t != 0.0);
    for (delta, flagged) in [
        (t * (1.0 + 2f64.powi(-40)), true),
        (t, false),
        (t + 0.05, false),
    ] {
        inputs.get_mut("box_codes").unwrap().as_slice_mut().unwrap()[a * 7 + 3] = delta;
        let (expected, j) = model("det-loss", &params, &inputs);
        let unstable = &j.tensors["d_box_codes"].unstable;
        assert_eq!(
            unstable.contains(&(a * 7 + 3)),
            flagged,
            "delta - t = {}",
            delta - t
        );
        assert!(unstable.iter().all(|&f| f == a * 7 + 3), "{unstable:?}");
        let op = registry::by_name("det-loss").unwrap();
        let got = to_f32(&op.run(&params, &to_f32(&inputs), "f32").unwrap());
        let bad = violations(&j, &expected, &got);
        assert!(bad.is_empty(), "delta {delta}: {}", bad.join("; "));
    }
}

#[test]
fn compare_in_float32_mode_judges_det_loss() {
    for profile in Profile::ALL {
        let op = registry::by_name("det-loss").unwrap();
        let params = op.default_params(profile);
        let path = params_file(&format!("det-params-{profile}"), &params);
        compare_through_the_cli(
            "det-loss",
            &path,
            "toy",
            |i| to_f32(&op.run(&params, &to_f32(i), "f32").unwrap()),
            |m| {
                let x = m["l_reg_iou"][[].as_slice()];
                m.insert("l_reg_iou".into(), scalar(x * (1.0 + 1e-3)));
            },
        );
    }
}

// ---------------------------------------------------------------- target-assign decisions

#[test]
fn a_float32_rounded_oracle_passes_every_target_assign_case() {
    rounded_oracle_passes_every_case("target_assign");
}

/// The golden cases that sit on a decision float32 can flip (`threshold_equality`, and a
/// tie of IoUs computed from different numbers) carry exemptions; the dyadic ties, exact
/// in float32, and the others (random scenes, padding, boxes outside the grid, a forced
/// anchor taking its own best box) carry none.
#[test]
fn target_assign_exempts_exactly_the_cases_at_a_decision() {
    let file = liga_ref::verify::read_suite(&committed())
        .unwrap()
        .into_iter()
        .find(|f| f.op == "target_assign")
        .unwrap();
    for (_, case) in file.cases() {
        let at_decision = case
            .flags
            .iter()
            .any(|f| ["tie_forced", "tie_argmax", "threshold_equality"].contains(&f.as_str()));
        // The `ties_*` cases are dyadic: every intersection and union is exact in float32
        // too, so the tied IoUs have the same float32 bits and the tie rules are judged
        // strictly (`exact_in_f32`). A threshold equality still depends on the rounded
        // threshold, and `rotated_gt_upstream`'s tie is of different numbers.
        let exact_in_f32 = case.name.starts_with("ties_");
        let exempt: usize = case.f32_unstable.values().map(Vec::len).sum();
        assert_eq!(
            exempt > 0,
            at_decision && !exact_in_f32,
            "case {} ({}): {exempt}",
            case.id,
            case.name
        );
        if at_decision && !exact_in_f32 {
            assert!(case.f32_unstable.contains_key("labels"), "case {}", case.id);
        }
    }
}

/// Two cars at `x_0 ± 0.5` m from a car anchor have the same IoU with it (the best box is a
/// tie, and both force it): its `gt_index` and `box_targets` are exempt. Moving one car
/// 0.2 m further away breaks the tie by far more than float32's error: nothing exempt.
#[test]
fn target_assign_flags_a_planted_best_box_tie_and_not_a_clear_winner() {
    let op = registry::by_name("target-assign").unwrap();
    for profile in Profile::ALL {
        let params = op.default_params(profile);
        let mut inputs = op
            .example_inputs(&params, ExampleSize::Toy, 1, false)
            .unwrap();
        let anchors = inputs["anchors"].clone();
        let n_a = anchors.len() / 7;
        // The car anchor (class 0, rotation 0) of cell (3, 3).
        let a = liga_ref::head3d::anchors::flat_index(8, 3, 2, 3, 3, 0, 0);
        let row: Vec<f64> = (0..7)
            .map(|k| anchors.as_slice().unwrap()[a * 7 + k])
            .collect();
        for (second, tied) in [(-0.5, true), (-0.7, false)] {
            let mut boxes = ArrayD::<f64>::zeros(ndarray::IxDyn(&[1, 2, 7]));
            for (m, off) in [0.5, second].into_iter().enumerate() {
                for k in 0..7 {
                    boxes[[0, m, k].as_slice()] = row[k];
                }
                boxes[[0, m, 0].as_slice()] = row[0] + off;
            }
            inputs.insert("gt_boxes".into(), boxes);
            inputs.insert(
                "gt_classes".into(),
                ArrayD::from_elem(ndarray::IxDyn(&[1, 2]), 1.0),
            );
            let (expected, j) = model("target-assign", &params, &inputs);
            assert_eq!(expected["labels"].as_slice().unwrap()[a], 1.0, "{profile}");
            let gi = &j.tensors["gt_index"].unstable;
            assert_eq!(
                gi.contains(&a),
                tied,
                "{profile} second at {second}: {gi:?}"
            );
            if !tied {
                assert_eq!(j.unstable_count(), 0, "{profile}");
            }
            assert!(j.tensors["labels"].unstable.iter().all(|&f| f < n_a));
            let got = to_f32(&op.run(&params, &to_f32(&inputs), "f32").unwrap());
            let bad = violations(&j, &expected, &got);
            assert!(bad.is_empty(), "{profile}: {}", bad.join("; "));
        }
    }
}

#[test]
fn compare_in_float32_mode_judges_target_assign() {
    for profile in Profile::ALL {
        let op = registry::by_name("target-assign").unwrap();
        let params = op.default_params(profile);
        let path = params_file(&format!("ta-params-{profile}"), &params);
        compare_through_the_cli(
            "target-assign",
            &path,
            "toy",
            |i| to_f32(&op.run(&params, &to_f32(i), "f32").unwrap()),
            |m| {
                // One positive's x code off by 1e-3.
                let labels = m["labels"].clone();
                let a = labels.iter().position(|&l| l > 0.0).expect("a positive");
                m.get_mut("box_targets").unwrap().as_slice_mut().unwrap()[a * 7] += 1e-3;
            },
        );
    }
}
