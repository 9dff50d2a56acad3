//! The float32 error models of the 2D head (`spec/head2d.md`, "Float32 error model"):
//! `anchors-2d`, `targets-2d`, `assign-2d`, `loss-2d`.
//!
//! Each is a first-order running-error bound, in `u = 2⁻²⁴`, for an implementation that
//! rounds every input and parameter to float32 and evaluates the op's formula in float32
//! (one rounding per operation), times [`SAFETY`]; integer outputs (labels, indices,
//! counts, flags) get 0. A decision (a tie at the k-th place, `IoU ≥ t_g`, the margin
//! test, the resolution between boxes, a clip, a kink of the GIoU, the clamp) is
//! *unstable* when its margin is `<= SAFETY ·` the float32 error of the compared
//! quantities; then every element depending on it is exempt. A compared quantity whose
//! float32 evaluation is exact (every input and every intermediate value a float32
//! number, [`exact32`]) has error 0: such a decision (the golden cases' hand-built ties
//! on small integers and halves) is decided by the stated rule in float32 too, and is
//! not exempt. Two quantities computed from bitwise equal inputs by the same formula are
//! equal in any implementation: their tie is not exempt either.

use ndarray::{ArrayD, IxDyn};

use crate::float32::{
    exact32, input_envelope, r32, sum_error, F32Judgement, E, SAFETY, UNIT_ROUNDOFF as U,
};
use crate::head2d::anchors::{AnchorParams, Box2d};
use crate::head2d::assign::{centre, AssignParams};
use crate::head2d::loss::{focal, giou_and_gradient, sigmoid, Loss2dParams};
use crate::head2d::targets::{Division, Extent, TargetParams};

// ---------------------------------------------------------------- anchors-2d

/// `anchors-2d`: every anchor coordinate `(j + o) s ± σ s / 2` has error
/// `u (|j + o| s + |c| + σ s + |σ s / 2| + |x|)`, or 0 where every value of that chain is a
/// float32 number (the default parameters: integers and halves); the counts are exact.
pub fn judge_anchors(p: &AnchorParams, anchors: &[Box2d], num_level: usize) -> F32Judgement {
    let mut bound = ArrayD::<f64>::zeros(IxDyn(&[anchors.len(), 4]));
    let mut a = 0;
    for (&s, &(n_y, n_x)) in p.strides.iter().zip(&p.level_sizes()) {
        let s = s as f64;
        let side = p.anchor_scale * s;
        let half = side / 2.0;
        for i in 0..n_y {
            for jx in 0..n_x {
                let ks = [jx as f64 + p.center_offset, i as f64 + p.center_offset];
                for (r, b) in anchors[a].iter().enumerate() {
                    let k = ks[r % 2];
                    let c = k * s;
                    let chain = [p.anchor_scale, p.center_offset, s, k, c, side, half, *b];
                    bound[[a, r]] = if exact32(&chain) {
                        0.0
                    } else {
                        U * (k.abs() * s + c.abs() + side.abs() + half.abs() + b.abs())
                    };
                }
                a += 1;
            }
        }
    }
    let mut j = F32Judgement::new();
    j.bound("anchors", bound);
    j.bound("num_level_anchors", ArrayD::zeros(IxDyn(&[num_level])));
    j
}

// ---------------------------------------------------------------- targets-2d

/// A projected point: image coordinates, the front test's value, each with its error.
struct Pt {
    uv: [E; 2],
    front: E,
}

/// Camera point with errors → projection by `division` (the front value is `h₂` for the
/// homogeneous division, `P[2, 0..3] · p` for the rect-depth one).
fn project_e(division: Division, pm: &[[E; 4]; 3], p: &[E; 3]) -> Pt {
    let row = |r: usize, with_t: bool| {
        let mut acc = pm[r][0].mul(p[0]);
        acc = acc.add(pm[r][1].mul(p[1]));
        acc = acc.add(pm[r][2].mul(p[2]));
        if with_t {
            acc = acc.add(pm[r][3]);
        }
        acc
    };
    let h = [row(0, true), row(1, true), row(2, true)];
    match division {
        Division::Homogeneous => Pt {
            uv: [h[0].div(h[2]), h[1].div(h[2])],
            front: h[2],
        },
        Division::RectDepth => Pt {
            uv: [h[0].div(p[2]), h[1].div(p[2])],
            front: row(2, false),
        },
    }
}

/// The camera-frame point of local fractions `(a, b, c)` (each computed in float32 from
/// a grid index, error `u |f|`) of box row `b` (rounded inputs), with errors.
fn local_point_e(row: &[f64], a: f64, b: f64, c: f64) -> [E; 3] {
    let [x, y, z, dx, dy, dz, h] = std::array::from_fn(|k| E::input(row[k]));
    let heading_err = U * h.v.abs() + U;
    let (s, co) = (libm::sin(h.v), libm::cos(h.v));
    let sin = E {
        v: s,
        e: heading_err * co.abs() + U,
    };
    let cos = E {
        v: co,
        e: heading_err * s.abs() + U,
    };
    let fu = E::input(a).mul(dx);
    let fv = E::input(b).mul(dy);
    let qx = x.add(fu.mul(cos).sub(fv.mul(sin)));
    let qy = y.add(fu.mul(sin).add(fv.mul(cos)));
    let qz = z.add(E::input(c).mul(dz));
    let neg = |e: E| E { v: -e.v, e: e.e };
    [neg(qy), neg(qz), qx]
}

