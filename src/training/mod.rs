//! Training — paper Sec. 3.4, Eq. 5: the total loss from its terms; spec page
//! `spec/total_loss.md`.
//!
//! | module | what |
//! |---|---|
//! | [`total_loss`] | Eq. 5 in the paper's and the authors' assembly, the training-log values |
//! | [`f32_model`] | the float32 error model of `total-loss` (`--precision f32`) |
//! | [`op`], [`cases`] | the registry adapter `total-loss` and its golden cases |

pub mod cases;
pub mod f32_model;
pub mod op;
pub mod total_loss;
