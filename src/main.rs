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
    compare_results, compare_results_f32, render_compare, render_reports, verify, Precision,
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

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum StepArg {
    Train,
    Inference,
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
        /// Input tensors, named as `liga-ref list` shows; may be left out for an op that
        /// reads no tensors (`anchors`).
        #[arg(long)]
        inputs: Option<PathBuf>,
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
        inputs: Option<PathBuf>,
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
    /// Traces: a whole recorded step judged op by op (`check`), or the oracle's own
    /// trace of one step (`generate`); spec/trace.md.
    Trace {
        #[command(subcommand)]
        command: TraceCommand,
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
        /// Evaluate exactly the frames of this list (one name per line, as KITTI's
        /// `ImageSets/val.txt`); default: every ground-truth file.
        #[arg(long)]
        frames: Option<PathBuf>,
        /// Which average to report: 40 recall positions (the paper's tables) or 11
        /// (`--metric` is an older name for it).
        #[arg(long, visible_alias = "metric", value_enum, default_value = "r40")]
        average: AverageArg,
        /// Print JSON instead of the devkit's table.
        #[arg(long)]
        json: bool,
    },
}

/// `liga-ref trace …` (spec/trace.md).
#[derive(Subcommand)]
enum TraceCommand {
    /// Judge a recorded step op by op: each op of the pipeline graph run on the trace's
    /// own inputs to it, every recorded output and gradient judged as `compare` does;
    /// the first divergent op and where its error sits.
    Check {
        /// The trace (.npz with a `__trace__` header; spec/trace.md).
        trace: PathBuf,
        /// The recording's precision: f32 judges with each op's float32 error model
        /// (elements float32 can flip are exempt and counted).
        #[arg(long, value_enum, default_value = "f64")]
        precision: PrecisionArg,
        /// Print the report as JSON.
        #[arg(long)]
        json: bool,
        /// Also chain the oracle through the graph from the trace's cut tensors and
        /// report each recorded tensor's distance from the chained value (drift).
        #[arg(long)]
        chain: bool,
        /// Write an HTML report (table, heat maps, per-axis profiles) into this directory.
        #[arg(long)]
        report: Option<PathBuf>,
    },
    /// Write nodes of a trace as files `run` and `compare` take: for each node, the
    /// inputs the check feeds it (`inputs.npz`), its parameters (`params.json`) and its
    /// recorded results (`recorded.npz`), in `OUT/<node>/` (`:` in a node name becomes
    /// `_`).
    Extract {
        /// The trace.
        trace: PathBuf,
        /// Only this node (repeatable); every node if absent.
        #[arg(long = "node")]
        nodes: Vec<String>,
        /// The directory to write into (created if missing).
        #[arg(long)]
        out: PathBuf,
    },
    /// Write the oracle's complete trace of one step (cut tensors drawn from the seed).
    Generate {
        /// Toy (tens of KB) or paper size.
        #[arg(long, value_enum, default_value = "toy")]
        size: SizeArg,
        /// The seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// The profile (graph variant and parameters).
        #[arg(long, value_enum, default_value = "upstream")]
        profile: ProfileArg,
        /// Training or inference step.
        #[arg(long, value_enum, default_value = "train")]
        step: StepArg,
        /// Where to write the trace.
        #[arg(long)]
        out: PathBuf,
    },
}

/// What a command concluded, when it did not fail with an error.
enum Verdict {
    Ok,
    Failed,
    /// Bad input reported as a verdict (exit 2), e.g. a trace node whose inputs the op
    /// refused.
    BadInput,
}

/// Whether `op` reads no tensor at all (no input, no cotangent): `run` then needs no
/// `--inputs`.
fn reads_no_tensors(op: &dyn Op) -> bool {
    op.tensors().iter().all(|t| {
        !matches!(
            t.role,
            Role::Input | Role::NonDifferentiableInput | Role::Cotangent
        )
    })
}

