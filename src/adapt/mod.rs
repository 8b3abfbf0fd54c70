//! Personalization in the binary: the toolkit's MoLoRA expression adaptation
//! (`training/adamesh_train/expression/{model,molora,train}.py`), reimplemented with candle (CPU autodiff), so
//! that `adamesh profile create --audio --track` makes the whole profile without Python.
//!
//! - [`model`]: the expression adapter's forward pass (audio path, identity and style encoders, decoder) on the
//!   pre-trained weights of `models/expression.weights.amdb`.
//! - [`molora`]: the low-rank branches (ranks 4/8/16/32 with gates) on every adapted layer, and their merge.
//! - [`loss`]: `expression_loss` with the lip term on `sealed_mask` frames.
//! - [`train`]: the adaptation loop (Adam, random crops, train-mode dropout).
//! - [`onnx_merge`]: the merged per-profile expression ONNX, the base ONNX with its adapted initializers replaced.
//! - [`reference`]: checks and alignment of the reference speech features and face track.

pub mod loss;
pub mod model;
pub mod molora;
pub mod onnx_merge;
pub mod reference;
pub mod train;

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum AdaptError {
    #[error("adaptation tensor error: {0}")]
    Candle(#[from] candle_core::Error),
    #[error("expression weights {path}: {reason}")]
    Weights { path: PathBuf, reason: String },
    #[error("merged expression ONNX: {0}")]
    Onnx(String),
    #[error("reference: {0}")]
    Reference(String),
    #[error("adaptation interrupted at step {0}; no profile written")]
    Interrupted(usize),
    #[error("adaptation diverged at step {step}: loss is {loss}")]
    Diverged { step: usize, loss: f32 },
}