/// `targets-2d`: each projected point through `E`'s rules (inputs rounded, one rounding
/// per operation; `sin`/`cos` errors `u |θ| + u`); a side of the box errs by the largest
/// error of the points float32 can make its extreme (those within `SAFETY ·` their error
/// of it; min/max are 1-Lipschitz), 0 where it is clipped by
/// more than `SAFETY ·` that error. The paper's near-plane set is continuous in the
/// inputs (a corner crossing the plane coincides with its edge crossings), so it is
/// covered by the bound; upstream's grid point with `|P[2] · p| <= SAFETY · err` may enter
/// or leave (its image jumps): that box's four sides and `degenerate` are exempt.
/// `degenerate` (`x2 > x1 and y2 > y1`) is exempt where a width's margin is within
/// `SAFETY ·` its error. The centre is one point.
pub fn judge_targets(p: &TargetParams, boxes: &[[f64; 7]], proj: &[[f64; 4]; 3]) -> F32Judgement {
    let m = boxes.len();
    let pm: [[E; 4]; 3] = std::array::from_fn(|r| std::array::from_fn(|c| E::input(proj[r][c])));
    let mut b_bound = ArrayD::<f64>::zeros(IxDyn(&[m, 4]));
    let mut c_bound = ArrayD::<f64>::zeros(IxDyn(&[m, 2]));
    let mut j = F32Judgement::new();
    let max_u = (p.image_size[1] - 1) as f64;
    let max_v = (p.image_size[0] - 1) as f64;
    for (bi, row) in boxes.iter().enumerate() {
        let centre = project_e(p.division, &pm, &local_point_e(row, 0.0, 0.0, 0.0));
        c_bound[[bi, 0]] = centre.uv[0].e;
        c_bound[[bi, 1]] = centre.uv[1].e;
        let mut pts: Vec<[E; 2]> = Vec::new();
        let mut unstable = false;
        match p.extent {
            Extent::Grid => {
                let n = p.grid_points;
                let frac = |i: usize| (i as f64) / ((n - 1) as f64) - 0.5;
                for i in 0..n {
                    for jj in 0..n {
                        for k in 0..n {
                            let q = local_point_e(row, frac(i), frac(jj), frac(k));
                            let pt = project_e(p.division, &pm, &q);
                            if pt.front.v.abs() <= SAFETY * pt.front.e {
                                unstable = true;
                            }
                            if pt.front.v > 0.0 {
                                pts.push(pt.uv);
                            }
                        }
                    }
                }
            }
            Extent::CornersNearClip => {
                let f = |m: usize, bit: usize| if m & bit != 0 { 0.5 } else { -0.5 };
                let corners: Vec<[E; 3]> = (0..8)
                    .map(|c| local_point_e(row, f(c, 1), f(c, 2), f(c, 4)))
                    .collect();
                let proj_c: Vec<Pt> = corners
                    .iter()
                    .map(|q| project_e(Division::Homogeneous, &pm, q))
                    .collect();
                let near = E::input(p.near_plane);
                for c in 0..8 {
                    if proj_c[c].front.v >= near.v {
                        pts.push(proj_c[c].uv);
                    }
                }
                for c in 0..8 {
                    for bit in [1usize, 2, 4] {
                        if c & bit != 0 {
                            continue;
                        }
                        let (ha, hb) = (proj_c[c].front, proj_c[c | bit].front);
                        if (ha.v < near.v) != (hb.v < near.v) {
                            let t = near.sub(ha).div(hb.sub(ha));
                            let x: [E; 3] = std::array::from_fn(|k| {
                                corners[c][k].add(corners[c | bit][k].sub(corners[c][k]).mul(t))
                            });
                            pts.push(project_e(Division::Homogeneous, &pm, &x).uv);
                        }
                    }
                }
            }
        }
        // A side is the min (max) over the points; only points that float32 can make the
        // extreme (within SAFETY · error of it) contribute their error.
        let mut lo = [(f64::INFINITY, 0.0f64); 2];
        let mut hi = [(f64::NEG_INFINITY, 0.0f64); 2];
        for d in 0..2 {
            let lo_reach = pts
                .iter()
                .map(|q| q[d].v + SAFETY * q[d].e)
                .fold(f64::INFINITY, f64::min);
            let hi_reach = pts
                .iter()
                .map(|q| q[d].v - SAFETY * q[d].e)
                .fold(f64::NEG_INFINITY, f64::max);
            for uv in &pts {
                lo[d].0 = lo[d].0.min(uv[d].v);
                hi[d].0 = hi[d].0.max(uv[d].v);
                if uv[d].v - SAFETY * uv[d].e <= lo_reach {
                    lo[d].1 = lo[d].1.max(uv[d].e);
                }
                if uv[d].v + SAFETY * uv[d].e >= hi_reach {
                    hi[d].1 = hi[d].1.max(uv[d].e);
                }
            }
        }
        let raw = [lo[0], lo[1], hi[0], hi[1]];
        let limit = [max_u, max_v, max_u, max_v];
        let mut side_err = [0.0; 4];
        for d in 0..4 {
            let (v, e) = raw[d];
            let clipped_low = v < -SAFETY * e;
            let clipped_high = v > limit[d] + SAFETY * e;
            side_err[d] = if clipped_low || clipped_high { 0.0 } else { e };
            b_bound[[bi, d]] = side_err[d];
        }
        let clip = |d: usize| raw[d].0.clamp(0.0, limit[d]);
        for (lo_d, hi_d) in [(0, 2), (1, 3)] {
            let e = side_err[lo_d] + side_err[hi_d];
            if e > 0.0 && (clip(hi_d) - clip(lo_d)).abs() <= SAFETY * e {
                j.unstable("degenerate", bi);
            }
        }
        if unstable {
            for d in 0..4 {
                j.unstable("boxes_2d", bi * 4 + d);
            }
            j.unstable("degenerate", bi);
        }
    }
    j.bound("boxes_2d", b_bound);
    j.bound("centers_2d", c_bound);
    j.bound("degenerate", ArrayD::zeros(IxDyn(&[m])));
    j
}

