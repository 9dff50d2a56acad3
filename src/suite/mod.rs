//! The conformance-suite machinery: the op registry, the golden-case generator, the
//! fixture format, judging a candidate, and NumPy files for `run`/`compare`. Nothing here
//! is an equation of the paper.

pub mod cases;
pub mod conformance;
pub mod fixtures;
pub mod float32;
pub mod npz;
pub mod registry;
pub mod verify;
