//! The KITTI object-detection metric — AP with 11 (R11) or 40 (R40) recall positions for
//! 2D, BEV and 3D boxes, and AOS — as the paper reports it (Sec. 4, "Evaluation
//! Metric": R40 everywhere except the R11 comparison table). Spec page
//! `spec/evaluation.md`, which states every decision rule below with its upstream source.
//!
//! ```text
//! for each class c, difficulty l, metric m, overlap set k (minimum overlap o = o[k][m][c]):
//!   pass 1   per frame: each non-ignored-class GT takes the free candidate detection with
//!            the highest score among those with overlap > o; the scores of the matches
//!            that count as true positives are collected over all frames
//!   τ        = get_thresholds(scores, N_gt)       at most 41 score thresholds, descending
//!   pass 2   per threshold τ_i and frame: detections with score < τ_i are dropped; each
//!            GT takes the non-ignored detection with the highest overlap > o (else the
//!            first small "ignored" one); TP, FP, FN and the AOS similarity are summed
//!   p_i      = TP_i / (TP_i + FP_i),   a_i = S_i / (TP_i + FP_i),   slots i ≥ |τ| are 0
//!   p̂_i      = max_{j ≥ i} p_j          (the same for a)
//!   AP_R11   = (Σ_{i = 0, 4, …, 40} p̂_i) / 11 · 100,   AP_R40 = (Σ_{i = 1…40} p̂_i) / 40 · 100
//! ```
//!
//! Evaluation order: classes, then difficulties, metrics, overlap sets as listed in
//! [`EvalParams`]; frames in the given order; inside a frame GTs in file order (outer)
//! and detections in file order (inner). Sums run in that order from 0. The overlaps are
//! [`super::overlap`]'s exact f64 values.

pub mod cases;
pub mod f32_model;
pub mod op;

use serde::{Deserialize, Serialize};

use super::kitti_label::{KittiObject, DONT_CARE};
use super::overlap::{bev_iou, box3d_iou, eval_frame_box, image_coverage, image_iou, Metric};
use crate::boxes::Box3d;
use crate::profile::Profile;
use crate::{Error, Result};

/// Number of precision slots (recall positions 0, 1/40, …, 1): `N_SAMPLE_PTS = 41` in
/// `eval.py`.
pub const NUM_SAMPLE_PTS: usize = 41;

/// Minimum 2D box height in pixels per difficulty (easy, moderate, hard); a GT is out of
/// the level if its height is `<=` this, a detection is ignored if `<` (`clean_data`).
pub const MIN_HEIGHT: [f64; 3] = [40.0, 25.0, 25.0];

/// Maximum occlusion level per difficulty; a GT is out if its occlusion is `>` this.
pub const MAX_OCCLUSION: [i64; 3] = [0, 1, 2];

/// Maximum truncation per difficulty; a GT is out if its truncation is `>` this.
pub const MAX_TRUNCATION: [f64; 3] = [0.15, 0.3, 0.5];

/// Upstream's "no detection yet" score (`NO_DETECTION = -10000000` in
/// `compute_statistics_jit`): in pass 1 a candidate must score strictly above it.
pub const NO_DETECTION_SCORE: f64 = -10_000_000.0;

/// The alpha value meaning "no orientation": AOS is computed only if the first detection
/// of the first frame that has detections has `alpha != -10` (`get_official_eval_result`).
pub const ALPHA_ABSENT: f64 = -10.0;

/// The difficulty names, in level order.
pub const DIFFICULTIES: [&str; 3] = ["easy", "moderate", "hard"];

/// An evaluated class with its neighbouring class (ignored, neither TP nor FN).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum EvalClass {
    /// `Car`; its neighbour `Van` is ignored.
    Car,
    /// `Pedestrian`; its neighbour `Person_sitting` is ignored.
    Pedestrian,
    /// `Cyclist`; no neighbour.
    Cyclist,
}

impl EvalClass {
    /// All three, in report order.
    pub const ALL: [EvalClass; 3] = [EvalClass::Car, EvalClass::Pedestrian, EvalClass::Cyclist];

