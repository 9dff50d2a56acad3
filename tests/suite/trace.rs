//! `liga-ref trace` (issue 22, spec/trace.md): the graph, the format, check, chain,
//! generate, and every kind of bad input.

use std::path::{Path, PathBuf};
use std::process::Command;

use liga_ref::profile::Profile;
use liga_ref::registry::ExampleSize;
use liga_ref::tensor::TensorMap;
use liga_ref::trace::format::{parse_header, read_trace, write_trace, Header};
use liga_ref::trace::generate::{toy_fixture_bytes, trace_bytes, TOY_FIXTURE};
use liga_ref::trace::graph::{graph, validate, Source, Step};
use liga_ref::trace::{check_trace, render_json, CheckOptions, Status, TraceReport};
use liga_ref::verify::Precision;
use ndarray::{ArrayD, Dimension, IxDyn};

const COMBOS: [(Profile, Step); 4] = [
    (Profile::Paper, Step::Train),
    (Profile::Upstream, Step::Train),
    (Profile::Paper, Step::Inference),
    (Profile::Upstream, Step::Inference),
];

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("liga-ref-trace-tests-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// The toy trace of a step, written to a file, and read back.
fn toy(profile: Profile, step: Step, name: &str) -> (PathBuf, Header, TensorMap) {
    let path = tmp(name);
    std::fs::write(
        &path,
        trace_bytes(profile, step, ExampleSize::Toy, 0).unwrap(),
    )
    .unwrap();
    let t = read_trace(&path).unwrap();
    (path, t.header, t.tensors)
}

fn write(path: &Path, header: &Header, tensors: &TensorMap) {
    write_trace(path, header, tensors.iter().map(|(k, v)| (k.as_str(), v))).unwrap();
}

fn check(path: &Path, precision: Precision, chain: bool) -> TraceReport {
    let mut t = read_trace(path).unwrap();
    check_trace(&mut t, "test", CheckOptions { precision, chain }).unwrap()
}

fn status<'a>(r: &'a TraceReport, node: &str) -> &'a Status {
    &r.nodes.iter().find(|n| n.node == node).unwrap().status
}

#[test]
fn every_graph_validates_and_the_spec_lists_every_node_and_edge() {
    let spec = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("spec/trace.md"))
        .unwrap();
    for (profile, step) in COMBOS {
        let g = graph(profile, step);
        validate(&g).unwrap();
        for n in &g.nodes {
            assert!(
                spec.contains(&format!("| `{}` |", n.name)),
                "spec/trace.md has no row for node `{}`",
                n.name
            );
            for i in &n.inputs {
                if let Source::Edge { node, tensor, .. } = i.source {
                    assert!(
                        spec.contains(&format!("edge `{node}/{tensor}`")),
                        "spec/trace.md does not list edge {node}/{tensor} -> {}/{}",
                        n.name,
                        i.tensor
                    );
                }
            }
        }
    }
}

#[test]
fn the_oracles_own_toy_traces_pass_in_both_precisions_and_the_chain_does_not_drift() {
    for (profile, step) in COMBOS {
        let (path, _, _) = toy(profile, step, &format!("own-{profile}-{}.npz", step.name()));
        for precision in [Precision::F64, Precision::F32] {
            let r = check(&path, precision, true);
            for n in &r.nodes {
                assert_eq!(
                    n.status,
                    Status::Pass,
                    "{profile} {} {}: {:?}",
                    step.name(),
                    n.node,
                    n
                );
                assert!(!n.tensors.is_empty());
                for t in &n.tensors {
                    let d = t
                        .drift
                        .as_ref()
                        .unwrap_or_else(|| panic!("{} {} not chained", n.node, t.name));
                    assert_eq!(d.worst_ratio, 0.0, "{} {} drifts", n.node, t.name);
                }
            }
            assert!(r.first_divergent().is_none());
        }
    }
}

/// Adds 1e-3 to every third element of the step's first volume (training) or its boxes
/// (inference) and writes the trace to `path` again.
fn plant_error(path: &Path, header: &Header, tensors: &mut TensorMap) {
    let planted = tensors
        .keys()
        .find(|k| k.ends_with("/volume") || k.ends_with("/boxes"))
        .cloned()
        .expect("a volume or boxes member");
    perturb(tensors, &planted, 1e-3, |ix| {
        ix.iter().sum::<usize>() % 3 == 0
    });
    write(path, header, tensors);
}

