//! The float32 error model of the anchor set (`spec/detection_head.md`, "Float32 error
//! model", anchors): first-order bounds for an implementation that rounds the
//! parameters to float32 and builds each coordinate in float32, as upstream does.
//!
//! With `u = 2⁻²⁴`, the axis's `lo`, `hi`, the divisor `m` (`n` for cell centres,
//! `n − 1` corner-aligned) and the cell's multiplier `t` (`i + ½` or `i`):
//!
//! ```text
//! err(span)   = u (|lo| + |hi|) + u |hi − lo|                     (rounded ends, one subtraction)
//! err(stride) = err(span) / m + u |stride|                         (one division)
//! err(x_i)    = u |lo| + |t| err(stride) + 2u |t · stride| + u |x_i|   (t rounded if ≥ 2²⁴, product, sum)
//! err(z_c)    = u |z_bottom| + u |dz| / 2 + u |z_c|                (dz/2 is exact)
//! err(dx) = u |dx|, err(dy), err(dz), err(rot) likewise             (rounded constants)
//! ```
//!
//! times [`SAFETY`](crate::float32::SAFETY). No decision: the op has no input, every element is a closed form of
//! the parameters.

use ndarray::{ArrayD, IxDyn};

use crate::float32::{F32Judgement, UNIT_ROUNDOFF};
use crate::head3d::anchors::{AnchorParams, AnchorPositions};

/// Per-coordinate first-order error of the cells along `axis` (0 = x, 1 = y).
fn coordinate_errors(p: &AnchorParams, axis: usize, coords: &[f64]) -> Vec<f64> {
    let u = UNIT_ROUNDOFF;
    let n = p.grid[1 - axis];
    let (lo, hi) = (p.range[axis], p.range[axis + 3]);
    let (m, half) = match p.positions {
        AnchorPositions::CellCentres => (n as f64, 0.5),
        AnchorPositions::CornerAligned => ((n.max(2) - 1) as f64, 0.0),
    };
    let span = hi - lo;
    let stride = span / m;
    let e_span = u * (lo.abs() + hi.abs()) + u * span.abs();
    let e_stride = e_span / m + u * stride.abs();
    coords
        .iter()
        .enumerate()
        .map(|(i, &x)| {
            if p.positions == AnchorPositions::CornerAligned && n == 1 {
                return u * lo.abs();
            }
            let t = i as f64 + half;
            u * lo.abs() + t * e_stride + 2.0 * u * (t * stride).abs() + u * x.abs()
        })
        .collect()
}

/// The float32 judgement of the anchor set `anchors` (the oracle's result) of `p`.
pub fn judge(p: &AnchorParams, anchors: &ArrayD<f64>) -> F32Judgement {
    let u = UNIT_ROUNDOFF;
    let ex = coordinate_errors(p, 0, &p.coordinates(0));
    let ey = coordinate_errors(p, 1, &p.coordinates(1));
    let mut bound = ArrayD::<f64>::zeros(IxDyn(anchors.shape()));
    let (n_y, n_x) = (p.grid[0], p.grid[1]);
    for iy in 0..n_y {
        for ix in 0..n_x {
            for (c, cls) in p.classes.iter().enumerate() {
                let [dx, dy, dz] = cls.size;
                let z = cls.bottom_z + dz / 2.0;
                let ez = u * cls.bottom_z.abs() + u * dz.abs() / 2.0 + u * z.abs();
                for (r, &rot) in p.rotations.iter().enumerate() {
                    let row = [ex[ix], ey[iy], ez, u * dx, u * dy, u * dz, u * rot.abs()];
                    for (k, e) in row.into_iter().enumerate() {
                        bound[[iy, ix, c, r, k]] = e;
                    }
                }
            }
        }
    }
    let mut j = F32Judgement::new();
    j.bound("anchors", bound);
    j
}
