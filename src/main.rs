//! `liga-ref`: generate the golden fixtures, judge another implementation, run the
//! oracle on `.npz` tensors, evaluate KITTI detections (`eval`). Exit status: 0 success, 1 a candidate failed (or the
//! fixtures drifted), 2 bad input or usage, 3 an internal error (a bug: please report).

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{Parser, Subcommand, ValueEnum};

use liga_ref::eval::{kitti_eval, report};
use liga_ref::profile::Profile;
use liga_ref::registry::{self, ExampleSize, Op, Role};
use liga_ref::tensor::views_of;
use liga_ref::verify::{
    compare_results, compare_tensor_f32, render_compare, render_reports, verify, Precision,
    VerifyOptions,
};
use liga_ref::{cases, fixtures, npz, Error};

#[derive(Parser)]
#[command(
    name = "liga-ref",
    version,
    about = "Reference implementation (oracle) of the LIGA-Stereo equations"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Clone, Copy, ValueEnum)]
enum ProfileArg {
    Paper,
    Upstream,
}

impl From<ProfileArg> for Profile {
    fn from(p: ProfileArg) -> Self {
        match p {
            ProfileArg::Paper => Profile::Paper,
            ProfileArg::Upstream => Profile::Upstream,
        }
    }
}

/// The precision the candidate computes in.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum PrecisionArg {
    /// f64: the op's f64 tolerances (scaled by --tolerance-scale in `verify`).
    F64,
    /// float32: each case's tolerances from the op's float32 error model; elements
    /// float32 can flip are exempt and counted.
    F32,
}

impl From<PrecisionArg> for Precision {
    fn from(p: PrecisionArg) -> Self {
        match p {
            PrecisionArg::F64 => Precision::F64,
            PrecisionArg::F32 => Precision::F32,
        }
    }
}

#[derive(Clone, Copy, ValueEnum)]
enum SizeArg {
    Toy,
    Paper,
}

#[derive(Clone, Copy, ValueEnum)]
enum AverageArg {
    R40,
    R11,
}