/// The `--inputs` file's tensors and its name for messages; without `--inputs`, none,
/// for an op that reads no tensors.
fn read_inputs(
    op: &dyn Op,
    inputs: Option<PathBuf>,
) -> liga_ref::Result<(liga_ref::tensor::TensorMap, String)> {
    match inputs {
        Some(path) => Ok((
            npz::read_npz_for(&path, op.tensors())?,
            path.display().to_string(),
        )),
        None if reads_no_tensors(op) => Ok((Default::default(), "no inputs".to_string())),
        None => Err(Error::param(
            "inputs",
            format!(
                "op `{}` reads tensors: give --inputs FILE.npz (see `liga-ref list`)",
                op.name()
            ),
        )),
    }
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
            let trace_bytes = liga_ref::trace::generate::toy_fixture_bytes()?;
            let trace_path = out.join(liga_ref::trace::generate::TOY_FIXTURE);
            if check {
                fixtures::check_suite(&out, &rendered)?;
                match std::fs::read(&trace_path) {
                    Ok(bytes) if bytes == trace_bytes => {}
                    Ok(_) => {
                        return Err(Error::Drift(format!(
                            "{} differs from the generator's output",
                            trace_path.display()
                        )))
                    }
                    Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                        return Err(Error::Drift(format!("{} is missing", trace_path.display())))
                    }
                    Err(e) => return Err(Error::io(&trace_path, e)),
                }
                emit_line(&format!(
                    "{}: {} files match the generator byte for byte",
                    out.display(),
                    rendered.len() + 1
                ))?;
            } else {
                fixtures::write_suite(&out, &rendered)?;
                write_atomically(&trace_path, &trace_bytes)?;
                let cases: usize = suite.iter().map(|f| f.number_of_cases).sum();
                emit_line(&format!(
                    "wrote {} files ({} cases, and the toy trace) to {}",
                    rendered.len() + 1,
                    cases,
                    out.display()
                ))?;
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
            emit(&render_reports(&reports))?;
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
            let (tensors, inputs) = read_inputs(op, inputs)?;
            // Intermediates are built only when some will be written.
            let intermediates = all_outputs
                || outputs
                    .iter()
                    .any(|name| role_of(op, name) == Some(Role::Intermediate));
            let results =
                registry::run_checked(op, &params, &views_of(&tensors), &inputs, intermediates)
                    .map_err(|e| registry::name_parameters_source(e, &params_source))?;
            drop(tensors);
            let chosen = choose_results(op, &results, &outputs, all_outputs)?;
            let durability = if sync {
                npz::Durability::Synced
            } else {
                npz::Durability::Atomic
            };
            npz::write_results(
                &out,
                op.tensors(),
                chosen.iter().map(|&name| (name, &results[name])),
                durability,
            )?;
            emit_line(&format!("wrote {} ({})", out.display(), chosen.join(", ")))?;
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
            let (tensors, inputs) = read_inputs(op, inputs)?;
            let expected =
                registry::run_checked(op, &params, &views_of(&tensors), &inputs, intermediates)
                    .map_err(|e| registry::name_parameters_source(e, &params_source))?;
            // The float32 model reads the inputs, so it is derived before they are freed.
            let judgement = if precision == PrecisionArg::F32 {
                let mut judgement =
                    op.f32_model(&params, &tensors, &expected)?.ok_or_else(|| {
                        Error::param("precision", liga_ref::float32::no_model_message(op.id()))
                    })?;
                // The model also judges the intermediates; only those computed (the
                // candidate has them) are compared.
                judgement
                    .tensors
                    .retain(|name, _| expected.contains_key(name));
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
            let report = match judgement {
                Some(judgement) => compare_results_f32(
                    op,
                    &expected,
                    &got,
                    &candidate.display().to_string(),
                    &judgement,
                    forward_only,
                )?,
                None => compare_results(
                    op,
                    &expected,
                    &got,
                    &candidate.display().to_string(),
                    atol,
                    rtol,
                    forward_only,
                    f64_unstable.as_ref(),
                )?,
            };
            emit(&render_compare(&report))?;
            Ok(if report.all_passed() {
                Verdict::Ok
            } else {
                Verdict::Failed
            })
        }
        Command::Trace { command } => run_trace(command),
        Command::Eval {
            gt,
            det,
            frames,
            average,
            json,
        } => {
            let list = frames.as_deref().map(report::read_frame_list).transpose()?;
            let loaded = report::read_dirs(&gt, &det, list.as_deref())?;
            for warning in loaded.warnings() {
                eprintln!("liga-ref: warning: {warning}");
            }
            let params = kitti_eval::EvalParams::for_profile(Profile::Upstream);
            let result = kitti_eval::evaluate(&params, &loaded.frames)?;
            let avg = match average {
                AverageArg::R40 => report::Average::R40,
                AverageArg::R11 => report::Average::R11,
            };
            if json {
                emit(&report::render_json(&result, avg, Some(&loaded)))?;
            } else {
                emit_line(&format!(
                    "{} frames ({} without detections; {} detection files of no frame ignored)",
                    loaded.frames.len(),
                    loaded.without_det.len(),
                    loaded.unused_det.len()
                ))?;
                emit(&report::render_text(&result, avg))?;
            }
            Ok(Verdict::Ok)
        }
        Command::List => {
            print_list()?;
            Ok(Verdict::Ok)
        }
        Command::Params { op, profile } => {
            let op = registry::by_name(&op)?;
            emit(&fixtures::json::render(&op.default_params(profile.into())))?;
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
            emit_line(&format!("wrote {} ({})", out.display(), names.join(", ")))?;
            Ok(Verdict::Ok)
        }
    }
}

