//! The float32 error model of the target assignment (`spec/detection_head.md`, "Float32
//! error model", target assignment): the float32 error of every BEV IoU, the decisions
//! float32 can flip (a forced match at a tie, a label at its threshold, the best box at
//! a tie, the dims swap of the nearest-BEV snap, the wrap of the heading code) and the
//! error of the encoded targets.
//!
//! **IoUs.** For a pair (anchor, box) the candidate rounds both boxes to float32 and
//! computes the BEV IoU in float32. The rotated BEV IoU (paper profile) takes the
//! model of the rotated IoU (`spec/iou3d.md`, [`bev_iou_error`]: the overlap bound
//! `δ · perimeter(a ∩ b)` plus the shoelace sum, the rectangles' areas, the quotient)
//! with the rounded boxes' parameter errors `u |p_k|`, the same model the NMS uses; the
//! nearest-BEV IoU (upstream) is modelled term by term on its axis-aligned rectangles
//! (`nearest_bev_error`), and where the snap `|r| < π/4` of a box is within `SAFETY`
//! times its float32 error, the jump to the other choice of dims is added (divided by
//! `SAFETY`, so the allowance and every decision below cover both choices). Pairs whose
//! bounding rectangles are within [`PAIR_GAP`] are evaluated (every other pair is 0 in
//! float32 too).
//!
//! **Decisions** (margin against `SAFETY ·` the errors involved; thresholds are rounded
//! to float32 too, `u · threshold`):
//! - forced: the anchors of box `j` within `SAFETY (err(IoU[a, j]) + err(g_j))` of its
//!   best `g_j`; if there are two or more (a tie, exact or nearly), or `g_j` itself is
//!   within `SAFETY · err(g_j)` of 0, each such anchor's forced flag may flip, unless it
//!   is stably forced by another box. Exempt: its `forced`, `labels`, `gt_index`,
//!   `box_targets`.
//! - label (not stably forced): `|m_a − matched_c| <= SAFETY (err(m_a) + u matched_c)`
//!   exempts `labels`, `gt_index`, `box_targets`; the same at `unmatched_c` exempts `labels`.
//! - best box: another box within `SAFETY (err(IoU[a, j*]) + err(IoU[a, j]))` of `m_a`
//!   exempts `gt_index` and `box_targets` of an anchor that is or may be positive.
//! - heading code wrap (`wrap_angle`): `r = θ_g − θ_a` within `SAFETY` times its
//!   float32 error of `π (mod 2π)` (the encoder's test) exempts `box_targets[.., 6]`.
//!
//! **Values.** `max_iou`: `max err(IoU[a, j])` over the boxes within the error of the best
//! (the max is continuous). `labels`, `gt_index`, `forced`: exact (0). `box_targets` of a
//! positive: the encoder's bound, [`encoded_code_errors`] (`spec/box_coder.md`, "Float32
//! error model", the same bound `box-encode` states for its `codes`), which also decides
//! the heading code's wrap; 0 elsewhere.
//!
//! **Arithmetic.** [`judge`] is [`judge_in`] with [`Arithmetic::F32`]. With
//! [`Arithmetic::F64`] (`u = 2⁻⁵³`, inputs and thresholds exact) the same model gives
//! the case's `f64_unstable`: the shared bounds take the arithmetic
//! ([`bev_iou_error_in`] with the input errors [`rounding_errors_in`], 0 in f64;
//! [`encoded_code_errors_in`]; the nearest-BEV bound here likewise: every operation by
//! `u`, the inputs' own rounding only in float32), a pair whose IoU is exact in f64
//! ([`exact_in_f64`]) has error 0, and a tie of values of error 0, or of nearest-BEV
//! IoUs built from the same numbers, is stable.
//!
//! [`bev_iou_error`]: crate::iou3d::f32_model::bev_iou_error
//! [`encoded_code_errors`]: crate::box_coder::f32_model::encoded_code_errors

use std::collections::BTreeSet;

use ndarray::{ArrayD, IxDyn};

use crate::box_coder::f32_model::encoded_code_errors_in;
use crate::box_coder::limit_period;
use crate::boxes::Box3d;
use crate::float32::{Arithmetic, F32Judgement, SAFETY};
use crate::head3d::target_assign::{
    iou_axis_aligned, match_iou, nearest_bev_rect, Assignment, GtBox, Matching, TargetAssignParams,
    NEAREST_BEV_UNION_FLOOR,
};
use crate::iou3d::f32_model::{bev_iou_error_in, rounding_errors_in};
use crate::iou3d::Iou3dParams;

