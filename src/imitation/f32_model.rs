//! The float32 error models of Eq. 4's foreground mask, loss and running-scale step
//! (`spec/imitation.md`, "Float32 error model"); the adapter's is in
//! [`crate::imitation::op`]. Each is a first-order bound for an implementation that
//! rounds every input to float32 and evaluates the formula in float32, with the decisions
//! float32 can flip:
//!
//! * [`judge_mask`]: a 0/1 output (allowance 0); a cell is unstable when no box contains
//!   it beyond float32 error and some box's point-in-box test (`|u| <= dx/2`,
//!   `|v| <= dy/2`, the height, or the margin rule) is within `SAFETY` times the float32
//!   error of its local coordinates. Quantities float32 computes exactly (float32 inputs,
//!   every intermediate an exact float32 result, as on dyadic grids with axis-aligned
//!   boxes) have error 0, so a point exactly on such an edge is decided, not exempt.
//! * [`judge_pair`]: one pair of the loss (the scale, the adapter, the residuals, the sums
//!   over channels and positive cells, the gradients through the adapter); unstable: a
//!   LiDAR value float32 rounds to 0 (it flips `M_sp` or the paper scale's count), and
//!   the ReLU at `|z| <= SAFETY · err(z)`.
//! * [`judge_scale_update`]: the batch mean over positive cells and the momentum step;
//!   unstable: a LiDAR value float32 rounds to 0 where it flips a cell's positivity.

use ndarray::{ArrayD, ArrayView3, ArrayViewD, IxDyn};

use crate::adapter;
use crate::float32::{sum_error, Arithmetic, F32Judgement, SAFETY, UNIT_ROUNDOFF};
use crate::imitation::{
    self, ImitationParams, Norm, Normaliser, PairInputs, ScaleRule, ScaleUpdateParams,
};
use crate::imitation_mask::{
    boxes_per_sample, BoundaryRule, CellPositions, ForegroundMaskParams, HeightRule,
};
use crate::tensor::TensorMap;
use crate::Result;

const U: f64 = UNIT_ROUNDOFF;

/// Whether float32 rounds the non-zero `v` to zero (below half the smallest subnormal).
fn vanishes_in_f32(v: f64) -> bool {
    v != 0.0 && (v as f32) == 0.0
}

// ---------------------------------------------------------------------------------------
// The foreground mask.

/// A quantity of the point-in-box test and its error in the judged arithmetic
/// ([`Arithmetic::F32`], or [`Arithmetic::F64`] for `f64_unstable`); error 0 means that
/// arithmetic computes it exactly (float32: its inputs are float32 numbers and every
/// operation on the way had a float32 result that is exact, as on dyadic grids and
/// boxes; f64: every operation on the way was exact, its rounding error, found by an
/// error-free transformation, zero).
#[derive(Clone, Copy)]
struct Val {
    v: f64,
    e: f64,
    /// The judged arithmetic.
    a: Arithmetic,
}

/// Whether `v` is a float32 number.
fn is_f32(v: f64) -> bool {
    (v as f32) as f64 == v
}

/// The rounding error of `a + b` in f64 (TwoSum): zero iff the sum is exact.
fn sum_residual(a: f64, b: f64) -> f64 {
    let s = a + b;
    let bb = s - a;
    (a - (s - bb)) + (b - bb)
}

