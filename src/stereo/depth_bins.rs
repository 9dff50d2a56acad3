//! Discrete depth levels `d(w)` shared by Eq. 1 (plane sweep), Eq. 2 (resampling) and
//! Eq. 6 (depth loss).
//!
//! The paper (Sec. 3.1) defines
//!
//! ```text
//! d(w) = w · v_d + z_min,        w = 0, 1, …, D − 1
//! d⁻¹(z) = (z − z_min) / v_d
//! ```
//!
//! The authors' code places bin `w` at its centre instead:
//! `d(w) = (w + 0.5) · v_d + z_min` (`downsampled_depth_offset = 0.5` in the config).
//! Both are the one affine map `d(w) = (w + offset) · v_d + z_min` with `offset` 0
//! (paper) or 0.5 (upstream). See `spec/notation.md` and `spec/plane_sweep.md`.
//!
//! Floating-point evaluation order is part of the definition (so that golden cases at
//! exact integer positions are reproducible): `d(w)` is computed as
//! `(w as f64 + offset) * v_d + z_min`, with one rounding after the product and one
//! after the sum, never fused.

use serde::{Deserialize, Serialize};

use crate::profile::Profile;
use crate::{Error, Result};

/// An arithmetic sequence of depth levels, in metres.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DepthBins {
    /// `z_min`: the minimum depth of the detection area, metres.
    pub z_min: f64,
    /// `v_d`: the depth interval between consecutive levels, metres.
    pub v_d: f64,
    /// `D`: the number of levels.
    pub count: usize,
    /// Where level `w` sits inside its interval: 0 (paper: the lower edge) or 0.5
    /// (upstream: the centre). Any finite value is accepted.
    pub offset: f64,
}

impl DepthBins {
    /// The cost-volume bins each profile uses at the paper's size (72 levels over
    /// [2 m, 59.6 m], interval 0.8 m, i.e. 4 × 0.2 m).
    ///
    /// Upstream: `maxdisp = 288`, `downsample_disp = 4`, depth interval
    /// (59.6 − 2) / 288 = 0.2 m, so the volume's interval is 0.8 m and its centres are
    /// `(i + 0.5) · 0.8 + 2` (`liga_backbone.py`, `prepare_depth`). The paper's Table 1
    /// gives the same D/4 levels; Eq. 1 writes `d(w) = w · v_d + z_min` (offset 0).
    pub fn cost_volume_default(profile: Profile) -> Self {
        DepthBins {
            z_min: 2.0,
            v_d: 0.8,
            count: 72,
            offset: match profile {
                Profile::Paper => 0.0,
                Profile::Upstream => 0.5,
            },
        }
    }

    /// Checks the parameters; `field` prefixes error names (e.g. `depth_bins`).
    ///
    /// Requires `|z_min| <= 1e6`, `0 < v_d <= 1e6`, `|offset| <= 1e6`, `count >= 1`, and
    /// every level `d(w)` in `(0, 1e6]` m (Eq. 1 divides by it).
    pub fn validate(&self, field: &str) -> Result<()> {
        let max = crate::domain::MAX_EXTENT;
        crate::domain::closed(&format!("{field}.z_min"), self.z_min, -max, max)?;
        crate::domain::positive_at_most(&format!("{field}.v_d"), self.v_d, max)?;
        crate::domain::closed(&format!("{field}.offset"), self.offset, -max, max)?;
        if self.count == 0 {
            return Err(Error::param(format!("{field}.count"), "must be at least 1"));
        }
        let first = self.depth(0);
        let last = self.depth(self.count - 1);
        if !(first > 0.0 && last <= max) {
            return Err(Error::param(
                field.to_string(),
                format!(
                    "every level d(w) = (w + offset) * v_d + z_min must lie in (0, {max:?}]; \
                     with z_min = {:?}, v_d = {:?}, offset = {:?}: d(0) = {first:?}, d(D-1) = {last:?}",
                    self.z_min, self.v_d, self.offset
                ),
            ));
        }
        Ok(())
    }

    /// `d(w) = (w + offset) · v_d + z_min`.
    pub fn depth(&self, w: usize) -> f64 {
        (w as f64 + self.offset) * self.v_d + self.z_min
    }

    /// First-order bound on the error of `d(w)` computed in float32 from float32
    /// parameters: `4u · (|(w + offset) · v_d| + |z_min|)` (the rounding of `v_d`,
    /// `z_min`, `w + offset`, the product and the sum), `u = 2⁻²⁴`; a `linspace` or
    /// `z_min + w · v_d` evaluation is of the same order. Used by the float32 error models
    /// (`crate::float32`).
    pub fn depth_error_f32(&self, w: usize) -> f64 {
        let u = crate::float32::UNIT_ROUNDOFF;
        4.0 * u * (((w as f64 + self.offset) * self.v_d).abs() + self.z_min.abs())
    }

    /// All levels `d(0), …, d(D − 1)`.
    pub fn depths(&self) -> Vec<f64> {
        (0..self.count).map(|w| self.depth(w)).collect()
    }

    /// The continuous inverse `d⁻¹(z) = (z − z_min) / v_d − offset`, so that
    /// `d⁻¹(d(w)) = w` up to rounding.
    pub fn index_of_depth(&self, z: f64) -> f64 {
        (z - self.z_min) / self.v_d - self.offset
    }
}