/// A report as JSON without the timings (`run_seconds`), which differ run to run.
fn without_timings(mut v: serde_json::Value) -> serde_json::Value {
    match &mut v {
        serde_json::Value::Object(map) => {
            map.remove("run_seconds");
            for x in map.values_mut() {
                *x = without_timings(x.take());
            }
        }
        serde_json::Value::Array(items) => {
            for x in items.iter_mut() {
                *x = without_timings(x.take());
            }
        }
        _ => {}
    }
    v
}

#[test]
fn a_trace_read_node_by_node_is_judged_as_one_read_whole_and_freed_as_it_goes() {
    use liga_ref::trace::format::open_trace;
    for (profile, step) in COMBOS {
        let (path, header, mut tensors) = toy(
            profile,
            step,
            &format!("lazy-{profile}-{}.npz", step.name()),
        );
        // A planted error, so that failing verdicts and their analyses are compared too.
        plant_error(&path, &header, &mut tensors);
        for precision in [Precision::F64, Precision::F32] {
            for chain in [false, true] {
                let options = CheckOptions { precision, chain };
                let mut whole = read_trace(&path).unwrap();
                let eager = check_trace(&mut whole, "t", options).unwrap();
                // Read whole: nothing is freed.
                assert_eq!(whole.tensors.len(), tensors.len());
                let mut lazy = open_trace(&path).unwrap();
                assert!(lazy.tensors.is_empty(), "open_trace reads no member's data");
                assert_eq!(
                    lazy.shapes.keys().collect::<Vec<_>>(),
                    tensors.keys().collect::<Vec<_>>()
                );
                let by_node = check_trace(&mut lazy, "t", options).unwrap();
                assert!(
                    lazy.tensors.is_empty(),
                    "{profile} {}: members left in memory after the check: {:?}",
                    step.name(),
                    lazy.tensors.keys().collect::<Vec<_>>()
                );
                assert_eq!(
                    without_timings(render_json(&by_node)),
                    without_timings(render_json(&eager)),
                    "{profile} {} {precision:?} chain {chain}",
                    step.name()
                );
            }
        }
    }
}

#[test]
fn extracted_nodes_are_judged_by_compare_as_the_check_judges_them() {
    let bin = env!("CARGO_BIN_EXE_liga-ref");
    for (profile, step) in COMBOS {
        let label = format!("{profile}-{}", step.name());
        let (path, header, mut tensors) = toy(profile, step, &format!("extract-{label}.npz"));
        plant_error(&path, &header, &mut tensors);
        let report = check(&path, Precision::F64, false);
        assert!(
            report.first_divergent().is_some(),
            "{label}: the planted error is seen"
        );
        let out = tmp(&format!("extract-{label}"));
        let o = Command::new(bin)
            .args(["trace", "extract"])
            .arg(&path)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let text = String::from_utf8(o.stdout).unwrap();
        for n in &report.nodes {
            let line = text
                .lines()
                .find(|l| l.starts_with(&format!("{}: ", n.node)))
                .unwrap_or_else(|| panic!("{label}: no line for {}:\n{text}", n.node));
            let command = line.split_once(": ").unwrap().1;
            let command = command.split("  (").next().unwrap();
            let args: Vec<&str> = command.split_whitespace().skip(1).collect();
            let c = Command::new(bin).args(&args).output().unwrap();
            let expected = match n.status {
                Status::Pass => Some(0),
                Status::Fail => Some(1),
                _ => None,
            };
            if let Some(code) = expected {
                assert_eq!(
                    c.status.code(),
                    Some(code),
                    "{label} {}: compare disagrees with the check ({:?})\n{}{}",
                    n.node,
                    n.status,
                    String::from_utf8_lossy(&c.stdout),
                    String::from_utf8_lossy(&c.stderr)
                );
            }
        }
    }
}