impl Val {
    /// A rounded input: float32 rounds it (exact if it is a float32 number, else
    /// `u|x|`); f64 takes it as it is.
    fn input(a: Arithmetic, v: f64) -> Val {
        let e = if !a.rounds_inputs || is_f32(v) {
            0.0
        } else {
            a.u * v.abs()
        };
        Val { v, e, a }
    }
    /// The result `r` of an operation whose inputs carry `e` (propagated, first order):
    /// exact if they were exact and the operation was (float32: `r`, computed exactly in
    /// f64 from float32 operands, which holds for +, −, × whose result is a float32
    /// number, is a float32 number; f64: `exact_in_f64`, its rounding error is zero);
    /// otherwise one more rounding `u|r|`.
    fn op(a: Arithmetic, r: f64, e: f64, exact_in_f64: bool) -> Val {
        let exact = exact_in_f64 && (!a.rounds_inputs || is_f32(r));
        let e = if e == 0.0 && exact {
            0.0
        } else {
            e + a.u * r.abs()
        };
        Val { v: r, e, a }
    }
    /// Whether the f64 operation was exact (float32 keeps its own rule in [`Val::op`]).
    fn exact(&self, residual: f64) -> bool {
        self.a.rounds_inputs || residual == 0.0
    }
    fn sub(self, o: Val) -> Val {
        let exact = self.exact(sum_residual(self.v, -o.v));
        Val::op(self.a, self.v - o.v, self.e + o.e, exact)
    }
    fn add(self, o: Val) -> Val {
        let exact = self.exact(sum_residual(self.v, o.v));
        Val::op(self.a, self.v + o.v, self.e + o.e, exact)
    }
    fn mul(self, o: Val) -> Val {
        let p = self.v * o.v;
        let exact = self.exact(libm::fma(self.v, o.v, -p));
        Val::op(self.a, p, self.v.abs() * o.e + o.v.abs() * self.e, exact)
    }
    /// `self / o`: exact when the quotient times `o` gives `self` back (exactly, in f64).
    fn div(self, o: Val) -> Val {
        let q = self.v / o.v;
        let e = self.e / o.v.abs() + q.abs() * o.e / o.v.abs();
        let exact = if self.a.rounds_inputs {
            q * o.v == self.v
        } else {
            libm::fma(q, o.v, -self.v) == 0.0
        };
        Val::op(self.a, q, e, exact)
    }
}

/// Cell coordinates along one axis and their float32 errors: `lo + (i + ½)·v` (voxel
/// centres) or `lo + i·stride` (anchor grid), the step `(hi − lo)/m` from the rounded
/// range, each operation rounded (or exact, [`Val`]).
fn coordinates_with_error(
    a: Arithmetic,
    positions: CellPositions,
    lo: f64,
    hi: f64,
    count: usize,
) -> Vec<Val> {
    let (lo, hi) = (Val::input(a, lo), Val::input(a, hi));
    let (steps, offset) = match positions {
        CellPositions::VoxelCentres => (count as f64, 0.5),
        CellPositions::AnchorGrid if count == 1 => return vec![lo],
        CellPositions::AnchorGrid => ((count - 1) as f64, 0.0),
    };
    let step = hi.sub(lo).div(Val::input(a, steps));
    (0..count)
        .map(|i| lo.add(Val::input(a, i as f64 + offset).mul(step)))
        .collect()
}

/// One condition of a point-in-box test: `margin >= 0` (`inclusive`, closed) or
/// `margin > 0` (strict), with the float32 error of `margin`.
struct Condition {
    margin: Val,
    inclusive: bool,
}

#[derive(Clone, Copy)]
enum Verdict {
    In,
    Out,
    Near,
}

fn verdict(conditions: &[Condition]) -> Verdict {
    let mut near = false;
    for c in conditions {
        let (m, e) = (c.margin.v, c.margin.e);
        let holds = m > 0.0 || (c.inclusive && m == 0.0);
        if e == 0.0 {
            // Float32 computes the margin exactly: it decides as f64 does.
            if !holds {
                return Verdict::Out;
            }
            continue;
        }
        if m < -SAFETY * e {
            return Verdict::Out;
        }
        if m <= SAFETY * e {
            near = true;
        }
    }
    if near {
        Verdict::Near
    } else {
        Verdict::In
    }
}

/// A box with what the test needs precomputed.
struct PreparedBox {
    x: Val,
    y: Val,
    z: Val,
    half: [Val; 3],
    cos: Val,
    sin: Val,
}