// ---------------------------------------------------------------- assign-2d

/// A box's four coordinates as rounded inputs.
fn box_e(b: &Box2d) -> [E; 4] {
    std::array::from_fn(|k| E::input(b[k]))
}

/// `IoU = I / max(U, floor)` with its float32 error (0 where every value of the chain is
/// a float32 number up to the final division, whose rounding `u · IoU` remains), and
/// the exactness of `(I, U)` (then equal `(I, U)` give bitwise equal float32 IoUs).
fn iou_e(a: &Box2d, g: &Box2d, floor: f64) -> (E, bool) {
    let (ae, ge) = (box_e(a), box_e(g));
    let area = |b: &[E; 4]| b[2].sub(b[0]).mul(b[3].sub(b[1]));
    let (area_a, area_g) = (area(&ae), area(&ge));
    let pick = |x: E, y: E, min: bool| if (x.v < y.v) == min { x } else { y };
    let iw = pick(ae[2], ge[2], true).sub(pick(ae[0], ge[0], false));
    let ih = pick(ae[3], ge[3], true).sub(pick(ae[1], ge[1], false));
    let clamp0 = |x: E| {
        if x.v > 0.0 {
            x
        } else {
            // max(·, 0) is continuous: the error is at most the argument's.
            E { v: 0.0, e: x.e }
        }
    };
    let overlap = clamp0(iw).mul(clamp0(ih));
    let union = area_a.add(area_g).sub(overlap);
    let union = if union.v >= floor {
        union
    } else {
        E {
            v: floor,
            e: U * floor,
        }
    };
    let q = overlap.div(union);
    let chain = [
        a[0], a[1], a[2], a[3], g[0], g[1], g[2], g[3], area_a.v, area_g.v, iw.v, ih.v, overlap.v,
        union.v,
    ];
    if exact32(&chain) {
        (E { v: q.v, e: U * q.v }, true)
    } else {
        (q, false)
    }
}

