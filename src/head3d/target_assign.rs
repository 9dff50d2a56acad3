//! Target assignment of the 3D head — supplementary Sec. 1 ("The training targets are
//! assigned with IoU-based criteria"); spec page `spec/detection_head.md`, section
//! "Target assignment".
//!
//! For every sample `b` and class `c`, the anchors of class `c` are matched against the
//! ground-truth boxes of class `c` only (in row order `j = 0, 1, …`):
//!
//! ```text
//! IoU[a, j]   BEV IoU of anchor a and box j (paper: rotated; upstream: nearest axis-aligned)
//! m_a         = max_j IoU[a, j],   j*_a = the first j attaining it (0 if every IoU is 0)
//! g_j         = max_a IoU[a, j]
//! forced(a)   ⇔ ∃ j: g_j > 0 and IoU[a, j] = g_j            (exact equality, all ties kept)
//! label_a     = c + 1  if forced(a)
//!             = 0      else if m_a < unmatched_c
//!             = c + 1  else if m_a >= matched_c
//!             = −1     otherwise (ignored)
//! target_a    = encode(gt[j*_a], anchor_a)  for label_a > 0, else 0      (Eq. S1)
//! ```
//!
//! A forced anchor takes its own best box `j*_a`, which need not be the box that forced
//! it (upstream `axis_aligned_target_assigner.py`). With no box of class `c` in the
//! sample every class-`c` anchor is negative.
//!
//! **Evaluation.** IoUs are computed only for pairs whose BEV bounding rectangles overlap
//! (by more than [`ROTATED_PREFILTER_GAP`] for the rotated IoU; strictly for the
//! axis-aligned IoU, which is exactly 0 otherwise); every other pair has IoU 0. For each
//! box `j` in row order, anchors in flat order update `m_a` only on a strictly larger IoU,
//! which gives the first-index argmax.

pub mod cases;
pub mod f32_model;
pub mod op;

use ndarray::{Array2, Array3, ArrayView2, ArrayView3};
use serde::{Deserialize, Serialize};

use crate::box_coder::{encode_one, limit_period, BoxCoderParams};
use crate::boxes::Box3d;
use crate::iou3d::bev_overlap;
use crate::profile::Profile;
use crate::{Error, Result};

/// Upstream's union floor of `boxes_iou_normal`: `torch.clamp_min(…, min=1e-6)`
/// (`liga/utils/box_utils.py`).
pub const NEAREST_BEV_UNION_FLOOR: f64 = 1e-6;

/// Pairs whose BEV bounding rectangles are more than this far apart (metres) are given
/// rotated IoU 0 without clipping. They are disjoint by at least this gap, far above the
/// rounding of any corner (tested: the clipping returns 0 for them).
pub const ROTATED_PREFILTER_GAP: f64 = 1e-6;

/// The KITTI thresholds (supplementary Sec. 1; the same in `liga.3d-and-bev.yaml`):
/// matched 0.6 / 0.5 / 0.5, unmatched 0.45 / 0.35 / 0.35 for Car / Pedestrian / Cyclist.
pub const KITTI_MATCHED: [f64; 3] = [0.6, 0.5, 0.5];
/// See [`KITTI_MATCHED`].
pub const KITTI_UNMATCHED: [f64; 3] = [0.45, 0.35, 0.35];

/// Which BEV IoU the matching uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Matching {
    /// The rotated BEV IoU `A / (dx_a dy_a + dx_g dy_g − A)`, `A` the exact overlap of
    /// the two rotated rectangles ([`crate::iou3d::bev_overlap`]): the paper profile.
    RotatedBev,
    /// Upstream `boxes3d_nearest_bev_iou`: each box snapped to an axis-aligned rectangle
    /// (dims swapped when `|limit_period(heading, 0.5, π)| >= π/4`), IoU with union floor 1e-6.
    NearestBev,
}

/// Parameters of the assignment.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TargetAssignParams {
    /// The profile these values were taken from (provenance only).
    pub profile: Profile,
    /// Per class: `m_a >= matched` is positive.
    pub matched: Vec<f64>,
    /// Per class: `m_a < unmatched` is negative.
    pub unmatched: Vec<f64>,
    /// The IoU used for matching.
    pub matching: Matching,
    /// The box coder of the targets (Eq. S1).
    pub coder: BoxCoderParams,
}

