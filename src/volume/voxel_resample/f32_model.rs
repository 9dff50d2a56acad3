//! The float32 error model of Eq. 2 (`spec/voxel_resample.md`, "Float32 error model"):
//! what an implementation that rounds the tensors, the projection and the parameters to
//! float32 and resamples in float32 may differ from the oracle by, and which voxels its
//! validity test can flip.
//!
//! With `u = 2⁻²⁴`, per voxel (first order, before [`SAFETY`]):
//!
//! ```text
//! centre c = o + (i + 0.5) s     err(c) = 3u (|o| + |(i + 0.5) s|)
//! h_r = Σ_c P_rc X_c + P_r3      err(h_r) = Σ_c |P_rc| err(X_c) + 5u A_r,  A_r = Σ_c |P_rc X_c| + |P_r3|
//! u = h₀ / h₂                    err(u) = (err(h₀) + |u| err(h₂)) / |h₂| + u |u|     (v alike; z = X_z)
//! Affine       (c − o)/s        (err(c) + u (|o| + |c − o|)) / s + 2u |i| + grid(i, size)
//! Bins         (z − z₀)/v_d − δ (err(z) + u (|z₀| + |z − z₀|)) / v_d + 2u |q| + u (|δ| + |i|)
//!                               + grid(i, size)
//! AlignCorners t = (c − lo)/(hi − lo), n = 2t − 1, i = ((n + 1)/2)(size − 1):
//!              err(t) = (err(c) + u(|lo| + |c − lo|) + |t| u (|hi| + |lo| + |hi − lo|)) / (hi − lo) + u|t|,
//!              err(n) = 2 err(t) + u|n|,  err(i) = (size − 1)/2 · (err(n) + u|n + 1|) + u|i|
//! sample       Σ_a err(x_a) · slope_a + 6u Σ_t |w_t V_t| + (m − 1) u Σ_t |w_t V_t|
//! F_sem · P_st err(f) |p| + |f| err(p) + u |f p|
//! ```
//!
//! `grid(i, size) = 4u |i| + u |i − (size − 1)/2|` ([`grid_round_trip_error`]) is the
//! round trip of an index through a normalised `align_corners=True` grid, which a
//! `grid_sample` port of the paper profile adds; `AlignCorners` is that round trip by
//! definition, already counted in its own line.
//!
//! `slope_a` is the largest `|V[.., i + 1, ..] − V[.., i, ..]|` along axis `a` over the
//! nodes a float32 position within `SAFETY · err` of the f64 one can read (zero outside
//! the tensor), so a `floor` moved across an integer and a tap entering at the
//! zero-padded border are covered: the sample is continuous there. `6u` counts the
//! rounding of the input, of each per-axis weight, of the two weight products and of the
//! tap product; `m` is the number of taps. Gradients: every node a float32 stencil can
//! reach gets, per term with cotangent factor `q`, `err(q) w + |q| (Σ_a err(x_a)
//! Π_{b≠a} ŵ_b + 5u w)` plus the sum bound `(m − 1) u Σ |q| ŵ` over its `m` terms, where
//! `ŵ = Π_a max(w_a, SAFETY err(x_a))` (at most 1 per axis): `q = g_st` for V_st,
//! `g_sem p_s` for F_sem, `Σ_c g_sem f_s` for P_st.
//!
//! Unstable: under [`Validity::Upstream`] a voxel whose `u`, `v` or `z_n` is within
//! `SAFETY ·` its error of a limit (`0`, `width`, `0`, `height`, `±1`) can be accepted
//! or rejected in float32 (a jump from 0 to a full sample): its `valid` element, every
//! channel of its `volume_3d` and every gradient node its stencils can reach are exempt.

use ndarray::{ArrayD, ArrayView3, ArrayView4, ArrayView5, IxDyn};

use crate::float32::{grid_round_trip_error, sum_error, F32Judgement, SAFETY, UNIT_ROUNDOFF};
use crate::voxel_grid::{project, Frame};
use crate::voxel_resample::{
    normalise, projection_matrix, AxisRule, DepthRule, Validity, VoxelResampleParams,
};

const U: f64 = UNIT_ROUNDOFF;

/// A continuous index, its float32 error and the nodes a float32 index can read.
#[derive(Clone, Copy, Debug)]
struct Axis {
    x: f64,
    err: f64,
    /// First and last node within reach, clipped to `[−1, size]` (outside nodes read 0).
    lo: i64,
    hi: i64,
}

