//! From the 3D volume to the bird's-eye view — paper Sec. 3.1 ("Feature in BEV
//! Space") and supplementary Table 1 (`V_3d`: AvgPool along the height; `F_BEV`:
//! Reshape); spec page `spec/voxel_resample.md`, "BEV".
//!
//! ```text
//! pooled[n, c, h', a, b] = (Σ_{t=0}^{f−1} V[n, c, f·h' + t, a, b]) / f,   h' < floor(H / f)
//! F_BEV[n, c · H' + h', a, b] = pooled[n, c, h', a, b]      (channel-major, height-minor)
//! ```
//!
//! written for the vertical axis at position 2; `vertical_axis` picks which of the
//! three grid axes of `(N, C, A₂, A₃, A₄)` is vertical, and the other two keep their
//! order. Upstream (`liga_backbone.py`: `AvgPool3d((4, 1, 1))`; `height_compression.py`:
//! `view(N, C·D, H, W)`) pools the LiDAR z axis (position 2) of `(N, C, n_z, n_y, n_x)`
//! by 4; the paper's camera grid has its vertical y at position 3. As `AvgPool3d`
//! without padding, rows beyond `f · floor(H / f)` are dropped (no output, zero gradient).
//!
//! Layouts: `volume` `(N, C, A₂, A₃, A₄)`; `bev` `(N, C · H', R₁, R₂)` with `R₁, R₂` the
//! non-vertical axes in order.

pub mod cases;
pub mod op;

use ndarray::{Array4, Array5, ArrayView4, ArrayView5};
use serde::{Deserialize, Serialize};

use crate::profile::Profile;
use crate::tensor::{ensure_finite, ensure_shape};
use crate::{Error, Result};

/// Parameters of the BEV reshape.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BevParams {
    /// Provenance only.
    pub profile: Profile,
    /// Which axis of `(N, C, A₂, A₃, A₄)` is vertical: 2, 3 or 4.
    pub vertical_axis: usize,
    /// The pooling factor `f` (kernel = stride, no padding).
    pub factor: usize,
}

impl BevParams {
    /// Upstream: axis 2 (LiDAR z of `(n_z, n_y, n_x)`), factor 4. Paper: axis 3 (camera
    /// y of `(n_z, n_y, n_x)`), factor 4 (Table 1, "AvgPool (1×4×1)").
    pub fn for_profile(profile: Profile) -> Self {
        let vertical_axis = match profile {
            Profile::Paper => 3,
            Profile::Upstream => 2,
        };
        BevParams {
            profile,
            vertical_axis,
            factor: 4,
        }
    }

    /// Checks the fields.
    pub fn validate(&self) -> Result<()> {
        if !(2..=4).contains(&self.vertical_axis) {
            return Err(Error::param(
                "vertical_axis",
                format!("must be 2, 3 or 4, got {}", self.vertical_axis),
            ));
        }
        if self.factor == 0 {
            return Err(Error::param("factor", "must be at least 1"));
        }
        Ok(())
    }

    /// The output shape for an input of `shape`, or an error.
    pub fn output_shape(&self, shape: &[usize]) -> Result<[usize; 4]> {
        self.validate()?;
        let height = shape[self.vertical_axis];
        let pooled = height / self.factor;
        if shape.contains(&0) || pooled == 0 {
            return Err(Error::shape(
                "volume",
                format!(
                    "(N, C, A2, A3, A4), every extent >= 1 and axis {} >= factor {}",
                    self.vertical_axis, self.factor
                ),
                shape,
            ));
        }
        let rest: Vec<usize> = (2..5)
            .filter(|&a| a != self.vertical_axis)
            .map(|a| shape[a])
            .collect();
        Ok([shape[0], shape[1] * pooled, rest[0], rest[1]])
    }
}

/// The volume with its vertical axis moved to position 2 (a view).
fn vertical_first<'a>(v: &ArrayView5<'a, f64>, axis: usize) -> ArrayView5<'a, f64> {
    let order = match axis {
        2 => [0, 1, 2, 3, 4],
        3 => [0, 1, 3, 2, 4],
        _ => [0, 1, 4, 2, 3],
    };
    (*v).permuted_axes(order)
}

/// BEV, forward.
///
/// * `volume` — `(N, C, A₂, A₃, A₄)`, finite.
/// * returns `bev` — `(N, C · H', R₁, R₂)`.
///
/// ```
/// use liga_ref::bev::{forward, BevParams};
/// use liga_ref::profile::Profile;
/// use ndarray::Array5;
/// let params = BevParams { profile: Profile::Upstream, vertical_axis: 2, factor: 2 };
/// // C = 2, height 4, 1 × 1 cells: channel c, height h holds 10c + h.
/// let v = Array5::from_shape_fn((1, 2, 4, 1, 1), |(_, c, h, _, _)| (10 * c + h) as f64);
/// let bev = forward(v.view(), &params).unwrap();
/// assert_eq!(bev.as_slice().unwrap(), &[0.5, 2.5, 10.5, 12.5]);
/// ```
pub fn forward(volume: ArrayView5<f64>, params: &BevParams) -> Result<Array4<f64>> {
    let out_shape = params.output_shape(volume.shape())?;
    ensure_finite("volume", &volume)?;
    let v = vertical_first(&volume, params.vertical_axis);
    let (n, c, _, r1, r2) = v.dim();
    let f = params.factor;
    let pooled = out_shape[1] / c;
    let mut out = Array4::zeros(out_shape);
    for b in 0..n {
        for ch in 0..c {
            for hp in 0..pooled {
                for a in 0..r1 {
                    for e in 0..r2 {
                        let mut sum = 0.0;
                        for t in 0..f {
                            sum += v[[b, ch, f * hp + t, a, e]];
                        }
                        out[[b, ch * pooled + hp, a, e]] = sum / f as f64;
                    }
                }
            }
        }
    }
    Ok(out)
}

/// BEV, backward: `d_volume[n, c, f·h' + t, ..] = d_bev[n, c·H' + h', ..] / f`, zero on
/// dropped rows. Same arguments as [`forward`], then `d_bev` `(N, C · H', R₁, R₂)`.
pub fn backward(
    volume: ArrayView5<f64>,
    params: &BevParams,
    d_bev: ArrayView4<f64>,
) -> Result<Array5<f64>> {
    let out_shape = params.output_shape(volume.shape())?;
    ensure_shape("d_bev", &d_bev, &out_shape, "(N, C·H', R1, R2)")?;
    ensure_finite("d_bev", &d_bev)?;
    let shape = volume.dim();
    let mut d = Array5::zeros(shape);
    let mut dv = vertical_first(&d.view(), params.vertical_axis).to_owned();
    let (n, c, _, r1, r2) = dv.dim();
    let f = params.factor;
    let pooled = out_shape[1] / c;
    for b in 0..n {
        for ch in 0..c {
            for hp in 0..pooled {
                for a in 0..r1 {
                    for e in 0..r2 {
                        let g = d_bev[[b, ch * pooled + hp, a, e]] / f as f64;
                        for t in 0..f {
                            dv[[b, ch, f * hp + t, a, e]] = g;
                        }
                    }
                }
            }
        }
    }
    // Move the vertical axis back.
    let back = match params.vertical_axis {
        2 => [0, 1, 2, 3, 4],
        3 => [0, 1, 3, 2, 4],
        _ => [0, 1, 3, 4, 2],
    };
    d.assign(&dv.permuted_axes(back));
    Ok(d)
}
