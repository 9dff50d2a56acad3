//! The trace file (`spec/trace.md`, "The trace format"): one `.npz` with a member
//! `<node>/<tensor>` per recorded tensor and a member `__trace__` holding the UTF-8 JSON
//! header `{"format": "liga-ref-trace", "version": 1, "profile", "step", "params"}`.
//! Reading checks the header, every member's node and tensor against the step's graph,
//! and the batch sizes, before any op runs. [`open_trace`] does this from the members'
//! `.npy` headers alone and leaves the data in the file, to be read node by node
//! ([`Trace::load`], [`Trace::release`]); [`read_trace`] also reads every member.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

use ndarray::{Array1, ArrayD};
use ndarray_npy::npy::header::Header as NpyHeader;
use ndarray_npy::NpzWriter;
use serde_json::Value;

use crate::npz::{dtype_of_descr, open_npz, read_one};
use crate::profile::Profile;
use crate::registry::Role;
use crate::tensor::TensorMap;
use crate::trace::graph::{graph, Graph, Step};
use crate::{Error, Result};

/// The `format` value of the header.
pub const TRACE_FORMAT: &str = "liga-ref-trace";
/// The only version this liga-ref reads and writes.
pub const TRACE_VERSION: u64 = 1;
/// The header member.
pub const HEADER_MEMBER: &str = "__trace__";

/// The parsed header.
#[derive(Clone, Debug, PartialEq)]
pub struct Header {
    /// The profile (graph variant and default parameters).
    pub profile: Profile,
    /// The step.
    pub step: Step,
    /// Parameters by node name (full parameter objects); absent nodes use defaults.
    pub params: BTreeMap<String, Value>,
    /// Free text naming the implementation, if given.
    pub implementation: Option<String>,
}

impl Header {
    /// The header as JSON text (keys in a fixed order).
    pub fn to_json(&self) -> String {
        let mut obj = serde_json::Map::new();
        obj.insert("format".into(), Value::from(TRACE_FORMAT));
        obj.insert("version".into(), Value::from(TRACE_VERSION));
        obj.insert("profile".into(), Value::from(self.profile.to_string()));
        obj.insert("step".into(), Value::from(self.step.name()));
        if let Some(i) = &self.implementation {
            obj.insert("implementation".into(), Value::from(i.clone()));
        }
        let params: serde_json::Map<String, Value> = self
            .params
            .iter()
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        obj.insert("params".into(), Value::Object(params));
        serde_json::to_string(&Value::Object(obj)).expect("JSON values serialise")
    }
}

/// A trace read from a file: header, graph, the index of its members (shape and dtype,
/// from their `.npy` headers) and the members read so far, keyed `<node>/<tensor>`
/// (every dtype widened exactly to f64).
#[derive(Clone, Debug)]
pub struct Trace {
    /// The header.
    pub header: Header,
    /// The step's graph in the header's profile.
    pub graph: Graph,
    /// The recorded tensors read so far: every member after [`read_trace`]; after
    /// [`open_trace`], those [`Trace::load`] has read and [`Trace::release`] not freed.
    pub tensors: TensorMap,
    /// The dtype each member had in the file (`float64`, `float32`, `int64`, …).
    pub dtypes: BTreeMap<String, &'static str>,
    /// The shape of every member (read or not).
    pub shapes: BTreeMap<String, Vec<usize>>,
    /// The step's batch size, if some batched tensor was recorded.
    pub batch: Option<usize>,
    /// The file members are read from on demand (`None`: every member is in `tensors`).
    pub lazy: Option<PathBuf>,
}

impl Trace {
    /// The recorded tensor `tensor` of node `node`, if it has been read.
    pub fn get(&self, node: &str, tensor: &str) -> Option<&ArrayD<f64>> {
        self.tensors.get(&member(node, tensor))
    }

    /// The shape of member `name`, whether it has been read or not.
    pub fn shape_of(&self, name: &str) -> Option<&[usize]> {
        self.shapes.get(name).map(Vec::as_slice)
    }