const PI: f64 = core::f64::consts::PI;

/// Pairs whose BEV bounding rectangles are farther apart than this (metres) are disjoint
/// in float32 too (float32 moves a corner by about 1e-5 m at 100 m); nearer pairs are
/// evaluated, touching ones included.
pub const PAIR_GAP: f64 = 1e-3;

fn bounding_rect(b: &Box3d) -> [f64; 4] {
    let c = b.bev_corners();
    let mut r = [c[0][0], c[0][1], c[0][0], c[0][1]];
    for p in &c[1..] {
        r[0] = r[0].min(p[0]);
        r[1] = r[1].min(p[1]);
        r[2] = r[2].max(p[0]);
        r[3] = r[3].max(p[1]);
    }
    r
}

/// `a + b` if it is exact in f64 (Knuth's two-sum error is 0).
fn exact_add(a: f64, b: f64) -> Option<f64> {
    let s = a + b;
    let bb = s - a;
    let err = (a - (s - bb)) + (b - bb);
    (err == 0.0 && s.is_finite()).then_some(s)
}

/// `a · b` if it is exact in f64 (the fused residual is 0).
fn exact_mul(a: f64, b: f64) -> Option<f64> {
    let p = a * b;
    (a.mul_add(b, -p) == 0.0 && p.is_finite()).then_some(p)
}

/// Whether every straightforward f64 evaluation of this pair's BEV IoU computes it as the
/// correctly rounded quotient of an exact intersection and an exact union, so that two
/// mathematically equal IoUs get the same bits and a threshold equality is reproduced:
/// both BEV rectangles are axis-aligned for certain (rotated IoU: both headings exactly
/// 0; nearest BEV: the snap is at least `1e-9` rad from its `π/4` switch), and every
/// corner `c ± d/2`, every corner offset from either centre, both interval lengths, the
/// intersection, both areas and the union are exact f64 operations. This holds for the
/// dyadic golden cases, not for random scenes.
pub fn exact_in_f64(matching: Matching, a: &Box3d, g: &Box3d) -> bool {
    exact_in(false, matching, a, g).is_some()
}

/// [`exact_in_f64`] for float32: the same exact operations, and besides every input,
/// corner, offset, length, area and the union representable in float32 (so the float32
/// operation, correctly rounded, gives the exact value too), a rotated-BEV heading
/// exactly 0, and a nearest-BEV snap at least `1e-3` rad from its `π/4` switch (far
/// beyond float32's error in reducing the heading). Dyadic scenes with small integers
/// of quarter metres, as the planted-bug traces use, are exact in float32.
pub fn exact_in_f32(matching: Matching, a: &Box3d, g: &Box3d) -> bool {
    exact_in(true, matching, a, g).is_some()
}

/// The exact intersection and union of the pair when [`exact_in_f64`] (`in_f32`: false)
/// or [`exact_in_f32`] (true) holds.
fn exact_in(in_f32: bool, matching: Matching, a: &Box3d, g: &Box3d) -> Option<(f64, f64)> {
    let fits = |v: f64| !in_f32 || (v as f32) as f64 == v;
    let exact_add = |x: f64, y: f64| exact_add(x, y).filter(|&s| fits(s));
    let exact_mul = |x: f64, y: f64| exact_mul(x, y).filter(|&p| fits(p));
    let snap_margin = if in_f32 { 1e-3 } else { 1e-9 };
    let rect = |b: &Box3d| -> Option<[f64; 4]> {
        if ![b.x, b.y, b.dx, b.dy].into_iter().all(fits) {
            return None;
        }
        let (d0, d1) = match matching {
            Matching::RotatedBev => {
                if b.heading != 0.0 {
                    return None;
                }
                (b.dx, b.dy)
            }
            Matching::NearestBev => {
                let r = limit_period(b.heading, 0.5, core::f64::consts::PI).abs();
                if (r - core::f64::consts::FRAC_PI_4).abs() <= snap_margin {
                    return None;
                }
                if r < core::f64::consts::FRAC_PI_4 {
                    (b.dx, b.dy)
                } else {
                    (b.dy, b.dx)
                }
            }
        };
        let (h0, h1) = (d0 / 2.0, d1 / 2.0);
        if h0 * 2.0 != d0 || h1 * 2.0 != d1 {
            return None;
        }
        Some([
            exact_add(b.x, -h0)?,
            exact_add(b.y, -h1)?,
            exact_add(b.x, h0)?,
            exact_add(b.y, h1)?,
        ])
    };
    let check = || -> Option<(f64, f64)> {
        let (ra, rg) = (rect(a)?, rect(g)?);
        // Offsets of every corner from either centre (clipping in a box's own frame).
        for (r, c) in [(&ra, g), (&rg, a)] {
            for k in 0..4 {
                exact_add(r[k], -(if k % 2 == 0 { c.x } else { c.y }))?;
            }
        }
        exact_add(g.x, -a.x)?;
        exact_add(g.y, -a.y)?;
        let xl = exact_add(ra[2].min(rg[2]), -ra[0].max(rg[0]))?.max(0.0);
        let yl = exact_add(ra[3].min(rg[3]), -ra[1].max(rg[1]))?.max(0.0);
        let inter = exact_mul(xl, yl)?;
        let area_a = exact_mul(exact_add(ra[2], -ra[0])?, exact_add(ra[3], -ra[1])?)?;
        let area_g = exact_mul(exact_add(rg[2], -rg[0])?, exact_add(rg[3], -rg[1])?)?;
        exact_mul(a.dx, a.dy)?;
        exact_mul(g.dx, g.dy)?;
        let union = exact_add(exact_add(area_a, area_g)?, -inter)?;
        Some((inter, union))
    };
    check()
}