impl Axis {
    fn new(x: f64, err: f64, size: usize) -> Axis {
        let r = SAFETY * err;
        let lo = libm::floor(x - r).max(-1.0).min(size as f64) as i64;
        let hi = (libm::floor(x + r) + 1.0).max(-1.0).min(size as f64) as i64;
        Axis { x, err, lo, hi }
    }

    /// The oracle's weight of node `i` (0 if not one of its two taps).
    fn weight(&self, i: i64) -> f64 {
        let x0 = libm::floor(self.x);
        if i as f64 == x0 {
            (x0 + 1.0) - self.x
        } else if i as f64 == x0 + 1.0 {
            self.x - x0
        } else {
            0.0
        }
    }

    /// A bound on the weight a float32 position can give node `i`.
    fn bound(&self, i: i64) -> f64 {
        self.weight(i).max(SAFETY * self.err).min(1.0)
    }
}

/// A linear sample in a `K`-dimensional row-major array (axes outermost first).
struct Sample<const K: usize> {
    axes: [Axis; K],
    dims: [usize; K],
}

impl<const K: usize> Sample<K> {
    fn extent(&self, a: usize) -> usize {
        (self.axes[a].hi - self.axes[a].lo + 1).max(0) as usize
    }

    /// Every node of the reach box, outermost axis slowest: its signed indices.
    fn nodes(&self) -> Vec<[i64; K]> {
        let ext: Vec<usize> = (0..K).map(|a| self.extent(a)).collect();
        let total: usize = ext.iter().product();
        let mut out = Vec::with_capacity(total);
        for mut flat in 0..total {
            let mut idx = [0i64; K];
            for a in (0..K).rev() {
                idx[a] = self.axes[a].lo + (flat % ext[a]) as i64;
                flat /= ext[a];
            }
            out.push(idx);
        }
        out
    }

    /// The row-major offset of a node, if inside the array.
    fn offset(&self, idx: &[i64; K]) -> Option<usize> {
        let mut flat = 0usize;
        for a in 0..K {
            if idx[a] < 0 || idx[a] >= self.dims[a] as i64 {
                return None;
            }
            flat = flat * self.dims[a] + idx[a] as usize;
        }
        Some(flat)
    }

    fn weight(&self, idx: &[i64; K]) -> f64 {
        (0..K).map(|a| self.axes[a].weight(idx[a])).product()
    }

    /// The (f64) value of the sample in `data` and its float32 error bound.
    fn value_err(&self, data: &[f64], nodes: &[[i64; K]]) -> (f64, f64) {
        let ext: Vec<usize> = (0..K).map(|a| self.extent(a)).collect();
        let vals: Vec<f64> = nodes
            .iter()
            .map(|n| self.offset(n).map_or(0.0, |o| data[o]))
            .collect();
        let (mut value, mut mag, mut taps) = (0.0, 0.0, 0usize);
        for (n, &v) in nodes.iter().zip(&vals) {
            if self.offset(n).is_some() {
                let w = self.weight(n);
                if w != 0.0 || self.is_tap(n) {
                    value += w * v;
                    mag += (w * v).abs();
                    taps += 1;
                }
            }
        }
        let mut err = 6.0 * U * mag + if taps > 0 { sum_error(taps, mag) } else { 0.0 };
        let mut stride = 1usize;
        for a in (0..K).rev() {
            let mut slope = 0.0f64;
            for (p, n) in nodes.iter().enumerate() {
                if n[a] < self.axes[a].hi {
                    slope = slope.max((vals[p + stride] - vals[p]).abs());
                }
            }
            err += self.axes[a].err * slope;
            stride *= ext[a];
        }
        (value, err)
    }

    /// Whether a node is one of the oracle's listed taps (weight possibly 0).
    fn is_tap(&self, n: &[i64; K]) -> bool {
        (0..K).all(|a| {
            let x0 = libm::floor(self.axes[a].x) as i64;
            n[a] == x0 || n[a] == x0 + 1
        })
    }

    /// Adds one term `q · w` to every reachable node's gradient bound.
    fn scatter(&self, nodes: &[[i64; K]], q: f64, err_q: f64, acc: &mut GradAcc, base: usize) {
        for n in nodes {
            let Some(o) = self.offset(n) else { continue };
            let w = self.weight(n);
            let b: Vec<f64> = (0..K).map(|a| self.axes[a].bound(n[a])).collect();
            let mut e_w = 5.0 * U * w;
            for a in 0..K {
                let others: f64 = (0..K).filter(|&c| c != a).map(|c| b[c]).product();
                e_w += self.axes[a].err * others;
            }
            let hat: f64 = b.iter().product();
            let k = base + o;
            acc.first[k] += err_q * w + q.abs() * e_w;
            acc.sum_abs[k] += q.abs() * hat;
            acc.count[k] += 1;
        }
    }

