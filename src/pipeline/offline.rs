//! Offline rendering: drives the same [`Pipeline`] as live mode, as fast as possible ([`render_file`]: `adamesh
//! render`).

use super::{AppliedProfile, Pipeline, PipelineFrame, PipelineMode, StreamingStage};
use crate::audio::wav;
use crate::config::Config;
use crate::error::Error;
use crate::frame::{FaceState, OutputFrame, FPS};
use crate::sink::open_file_sink;
use std::path::Path;
use std::time::Instant;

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

/// An offline frame as an output frame at the model rate ([`FPS`]) (no latency: nothing was live).
pub fn to_output(f: &PipelineFrame) -> OutputFrame {
    OutputFrame {
        index: f.index,
        time: f.index as f64 / FPS,
        face: f.face,
        latency: None,
    }
}

/// What [`render_file`] renders.
#[derive(Debug, Clone, Copy)]
pub struct RenderRequest<'a> {
    /// Input WAV (any rate and channel count).
    pub speech: &'a Path,
    /// Output animation file (.jsonl or .csv); its folder is created.
    pub output: &'a Path,
    /// Keep every face in [`Rendered::faces`] (for video or PNG output).
    pub keep_faces: bool,
    /// Run the models in the live pipeline's windows (bit-identical to live) instead of batches.
    pub stream_windows: bool,
}

/// What [`render_file`] did.
#[derive(Debug)]
pub struct Rendered {
    pub frames: u64,
    /// The faces, when asked for.
    pub faces: Vec<FaceState>,
    pub sample_rate: u32,
    pub channels: u16,
    pub audio_seconds: f64,
    /// Wall-clock seconds of the render (models loaded).
    pub render_seconds: f64,
    pub profile: Option<AppliedProfile>,
    /// What the WAV decoder repaired in the input, when anything.
    pub audio_warning: Option<String>,
    /// Expression outputs that were not finite (replaced by 0).
    pub non_finite_outputs: u64,
}

/// Renders `req.speech` to `req.output` with the pipeline `cfg` describes, as fast as possible;
/// `on_progress(done, total)` (seconds of audio) after each second of audio.
pub fn render_file(
    cfg: &Config,
    req: &RenderRequest,
    mut on_progress: impl FnMut(f64, f64),
) -> Result<Rendered, Error> {
    let audio = wav::read_wav(req.speech)?;
    let audio_warning = (!audio.report.is_clean())
        .then(|| format!("{}: {}", req.speech.display(), audio.report.describe()));
    let mono = audio.to_mono();
    let mode = if req.stream_windows {
        PipelineMode::Live
    } else {
        PipelineMode::Offline
    };
    let (mut pipeline, profile) = Pipeline::from_config(cfg, audio.sample_rate, mode)?;
    if let Some(dir) = req.output.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|source| Error::Write {
            path: dir.to_path_buf(),
            source,
        })?;
    }
    let mut sink = open_file_sink(req.output, FPS)?;
    let t = Instant::now();
    let mut faces = Vec::new();
    let rate = audio.sample_rate as f64;
    let frames = render_mono(
        &mut pipeline,
        &mono,
        audio.sample_rate as usize,
        |f| {
            if req.keep_faces {
                faces.push(f.face);
            }
            sink.write(f).map_err(Into::into)
        },
        |done, total| on_progress(done as f64 / rate, total as f64 / rate),
    )?;
    sink.finish()?;
    Ok(Rendered {
        frames,
        faces,
        sample_rate: audio.sample_rate,
        channels: audio.channels,
        audio_seconds: audio.duration_seconds(),
        render_seconds: t.elapsed().as_secs_f64(),
        profile,
        audio_warning,
        non_finite_outputs: pipeline.non_finite_outputs(),
    })
}