#[test]
fn the_toy_fixture_is_the_generators_output_and_reproducible() {
    let a = toy_fixture_bytes().unwrap();
    let b = toy_fixture_bytes().unwrap();
    assert_eq!(a, b);
    let committed = std::fs::read(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("fixtures")
            .join(TOY_FIXTURE),
    )
    .unwrap();
    assert!(
        committed == a,
        "fixtures/{TOY_FIXTURE} drifted: run liga-ref generate"
    );
    assert!(a.len() < 200_000, "the toy trace grew to {} bytes", a.len());
}

/// Adds `delta` to the elements of `member` selected by `pick(index)`.
fn perturb(t: &mut TensorMap, member: &str, delta: f64, pick: impl Fn(&[usize]) -> bool) {
    let a = t.get_mut(member).unwrap_or_else(|| panic!("no {member}"));
    for (idx, v) in a.indexed_iter_mut() {
        if pick(idx.slice()) {
            *v += delta;
        }
    }
}

#[test]
fn a_planted_error_is_localised_to_its_op_and_axis() {
    let (path, header, mut t) = toy(Profile::Upstream, Step::Train, "planted.npz");
    // A wrong border column (last x) of the resampled volume: voxel-resample fails, no
    // other node does, and the x-axis profile exceeds 1 only at the last index.
    perturb(&mut t, "voxel-resample/volume_3d", 1e-3, |i| i[4] == 3);
    // A wrong gradient in one depth plane of prob-volume's d_cost.
    perturb(&mut t, "prob-volume/d_cost", 1e-6, |i| i[1] == 1);
    let bad = tmp("planted-bad.npz");
    write(&bad, &header, &t);
    let _ = path;
    let r = check(&bad, Precision::F64, false);
    assert_eq!(r.first_divergent().unwrap().node, "prob-volume");
    for n in &r.nodes {
        let expected = if n.node == "voxel-resample" || n.node == "prob-volume" {
            Status::Fail
        } else {
            Status::Pass
        };
        assert_eq!(n.status, expected, "{}", n.node);
    }
    let vr = r.nodes.iter().find(|n| n.node == "voxel-resample").unwrap();
    let v = vr.tensors.iter().find(|t| t.name == "volume_3d").unwrap();
    let a = v.analysis.as_ref().unwrap();
    assert_eq!(a.out_of_allowance, 4 * 8 * 4);
    assert_eq!(a.first[0].index[4], 3);
    let x = &a.axis_profiles[4];
    assert!(x[3] > 1.0 && x[..3].iter().all(|&r| r <= 1.0), "{x:?}");
    let pv = r.nodes.iter().find(|n| n.node == "prob-volume").unwrap();
    let d = pv.tensors.iter().find(|t| t.name == "d_cost").unwrap();
    let p = &d.analysis.as_ref().unwrap().axis_profiles[1];
    assert!(p[1] > 1.0 && p[0] <= 1.0, "{p:?}");
    // The other results of those nodes still pass.
    assert!(vr
        .tensors
        .iter()
        .filter(|t| t.name != "volume_3d")
        .all(|t| t.comparison.passed));
    // The HTML report: the table, and for each failing tensor a heat map and one profile
    // per axis, every picture an SVG file beside the page.
    let dir = tmp("planted-report");
    liga_ref::trace::report::write_report(&dir, &r).unwrap();
    let html = std::fs::read_to_string(dir.join("index.html")).unwrap();
    assert!(html.contains("First divergent op:</b> <a href=\"#node-prob-volume\">"));
    for file in [
        "voxel-resample__volume_3d_heat.svg",
        "voxel-resample__volume_3d_axis4.svg",
        "prob-volume__d_cost_heat.svg",
    ] {
        assert!(html.contains(file), "{file} not shown");
        let svg = std::fs::read_to_string(dir.join(file)).unwrap();
        assert!(svg.contains("<svg") && svg.contains("</svg>"), "{file}");
        if file.contains("_axis") {
            // A frame, a grey line per power of ten (10^-3 to 10^6), the allowance in red.
            assert!(svg.matches("stroke=\"#E1E1E1\"").count() == 10, "{file}");
            assert!(svg.contains("stroke=\"#FF0000\""), "{file}");
            assert!(svg.contains("fill=\"none\" stroke=\"#000000\""), "{file}");
        }
    }
    assert!(html.contains("a grey line per power of ten"));
    // The same in float32 mode: a 1e-3 error is far beyond the float32 allowance, and
    // no other node is flagged.
    let r = check(&bad, Precision::F32, false);
    assert_eq!(*status(&r, "voxel-resample"), Status::Fail);
    for n in r
        .nodes
        .iter()
        .filter(|n| n.node != "voxel-resample" && n.node != "prob-volume")
    {
        assert_eq!(n.status, Status::Pass, "{}", n.node);
    }
}