    fn mark(&self, nodes: &[[i64; K]], base: usize, j: &mut F32Judgement, name: &str) {
        for n in nodes {
            if let Some(o) = self.offset(n) {
                j.unstable(name, base + o);
            }
        }
    }
}

/// Running first-order bounds of one gradient tensor.
struct GradAcc {
    first: Vec<f64>,
    sum_abs: Vec<f64>,
    /// Terms per node (u32 keeps the accumulators of paper-size tensors smaller).
    count: Vec<u32>,
}

impl GradAcc {
    fn new(len: usize) -> Self {
        GradAcc {
            first: vec![0.0; len],
            sum_abs: vec![0.0; len],
            count: vec![0; len],
        }
    }

    fn finish(self, shape: &[usize]) -> ArrayD<f64> {
        let v: Vec<f64> = self
            .first
            .iter()
            .zip(&self.sum_abs)
            .zip(&self.count)
            .map(|((&f, &s), &m)| {
                if m == 0 {
                    f
                } else {
                    f + sum_error(m as usize, s)
                }
            })
            .collect();
        ArrayD::from_shape_vec(IxDyn(shape), v).expect("shape matches length")
    }
}

/// `(index, error)` of a pixel coordinate `c` (error `err_c`) on an axis of `size` nodes.
fn axis_index(rule: &AxisRule, c: f64, err_c: f64, size: usize) -> (f64, f64) {
    let i = rule.index(c, size);
    let e = match *rule {
        AxisRule::Affine { origin, step } => {
            (err_c + U * (origin.abs() + (c - origin).abs())) / step
                + 2.0 * U * i.abs()
                + grid_round_trip_error(i, size)
        }
        AxisRule::AlignCorners { lo, hi } => align_corners_err(c, err_c, lo, hi, size),
    };
    (i, e)
}

/// The error of `normalise(c, lo, hi)` (`n = 2t − 1`).
fn normalise_err(c: f64, err_c: f64, lo: f64, hi: f64) -> f64 {
    let r = hi - lo;
    let t = (c - lo) / r;
    let e_t = (err_c + U * (lo.abs() + (c - lo).abs()) + t.abs() * U * (hi.abs() + lo.abs() + r))
        / r
        + U * t.abs();
    2.0 * e_t + U * (2.0 * t - 1.0).abs()
}

fn align_corners_err(c: f64, err_c: f64, lo: f64, hi: f64, size: usize) -> f64 {
    let n = normalise(c, lo, hi);
    let s = size as f64 - 1.0;
    let i = ((n + 1.0) / 2.0) * s;
    s / 2.0 * (normalise_err(c, err_c, lo, hi) + U * (n + 1.0).abs()) + U * i.abs()
}

fn depth_index(rule: &DepthRule, z: f64, err_z: f64, size: usize) -> (f64, f64) {
    let i = rule.index(z, size);
    let e = match *rule {
        DepthRule::Bins { levels } => {
            let q = (z - levels.z_min) / levels.v_d;
            (err_z + U * (levels.z_min.abs() + (z - levels.z_min).abs())) / levels.v_d
                + 2.0 * U * q.abs()
                + U * (levels.offset.abs() + i.abs())
                + grid_round_trip_error(i, size)
        }
        DepthRule::AlignCorners { lo, hi } => align_corners_err(z, err_z, lo, hi, size),
    };
    (i, e)
}

