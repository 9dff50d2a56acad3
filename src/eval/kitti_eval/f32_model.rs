//! The float32 error model of `kitti-eval` (`spec/evaluation.md`, "Float32 error
//! model").
//!
//! Every output is a piecewise-constant function of decisions (roles, matches, the
//! threshold list) composed with the arithmetic of the precision and AOS ratios. Where no
//! decision can flip, the float32 error is only that arithmetic, with `u = 2⁻²⁴`:
//!
//! ```text
//! p_t = TP/(TP + FP)            u · p_t  (a ratio of exact integers)
//! a_t = S_t/(TP + FP)           (Σ_TP (u (|α_g| + |α_d| + |Δα|)/2 + 3u) + (n_t − 1) u S_t)/(TP + FP) + u a_t
//! p̂_i = max_{j ≥ i} p_j         max_{j ≥ i} e(p_j)   (max is 1-Lipschitz)
//! AP_R11 = Σ_11 p̂ / 11 · 100    ((10 u Σ p̂ + Σ e(p̂)) / 11 · 100 + 2u AP;  R40 alike over 40 slots)
//! ```
//!
//! times [`SAFETY`]; `num_thresholds` and `aos_computed` are exact. A curve `(class,
//! difficulty, metric, overlap set)` is unstable, and every element computed from it
//! exempt (its AP R11/R40, thresholds count and 41 precision slots; for the bbox metric
//! also its AOS), when any decision feeding it is within float32 error:
//!
//! * a role: a 2D height `y2 − y1` against `MIN_HEIGHT` (error `u (|y1| + |y2| + h)`, 0
//!   where exact), a truncation within `SAFETY · u (|t| + |limit|)` of `MAX_TRUNCATION`
//!   (the rounded input may be compared with the rounded or the f64 limit);
//! * a match: an overlap against the minimum overlap, two candidate overlaps of one GT
//!   against each other (not if the two detections are bitwise equal), a `DontCare`
//!   coverage against the minimum; the 2D IoU through running-error arithmetic, or, where
//!   every value is a float32 number, decided exactly as float32 decides it; the BEV and 3D
//!   IoUs by a first-order bound: every corner moves by at most
//!   `δ = 8u R + (u |ry| + 2u)(l + w)/2` (`R = max(|x|, |z|) + l + w` of the pair), so the
//!   intersection area by `(P_det + P_gt) δ + 8u I + 16u R²` (the last for cross products
//!   of absolute coordinates, as upstream's float32 kernel forms them), the union by that plus the areas'
//!   `3u` each, the height overlap by `2u (|y_d| + |y_g| + h_d + h_g)`;
//! * a score order: two different scores that round to the same float32 number (every
//!   curve; scores and thresholds are rounded inputs, so this is the only way float32
//!   reorders them);
//! * the threshold list: `(r − c) < (c − l)` within `SAFETY (u (l + r) + 4 (k + 1) u c +
//!   u (|r − c| + |c − l|))`, `c` the running recall target after `k` steps.
//!
//! `aos_computed` (and with it every AOS element) flips only if the first detection's
//! alpha rounds to −10 while it is not −10.

use ndarray::{ArrayD, IxDyn};

use crate::boxes::Box3d;
use crate::eval::kitti_eval::{
    assign_roles, evaluate, frame_overlaps, match_frame, DetRole, EvalParams, Frame, GtRole, Roles,
    ALPHA_ABSENT, MAX_TRUNCATION, MIN_HEIGHT, NUM_SAMPLE_PTS,
};
use crate::eval::overlap::{eval_frame_box, image_coverage, Metric};
use crate::float32::{exact32, r32, sum_error, F32Judgement, E, SAFETY, UNIT_ROUNDOFF as U};
use crate::Result;

/// Whether a 2D height `|y2 − y1|` against `limit` is within float32 error (never where
/// the height is exact in float32: then float32 compares the same value with the same
/// integer limit).
fn height_unstable(b: &[f64; 4], limit: f64) -> bool {
    let h = (b[3] - b[1]).abs();
    if exact32(&[b[1], b[3], h]) {
        return false;
    }
    let e = U * (b[1].abs() + b[3].abs() + h);
    (h - limit).abs() <= SAFETY * e
}

