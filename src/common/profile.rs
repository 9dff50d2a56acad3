//! The two named profiles.
//!
//! The paper leaves many details open and the authors' code pins them, sometimes
//! differently from what the paper writes. The oracle offers both readings:
//!
//! * [`Profile::Paper`] — the equations as printed (main text and supplementary).
//! * [`Profile::Upstream`] — what the authors' public PyTorch/CUDA code computes.
//!
//! A profile only chooses *defaults*: every op takes an explicit parameter struct whose
//! fields can be set one by one, and every fixture records the full struct. See
//! `spec/conventions.md` for the table of what each profile pins.

use serde::{Deserialize, Serialize};

/// Which reading of the paper an op's default parameters follow.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Profile {
    /// The equations as the paper prints them.
    Paper,
    /// The authors' code (`xy-guo/LIGA-Stereo` at the commit in `spec/sources.md`).
    Upstream,
}

impl Profile {
    /// Both profiles, in a fixed order (paper first).
    pub const ALL: [Profile; 2] = [Profile::Paper, Profile::Upstream];

    /// The lowercase name used in JSON and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Profile::Paper => "paper",
            Profile::Upstream => "upstream",
        }
    }

    /// Parses `paper` or `upstream`.
    pub fn from_name(name: &str) -> crate::Result<Self> {
        match name {
            "paper" => Ok(Profile::Paper),
            "upstream" => Ok(Profile::Upstream),
            other => Err(crate::Error::param(
                "profile",
                format!("expected `paper` or `upstream`, got `{other}`"),
            )),
        }
    }
}

impl std::fmt::Display for Profile {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}
