//! Offline rendering: drives the same [`Pipeline`] as live mode, as fast as possible.

use super::{Pipeline, PipelineFrame, StreamingStage};
use crate::error::Error;
use crate::frame::OutputFrame;

/// Runs `mono` (at the pipeline's source rate) through the pipeline in `block`-sample pushes, calling
/// `on_frame` for every frame in order and `on_progress(done, total)` after each block.
pub fn render_mono(
    pipeline: &mut Pipeline,
    mono: &[f32],
    block: usize,
    mut on_frame: impl FnMut(&OutputFrame) -> Result<(), Error>,
    mut on_progress: impl FnMut(usize, usize),
) -> Result<u64, Error> {
    let mut frames: Vec<PipelineFrame> = Vec::with_capacity(64);
    let mut count = 0u64;
    let mut emit = |frames: &mut Vec<PipelineFrame>, count: &mut u64| -> Result<(), Error> {
        for f in frames.drain(..) {
            on_frame(&to_output(&f))?;
            *count += 1;
        }
        Ok(())
    };
    for (i, chunk) in mono.chunks(block.max(1)).enumerate() {
        pipeline.step(chunk, &mut frames)?;
        emit(&mut frames, &mut count)?;
        on_progress(((i + 1) * block).min(mono.len()), mono.len());
    }
    pipeline.finish(&mut frames)?;
    emit(&mut frames, &mut count)?;
    Ok(count)
}

/// An offline frame as an output frame at 25 fps (no latency: nothing was live).
pub fn to_output(f: &PipelineFrame) -> OutputFrame {
    OutputFrame {
        index: f.index,
        time: f.index as f64 / 25.0,
        face: f.face,
        latency: None,
    }
}