    /// The KITTI class name.
    pub fn name(self) -> &'static str {
        match self {
            EvalClass::Car => "Car",
            EvalClass::Pedestrian => "Pedestrian",
            EvalClass::Cyclist => "Cyclist",
        }
    }

    /// The neighbouring class, lower-case.
    fn neighbour(self) -> Option<&'static str> {
        match self {
            EvalClass::Car => Some("van"),
            EvalClass::Pedestrian => Some("person_sitting"),
            EvalClass::Cyclist => None,
        }
    }

    /// Position in [`EvalClass::ALL`].
    pub fn index(self) -> usize {
        match self {
            EvalClass::Car => 0,
            EvalClass::Pedestrian => 1,
            EvalClass::Cyclist => 2,
        }
    }
}

/// The two sets of minimum overlaps of the official evaluation (`eval.py`,
/// `get_official_eval_result`, `overlap_0_7` and `overlap_0_5`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OverlapSet {
    /// Car 0.7 / 0.7 / 0.7, Pedestrian and Cyclist 0.5 / 0.5 / 0.5 (bbox / BEV / 3D): the
    /// numbers the paper's tables report.
    Strict,
    /// Car 0.7 / 0.5 / 0.5, Pedestrian and Cyclist 0.5 / 0.25 / 0.25.
    Loose,
}

impl OverlapSet {
    /// Both, in report order.
    pub const ALL: [OverlapSet; 2] = [OverlapSet::Strict, OverlapSet::Loose];

    /// The minimum overlaps `[bbox, bev, 3d]` of `class`.
    pub fn min_overlaps(self, class: EvalClass) -> [f64; 3] {
        match (self, class) {
            (OverlapSet::Strict, EvalClass::Car) => [0.7, 0.7, 0.7],
            (OverlapSet::Strict, _) => [0.5, 0.5, 0.5],
            (OverlapSet::Loose, EvalClass::Car) => [0.7, 0.5, 0.5],
            (OverlapSet::Loose, _) => [0.5, 0.25, 0.25],
        }
    }
}

/// What to evaluate.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvalParams {
    /// The profile these values were taken from (provenance only: both profiles follow the
    /// official protocol; they differ only in the float32 overlaps the oracle does not
    /// reproduce).
    pub profile: Profile,
    /// The classes, in output order.
    pub classes: Vec<EvalClass>,
    /// The metrics, in output order.
    pub metrics: Vec<Metric>,
    /// The overlap sets, in output order.
    pub overlap_sets: Vec<OverlapSet>,
}

impl EvalParams {
    /// The official report: 3 classes, 3 metrics, both overlap sets (both profiles).
    pub fn for_profile(profile: Profile) -> Self {
        EvalParams {
            profile,
            classes: EvalClass::ALL.to_vec(),
            metrics: Metric::ALL.to_vec(),
            overlap_sets: OverlapSet::ALL.to_vec(),
        }
    }

    /// Checks that no list is empty.
    pub fn validate(&self) -> Result<()> {
        if self.classes.is_empty() || self.metrics.is_empty() || self.overlap_sets.is_empty() {
            return Err(Error::param(
                "classes/metrics/overlap_sets",
                "each must list at least one entry",
            ));
        }
        Ok(())
    }
}

/// One frame: its ground-truth objects and its detections (with scores).
#[derive(Clone, Debug, PartialEq, Default)]
pub struct Frame {
    /// Ground truth, in file order (all classes, `DontCare` included).
    pub gt: Vec<KittiObject>,
    /// Detections, in file order; each must have a score.
    pub det: Vec<KittiObject>,
}

/// The role of a ground truth for one class and difficulty (`ignored_gt` upstream).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GtRole {
    /// Same class, inside the difficulty level: a TP or an FN (`0`).
    Counted,
    /// The neighbouring class, or the same class outside the level: may absorb a
    /// detection, counts neither way (`1`).
    Ignored,
    /// Any other class: not looked at (`-1`).
    Other,
}