#[derive(Subcommand)]
enum Command {
    /// Write the golden fixture suite (or, with --check, compare it byte for byte).
    Generate {
        /// The fixture directory.
        #[arg(long, default_value = "fixtures")]
        out: PathBuf,
        /// Do not write: fail if any file in --out differs from what would be written.
        #[arg(long)]
        check: bool,
    },
    /// Judge a candidate directory against the golden fixtures.
    Verify {
        /// Directory with one `<op>.json` candidate file per fixture file.
        #[arg(long)]
        candidate: PathBuf,
        /// The fixture directory (with MANIFEST.json).
        #[arg(long, default_value = "fixtures")]
        fixtures: PathBuf,
        /// Only this op (repeatable); all ops if absent.
        #[arg(long = "op")]
        ops: Vec<String>,
        /// Compare outputs only.
        #[arg(long)]
        forward_only: bool,
        /// Multiply every f64 tolerance by this factor (f64 precision only; for a
        /// float32 candidate use --precision f32).
        #[arg(long, default_value_t = 1.0)]
        tolerance_scale: f64,
        /// The candidate's precision: f32 judges each case with the tolerances the op's
        /// float32 error model derived from it, and exempts elements float32 can flip.
        #[arg(long, value_enum, default_value = "f64")]
        precision: PrecisionArg,
    },
    /// Run an op on the tensors of an .npz file and write its outputs (and gradients,
    /// when the inputs carry the cotangents) to another .npz file.
    Run {
        /// The op (see `liga-ref list`).
        op: String,
        /// Input tensors, named as `liga-ref list` shows.
        #[arg(long)]
        inputs: PathBuf,
        /// A JSON file with the op's full parameters (see `liga-ref params`).
        #[arg(long, conflicts_with = "profile")]
        params: Option<PathBuf>,
        /// Use a profile's default parameters instead of --params.
        #[arg(long, value_enum)]
        profile: Option<ProfileArg>,
        /// Where to write the results.
        #[arg(long)]
        out: PathBuf,
        /// Write only these results (comma-separated names, e.g. `volume,d_feat_left`);
        /// default: the primary outputs and gradients (`liga-ref list` marks the others
        /// "output (on request)").
        #[arg(long, value_delimiter = ',', conflicts_with = "all_outputs")]
        outputs: Vec<String>,
        /// Write every result, intermediates included.
        #[arg(long)]
        all_outputs: bool,
        /// Sync the file to disk before and the directory after the atomic rename (slow
        /// at paper size; see README).
        #[arg(long)]
        sync: bool,
    },
    /// Run an op and compare a candidate's .npz results with the oracle's.
    Compare {
        /// The op (see `liga-ref list`).
        op: String,
        /// Input tensors.
        #[arg(long)]
        inputs: PathBuf,
        /// A JSON file with the op's full parameters.
        #[arg(long, conflicts_with = "profile")]
        params: Option<PathBuf>,
        /// Use a profile's default parameters instead of --params.
        #[arg(long, value_enum)]
        profile: Option<ProfileArg>,
        /// The candidate's results, named like the oracle's outputs and gradients.
        #[arg(long)]
        candidate: PathBuf,
        /// Absolute tolerance (default: the op's f64 tolerance).
        #[arg(long)]
        atol: Option<f64>,
        /// Relative tolerance (default: the op's f64 tolerance).
        #[arg(long)]
        rtol: Option<f64>,
        /// Compare outputs only.
        #[arg(long)]
        forward_only: bool,
        /// The candidate's precision: f32 derives each element's tolerance from these
        /// inputs with the op's float32 error model (not with --atol/--rtol).
        #[arg(long, value_enum, default_value = "f64", conflicts_with_all = ["atol", "rtol"])]
        precision: PrecisionArg,
    },
    /// List the ops with their equations, spec pages, tensors and parameters.
    List,
    /// Print an op's full default parameters for a profile, as JSON.
    Params {
        /// The op.
        op: String,
        /// Which profile's defaults.
        #[arg(long, value_enum, default_value = "paper")]
        profile: ProfileArg,
    },
    /// Write seeded random inputs for an op (toy or paper size) to an .npz file.
    Inputs {
        /// The op.
        op: String,
        /// A JSON file with the op's full parameters.
        #[arg(long, conflicts_with = "profile")]
        params: Option<PathBuf>,
        /// Use a profile's default parameters instead of --params.
        #[arg(long, value_enum)]
        profile: Option<ProfileArg>,
        /// Toy or paper size.
        #[arg(long, value_enum, default_value = "toy")]
        size: SizeArg,
        /// The seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Leave out the cotangents (forward only).
        #[arg(long)]
        no_cotangents: bool,
        /// Where to write them.
        #[arg(long)]
        out: PathBuf,
    },
    /// KITTI evaluation (AP for 2D, BEV and 3D boxes, and AOS) of a detection directory
    /// against a ground-truth directory of KITTI label files (spec/evaluation.md).
    Eval {
        /// Ground-truth labels, one `<frame>.txt` per frame (15 fields per line).
        #[arg(long)]
        gt: PathBuf,
        /// Detections, one `<frame>.txt` per frame (16 fields: the label + score).
        #[arg(long)]
        det: PathBuf,
        /// Which average to report: 40 recall positions (the paper's tables) or 11.
        #[arg(long, value_enum, default_value = "r40")]
        metric: AverageArg,
        /// Print JSON instead of the devkit's table.
        #[arg(long)]
        json: bool,
    },
}

/// What a command concluded, when it did not fail with an error.
enum Verdict {
    Ok,
    Failed,
}

fn load_params(
    op: &dyn Op,
    params: &Option<PathBuf>,
    profile: Option<ProfileArg>,
) -> liga_ref::Result<(serde_json::Value, String)> {
    match (params, profile) {
        (Some(path), _) => {
            let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
            let value =
                serde_json::from_str(&text).map_err(|e| Error::format(path, e.to_string()))?;
            Ok((value, path.display().to_string()))
        }
        (None, Some(p)) => Ok((
            op.default_params(p.into()),
            format!("{} defaults", Profile::from(p)),
        )),
        (None, None) => Err(Error::param(
            "params",
            "give --params FILE or --profile paper|upstream",
        )),
    }
}