/// `liga-ref trace check|generate`.
fn run_trace(command: TraceCommand) -> liga_ref::Result<Verdict> {
    use liga_ref::trace;
    match command {
        TraceCommand::Check {
            trace: path,
            precision,
            json,
            chain,
            report,
        } => {
            let options = trace::CheckOptions {
                precision: precision.into(),
                chain,
            };
            let result = trace::check_file(&path, options)?;
            if json {
                emit_line(&format!(
                    "{}",
                    serde_json::to_string_pretty(&trace::render_json(&result))
                        .map_err(|e| Error::param("json", e.to_string()))?
                ))?;
            } else {
                emit(&trace::render_text(&result))?;
            }
            if let Some(dir) = report {
                trace::report::write_report(&dir, &result)?;
                if !json {
                    emit_line(&format!("report: {}", dir.join("index.html").display()))?;
                }
            }
            let (pass, fail, _, bad) = result.counts();
            Ok(if bad > 0 || pass + fail == 0 {
                if pass + fail + bad == 0 {
                    eprintln!("liga-ref: no node of the trace could be checked");
                }
                Verdict::BadInput
            } else if fail > 0 {
                Verdict::Failed
            } else {
                Verdict::Ok
            })
        }
        TraceCommand::Extract {
            trace: path,
            nodes,
            out,
        } => {
            let mut t = trace::open_trace(&path)?;
            let names: Vec<String> = if nodes.is_empty() {
                t.graph.nodes.iter().map(|n| n.name.to_string()).collect()
            } else {
                nodes
            };
            for name in &names {
                let node = trace::check::extract_node(&mut t, name)?;
                let dir = out.join(name.replace(':', "_"));
                std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
                let inputs = dir.join("inputs.npz");
                let params = dir.join("params.json");
                let recorded = dir.join("recorded.npz");
                liga_ref::npz::write_npz(&inputs, &node.inputs)?;
                liga_ref::npz::write_npz(&recorded, &node.recorded)?;
                let text = serde_json::to_string_pretty(&node.params)
                    .map_err(|e| Error::param("params", e.to_string()))?;
                write_atomically(&params, (text + "\n").as_bytes())?;
                let mut line = format!(
                    "{name}: liga-ref compare {} --inputs {} --params {} --candidate {}",
                    node.op,
                    inputs.display(),
                    params.display(),
                    recorded.display()
                );
                if !node.missing.is_empty() {
                    line += &format!("  (cannot run: missing {})", node.missing.join(", "));
                } else if !node.missing_cotangents.is_empty() {
                    line += &format!(
                        "  (forward only: missing {})",
                        node.missing_cotangents.join(", ")
                    );
                }
                emit_line(&line)?;
            }
            Ok(Verdict::Ok)
        }
        TraceCommand::Generate {
            size,
            seed,
            profile,
            step,
            out,
        } => {
            let size = match size {
                SizeArg::Toy => ExampleSize::Toy,
                SizeArg::Paper => ExampleSize::Paper,
            };
            let step = match step {
                StepArg::Train => trace::Step::Train,
                StepArg::Inference => trace::Step::Inference,
            };
            let profile: Profile = profile.into();
            let header = trace::generate::header(profile, step, size, seed);
            let mut writer = trace::TraceWriter::create(&out, &header)?;
            let mut count = 0usize;
            trace::generate::generate(profile, step, size, seed, &mut |name, array| {
                count += 1;
                writer.add(name, array)
            })?;
            writer.finish()?;
            emit_line(&format!(
                "wrote {} ({} step, {} profile, {count} tensors)",
                out.display(),
                step.name(),
                profile
            ))?;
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

fn print_list() -> liga_ref::Result<()> {
    for op in registry::all() {
        emit_line(&format!(
            "{} — {} ({})",
            op.name(),
            op.title(),
            op.equation()
        ))?;
        emit_line(&format!(
            "  module: {}   spec: {}   fixtures: fixtures/{}.json",
            op.module(),
            op.spec_page(),
            op.id()
        ))?;
        emit_line("  tensors:")?;
        for t in op.tensors() {
            emit_line(&format!(
                "    {:<16} {:<22} {:<22} {:<8} {}",
                t.name,
                t.layout,
                t.role.label(),
                t.kind.label(),
                t.meaning
            ))?;
        }
        emit_line(&format!(
            "  parameters (paper profile; `liga-ref params {} --profile upstream` for the other):",
            op.name()
        ))?;
        for line in fixtures::json::render(&op.default_params(Profile::Paper)).lines() {
            emit_line(&format!("    {line}"))?;
        }
        emit_line("")?;
    }
    Ok(())
}

/// What errors on standard output name as their path.
const STDOUT: &str = "<standard output>";

/// Writes `text` to standard output. A write error is an [`Error::Io`] on [`STDOUT`]; a
/// reader that closed the pipe early (`liga-ref list | head -2`) makes it a broken pipe,
/// which [`main`] ends quietly with status 0, as `head` expects of a writer.
fn emit(text: &str) -> liga_ref::Result<()> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    out.write_all(text.as_bytes())
        .and_then(|()| out.flush())
        .map_err(|e| Error::io(STDOUT, e))
}

/// Writes `bytes` to a temporary file beside `path`, then renames it into place, so that
/// `path` is never left half-written.
fn write_atomically(path: &Path, bytes: &[u8]) -> liga_ref::Result<()> {
    let name = path
        .file_name()
        .map_or("out".into(), |n| n.to_string_lossy());
    let tmp = path.with_file_name(format!(".{name}.tmp-{}", std::process::id()));
    std::fs::write(&tmp, bytes).map_err(|e| Error::io(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))
}

/// [`emit`] of `text` and a newline.
fn emit_line(text: &str) -> liga_ref::Result<()> {
    emit(&format!("{text}\n"))
}

/// Whether `e` is a write to standard output whose reader has gone.
fn is_closed_stdout(e: &Error) -> bool {
    matches!(e, Error::Io { path, source }
        if path.as_os_str() == STDOUT && source.kind() == std::io::ErrorKind::BrokenPipe)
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
        Ok(Ok(Verdict::BadInput)) => ExitCode::from(2),
        Ok(Err(e)) if is_closed_stdout(&e) => ExitCode::SUCCESS,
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