/// The numbers upstream's `boxes_iou_normal` builds the nearest-BEV IoU of a pair from:
/// the intersection's four edges (`min`/`max` of corners, each corner `fl(c ± d/2)`) and
/// the anchor's corner-difference sides (the box's are common to every anchor it is
/// paired with). Two pairs with the same numbers get the same IoU bits in any evaluation
/// order of that formula.
fn nearest_operands(a: &Box3d, g: &Box3d) -> [u64; 6] {
    let (ra, rg) = (nearest_bev_rect(a), nearest_bev_rect(g));
    [
        ra[2].min(rg[2]),
        ra[0].max(rg[0]),
        ra[3].min(rg[3]),
        ra[1].max(rg[1]),
        ra[2] - ra[0],
        ra[3] - ra[1],
    ]
    .map(f64::to_bits)
}

/// The float32 error of a limit-period result `r = v − floor(v/P + ½) P` and of its
/// comparison with `π/4`, for the heading `v` of a rounded box: `u (|v| + |r| + 2P (|k|
/// + 1))`, `k` the floor.
fn snap_margin_and_error(arith: Arithmetic, heading: f64) -> (f64, f64) {
    let u = arith.u;
    let k = libm::floor(heading / PI + 0.5);
    let r = limit_period(heading, 0.5, PI);
    // The heading's own rounding (0 in f64), then the operations'.
    let e_r = arith.input(heading) + u * r.abs() + u * (2.0 * PI * (k.abs() + 1.0)) + u * PI / 4.0;
    ((r.abs() - PI / 4.0).abs(), e_r)
}

/// The nearest-BEV rectangle of `b` with the snap's other choice of dims (the snap
/// depends on the heading only, so swapping the box's dims swaps the rectangle's).
fn other_snap(b: &Box3d) -> [f64; 4] {
    nearest_bev_rect(&Box3d {
        dx: b.dy,
        dy: b.dx,
        ..*b
    })
}

