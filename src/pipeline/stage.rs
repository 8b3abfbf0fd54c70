//! The one streaming interface every stage implements, offline and live alike.

use crate::error::Error;

/// A streaming stage: consumes input pieces of any size, emits outputs as soon as they are determined.
///
/// `step` appends zero or more outputs to `out` (one input can complete several outputs, e.g. a 2-frame hop).
/// `finish` flushes at end of stream (the missing lookahead is treated as silence). `reset` returns the stage to
/// the state of a freshly built one, keeping the shared immutable model.
pub trait StreamingStage {
    type Input: ?Sized;
    type Output;

    fn step(&mut self, input: &Self::Input, out: &mut Vec<Self::Output>) -> Result<(), Error>;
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
