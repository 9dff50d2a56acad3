//! Depth supervision and depth estimates — paper Sec. 3.4, Eq. 6, and supplementary
//! Eq. S3, Eq. S4 and Table 4; spec page `spec/depth_loss.md`.
//!
//! | module | paper |
//! |---|---|
//! | [`depth_loss`] | Eq. 6 and supp. Eq. S3, uni-modal depth loss and its variants |
//! | [`depth_estimate`] | supp. Eq. S4, global and local soft-argmin |
//! | [`depth_metrics`] | supp. Table 4, depth-error metrics |

pub mod depth_estimate;
pub mod depth_loss;
pub mod depth_metrics;