fn prepare_box(a: Arithmetic, b: &crate::boxes::Box3d) -> PreparedBox {
    let half = |d: f64| Val::input(a, d).mul(Val::input(a, 0.5));
    // The float32 cosine and sine of the rounded heading err by u(|heading| + 1); an
    // f64 cosine and sine of the same heading from another library by up to an ulp,
    // 2u. At heading 0 they are exactly 1 and 0.
    let e_cs = if b.heading == 0.0 {
        0.0
    } else if a.rounds_inputs {
        a.u * (b.heading.abs() + 1.0)
    } else {
        2.0 * a.u
    };
    PreparedBox {
        x: Val::input(a, b.x),
        y: Val::input(a, b.y),
        z: Val::input(a, b.z),
        half: [half(b.dx), half(b.dy), half(b.dz)],
        cos: Val {
            v: libm::cos(b.heading),
            e: e_cs,
            a,
        },
        sin: Val {
            v: libm::sin(b.heading),
            e: e_cs,
            a,
        },
    }
}

/// The margin of `|a| <= limit` (or `<`): a float32 comparison is exact, so its error is
/// the operands' only.
fn margin(limit: Val, a: Val) -> Val {
    Val {
        v: limit.v - a.v.abs(),
        e: limit.e + a.e,
        a: a.a,
    }
}

/// The verdict of one box at the point `(px, py[, pz])`.
fn box_verdict(b: &PreparedBox, px: Val, py: Val, pz: Option<Val>, rule: BoundaryRule) -> Verdict {
    let (ddx, ddy) = (px.sub(b.x), py.sub(b.y));
    let lu = ddx.mul(b.cos).add(ddy.mul(b.sin));
    let lv = ddy.mul(b.cos).sub(ddx.mul(b.sin));
    let (limit_x, limit_y, inclusive) = match rule {
        BoundaryRule::Closed => (b.half[0], b.half[1], true),
        BoundaryRule::StrictWithMargin { margin } => {
            let m = Val::input(b.x.a, margin);
            (b.half[0].add(m), b.half[1].add(m), false)
        }
    };
    let mut conditions = vec![
        Condition {
            margin: margin(limit_x, lu),
            inclusive,
        },
        Condition {
            margin: margin(limit_y, lv),
            inclusive,
        },
    ];
    if let Some(pz) = pz {
        // `|pz − z| <= dz/2` (closed in both rules).
        conditions.push(Condition {
            margin: margin(b.half[2], pz.sub(b.z)),
            inclusive: true,
        });
    }
    verdict(&conditions)
}

/// The float32 judgement of `imitation-mask`: `fg_mask` exact (allowance 0), cells whose
/// point-in-box decisions float32 can flip unstable.
pub fn judge_mask(boxes: ArrayView3<f64>, params: &ForegroundMaskParams) -> Result<F32Judgement> {
    judge_mask_in(Arithmetic::F32, boxes, params)
}