/// The role of a detection for one class and difficulty (`ignored_det` upstream).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DetRole {
    /// Same class, tall enough: a TP or an FP (`0`).
    Counted,
    /// 2D height `|y2 − y1| <` the level's minimum, *any* class: may absorb a GT,
    /// counts neither way (`1`).
    Small,
    /// Another class, tall enough: not looked at (`-1`).
    Other,
}

/// The roles of one frame's objects for a class and difficulty (upstream `clean_data`).
#[derive(Clone, Debug, PartialEq)]
pub struct Roles {
    /// One per GT.
    pub gt: Vec<GtRole>,
    /// One per detection.
    pub det: Vec<DetRole>,
    /// The 2D boxes of the `DontCare` GTs (name compared case-sensitively).
    pub dont_care: Vec<[f64; 4]>,
    /// The number of [`GtRole::Counted`] GTs.
    pub num_counted: usize,
}

/// Assigns the roles (see [`GtRole`], [`DetRole`]): names compare lower-cased, except
/// `DontCare`; a GT is outside level `l` if `occluded > MAX_OCCLUSION[l]`,
/// `truncated > MAX_TRUNCATION[l]` or `y2 − y1 <= MIN_HEIGHT[l]`.
pub fn assign_roles(frame: &Frame, class: EvalClass, level: usize) -> Roles {
    let cls = class.name().to_lowercase();
    let mut roles = Roles {
        gt: Vec::with_capacity(frame.gt.len()),
        det: Vec::with_capacity(frame.det.len()),
        dont_care: Vec::new(),
        num_counted: 0,
    };
    for g in &frame.gt {
        let name = g.name.to_lowercase();
        let same = name == cls;
        let neighbour = class.neighbour() == Some(name.as_str());
        let height = g.bbox[3] - g.bbox[1];
        let outside = g.occluded > MAX_OCCLUSION[level]
            || g.truncated > MAX_TRUNCATION[level]
            || height <= MIN_HEIGHT[level];
        let role = if same && !outside {
            roles.num_counted += 1;
            GtRole::Counted
        } else if neighbour || same {
            GtRole::Ignored
        } else {
            GtRole::Other
        };
        roles.gt.push(role);
        if g.name == DONT_CARE {
            roles.dont_care.push(g.bbox);
        }
    }
    for d in &frame.det {
        let height = (d.bbox[3] - d.bbox[1]).abs();
        let role = if height < MIN_HEIGHT[level] {
            DetRole::Small
        } else if d.name.to_lowercase() == cls {
            DetRole::Counted
        } else {
            DetRole::Other
        };
        roles.det.push(role);
    }
    roles
}

/// The overlaps of one frame for one metric, `(D, G)` row-major: `ov[j · G + i]` between
/// detection `j` and GT `i`.
pub fn frame_overlaps(frame: &Frame, metric: Metric) -> Vec<f64> {
    let (nd, ng) = (frame.det.len(), frame.gt.len());
    let mut ov = vec![0.0; nd * ng];
    let boxes = |objs: &[KittiObject]| -> Vec<Box3d> {
        objs.iter().map(|o| eval_frame_box(&o.label)).collect()
    };
    match metric {
        Metric::Bbox => {
            for j in 0..nd {
                for i in 0..ng {
                    ov[j * ng + i] = image_iou(&frame.det[j].bbox, &frame.gt[i].bbox);
                }
            }
        }
        Metric::Bev | Metric::Box3d => {
            let (bd, bg) = (boxes(&frame.det), boxes(&frame.gt));
            for j in 0..nd {
                for i in 0..ng {
                    // DontCare boxes carry placeholder sizes: they are never counted or
                    // ignored GTs of any class, so their overlap is never read.
                    if frame.gt[i].name == DONT_CARE || !valid_eval_box(&bg[i]) {
                        continue;
                    }
                    ov[j * ng + i] = if metric == Metric::Bev {
                        bev_iou(&bd[j], &bg[i])
                    } else {
                        box3d_iou(&bd[j], &bg[i])
                    };
                }
            }
        }
    }
    ov
}