fn run_command(cli: Cli) -> liga_ref::Result<Verdict> {
    match cli.command {
        Command::Generate { out, check } => {
            let suite = cases::suite()?;
            let rendered = fixtures::render_suite(&suite);
            if check {
                fixtures::check_suite(&out, &rendered)?;
                println!(
                    "{}: {} files match the generator byte for byte",
                    out.display(),
                    rendered.len()
                );
            } else {
                fixtures::write_suite(&out, &rendered)?;
                let cases: usize = suite.iter().map(|f| f.number_of_cases).sum();
                println!(
                    "wrote {} files ({} cases) to {}",
                    rendered.len(),
                    cases,
                    out.display()
                );
            }
            Ok(Verdict::Ok)
        }
        Command::Verify {
            candidate,
            fixtures,
            ops,
            forward_only,
            tolerance_scale,
            precision,
        } => {
            let options = VerifyOptions {
                ops,
                forward_only,
                tolerance_scale,
                precision: precision.into(),
            };
            let reports = verify(&fixtures, &candidate, &options)?;
            print!("{}", render_reports(&reports));
            Ok(if reports.iter().all(|r| r.all_passed()) {
                Verdict::Ok
            } else {
                Verdict::Failed
            })
        }
        Command::Run {
            op,
            inputs,
            params,
            profile,
            out,
            outputs,
            all_outputs,
            sync,
        } => {
            let op = registry::by_name(&op)?;
            let (params, params_source) = load_params(op, &params, profile)?;
            let tensors = npz::read_npz(&inputs)?;
            // Intermediates are built only when some will be written.
            let intermediates = all_outputs
                || outputs
                    .iter()
                    .any(|name| role_of(op, name) == Some(Role::Intermediate));
            let results = op
                .run_views_selected(
                    &params,
                    &views_of(&tensors),
                    &inputs.display().to_string(),
                    intermediates,
                )
                .map_err(|e| registry::name_parameters_source(e, &params_source))?;
            drop(tensors);
            let chosen = choose_results(op, &results, &outputs, all_outputs)?;
            let durability = if sync {
                npz::Durability::Synced
            } else {
                npz::Durability::Atomic
            };
            npz::write_arrays(
                &out,
                chosen.iter().map(|&name| (name, &results[name])),
                durability,
            )?;
            println!("wrote {} ({})", out.display(), chosen.join(", "));
            Ok(Verdict::Ok)
        }
        Command::Compare {
            op,
            inputs,
            params,
            profile,
            candidate,
            atol,
            rtol,
            forward_only,
            precision,
        } => {
            let op = registry::by_name(&op)?;
            let (params, params_source) = load_params(op, &params, profile)?;
            // Intermediates are compared only when the candidate has them, so they are
            // built only then.
            let intermediates = npz::names(&candidate)?
                .iter()
                .any(|name| role_of(op, name) == Some(Role::Intermediate));
            let tensors = npz::read_npz(&inputs)?;
            let expected = op
                .run_views_selected(
                    &params,
                    &views_of(&tensors),
                    &inputs.display().to_string(),
                    intermediates,
                )
                .map_err(|e| registry::name_parameters_source(e, &params_source))?;
            // The float32 model reads the inputs, so it is derived before they are freed.
            let judgement = if precision == PrecisionArg::F32 {
                let judgement = op.f32_model(&params, &tensors, &expected)?.ok_or_else(|| {
                    Error::param("precision", liga_ref::float32::no_model_message(op.id()))
                })?;
                judgement.check_covers(op.id(), &expected)?;
                Some(judgement)
            } else {
                None
            };
            // f64: the decisions a correct f64 implementation can take the other way.
            let f64_unstable = if precision == PrecisionArg::F32 {
                None
            } else {
                op.f64_model(&params, &tensors, &expected)?
            };
            drop(tensors);
            let got = npz::read_npz(&candidate)?;
            if let Some(judgement) = judgement {
                return compare_results_f32(
                    op,
                    &expected,
                    &got,
                    &candidate,
                    &judgement,
                    forward_only,
                );
            }
            let report = compare_results(
                op,
                &expected,
                &got,
                &candidate.display().to_string(),
                atol,
                rtol,
                forward_only,
                f64_unstable.as_ref(),
            )?;
            print!("{}", render_compare(&report));
            Ok(if report.all_passed() {
                Verdict::Ok
            } else {
                Verdict::Failed
            })
        }
        Command::Eval {
            gt,
            det,
            metric,
            json,
        } => {
            let loaded = report::read_dirs(&gt, &det)?;
            let params = kitti_eval::EvalParams::for_profile(Profile::Upstream);
            let result = kitti_eval::evaluate(&params, &loaded.frames)?;
            let avg = match metric {
                AverageArg::R40 => report::Average::R40,
                AverageArg::R11 => report::Average::R11,
            };
            if json {
                print!("{}", report::render_json(&result, avg, Some(&loaded)));
            } else {
                println!(
                    "{} frames ({} without ground truth: their detections are false positives; {} without detections)",
                    loaded.frames.len(),
                    loaded.without_gt.len(),
                    loaded.without_det.len()
                );
                print!("{}", report::render_text(&result, avg));
            }
            Ok(Verdict::Ok)
        }
        Command::List => {
            print_list();
            Ok(Verdict::Ok)
        }
        Command::Params { op, profile } => {
            let op = registry::by_name(&op)?;
            print!(
                "{}",
                fixtures::json::render(&op.default_params(profile.into()))
            );
            Ok(Verdict::Ok)
        }
        Command::Inputs {
            op,
            params,
            profile,
            size,
            seed,
            no_cotangents,
            out,
        } => {
            let op = registry::by_name(&op)?;
            let (params, _) = load_params(op, &params, profile)?;
            let size = match size {
                SizeArg::Toy => ExampleSize::Toy,
                SizeArg::Paper => ExampleSize::Paper,
            };
            let tensors = op.example_inputs(&params, size, seed, !no_cotangents)?;
            npz::write_npz(&out, &tensors)?;
            let names: Vec<String> = tensors
                .iter()
                .map(|(k, v)| format!("{k} {:?}", v.shape()))
                .collect();
            println!("wrote {} ({})", out.display(), names.join(", "));
            Ok(Verdict::Ok)
        }
    }
}

