//! The command line: exit codes, error messages that name what and where, never a
//! panic, and `inputs` → `run` → `compare` end to end.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use liga_ref::npz::{read_npz, write_npz};

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_liga-ref"));
    c.current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

fn run(args: &[&str]) -> Output {
    bin().args(args).output().expect("the binary runs")
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("liga-ref-cli-{}-{name}", std::process::id()));
    let _ = fs::remove_dir_all(&dir);
    fs::create_dir_all(&dir).unwrap();
    dir
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn assert_no_panic(o: &Output) {
    let t = text(o);
    assert!(!t.contains("panicked"), "{t}");
    assert_ne!(o.status.code(), Some(101), "{t}");
}

#[test]
fn list_names_every_op_with_its_equation_and_spec_page() {
    let o = run(&["list"]);
    assert!(o.status.success(), "{}", text(&o));
    let t = text(&o);
    for op in liga_ref::registry::all() {
        assert!(
            t.contains(op.name()) && t.contains(op.equation()) && t.contains(op.spec_page()),
            "{t}"
        );
        // Each tensor's row gives its role and its element kind.
        for d in op.tensors() {
            let row = format!(
                "    {:<16} {:<22} {:<22} {:<8} ",
                d.name,
                d.layout,
                d.role.label(),
                d.kind.label()
            );
            assert!(t.contains(&row), "{}: no row {row:?}", op.name());
        }
    }
}

/// `liga-ref list | head -2`: a reader that closes the pipe early is not an error of
/// liga-ref. Its next write to standard output fails with a broken pipe, which ends it
/// quietly with status 0 (before, `println!` panicked and the process exited 3). First
/// with the read end closed before the process starts, so that its first write fails
/// whatever the timing; then as `head` does it, the reader closing after one line (the
/// process may have written everything into the pipe by then: it must end quietly too).
#[test]
fn a_reader_closing_the_pipe_early_ends_list_quietly() {
    use std::io::{BufRead, BufReader};
    use std::process::Stdio;
    for lines_read in [0, 1] {
        let (reader, writer) = std::io::pipe().expect("a pipe");
        let reader = if lines_read == 0 {
            drop(reader);
            None
        } else {
            Some(reader)
        };
        let mut command = bin();
        command
            .arg("list")
            .stdout(Stdio::from(writer))
            .stderr(Stdio::piped());
        let child = command.spawn().expect("the binary runs");
        // The parent's copy of the write end went into `command`: drop it, so that the
        // child holds the only one.
        drop(command);
        if let Some(reader) = reader {
            let mut first = String::new();
            BufReader::new(reader).read_line(&mut first).unwrap();
            assert!(first.contains(" — "), "{first}");
        }
        let o = child.wait_with_output().expect("the binary ends");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            o.status.success() && err.is_empty(),
            "after {lines_read} line(s): {:?}: {err}",
            o.status
        );
    }
}

#[test]
fn generate_check_passes_on_the_committed_fixtures() {
    let o = run(&["generate", "--check"]);
    assert!(o.status.success(), "{}", text(&o));
}