fn valid_eval_box(b: &Box3d) -> bool {
    b.dx > 0.0 && b.dy > 0.0 && b.dz > 0.0
}

/// Counts of one frame at one threshold (pass 2), or the TP scores (pass 1).
#[derive(Clone, Debug, PartialEq, Default)]
pub struct FrameCounts {
    /// True positives.
    pub tp: u64,
    /// False positives (after the `DontCare` removal for the bbox metric).
    pub fp: u64,
    /// False negatives.
    pub fn_: u64,
    /// `Σ (1 + cos(α_gt − α_det)) / 2` over the TPs (GT order), `None` when the frame has
    /// neither TP nor FP (upstream's `-1`, not added).
    pub similarity: Option<f64>,
    /// The scores of the TP matches (pass 1), GT order.
    pub tp_scores: Vec<f64>,
}

/// The candidate a GT holds while scanning the detections.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Held {
    None,
    /// Pass 1: the best-scoring candidate so far.
    ByScore(usize, f64),
    /// Pass 2: a counted detection with this overlap.
    Counted(usize, f64),
    /// Pass 2: a small detection, taken only while nothing else is held.
    Small(usize),
}

/// Matches one frame (upstream `compute_statistics_jit`). `threshold = None` is pass 1
/// (collect the TP scores, no FPs); `Some(τ)` is pass 2 (detections with score `< τ`
/// dropped; count TP, FP, FN). Rules, each strict where written so:
/// * GTs with role `Other` and detections with role `Other` are skipped; a detection
///   already taken by an earlier GT is skipped.
/// * A candidate must have overlap `> min_overlap` (strictly).
/// * Pass 1: the candidate with the strictly highest score wins (ties: the first, in
///   detection order); small detections are candidates too.
/// * Pass 2: a counted detection replaces the held one if nothing is held, a small one
///   is held, or its overlap is strictly higher (ties: the first); a small detection is
///   taken only if nothing is held.
/// * Outcome per GT: nothing held and GT counted → FN; something held and (GT ignored
///   or detection small) → the detection is taken, no count; else TP (the detection is
///   taken, its score recorded, and `(1 + cos Δα)/2` added when `aos`).
/// * FP: counted detections not taken, not dropped; for the bbox metric, then, each
///   `DontCare` region (outer loop) takes every such detection (inner loop) whose
///   coverage `I / A_det > min_overlap`, and each taken one is subtracted from FP.
#[allow(clippy::too_many_arguments)]
pub fn match_frame(
    frame: &Frame,
    roles: &Roles,
    ov: &[f64],
    metric: Metric,
    min_overlap: f64,
    threshold: Option<f64>,
    aos: bool,
) -> FrameCounts {
    let (nd, ng) = (frame.det.len(), frame.gt.len());
    let score = |j: usize| frame.det[j].score.unwrap_or(0.0);
    let dropped: Vec<bool> = (0..nd)
        .map(|j| threshold.is_some_and(|t| score(j) < t))
        .collect();
    let mut taken = vec![false; nd];
    let mut out = FrameCounts::default();
    let mut sim = 0.0;
    for i in 0..ng {
        if roles.gt[i] == GtRole::Other {
            continue;
        }
        let mut held = Held::None;
        for j in 0..nd {
            if roles.det[j] == DetRole::Other || taken[j] || dropped[j] {
                continue;
            }
            let o = ov[j * ng + i];
            if o <= min_overlap {
                continue;
            }
            match threshold {
                None => {
                    let best = match held {
                        Held::ByScore(_, s) => s,
                        _ => NO_DETECTION_SCORE,
                    };
                    if score(j) > best {
                        held = Held::ByScore(j, score(j));
                    }
                }
                Some(_) => match (roles.det[j], held) {
                    (DetRole::Counted, Held::None | Held::Small(_)) => {
                        held = Held::Counted(j, o);
                    }
                    (DetRole::Counted, Held::Counted(_, best)) if o > best => {
                        held = Held::Counted(j, o);
                    }
                    (DetRole::Small, Held::None) => held = Held::Small(j),
                    _ => {}
                },
            }
        }
        let j = match held {
            Held::None => {
                if roles.gt[i] == GtRole::Counted {
                    out.fn_ += 1;
                }
                continue;
            }
            Held::ByScore(j, _) | Held::Counted(j, _) | Held::Small(j) => j,
        };
        taken[j] = true;
        if roles.gt[i] == GtRole::Ignored || roles.det[j] == DetRole::Small {
            continue;
        }
        out.tp += 1;
        out.tp_scores.push(score(j));
        if aos {
            let delta = frame.gt[i].alpha - frame.det[j].alpha;
            sim += (1.0 + libm::cos(delta)) / 2.0;
        }
    }
    if threshold.is_none() {
        return out;
    }
    let free =
        |j: usize, taken: &[bool]| roles.det[j] == DetRole::Counted && !taken[j] && !dropped[j];
    out.fp = (0..nd).filter(|&j| free(j, &taken)).count() as u64;
    if metric == Metric::Bbox {
        for region in &roles.dont_care {
            for j in 0..nd {
                if free(j, &taken) && image_coverage(&frame.det[j].bbox, region) > min_overlap {
                    taken[j] = true;
                    out.fp -= 1;
                }
            }
        }
    }
    out.similarity = if out.tp > 0 || out.fp > 0 {
        Some(sim)
    } else {
        None
    };
    out
}