/// The float32 error of upstream's nearest-BEV IoU of two rounded boxes: edges
/// `x ± d/2` err by `u (|x| + d/2 + |x ± d/2|)`; an overlap length `min − max` by the
/// larger error of each side plus `u |len|` (the clamp at 0 is continuous); the
/// intersection and the areas by the product rule plus `u`; the union `err(A_a) +
/// err(A_b) + err(I) + 2u (A_a + A_b + I)`, the floor exact; the IoU `err(I)/D + IoU
/// err(D)/D + u IoU`. The snap (`|r| < π/4`) is a decision whose value jumps: where the
/// margin `||r| − π/4|` of a box is within `SAFETY` times its error, the jump to the IoU
/// with that box's dims swapped is added, divided by `SAFETY` (so the allowance and the
/// decisions downstream cover both choices).
fn nearest_bev_error(arith: Arithmetic, a: &Box3d, g: &Box3d, iou: f64) -> f64 {
    let u = arith.u;
    let edges = |b: &Box3d| {
        let r = nearest_bev_rect(b);
        let (hx, hy) = ((r[2] - r[0]) / 2.0, (r[3] - r[1]) / 2.0);
        // The centre's and the half-dim's own rounding (0 in f64).
        let ex = arith.input(b.x) + arith.input(hx);
        let ey = arith.input(b.y) + arith.input(hy);
        (
            r,
            [
                ex + u * r[0].abs(),
                ey + u * r[1].abs(),
                ex + u * r[2].abs(),
                ey + u * r[3].abs(),
            ],
        )
    };
    let ((ra, ea), (rg, eg)) = (edges(a), edges(g));
    let raw_x = ra[2].min(rg[2]) - ra[0].max(rg[0]);
    let raw_y = ra[3].min(rg[3]) - ra[1].max(rg[1]);
    let e_x = ea[2].max(eg[2]) + ea[0].max(eg[0]) + u * raw_x.abs();
    let e_y = ea[3].max(eg[3]) + ea[1].max(eg[1]) + u * raw_y.abs();
    let (lx, ly) = (raw_x.max(0.0), raw_y.max(0.0));
    let inter = lx * ly;
    // Near contact a float32 length may be positive where the f64 one is clamped to 0:
    // the product then errs by e_x · e_y at most (second order, kept: it is the whole
    // intersection there).
    let e_i = e_x * ly + lx * e_y + e_x * e_y + u * inter;
    let area = |r: &[f64; 4], e: &[f64; 4]| {
        let (w, h) = (r[2] - r[0], r[3] - r[1]);
        let (e_w, e_h) = (e[0] + e[2] + u * w, e[1] + e[3] + u * h);
        (w * h, e_w * h + w * e_h + u * w * h)
    };
    let ((aa, e_aa), (ag, e_ag)) = (area(&ra, &ea), area(&rg, &eg));
    let union = aa + ag - inter;
    let e_u = e_aa + e_ag + e_i + 2.0 * u * (aa + ag + inter);
    let (den, e_den) = if union < NEAREST_BEV_UNION_FLOOR {
        (
            NEAREST_BEV_UNION_FLOOR,
            arith.input(NEAREST_BEV_UNION_FLOOR),
        )
    } else {
        (union, e_u)
    };
    let mut err = e_i / den + iou * e_den / den + u * iou;
    for (side, b) in [a, g].into_iter().enumerate() {
        let (margin, e_r) = snap_margin_and_error(arith, b.heading);
        if margin <= SAFETY * e_r {
            let alt = if side == 0 {
                iou_axis_aligned(&other_snap(a), &rg)
            } else {
                iou_axis_aligned(&ra, &other_snap(g))
            };
            err += (alt - iou).abs() / SAFETY;
        }
    }
    err
}

/// The IoU of a pair and its error in the arithmetic `arith`: for the rotated BEV IoU the
/// model of the rotated IoU ([`bev_iou_error_in`], `spec/iou3d.md`) with the boxes' input
/// errors (`u |p_k|` when rounded, 0 in f64); for the nearest-BEV IoU
/// `nearest_bev_error`. A pair whose intersection and union every straightforward
/// evaluation computes exactly ([`exact_in_f64`], [`exact_in_f32`]) has error 0 in f64
/// (the quotient is the oracle's own correctly rounded one) and `u · IoU` in float32 (one
/// rounding of the quotient), and carries its exact `(intersection, union)` as a key:
/// pairs with the same key get the same bits in either arithmetic, so a tie among them is
/// stable.
fn iou_and_error(
    arith: Arithmetic,
    p: &TargetAssignParams,
    a: &Box3d,
    g: &Box3d,
) -> (f64, f64, Option<(u64, u64)>) {
    let iou = match_iou(p.matching, a, g);
    if let Some((inter, union)) = exact_in(arith.rounds_inputs, p.matching, a, g) {
        let key = Some((inter.to_bits(), union.to_bits()));
        return if arith.rounds_inputs {
            (iou, arith.u * iou, key)
        } else {
            (iou, 0.0, key)
        };
    }
    let err = match p.matching {
        Matching::RotatedBev => {
            let params = Iou3dParams {
                profile: p.profile,
                union_floor: 0.0,
            };
            let (ea, eg) = (rounding_errors_in(arith, a), rounding_errors_in(arith, g));
            bev_iou_error_in(arith, &params, a, g, &ea, &eg, iou)
        }
        Matching::NearestBev => nearest_bev_error(arith, a, g, iou),
    };
    (iou, err, None)
}