/// The float32 judgement of one Eq. 2 case.
pub fn judge(
    params: &VoxelResampleParams,
    stereo: ArrayView5<f64>,
    semantic: ArrayView4<f64>,
    probability: ArrayView4<f64>,
    projection: ArrayView3<f64>,
    d_volume: Option<ArrayView5<f64>>,
) -> F32Judgement {
    let (batch, c_st, d_st, h_st, w_st) = stereo.dim();
    let (_, c_sem, h_sem, w_sem) = semantic.dim();
    let (_, d_p, h_p, w_p) = probability.dim();
    let (len_st, len_sem, len_p) = (d_st * h_st * w_st, h_sem * w_sem, d_p * h_p * w_p);
    let c_out = c_st + c_sem;
    let grid = &params.grid;
    let (n_z, n_y, n_x) = grid.layout_dims();
    let cells = n_z * n_y * n_x;
    let stereo = stereo.as_standard_layout();
    let semantic = semantic.as_standard_layout();
    let probability = probability.as_standard_layout();
    let (stereo, semantic, probability) = (
        stereo.as_slice().expect("standard layout"),
        semantic.as_slice().expect("standard layout"),
        probability.as_slice().expect("standard layout"),
    );
    let g_all = d_volume.map(|g| g.as_standard_layout().iter().copied().collect::<Vec<f64>>());
    let mut j = F32Judgement::new();
    let mut vol = vec![0.0; batch * c_out * cells];
    let mut proj_err = vec![0.0; batch * cells * 3];
    let mut acc_st = GradAcc::new(batch * c_st * len_st);
    let mut acc_sem = GradAcc::new(batch * c_sem * len_sem);
    let mut acc_p = GradAcc::new(batch * len_p);
    let mut f_s = vec![(0.0, 0.0); c_sem];
    for n in 0..batch {
        let pm = projection_matrix(&projection, n);
        let p_abs = pm.map(f64::abs);
        for k in 0..n_z {
            for jj in 0..n_y {
                for i in 0..n_x {
                    let cell = (k * n_y + jj) * n_x + i;
                    // The centre and its error, grid frame, then camera frame.
                    let idx = [i, jj, k];
                    let e_grid: [f64; 3] = std::array::from_fn(|a| {
                        3.0 * U
                            * (grid.origin[a].abs()
                                + ((idx[a] as f64 + 0.5) * grid.voxel_size[a]).abs())
                    });
                    let e_cam = match grid.frame {
                        Frame::Camera => e_grid,
                        Frame::Lidar => [e_grid[1], e_grid[2], e_grid[0]],
                    };
                    let x = grid.centre_camera(i, jj, k);
                    let xs = [x.x, x.y, x.z];
                    let q = project(&pm, &x);
                    let e_h: [f64; 3] = std::array::from_fn(|r| {
                        let a: f64 = (0..3).map(|c| p_abs[(r, c)] * xs[c].abs()).sum::<f64>()
                            + p_abs[(r, 3)];
                        (0..3).map(|c| p_abs[(r, c)] * e_cam[c]).sum::<f64>() + 5.0 * U * a
                    });
                    let h2 = q.h2.abs();
                    let e_u = (e_h[0] + q.u.abs() * e_h[2]) / h2 + U * q.u.abs();
                    let e_v = (e_h[1] + q.v.abs() * e_h[2]) / h2 + U * q.v.abs();
                    let e_z = e_cam[2];
                    let pe = &mut proj_err[(n * cells + cell) * 3..][..3];
                    pe.copy_from_slice(&[e_u, e_v, e_z]);
                    // Validity and whether float32 can flip it.
                    let (accepted, unstable) = match params.validity {
                        Validity::All => (true, false),
                        Validity::Upstream {
                            width,
                            height,
                            z_lo,
                            z_hi,
                        } => {
                            let z_n = normalise(q.depth, z_lo, z_hi);
                            let e_zn = normalise_err(q.depth, e_z, z_lo, z_hi);
                            // Each closed test `a <= b` by its margin `b − a` and error:
                            // float32 can flip the acceptance only if no test fails by
                            // more than its error and some test is within it.
                            let tests = [
                                (q.u, e_u),
                                (width - q.u, e_u + U * width.abs()),
                                (q.v, e_v),
                                (height - q.v, e_v + U * height.abs()),
                                (z_n + 1.0, e_zn),
                                (1.0 - z_n, e_zn),
                            ];
                            let fails = tests.iter().any(|&(m, e)| m < -SAFETY * e);
                            let near = tests.iter().any(|&(m, e)| m.abs() <= SAFETY * e);
                            let unstable = near && !fails;
                            (params.validity.accepts(&q), unstable)
                        }
                    };
                    if unstable {
                        j.unstable("valid", n * cells + cell);
                        for c in 0..c_out {
                            j.unstable("volume_3d", (n * c_out + c) * cells + cell);
                        }
                    }
                    if !accepted && !unstable {
                        continue;
                    }
                    // The three samples.
                    let (xs_, ex) = axis_index(&params.stereo.u, q.u, e_u, w_st);
                    let (ys_, ey) = axis_index(&params.stereo.v, q.v, e_v, h_st);
                    let (zs_, ez) = depth_index(&params.stereo.depth, q.depth, e_z, d_st);
                    let s_st = Sample {
                        axes: [
                            Axis::new(zs_, ez, d_st),
                            Axis::new(ys_, ey, h_st),
                            Axis::new(xs_, ex, w_st),
                        ],
                        dims: [d_st, h_st, w_st],
                    };
                    let (xf, exf) = axis_index(&params.semantic.u, q.u, e_u, w_sem);
                    let (yf, eyf) = axis_index(&params.semantic.v, q.v, e_v, h_sem);
                    let s_sem = Sample {
                        axes: [Axis::new(yf, eyf, h_sem), Axis::new(xf, exf, w_sem)],
                        dims: [h_sem, w_sem],
                    };
                    let (xp, exp) = axis_index(&params.probability.u, q.u, e_u, w_p);
                    let (yp, eyp) = axis_index(&params.probability.v, q.v, e_v, h_p);
                    let (zp, ezp) = depth_index(&params.probability.depth, q.depth, e_z, d_p);
                    let s_p = Sample {
                        axes: [
                            Axis::new(zp, ezp, d_p),
                            Axis::new(yp, eyp, h_p),
                            Axis::new(xp, exp, w_p),
                        ],
                        dims: [d_p, h_p, w_p],
                    };
                    let (n_st, n_sem, n_p) = (s_st.nodes(), s_sem.nodes(), s_p.nodes());
                    if unstable {
                        if g_all.is_some() {
                            for c in 0..c_st {
                                let base = (n * c_st + c) * len_st;
                                s_st.mark(&n_st, base, &mut j, "d_stereo_volume");
                            }
                            for c in 0..c_sem {
                                let base = (n * c_sem + c) * len_sem;
                                s_sem.mark(&n_sem, base, &mut j, "d_semantic_feature");
                            }
                            s_p.mark(&n_p, n * len_p, &mut j, "d_depth_probability");
                        }
                        if !accepted {
                            continue;
                        }
                    }
                    let (p_s, e_ps) = s_p.value_err(&probability[n * len_p..][..len_p], &n_p);
                    for c in 0..c_st {
                        let src = &stereo[(n * c_st + c) * len_st..][..len_st];
                        vol[(n * c_out + c) * cells + cell] = s_st.value_err(src, &n_st).1;
                    }
                    for c in 0..c_sem {
                        let src = &semantic[(n * c_sem + c) * len_sem..][..len_sem];
                        let (f, e_f) = s_sem.value_err(src, &n_sem);
                        f_s[c] = (f, e_f);
                        vol[(n * c_out + c_st + c) * cells + cell] =
                            e_f * p_s.abs() + f.abs() * e_ps + U * (f * p_s).abs();
                    }
                    let Some(g_all) = &g_all else { continue };
                    for c in 0..c_st {
                        let g = g_all[(n * c_out + c) * cells + cell];
                        s_st.scatter(&n_st, g, U * g.abs(), &mut acc_st, (n * c_st + c) * len_st);
                    }
                    let (mut dps, mut dps_abs, mut dps_err) = (0.0, 0.0, 0.0);
                    for (c, &(f, e_f)) in f_s.iter().enumerate() {
                        let g = g_all[(n * c_out + c_st + c) * cells + cell];
                        let qv = g * p_s;
                        let e_q = g.abs() * e_ps + 2.0 * U * qv.abs();
                        s_sem.scatter(&n_sem, qv, e_q, &mut acc_sem, (n * c_sem + c) * len_sem);
                        dps += g * f;
                        dps_abs += (g * f).abs();
                        dps_err += g.abs() * e_f + 2.0 * U * (g * f).abs();
                    }
                    dps_err += sum_error(c_sem, dps_abs);
                    s_p.scatter(&n_p, dps, dps_err, &mut acc_p, n * len_p);
                }
            }
        }
    }
    let dyn_of = |shape: &[usize], v: Vec<f64>| {
        ArrayD::from_shape_vec(IxDyn(shape), v).expect("shape matches length")
    };
    j.bound("volume_3d", dyn_of(&[batch, c_out, n_z, n_y, n_x], vol));
    j.bound("projected", dyn_of(&[batch, n_z, n_y, n_x, 3], proj_err));
    j.bound_uniform("valid", 0.0);
    if g_all.is_some() {
        j.bound(
            "d_stereo_volume",
            acc_st.finish(&[batch, c_st, d_st, h_st, w_st]),
        );
        j.bound(
            "d_semantic_feature",
            acc_sem.finish(&[batch, c_sem, h_sem, w_sem]),
        );
        j.bound("d_depth_probability", acc_p.finish(&[batch, d_p, h_p, w_p]));
    }
    j
}
