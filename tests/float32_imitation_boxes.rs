//! The float32 error models of the box coder (`box-encode`, `box-decode`, supplementary
//! Eq. S1) and of Eq. 4's mask, loss and running-scale step (`imitation-mask`,
//! `imitation`, `imitation-scale-update`): each model's bound holds for a genuine float32
//! evaluation written here with `f32` arithmetic on every golden case, a decision planted
//! at its margin is flagged unstable and one away from it is not, and
//! `compare --precision f32` judges the ops' example inputs through the CLI.

use std::collections::BTreeMap;
use std::f32::consts::{FRAC_PI_2, TAU};
use std::fs;
use std::path::{Path, PathBuf};

use liga_ref::fixtures::{tensors_from_json, Case, FixtureFile};
use liga_ref::float32::F32Judgement;
use liga_ref::registry;
use liga_ref::tensor::{from_flat, TensorMap};
use liga_ref::verify::{compare_tensor_f32, read_suite};
use ndarray::{ArrayD, IxDyn};

fn committed() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures")
}

fn fixture(op: &str) -> FixtureFile {
    read_suite(&committed())
        .unwrap()
        .into_iter()
        .find(|f| f.op == op)
        .unwrap_or_else(|| panic!("no fixture file for {op}"))
}

fn to_f32(map: &TensorMap) -> TensorMap {
    map.iter()
        .map(|(k, v)| (k.clone(), v.mapv(|x| x as f32 as f64)))
        .collect()
}

fn case_inputs(case: &Case) -> TensorMap {
    let mut inputs = tensors_from_json(&case.inputs, "inputs").unwrap();
    inputs.extend(tensors_from_json(&case.cotangents, "cotangents").unwrap());
    inputs
}

fn judgement_of(case: &Case) -> F32Judgement {
    let shapes: BTreeMap<String, Vec<usize>> = case
        .outputs
        .iter()
        .chain(case.gradients.iter())
        .map(|(k, t)| (k.clone(), t.shape.clone()))
        .collect();
    F32Judgement::from_json(
        case.f32_tolerance.as_ref().expect("a modelled op"),
        &case.f32_unstable,
        &shapes,
        "case",
    )
    .unwrap()
}

/// Failing tensors of `got` against the case's float32 judgement.
fn failures(case: &Case, got: &TensorMap) -> Vec<String> {
    let j = judgement_of(case);
    let mut expected = tensors_from_json(&case.outputs, "outputs").unwrap();
    expected.extend(tensors_from_json(&case.gradients, "gradients").unwrap());
    let mut out = Vec::new();
    for (name, e) in &expected {
        let t = &j.tensors[name];
        let Some(g) = got.get(name) else {
            out.push(format!("{name}: missing"));
            continue;
        };
        let (cmp, _) = compare_tensor_f32(name, e, g, &t.allowed, &t.unstable);
        if !cmp.passed {
            out.push(cmp.describe());
        }
    }
    out
}

/// Runs `variant` on every case of `op` and asserts that it passes the case's float32
/// judgement; returns the number of exempt elements seen.
fn every_case_passes(op: &str, variant: impl Fn(&serde_json::Value, &TensorMap) -> TensorMap) {
    let file = fixture(op);
    for (group, case) in file.cases() {
        assert!(
            case.f32_tolerance.is_some(),
            "{op} case {} has no f32_tolerance",
            case.id
        );
        let got = variant(&group.params, &to_f32(&case_inputs(case)));
        let bad = failures(case, &got);
        assert!(
            bad.is_empty(),
            "{op} case {} ({}): {}",
            case.id,
            case.name,
            bad.join("; ")
        );
    }
}

/// A float32-rounded run of the oracle (inputs and results rounded) passes every case.
fn rounded_oracle_passes(op: &str) {
    let o = registry::by_name(op).unwrap();
    every_case_passes(op, |params, inputs| {
        to_f32(&o.run(params, inputs, "f32").unwrap())
    });
}

fn judge(op: &str, params: &serde_json::Value, inputs: &TensorMap) -> F32Judgement {
    let o = registry::by_name(op).unwrap();
    let results = o.run(params, inputs, "planted").unwrap();
    let j = o
        .f32_model(params, inputs, &results)
        .unwrap()
        .expect("a model");
    j.check_covers(op, &results).unwrap();
    j
}