/// Whether `x > limit` on a rounded input can differ from the exact decision: the input
/// is within its rounding of the limit (a float32 implementation may compare it with the
/// rounded limit or with the f64 one, so an input at the limit is exempt).
fn rounded_gt_flips(x: f64, limit: f64) -> bool {
    (x - limit).abs() <= SAFETY * U * (x.abs() + limit.abs())
}

/// The 2D IoU of `det` and `gt` with its float32 error, or its exact float32 decision
/// against `o` where every value is a float32 number.
enum Iou2d {
    Exact(bool),
    /// The error of the (unrounded) value.
    Approx(f64),
}

fn image_iou_e(det: &[f64; 4], gt: &[f64; 4], o: f64, coverage: bool) -> Iou2d {
    let d: [E; 4] = std::array::from_fn(|k| E::input(det[k]));
    let g: [E; 4] = std::array::from_fn(|k| E::input(gt[k]));
    let pick = |x: E, y: E, min: bool| if (x.v < y.v) == min { x } else { y };
    let iw = pick(d[2], g[2], true).sub(pick(d[0], g[0], false));
    let ih = pick(d[3], g[3], true).sub(pick(d[1], g[1], false));
    let clamp0 = |x: E| if x.v > 0.0 { x } else { E { v: 0.0, e: x.e } };
    let inter = clamp0(iw).mul(clamp0(ih));
    let a_d = d[2].sub(d[0]).mul(d[3].sub(d[1]));
    let a_g = g[2].sub(g[0]).mul(g[3].sub(g[1]));
    let denom = if coverage {
        a_d
    } else {
        a_d.add(a_g).sub(inter)
    };
    let chain = [
        det[0], det[1], det[2], det[3], gt[0], gt[1], gt[2], gt[3], iw.v, ih.v, inter.v, a_d.v,
        a_g.v, denom.v,
    ];
    if exact32(&chain) {
        let q = if inter.v > 0.0 && iw.v > 0.0 && ih.v > 0.0 {
            (inter.v as f32) / (denom.v as f32)
        } else {
            0.0
        };
        return Iou2d::Exact(q > o as f32);
    }
    if denom.v <= 0.0 {
        return Iou2d::Approx(0.0);
    }
    let q = inter.div(denom);
    Iou2d::Approx(q.e)
}

/// First-order float32 error of the BEV (or 3D) IoU `ov` of two evaluation-frame boxes.
fn rotated_iou_error(d: &Box3d, g: &Box3d, ov: f64, three_d: bool) -> f64 {
    let r = (d.x.abs().max(d.y.abs()) + d.dx + d.dy).max(g.x.abs().max(g.y.abs()) + g.dx + g.dy);
    let angle = |b: &Box3d| (U * b.heading.abs() + 2.0 * U) * (b.dx + b.dy) / 2.0;
    let delta = 8.0 * U * r + angle(d).max(angle(g));
    let (ad, ag) = (d.dx * d.dy, g.dx * g.dy);
    let perim = 2.0 * (d.dx + d.dy + g.dx + g.dy);
    // I from IoU = I / (ad + ag − I).
    let i = ov * (ad + ag) / (1.0 + ov);
    // Corner moves, plus the cross products of absolute coordinates a clipper forms
    // (upstream's `rotate_iou_gpu_eval` does): at most 8 vertices, terms up to R².
    let e_i = perim * delta + 8.0 * U * i + 16.0 * U * r * r;
    if !three_d {
        let un = ad + ag - i;
        let e_u = e_i + 3.0 * U * (ad + ag) + 2.0 * U * un;
        return if un > 0.0 {
            (e_i + ov * e_u) / un + U * ov
        } else {
            0.0
        };
    }
    let (vd, vg) = (ad * d.dz, ag * g.dz);
    let i3 = ov * (vd + vg) / (1.0 + ov);
    let h = if i > 0.0 { i3 / i } else { 0.0 };
    let e_h = 2.0 * U * (d.z.abs() + g.z.abs() + d.dz + g.dz);
    let e_i3 = e_i * h + i * e_h + U * i3;
    let un = vd + vg - i3;
    let e_u = e_i3 + 4.0 * U * (vd + vg) + 2.0 * U * un;
    if un > 0.0 {
        (e_i3 + ov * e_u) / un + U * ov
    } else {
        0.0
    }
}

