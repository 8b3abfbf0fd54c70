//! The one streaming interface every stage implements, offline and live alike.

use crate::error::Error;
use std::path::PathBuf;

/// A streaming stage: consumes input pieces of any size, emits outputs as soon as they are determined.
///
/// `step` appends zero or more outputs to `out` (one input can complete several outputs, e.g. a 2-frame hop).
/// `finish` flushes at end of stream (the missing lookahead is treated as silence). `reset` returns the stage to
/// the state of a freshly built one, keeping the shared immutable model. `Input` may borrow (the pose stage
/// takes this step's audio and feature frames together).
pub trait StreamingStage {
    type Input<'a>: ?Sized;
    type Output;

    fn step(&mut self, input: &Self::Input<'_>, out: &mut Vec<Self::Output>) -> Result<(), Error>;
    fn finish(&mut self, out: &mut Vec<Self::Output>) -> Result<(), Error>;
    fn reset(&mut self);
}

/// A feature frame of the speech encoder (50 Hz) with the newest 16 kHz sample it depends on.
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureFrame {
    pub index: u64,
    pub values: Vec<f32>,
    /// Index (16 kHz stream position) of the newest sample the frame depends on.
    pub newest_sample: u64,
}

/// An expression output frame (25 fps).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExpressionFrame {
    pub index: u64,
    pub weights: [f32; crate::arkit::COUNT],
    pub newest_sample: u64,
}

/// What a stage found wrong with its input or with its model's output.
#[derive(Debug, thiserror::Error)]
pub enum StageError {
    #[error("{stage} stage: step after finish (call reset)")]
    AfterFinish { stage: &'static str },
    #[error("{what} {} returned shape {shape:?} for {input}; expected {expected}", model.display())]
    OutputShape {
        what: &'static str,
        model: PathBuf,
        shape: Vec<usize>,
        input: String,
        expected: String,
    },
    #[error("{what} {} returned {got}, expected {expected}", model.display())]
    Output {
        what: &'static str,
        model: PathBuf,
        got: String,
        expected: String,
    },
    #[error("speech encoder: no split graphs")]
    NoSplitGraphs,
    #[error("{stage} stage: got {what} {index} of width {width}, expected {what} {expected_index} of width {expected_width}")]
    OutOfOrder {
        stage: &'static str,
        what: &'static str,
        index: u64,
        width: usize,
        expected_index: u64,
        expected_width: usize,
    },
    #[error("{stage} stage: {what} has width {width}, expected {expected}")]
    Width {
        stage: &'static str,
        what: &'static str,
        width: usize,
        expected: usize,
    },
    #[error("{stage} stage: {values} values are not whole rows of {width}")]
    PartialRows {
        stage: &'static str,
        values: usize,
        width: usize,
    },
    #[error("{stage} stage: token {token} needs audio frames up to {end}, have {features} features / {mel} mel")]
    MissingAudio {
        stage: &'static str,
        token: u64,
        end: u64,
        features: u64,
        mel: u64,
    },
}