/// The score thresholds from the TP scores of pass 1 (upstream `get_thresholds`, with
/// the same f64 operations): sort descending; walking down, with
/// `l = (i + 1)/N_gt`, `r = (i + 2)/N_gt` (`r = l` for the last score) and the running
/// recall target `c` (from 0, `+= 1/40.0` per kept score), score `i` is kept unless
/// `(r − c) < (c − l)` and it is not the last. At most 41 thresholds.
pub fn thresholds(mut scores: Vec<f64>, num_gt: usize) -> Vec<f64> {
    scores.sort_by(|a, b| b.total_cmp(a));
    let n = scores.len();
    let step = 1.0 / (NUM_SAMPLE_PTS as f64 - 1.0);
    let mut current = 0.0;
    let mut out = Vec::new();
    for (i, &s) in scores.iter().enumerate() {
        let last = i + 1 == n;
        let l = (i + 1) as f64 / num_gt as f64;
        let r = if last {
            l
        } else {
            (i + 2) as f64 / num_gt as f64
        };
        if (r - current) < (current - l) && !last {
            continue;
        }
        out.push(s);
        current += step;
    }
    out
}

/// One precision curve and its averages.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Curve {
    /// The number of thresholds `|τ|` (slots `|τ|..41` are 0).
    pub num_thresholds: usize,
    /// The thresholds, descending.
    pub thresholds: Vec<f64>,
    /// Interpolated precision `p̂`, 41 slots.
    pub precision: Vec<f64>,
    /// Interpolated AOS `â` (bbox metric with AOS only), 41 slots.
    pub aos: Option<Vec<f64>>,
    /// TP, FP, FN per threshold.
    pub counts: Vec<[u64; 3]>,
    /// `AP_R11`, percent.
    pub ap_r11: f64,
    /// `AP_R40`, percent.
    pub ap_r40: f64,
    /// AOS with R11, percent.
    pub aos_r11: Option<f64>,
    /// AOS with R40, percent.
    pub aos_r40: Option<f64>,
    /// True if some threshold had `TP + FP = 0` (upstream divides 0/0 = NaN there; the
    /// oracle uses precision 0).
    pub empty_threshold: bool,
}

/// Suffix maximum `p̂_i = max_{j ≥ i} p_j`.
fn interpolate(p: &mut [f64]) {
    for i in (0..p.len().saturating_sub(1)).rev() {
        if p[i + 1] > p[i] {
            p[i] = p[i + 1];
        }
    }
}