/// `assign-2d`. Distances: anchor centre `(x1 + x2)/2` and the rounded projected centre;
/// `d² = dx² + dy²` with error `2|dx| e(dx) + 2|dy| e(dy) + 2u d²` (0 where exact). The
/// candidate set of `g` is unstable where the k-th and the (k+1)-th squared distances of a
/// level are within `SAFETY ·` their errors (not if both are exact: then the tie goes to
/// the lower index in float32 too): `iou_threshold[g]` and the labels of every anchor
/// within reach of the k-th distance are exempt. `t_g = m + s`: `e(m) = (Σ e(IoU) +
/// (n−1) u Σ IoU)/n + u m`; `e(s) = ‖e(IoU) + e(m)‖₂ / sqrt(n − ddof) + (n + 3) u s`
/// (the deviations' norm is 1-Lipschitz); where every candidate IoU is bitwise equal and
/// its `(I, U)` exact, float32 sees the same equal values and the rule pins `t_g` to that
/// value. Per candidate: `IoU ≥ t_g` within `SAFETY (e(IoU) + e(t))`, the margin test
/// `min(...) > inside_margin` within `SAFETY ·` its error (0 where exact), and the
/// resolution between two boxes whose IoUs are within `SAFETY ·` their errors (not if
/// the two boxes are bitwise equal) exempt that anchor's label and index.
pub fn judge_assign(
    p: &AssignParams,
    anchors: &[Box2d],
    num_level: &[usize],
    gt: &[Box2d],
    centres_gt: &[[f64; 2]],
    thresholds: &[f64],
) -> F32Judgement {
    let n_anchors = anchors.len();
    let m = gt.len();
    let mut j = F32Judgement::new();
    let mut t_bound = vec![0.0; m];
    let centres: Vec<[E; 2]> = anchors
        .iter()
        .map(|b| {
            let e = box_e(b);
            let half = E { v: 0.5, e: 0.0 };
            [e[0].add(e[2]).mul(half), e[1].add(e[3]).mul(half)]
        })
        .collect();
    let exact_centre: Vec<bool> = anchors
        .iter()
        .map(|b| {
            let c = centre(b);
            exact32(&[b[0], b[1], b[2], b[3], b[0] + b[2], b[1] + b[3], c[0], c[1]])
        })
        .collect();
    let mut unstable_anchor = vec![false; n_anchors];
    // The positives before resolution, with each IoU and its error.
    let mut claims: Vec<Vec<(usize, E)>> = vec![Vec::new(); n_anchors];
    let margin = r32(p.inside_margin);
    for (g, gb) in gt.iter().enumerate() {
        let c = [E::input(centres_gt[g][0]), E::input(centres_gt[g][1])];
        let mut cand: Vec<usize> = Vec::new();
        let mut set_unstable = false;
        let mut start = 0;
        for &n in num_level {
            // (d², error) over the level, ordered by (d², index).
            let mut d: Vec<(f64, f64, usize)> = (start..start + n)
                .map(|a| {
                    let dx = centres[a][0].sub(c[0]);
                    let dy = centres[a][1].sub(c[1]);
                    let s = dx.mul(dx).add(dy.mul(dy));
                    let exact = exact_centre[a]
                        && exact32(&[centres_gt[g][0], centres_gt[g][1], dx.v, dy.v])
                        && exact32(&[dx.v * dx.v, dy.v * dy.v, s.v]);
                    (s.v, if exact { 0.0 } else { s.e }, a)
                })
                .collect();
            d.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.2.cmp(&y.2)));
            let k = p.topk.min(n);
            if k < n {
                let (dk, ek) = (d[k - 1].0, d[k - 1].1);
                let reach: Vec<usize> = d
                    .iter()
                    .filter(|x| (x.0 - dk).abs() <= SAFETY * (x.1 + ek) && (x.1 + ek) > 0.0)
                    .map(|x| x.2)
                    .collect();
                // Unstable only if the k-th place can change hands.
                let crosses = d[k..].iter().any(|x| reach.contains(&x.2));
                if crosses {
                    set_unstable = true;
                    for &a in &reach {
                        unstable_anchor[a] = true;
                    }
                }
            }
            cand.extend(d[..k].iter().map(|x| x.2));
            start += n;
        }
        let ious: Vec<(E, bool)> = cand
            .iter()
            .map(|&a| iou_e(&anchors[a], gb, p.union_floor))
            .collect();
        let n = ious.len();
        let first = ious.first().map_or(0.0, |x| x.0.v);
        let all_equal_exact = ious
            .iter()
            .all(|x| x.0.v.to_bits() == first.to_bits() && x.1);
        let t = thresholds[g];
        let e_t = if all_equal_exact {
            // t = that IoU: only its division's rounding.
            ious.first().map_or(0.0, |x| x.0.e)
        } else if n <= p.std_ddof {
            0.0
        } else {
            let sum_abs: f64 = ious.iter().map(|x| x.0.v.abs()).sum();
            let mean = ious.iter().map(|x| x.0.v).sum::<f64>() / n as f64;
            let e_m = (ious.iter().map(|x| x.0.e).sum::<f64>() + sum_error(n, sum_abs)) / n as f64
                + U * mean.abs();
            let dev2: f64 = ious.iter().map(|x| (x.0.e + e_m).powi(2)).sum();
            let ss: f64 = ious.iter().map(|x| (x.0.v - mean).powi(2)).sum();
            let s = libm::sqrt(ss / (n - p.std_ddof) as f64);
            let e_s = libm::sqrt(dev2 / (n - p.std_ddof) as f64) + (n as f64 + 3.0) * U * s;
            e_m + e_s + U * t.abs()
        };
        t_bound[g] = if t.is_finite() { e_t } else { 0.0 };
        if set_unstable {
            j.unstable("iou_threshold", g);
            for &a in &cand {
                unstable_anchor[a] = true;
            }
        }
        for (&a, &(iou, _)) in cand.iter().zip(&ious) {
            if !t.is_finite() {
                continue;
            }
            // IoU ≥ t: exact where all equal and exact (IoU == t in float32 too).
            let iou_unstable = !all_equal_exact && (iou.v - t).abs() <= SAFETY * (iou.e + e_t);
            // The margin test, as float32 computes it (rounded margin).
            let ge = box_e(gb);
            let cc = centres[a];
            let sides = [
                cc[0].sub(ge[0]),
                cc[1].sub(ge[1]),
                ge[2].sub(cc[0]),
                ge[3].sub(cc[1]),
            ];
            let depth = sides
                .iter()
                .fold(sides[0], |acc, s| if s.v < acc.v { *s } else { acc });
            let exact_depth = exact_centre[a]
                && exact32(&[gb[0], gb[1], gb[2], gb[3]])
                && exact32(&sides.map(|s| s.v));
            let depth_unstable = if exact_depth {
                (depth.v > p.inside_margin) != (depth.v > margin)
            } else {
                (depth.v - p.inside_margin).abs() <= SAFETY * (depth.e + U * p.inside_margin)
            };
            if iou_unstable || depth_unstable {
                unstable_anchor[a] = true;
            }
            if iou.v >= t && depth.v > p.inside_margin {
                claims[a].push((g, iou));
            }
        }
    }
    // Resolution between boxes.
    for (a, list) in claims.iter().enumerate() {
        for x in 0..list.len() {
            for y in x + 1..list.len() {
                let ((g1, i1), (g2, i2)) = (list[x], list[y]);
                let same_box = gt[g1]
                    .iter()
                    .zip(&gt[g2])
                    .all(|(p, q)| p.to_bits() == q.to_bits());
                if !same_box && (i1.v - i2.v).abs() <= SAFETY * (i1.e + i2.e) {
                    unstable_anchor[a] = true;
                }
            }
        }
    }
    for (a, &bad) in unstable_anchor.iter().enumerate() {
        if bad {
            j.unstable("labels", a);
            j.unstable("assigned_gt", a);
        }
    }
    j.bound("labels", ArrayD::zeros(IxDyn(&[n_anchors])));
    j.bound("assigned_gt", ArrayD::zeros(IxDyn(&[n_anchors])));
    j.bound(
        "iou_threshold",
        ArrayD::from_shape_vec(IxDyn(&[m]), t_bound).expect("shape"),
    );
    j
}