    /// Reads the members among `names` that the file has and that are not in memory
    /// yet (a trace read whole has nothing to read).
    pub fn load<'a>(&mut self, names: impl IntoIterator<Item = &'a str>) -> Result<()> {
        let Some(path) = &self.lazy else {
            return Ok(());
        };
        let wanted: Vec<&str> = names
            .into_iter()
            .filter(|n| self.shapes.contains_key(*n) && !self.tensors.contains_key(*n))
            .collect();
        if wanted.is_empty() {
            return Ok(());
        }
        let path = path.clone();
        let mut reader = open_npz(&path)?;
        for name in wanted {
            let (array, _) = read_one(&mut reader, name, &path)?;
            let array = if array.is_standard_layout() {
                array
            } else {
                array.as_standard_layout().into_owned()
            };
            self.tensors.insert(name.to_string(), array);
        }
        Ok(())
    }

    /// Frees the members read from the file that `keep` rejects (a trace read whole
    /// keeps everything: there is no file to read them from again).
    pub fn release(&mut self, keep: impl Fn(&str) -> bool) {
        if self.lazy.is_some() {
            self.tensors.retain(|name, _| keep(name));
        }
    }

    /// The parameters of node `node`: the header's, else the node's defaults.
    pub fn params_of(&self, node: &str) -> Option<Value> {
        self.header
            .params
            .get(node)
            .cloned()
            .or_else(|| self.graph.node(node).map(|n| n.default_params.clone()))
    }
}

/// The member name of a node's tensor.
pub fn member(node: &str, tensor: &str) -> String {
    format!("{node}/{tensor}")
}

/// Parses a header from its JSON text; `source` names the file in errors.
pub fn parse_header(text: &str, source: &str) -> Result<Header> {
    let v: Value = serde_json::from_str(text)
        .map_err(|e| Error::format(source, format!("`{HEADER_MEMBER}` is not JSON: {e}")))?;
    let obj = v
        .as_object()
        .ok_or_else(|| Error::format(source, format!("`{HEADER_MEMBER}` must be a JSON object")))?;
    for key in obj.keys() {
        if ![
            "format",
            "version",
            "profile",
            "step",
            "params",
            "implementation",
        ]
        .contains(&key.as_str())
        {
            return Err(Error::format(
                source,
                format!("`{HEADER_MEMBER}` has an unknown key `{key}`"),
            ));
        }
    }
    match obj.get("format").and_then(Value::as_str) {
        Some(TRACE_FORMAT) => {}
        other => {
            return Err(Error::format(
                source,
                format!("`{HEADER_MEMBER}`: format must be `{TRACE_FORMAT}`, found {other:?}"),
            ))
        }
    }
    match obj.get("version").and_then(Value::as_u64) {
        Some(TRACE_VERSION) => {}
        Some(v) => {
            return Err(Error::format(
                source,
                format!(
                    "trace format version {v} is not known to this liga-ref (it reads version {TRACE_VERSION})"
                ),
            ))
        }
        None => {
            return Err(Error::format(
                source,
                format!("`{HEADER_MEMBER}`: `version` must be a non-negative integer"),
            ))
        }
    }
    let profile = match obj.get("profile").and_then(Value::as_str) {
        Some("paper") => Profile::Paper,
        Some("upstream") => Profile::Upstream,
        other => {
            return Err(Error::format(
                source,
                format!(
                    "`{HEADER_MEMBER}`: profile must be `paper` or `upstream`, found {other:?}"
                ),
            ))
        }
    };
    let step = match obj
        .get("step")
        .and_then(Value::as_str)
        .and_then(Step::parse)
    {
        Some(s) => s,
        None => {
            return Err(Error::format(
                source,
                format!(
                    "`{HEADER_MEMBER}`: step must be `train` or `inference`, found {:?}",
                    obj.get("step")
                ),
            ))
        }
    };
    let params = match obj.get("params") {
        None => BTreeMap::new(),
        Some(Value::Object(m)) => m.iter().map(|(k, v)| (k.clone(), v.clone())).collect(),
        Some(_) => {
            return Err(Error::format(
                source,
                format!("`{HEADER_MEMBER}`: params must be an object of node name -> parameters"),
            ))
        }
    };
    let implementation = match obj.get("implementation") {
        None => None,
        Some(Value::String(s)) => Some(s.clone()),
        Some(_) => {
            return Err(Error::format(
                source,
                format!("`{HEADER_MEMBER}`: implementation must be a string"),
            ))
        }
    };
    Ok(Header {
        profile,
        step,
        params,
        implementation,
    })
}

