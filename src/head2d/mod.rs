//! The auxiliary 2D detection head — paper Sec. 3.3 ("Improving Semantic Features by
//! Direct 2D Supervisions"), supplementary Sec. 1 ("2D Detection Head"); spec page
//! `spec/head2d.md`. Its loss `L_2d` enters Eq. 5 ([`crate::training`]).
//!
//! | module | what |
//! |---|---|
//! | [`targets`] | 2D target boxes and projected 3D centres from the 3D ground truth (`targets-2d`) |
//! | [`anchors`] | one square anchor per location and level (`anchors-2d`) |
//! | [`assign`] | ATSS with the re-projected 3D centres (`assign-2d`) |
//! | [`loss`] | focal, centerness-weighted GIoU and centerness terms with exact gradients (`loss-2d`) |
//! | [`op`], [`cases`] | the four registry adapters and their golden cases |
//! | [`f32_model`] | their float32 error models (`--precision f32`) |

pub mod anchors;
pub mod assign;
pub mod cases;
pub mod f32_model;
pub mod loss;
pub mod op;
pub mod targets;
