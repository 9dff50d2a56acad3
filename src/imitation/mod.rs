//! LiDAR feature imitation — paper Sec. 3.2, Eq. 4; spec page `spec/imitation.md`.
//!
//! | module | what |
//! |---|---|
//! | [`adapter`] | the 1×1-convolution adapter `g` |
//! | [`mask`] | the foreground mask `M_fg` |
//! | [`loss`] | `M_sp`, the scale, the loss over the imitated pairs, the upstream running scale |
//! | [`f32_model`] | float32 error models of the mask, the loss and the running-scale step |
//! | [`op`], [`cases`] | the four registry adapters (`imitation-adapter`, `imitation-mask`, `imitation`, `imitation-scale-update`) and their golden cases |
//!
//! The loss module's items are re-exported here, so `liga_ref::imitation::forward` is
//! Eq. 4's loss.

pub mod adapter;
pub mod cases;
pub mod f32_model;
pub mod loss;
pub mod mask;
pub mod op;

pub use loss::*;