impl TargetAssignParams {
    /// Both profiles use the KITTI thresholds; paper: rotated BEV IoU and the paper's
    /// coder; upstream: nearest axis-aligned BEV IoU and upstream's coder.
    pub fn for_profile(profile: Profile) -> Self {
        TargetAssignParams {
            profile,
            matched: KITTI_MATCHED.to_vec(),
            unmatched: KITTI_UNMATCHED.to_vec(),
            matching: match profile {
                Profile::Paper => Matching::RotatedBev,
                Profile::Upstream => Matching::NearestBev,
            },
            coder: BoxCoderParams::for_profile(profile),
        }
    }

    /// Checks every field against `n_class` classes.
    pub fn validate(&self, n_class: usize) -> Result<()> {
        self.coder.validate()?;
        for (name, v) in [("matched", &self.matched), ("unmatched", &self.unmatched)] {
            if v.len() != n_class {
                return Err(Error::param(
                    name,
                    format!(
                        "needs one threshold per anchor class ({n_class}), got {}",
                        v.len()
                    ),
                ));
            }
            for (c, &t) in v.iter().enumerate() {
                if !t.is_finite() {
                    return Err(Error::param(
                        format!("{name}[{c}]"),
                        format!("must be finite, got {t}"),
                    ));
                }
            }
        }
        for c in 0..n_class {
            if self.unmatched[c] > self.matched[c] {
                return Err(Error::param(
                    format!("unmatched[{c}]"),
                    format!(
                        "must be <= matched[{c}] = {}, got {}",
                        self.matched[c], self.unmatched[c]
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// One ground-truth box of a sample: its row in `gt_boxes`, the box and its class id.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GtBox {
    /// Row `m` in `gt_boxes[b]`.
    pub row: usize,
    /// The box.
    pub bbox: Box3d,
    /// Class id `1..=C`.
    pub class: usize,
}

/// Reads `gt_boxes` `(B, M, 7)` and `gt_classes` `(B, M)`: a row with class 0 is padding
/// and must be all zeros; any other row needs a class in `1..=n_class` and a valid box.
pub fn gt_from_tensors(
    gt_boxes: ArrayView3<f64>,
    gt_classes: ArrayView2<f64>,
    n_class: usize,
) -> Result<Vec<Vec<GtBox>>> {
    let s = gt_boxes.shape();
    if s[2] != 7 {
        return Err(Error::shape(
            "gt_boxes",
            "(B, M, 7) [x, y, z, dx, dy, dz, heading]",
            s,
        ));
    }
    if gt_classes.shape() != [s[0], s[1]] {
        return Err(Error::shape(
            "gt_classes",
            format!("(B, M) = [{}, {}], matching gt_boxes", s[0], s[1]),
            gt_classes.shape(),
        ));
    }
    crate::tensor::ensure_finite("gt_boxes", &gt_boxes)?;
    crate::tensor::ensure_finite("gt_classes", &gt_classes)?;
    let mut out = Vec::with_capacity(s[0]);
    for b in 0..s[0] {
        let mut sample = Vec::new();
        for m in 0..s[1] {
            let k = gt_classes[[b, m]];
            let mut a = [0.0; 7];
            for (i, v) in a.iter_mut().enumerate() {
                *v = gt_boxes[[b, m, i]];
            }
            if k == 0.0 {
                if a.iter().any(|&v| v != 0.0) {
                    return Err(Error::value(
                        format!("gt_classes[{b}, {m}]"),
                        "class 0 marks a padding row, but gt_boxes[b, m] is not all zeros",
                    ));
                }
                continue;
            }
            if k.fract() != 0.0 || k < 1.0 || k > n_class as f64 {
                return Err(Error::value(
                    format!("gt_classes[{b}, {m}]"),
                    format!("class id must be an integer in 1..={n_class} (0 = padding), got {k}"),
                ));
            }
            let bbox = Box3d::from_array(a);
            bbox.validate(&format!("gt_boxes[{b}, {m}]"))?;
            sample.push(GtBox {
                row: m,
                bbox,
                class: k as usize,
            });
        }
        out.push(sample);
    }
    Ok(out)
}

/// A BEV rectangle `[x1, y1, x2, y2]`.
type Rect = [f64; 4];

/// Upstream's nearest axis-aligned rectangle of a box (`boxes3d_lidar_to_aligned_bev_boxes`):
/// `r = limit_period(heading, 0.5, π)`; if `|r| < π/4` the dims are `(dx, dy)`, else
/// `(dy, dx)`; the rectangle is centre ± dims/2.
pub fn nearest_bev_rect(b: &Box3d) -> Rect {
    let r = limit_period(b.heading, 0.5, core::f64::consts::PI);
    let (d0, d1) = if r.abs() < core::f64::consts::FRAC_PI_4 {
        (b.dx, b.dy)
    } else {
        (b.dy, b.dx)
    };
    [
        b.x - d0 / 2.0,
        b.y - d1 / 2.0,
        b.x + d0 / 2.0,
        b.y + d1 / 2.0,
    ]
}

/// Upstream's `boxes_iou_normal` of two rectangles: `I / max(area_a + area_b − I, 1e-6)`,
/// `I = max(min(x2) − max(x1), 0) · max(min(y2) − max(y1), 0)`, areas from the corners.
pub fn iou_axis_aligned(a: &Rect, b: &Rect) -> f64 {
    let x_len = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let y_len = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = x_len * y_len;
    let area_a = (a[2] - a[0]) * (a[3] - a[1]);
    let area_b = (b[2] - b[0]) * (b[3] - b[1]);
    inter / (area_a + area_b - inter).max(NEAREST_BEV_UNION_FLOOR)
}

/// The rotated BEV IoU `A / (dx_a dy_a + dx_b dy_b − A)` with `A = bev_overlap(a, b)`.
pub fn iou_rotated_bev(a: &Box3d, b: &Box3d) -> f64 {
    let area = bev_overlap(a, b);
    if area == 0.0 {
        return 0.0;
    }
    (area / (a.dx * a.dy + b.dx * b.dy - area)).min(1.0)
}

/// The BEV bounding rectangle of a box's corners.
fn bounding_rect(b: &Box3d) -> Rect {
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

/// The BEV IoU of `matching` for one anchor–box pair (no prefilter).
pub fn match_iou(matching: Matching, anchor: &Box3d, gt: &Box3d) -> f64 {
    match matching {
        Matching::RotatedBev => iou_rotated_bev(anchor, gt),
        Matching::NearestBev => iou_axis_aligned(&nearest_bev_rect(anchor), &nearest_bev_rect(gt)),
    }
}

/// The assignment of a batch.
#[derive(Clone, Debug, PartialEq)]
pub struct Assignment {
    /// `(B, A)`: −1 ignored, 0 negative, `1..=C` the class.
    pub labels: Array2<f64>,
    /// `(B, A)`: the row of `gt_boxes[b]` of `j*_a` for positive anchors, −1 elsewhere.
    pub gt_index: Array2<f64>,
    /// `(B, A, 7)`: `encode(gt[j*_a], anchor_a)` for positives, 0 elsewhere.
    pub box_targets: Array3<f64>,
    /// `(B, A)`: `m_a`, the anchor's best IoU with a box of its class (0 if none).
    pub max_iou: Array2<f64>,
    /// `(B, A)`: 1 where the anchor is a forced match, else 0.
    pub forced: Array2<f64>,
}

/// The matching of one class in one sample: anchors `class_anchors` (flat indices into
/// `anchors`), boxes `gts` (row order).
struct ClassMatch {
    /// Per class anchor (same order as `class_anchors`): `m_a`, `j*_a`, forced.
    best: Vec<f64>,
    arg: Vec<usize>,
    forced: Vec<bool>,
}

fn match_class(
    matching: Matching,
    anchors: &[Box3d],
    anchor_rects: &[Rect],
    class_anchors: &[usize],
    gts: &[&GtBox],
) -> ClassMatch {
    let n = class_anchors.len();
    // Every pair with a possibly non-zero IoU: (position in class_anchors, j, IoU), in
    // box-major order.
    let mut pairs: Vec<(usize, usize, f64)> = Vec::new();
    for (j, gt) in gts.iter().enumerate() {
        let (gr, gap) = match matching {
            Matching::RotatedBev => (bounding_rect(&gt.bbox), ROTATED_PREFILTER_GAP),
            Matching::NearestBev => (nearest_bev_rect(&gt.bbox), 0.0),
        };
        for (i, &a) in class_anchors.iter().enumerate() {
            let ar = &anchor_rects[a];
            // Strict overlap (beyond `gap`) of the bounding rectangles.
            if ar[2] + gap <= gr[0]
                || gr[2] + gap <= ar[0]
                || ar[3] + gap <= gr[1]
                || gr[3] + gap <= ar[1]
            {
                continue;
            }
            let iou = match matching {
                Matching::RotatedBev => iou_rotated_bev(&anchors[a], &gt.bbox),
                Matching::NearestBev => iou_axis_aligned(ar, &gr),
            };
            pairs.push((i, j, iou));
        }
    }
    if matching == Matching::RotatedBev {
        equalise_certified_ties(anchors, class_anchors, gts, &mut pairs);
    }
    let mut best = vec![0.0; n];
    let mut arg = vec![0usize; n];
    let mut g = vec![0.0f64; gts.len()];
    for &(i, j, iou) in &pairs {
        if iou > best[i] {
            best[i] = iou;
            arg[i] = j;
        }
        if iou > g[j] {
            g[j] = iou;
        }
    }
    let mut forced = vec![false; n];
    for &(i, j, iou) in &pairs {
        if g[j] > 0.0 && iou == g[j] {
            forced[i] = true;
        }
    }
    ClassMatch { best, arg, forced }
}

/// Relative window below a box's best rotated IoU in which other anchors are tested for
/// an exact tie ([`certified_same_overlap`]). It only bounds the work: a tie is taken
/// from the certificate, never from the window.
pub const TIE_WINDOW: f64 = 1e-9;

/// Paper profile: the IoUs of two anchors with one box that are equal mathematically
/// (certified by [`certified_same_overlap`]) are given the same bits, the larger of the
/// two computed values, so both anchors are forced (the exact verdict) however the
/// clipping rounded each of them.
fn equalise_certified_ties(
    anchors: &[Box3d],
    class_anchors: &[usize],
    gts: &[&GtBox],
    pairs: &mut [(usize, usize, f64)],
) {
    for (j, gt) in gts.iter().enumerate() {
        let g = pairs
            .iter()
            .filter(|p| p.1 == j)
            .fold(0.0f64, |m, p| m.max(p.2));
        if g == 0.0 {
            continue;
        }
        let near: Vec<usize> = (0..pairs.len())
            .filter(|&k| pairs[k].1 == j && pairs[k].2 >= g * (1.0 - TIE_WINDOW))
            .collect();
        if near.len() < 2 {
            continue;
        }
        // Join every anchor near the best with the anchors it provably ties with; each
        // joined group takes its largest computed value (repeat until nothing changes:
        // ties are transitive).
        loop {
            let mut changed = false;
            for x in 0..near.len() {
                for y in 0..near.len() {
                    let (kx, ky) = (near[x], near[y]);
                    if pairs[kx].2 > pairs[ky].2
                        && certified_same_overlap(
                            &anchors[class_anchors[pairs[kx].0]],
                            &anchors[class_anchors[pairs[ky].0]],
                            &gt.bbox,
                        )
                    {
                        pairs[ky].2 = pairs[kx].2;
                        changed = true;
                    }
                }
            }
            if !changed {
                break;
            }
        }
    }
}

/// True only if the BEV overlaps of box `g` with anchors `a1` and `a2` are provably the
/// same set (hence the same area and, the anchors having equal sizes, the same IoU): both
/// anchors have heading exactly 0 and the same `dx`, `dy`; they lie in one row (equal
/// `y`) and `g`'s x-extent lies inside both anchors' common x-range, or in one column
/// (equal `x`) and `g`'s y-extent lies inside their common y-range. Then `g ∩ a1 =
/// g ∩ a2 = g ∩ strip`, the strip bounded by the two shared edges. The containment is
/// read from an f64 evaluation of its margins only when they exceed a forward error bound
/// (`8u` of the magnitudes: the extent `|dx/2 cos h| + |dy/2 sin h|` with the true
/// cosine and sine, and a sum of four terms); a closer call returns false, and the tie is
/// left to the computed values (and flagged `f64_unstable`).
pub fn certified_same_overlap(a1: &Box3d, a2: &Box3d, g: &Box3d) -> bool {
    if a1.heading != 0.0 || a2.heading != 0.0 || a1.dx != a2.dx || a1.dy != a2.dy {
        return false;
    }
    let (c, s) = (g.heading.cos().abs(), g.heading.sin().abs());
    let u = f64::EPSILON / 2.0;
    let inside = |centre: f64, extent: f64, lo_anchor: f64, hi_anchor: f64, half: f64| {
        // Common range [hi_anchor − half, lo_anchor + half] of anchors at lo < hi.
        let m1 = (centre - hi_anchor) + half - extent;
        let m2 = (lo_anchor - centre) + half - extent;
        let bound = |anchor: f64| 8.0 * u * (centre.abs() + anchor.abs() + half + 2.0 * extent);
        m1 > bound(hi_anchor) + f64::MIN_POSITIVE && m2 > bound(lo_anchor) + f64::MIN_POSITIVE
    };
    if a1.y == a2.y {
        let extent = g.dx / 2.0 * c + g.dy / 2.0 * s;
        let (lo, hi) = (a1.x.min(a2.x), a1.x.max(a2.x));
        inside(g.x, extent, lo, hi, a1.dx / 2.0)
    } else if a1.x == a2.x {
        let extent = g.dx / 2.0 * s + g.dy / 2.0 * c;
        let (lo, hi) = (a1.y.min(a2.y), a1.y.max(a2.y));
        inside(g.y, extent, lo, hi, a1.dy / 2.0)
    } else {
        false
    }
}

/// Assigns labels and targets to `anchors` (flat order, `n_class` classes × `n_rot`
/// rotations per cell) for every sample of `gt`.
///
/// ```
/// use liga_ref::boxes::Box3d;
/// use liga_ref::head3d::target_assign::{assign, GtBox, TargetAssignParams};
/// use liga_ref::profile::Profile;
/// let p = TargetAssignParams::for_profile(Profile::Upstream);
/// // One cell, three classes, one rotation: a car anchor and a car exactly on it.
/// let car = Box3d::from_array([10.0, 0.0, -1.0, 3.9, 1.6, 1.56, 0.0]);
/// let ped = Box3d::from_array([10.0, 0.0, 0.265, 0.8, 0.6, 1.73, 0.0]);
/// let out = assign(&p, &[car, ped, ped], 3, 1, &[vec![GtBox { row: 0, bbox: car, class: 1 }]]).unwrap();
/// assert_eq!(out.labels.row(0).to_vec(), vec![1.0, 0.0, 0.0]);
/// assert_eq!(out.max_iou[[0, 0]], 1.0);
/// ```
pub fn assign(
    params: &TargetAssignParams,
    anchors: &[Box3d],
    n_class: usize,
    n_rot: usize,
    gt: &[Vec<GtBox>],
) -> Result<Assignment> {
    params.validate(n_class)?;
    let n_a = anchors.len();
    if n_class == 0 || n_rot == 0 || n_a % (n_class * n_rot) != 0 {
        return Err(Error::shape(
            "anchors",
            "(n_y, n_x, C, R, 7) with C, R >= 1",
            &[n_a, n_class, n_rot],
        ));
    }
    let n_b = gt.len();
    let mut out = Assignment {
        labels: Array2::zeros((n_b, n_a)),
        gt_index: Array2::from_elem((n_b, n_a), -1.0),
        box_targets: Array3::zeros((n_b, n_a, 7)),
        max_iou: Array2::zeros((n_b, n_a)),
        forced: Array2::zeros((n_b, n_a)),
    };
    let anchor_rects: Vec<Rect> = anchors
        .iter()
        .map(|a| match params.matching {
            Matching::RotatedBev => bounding_rect(a),
            Matching::NearestBev => nearest_bev_rect(a),
        })
        .collect();
    let class_of = |a: usize| (a / n_rot) % n_class;
    let per_class: Vec<Vec<usize>> = (0..n_class)
        .map(|c| (0..n_a).filter(|&a| class_of(a) == c).collect())
        .collect();
    for (b, sample) in gt.iter().enumerate() {
        for (c, class_anchors) in per_class.iter().enumerate() {
            let gts: Vec<&GtBox> = sample.iter().filter(|g| g.class == c + 1).collect();
            if gts.is_empty() {
                continue; // every class-c anchor stays negative (label 0, max IoU 0)
            }
            let m = match_class(params.matching, anchors, &anchor_rects, class_anchors, &gts);
            let (matched, unmatched) = (params.matched[c], params.unmatched[c]);
            for (i, &a) in class_anchors.iter().enumerate() {
                out.max_iou[[b, a]] = m.best[i];
                let label = if m.forced[i] {
                    (c + 1) as f64
                } else if m.best[i] < unmatched {
                    0.0
                } else if m.best[i] >= matched {
                    (c + 1) as f64
                } else {
                    -1.0
                };
                out.labels[[b, a]] = label;
                out.forced[[b, a]] = if m.forced[i] { 1.0 } else { 0.0 };
                if label > 0.0 {
                    let g = gts[m.arg[i]];
                    out.gt_index[[b, a]] = g.row as f64;
                    let t = encode_one(&params.coder, &g.bbox, &anchors[a]);
                    for (k, v) in t.into_iter().enumerate() {
                        out.box_targets[[b, a, k]] = v;
                    }
                }
            }
        }
    }
    Ok(out)
}