/// The shape and dtype of every member, from its `.npy` header alone (the data stay in
/// the file).
fn member_headers(path: &Path) -> Result<BTreeMap<String, (Vec<usize>, &'static str)>> {
    let file = File::open(path)
        .map(BufReader::new)
        .map_err(|e| Error::io(path, e))?;
    let mut archive = zip::ZipArchive::new(file)
        .map_err(|e| Error::format(path, format!("not a valid .npz archive: {e}")))?;
    let raw: Vec<String> = archive.file_names().map(str::to_string).collect();
    let mut out = BTreeMap::new();
    for raw_name in raw {
        // numpy.savez appends `.npy` to each member name.
        let name = raw_name
            .strip_suffix(".npy")
            .unwrap_or(&raw_name)
            .to_string();
        if name == HEADER_MEMBER {
            continue;
        }
        let mut entry = archive
            .by_name(&raw_name)
            .map_err(|e| Error::format(path, format!("member `{name}`: {e}")))?;
        let header = NpyHeader::from_reader(&mut entry)
            .map_err(|e| Error::format(path, format!("member `{name}`: {e}")))?;
        let dtype = dtype_of_descr(&header.type_descriptor.to_string()).ok_or_else(|| {
            Error::format(
                path,
                format!(
                    "member `{name}`: expected dtype float64, float32, an integer type or bool"
                ),
            )
        })?;
        out.insert(name, (header.shape, dtype));
    }
    Ok(out)
}

/// Reads and checks a whole trace file: [`open_trace`], then every member.
pub fn read_trace(path: &Path) -> Result<Trace> {
    let mut trace = open_trace(path)?;
    let names: Vec<String> = trace.shapes.keys().cloned().collect();
    trace.load(names.iter().map(String::as_str))?;
    trace.lazy = None;
    Ok(trace)
}

/// Opens and checks a trace file from its members' headers: the header, every member
/// against the step's graph (node known, tensor of its op, no gradient or cotangent in an
/// inference trace), the `params` keys, and one batch size over every batched tensor. No
/// member's data is read: [`Trace::load`] reads them.
pub fn open_trace(path: &Path) -> Result<Trace> {
    let source = path.display().to_string();
    let mut reader = open_npz(path)?;
    let names = reader
        .names()
        .map_err(|e| Error::format(path, e.to_string()))?;
    if !names.iter().any(|n| n == HEADER_MEMBER) {
        return Err(Error::format(
            path,
            format!("no `{HEADER_MEMBER}` member: not a liga-ref trace (spec/trace.md)"),
        ));
    }
    let header_bytes: ArrayD<u8> = reader.by_name(HEADER_MEMBER).map_err(|e| {
        Error::format(
            path,
            format!("`{HEADER_MEMBER}` must be a 1-D uint8 array of UTF-8 JSON ({e})"),
        )
    })?;
    if header_bytes.ndim() != 1 {
        return Err(Error::format(
            path,
            format!(
                "`{HEADER_MEMBER}` must be 1-D, has shape {:?}",
                header_bytes.shape()
            ),
        ));
    }
    let text = String::from_utf8(header_bytes.iter().copied().collect())
        .map_err(|_| Error::format(path, format!("`{HEADER_MEMBER}` is not UTF-8")))?;
    let header = parse_header(&text, &source)?;
    let g = graph(header.profile, header.step);
    for node in header.params.keys() {
        if g.node(node).is_none() {
            return Err(Error::format(
                path,
                format!(
                    "params given for `{node}`, which is not a node of the {} graph ({} profile)",
                    header.step.name(),
                    header.profile
                ),
            ));
        }
    }
    let headers = member_headers(path)?;
    let mut dtypes = BTreeMap::new();
    let mut shapes = BTreeMap::new();
    let mut batch: Option<(usize, String)> = None;
    for name in names.iter().filter(|n| n.as_str() != HEADER_MEMBER) {
        // numpy.savez appends `.npy` to each member name; ndarray-npy strips it.
        let (node_name, tensor) = name.split_once('/').ok_or_else(|| {
            Error::format(
                path,
                format!("member `{name}` is not named `<node>/<tensor>`"),
            )
        })?;
        let node = g.node(node_name).ok_or_else(|| {
            Error::format(
                path,
                format!(
                    "member `{name}`: `{node_name}` is not a node of the {} graph ({} profile); nodes: {}",
                    header.step.name(),
                    header.profile,
                    g.nodes.iter().map(|n| n.name).collect::<Vec<_>>().join(", ")
                ),
            )
        })?;
        let role = node.role_of(tensor).ok_or_else(|| {
            Error::format(
                path,
                format!(
                    "member `{name}`: op `{}` has no tensor `{tensor}` (see `liga-ref list`)",
                    node.op.name()
                ),
            )
        })?;
        if header.step == Step::Inference && matches!(role, Role::Gradient | Role::Cotangent) {
            return Err(Error::format(
                path,
                format!("member `{name}`: an inference trace has no gradients or cotangents"),
            ));
        }
        if matches!(
            role,
            Role::Input | Role::NonDifferentiableInput | Role::Cotangent
        ) && node.input(tensor).is_none()
        {
            return Err(Error::format(
                path,
                format!(
                    "member `{name}`: the {} graph does not feed `{tensor}` to `{node_name}`",
                    header.step.name()
                ),
            ));
        }
        let (shape, dtype) = headers.get(name.as_str()).cloned().ok_or_else(|| {
            Error::format(path, format!("member `{name}`: not found in the archive"))
        })?;
        // A member of the wrong rank is left to its node's own shape check (a per-node
        // verdict naming the tensor and its layout), not read as a batch size.
        let rank_fits = node
            .op
            .tensors()
            .iter()
            .find(|d| d.name == tensor)
            .is_some_and(|d| d.layout_axes().accepts_rank(shape.len()));
        if node.is_batched_tensor(tensor) && !shape.is_empty() && rank_fits {
            let n = shape[0];
            match &batch {
                None => batch = Some((n, name.clone())),
                Some((b, first)) if *b != n => {
                    return Err(Error::format(
                        path,
                        format!(
                        "mismatched batch sizes: `{first}` has batch {b}, `{name}` has batch {n}"
                    ),
                    ))
                }
                Some(_) => {}
            }
        }
        dtypes.insert(name.clone(), dtype);
        shapes.insert(name.clone(), shape);
    }
    Ok(Trace {
        header,
        graph: g,
        tensors: TensorMap::new(),
        dtypes,
        shapes,
        batch: batch.map(|(b, _)| b),
        lazy: Some(path.to_path_buf()),
    })
}