// ---------------------------------------------------------------- loss-2d

/// The inputs of the `loss-2d` model, borrowed.
pub struct LossModelInputs<'a> {
    /// `(A, K)`.
    pub cls_logits: &'a [f64],
    /// `(A, 4, K)`.
    pub box_deltas: &'a [f64],
    /// `(A)`.
    pub centerness_logits: &'a [f64],
    /// `(A)`.
    pub anchors: &'a [Box2d],
    /// `(M)`.
    pub gt_boxes: &'a [Box2d],
    /// `(A)`, `K` = background.
    pub labels: &'a [usize],
    /// `(A)`.
    pub assigned_gt: &'a [Option<usize>],
    /// `[ḡ_cls, ḡ_bbox, ḡ_ctr, ḡ_2d]`, if given.
    pub cotangents: Option<[f64; 4]>,
}

/// The oracle's results the `loss-2d` model reads.
pub struct LossModelResults<'a> {
    /// The four losses `[L_cls, L_bbox, L_ctr, L_2d]`.
    pub losses: [f64; 4],
    /// `S` as used.
    pub centerness_sum: f64,
    /// `(A)` `c_a`.
    pub centerness_targets: &'a [f64],
    /// `(A)` `T_a`.
    pub target_boxes: &'a [Box2d],
    /// `(A)` `B_a`.
    pub pred_boxes: &'a [Box2d],
    /// `(A)` GIoU.
    pub giou: &'a [f64],
    /// The gradients `(d_cls, d_box, d_ctr)`, if computed.
    pub grads: Option<(&'a [f64], &'a [f64], &'a [f64])>,
}

/// The focal term's float32 error and its derivative's, at logit `x`: the input
/// envelope plus relative roundings. The base `q` (`1 − p` for a positive, `p` for a
/// negative) is computed as `σ(∓x)` with relative error `4u`; `(·)^γ` multiplies that by
/// γ; softplus costs `4u` relative plus `u` absolute (a `log(1 + e)` form).
fn focal_errors(x: f64, positive: bool, alpha: f64, gamma: f64) -> (f64, f64) {
    let (fl, dfl) = focal(x, positive, alpha, gamma);
    let p = sigmoid(x);
    let (q, w) = if positive {
        (1.0 - p, alpha)
    } else {
        (p, 1.0 - alpha)
    };
    let qg = if gamma == 2.0 {
        q * q
    } else {
        libm::pow(q, gamma)
    };
    let rel = (4.0 * gamma + 10.0) * U;
    let e_fl = input_envelope(|t| focal(t, positive, alpha, gamma).0, x)
        + rel * fl.abs()
        + w * qg * U
        + U * fl.abs();
    let e_dfl = input_envelope(|t| focal(t, positive, alpha, gamma).1, x)
        + (rel + 6.0 * U) * dfl.abs()
        + w * qg * (gamma * U + 5.0 * U)
        + U * dfl.abs();
    (e_fl, e_dfl)
}

/// Decoded box `B` with per-coordinate errors, and the error of the clamped `dw`, `dh`.
fn decode_e(p: &Loss2dParams, anchor: &Box2d, d: [f64; 4]) -> ([E; 4], [E; 2]) {
    let a = box_e(anchor);
    let half = E { v: 0.5, e: 0.0 };
    let s: [E; 4] = std::array::from_fn(|k| E::input(p.target_stds[k]));
    let de: [E; 4] = std::array::from_fn(|k| E::input(d[k]).mul(s[k]));
    let pc = [a[0].add(a[2]).mul(half), a[1].add(a[3]).mul(half)];
    let pwh = [a[2].sub(a[0]), a[3].sub(a[1])];
    let mut dwh = [de[2], de[3]];
    if let Some(b) = p.clamp_bound() {
        for x in &mut dwh {
            if x.v > b {
                *x = E {
                    v: b,
                    e: 3.0 * U * b,
                };
            } else if x.v < -b {
                *x = E {
                    v: -b,
                    e: 3.0 * U * b,
                };
            }
        }
    }
    let g: [E; 4] = std::array::from_fn(|k| {
        if k < 2 {
            pc[k].add(pwh[k].mul(de[k]))
        } else {
            let ex = libm::exp(dwh[k - 2].v);
            let e = E {
                v: ex,
                e: ex * (dwh[k - 2].e + 2.0 * U),
            };
            pwh[k - 2].mul(e)
        }
    });
    let b = [
        g[0].sub(g[2].mul(half)),
        g[1].sub(g[3].mul(half)),
        g[0].add(g[2].mul(half)),
        g[1].add(g[3].mul(half)),
    ];
    (b, dwh)
}