/// Whether the match decisions of one frame for one curve are within float32 error.
fn frame_unstable(frame: &Frame, roles: &Roles, ov: &[f64], metric: Metric, o: f64) -> bool {
    let (nd, ng) = (frame.det.len(), frame.gt.len());
    let boxes_d: Vec<Box3d> = frame.det.iter().map(|x| eval_frame_box(&x.label)).collect();
    let boxes_g: Vec<Box3d> = frame.gt.iter().map(|x| eval_frame_box(&x.label)).collect();
    for i in 0..ng {
        if roles.gt[i] == GtRole::Other {
            continue;
        }
        let mut near: Vec<(usize, f64, f64)> = Vec::new();
        for j in 0..nd {
            if roles.det[j] == DetRole::Other {
                continue;
            }
            let v = ov[j * ng + i];
            let (v, e) = match metric {
                Metric::Bbox => {
                    match image_iou_e(&frame.det[j].bbox, &frame.gt[i].bbox, o, false) {
                        Iou2d::Exact(above) => {
                            if above != (v > o) {
                                return true;
                            }
                            (v, 0.0)
                        }
                        Iou2d::Approx(e) => (v, e),
                    }
                }
                Metric::Bev | Metric::Box3d => {
                    if v == 0.0 {
                        (v, 0.0)
                    } else {
                        let e =
                            rotated_iou_error(&boxes_d[j], &boxes_g[i], v, metric == Metric::Box3d);
                        (v, e)
                    }
                }
            };
            if e > 0.0 && (v - o).abs() <= SAFETY * e {
                return true;
            }
            // Pass 2 compares the overlaps of counted detections only (a counted one
            // replaces a held small one whatever its overlap).
            if v > o - SAFETY * e && roles.det[j] == DetRole::Counted {
                near.push((j, v, e));
            }
        }
        for x in 0..near.len() {
            for y in x + 1..near.len() {
                let ((j1, v1, e1), (j2, v2, e2)) = (near[x], near[y]);
                // Equal inputs give equal overlaps in any implementation.
                let same = match metric {
                    Metric::Bbox => frame.det[j1].bbox == frame.det[j2].bbox,
                    _ => frame.det[j1].label == frame.det[j2].label,
                };
                if !same && e1 + e2 > 0.0 && (v1 - v2).abs() <= SAFETY * (e1 + e2) {
                    return true;
                }
            }
        }
    }
    if metric == Metric::Bbox {
        for region in &roles.dont_care {
            for j in 0..nd {
                if roles.det[j] != DetRole::Counted {
                    continue;
                }
                let cov = image_coverage(&frame.det[j].bbox, region);
                match image_iou_e(&frame.det[j].bbox, region, o, true) {
                    Iou2d::Exact(above) => {
                        if above != (cov > o) {
                            return true;
                        }
                    }
                    Iou2d::Approx(e) => {
                        if e > 0.0 && (cov - o).abs() <= SAFETY * e {
                            return true;
                        }
                    }
                }
            }
        }
    }
    false
}

/// Whether `thresholds` (upstream `get_thresholds`) has a decision within float32 error.
fn thresholds_unstable(mut scores: Vec<f64>, num_gt: usize) -> bool {
    scores.sort_by(|a, b| b.total_cmp(a));
    let n = scores.len();
    let step = 1.0 / (NUM_SAMPLE_PTS as f64 - 1.0);
    let mut current = 0.0;
    let mut kept = 0usize;
    for i in 0..n {
        let last = i + 1 == n;
        let l = (i + 1) as f64 / num_gt as f64;
        let r = if last {
            l
        } else {
            (i + 2) as f64 / num_gt as f64
        };
        let margin = (r - current) - (current - l);
        let err = U * (l + r)
            + 4.0 * (kept as f64 + 1.0) * U * current
            + U * ((r - current).abs() + (current - l).abs());
        if !last && margin.abs() <= SAFETY * err {
            return true;
        }
        if margin < 0.0 && !last {
            continue;
        }
        current += step;
        kept += 1;
    }
    false
}