/// `(Σ_{i = 0, 4, …, 40} p̂_i) / 11 · 100` (upstream `get_mAP`).
pub fn average_r11(p: &[f64]) -> f64 {
    let mut sum = 0.0;
    for i in (0..NUM_SAMPLE_PTS).step_by(4) {
        sum += p[i];
    }
    sum / 11.0 * 100.0
}

/// `(Σ_{i = 1…40} p̂_i) / 40 · 100` (upstream `get_mAP_R40`).
pub fn average_r40(p: &[f64]) -> f64 {
    let mut sum = 0.0;
    for i in 1..NUM_SAMPLE_PTS {
        sum += p[i];
    }
    sum / 40.0 * 100.0
}

/// The curve for one class, difficulty, metric and minimum overlap over all frames.
pub fn curve(
    frames: &[Frame],
    roles: &[Roles],
    overlaps: &[Vec<f64>],
    metric: Metric,
    min_overlap: f64,
    aos: bool,
) -> Curve {
    let mut scores = Vec::new();
    let mut num_gt = 0;
    for (f, frame) in frames.iter().enumerate() {
        let c = match_frame(
            frame,
            &roles[f],
            &overlaps[f],
            metric,
            min_overlap,
            None,
            false,
        );
        scores.extend(c.tp_scores);
        num_gt += roles[f].num_counted;
    }
    let tau = thresholds(scores, num_gt);
    let mut counts = vec![[0u64; 3]; tau.len()];
    let mut sims = vec![0.0; tau.len()];
    for (f, frame) in frames.iter().enumerate() {
        for (t, &thr) in tau.iter().enumerate() {
            let c = match_frame(
                frame,
                &roles[f],
                &overlaps[f],
                metric,
                min_overlap,
                Some(thr),
                aos,
            );
            counts[t][0] += c.tp;
            counts[t][1] += c.fp;
            counts[t][2] += c.fn_;
            if let Some(s) = c.similarity {
                sims[t] += s;
            }
        }
    }
    let mut precision = vec![0.0; NUM_SAMPLE_PTS];
    let mut aos_p = vec![0.0; NUM_SAMPLE_PTS];
    let mut empty = false;
    for t in 0..tau.len() {
        let denom = counts[t][0] + counts[t][1];
        if denom == 0 {
            empty = true;
            continue;
        }
        precision[t] = counts[t][0] as f64 / denom as f64;
        aos_p[t] = sims[t] / denom as f64;
    }
    interpolate(&mut precision);
    interpolate(&mut aos_p);
    let (aos_vec, aos_r11, aos_r40) = if aos {
        (
            Some(aos_p.clone()),
            Some(average_r11(&aos_p)),
            Some(average_r40(&aos_p)),
        )
    } else {
        (None, None, None)
    };
    Curve {
        num_thresholds: tau.len(),
        ap_r11: average_r11(&precision),
        ap_r40: average_r40(&precision),
        thresholds: tau,
        precision,
        aos: aos_vec,
        counts,
        aos_r11,
        aos_r40,
        empty_threshold: empty,
    }
}

/// Whether AOS is computed: the first detection of the first frame that has any
/// detections has `alpha != -10` (no detections at all: no AOS).
pub fn aos_enabled(frames: &[Frame]) -> bool {
    frames
        .iter()
        .find(|f| !f.det.is_empty())
        .is_some_and(|f| f.det[0].alpha != ALPHA_ABSENT)
}

/// The full result, indexed `[class][difficulty][metric][overlap set]` in the order of
/// the params' lists.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EvalResult {
    /// The params evaluated.
    pub params: EvalParams,
    /// Whether AOS was computed ([`aos_enabled`]).
    pub aos: bool,
    /// The number of frames.
    pub num_frames: usize,
    /// Curves, `[class][difficulty][metric][overlap set]` flattened row-major.
    pub curves: Vec<Curve>,
}