/// Writes a trace member by member: the header first, then each member as it is
/// added (float64, C order, uncompressed), to a temporary file renamed into place by
/// [`TraceWriter::finish`]. The archive carries the zip format's fixed default timestamp,
/// so equal contents give equal bytes.
pub struct TraceWriter {
    path: std::path::PathBuf,
    tmp: std::path::PathBuf,
    writer: Option<NpzWriter<BufWriter<File>>>,
}

impl TraceWriter {
    /// Creates the temporary file and writes the header.
    pub fn create(path: &Path, header: &Header) -> Result<Self> {
        let file_name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .ok_or_else(|| Error::param("out", format!("{} is not a file path", path.display())))?;
        let tmp = path.with_file_name(format!(".{file_name}.tmp-{}", std::process::id()));
        let file = File::create(&tmp).map_err(|e| Error::io(&tmp, e))?;
        let mut w = TraceWriter {
            path: path.to_path_buf(),
            tmp,
            writer: Some(NpzWriter::new(BufWriter::new(file))),
        };
        let bytes: Array1<u8> = header.to_json().into_bytes().into();
        if let Err(e) = w
            .writer
            .as_mut()
            .map(|x| x.add_array(HEADER_MEMBER, &bytes))
            .transpose()
        {
            let err = Error::format(&w.tmp, format!("writing `{HEADER_MEMBER}`: {e}"));
            w.abandon();
            return Err(err);
        }
        Ok(w)
    }

    /// Adds one member.
    pub fn add(&mut self, name: &str, array: &ArrayD<f64>) -> Result<()> {
        let Some(writer) = self.writer.as_mut() else {
            return Err(Error::param("trace writer", "already finished"));
        };
        let array = if array.is_standard_layout() {
            std::borrow::Cow::Borrowed(array)
        } else {
            std::borrow::Cow::Owned(array.as_standard_layout().into_owned())
        };
        writer
            .add_array(name, array.as_ref())
            .map_err(|e| Error::format(&self.tmp, format!("writing `{name}`: {e}")))
    }

    /// Completes the archive and renames it into place.
    pub fn finish(mut self) -> Result<()> {
        let writer = self.writer.take().expect("not finished twice");
        let result = (|| -> Result<()> {
            let mut buffered = writer
                .finish()
                .map_err(|e| Error::format(&self.tmp, e.to_string()))?;
            buffered.flush().map_err(|e| Error::io(&self.tmp, e))?;
            Ok(())
        })();
        if let Err(e) = result {
            let _ = std::fs::remove_file(&self.tmp);
            return Err(e);
        }
        std::fs::rename(&self.tmp, &self.path).map_err(|e| Error::io(&self.path, e))
    }

    fn abandon(&mut self) {
        self.writer = None;
        let _ = std::fs::remove_file(&self.tmp);
    }
}

impl Drop for TraceWriter {
    fn drop(&mut self) {
        if self.writer.is_some() {
            self.abandon();
        }
    }
}

/// Writes a whole trace at once (see [`TraceWriter`]).
pub fn write_trace<'a>(
    path: &Path,
    header: &Header,
    members: impl IntoIterator<Item = (&'a str, &'a ArrayD<f64>)>,
) -> Result<()> {
    let mut w = TraceWriter::create(path, header)?;
    for (name, array) in members {
        w.add(name, array)?;
    }
    w.finish()
}