#[test]
fn the_chain_shows_drift_where_the_local_check_passes() {
    let (_, header, mut t) = toy(Profile::Upstream, Step::Train, "drift.npz");
    // The recorded P_st is wrong, and everything downstream was computed from it (as an
    // implementation would): prob-volume fails locally; voxel-resample, fed the recorded
    // P_st, passes locally but drifts from the chained value.
    perturb(&mut t, "prob-volume/depth_probability", 0.05, |i| i[1] == 0);
    let path = tmp("drift-bad.npz");
    // voxel-resample's own output recomputed from the wrong P_st.
    let trace = {
        write(&path, &header, &t);
        read_trace(&path).unwrap()
    };
    let vr = graph(Profile::Upstream, Step::Train);
    let node = vr.node("voxel-resample").unwrap();
    let mut inputs = TensorMap::new();
    for name in [
        "stereo_volume",
        "semantic_feature",
        "projection",
        "d_volume_3d",
    ] {
        inputs.insert(
            name.into(),
            trace.get("voxel-resample", name).unwrap().clone(),
        );
    }
    inputs.insert(
        "depth_probability".into(),
        trace
            .get("prob-volume", "depth_probability")
            .unwrap()
            .clone(),
    );
    let out = node
        .op
        .run(&trace.params_of("voxel-resample").unwrap(), &inputs, "test")
        .unwrap();
    for (k, v) in &out {
        if let Some(slot) = t.get_mut(&format!("voxel-resample/{k}")) {
            *slot = v.clone();
        }
    }
    write(&path, &header, &t);
    let r = check(&path, Precision::F64, true);
    assert_eq!(r.first_divergent().unwrap().node, "prob-volume");
    assert_eq!(*status(&r, "voxel-resample"), Status::Pass);
    let v = r.nodes.iter().find(|n| n.node == "voxel-resample").unwrap();
    let drift = v
        .tensors
        .iter()
        .find(|t| t.name == "volume_3d")
        .and_then(|t| t.drift.clone())
        .unwrap();
    assert!(drift.worst_ratio > 1.0, "{drift:?}");
}

#[test]
fn partial_traces_are_not_checked_never_failed_or_passed() {
    let (_, header, mut t) = toy(Profile::Upstream, Step::Train, "partial.npz");
    t.remove("depth-loss/depth_gt");
    t.remove("anchors/anchors");
    // No result of bev recorded.
    t.retain(|k, _| !(k.starts_with("bev/") && k != "bev/volume" && k != "bev/d_bev"));
    // Cotangent of plane-sweep missing: checked forward only.
    t.remove("plane-sweep/d_volume");
    let path = tmp("partial-bad.npz");
    write(&path, &header, &t);
    let r = check(&path, Precision::F64, false);
    assert_eq!(
        *status(&r, "depth-loss"),
        Status::Missing(vec!["depth_gt".into()])
    );
    assert_eq!(*status(&r, "anchors"), Status::NothingRecorded);
    assert_eq!(
        *status(&r, "target-assign"),
        Status::Missing(vec!["anchors".into()])
    );
    assert_eq!(
        *status(&r, "det-loss"),
        Status::Missing(vec!["anchors".into()])
    );
    assert_eq!(*status(&r, "bev"), Status::NothingRecorded);
    // imitation reads bev/bev through the edge: missing now.
    assert_eq!(
        *status(&r, "imitation"),
        Status::Missing(vec!["stereo_volume".into()])
    );
    let ps = r.nodes.iter().find(|n| n.node == "plane-sweep").unwrap();
    assert_eq!(ps.status, Status::Pass);
    assert!(ps.tensors.iter().all(|t| t.name == "volume"));
    assert!(ps.notes.iter().any(|n| n.contains("forward only")));
    // The depth loss's cotangent is derived from total-loss; prob-volume still has it
    // through depth-loss/d_cost recorded.
    assert_eq!(*status(&r, "prob-volume"), Status::Pass);
    assert!(render_json(&r)["counts"]["not_checked"].as_u64().unwrap() >= 5);
}

