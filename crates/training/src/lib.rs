//! Training and offline evaluation of the typed heads: data sets, the paper's
//! stage schedule with GRPO refinement, optimizers, and `pvla eval`'s metrics
//! over held-out samples.
//!
//! [`dataset`] reads (and for tests synthesizes) the generator's samples;
//! [`features`] keeps a frozen backbone's hidden states on disk and
//! [`learner`] is what a run trains (the embedded model, or heads over a
//! frozen Qwen2.5-VL);
//! [`objective`] turns a batch into each expert's loss; [`train`] runs the
//! stage schedule, [`grpo`] the group-relative refinement and [`optim`] the
//! optimizer; [`eval`] scores a trained model (typed heads, the attention
//! ablation and the text baseline) on the same samples. Inference
//! (`pvla-runner`) does not depend on this crate.

pub mod dataset;
pub mod error;
pub mod eval;
pub mod features;
pub mod grpo;
pub mod learner;
pub mod objective;
pub mod optim;
pub mod train;

pub use error::{Result, TrainingError};