/// The role `op` gives the tensor `name`, if it has one by that name.
fn role_of(op: &dyn Op, name: &str) -> Option<Role> {
    op.tensors().iter().find(|d| d.name == name).map(|d| d.role)
}

/// The names `run` writes: those asked for (each must be a result), or every result if
/// `all`, or else the primary ones (not [`Role::Intermediate`]).
fn choose_results<'a>(
    op: &dyn Op,
    results: &'a liga_ref::tensor::TensorMap,
    asked: &[String],
    all: bool,
) -> liga_ref::Result<Vec<&'a str>> {
    let role = |name: &str| role_of(op, name);
    if asked.is_empty() {
        return Ok(results
            .keys()
            .map(|k| k.as_str())
            .filter(|k| all || role(k) != Some(Role::Intermediate))
            .collect());
    }
    let mut chosen = Vec::new();
    for name in asked {
        match results.get_key_value(name.as_str()) {
            Some((k, _)) => {
                if !chosen.contains(&k.as_str()) {
                    chosen.push(k.as_str());
                }
            }
            None => {
                let have: Vec<&str> = results.keys().map(|k| k.as_str()).collect();
                let why = if role(name).is_some_and(|r| r == Role::Gradient) {
                    " (gradients need the cotangents in the inputs)"
                } else {
                    ""
                };
                return Err(Error::param(
                    "outputs",
                    format!(
                        "`{name}` is not a result of `{}` for these inputs{why}; it returned: {}",
                        op.name(),
                        have.join(", ")
                    ),
                ));
            }
        }
    }
    Ok(chosen)
}