fn unstable(j: &F32Judgement, name: &str) -> Vec<usize> {
    j.tensors[name].unstable.iter().copied().collect()
}

fn rows(data: &[[f64; 7]]) -> ArrayD<f64> {
    from_flat(&[data.len(), 7], data.concat()).unwrap()
}

fn get(t: &ArrayD<f64>, i: usize, k: usize) -> f32 {
    t[IxDyn(&[i, k])] as f32
}

// ------------------------------------------------------------------ box coder, float32

/// The coder's frame settings of `params`.
struct Frame {
    camera: bool,
    wrap: bool,
    floor: f32,
}

impl Frame {
    fn of(params: &serde_json::Value) -> Self {
        Frame {
            camera: params["frame"] == "camera",
            wrap: params["wrap_angle"].as_bool().unwrap(),
            floor: params["size_floor"].as_f64().unwrap() as f32,
        }
    }
    /// (bev columns, vertical column, (length, width) making d_a).
    fn layout(&self) -> ([usize; 2], usize, [usize; 2]) {
        if self.camera {
            ([0, 2], 1, [4, 3])
        } else {
            ([0, 1], 2, [3, 4])
        }
    }
    fn form(&self, b: [f32; 7]) -> [f32; 7] {
        if !self.camera {
            return b;
        }
        let [x, y, z, dx, dy, dz, h] = b;
        [-y, -(z - dz / 2.0), x, dy, dx, dz, -h - FRAC_PI_2]
    }
}

fn row_f32(t: &ArrayD<f64>, i: usize) -> [f32; 7] {
    std::array::from_fn(|k| get(t, i, k))
}

/// Eq. S1 encoding and its backward, every operation in float32 (spec/box_coder.md).
fn encode_f32(params: &serde_json::Value, inputs: &TensorMap) -> TensorMap {
    let f = Frame::of(params);
    let (bev, vert, diag) = f.layout();
    let (boxes, anchors) = (&inputs["boxes"], &inputs["anchors"]);
    let n = boxes.shape()[0];
    let (mut codes, mut grads) = (Vec::new(), Vec::new());
    for i in 0..n {
        let g_raw = f.form(row_f32(boxes, i));
        let mut g = g_raw;
        let mut a = f.form(row_f32(anchors, i));
        for k in 3..6 {
            g[k] = g[k].max(f.floor);
            a[k] = a[k].max(f.floor);
        }
        let d_a = (a[diag[0]] * a[diag[0]] + a[diag[1]] * a[diag[1]]).sqrt();
        let mut t = [0f32; 7];
        for k in bev {
            t[k] = (g[k] - a[k]) / d_a;
        }
        t[vert] = (g[vert] - a[vert]) / a[5];
        for k in 3..6 {
            t[k] = (g[k] / a[k]).ln();
        }
        let r = g[6] - a[6];
        t[6] = if f.wrap {
            r - (r / TAU + 0.5).floor() * TAU
        } else {
            r
        };
        codes.extend(t.map(f64::from));
        if let Some(d) = inputs.get("d_codes") {
            let d = row_f32(d, i);
            let mut dg = [0f32; 7];
            for k in bev {
                dg[k] = d[k] / d_a;
            }
            dg[vert] = d[vert] / a[5];
            for k in 3..6 {
                if g_raw[k] >= f.floor {
                    dg[k] = d[k] / g_raw[k];
                }
            }
            dg[6] = d[6];
            let out = if f.camera {
                let [dxc, dyc, dzc, dw, dl, dh, dth] = dg;
                [dzc, -dxc, -dyc, dl, dw, dh + 0.5 * dyc, -dth]
            } else {
                dg
            };
            grads.extend(out.map(f64::from));
        }
    }
    let mut out = TensorMap::new();
    out.insert("codes".into(), from_flat(&[n, 7], codes).unwrap());
    if inputs.contains_key("d_codes") {
        out.insert("d_boxes".into(), from_flat(&[n, 7], grads).unwrap());
    }
    out
}