/// Whether every pair has a key (it is exact, [`iou_and_error`]) and all keys are one:
/// the pairs' IoUs then have the same bits in either arithmetic.
fn one_key<'a>(mut keys: impl Iterator<Item = Option<&'a (u64, u64)>>) -> bool {
    match keys.next() {
        Some(Some(first)) => keys.all(|k| k == Some(first)),
        _ => false,
    }
}

/// The float32 judgement of one case: `anchors` in flat order (`n_class` classes,
/// `n_rot` rotations per cell), the samples' boxes `gt`, and the oracle's assignment.
pub fn judge(
    p: &TargetAssignParams,
    anchors: &[Box3d],
    n_class: usize,
    n_rot: usize,
    gt: &[Vec<GtBox>],
    out: &Assignment,
) -> F32Judgement {
    judge_in(Arithmetic::F32, p, anchors, n_class, n_rot, gt, out)
}

/// [`judge`] for the arithmetic `ar`: with [`Arithmetic::F64`] (`u = 2⁻⁵³`, inputs and
/// thresholds exact) its unstable elements are the case's `f64_unstable`. In f64 a pair
/// whose IoU every straightforward evaluation computes exactly ([`exact_in_f64`]) has
/// error 0, and a decision between values of error 0 is stable, ties and equalities
/// included: that is what lets the dyadic golden cases test the tie rules.
pub fn judge_in(
    arith: Arithmetic,
    p: &TargetAssignParams,
    anchors: &[Box3d],
    n_class: usize,
    n_rot: usize,
    gt: &[Vec<GtBox>],
    out: &Assignment,
) -> F32Judgement {
    let (n_b, n_a) = (gt.len(), anchors.len());
    let mut j = F32Judgement::new();
    let mut max_iou_bound = ArrayD::<f64>::zeros(IxDyn(&[n_b, n_a]));
    let mut target_bound = ArrayD::<f64>::zeros(IxDyn(&[n_b, n_a, 7]));
    let rects: Vec<[f64; 4]> = anchors.iter().map(bounding_rect).collect();
    let class_of = |a: usize| (a / n_rot) % n_class;
    for (b, sample) in gt.iter().enumerate() {
        for c in 0..n_class {
            let gts: Vec<&GtBox> = sample.iter().filter(|g| g.class == c + 1).collect();
            if gts.is_empty() {
                continue;
            }
            let class_anchors: Vec<usize> = (0..n_a).filter(|&a| class_of(a) == c).collect();
            // IoU and error of every pair near enough to overlap in float32.
            // pairs[j] = (anchor, IoU, err); keys[(j, anchor)]: the exact pair's key.
            let mut pairs: Vec<Vec<(usize, f64, f64)>> = vec![Vec::new(); gts.len()];
            let mut keys: std::collections::BTreeMap<(usize, usize), (u64, u64)> =
                std::collections::BTreeMap::new();
            for (jj, g) in gts.iter().enumerate() {
                let gr = bounding_rect(&g.bbox);
                for &a in &class_anchors {
                    let ar = &rects[a];
                    if ar[2] + PAIR_GAP < gr[0]
                        || gr[2] + PAIR_GAP < ar[0]
                        || ar[3] + PAIR_GAP < gr[1]
                        || gr[3] + PAIR_GAP < ar[1]
                    {
                        continue;
                    }
                    let (iou, err, key) = iou_and_error(arith, p, &anchors[a], &g.bbox);
                    pairs[jj].push((a, iou, err));
                    if let Some(key) = key {
                        keys.insert((jj, a), key);
                    }
                }
            }
            // Per anchor: its pairs' (j, IoU, err).
            let mut by_anchor: std::collections::BTreeMap<usize, Vec<(usize, f64, f64)>> =
                std::collections::BTreeMap::new();
            for (jj, list) in pairs.iter().enumerate() {
                for &(a, iou, err) in list {
                    by_anchor.entry(a).or_default().push((jj, iou, err));
                }
            }
            // Forced decisions, per box.
            let mut stably_forced = BTreeSet::new();
            let mut maybe_forced = BTreeSet::new();
            for (jj, list) in pairs.iter().enumerate() {
                let g_j = list.iter().fold(0.0f64, |m, v| m.max(v.1));
                // With g_j = 0, float32 may see any of the pairs overlap a little.
                let e_best = list
                    .iter()
                    .filter(|v| v.1 == g_j || g_j == 0.0)
                    .fold(0.0f64, |m, v| m.max(v.2));
                if g_j == 0.0 && e_best == 0.0 {
                    continue; // IoU exactly 0 in float32 too: the box forces nothing
                }
                let near: Vec<usize> = list
                    .iter()
                    .filter(|v| g_j - v.1 <= SAFETY * (v.2 + e_best))
                    .map(|v| v.0)
                    .collect();
                // A tie between values of error 0 (exact in f64) is stable: all are forced.
                // So is, in f64, a tie of nearest-BEV IoUs evaluated from the same numbers
                // (the same operands give the same bits in any evaluation order).
                let same_operands = !arith.rounds_inputs
                    && p.matching == Matching::NearestBev
                    && near.windows(2).all(|w| {
                        nearest_operands(&anchors[w[0]], &gts[jj].bbox)
                            == nearest_operands(&anchors[w[1]], &gts[jj].bbox)
                    });
                // So is a tie of exact pairs with one exact intersection and union (the
                // same bits in float32 too).
                let same_key = one_key(near.iter().map(|&a| keys.get(&(jj, a))));
                let exact_tie = same_operands
                    || same_key
                    || list
                        .iter()
                        .filter(|v| near.contains(&v.0))
                        .all(|v| v.2 == 0.0);
                if (near.len() == 1 || exact_tie) && g_j > SAFETY * e_best {
                    stably_forced.extend(near);
                } else {
                    maybe_forced.extend(near);
                }
            }
            let (matched, unmatched) = (p.matched[c], p.unmatched[c]);
            for &a in &class_anchors {
                let list = by_anchor.get(&a).cloned().unwrap_or_default();
                let m = out.max_iou[[b, a]];
                let e_best = list
                    .iter()
                    .filter(|v| v.1 == m)
                    .fold(0.0f64, |x, v| x.max(v.2));
                let near: Vec<&(usize, f64, f64)> = list
                    .iter()
                    .filter(|v| m - v.1 <= SAFETY * (v.2 + e_best))
                    .collect();
                let e_m = near.iter().fold(e_best, |x, v| x.max(v.2));
                max_iou_bound[[b, a]] = e_m;
                let forced_unstable = maybe_forced.contains(&a) && !stably_forced.contains(&a);
                let stably = stably_forced.contains(&a);
                // Thresholds are rounded too in float32 (`u · threshold`), not in f64; a
                // comparison of values of error 0 is stable, equality included.
                let (e_mt, e_ut) = (e_m + arith.input(matched), e_m + arith.input(unmatched));
                let at_matched = !stably && e_mt > 0.0 && (m - matched).abs() <= SAFETY * e_mt;
                let at_unmatched = !stably && e_ut > 0.0 && (m - unmatched).abs() <= SAFETY * e_ut;
                let label = out.labels[[b, a]];
                let may_be_positive = label > 0.0 || forced_unstable || at_matched;
                // Boxes tied for the best with one exact intersection and union give
                // the same bits in either arithmetic: the first-index rule is reproduced.
                let same_key = one_key(near.iter().map(|v| keys.get(&(v.0, a))));
                let argmax_tie = near.len() >= 2 && e_m > 0.0 && !same_key;
                let flat = b * n_a + a;
                if forced_unstable {
                    j.unstable("forced", flat);
                }
                if forced_unstable || at_matched || at_unmatched {
                    j.unstable("labels", flat);
                }
                if forced_unstable || at_matched || (argmax_tie && may_be_positive) {
                    j.unstable("gt_index", flat);
                    for k in 0..7 {
                        j.unstable("box_targets", flat * 7 + k);
                    }
                }
                if label > 0.0 {
                    // The oracle's own best box (the first attaining m_a).
                    let row = out.gt_index[[b, a]] as usize;
                    let g = gts.iter().find(|x| x.row == row).expect("a matched row");
                    let (e, wrap) = encoded_code_errors_in(arith, &p.coder, &g.bbox, &anchors[a]);
                    for k in 0..7 {
                        target_bound[[b, a, k]] = e[k];
                    }
                    if wrap {
                        j.unstable("box_targets", flat * 7 + 6);
                    }
                }
            }
        }
    }
    j.bound_uniform("labels", 0.0);
    j.bound_uniform("gt_index", 0.0);
    j.bound_uniform("forced", 0.0);
    j.bound("max_iou", max_iou_bound);
    j.bound("box_targets", target_bound);
    j
}