/// The target box `T_a` with per-coordinate errors: the rounded ground truth, or (where
/// widened about its centre) `4u (|c| + side)`.
fn target_e(p: &Loss2dParams, anchor: &Box2d, gt: &Box2d, t: &Box2d) -> [E; 4] {
    let mut out = box_e(gt);
    let _ = p;
    let _ = anchor;
    for (lo, hi) in [(0, 2), (1, 3)] {
        if t[lo] != gt[lo] || t[hi] != gt[hi] {
            let c = 0.5 * (gt[lo] + gt[hi]);
            let side = t[hi] - t[lo];
            let e = 4.0 * U * (c.abs() + side.abs()) + 10.0 * U * side.abs();
            out[lo] = E { v: t[lo], e };
            out[hi] = E { v: t[hi], e };
        }
    }
    out
}

/// `loss-2d`. Focal terms: `focal_errors`; `L_cls = w Σ FL / N` with the sum bound.
/// `B` by Eq. decode with `E`'s rules (`exp` 2u relative); `T` rounded (or widened); GIoU
/// through the Lipschitz bound `L_x = i_h/U + I(h + i_h)/U² + (h + i_h)/E + U e_h/E²` per
/// x-coordinate error (`h` the larger box height; `L_y` likewise) plus `12u (1 + (A_B +
/// A_T + I)/U + (A_B + A_T + I)/E)` of rounding; `c_a` from the sides' errors (`½` the
/// relative errors of the two ratios, plus 3u); the box and centerness sums with the sum
/// bound; the losses through their divisions. Gradients: `g_t = (ḡ_t + ḡ_2d) w_t / N`
/// (or `/ S`) with 3u relative; `d_cls = g_cls ∂FL`, `d_ctr = g_ctr (σ(z) − c)`;
/// `d_box` through `∂GIoU/∂B`, whose error is the secant of the oracle's own gradient
/// over each coordinate's error (both signs, summed) plus `12u` times its terms'
/// magnitudes. Unstable: a kink of the GIoU (a predicted edge within `SAFETY ·` error of
/// the target's, an overlap or enclosure side within reach of 0), the `dw`/`dh` clamp
/// within reach of its bound, and `S` within reach of the floor (then the bbox loss,
/// `L_2d`, `S` and all of `d_box_deltas`) exempt the anchor's `d_box_deltas`.
pub fn judge_loss(p: &Loss2dParams, x: &LossModelInputs, r: &LossModelResults) -> F32Judgement {
    let n = x.anchors.len();
    let k = p.num_classes;
    let mut j = F32Judgement::new();
    let n_pos = x.assigned_gt.iter().filter(|g| g.is_some()).count().max(1) as f64;
    // Classification.
    let mut e_cls_terms = 0.0;
    let mut cls_abs = 0.0;
    let mut e_dfl = vec![0.0; n * k];
    for a in 0..n {
        for c in 0..k {
            let xv = x.cls_logits[a * k + c];
            let positive = x.labels[a] == c;
            let (e_fl, e_d) = focal_errors(xv, positive, p.alpha, p.gamma);
            e_cls_terms += e_fl;
            cls_abs += focal(xv, positive, p.alpha, p.gamma).0.abs();
            e_dfl[a * k + c] = e_d;
        }
    }
    let cls_sum_err = e_cls_terms + sum_error(n * k, cls_abs);
    let e_loss_cls = p.cls_weight * cls_sum_err / n_pos + 3.0 * U * r.losses[0].abs();
    // Boxes and centerness.
    let mut e_t = ArrayD::<f64>::zeros(IxDyn(&[n, 4]));
    let mut e_b = ArrayD::<f64>::zeros(IxDyn(&[n, 4]));
    let mut e_g = ArrayD::<f64>::zeros(IxDyn(&[n]));
    let mut e_c = ArrayD::<f64>::zeros(IxDyn(&[n]));
    let mut box_unstable = vec![false; n];
    let mut e_box_sum = 0.0;
    let mut box_abs = 0.0;
    let mut e_c_sum = 0.0;
    let mut c_abs = 0.0;
    let mut e_ctr_sum = 0.0;
    let mut ctr_abs = 0.0;
    let mut e_dbox: Vec<[f64; 4]> = vec![[0.0; 4]; n];
    let mut dg: Vec<[f64; 4]> = vec![[0.0; 4]; n];
    let mut e_dwh: Vec<[E; 2]> = vec![[E { v: 0.0, e: 0.0 }; 2]; n];
    for a in 0..n {
        let Some(g) = x.assigned_gt[a] else { continue };
        let cls = x.labels[a];
        let d: [f64; 4] = std::array::from_fn(|q| x.box_deltas[(a * 4 + q) * k + cls]);
        let (be, dwh) = decode_e(p, &x.anchors[a], d);
        e_dwh[a] = dwh;
        let te = target_e(p, &x.anchors[a], &x.gt_boxes[g], &r.target_boxes[a]);
        let (bv, tv) = (r.pred_boxes[a], r.target_boxes[a]);
        for q in 0..4 {
            e_b[[a, q]] = be[q].e;
            e_t[[a, q]] = te[q].e;
        }
        // GIoU value error.
        let area_b = (bv[2] - bv[0]) * (bv[3] - bv[1]);
        let area_t = (tv[2] - tv[0]) * (tv[3] - tv[1]);
        let iw = (bv[2].min(tv[2]) - bv[0].max(tv[0])).max(0.0);
        let ih = (bv[3].min(tv[3]) - bv[1].max(tv[1])).max(0.0);
        let ew = (bv[2].max(tv[2]) - bv[0].min(tv[0])).max(0.0);
        let eh = (bv[3].max(tv[3]) - bv[1].min(tv[1])).max(0.0);
        let inter = iw * ih;
        let un = (area_b + area_t - inter).max(p.giou_eps);
        let en = (ew * eh).max(p.giou_eps);
        let hmax = (bv[3] - bv[1]).max(tv[3] - tv[1]);
        let wmax = (bv[2] - bv[0]).max(tv[2] - tv[0]);
        let lx = ih / un + inter * (hmax + ih) / (un * un) + (hmax + ih) / en + un * eh / (en * en);
        let ly = iw / un + inter * (wmax + iw) / (un * un) + (wmax + iw) / en + un * ew / (en * en);
        let ex = be[0].e + be[2].e + te[0].e + te[2].e;
        let ey = be[1].e + be[3].e + te[1].e + te[3].e;
        let big = area_b + area_t + inter;
        let giou_err = lx * ex + ly * ey + 12.0 * U * (1.0 + big / un + big / en);
        e_g[a] = giou_err;
        // Kinks of the GIoU's gradient.
        for q in 0..4 {
            if (bv[q] - tv[q]).abs() <= SAFETY * (be[q].e + te[q].e) {
                box_unstable[a] = true;
            }
        }
        let raw = [
            (bv[2].min(tv[2]) - bv[0].max(tv[0]), ex),
            (bv[3].min(tv[3]) - bv[1].max(tv[1]), ey),
        ];
        for (v, e) in raw {
            if v.abs() <= SAFETY * e {
                box_unstable[a] = true;
            }
        }
        if (area_b + area_t - inter - p.giou_eps).abs() <= SAFETY * U * big
            || (ew * eh - p.giou_eps).abs() <= SAFETY * U * 4.0 * ew * eh
        {
            box_unstable[a] = true;
        }
        if let Some(bound) = p.clamp_bound() {
            for q in 0..2 {
                let v = d[2 + q] * p.target_stds[2 + q];
                let ev = 3.0 * U * v.abs();
                if (v.abs() - bound).abs() <= SAFETY * (ev + 2.0 * U * bound) {
                    box_unstable[a] = true;
                }
            }
        }
        // Centerness target.
        let ce = {
            let anc = box_e(&x.anchors[a]);
            let half = E { v: 0.5, e: 0.0 };
            [anc[0].add(anc[2]).mul(half), anc[1].add(anc[3]).mul(half)]
        };
        let sides = [
            ce[0].sub(te[0]),
            ce[1].sub(te[1]),
            te[2].sub(ce[0]),
            te[3].sub(ce[1]),
        ];
        let rel = |s: &E| s.e / s.v.abs();
        let c = r.centerness_targets[a];
        let ec = c
            * (0.5 * (rel(&sides[0]) + rel(&sides[2]) + rel(&sides[1]) + rel(&sides[3])) + 5.0 * U);
        e_c[a] = ec;
        e_c_sum += ec;
        c_abs += c.abs();
        let gv = r.giou[a];
        e_box_sum += c * giou_err + (1.0 - gv).abs() * ec + 2.0 * U * (c * (1.0 - gv)).abs();
        box_abs += (c * (1.0 - gv)).abs();
        let z = x.centerness_logits[a];
        let bce = |t: f64| t.max(0.0) - t * c + libm::log1p(libm::exp(-t.abs()));
        e_ctr_sum +=
            input_envelope(bce, z) + ec * z.abs() + 4.0 * U * (bce(z).abs() + (c * z).abs()) + U;
        ctr_abs += bce(z).abs();
        // GIoU gradient error: the secant over each coordinate's error, plus rounding.
        let (_, g0) = giou_and_gradient(&bv, &tv, p.giou_eps);
        dg[a] = g0;
        let mut e_d = [0.0; 4];
        for q in 0..8 {
            let e = if q < 4 { be[q].e } else { te[q - 4].e };
            let mut worst = [0.0f64; 4];
            for sign in [-1.0, 1.0] {
                let (mut b2, mut t2) = (bv, tv);
                if q < 4 {
                    b2[q] += sign * e;
                } else {
                    t2[q - 4] += sign * e;
                }
                let (_, g2) = giou_and_gradient(&b2, &t2, p.giou_eps);
                for (w, (x2, x0)) in worst.iter_mut().zip(g2.iter().zip(&g0)) {
                    *w = w.max((x2 - x0).abs());
                }
            }
            for (ed, w) in e_d.iter_mut().zip(worst) {
                *ed += w;
            }
        }
        let g_union = inter / (un * un) + 1.0 / en;
        let mx = un * eh / (en * en) + g_union * hmax + (1.0 / un + g_union) * ih;
        let my = un * ew / (en * en) + g_union * wmax + (1.0 / un + g_union) * iw;
        for (q, ed) in e_d.iter_mut().enumerate() {
            *ed += 12.0 * U * if q % 2 == 0 { mx } else { my };
        }
        e_dbox[a] = e_d;
    }
    let s_used = r.centerness_sum;
    let c_sum_err = e_c_sum + sum_error(n.max(1), c_abs);
    let s_floor_unstable =
        c_abs > 0.0 && (c_abs - p.centerness_sum_floor).abs() <= SAFETY * c_sum_err;
    let s_err = if c_abs < p.centerness_sum_floor {
        0.0
    } else {
        c_sum_err
    };
    let box_sum_err = e_box_sum + sum_error(n.max(1), box_abs);
    let e_loss_bbox = p.bbox_weight * (box_sum_err / s_used + box_abs * s_err / (s_used * s_used))
        + 3.0 * U * r.losses[1].abs();
    let ctr_sum_err = e_ctr_sum + sum_error(n.max(1), ctr_abs);
    let e_loss_ctr = p.centerness_weight * ctr_sum_err / n_pos + 3.0 * U * r.losses[2].abs();
    let e_loss_2d = e_loss_cls
        + e_loss_bbox
        + e_loss_ctr
        + 2.0 * U * (r.losses[0].abs() + r.losses[1].abs() + r.losses[2].abs());
    j.bound_uniform("loss_cls", e_loss_cls);
    j.bound_uniform("loss_bbox", e_loss_bbox);
    j.bound_uniform("loss_centerness", e_loss_ctr);
    j.bound_uniform("loss_2d", e_loss_2d);
    j.bound_uniform("num_pos", 0.0);
    j.bound_uniform("centerness_sum", s_err);
    j.bound("centerness_targets", e_c.clone());
    j.bound("target_boxes", e_t);
    j.bound("pred_boxes", e_b);
    j.bound("giou", e_g);
    if s_floor_unstable {
        for name in ["loss_bbox", "loss_2d", "centerness_sum"] {
            j.unstable(name, 0);
        }
    }
    let (Some(cot), Some((d_cls, d_box, d_ctr))) = (x.cotangents, r.grads) else {
        return j;
    };
    let g_scale = |gt: f64, w: f64, norm: f64, e_norm: f64| {
        let g = (gt + cot[3]) * w / norm;
        let e = g.abs() * (3.0 * U + e_norm / norm) + U * (gt.abs() + cot[3].abs()) * w / norm;
        (g, e)
    };
    let (g_cls, e_gcls) = g_scale(cot[0], p.cls_weight, n_pos, 0.0);
    let (g_box, e_gbox) = g_scale(cot[1], p.bbox_weight, s_used, s_err);
    let (g_ctr, e_gctr) = g_scale(cot[2], p.centerness_weight, n_pos, 0.0);
    let mut b_dcls = ArrayD::<f64>::zeros(IxDyn(&[n, k]));
    for a in 0..n {
        for c in 0..k {
            let i = a * k + c;
            let dfl = d_cls[i] / if g_cls == 0.0 { 1.0 } else { g_cls };
            b_dcls[[a, c]] = g_cls.abs() * e_dfl[i] + dfl.abs() * e_gcls + U * d_cls[i].abs();
        }
    }
    let mut b_dctr = ArrayD::<f64>::zeros(IxDyn(&[n]));
    let mut b_dbox = ArrayD::<f64>::zeros(IxDyn(&[n, 4, k]));
    for a in 0..n {
        if x.assigned_gt[a].is_none() {
            continue;
        }
        let z = x.centerness_logits[a];
        let c = r.centerness_targets[a];
        let sg = sigmoid(z);
        b_dctr[[a]] = g_ctr.abs() * (input_envelope(sigmoid, z) + 4.0 * U * sg + e_c[[a]])
            + (sg - c).abs() * e_gctr
            + U * d_ctr[a].abs();
        let cls = x.labels[a];
        let anchor = &x.anchors[a];
        let (pw, ph) = (anchor[2] - anchor[0], anchor[3] - anchor[1]);
        let gw = r.pred_boxes[a][2] - r.pred_boxes[a][0];
        let gh = r.pred_boxes[a][3] - r.pred_boxes[a][1];
        let gg = g_box * c;
        let e_gg = e_gbox * c + g_box.abs() * e_c[[a]] + U * gg.abs();
        let d0 = dg[a];
        let ed = e_dbox[a];
        let s = p.target_stds;
        let combos = [
            (d0[0] + d0[2], ed[0] + ed[2], pw * s[0], 2.0 * U * pw * s[0]),
            (d0[1] + d0[3], ed[1] + ed[3], ph * s[1], 2.0 * U * ph * s[1]),
            (
                0.5 * (d0[2] - d0[0]),
                0.5 * (ed[2] + ed[0]),
                gw * s[2],
                gw * s[2] * (4.0 * U + e_dwh[a][0].e) + U * gw * s[2],
            ),
            (
                0.5 * (d0[3] - d0[1]),
                0.5 * (ed[3] + ed[1]),
                gh * s[3],
                gh * s[3] * (4.0 * U + e_dwh[a][1].e) + U * gh * s[3],
            ),
        ];
        for (q, (v, ev, f, ef)) in combos.into_iter().enumerate() {
            let idx = (a * 4 + q) * k + cls;
            b_dbox[[a, q, cls]] = e_gg * (v * f).abs()
                + gg.abs() * (ev * f.abs() + v.abs() * ef)
                + 2.0 * U * d_box[idx].abs();
        }
        if box_unstable[a] {
            for q in 0..4 {
                j.unstable("d_box_deltas", (a * 4 + q) * k + cls);
            }
        }
    }
    j.bound("d_cls_logits", b_dcls);
    j.bound("d_box_deltas", b_dbox);
    j.bound("d_centerness_logits", b_dctr);
    if s_floor_unstable {
        j.unstable_all("d_box_deltas", n * 4 * k);
    }
    j
}
