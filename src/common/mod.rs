//! The shared core every op is built on: errors, tensors and their checks, the two
//! profiles, the seeded generator, and the finite-difference and adjoint harness.

pub mod domain;
pub mod error;
pub mod gradcheck;
pub mod logistic;
pub mod profile;
pub mod rng;
pub mod tensor;