/// `compare --precision f32`: each element against the allowance the op's float32 error
/// model derived from these inputs; unstable elements exempt and counted.
fn compare_results_f32(
    op: &dyn Op,
    expected: &liga_ref::tensor::TensorMap,
    got: &liga_ref::tensor::TensorMap,
    candidate: &Path,
    judgement: &liga_ref::float32::F32Judgement,
    forward_only: bool,
) -> liga_ref::Result<Verdict> {
    println!(
        "{:<18} {:<24} {:>12} {:>12} {:>6} {:>8}  worst element (allowed)",
        "tensor", "shape", "max |err|", "max rel err", "pass", "exempt"
    );
    let mut all = true;
    let mut exempt_total = 0usize;
    for (name, e) in expected {
        let role = role_of(op, name);
        let is_gradient = role == Some(Role::Gradient);
        if is_gradient && forward_only {
            continue;
        }
        let Some(j) = judgement.tensors.get(name) else {
            return Err(Error::param(
                format!("float32 model of `{}`", op.id()),
                format!("no allowance for `{name}`"),
            ));
        };
        let (cmp, exempt) = match got.get(name) {
            Some(g) => compare_tensor_f32(name, e, g, &j.allowed, &j.unstable),
            // As in the f64 comparison: intermediates are compared only when given.
            None if role == Some(Role::Intermediate) => continue,
            None => {
                all = false;
                println!("{name:<18} missing from {}", candidate.display());
                continue;
            }
        };
        exempt_total += exempt;
        all &= cmp.passed;
        let worst = match (&cmp.problem, &cmp.worst) {
            (Some(p), _) => p.clone(),
            (None, Some(w)) => format!(
                "{:?}: expected {:e}, got {:e} ({:e})",
                w.index, w.expected, w.got, w.allowed
            ),
            (None, None) => "-".into(),
        };
        println!(
            "{:<18} {:<24} {:>12.3e} {:>12.3e} {:>6} {:>8}  {}",
            name,
            format!("{:?}", e.shape()),
            cmp.max_abs,
            cmp.max_rel,
            if cmp.passed { "yes" } else { "NO" },
            exempt,
            worst
        );
    }
    println!(
        "tolerance: float32 error model of `{}` (spec: {}); {exempt_total} element(s) exempt as float32-unstable",
        op.id(),
        op.spec_page()
    );
    Ok(if all { Verdict::Ok } else { Verdict::Failed })
}

fn print_list() {
    for op in registry::all() {
        println!("{} — {} ({})", op.name(), op.title(), op.equation());
        println!(
            "  module: {}   spec: {}   fixtures: fixtures/{}.json",
            op.module(),
            op.spec_page(),
            op.id()
        );
        println!("  tensors:");
        for t in op.tensors() {
            println!(
                "    {:<16} {:<22} {:<22} {}",
                t.name,
                t.layout,
                t.role.label(),
                t.meaning
            );
        }
        println!(
            "  parameters (paper profile; `liga-ref params {} --profile upstream` for the other):",
            op.name()
        );
        for line in fixtures::json::render(&op.default_params(Profile::Paper)).lines() {
            println!("    {line}");
        }
        println!();
    }
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            let _ = e.print();
            return if e.use_stderr() {
                ExitCode::from(2)
            } else {
                ExitCode::SUCCESS
            };
        }
    };
    match std::panic::catch_unwind(move || run_command(cli)) {
        Ok(Ok(Verdict::Ok)) => ExitCode::SUCCESS,
        Ok(Ok(Verdict::Failed)) => ExitCode::from(1),
        Ok(Err(Error::Drift(msg))) => {
            eprintln!("liga-ref: fixture drift: {msg}");
            ExitCode::from(1)
        }
        Ok(Err(e)) => {
            eprintln!("liga-ref: error: {e}");
            ExitCode::from(2)
        }
        Err(_) => {
            eprintln!("liga-ref: internal error (a bug in liga-ref; the message above says where)");
            ExitCode::from(3)
        }
    }
}