/// The judgement of one case (the curves are re-evaluated for their counts).
pub fn judge(p: &EvalParams, frames: &[Frame]) -> Result<F32Judgement> {
    let r = evaluate(p, frames)?;
    let (nc, nm, nk) = (p.classes.len(), p.metrics.len(), p.overlap_sets.len());
    let n_curves = nc * 3 * nm * nk;
    let mut unstable = vec![false; n_curves];
    // Score order: two different scores that round to the same float32 number.
    let mut scores: Vec<f64> = frames
        .iter()
        .flat_map(|f| f.det.iter().map(|d| d.score.unwrap_or(0.0)))
        .collect();
    scores.sort_by(|a, b| a.total_cmp(b));
    let score_flip = scores
        .windows(2)
        .any(|w| w[0] != w[1] && r32(w[0]) == r32(w[1]));
    let overlaps: Vec<Vec<Vec<f64>>> = p
        .metrics
        .iter()
        .map(|&m| frames.iter().map(|f| frame_overlaps(f, m)).collect())
        .collect();
    for (ci, &class) in p.classes.iter().enumerate() {
        for level in 0..3 {
            let roles: Vec<Roles> = frames
                .iter()
                .map(|f| assign_roles(f, class, level))
                .collect();
            // Role decisions.
            let mut role_flip = false;
            for f in frames {
                for g in &f.gt {
                    if g.name.to_lowercase() == class.name().to_lowercase() {
                        role_flip |= height_unstable(&g.bbox, MIN_HEIGHT[level])
                            || rounded_gt_flips(g.truncated, MAX_TRUNCATION[level]);
                    }
                }
                for d in &f.det {
                    role_flip |= height_unstable(&d.bbox, MIN_HEIGHT[level]);
                }
            }
            for (mi, &metric) in p.metrics.iter().enumerate() {
                for (ki, &set) in p.overlap_sets.iter().enumerate() {
                    let idx = ((ci * 3 + level) * nm + mi) * nk + ki;
                    let o = set.min_overlaps(class)[metric.index()];
                    let mut bad = score_flip || role_flip;
                    for (f, frame) in frames.iter().enumerate() {
                        bad = bad || frame_unstable(frame, &roles[f], &overlaps[mi][f], metric, o);
                    }
                    if !bad {
                        let mut tp_scores = Vec::new();
                        let mut num_gt = 0;
                        for (f, frame) in frames.iter().enumerate() {
                            let c = match_frame(
                                frame,
                                &roles[f],
                                &overlaps[mi][f],
                                metric,
                                o,
                                None,
                                false,
                            );
                            tp_scores.extend(c.tp_scores);
                            num_gt += roles[f].num_counted;
                        }
                        bad = thresholds_unstable(tp_scores, num_gt);
                    }
                    unstable[idx] = bad;
                }
            }
        }
    }
    // The arithmetic of the ratios.
    let alpha_max = frames
        .iter()
        .flat_map(|f| f.gt.iter().chain(&f.det).map(|o| o.alpha.abs()))
        .fold(0.0f64, f64::max);
    let mut j = F32Judgement::new();
    let mut ap11 = vec![0.0; n_curves];
    let mut ap40 = vec![0.0; n_curves];
    let mut prec = vec![0.0; n_curves * NUM_SAMPLE_PTS];
    let mut aos11 = vec![0.0; nc * 3 * nk];
    let mut aos40 = vec![0.0; nc * 3 * nk];
    let mut aos = vec![0.0; nc * 3 * nk * NUM_SAMPLE_PTS];
    let average_errors = |ph: &[f64], eh: &[f64]| {
        let idx11: Vec<usize> = (0..NUM_SAMPLE_PTS).step_by(4).collect();
        let s11: f64 = idx11.iter().map(|&i| ph[i]).sum();
        let e11: f64 = idx11.iter().map(|&i| eh[i]).sum();
        let s40: f64 = (1..NUM_SAMPLE_PTS).map(|i| ph[i]).sum();
        let e40: f64 = (1..NUM_SAMPLE_PTS).map(|i| eh[i]).sum();
        (
            (sum_error(11, s11) + e11) / 11.0 * 100.0 + 2.0 * U * s11 / 11.0 * 100.0,
            (sum_error(40, s40) + e40) / 40.0 * 100.0 + 2.0 * U * s40 / 40.0 * 100.0,
        )
    };
    for idx in 0..n_curves {
        let cv = &r.curves[idx];
        let mut e = vec![0.0; NUM_SAMPLE_PTS];
        for (t, c) in cv.counts.iter().enumerate() {
            let denom = c[0] + c[1];
            if denom > 0 {
                e[t] = U * c[0] as f64 / denom as f64;
            }
        }
        let eh = suffix_max(&e);
        for s in 0..NUM_SAMPLE_PTS {
            prec[idx * NUM_SAMPLE_PTS + s] = eh[s];
        }
        let (e11, e40) = average_errors(&cv.precision, &eh);
        ap11[idx] = e11;
        ap40[idx] = e40;
        if let Some(a) = &cv.aos {
            let (ci, rest) = (idx / (3 * nm * nk), idx % (3 * nm * nk));
            let (level, rest) = (rest / (nm * nk), rest % (nm * nk));
            let ki = rest % nk;
            let mut ea = vec![0.0; NUM_SAMPLE_PTS];
            for (t, c) in cv.counts.iter().enumerate() {
                let denom = (c[0] + c[1]) as f64;
                if denom > 0.0 {
                    let tp = c[0] as f64;
                    let per_term = U * (2.0 * alpha_max + 2.0 * alpha_max) / 2.0 + 3.0 * U;
                    ea[t] = (tp * per_term + sum_error(c[0] as usize, tp)) / denom + U * a[t];
                }
            }
            let eah = suffix_max(&ea);
            let o = (ci * 3 + level) * nk + ki;
            for s in 0..NUM_SAMPLE_PTS {
                aos[o * NUM_SAMPLE_PTS + s] = eah[s];
            }
            let (a11, a40) = average_errors(a, &eah);
            aos11[o] = a11;
            aos40[o] = a40;
        }
    }
    let arr =
        |shape: &[usize], v: Vec<f64>| ArrayD::from_shape_vec(IxDyn(shape), v).expect("shape");
    j.bound("ap_r11", arr(&[nc, 3, nm, nk], ap11));
    j.bound("ap_r40", arr(&[nc, 3, nm, nk], ap40));
    j.bound("num_thresholds", arr(&[nc, 3, nm, nk], vec![0.0; n_curves]));
    j.bound("precision", arr(&[nc, 3, nm, nk, NUM_SAMPLE_PTS], prec));
    j.bound("aos_r11", arr(&[nc, 3, nk], aos11));
    j.bound("aos_r40", arr(&[nc, 3, nk], aos40));
    j.bound("aos", arr(&[nc, 3, nk, NUM_SAMPLE_PTS], aos));
    j.bound("aos_computed", arr(&[1], vec![0.0]));
    let bbox = p.metrics.iter().position(|&m| m == Metric::Bbox);
    for (idx, &bad) in unstable.iter().enumerate() {
        if !bad {
            continue;
        }
        j.unstable("ap_r11", idx);
        j.unstable("ap_r40", idx);
        j.unstable("num_thresholds", idx);
        for s in 0..NUM_SAMPLE_PTS {
            j.unstable("precision", idx * NUM_SAMPLE_PTS + s);
        }
        let (ci, rest) = (idx / (3 * nm * nk), idx % (3 * nm * nk));
        let (level, rest) = (rest / (nm * nk), rest % (nm * nk));
        let (mi, ki) = (rest / nk, rest % nk);
        if Some(mi) == bbox {
            let o = (ci * 3 + level) * nk + ki;
            j.unstable("aos_r11", o);
            j.unstable("aos_r40", o);
            for s in 0..NUM_SAMPLE_PTS {
                j.unstable("aos", o * NUM_SAMPLE_PTS + s);
            }
        }
    }
    // aos_computed: the first detection's alpha against −10, on the rounded input.
    if let Some(f) = frames.iter().find(|f| !f.det.is_empty()) {
        let a = f.det[0].alpha;
        if (a != ALPHA_ABSENT) != (r32(a) != ALPHA_ABSENT) {
            j.unstable("aos_computed", 0);
            j.unstable_all("aos_r11", nc * 3 * nk);
            j.unstable_all("aos_r40", nc * 3 * nk);
            j.unstable_all("aos", nc * 3 * nk * NUM_SAMPLE_PTS);
        }
    }
    Ok(j)
}

/// `ê_i = max_{j ≥ i} e_j`.
fn suffix_max(e: &[f64]) -> Vec<f64> {
    let mut out = e.to_vec();
    for i in (0..out.len().saturating_sub(1)).rev() {
        out[i] = out[i].max(out[i + 1]);
    }
    out
}