/// [`judge_mask`] in the arithmetic `a`: with [`Arithmetic::F64`] its unstable cells are
/// `imitation-mask`'s `f64_unstable` (a point-in-box margin within `SAFETY` times the
/// error of a straightforward f64 evaluation of the local coordinates, with the cell
/// coordinates' own rounding and an ulp in the cosine and sine).
pub fn judge_mask_in(
    a: Arithmetic,
    boxes: ArrayView3<f64>,
    params: &ForegroundMaskParams,
) -> Result<F32Judgement> {
    params.validate()?;
    let per_sample = boxes_per_sample(boxes)?;
    let (z_count, y_count, x_count) = match params.grid.as_slice() {
        [y, x] => (None, *y, *x),
        [z, y, x] => (Some(*z), *y, *x),
        _ => unreachable!("validated"),
    };
    let r = &params.range;
    let xs = coordinates_with_error(a, params.positions, r[0], r[3], x_count);
    let ys = coordinates_with_error(a, params.positions, r[1], r[4], y_count);
    let zs = match (z_count, params.height) {
        (Some(z), HeightRule::Inside3d) => Some(coordinates_with_error(
            a,
            CellPositions::VoxelCentres,
            r[2],
            r[5],
            z,
        )),
        _ => None,
    };
    let layers = z_count.unwrap_or(1);
    let plane = y_count * x_count;
    let mut j = F32Judgement::new();
    j.bound_uniform("fg_mask", 0.0);
    for (n, list) in per_sample.iter().enumerate() {
        let prepared: Vec<PreparedBox> = list.iter().map(|b| prepare_box(a, b)).collect();
        // BEV-only heights: every layer repeats layer 0's decisions.
        let tested = if zs.is_some() { layers } else { 1 };
        for k in 0..tested {
            let pz = zs.as_ref().map(|zs| zs[k]);
            for (jj, &py) in ys.iter().enumerate() {
                for (i, &px) in xs.iter().enumerate() {
                    let mut near = false;
                    let mut inside = false;
                    for b in &prepared {
                        match box_verdict(b, px, py, pz, params.boundary) {
                            Verdict::In => {
                                inside = true;
                                break;
                            }
                            Verdict::Near => near = true,
                            Verdict::Out => {}
                        }
                    }
                    if inside || !near {
                        continue;
                    }
                    let cell = jj * x_count + i;
                    if zs.is_some() {
                        j.unstable("fg_mask", (n * layers + k) * plane + cell);
                    } else {
                        for k in 0..layers {
                            j.unstable("fg_mask", (n * layers + k) * plane + cell);
                        }
                    }
                }
            }
        }
    }
    Ok(j)
}

// ---------------------------------------------------------------------------------------
// The loss of one pair.

/// What [`judge_pair`] returns besides the judgement: the pair's loss and its allowance
/// before `SAFETY`, and whether it is unstable (for the total).
pub struct PairVerdict {
    /// The pair's loss (f64).
    pub loss: f64,
    /// Its first-order bound.
    pub bound: f64,
    /// Whether float32 can flip a decision the loss depends on.
    pub unstable: bool,
}

