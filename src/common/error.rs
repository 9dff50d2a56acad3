//! Errors as values.
//!
//! Every fallible public function returns [`Result`]. User input (files, shapes,
//! parameters, non-finite numbers) never panics: it gets an [`Error`] that names what
//! was wrong and where (the tensor, the field, the file), and the command line prints it
//! and exits non-zero.

use std::path::PathBuf;

/// The crate's error type.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A tensor has the wrong rank or extent.
    #[error("shape error in `{tensor}`: expected {expected}, got {got:?}")]
    Shape {
        /// The tensor's documented name, e.g. `feat_left`.
        tensor: String,
        /// What was expected, in words, e.g. `(N, C, H, W) with H divisible by k = 4`.
        expected: String,
        /// The shape that was given.
        got: Vec<usize>,
    },

    /// A tensor holds a NaN or an infinity where a finite number is required.
    #[error("non-finite value {value} in `{tensor}` at index {index:?}")]
    NonFinite {
        /// The tensor's documented name.
        tensor: String,
        /// Multi-index of the first offending element.
        index: Vec<usize>,
        /// The value found.
        value: f64,
    },

    /// A result of an op holds a NaN or an infinity: the inputs and parameters passed
    /// their domains but their combination leaves the f64 range (the registry's last
    /// guard, `registry::ensure_finite_results`).
    #[error(
        "op `{op}` produced the non-finite value {value} in `{output}` at index {index:?}: \
         its inputs or parameters take the result out of the f64 range"
    )]
    NonFiniteResult {
        /// The op's command-line name.
        op: String,
        /// The result's documented name.
        output: String,
        /// Multi-index of the first offending element, row-major.
        index: Vec<usize>,
        /// The value found.
        value: f64,
    },

    /// A parameter is outside its domain.
    #[error("invalid parameter `{name}`: {reason}")]
    Param {
        /// The parameter's field path, e.g. `depth_bins.v_d`.
        name: String,
        /// Why it was rejected.
        reason: String,
    },

    /// A tensor holds a value the op does not accept (a class id, a label, an anchor box,
    /// a focal length), at the index its name gives.
    #[error("invalid value in `{tensor}`: {reason}")]
    Value {
        /// The tensor and index, e.g. `labels[0, 3]`.
        tensor: String,
        /// What is wrong.
        reason: String,
    },

    /// A required tensor is absent from an input or candidate file.
    #[error("missing tensor `{name}` in {file}")]
    MissingTensor {
        /// The documented tensor name.
        name: String,
        /// Where it was looked for.
        file: String,
    },

    /// An operating-system error on a named file.
    #[error("I/O error on {path}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },

    /// A file that could not be parsed as what it should be.
    #[error("cannot read {path}: {reason}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What the parser said, with the field where known.
        reason: String,
    },

    /// A fixture or candidate file declares a schema this build does not know.
    #[error("{path}: unsupported schema `{found}` (this build reads {expected})")]
    Schema {
        /// The file.
        path: PathBuf,
        /// What the file declares.
        found: String,
        /// What this build reads.
        expected: String,
    },

    /// An unknown operation name was given.
    #[error("unknown op `{0}` (see `liga-ref list`)")]
    UnknownOp(String),

    /// Regenerated fixtures differ from the committed ones.
    #[error("fixture drift: {0}")]
    Drift(String),
}

/// Shorthand for `std::result::Result<T, liga_ref::Error>`.
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// Builds a [`Error::Param`].
    pub fn param(name: impl Into<String>, reason: impl Into<String>) -> Self {
        Error::Param {
            name: name.into(),
            reason: reason.into(),
        }
    }

    /// An [`Error::Value`]: `tensor` names the tensor and index.
    pub fn value(tensor: impl Into<String>, reason: impl Into<String>) -> Self {
        Error::Value {
            tensor: tensor.into(),
            reason: reason.into(),
        }
    }

    /// Builds a [`Error::Shape`].
    pub fn shape(tensor: impl Into<String>, expected: impl Into<String>, got: &[usize]) -> Self {
        Error::Shape {
            tensor: tensor.into(),
            expected: expected.into(),
            got: got.to_vec(),
        }
    }

    /// Builds a [`Error::Io`].
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }

    /// Builds a [`Error::Format`].
    pub fn format(path: impl Into<PathBuf>, reason: impl Into<String>) -> Self {
        Error::Format {
            path: path.into(),
            reason: reason.into(),
        }
    }
}