/// Eq. S1 decoding and its backward, every operation in float32.
fn decode_f32(params: &serde_json::Value, inputs: &TensorMap) -> TensorMap {
    let f = Frame::of(params);
    let (bev, vert, diag) = f.layout();
    let (codes, anchors) = (&inputs["codes"], &inputs["anchors"]);
    let n = codes.shape()[0];
    let (mut boxes, mut grads) = (Vec::new(), Vec::new());
    for i in 0..n {
        let t = row_f32(codes, i);
        let a = f.form(row_f32(anchors, i));
        let d_a = (a[diag[0]] * a[diag[0]] + a[diag[1]] * a[diag[1]]).sqrt();
        let mut g = [0f32; 7];
        for k in bev {
            g[k] = t[k] * d_a + a[k];
        }
        g[vert] = t[vert] * a[5] + a[vert];
        for k in 3..6 {
            g[k] = t[k].exp() * a[k];
        }
        g[6] = t[6] + a[6];
        let b = if f.camera {
            let [xc, yc, zc, w, l, h, th] = g;
            [zc, -xc, -yc + h / 2.0, l, w, h, -(th + FRAC_PI_2)]
        } else {
            g
        };
        boxes.extend(b.map(f64::from));
        if let Some(d) = inputs.get("d_boxes") {
            let d = row_f32(d, i);
            let dg = if f.camera {
                let [dx, dy, dz, ddx, ddy, ddz, dh] = d;
                [-dy, -dz, dx, ddy, ddx, ddz + 0.5 * dz, -dh]
            } else {
                d
            };
            let mut dt = [0f32; 7];
            for k in bev {
                dt[k] = dg[k] * d_a;
            }
            dt[vert] = dg[vert] * a[5];
            for k in 3..6 {
                dt[k] = dg[k] * (t[k].exp() * a[k]);
            }
            dt[6] = dg[6];
            grads.extend(dt.map(f64::from));
        }
    }
    let mut out = TensorMap::new();
    out.insert("boxes".into(), from_flat(&[n, 7], boxes).unwrap());
    if inputs.contains_key("d_boxes") {
        out.insert("d_codes".into(), from_flat(&[n, 7], grads).unwrap());
    }
    out
}

#[test]
fn box_coder_float32_evaluations_pass_every_golden_case() {
    every_case_passes("box_encode", encode_f32);
    every_case_passes("box_decode", decode_f32);
    rounded_oracle_passes("box_encode");
    rounded_oracle_passes("box_decode");
}

#[test]
fn box_coder_float32_models_catch_small_errors() {
    // A code off by 1e-4 (a plausible float32-sized slip, e.g. a diagonal from
    // rounded sizes) fails; so does a decoded box whose anchor diagonal misses w.
    let file = fixture("box_encode");
    for (group, case) in file.cases() {
        let mut got = encode_f32(&group.params, &to_f32(&case_inputs(case)));
        got.get_mut("codes").unwrap()[IxDyn(&[0, 0])] += 1e-4;
        assert!(!failures(case, &got).is_empty(), "case {}", case.id);
    }
    let file = fixture("box_decode");
    for (group, case) in file.cases() {
        let mut got = decode_f32(&group.params, &to_f32(&case_inputs(case)));
        got.get_mut("boxes").unwrap()[IxDyn(&[0, 3])] *= 1.0 + 1e-5;
        assert!(!failures(case, &got).is_empty(), "case {}", case.id);
    }
}

fn upstream(op: &str) -> serde_json::Value {
    registry::by_name(op)
        .unwrap()
        .default_params(liga_ref::profile::Profile::Upstream)
}

