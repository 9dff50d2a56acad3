//! 3D boxes — supplementary Sec. 1 ("3D Detection Head"): the box forms and frames, the
//! box encoding (Eq. S1), the rotated 3D IoU and the IoU loss (Eq. S2).
//!
//! | module | paper | spec page |
//! |---|---|---|
//! | [`forms`] | box forms and frames | `spec/conventions.md` (Boxes) |
//! | [`box_coder`] | supp. Eq. S1, box encoding against anchors | `spec/box_coder.md` |
//! | [`iou3d`] | supp. Eq. S2, rotated 3D IoU with exact gradient | `spec/iou3d.md` |
//! | [`iou_loss`] | supp. Eq. S2, the IoU loss | `spec/iou3d.md` |
//!
//! The box forms are re-exported here, so `liga_ref::boxes::Box3d` is the canonical box.

pub mod box_coder;
pub mod forms;
pub mod iou3d;
pub mod iou_loss;

pub use forms::*;
