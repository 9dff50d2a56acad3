//! ATSS assignment around the re-projected 3D centres — paper Sec. 3.3: "For each
//! ground-truth bounding box g, we select k candidate anchors from each scale if their
//! centers are closest to the re-projected 3D object centers, instead of 2D bounding box
//! centers as in ATSS. The candidate anchors are then filtered by the dynamic IoU
//! threshold as in ATSS to assign the final positive samples." Spec page
//! `spec/head2d.md`, section "assign-2d".
//!
//! Evaluation, per ground truth `g` (index `j`, in index order):
//!
//! ```text
//! anchor centre   a_c = ((x1 + x2)/2, (y1 + y2)/2)
//! distance        d(a, g) = sqrt((a_cx − c_u)² + (a_cy − c_v)²)      (c = g's projected 3D centre)
//! candidates C_g  per level l, in level order: the min(k, A_l) anchors of smallest d,
//!                 ordered by (d, anchor index) — a distance tie goes to the lower index
//! IoU             I / max(U, union_floor),  I = overlap area, U = area_a + area_g − I
//! threshold       t_g = m_g + s_g,  m_g = (Σ_{C_g} IoU) / n   (summed in candidate order),
//!                 s_g = sqrt(Σ_{C_g} (IoU − m_g)² / (n − ddof));
//!                 if every candidate IoU is the same f64 value x: m_g = x, s_g = 0 exactly;
//!                 if n − ddof = 0: s_g = NaN and g has no positive (upstream's outcome)
//! positive for g  a ∈ C_g with IoU(a, g) >= t_g and
//!                 min(a_cx − x1, a_cy − y1, x2 − a_cx, y2 − a_cy) > inside_margin   (strict)
//! resolution      an anchor positive for several g goes to the largest IoU; equal IoUs go
//!                 to the lowest g index; every other anchor is background
//! ```
//!
//! Outputs: the label of each anchor (the ground truth's class `0..K−1`, or `K` for
//! background, mmdetection's convention) and the assigned ground-truth index (`−1` for
//! background). Upstream: `ATSS3DCenterAssigner.assign`
//! (xy-guo/mmdetection_kitti@5cf3d22, `mmdet/core/bbox/assigners/atss_3dcenter_assigner.py`;
//! `mmdet/core/bbox/iou_calculators/iou2d_calculator.py`).

use serde::{Deserialize, Serialize};

use crate::head2d::anchors::Box2d;
use crate::profile::Profile;
use crate::{Error, Result};

/// Parameters of `assign-2d`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AssignParams {
    /// Provenance of the values.
    pub profile: Profile,
    /// Candidates per level and ground truth, `k` (9 in ATSS and upstream).
    pub topk: usize,
    /// The "centre inside the box" margin in pixels (0.01, ATSS's and upstream's value).
    pub inside_margin: f64,
    /// Delta degrees of freedom of the standard deviation: 1 (the unbiased `torch.std`
    /// of ATSS's code and upstream).
    pub std_ddof: usize,
    /// Floor of the IoU's union (`BboxOverlaps2D`, eps 1e-6).
    pub union_floor: f64,
    /// Number of classes `K` (3: Car, Pedestrian, Cyclist); background is `K`.
    pub num_classes: usize,
}

impl AssignParams {
    /// The profile's values (the two profiles agree: the paper defers to ATSS).
    pub fn for_profile(profile: Profile) -> Self {
        AssignParams {
            profile,
            topk: 9,
            inside_margin: 0.01,
            std_ddof: 1,
            union_floor: 1e-6,
            num_classes: 3,
        }
    }

    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        if self.topk == 0 {
            return Err(Error::param("topk", "must be >= 1"));
        }
        if !(self.inside_margin.is_finite() && self.inside_margin >= 0.0) {
            return Err(Error::param("inside_margin", "must be finite and >= 0"));
        }
        if self.std_ddof > 1 {
            return Err(Error::param("std_ddof", "must be 0 or 1"));
        }
        if !(self.union_floor.is_finite() && self.union_floor > 0.0) {
            return Err(Error::param("union_floor", "must be finite and > 0"));
        }
        if self.num_classes == 0 {
            return Err(Error::param("num_classes", "must be >= 1"));
        }
        Ok(())
    }
}