#[test]
fn box_encode_flags_the_angle_wrap_and_the_size_floor_only_at_their_margins() {
    let params = upstream("box-encode");
    let pi = std::f64::consts::PI;
    let anchor = [20.0, -3.0, -1.0, 3.9, 1.6, 1.56, 0.0];
    let with = |h: f64, dx: f64| {
        let mut b = anchor;
        b[6] = h;
        b[3] = dx;
        b
    };
    let floor = 1e-5;
    let boxes = [
        with(pi * (1.0 + 1e-8), 3.9), // residual within float32 error of the jump at π
        with(-pi * (1.0 - 1e-8), 3.9), // and of the jump at −π
        with(3.0, 3.9),               // 0.14 rad from it: stable
        with(pi + 2e-3, 3.9),         // 2e-3 rad beyond it: stable (wrapped)
        with(0.1, floor * (1.0 + 1e-8)), // a length at the floor
        with(0.1, floor * 2.0),       // twice the floor: stable
    ];
    let mut inputs = TensorMap::new();
    inputs.insert("boxes".into(), rows(&boxes));
    inputs.insert("anchors".into(), rows(&[anchor; 6]));
    inputs.insert("d_codes".into(), ArrayD::from_elem(IxDyn(&[6, 7]), 0.5));
    let j = judge("box-encode", &params, &inputs);
    assert_eq!(unstable(&j, "codes"), vec![6, 13]);
    assert_eq!(unstable(&j, "d_boxes"), vec![4 * 7 + 3]);
    // The paper profile has no wrap and no floor: nothing to flag.
    let paper = registry::by_name("box-encode")
        .unwrap()
        .default_params(liga_ref::profile::Profile::Paper);
    let j = judge("box-encode", &paper, &inputs);
    assert_eq!(j.unstable_count(), 0);
}

#[test]
fn box_decode_flags_only_sizes_float32_cannot_hold() {
    let params = upstream("box-decode");
    let anchor = [20.0, -3.0, -1.0, 3.9, 1.6, 1.56, 0.0];
    let mut inputs = TensorMap::new();
    inputs.insert(
        "codes".into(),
        rows(&[[0.1, 0.2, 0.3, 90.0, 5.0, -5.0, 4.0], [0.0; 7]]),
    );
    inputs.insert("anchors".into(), rows(&[anchor; 2]));
    inputs.insert("d_boxes".into(), ArrayD::from_elem(IxDyn(&[2, 7]), 0.5));
    let j = judge("box-decode", &params, &inputs);
    // exp(90) · 3.9 > f32::MAX.
    assert_eq!(unstable(&j, "boxes"), vec![3]);
    assert_eq!(unstable(&j, "d_codes"), vec![3]);
}

// ------------------------------------------------------------------ the CLI

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("liga-ref-f32b-{}-{name}", std::process::id()));
    let _ = fs::remove_dir_all(&dir);
    fs::create_dir_all(&dir).unwrap();
    dir
}

fn cli(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_liga-ref"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(args)
        .output()
        .expect("the binary runs")
}

fn text(o: &std::process::Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// `compare --precision f32` on the op's toy example inputs: a float32-rounded oracle
/// run passes, the same results with `spoil` applied fail (exit 1).
fn compare_judges(op: &str, profile: &str, spoil: impl Fn(&mut TensorMap)) {
    let dir = scratch(op);
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let (inp, good, bad) = (
        dir.join("in.npz"),
        dir.join("good.npz"),
        dir.join("bad.npz"),
    );
    let o = cli(&[
        "inputs",
        op,
        "--profile",
        profile,
        "--seed",
        "5",
        "--out",
        &s(&inp),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let operation = registry::by_name(op).unwrap();
    let params = operation.default_params(liga_ref::profile::Profile::from_name(profile).unwrap());
    let inputs = liga_ref::npz::read_npz(&inp).unwrap();
    let mut rounded = to_f32(&operation.run(&params, &to_f32(&inputs), "f32").unwrap());
    liga_ref::npz::write_npz(&good, &rounded).unwrap();
    spoil(&mut rounded);
    liga_ref::npz::write_npz(&bad, &rounded).unwrap();
    let compare = |cand: &Path| {
        let c = s(cand);
        let i = s(&inp);
        cli(&[
            "compare",
            op,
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
    let o = compare(&good);
    assert!(o.status.success(), "{op}: {}", text(&o));
    assert!(text(&o).contains("float32 error model of"), "{}", text(&o));
    let o = compare(&bad);
    assert_eq!(o.status.code(), Some(1), "{op}: {}", text(&o));
    let _ = fs::remove_dir_all(&dir);
}

#[test]
fn compare_in_float32_mode_judges_the_box_coder() {
    compare_judges("box-encode", "upstream", |m| {
        m.get_mut("codes").unwrap()[IxDyn(&[1, 4])] += 1e-4;
    });
    compare_judges("box-decode", "paper", |m| {
        m.get_mut("d_codes").unwrap()[IxDyn(&[2, 0])] *= 1.0 + 1e-4;
    });
}
