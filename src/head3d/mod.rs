//! The 3D detection head's training side — supplementary Sec. 1 ("3D Detection Head")
//! and the `L_det` of Eq. 5: the anchors, the target assignment and the detection loss.
//! Spec page `spec/detection_head.md`.
//!
//! | module | paper | what |
//! |---|---|---|
//! | [`anchors`] | supp. Sec. 1 | per class one size, rotations 0 and 90°, on the profile's BEV grid |
//! | [`target_assign`] | supp. Sec. 1 | labels (IoU thresholds, forced matches), matched boxes, encoded targets |
//! | [`det_loss`] | Eq. 5, `L_det` | focal `L_cls`, `L_reg^L1`, `L_reg^IoU` (Eq. S2), `L_dir`, with exact gradients |

pub mod anchors;
pub mod det_loss;
pub mod target_assign;
