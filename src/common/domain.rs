//! Parameter domains: the checks every op's `validate()` is built from.
//!
//! Every numeric parameter has a stated domain (on its op's spec page, "Parameter
//! domains"): finite always; positive where it is a size or a step; an offset within its
//! period; a weight bounded so that the result stays finite. A value outside is an
//! [`Error::Param`] naming the parameter, the value and the domain.

use crate::{Error, Result};

/// The bound on loss weights (`λ`, class/box/centerness weights, code weights): large
/// enough for any training recipe (the paper's are ≤ 10), small enough that a weighted
/// sum of f64 losses of ordinary size stays finite.
pub const MAX_WEIGHT: f64 = 1e6;

/// The bound on a length in metres or a scale (depth levels, anchor scales): a million
/// metres or a millionfold scale is far beyond any scene, and far inside the f64 range.
pub const MAX_EXTENT: f64 = 1e6;

fn refuse(name: &str, value: f64, domain: &str) -> Error {
    Error::param(name, format!("{value:?} is outside its domain {domain}"))
}

/// `value` finite.
pub fn finite(name: &str, value: f64) -> Result<()> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(refuse(name, value, "(finite)"))
    }
}

/// `value` in the closed interval `[lo, hi]` (so finite).
pub fn closed(name: &str, value: f64, lo: f64, hi: f64) -> Result<()> {
    if value >= lo && value <= hi {
        Ok(())
    } else {
        Err(refuse(name, value, &format!("[{lo:?}, {hi:?}]")))
    }
}

/// `value` in `(0, hi]`: a size, a step, a scale.
pub fn positive_at_most(name: &str, value: f64, hi: f64) -> Result<()> {
    if value > 0.0 && value <= hi {
        Ok(())
    } else {
        Err(refuse(name, value, &format!("(0, {hi:?}]")))
    }
}

/// A loss weight: `[0, MAX_WEIGHT]`.
pub fn weight(name: &str, value: f64) -> Result<()> {
    closed(name, value, 0.0, MAX_WEIGHT)
}
