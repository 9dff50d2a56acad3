//! The three overlaps of the KITTI metric — 2D box IoU, rotated BEV IoU, 3D IoU — exact
//! in f64, between detections (rows) and ground truths (columns). Spec page
//! `spec/evaluation.md` ("Overlaps").
//!
//! ```text
//! 2D   IoU = I / (A_det + A_gt − I),  I = iw · ih,  iw = min(x2) − max(x1) (> 0), ih likewise
//! BEV  IoU = I_bev / (l_d w_d + l_g w_g − I_bev)       footprints in the (x, z) camera plane
//! 3D   IoU = I_bev h_∩ / (V_d + V_g − I_bev h_∩),       h_∩ = min(y_d, y_g) − max(y_d − h_d, y_g − h_g)
//! ```
//!
//! No `+1` pixel in 2D (as the authors' Python port). BEV and 3D use
//! [`crate::iou3d`]'s exact clipper on boxes in the *evaluation frame*
//! ([`eval_frame_box`]): `(x, y, z, dx, dy, dz, heading) = (x_cam, z_cam, −y_cam + h/2, l, w, h, −ry)`,
//! a rigid relabelling of the rectified camera frame (right-handed, `z` up) in which a
//! box with `ry = 0` has exactly representable corners (`cos(−0) = 1`, `sin(−0) = −0`).
//! The upstream path computes these two in float32 on a GPU; `spec/evaluation.md` lists
//! where that can differ.

use crate::boxes::{Box3d, KittiLabel};
use crate::iou3d::{bev_overlap, iou_pair, Iou3dParams};
use crate::profile::Profile;

/// Which overlap the metric uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Metric {
    /// 2D image boxes (and AOS).
    Bbox,
    /// Rotated bird's-eye-view boxes.
    Bev,
    /// Rotated 3D boxes.
    #[serde(rename = "3d")]
    Box3d,
}

impl Metric {
    /// All three, in the order of the official report.
    pub const ALL: [Metric; 3] = [Metric::Bbox, Metric::Bev, Metric::Box3d];

    /// `bbox`, `bev`, `3d`.
    pub fn name(self) -> &'static str {
        match self {
            Metric::Bbox => "bbox",
            Metric::Bev => "bev",
            Metric::Box3d => "3d",
        }
    }

    /// Position in [`Metric::ALL`].
    pub fn index(self) -> usize {
        match self {
            Metric::Bbox => 0,
            Metric::Bev => 1,
            Metric::Box3d => 2,
        }
    }
}

/// The box of a label in the evaluation frame (see the module doc).
pub fn eval_frame_box(k: &KittiLabel) -> Box3d {
    Box3d {
        x: k.x,
        y: k.z,
        z: -k.y + k.h / 2.0,
        dx: k.l,
        dy: k.w,
        dz: k.h,
        heading: -k.ry,
    }
}

/// 2D IoU of a detection box and a ground-truth box `[x1, y1, x2, y2]`, no `+1`:
/// `0` unless `iw > 0` and `ih > 0` (strict), else `I / ((A_det + A_gt) − I)`.
pub fn image_iou(det: &[f64; 4], gt: &[f64; 4]) -> f64 {
    let iw = det[2].min(gt[2]) - det[0].max(gt[0]);
    if iw <= 0.0 {
        return 0.0;
    }
    let ih = det[3].min(gt[3]) - det[1].max(gt[1]);
    if ih <= 0.0 {
        return 0.0;
    }
    let inter = iw * ih;
    let a_det = (det[2] - det[0]) * (det[3] - det[1]);
    let a_gt = (gt[2] - gt[0]) * (gt[3] - gt[1]);
    inter / (a_det + a_gt - inter)
}

/// The fraction of a detection box covered by a `DontCare` region: `I / A_det`, `0`
/// unless `iw > 0` and `ih > 0`.
pub fn image_coverage(det: &[f64; 4], region: &[f64; 4]) -> f64 {
    let iw = det[2].min(region[2]) - det[0].max(region[0]);
    if iw <= 0.0 {
        return 0.0;
    }
    let ih = det[3].min(region[3]) - det[1].max(region[1]);
    if ih <= 0.0 {
        return 0.0;
    }
    iw * ih / ((det[2] - det[0]) * (det[3] - det[1]))
}

/// True when the two footprints are certainly disjoint: the centres are farther apart
/// than the sum of the half-diagonals, with a relative slack of 1e-9 so that f64
/// rounding of the test can never skip a touching or overlapping pair. The skipped
/// pairs have overlap exactly 0 in exact arithmetic, so this is only a shortcut.
pub fn certainly_disjoint(a: &Box3d, b: &Box3d) -> bool {
    let (dx, dy) = (a.x - b.x, a.y - b.y);
    let ra = 0.5 * (a.dx * a.dx + a.dy * a.dy).sqrt();
    let rb = 0.5 * (b.dx * b.dx + b.dy * b.dy).sqrt();
    let r = (ra + rb) * (1.0 + 1e-9);
    dx * dx + dy * dy > r * r
}

/// Rotated BEV IoU `I / ((l_d w_d + l_g w_g) − I)` of two evaluation-frame boxes.
pub fn bev_iou(det: &Box3d, gt: &Box3d) -> f64 {
    if certainly_disjoint(det, gt) {
        return 0.0;
    }
    let inter = bev_overlap(det, gt);
    if inter <= 0.0 {
        return 0.0;
    }
    let union = det.dx * det.dy + gt.dx * gt.dy - inter;
    (inter / union).min(1.0)
}

/// 3D IoU of two evaluation-frame boxes ([`crate::iou3d::iou_pair`], no union floor).
pub fn box3d_iou(det: &Box3d, gt: &Box3d) -> f64 {
    if certainly_disjoint(det, gt) {
        return 0.0;
    }
    iou_pair(&Iou3dParams::for_profile(Profile::Paper), det, gt).iou
}