impl EvalResult {
    /// The curve of class `c`, difficulty `l`, metric `m`, overlap set `k` (indices into
    /// the params' lists; `l` in 0..3).
    pub fn get(&self, c: usize, l: usize, m: usize, k: usize) -> &Curve {
        let (nm, nk) = (self.params.metrics.len(), self.params.overlap_sets.len());
        &self.curves[((c * 3 + l) * nm + m) * nk + k]
    }
}

/// Checks the frames: every detection has a finite score, every number is finite (the
/// label reader guarantees it for files; the tensor op builds frames itself).
pub fn validate_frames(frames: &[Frame]) -> Result<()> {
    for (f, frame) in frames.iter().enumerate() {
        for (kind, objs) in [("gt", &frame.gt), ("det", &frame.det)] {
            for (i, o) in objs.iter().enumerate() {
                let what = format!("frame {f} {kind}[{i}]");
                let k = &o.label;
                let nums = [
                    o.truncated,
                    o.alpha,
                    o.bbox[0],
                    o.bbox[1],
                    o.bbox[2],
                    o.bbox[3],
                    k.h,
                    k.w,
                    k.l,
                    k.x,
                    k.y,
                    k.z,
                    k.ry,
                ];
                if nums.iter().any(|v| !v.is_finite()) {
                    return Err(Error::param(what, "every field must be finite"));
                }
                if !(o.bbox[0] <= o.bbox[2] && o.bbox[1] <= o.bbox[3]) {
                    return Err(Error::param(what, "2D box must have x1 <= x2 and y1 <= y2"));
                }
                if o.name != DONT_CARE && !(k.h > 0.0 && k.w > 0.0 && k.l > 0.0) {
                    return Err(Error::param(what, "sizes h, w, l must be > 0"));
                }
            }
        }
        for (i, d) in frame.det.iter().enumerate() {
            if !d.score.is_some_and(f64::is_finite) {
                return Err(Error::param(
                    format!("frame {f} det[{i}]"),
                    "a detection needs a finite score (16th field)",
                ));
            }
        }
    }
    Ok(())
}

/// Evaluates the frames.
///
/// ```
/// use liga_ref::eval::kitti_eval::{evaluate, EvalParams, Frame};
/// use liga_ref::eval::kitti_label::parse_line;
/// use liga_ref::profile::Profile;
/// let gt = parse_line("Car 0 0 0.1 100 100 200 200 1.5 1.6 3.9 0 1.5 20 0").unwrap();
/// let mut det = gt.clone();
/// det.score = Some(0.9);
/// let frames = vec![Frame { gt: vec![gt], det: vec![det] }];
/// let r = evaluate(&EvalParams::for_profile(Profile::Paper), &frames).unwrap();
/// let car_easy_3d_strict = r.get(0, 0, 2, 0);
/// // A single perfect detection: one threshold, precision 1 in slot 0 only.
/// assert_eq!(car_easy_3d_strict.ap_r40, 0.0);
/// assert_eq!(car_easy_3d_strict.ap_r11, 1.0 / 11.0 * 100.0);
/// ```
pub fn evaluate(params: &EvalParams, frames: &[Frame]) -> Result<EvalResult> {
    params.validate()?;
    validate_frames(frames)?;
    let aos = aos_enabled(frames);
    let overlaps: Vec<Vec<Vec<f64>>> = params
        .metrics
        .iter()
        .map(|&m| frames.iter().map(|f| frame_overlaps(f, m)).collect())
        .collect();
    let mut curves = Vec::new();
    for &class in &params.classes {
        for level in 0..3 {
            let roles: Vec<Roles> = frames
                .iter()
                .map(|f| assign_roles(f, class, level))
                .collect();
            for (mi, &metric) in params.metrics.iter().enumerate() {
                for &set in &params.overlap_sets {
                    let o = set.min_overlaps(class)[metric.index()];
                    let with_aos = aos && metric == Metric::Bbox;
                    curves.push(curve(frames, &roles, &overlaps[mi], metric, o, with_aos));
                }
            }
        }
    }
    Ok(EvalResult {
        params: params.clone(),
        aos,
        num_frames: frames.len(),
        curves,
    })
}
