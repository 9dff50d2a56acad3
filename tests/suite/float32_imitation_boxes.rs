//! The float32 error models of the box coder (`box-encode`, `box-decode`, supplementary
//! Eq. S1) and of Eq. 4's mask, loss and running-scale step (`imitation-mask`,
//! `imitation`, `imitation-scale-update`): each model's bound holds for a genuine float32
//! evaluation written here with `f32` arithmetic on every golden case, a decision planted
//! at its margin is flagged unstable and one away from it is not, and
//! `compare --precision f32` judges the ops' example inputs through the CLI.

use std::f32::consts::{FRAC_PI_2, TAU};
use std::fs;
use std::path::{Path, PathBuf};

use liga_ref::fixtures::{tensors_from_json, Case, FixtureFile};
use liga_ref::float32::F32Judgement;
use liga_ref::registry;
use liga_ref::tensor::{from_flat, TensorMap};
use liga_ref::verify::{compare_tensor_f32, read_suite};
use ndarray::{ArrayD, IxDyn};

use crate::common;
use common::{cli, committed, judgement_of, text, to_f32};

fn fixture(op: &str) -> FixtureFile {
    read_suite(&committed())
        .unwrap()
        .into_iter()
        .find(|f| f.op == op)
        .unwrap_or_else(|| panic!("no fixture file for {op}"))
}

