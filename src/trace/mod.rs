//! Traces (issue 22, `spec/trace.md`): one recorded LIGA-Stereo step of another
//! implementation, judged op by op.
//!
//! - [`graph`](mod@graph): the pipeline graph of a training and an inference step, both profiles,
//!   written once;
//! - [`format`](mod@format): the `.npz` trace file (members `<node>/<tensor>`, header `__trace__`);
//! - [`check`]: `liga-ref trace check` (each op on the trace's own inputs, judged as
//!   `compare` judges; the first divergent op; where the error sits; `--chain`);
//! - [`generate`]: `liga-ref trace generate`, the oracle's own complete trace;
//! - [`report`]: the HTML report with heat maps and per-axis profiles.

pub mod check;
pub mod format;
pub mod generate;
pub mod graph;
pub mod report;

pub use check::{check_trace, render_json, render_text, CheckOptions, Status, TraceReport};
pub use format::{open_trace, read_trace, Header, Trace, TraceWriter};
pub use graph::{graph, Graph, Node, Source, Step};

/// Opens the trace at `path` and checks it, reading each node's members as the check
/// reaches it (see [`check_trace`]); [`check::extract_node`] then gives one node's inputs,
/// parameters and recorded results, as `liga-ref trace extract` writes them.
///
/// ```
/// use liga_ref::trace::{check::extract_node, check_file, open_trace, render_text, CheckOptions};
/// use liga_ref::verify::Precision;
/// let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
///     .join("fixtures/trace_toy_train_upstream.npz");
/// let report = check_file(&path, CheckOptions { precision: Precision::F32, chain: false })?;
/// assert!(report.first_divergent().is_none(), "{}", render_text(&report));
/// let bev = extract_node(&mut open_trace(&path)?, "bev")?;
/// assert_eq!(bev.op, "bev");
/// assert!(bev.inputs.contains_key("volume") && bev.recorded.contains_key("bev"));
/// # Ok::<(), liga_ref::Error>(())
/// ```
pub fn check_file(path: &std::path::Path, options: CheckOptions) -> crate::Result<TraceReport> {
    let mut trace = open_trace(path)?;
    check_trace(&mut trace, &path.display().to_string(), options)
}