#[test]
fn generate_writes_the_same_bytes_as_committed_and_check_catches_an_edit() {
    let dir = scratch("gen");
    let o = run(&["generate", "--out", s(&dir)]);
    assert!(o.status.success(), "{}", text(&o));
    let committed = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures");
    for entry in fs::read_dir(&committed).unwrap() {
        let entry = entry.unwrap();
        let name = entry.file_name();
        assert_eq!(
            fs::read(entry.path()).unwrap(),
            fs::read(dir.join(&name)).unwrap(),
            "{name:?}"
        );
    }
    fs::write(dir.join("MANIFEST.json"), "{}").unwrap();
    let o = run(&["generate", "--check", "--out", s(&dir)]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert!(text(&o).contains("MANIFEST.json"), "{}", text(&o));
    let _ = fs::remove_dir_all(&dir);
}

#[test]
fn inputs_run_compare_round_trip_and_a_perturbation_fails() {
    let dir = scratch("run");
    let (inp, out, bad) = (dir.join("in.npz"), dir.join("out.npz"), dir.join("bad.npz"));
    for profile in ["paper", "upstream"] {
        let o = run(&[
            "inputs",
            "plane-sweep",
            "--profile",
            profile,
            "--seed",
            "5",
            "--out",
            s(&inp),
        ]);
        assert!(o.status.success(), "{}", text(&o));
        let o = run(&[
            "run",
            "plane-sweep",
            "--profile",
            profile,
            "--inputs",
            s(&inp),
            "--out",
            s(&out),
        ]);
        assert!(o.status.success(), "{}", text(&o));
        let results = read_npz(&out).unwrap();
        let names: Vec<&str> = results.keys().map(|k| k.as_str()).collect();
        assert_eq!(names, vec!["d_feat_left", "d_feat_right", "volume"]);
        let o = run(&[
            "compare",
            "plane-sweep",
            "--profile",
            profile,
            "--inputs",
            s(&inp),
            "--candidate",
            s(&out),
        ]);
        assert!(o.status.success(), "{}", text(&o));

        let mut perturbed = results.clone();
        perturbed
            .get_mut("d_feat_right")
            .unwrap()
            .iter_mut()
            .for_each(|v| *v *= 1.0 + 1e-9);
        write_npz(&bad, &perturbed).unwrap();
        let o = run(&[
            "compare",
            "plane-sweep",
            "--profile",
            profile,
            "--inputs",
            s(&inp),
            "--candidate",
            s(&bad),
        ]);
        assert_eq!(o.status.code(), Some(1), "{}", text(&o));
        assert!(text(&o).contains("d_feat_right"), "{}", text(&o));
        // Forward-only comparison ignores the gradients.
        let o = run(&[
            "compare",
            "plane-sweep",
            "--profile",
            profile,
            "--inputs",
            s(&inp),
            "--candidate",
            s(&bad),
            "--forward-only",
        ]);
        assert!(o.status.success(), "{}", text(&o));
    }
    let _ = fs::remove_dir_all(&dir);
}

#[test]
fn params_file_round_trips_through_run() {
    let dir = scratch("params");
    let o = run(&["params", "plane-sweep", "--profile", "upstream"]);
    assert!(o.status.success());
    let params = dir.join("p.json");
    fs::write(&params, &o.stdout).unwrap();
    let inp = dir.join("in.npz");
    assert!(run(&[
        "inputs",
        "plane-sweep",
        "--params",
        s(&params),
        "--out",
        s(&inp),
        "--no-cotangents"
    ])
    .status
    .success());
    let out = dir.join("out.npz");
    let o = run(&[
        "run",
        "plane-sweep",
        "--params",
        s(&params),
        "--inputs",
        s(&inp),
        "--out",
        s(&out),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(
        read_npz(&out).unwrap().keys().collect::<Vec<_>>(),
        vec!["volume"]
    );
    let _ = fs::remove_dir_all(&dir);
}

#[test]
fn bad_input_exits_2_with_a_message_naming_what_and_where() {
    let dir = scratch("bad");
    let missing = dir.join("nope.npz");
    let corrupt = dir.join("corrupt.npz");
    fs::write(&corrupt, b"not a zip").unwrap();
    let bad_params = dir.join("bad.json");
    fs::write(&bad_params, r#"{"profile": "paper", "typo": 1}"#).unwrap();
    let inp = dir.join("in.npz");
    assert!(run(&[
        "inputs",
        "plane-sweep",
        "--profile",
        "paper",
        "--out",
        s(&inp)
    ])
    .status
    .success());
    let mut with_extra = read_npz(&inp).unwrap();
    with_extra.insert("d_vol".into(), ndarray::ArrayD::zeros(ndarray::IxDyn(&[1])));
    let extra = dir.join("extra.npz");
    write_npz(&extra, &with_extra).unwrap();
    let mut with_nan = read_npz(&inp).unwrap();
    with_nan.get_mut("feat_right").unwrap()[[0, 1, 0, 3]] = f64::NAN;
    let nan = dir.join("nan.npz");
    write_npz(&nan, &with_nan).unwrap();
    let out = dir.join("out.npz");

    let cases: Vec<(Vec<&str>, &str)> = vec![
        (
            vec![
                "run",
                "plane-sweep",
                "--profile",
                "paper",
                "--inputs",
                s(&missing),
                "--out",
                s(&out),
            ],
            "nope.npz",
        ),
        (
            vec![
                "run",
                "plane-sweep",
                "--profile",
                "paper",
                "--inputs",
                s(&corrupt),
                "--out",
                s(&out),
            ],
            "corrupt.npz",
        ),
        (
            vec![
                "run",
                "plane-sweep",
                "--params",
                s(&bad_params),
                "--inputs",
                s(&inp),
                "--out",
                s(&out),
            ],
            "typo",
        ),
        (
            vec![
                "run",
                "plane-sweep",
                "--profile",
                "paper",
                "--inputs",
                s(&extra),
                "--out",
                s(&out),
            ],
            "d_vol",
        ),
        (
            vec![
                "run",
                "plane-sweep",
                "--profile",
                "paper",
                "--inputs",
                s(&nan),
                "--out",
                s(&out),
            ],
            "feat_right",
        ),
        (
            vec![
                "run",
                "no-such-op",
                "--profile",
                "paper",
                "--inputs",
                s(&inp),
                "--out",
                s(&out),
            ],
            "no-such-op",
        ),
        (
            vec!["run", "plane-sweep", "--inputs", s(&inp), "--out", s(&out)],
            "--params",
        ),
        (vec!["verify", "--candidate", s(&missing)], "nope.npz"),
        (
            vec![
                "compare",
                "plane-sweep",
                "--profile",
                "paper",
                "--inputs",
                s(&inp),
                "--candidate",
                s(&corrupt),
            ],
            "corrupt.npz",
        ),
    ];
    for (args, needle) in cases {
        let o = run(&args);
        assert_no_panic(&o);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", text(&o));
        assert!(
            text(&o).contains(needle),
            "{args:?} should mention {needle}: {}",
            text(&o)
        );
    }
    // Nothing was written by the failed runs.
    assert!(!out.exists());
    // Usage errors too exit 2 without a panic.
    let o = run(&["run"]);
    assert_no_panic(&o);
    assert_eq!(o.status.code(), Some(2));
    let _ = fs::remove_dir_all(&dir);
}

#[test]
fn verify_of_a_directory_without_candidates_fails_with_exit_1() {
    let dir = scratch("empty-candidate");
    let o = run(&["verify", "--candidate", s(&dir)]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert!(text(&o).contains("missing"), "{}", text(&o));
    let _ = fs::remove_dir_all(&dir);
}

#[test]
fn run_writes_the_primary_results_unless_told_otherwise() {
    let dir = scratch("run_outputs");
    let (inputs, out) = (dir.join("in.npz"), dir.join("out.npz"));
    let o = run(&[
        "inputs",
        "depth-loss",
        "--profile",
        "paper",
        "--out",
        s(&inputs),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let base = [
        "run",
        "depth-loss",
        "--profile",
        "paper",
        "--inputs",
        s(&inputs),
        "--out",
        s(&out),
    ];
    let keys = |extra: &[&str]| {
        let o = run(&[&base[..], extra].concat());
        assert!(o.status.success(), "{}", text(&o));
        read_npz(&out).unwrap().into_keys().collect::<Vec<_>>()
    };
    assert_eq!(keys(&[]), ["d_cost", "loss", "num_valid"]);
    assert_eq!(keys(&["--outputs", "target,loss"]), ["loss", "target"]);
    assert_eq!(keys(&["--all-outputs", "--sync"]).len(), 5);
    let o = run(&[&base[..], &["--outputs", "volume"]].concat());
    assert_eq!(o.status.code(), Some(2));
    assert!(
        text(&o).contains("`volume` is not a result of `depth-loss`"),
        "{}",
        text(&o)
    );
    assert_no_panic(&o);
}

#[test]
fn a_parameter_error_names_the_parameters_file_and_one_imitation_pair_is_enough() {
    let dir = scratch("imitation_pair");
    let (inputs, params, out) = (dir.join("in.npz"), dir.join("p.json"), dir.join("o.npz"));
    let o = run(&[
        "inputs",
        "imitation",
        "--profile",
        "paper",
        "--out",
        s(&inputs),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let mut bev_only = read_npz(&inputs).unwrap();
    bev_only.retain(|k, _| !k.ends_with("_volume"));
    write_npz(&inputs, &bev_only).unwrap();
    let mut p: serde_json::Value =
        serde_json::from_slice(&run(&["params", "imitation"]).stdout).unwrap();
    p.as_object_mut().unwrap().remove("volume");
    fs::write(&params, p.to_string()).unwrap();
    let args = [
        "run",
        "imitation",
        "--params",
        s(&params),
        "--inputs",
        s(&inputs),
        "--out",
        s(&out),
    ];
    let o = run(&args);
    assert!(o.status.success(), "{}", text(&o));
    assert!(read_npz(&out).unwrap().contains_key("loss_bev"));
    p.as_object_mut().unwrap().remove("bev");
    fs::write(&params, p.to_string()).unwrap();
    let o = run(&args);
    assert_eq!(o.status.code(), Some(2));
    let msg = text(&o);
    assert!(
        msg.contains(&format!("cannot read {}", params.display())),
        "{msg}"
    );
    assert!(msg.contains("no `bev` entry"), "{msg}");
    assert_no_panic(&o);
}

/// Issue 20: a parameter outside its domain is exit 2 naming it; a result that leaves the
/// f64 range is exit 2 naming the op, the result and the index (the registry's last
/// guard), never exit 0; `run anchors` needs no `--inputs`.
#[test]
fn parameter_domains_and_the_last_guard_on_the_command_line() {
    let dir = scratch("domains");
    let (params, out) = (dir.join("p.json"), dir.join("o.npz"));
    for (op, field, value) in [
        ("anchors-2d", "anchor_scale", 1e308),
        ("total-loss", "lambda_im", 1e308),
        ("decode-detections", "dir_limit_offset", -1e308),
    ] {
        let mut p: serde_json::Value =
            serde_json::from_slice(&run(&["params", op, "--profile", "upstream"]).stdout).unwrap();
        p[field] = serde_json::json!(value);
        fs::write(&params, p.to_string()).unwrap();
        let inputs = dir.join(format!("{op}.npz"));
        let o = run(&["inputs", op, "--profile", "upstream", "--out", s(&inputs)]);
        assert!(o.status.success(), "{}", text(&o));
        let o = run(&[
            "run",
            op,
            "--params",
            s(&params),
            "--inputs",
            s(&inputs),
            "--out",
            s(&out),
        ]);
        assert_no_panic(&o);
        assert_eq!(o.status.code(), Some(2), "{op}: {}", text(&o));
        let t = text(&o);
        assert!(
            t.contains(field) && t.contains("outside its domain"),
            "{op}: {t}"
        );
    }
    // Finite terms whose weighted sum overflows: only the last guard can stop it.
    let inputs = dir.join("total.npz");
    let o = run(&[
        "inputs",
        "total-loss",
        "--profile",
        "paper",
        "--out",
        s(&inputs),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let mut terms = read_npz(&inputs).unwrap();
    for t in terms.values_mut() {
        t.fill(1.5e308);
    }
    write_npz(&inputs, &terms).unwrap();
    let o = run(&[
        "run",
        "total-loss",
        "--profile",
        "paper",
        "--inputs",
        s(&inputs),
        "--out",
        s(&out),
    ]);
    assert_no_panic(&o);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    let t = text(&o);
    assert!(
        t.contains("op `total-loss` produced the non-finite value inf"),
        "{t}"
    );
    assert!(t.contains("at index"), "{t}");
    // An op without input tensors runs without --inputs; one with them says what to give.
    let o = run(&["run", "anchors", "--profile", "paper", "--out", s(&out)]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(read_npz(&out).unwrap().contains_key("anchors"));
    let o = run(&[
        "compare",
        "anchors",
        "--profile",
        "paper",
        "--candidate",
        s(&out),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let o = run(&["run", "bev", "--profile", "paper", "--out", s(&out)]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("give --inputs"), "{}", text(&o));
    let _ = fs::remove_dir_all(&dir);
}
