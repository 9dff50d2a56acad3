//! Linear interpolation with zero padding, as PyTorch `grid_sample(mode="bilinear",
//! padding_mode="zeros")` does it — used by Eq. 2 ([`crate::voxel_resample`]); spec page
//! `spec/voxel_resample.md`, "Sampling rule".
//!
//! A sample at a continuous index `x` along an axis of `size` nodes reads the two nodes
//! `x₀ = floor(x)` and `x₀ + 1` with weights
//!
//! ```text
//! w₀ = (x₀ + 1) − x,     w₁ = x − x₀          (each computed from x, as PyTorch does)
//! ```
//!
//! and a node outside `[0, size − 1]` contributes 0 on its own (so a sample within one
//! node outside the array gives a partial value). Trilinear and bilinear samples take
//! the product of the per-axis weights, `(w_x · w_y) · w_z`, and sum the present taps in
//! PyTorch's order (z outermost, then y, then x; floor before floor + 1), starting from
//! +0.
//!
//! At an integer `x` the floor convention makes `x₀ = x`: the tap at `x + 1` is listed
//! with weight exactly 0. The value is continuous there; the listed taps (and hence the
//! derivative with respect to the position, were one taken) are those of the
//! right-hand piece `[x, x + 1)`.

/// The present taps of one sample: flat offsets into the sampled array and weights, in
/// summation order. At most `K` taps (8 trilinear, 4 bilinear).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Stencil<const K: usize> {
    /// Flat row-major offsets into the `(D, H, W)` volume or `(H, W)` plane.
    pub offset: [usize; K],
    /// The weight of each tap.
    pub weight: [f64; K],
    /// How many of the `K` slots are used.
    pub len: usize,
}

impl<const K: usize> Stencil<K> {
    const EMPTY: Self = Stencil {
        offset: [0; K],
        weight: [0.0; K],
        len: 0,
    };

    fn push(&mut self, offset: usize, weight: f64) {
        self.offset[self.len] = offset;
        self.weight[self.len] = weight;
        self.len += 1;
    }

    /// The taps as `(offset, weight)` pairs, in summation order.
    pub fn taps(&self) -> impl Iterator<Item = (usize, f64)> + '_ {
        (0..self.len).map(|t| (self.offset[t], self.weight[t]))
    }

    /// The interpolated value of a single-channel array: `Σ weight · data[offset]`,
    /// summed in tap order from +0.
    pub fn read(&self, data: &[f64]) -> f64 {
        let mut acc = 0.0;
        for (o, w) in self.taps() {
            acc += data[o] * w;
        }
        acc
    }

    /// The transpose of [`Stencil::read`]: `data[offset] += weight · g` for each tap,
    /// in tap order.
    pub fn scatter(&self, data: &mut [f64], g: f64) {
        for (o, w) in self.taps() {
            data[o] += g * w;
        }
    }
}

/// The (at most two) nodes of a sample at index `x` on an axis of `size` nodes:
/// `(node, weight)` for `floor(x)` and for `floor(x) + 1`, each `None` when outside.
/// NaN and infinite `x` give no taps.
pub fn axis_taps(x: f64, size: usize) -> [Option<(usize, f64)>; 2] {
    let x0 = x.floor();
    let last = size as f64 - 1.0;
    let first = (x0 >= 0.0 && x0 <= last).then_some((x0 as usize, (x0 + 1.0) - x));
    let x1 = x0 + 1.0;
    let second = (x1 >= 0.0 && x1 <= last).then_some((x1 as usize, x - x0));
    [first, second]
}

/// The trilinear stencil of a sample at indices `(x, y, z)` (column, row, depth) in a
/// volume of `(depth, height, width)` nodes, row-major.
///
/// ```
/// use liga_ref::sampling::trilinear_stencil;
/// let data: Vec<f64> = (0..8).map(|i| i as f64).collect(); // (2, 2, 2): value = 4z + 2y + x
/// let s = trilinear_stencil(0.25, 0.5, 0.75, (2, 2, 2));
/// assert_eq!(s.len, 8);
/// assert_eq!(s.read(&data), 4.0 * 0.75 + 2.0 * 0.5 + 0.25);
/// ```
pub fn trilinear_stencil(
    x: f64,
    y: f64,
    z: f64,
    (depth, height, width): (usize, usize, usize),
) -> Stencil<8> {
    let mut s = Stencil::EMPTY;
    let tx = axis_taps(x, width);
    let ty = axis_taps(y, height);
    let tz = axis_taps(z, depth);
    for (zi, wz) in tz.iter().flatten() {
        for (yi, wy) in ty.iter().flatten() {
            for (xi, wx) in tx.iter().flatten() {
                s.push((zi * height + yi) * width + xi, (wx * wy) * wz);
            }
        }
    }
    s
}

/// The bilinear stencil of a sample at indices `(x, y)` (column, row) in a plane of
/// `(height, width)` nodes. Upstream samples the semantic feature as a 3D volume of
/// depth 1 at depth index 0, whose depth weights are exactly 1 and 0 (the second out of
/// bounds): the same taps and, since `w · 1 = w`, the same bits.
pub fn bilinear_stencil(x: f64, y: f64, (height, width): (usize, usize)) -> Stencil<4> {
    let mut s = Stencil::EMPTY;
    let tx = axis_taps(x, width);
    let ty = axis_taps(y, height);
    for (yi, wy) in ty.iter().flatten() {
        for (xi, wx) in tx.iter().flatten() {
            s.push(yi * width + xi, wx * wy);
        }
    }
    s
}
