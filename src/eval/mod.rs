//! Inference and the KITTI metric — supplementary Sec. 1 (decoding, NMS) and Sec. 4
//! ("Evaluation Metric"): from the 3D head's outputs to the AP numbers of the paper's
//! tables. Spec page `spec/evaluation.md`.
//!
//! | module | paper | spec page |
//! |---|---|---|
//! | [`decode`] | supp. Sec. 1: Eq. S1 decoding, direction fix, sigmoid scores | `spec/evaluation.md` |
//! | [`nms`] | supp. Sec. 1: per-class rotated BEV NMS | `spec/evaluation.md` |
//! | [`kitti_label`] | KITTI label and calibration files, 2D box of a 3D box | `spec/evaluation.md` |
//! | [`overlap`] | 2D, BEV and 3D IoU of the metric (exact f64) | `spec/evaluation.md` |
//! | [`kitti_eval`] | Sec. 4: AP R11 / R40 for 2D, BEV, 3D, and AOS | `spec/evaluation.md` |
//! | [`report`] | `liga-ref eval`: reading directories, the devkit table, JSON | `spec/evaluation.md` |

pub mod decode;
pub mod kitti_eval;
pub mod kitti_label;
pub mod nms;
pub mod overlap;
pub mod report;