/// The float32 judgement of one pair of `imitation`, entered into `j` under the tensor
/// names `<what>_<pair>`; `results` are the oracle's (for shapes).
pub fn judge_pair(
    x: &PairInputs,
    params: &ImitationParams,
    pair: &str,
    d_loss: Option<f64>,
    results: &TensorMap,
    j: &mut F32Judgement,
) -> Result<PairVerdict> {
    let name = |what: &str| format!("{what}_{pair}");
    let out = imitation::forward(x, params)?;
    let lay = adapter::check("stereo", &x.stereo, &x.weight, &x.bias)?;
    let (c_out, c_in, cells, batch) = (lay.c_out, lay.c_in, lay.cells, lay.batch);
    let t = x.lidar.as_standard_layout();
    let t = t.as_slice().expect("standard layout");
    let positive = out.positive_mask.as_slice().expect("standard layout");
    let fg = x.fg_mask.as_standard_layout();
    let fg = fg.as_slice().expect("standard layout");
    let n_pos = out.n_pos;
    // Decisions: a LiDAR value float32 rounds to 0 flips M_sp at its cell (if no other
    // channel keeps it non-empty) and the paper scale's count of its channel.
    let mut unstable = false;
    for n in 0..batch {
        for s in 0..cells {
            let cell = n * cells + s;
            let pos32 = fg[cell] == 1.0
                && (0..c_out).any(|o| (t[(n * c_out + o) * cells + s] as f32) != 0.0);
            if pos32 != (positive[cell] == 1.0) {
                unstable = true;
                j.unstable(&name("positive_mask"), cell);
            }
        }
    }
    if unstable {
        j.unstable(&name("n_pos"), 0);
    }
    // The scale and its error.
    let scale = &out.scale;
    let mut e_scale = vec![0.0; c_out];
    for o in 0..c_out {
        let values = (0..batch).flat_map(|n| {
            let row = (n * c_out + o) * cells;
            t[row..row + cells].iter().copied()
        });
        match params.scale {
            ScaleRule::Given => e_scale[o] = U * scale[o].abs(),
            ScaleRule::NonZeroMeanAbs => {
                let (mut count, mut flips) = (0usize, false);
                for v in values {
                    count += usize::from(v != 0.0);
                    flips |= vanishes_in_f32(v);
                }
                if flips {
                    unstable = true;
                    j.unstable(&name("scale_used"), o);
                }
                // Σ of `count` rounded values, then a division.
                if count > 0 {
                    e_scale[o] = (count as f64 + 1.0) * U * scale[o];
                }
            }
        }
    }
    j.bound(
        &name("scale_used"),
        ndarray::Array1::from_vec(e_scale.clone()).into_dyn(),
    );
    j.bound_uniform(&name("n_pos"), 0.0);
    j.bound_uniform(&name("positive_mask"), 0.0);
    // The adapter at the positive cells only (the others add nothing): z, and the same
    // convolution on absolute values for its error (the imitation-adapter model).
    let f = x.stereo.as_standard_layout();
    let f = f.as_slice().expect("standard layout");
    let w = x.weight.as_standard_layout();
    let w = w.as_slice().expect("standard layout");
    let len = batch * c_out * cells;
    let mut z = vec![0.0; len];
    let mut abs_z = vec![0.0; len];
    for n in 0..batch {
        for s in 0..cells {
            if positive[n * cells + s] != 1.0 {
                continue;
            }
            for o in 0..c_out {
                let (mut acc, mut acc_abs) = (x.bias[o], x.bias[o].abs());
                for i in 0..c_in {
                    let term = w[o * c_in + i] * f[(n * c_in + i) * cells + s];
                    acc += term;
                    acc_abs += term.abs();
                }
                let idx = (n * c_out + o) * cells + s;
                z[idx] = acc;
                abs_z[idx] = acc_abs;
            }
        }
    }
    let e_z = |idx: usize| (c_in as f64 + 3.0) * U * abs_z[idx];
    // Residuals at positive cells and the reduction.
    let w_cell = match params.normaliser {
        Normaliser::PositiveCount => 1.0,
        Normaliser::ClampedCountOverBatch { min_count } => 1.0 / (n_pos as f64).max(min_count),
    };
    let coef = match params.norm {
        Norm::SumOfSquares => 1.0,
        Norm::HalfMeanOverChannels => w_cell / (2.0 * c_out as f64),
    };
    let mut r = vec![0.0; len];
    let mut e_r = vec![0.0; len];
    let (mut e_cells, mut abs_cells) = (0.0, 0.0);
    for n in 0..batch {
        for s in 0..cells {
            if positive[n * cells + s] != 1.0 {
                continue;
            }
            let (mut sq, mut e_sq) = (0.0, 0.0);
            for o in 0..c_out {
                let idx = (n * c_out + o) * cells + s;
                let tau = t[idx] / scale[o];
                let e_tau = tau.abs() * (2.0 * U + e_scale[o] / scale[o]);
                let act = adapter::activate(z[idx], params.relu);
                r[idx] = act - tau;
                e_r[idx] = e_z(idx) + e_tau + U * r[idx].abs();
                sq += r[idx] * r[idx];
                e_sq += 2.0 * r[idx].abs() * e_r[idx];
            }
            e_cells += coef * (e_sq + (c_out as f64 + 3.0) * U * sq);
            abs_cells += coef * sq;
        }
    }
    let e_acc = e_cells + sum_error(n_pos, abs_cells);
    let denominator = match params.normaliser {
        Normaliser::PositiveCount => n_pos as f64,
        Normaliser::ClampedCountOverBatch { .. } => batch as f64,
    };
    let loss_bound = if denominator > 0.0 {
        e_acc / denominator + U * out.loss.abs()
    } else {
        0.0
    };
    j.bound_uniform(&name("loss"), loss_bound);
    if unstable {
        j.unstable(&name("loss"), 0);
    }
    let Some(d_loss) = d_loss else {
        return Ok(PairVerdict {
            loss: out.loss,
            bound: loss_bound,
            unstable,
        });
    };
    // Backward: dz = (d_loss · a · q) · r where the ReLU passes.
    let a = match params.norm {
        Norm::SumOfSquares => 2.0,
        Norm::HalfMeanOverChannels => 1.0 / c_out as f64,
    };
    let q = match params.normaliser {
        Normaliser::PositiveCount if n_pos == 0 => 0.0,
        Normaliser::PositiveCount => 1.0 / n_pos as f64,
        Normaliser::ClampedCountOverBatch { min_count } => {
            (1.0 / (n_pos as f64).max(min_count)) / batch as f64
        }
    };
    let factor = d_loss * a * q;
    let e_factor = 5.0 * U;
    // The adapter's backward sums on absolute values, at the positive cells: `A` of
    // |dz| (rounding), `E` of err(dz) (propagated), `J` of the ReLU jumps.
    let mut stereo_a = vec![0.0; f.len()];
    let mut stereo_e = vec![0.0; f.len()];
    let (mut weight_a, mut weight_e, mut weight_j) =
        (vec![0.0; w.len()], vec![0.0; w.len()], vec![0.0; w.len()]);
    let (mut bias_a, mut bias_e, mut bias_j) =
        (vec![0.0; c_out], vec![0.0; c_out], vec![0.0; c_out]);
    let mut relu_unstable = vec![false; batch * cells];
    for n in 0..batch {
        for s in 0..cells {
            if positive[n * cells + s] != 1.0 {
                continue;
            }
            for o in 0..c_out {
                let idx = (n * c_out + o) * cells + s;
                let g = (factor * r[idx]).abs();
                let flip = params.relu && z[idx].abs() <= SAFETY * e_z(idx);
                let jump = if flip { g } else { 0.0 };
                relu_unstable[n * cells + s] |= flip;
                if !(!params.relu || z[idx] > 0.0 || flip) {
                    continue;
                }
                let e_dz = factor.abs() * e_r[idx] + g * (e_factor + U);
                for i in 0..c_in {
                    let (wa, fa) = (w[o * c_in + i].abs(), f[(n * c_in + i) * cells + s].abs());
                    let k = (n * c_in + i) * cells + s;
                    stereo_a[k] += wa * g;
                    stereo_e[k] += wa * e_dz;
                    weight_a[o * c_in + i] += g * fa;
                    weight_e[o * c_in + i] += e_dz * fa;
                    weight_j[o * c_in + i] += jump * fa;
                }
                bias_a[o] += g;
                bias_e[o] += e_dz;
                bias_j[o] += jump;
            }
        }
    }
    let shaped = |shape: &[usize], v: Vec<f64>| {
        ArrayD::from_shape_vec(IxDyn(shape), v).expect("shape matches length")
    };
    let p = n_pos as f64;
    let combine = |a: Vec<f64>, e: Vec<f64>, k: f64| -> Vec<f64> {
        a.iter().zip(&e).map(|(a, e)| k * U * a + e).collect()
    };
    let d_stereo = shaped(
        x.stereo.shape(),
        combine(stereo_a, stereo_e, c_out as f64 + 2.0),
    );
    let d_weight = shaped(&[c_out, c_in], combine(weight_a, weight_e, p + 2.0));
    let d_bias = shaped(&[c_out], combine(bias_a, bias_e, p + 1.0));
    j.bound(&name("d_stereo"), d_stereo);
    j.bound_plus(
        &name("d_weight"),
        d_weight,
        &shaped(&[c_out, c_in], weight_j),
    );
    j.bound_plus(&name("d_bias"), d_bias, &shaped(&[c_out], bias_j));
    for (cell, &un) in relu_unstable.iter().enumerate() {
        if un {
            let (n, s) = (cell / cells, cell % cells);
            for i in 0..c_in {
                j.unstable(&name("d_stereo"), (n * c_in + i) * cells + s);
            }
        }
    }
    if unstable {
        for what in ["d_stereo", "d_weight", "d_bias"] {
            let len = results.get(&name(what)).map_or(0, |t| t.len());
            j.unstable_all(&name(what), len);
        }
    }
    Ok(PairVerdict {
        loss: out.loss,
        bound: loss_bound,
        unstable,
    })
}