fn expect_read_error(header: &Header, t: &TensorMap, name: &str, needle: &str) {
    let path = tmp(name);
    write(&path, header, t);
    let e = read_trace(&path).expect_err(name).to_string();
    assert!(e.contains(needle), "{name}: {e}");
}

#[test]
fn bad_traces_are_refused_with_the_member_named() {
    let (_, header, t) = toy(Profile::Upstream, Step::Train, "bad.npz");
    let mut u = t.clone();
    u.insert("no-such-op/x".into(), ArrayD::zeros(IxDyn(&[1])));
    expect_read_error(&header, &u, "bad1.npz", "`no-such-op` is not a node");
    let mut u = t.clone();
    u.insert("bev/no_such_tensor".into(), ArrayD::zeros(IxDyn(&[1])));
    expect_read_error(&header, &u, "bad2.npz", "has no tensor `no_such_tensor`");
    let mut u = t.clone();
    let a = u["bev/volume"].clone();
    let mut shape = a.shape().to_vec();
    shape[0] = 2;
    u.insert("bev/volume".into(), ArrayD::zeros(IxDyn(&shape)));
    expect_read_error(&header, &u, "bad3.npz", "mismatched batch sizes");
    let mut h = header.clone();
    h.params
        .insert("no-such-node".into(), serde_json::json!({}));
    expect_read_error(&h, &t, "bad4.npz", "not a node of the train graph");
    // An inference trace with a gradient.
    let (_, ih, mut it) = toy(Profile::Upstream, Step::Inference, "bad-inf.npz");
    it.insert("bev/d_bev".into(), ArrayD::zeros(IxDyn(&[1, 4, 4, 4])));
    expect_read_error(&ih, &it, "bad5.npz", "no gradients or cotangents");
    // Headers.
    for (text, needle) in [
        (
            r#"{"format": "liga-ref-trace", "version": 2, "profile": "paper", "step": "train"}"#,
            "version 2 is not known",
        ),
        (
            r#"{"format": "other", "version": 1, "profile": "paper", "step": "train"}"#,
            "format must be",
        ),
        (
            r#"{"format": "liga-ref-trace", "version": 1, "profile": "x", "step": "train"}"#,
            "profile must be",
        ),
        (
            r#"{"format": "liga-ref-trace", "version": 1, "profile": "paper", "step": "x"}"#,
            "step must be",
        ),
        (r#"not json"#, "not JSON"),
    ] {
        let e = parse_header(text, "t").expect_err(text).to_string();
        assert!(e.contains(needle), "{text}: {e}");
    }
    // No header at all.
    let path = tmp("noheader.npz");
    liga_ref::npz::write_npz(
        &path,
        &TensorMap::from([("bev/volume".to_string(), t["bev/volume"].clone())]),
    )
    .unwrap();
    assert!(read_trace(&path)
        .unwrap_err()
        .to_string()
        .contains("no `__trace__`"));
}

#[test]
fn bad_inputs_are_per_node_verdicts_never_passes() {
    let (_, mut header, mut t) = toy(Profile::Upstream, Step::Train, "badin.npz");
    // A non-finite input.
    t.get_mut("plane-sweep/feat_left").unwrap()[[0, 1, 2, 3]] = f64::NAN;
    // A wrong shape (projection must be (N, 3, 4)).
    t.insert(
        "voxel-resample/projection".into(),
        ArrayD::zeros(IxDyn(&[1, 3, 3])),
    );
    // A batched tensor without its batch axis: the node's own shape check, not a batch
    // size mismatch read off its first axis.
    let gt = t["depth-loss/depth_gt"].clone();
    let dropped = gt.index_axis(ndarray::Axis(0), 0).to_owned();
    t.insert("depth-loss/depth_gt".into(), dropped);
    // Unparsable parameters.
    header
        .params
        .insert("bev".into(), serde_json::json!({"vertical_axis": "two"}));
    let path = tmp("badin-bad.npz");
    write(&path, &header, &t);
    let r = check(&path, Precision::F64, false);
    match status(&r, "plane-sweep") {
        Status::BadInput(m) => {
            assert!(m.contains("feat_left") && m.contains("[0, 1, 2, 3]"), "{m}")
        }
        s => panic!("{s:?}"),
    }
    match status(&r, "voxel-resample") {
        Status::BadInput(m) => assert!(m.contains("projection"), "{m}"),
        s => panic!("{s:?}"),
    }
    match status(&r, "depth-loss") {
        Status::BadInput(m) => assert!(m.contains("depth_gt") && m.contains("(N, H, W)"), "{m}"),
        s => panic!("{s:?}"),
    }
    match status(&r, "bev") {
        Status::BadInput(m) => assert!(
            m.contains("invalid parameter `vertical_axis`") && m.contains("\"two\""),
            "{m}"
        ),
        s => panic!("{s:?}"),
    }
    assert_eq!(*status(&r, "total-loss"), Status::Pass);
    // The command line: exit 2, and a failing trace exits 1, a good one 0.
    let bin = env!("CARGO_BIN_EXE_liga-ref");
    let run = |p: &Path, extra: &[&str]| {
        Command::new(bin)
            .args(["trace", "check"])
            .arg(p)
            .args(extra)
            .output()
            .unwrap()
    };
    let out = run(&path, &[]);
    assert_eq!(
        out.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
    let (good, h2, mut t2) = toy(Profile::Paper, Step::Train, "cli-good.npz");
    let out = run(&good, &["--json"]);
    assert_eq!(out.status.code(), Some(0));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["counts"]["pass"], 16);
    perturb(&mut t2, "total-loss/L", 1.0, |_| true);
    let failing = tmp("cli-fail.npz");
    write(&failing, &h2, &t2);
    let out = run(&failing, &[]);
    assert_eq!(out.status.code(), Some(1));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("first divergent op: total-loss"), "{text}");
    let out = run(Path::new("/no/such/trace.npz"), &[]);
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn generate_command_writes_the_same_bytes_as_the_library() {
    let out = tmp("cli-gen.npz");
    let bin = env!("CARGO_BIN_EXE_liga-ref");
    let st = Command::new(bin)
        .args([
            "trace",
            "generate",
            "--size",
            "toy",
            "--seed",
            "3",
            "--profile",
            "paper",
            "--step",
            "inference",
            "--out",
        ])
        .arg(&out)
        .status()
        .unwrap();
    assert!(st.success());
    let lib = trace_bytes(Profile::Paper, Step::Inference, ExampleSize::Toy, 3).unwrap();
    assert!(std::fs::read(&out).unwrap() == lib);
    assert!(trace_bytes(Profile::Paper, Step::Inference, ExampleSize::Toy, 4).unwrap() != lib);
}

/// Issue 22: the committed toy trace is small (tens of kilobytes: compressed members) and
/// holds exactly the tensors of `trace generate --size toy --seed 0` (upstream, training).
#[test]
fn the_toy_fixture_is_small_and_holds_the_generated_tensors() {
    let committed = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures")
        .join(TOY_FIXTURE);
    let len = std::fs::metadata(&committed).unwrap().len();
    assert!(len < 100_000, "fixtures/{TOY_FIXTURE} is {len} bytes");
    let (_, header, tensors) = toy(Profile::Upstream, Step::Train, "toy-fixture-twin.npz");
    let fixture = read_trace(&committed).unwrap();
    assert_eq!(fixture.header.to_json(), header.to_json());
    assert_eq!(fixture.tensors.len(), tensors.len());
    for (name, array) in &tensors {
        let got = &fixture.tensors[name];
        assert_eq!(got.shape(), array.shape(), "{name}");
        assert!(
            got.iter()
                .zip(array.iter())
                .all(|(a, b)| a.to_bits() == b.to_bits()),
            "{name} differs"
        );
    }
}
