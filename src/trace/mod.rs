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
/// reaches it (see [`check_trace`]).
pub fn check_file(path: &std::path::Path, options: CheckOptions) -> crate::Result<TraceReport> {
    let mut trace = open_trace(path)?;
    check_trace(&mut trace, &path.display().to_string(), options)
}