/// The assignment.
#[derive(Clone, Debug, PartialEq)]
pub struct Assignment {
    /// `(A)` class of each anchor, `K` for background.
    pub labels: Vec<usize>,
    /// `(A)` assigned ground truth, `None` for background.
    pub assigned_gt: Vec<Option<usize>>,
    /// `(M)` the IoU threshold `t_g` (NaN when `n − ddof = 0`).
    pub thresholds: Vec<f64>,
    /// `(M)` the candidates of each ground truth, in candidate order.
    pub candidates: Vec<Vec<usize>>,
    /// `(M)` anchors positive for `g` before the resolution between ground truths.
    pub positives_before_resolution: Vec<Vec<usize>>,
}

/// IoU of two boxes as `BboxOverlaps2D`: widths `x2 − x1` (no `+1`), union floored.
pub fn iou_2d(a: &Box2d, b: &Box2d, union_floor: f64) -> f64 {
    let area_a = (a[2] - a[0]) * (a[3] - a[1]);
    let area_b = (b[2] - b[0]) * (b[3] - b[1]);
    let w = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let h = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let overlap = w * h;
    overlap / (area_a + area_b - overlap).max(union_floor)
}

/// The centre of a box, `((x1 + x2)/2, (y1 + y2)/2)`.
pub fn centre(b: &Box2d) -> [f64; 2] {
    [(b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0]
}

/// `min(c_x − x1, c_y − y1, x2 − c_x, y2 − c_y)`: how far `c` lies inside `b`.
pub fn inside_depth(c: &[f64; 2], b: &Box2d) -> f64 {
    (c[0] - b[0])
        .min(c[1] - b[1])
        .min(b[2] - c[0])
        .min(b[3] - c[1])
}

/// `(m, s)` of the module doc for candidate IoUs `ious`, summed in the given order.
pub fn mean_and_std(ious: &[f64], ddof: usize) -> (f64, f64) {
    let n = ious.len();
    if n == 0 {
        return (f64::NAN, f64::NAN);
    }
    let first = ious[0];
    let all_equal = ious.iter().all(|&x| x.to_bits() == first.to_bits());
    let std_nan = n <= ddof;
    if all_equal {
        return (first, if std_nan { f64::NAN } else { 0.0 });
    }
    let mut sum = 0.0;
    for &x in ious {
        sum += x;
    }
    let mean = sum / n as f64;
    if std_nan {
        return (mean, f64::NAN);
    }
    let mut ss = 0.0;
    for &x in ious {
        let d = x - mean;
        ss += d * d;
    }
    (mean, libm::sqrt(ss / (n - ddof) as f64))
}

/// Checks the anchors and their level counts.
pub fn validate_anchors(anchors: &[Box2d], num_level: &[usize]) -> Result<()> {
    if num_level.is_empty() {
        return Err(Error::param(
            "num_level_anchors",
            "at least one level is needed",
        ));
    }
    for (l, &n) in num_level.iter().enumerate() {
        if n == 0 {
            return Err(Error::value(
                format!("num_level_anchors[{l}]"),
                "a level with no anchors",
            ));
        }
    }
    let total: usize = num_level.iter().sum();
    if total != anchors.len() {
        return Err(Error::param(
            "num_level_anchors",
            format!("sums to {total}, but there are {} anchors", anchors.len()),
        ));
    }
    for (a, b) in anchors.iter().enumerate() {
        if !(b[2] > b[0] && b[3] > b[1]) {
            return Err(Error::value(
                format!("anchors[{a}]"),
                format!("anchor must have x2 > x1 and y2 > y1, got {b:?}"),
            ));
        }
    }
    Ok(())
}

/// Checks ground-truth boxes: `x2 >= x1`, `y2 >= y1` (zero width or height is allowed:
/// such a box gets no positive).
pub fn validate_gt_boxes(gt: &[Box2d]) -> Result<()> {
    for (j, g) in gt.iter().enumerate() {
        if !(g[2] >= g[0] && g[3] >= g[1]) {
            return Err(Error::param(
                format!("gt_boxes_2d[{j}]"),
                format!("box must have x2 >= x1 and y2 >= y1, got {g:?}"),
            ));
        }
    }
    Ok(())
}

/// The `k` anchors of `range` nearest `c`, ordered by (distance, index).
pub fn nearest_k(
    centres: &[[f64; 2]],
    range: std::ops::Range<usize>,
    c: &[f64; 2],
    k: usize,
) -> Vec<usize> {
    // Insertion into a sorted list of at most k (d, index); anchors arrive in index order,
    // so a later anchor only displaces an earlier one at a strictly smaller distance.
    let mut best: Vec<(f64, usize)> = Vec::with_capacity(k + 1);
    for a in range {
        let dx = centres[a][0] - c[0];
        let dy = centres[a][1] - c[1];
        let d = libm::sqrt(dx * dx + dy * dy);
        if best.len() == k && d >= best[k - 1].0 {
            continue;
        }
        let at = best.partition_point(|&(bd, _)| bd <= d);
        best.insert(at, (d, a));
        if best.len() > k {
            best.pop();
        }
    }
    best.into_iter().map(|(_, a)| a).collect()
}

/// The assignment of the module doc. `gt_labels[j]` is ground truth `j`'s class.
pub fn assign(
    p: &AssignParams,
    anchors: &[Box2d],
    num_level: &[usize],
    gt_boxes: &[Box2d],
    gt_centers: &[[f64; 2]],
    gt_labels: &[usize],
) -> Result<Assignment> {
    p.validate()?;
    validate_anchors(anchors, num_level)?;
    validate_gt_boxes(gt_boxes)?;
    if gt_centers.len() != gt_boxes.len() || gt_labels.len() != gt_boxes.len() {
        return Err(Error::param(
            "gt_centers_2d / gt_labels",
            "one centre and one label per ground-truth box",
        ));
    }
    for (j, &c) in gt_labels.iter().enumerate() {
        if c >= p.num_classes {
            return Err(Error::value(
                format!("gt_labels[{j}]"),
                format!("class {c} is outside 0..{}", p.num_classes),
            ));
        }
    }
    let n_anchors = anchors.len();
    let centres: Vec<[f64; 2]> = anchors.iter().map(centre).collect();
    let mut claimed_iou = vec![f64::NEG_INFINITY; n_anchors];
    let mut assigned_gt: Vec<Option<usize>> = vec![None; n_anchors];
    let mut thresholds = Vec::with_capacity(gt_boxes.len());
    let mut all_candidates = Vec::with_capacity(gt_boxes.len());
    let mut all_positives = Vec::with_capacity(gt_boxes.len());
    for (j, g) in gt_boxes.iter().enumerate() {
        let mut candidates = Vec::new();
        let mut start = 0;
        for &n in num_level {
            candidates.extend(nearest_k(
                &centres,
                start..start + n,
                &gt_centers[j],
                p.topk,
            ));
            start += n;
        }
        let ious: Vec<f64> = candidates
            .iter()
            .map(|&a| iou_2d(&anchors[a], g, p.union_floor))
            .collect();
        let (mean, std) = mean_and_std(&ious, p.std_ddof);
        let threshold = mean + std;
        let mut positives = Vec::new();
        for (&a, &iou) in candidates.iter().zip(&ious) {
            // `>=` with a NaN threshold is false: no positive.
            if iou >= threshold && inside_depth(&centres[a], g) > p.inside_margin {
                positives.push(a);
                if iou > claimed_iou[a] {
                    claimed_iou[a] = iou;
                    assigned_gt[a] = Some(j);
                }
            }
        }
        thresholds.push(threshold);
        all_candidates.push(candidates);
        all_positives.push(positives);
    }
    let labels = assigned_gt
        .iter()
        .map(|g| g.map_or(p.num_classes, |j| gt_labels[j]))
        .collect();
    Ok(Assignment {
        labels,
        assigned_gt,
        thresholds,
        candidates: all_candidates,
        positives_before_resolution: all_positives,
    })
}