fn case_inputs(case: &Case) -> TensorMap {
    let mut inputs = tensors_from_json(&case.inputs, "inputs").unwrap();
    inputs.extend(tensors_from_json(&case.cotangents, "cotangents").unwrap());
    inputs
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

/// `compare --precision f32` on the op's toy example inputs: a float32-rounded oracle
/// run passes, the same results with `spoil` applied fail (exit 1).
fn compare_judges(op: &str, profile: &str, seed: &str, spoil: impl Fn(&mut TensorMap)) {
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
        seed,
        "--out",
        &s(&inp),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let operation = registry::by_name(op).unwrap();
    let params = operation.default_params(liga_ref::profile::Profile::from_name(profile).unwrap());
    let inputs = liga_ref::npz::read_npz(&inp).unwrap();
    let mut rounded = to_f32(&operation.run(&params, &to_f32(&inputs), "f32").unwrap());
    if op == "imitation" {
        // The example must have positive cells for the loss to be judged at all.
        assert!(rounded["n_pos_volume"][IxDyn(&[])] > 0.0, "seed {seed}");
    }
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
    compare_judges("box-encode", "upstream", "5", |m| {
        m.get_mut("codes").unwrap()[IxDyn(&[1, 4])] += 1e-4;
    });
    compare_judges("box-decode", "paper", "5", |m| {
        m.get_mut("d_codes").unwrap()[IxDyn(&[2, 0])] *= 1.0 + 1e-4;
    });
}

// ------------------------------------------------------------------ Eq. 4, float32

/// `M_fg` with every operation in float32 (spec/imitation.md, "M_fg").
fn mask_f32(params: &serde_json::Value, inputs: &TensorMap) -> TensorMap {
    let range: Vec<f32> = params["range"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap() as f32)
        .collect();
    let grid: Vec<usize> = params["grid"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap() as usize)
        .collect();
    let centres = params["positions"] == "voxel_centres";
    let inside_3d = params["height"] == "inside_3d" && grid.len() == 3;
    let margin = params["boundary"]["strict_with_margin"]["margin"]
        .as_f64()
        .map(|m| m as f32);
    let axis = |a: usize, count: usize| -> Vec<f32> {
        let (lo, hi) = (range[a], range[a + 3]);
        if centres || a == 2 {
            let v = (hi - lo) / count as f32;
            (0..count).map(|i| lo + (i as f32 + 0.5) * v).collect()
        } else if count == 1 {
            vec![lo]
        } else {
            let s = (hi - lo) / (count - 1) as f32;
            (0..count).map(|i| lo + i as f32 * s).collect()
        }
    };
    let (layers, ny, nx) = match grid.as_slice() {
        [y, x] => (1, *y, *x),
        [z, y, x] => (*z, *y, *x),
        _ => unreachable!(),
    };
    let (xs, ys, zs) = (axis(0, nx), axis(1, ny), axis(2, layers));
    let boxes = &inputs["boxes"];
    let (n_batch, m) = (boxes.shape()[0], boxes.shape()[1]);
    let mut out = Vec::new();
    for n in 0..n_batch {
        let list: Vec<[f32; 7]> = (0..m)
            .map(|k| std::array::from_fn(|c| boxes[IxDyn(&[n, k, c])] as f32))
            .filter(|b: &[f32; 7]| b.iter().any(|&v| v != 0.0))
            .collect();
        for &pz in zs.iter().take(layers) {
            for &py in &ys {
                for &px in &xs {
                    let hit = list.iter().any(|b| {
                        if inside_3d && (pz - b[2]).abs() > b[5] / 2.0 {
                            return false;
                        }
                        let (s, c) = b[6].sin_cos();
                        let (dx, dy) = (px - b[0], py - b[1]);
                        let (u, v) = (dx * c + dy * s, -(dx * s) + dy * c);
                        match margin {
                            None => u.abs() <= b[3] / 2.0 && v.abs() <= b[4] / 2.0,
                            Some(mg) => u.abs() < b[3] / 2.0 + mg && v.abs() < b[4] / 2.0 + mg,
                        }
                    });
                    out.push(if hit { 1.0 } else { 0.0 });
                }
            }
        }
    }
    let mut shape = vec![n_batch];
    shape.extend_from_slice(&grid);
    let mut map = TensorMap::new();
    map.insert("fg_mask".into(), from_flat(&shape, out).unwrap());
    map
}

/// One pair of Eq. 4 (spec/imitation.md) and its gradients, every operation in float32.
fn pair_f32(p: &serde_json::Value, inputs: &TensorMap, pair: &str, out: &mut TensorMap) -> f32 {
    let n = |what: &str| format!("{what}_{pair}");
    let v32 = |name: &str| -> Vec<f32> { inputs[&n(name)].iter().map(|&v| v as f32).collect() };
    let shape = inputs[&n("stereo")].shape().to_vec();
    let (batch, c_in) = (shape[0], shape[1]);
    let cells: usize = shape[2..].iter().product();
    let c_out = inputs[&n("weight")].shape()[0];
    let (f, w, b, t, fg) = (
        v32("stereo"),
        v32("weight"),
        v32("bias"),
        v32("lidar"),
        v32("fg_mask"),
    );
    let relu = p["relu"].as_bool().unwrap();
    let paper_norm = p["norm"] == "sum_of_squares";
    let scale: Vec<f32> = if p["scale"] == "given" {
        v32("scale")
    } else {
        (0..c_out)
            .map(|o| {
                let (mut sum, mut count) = (0f32, 0u32);
                for nn in 0..batch {
                    for &v in &t[(nn * c_out + o) * cells..(nn * c_out + o + 1) * cells] {
                        if v != 0.0 {
                            sum += v.abs();
                            count += 1;
                        }
                    }
                }
                if count > 0 {
                    sum / count as f32
                } else {
                    1.0
                }
            })
            .collect()
    };
    let positive: Vec<bool> = (0..batch * cells)
        .map(|cell| {
            let (nn, s) = (cell / cells, cell % cells);
            fg[cell] == 1.0 && (0..c_out).any(|o| t[(nn * c_out + o) * cells + s] != 0.0)
        })
        .collect();
    let n_pos = positive.iter().filter(|&&q| q).count();
    let min_count = p["normaliser"]["clamped_count_over_batch"]["min_count"].as_f64();
    let w_cell = min_count.map_or(1.0, |m| 1.0 / (n_pos as f32).max(m as f32));
    let mut z = vec![0f32; batch * c_out * cells];
    let mut r = vec![0f32; batch * c_out * cells];
    let mut acc = 0f32;
    for nn in 0..batch {
        for s in 0..cells {
            for o in 0..c_out {
                let idx = (nn * c_out + o) * cells + s;
                let mut zz = 0f32;
                for i in 0..c_in {
                    zz += w[o * c_in + i] * f[(nn * c_in + i) * cells + s];
                }
                z[idx] = zz + b[o];
                let act = if relu { z[idx].max(0.0) } else { z[idx] };
                r[idx] = act - t[idx] / scale[o];
            }
            if !positive[nn * cells + s] {
                continue;
            }
            let mut cell = 0f32;
            for o in 0..c_out {
                let ro = r[(nn * c_out + o) * cells + s];
                cell += if paper_norm {
                    ro * ro
                } else {
                    0.5 * (ro * ro) * w_cell
                };
            }
            acc += if paper_norm {
                cell
            } else {
                cell / c_out as f32
            };
        }
    }
    let loss = match min_count {
        None if n_pos == 0 => 0.0,
        None => acc / n_pos as f32,
        Some(_) => acc / batch as f32,
    };
    let scalar = |v: f64| ArrayD::from_elem(IxDyn(&[]), v);
    out.insert(n("loss"), scalar(loss as f64));
    out.insert(n("n_pos"), scalar(n_pos as f64));
    let mut mshape = vec![batch];
    mshape.extend_from_slice(&shape[2..]);
    let pm: Vec<f64> = positive
        .iter()
        .map(|&q| if q { 1.0 } else { 0.0 })
        .collect();
    out.insert(n("positive_mask"), from_flat(&mshape, pm).unwrap());
    out.insert(
        n("scale_used"),
        from_flat(&[c_out], scale.iter().map(|&v| v as f64).collect()).unwrap(),
    );
    if let Some(d_loss) = inputs.get("d_loss") {
        let d_loss = d_loss.iter().next().copied().unwrap() as f32;
        let a = if paper_norm { 2.0 } else { 1.0 / c_out as f32 };
        let q = match min_count {
            None if n_pos == 0 => 0.0,
            None => 1.0 / n_pos as f32,
            Some(_) => w_cell / batch as f32,
        };
        let factor = d_loss * (a * q);
        let (mut d_f, mut d_w, mut d_b) =
            (vec![0f32; f.len()], vec![0f32; w.len()], vec![0f32; c_out]);
        for nn in 0..batch {
            for s in 0..cells {
                if !positive[nn * cells + s] {
                    continue;
                }
                for o in 0..c_out {
                    let idx = (nn * c_out + o) * cells + s;
                    let dz = if !relu || z[idx] > 0.0 {
                        factor * r[idx]
                    } else {
                        0.0
                    };
                    for i in 0..c_in {
                        d_f[(nn * c_in + i) * cells + s] += w[o * c_in + i] * dz;
                        d_w[o * c_in + i] += dz * f[(nn * c_in + i) * cells + s];
                    }
                    d_b[o] += dz;
                }
            }
        }
        let to64 = |v: Vec<f32>| v.into_iter().map(f64::from).collect::<Vec<_>>();
        out.insert(n("d_stereo"), from_flat(&shape, to64(d_f)).unwrap());
        out.insert(n("d_weight"), from_flat(&[c_out, c_in], to64(d_w)).unwrap());
        out.insert(n("d_bias"), from_flat(&[c_out], to64(d_b)).unwrap());
    }
    loss
}

fn imitation_f32(params: &serde_json::Value, inputs: &TensorMap) -> TensorMap {
    let mut out = TensorMap::new();
    let mut total = 0f32;
    for pair in ["bev", "volume"] {
        if inputs.contains_key(&format!("stereo_{pair}")) {
            total += pair_f32(&params[pair], inputs, pair, &mut out);
        }
    }
    out.insert("loss".into(), ArrayD::from_elem(IxDyn(&[]), total as f64));
    out
}

/// The running-scale step (spec/imitation.md) in float32.
fn scale_update_f32(params: &serde_json::Value, inputs: &TensorMap) -> TensorMap {
    let lidar = &inputs["lidar"];
    let shape = lidar.shape();
    let (batch, channels) = (shape[0], shape[1]);
    let cells: usize = shape[2..].iter().product();
    let t: Vec<f32> = lidar.iter().map(|&v| v as f32).collect();
    let fg: Vec<f32> = inputs["fg_mask"].iter().map(|&v| v as f32).collect();
    let scale: Vec<f32> = inputs["scale"].iter().map(|&v| v as f32).collect();
    let m = params["momentum"].as_f64().unwrap() as f32;
    let min_cells = params["min_cells"].as_u64().unwrap() as usize;
    let positive: Vec<bool> = (0..batch * cells)
        .map(|cell| {
            let (n, s) = (cell / cells, cell % cells);
            fg[cell] == 1.0 && (0..channels).any(|c| t[(n * channels + c) * cells + s] != 0.0)
        })
        .collect();
    let p = positive.iter().filter(|&&q| q).count();
    let updated = p > min_cells;
    let mut batch_scale = vec![0f32; channels];
    let mut new = scale.clone();
    if updated {
        for c in 0..channels {
            let mut sum = 0f32;
            for n in 0..batch {
                for s in 0..cells {
                    if positive[n * cells + s] {
                        sum += t[(n * channels + c) * cells + s].abs();
                    }
                }
            }
            batch_scale[c] = sum / p as f32;
            new[c] = scale[c] * m + batch_scale[c] * (1.0 - m);
        }
    }
    let v64 = |v: Vec<f32>| from_flat(&[channels], v.into_iter().map(f64::from).collect()).unwrap();
    let mut out = TensorMap::new();
    out.insert("new_scale".into(), v64(new));
    out.insert("batch_scale".into(), v64(batch_scale));
    out.insert(
        "positive_cells".into(),
        ArrayD::from_elem(IxDyn(&[]), p as f64),
    );
    out.insert(
        "updated".into(),
        ArrayD::from_elem(IxDyn(&[]), if updated { 1.0 } else { 0.0 }),
    );
    out
}

#[test]
fn imitation_float32_evaluations_pass_every_golden_case() {
    every_case_passes("imitation_mask", mask_f32);
    every_case_passes("imitation", imitation_f32);
    every_case_passes("imitation_scale_update", scale_update_f32);
    rounded_oracle_passes("imitation_mask");
    rounded_oracle_passes("imitation");
    rounded_oracle_passes("imitation_scale_update");
}

#[test]
fn imitation_float32_models_catch_small_errors() {
    // A loss 1e-4 too large (relative), a scale step with momentum 0.999 for 0.99.
    for (group, case) in fixture("imitation").cases() {
        let mut got = imitation_f32(&group.params, &to_f32(&case_inputs(case)));
        let loss = got.get_mut("loss").unwrap();
        let v = loss[IxDyn(&[])];
        loss[IxDyn(&[])] = v + 1e-4 * v.abs() + 1e-6;
        assert!(!failures(case, &got).is_empty(), "case {}", case.id);
    }
    for (group, case) in fixture("imitation_scale_update").cases() {
        let mut params = group.params.clone();
        params["momentum"] = serde_json::json!(0.999);
        let got = scale_update_f32(&params, &to_f32(&case_inputs(case)));
        let moved = case.outputs["updated"].data[0].0 == 1.0;
        assert_eq!(!failures(case, &got).is_empty(), moved, "case {}", case.id);
    }
}

fn mask_params(boundary: serde_json::Value) -> serde_json::Value {
    serde_json::json!({
        "profile": "paper", "range": [0.0, 0.0, -1.0, 4.0, 4.0, 1.0], "grid": [4, 4],
        "positions": "voxel_centres", "height": "inside_3d", "boundary": boundary,
    })
}

#[test]
fn imitation_mask_flags_cells_at_a_box_edge_and_no_others() {
    // Cell centres at 0.5, 1.5, 2.5, 3.5. The box's x edges are 1e-9 m beyond the centres
    // 0.5 and 2.5 (x = 1.5 + 1e-9 is no float32 number: it rounds by ~1e-7 m), its y
    // edges 1e-3 m beyond the centres 0.5 and 2.5 (stable).
    let one = |x: f64| {
        ArrayD::from_shape_vec(IxDyn(&[1, 1, 7]), vec![x, 1.5, 0.0, 2.0, 2.002, 1.0, 0.0]).unwrap()
    };
    let mut inputs = TensorMap::new();
    inputs.insert("boxes".into(), one(1.5 + 1e-9));
    for boundary in [
        serde_json::json!("closed"),
        serde_json::json!({"strict_with_margin": {"margin": 0.0}}),
    ] {
        let j = judge("imitation-mask", &mask_params(boundary), &inputs);
        // Rows j = 0, 1, 2 (y inside), columns i = 0 and 2 (x at the edge).
        assert_eq!(unstable(&j, "fg_mask"), vec![0, 2, 4, 6, 8, 10]);
    }
    // A 3D grid with BEV-only heights repeats the exemptions on every layer.
    let mut volume = mask_params(serde_json::json!("closed"));
    volume["grid"] = serde_json::json!([2, 4, 4]);
    volume["height"] = serde_json::json!("bev_only");
    let j = judge("imitation-mask", &volume, &inputs);
    let layer = [0, 2, 4, 6, 8, 10];
    let both: Vec<usize> = layer
        .iter()
        .chain(&layer.map(|f| f + 16))
        .copied()
        .collect();
    assert_eq!(unstable(&j, "fg_mask"), both);
    // A 1e-5 margin puts the edge points 1e-5 m inside: stable at these coordinates.
    let margin = serde_json::json!({"strict_with_margin": {"margin": 1e-5}});
    let j = judge("imitation-mask", &mask_params(margin), &inputs);
    assert_eq!(j.unstable_count(), 0);
    // Exactly on the edge with float32 numbers throughout (x = 1.5): float32 computes
    // the local coordinates exactly, so the rule decides and nothing is exempt.
    inputs.insert("boxes".into(), one(1.5));
    let j = judge(
        "imitation-mask",
        &mask_params(serde_json::json!("closed")),
        &inputs,
    );
    assert_eq!(j.unstable_count(), 0);
    // A second box containing the edge cells beyond doubt makes them stable.
    let two = ArrayD::from_shape_vec(
        IxDyn(&[1, 2, 7]),
        vec![
            1.5 + 1e-9,
            1.5,
            0.0,
            2.0,
            2.002,
            1.0,
            0.0, //
            1.5,
            1.5,
            0.0,
            3.0,
            3.0,
            1.0,
            0.0,
        ],
    )
    .unwrap();
    inputs.insert("boxes".into(), two);
    let j = judge(
        "imitation-mask",
        &mask_params(serde_json::json!("closed")),
        &inputs,
    );
    assert_eq!(j.unstable_count(), 0);
}

/// Inputs of the upstream imitation loss (bev pair only) whose only non-zero LiDAR value
/// at the foreground cell 0 is `tiny`.
fn tiny_lidar_inputs(tiny: f64, bias: f64) -> (serde_json::Value, TensorMap) {
    let params = serde_json::json!({"bev": upstream("imitation")["bev"].clone()});
    let mut m = TensorMap::new();
    let t = |shape: &[usize], v: Vec<f64>| from_flat(shape, v).unwrap();
    m.insert("stereo_bev".into(), t(&[1, 1, 1, 3], vec![0.5, -0.25, 1.0]));
    m.insert("weight_bev".into(), t(&[1, 1], vec![0.75]));
    m.insert("bias_bev".into(), t(&[1], vec![bias]));
    m.insert("lidar_bev".into(), t(&[1, 1, 1, 3], vec![tiny, 2.0, 0.0]));
    m.insert("fg_mask_bev".into(), t(&[1, 1, 3], vec![1.0, 1.0, 1.0]));
    m.insert("scale_bev".into(), t(&[1], vec![1.5]));
    m.insert("d_loss".into(), ArrayD::from_elem(IxDyn(&[]), 1.0));
    (params, m)
}

#[test]
fn imitation_flags_lidar_values_float32_rounds_to_zero_and_the_relu_kink() {
    // 1e-46 rounds to 0 in float32: cell 0 leaves M_sp, N_pos changes, everything
    // continuous depends on N_pos.
    let (params, inputs) = tiny_lidar_inputs(1e-46, 0.1);
    let j = judge("imitation", &params, &inputs);
    assert_eq!(unstable(&j, "positive_mask_bev"), vec![0]);
    assert_eq!(unstable(&j, "n_pos_bev"), vec![0]);
    assert_eq!(unstable(&j, "loss"), vec![0]);
    assert_eq!(unstable(&j, "d_stereo_bev"), vec![0, 1, 2]);
    // 1e-30 is a normal float32 number: nothing flips.
    let (params, inputs) = tiny_lidar_inputs(1e-30, 0.1);
    assert_eq!(judge("imitation", &params, &inputs).unstable_count(), 0);
    // With the ReLU and z = 0.75 · (−0.25) + 0.1875 = 0 exactly at cell 1: its d_stereo.
    let (mut params, inputs) = tiny_lidar_inputs(1e-30, 0.1875);
    params["bev"]["relu"] = serde_json::json!(true);
    let j = judge("imitation", &params, &inputs);
    assert_eq!(unstable(&j, "d_stereo_bev"), vec![1]);
    assert_eq!(j.unstable_count(), 1);
    // The scale step: the same tiny value flips the count.
    let sparams = registry::by_name("imitation-scale-update")
        .unwrap()
        .default_params(liga_ref::profile::Profile::Upstream);
    for (tiny, flagged) in [(1e-46, true), (1e-30, false)] {
        let mut lidar = vec![2.0; 12];
        lidar[0] = tiny;
        let mut s = TensorMap::new();
        s.insert("scale".into(), from_flat(&[1], vec![1.0]).unwrap());
        s.insert("lidar".into(), from_flat(&[1, 1, 3, 4], lidar).unwrap());
        s.insert("fg_mask".into(), ArrayD::from_elem(IxDyn(&[1, 3, 4]), 1.0));
        let j = judge("imitation-scale-update", &sparams, &s);
        // 12 positive cells in f64, 11 in float32: both update, so `updated` is stable.
        assert_eq!(j.tensors["positive_cells"].unstable.len() == 1, flagged);
        assert!(j.tensors["updated"].unstable.is_empty());
        assert_eq!(j.tensors["new_scale"].unstable.len() == 1, flagged);
    }
}

#[test]
fn compare_in_float32_mode_judges_the_imitation_ops() {
    compare_judges("imitation-mask", "paper", "5", |m| {
        let t = m.get_mut("fg_mask").unwrap();
        let first = t.iter_mut().next().unwrap();
        *first = 1.0 - *first;
    });
    // Seed 13: a toy example with a positive volume cell (5 of the seeds 1-80 have one).
    compare_judges("imitation", "paper", "13", |m| {
        m.get_mut("loss_volume")
            .unwrap()
            .mapv_inplace(|v| v * (1.0 + 1e-4) + 1e-6);
    });
    compare_judges("imitation-scale-update", "upstream", "5", |m| {
        m.get_mut("new_scale").unwrap()[IxDyn(&[0])] *= 1.0 + 1e-4;
    });
}