// ---------------------------------------------------------------------------------------
// The running-scale step.

/// The float32 judgement of `imitation-scale-update`.
///
/// `σ_batch[c] = Σ_{P=1} |T| / P` by `(P + 1) u σ_batch[c]` (`P` rounded values summed,
/// then a division); `σ ← σ·m + σ_batch·(1 − m)` by
/// `u|σ m|·3 + |σ_batch| (u m + u(1 − m)) + 2u|σ_batch (1 − m)| + (1 − m) e(σ_batch) + u|σ'|`
/// (the rounded `m` or `1 − m`, the products, the sum); unchanged `σ` by `u|σ|`. The
/// counts and the flag are exact. Unstable: a LiDAR value float32 rounds to 0 where that
/// flips a cell's positivity: then `positive_cells`, `batch_scale`, `new_scale`, and
/// `updated` if the float32 count is on the other side of `min_cells`.
pub fn judge_scale_update(
    scale: ndarray::ArrayView1<f64>,
    lidar: ArrayViewD<f64>,
    fg_mask: ArrayViewD<f64>,
    params: &ScaleUpdateParams,
) -> Result<F32Judgement> {
    let up = imitation::update_running_scale(scale, lidar.view(), fg_mask.view(), params)?;
    let shape = lidar.shape();
    let (batch, channels) = (shape[0], shape[1]);
    let cells: usize = shape[2..].iter().product();
    let t = lidar.as_standard_layout();
    let t = t.as_slice().expect("standard layout");
    let fg = fg_mask.as_standard_layout();
    let fg = fg.as_slice().expect("standard layout");
    let mut n_pos32 = 0usize;
    for n in 0..batch {
        for s in 0..cells {
            let nonzero = (0..channels).any(|c| (t[(n * channels + c) * cells + s] as f32) != 0.0);
            n_pos32 += usize::from(fg[n * cells + s] == 1.0 && nonzero);
        }
    }
    let m = params.momentum;
    let p = up.positive_cells as f64;
    let mut j = F32Judgement::new();
    j.bound_uniform("positive_cells", 0.0);
    j.bound_uniform("updated", 0.0);
    let e_batch = up.batch_scale.mapv(|b| (p + 1.0) * U * b.abs());
    let new_bound = if up.updated {
        ndarray::Zip::from(&scale)
            .and(&up.batch_scale)
            .and(&e_batch)
            .and(&up.scale)
            .map_collect(|&s, &b, &eb, &new| {
                3.0 * U * (s * m).abs()
                    + b.abs() * (U * m + U * (1.0 - m))
                    + 2.0 * U * (b * (1.0 - m)).abs()
                    + (1.0 - m) * eb
                    + U * new.abs()
            })
    } else {
        scale.mapv(|s| U * s.abs())
    };
    j.bound("batch_scale", e_batch.into_dyn());
    j.bound("new_scale", new_bound.into_dyn());
    if n_pos32 != up.positive_cells {
        j.unstable("positive_cells", 0);
        j.unstable_all("batch_scale", channels);
        j.unstable_all("new_scale", channels);
        if (n_pos32 > params.min_cells) != up.updated {
            j.unstable("updated", 0);
        }
    }
    Ok(j)
}
