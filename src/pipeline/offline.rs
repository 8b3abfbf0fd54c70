//! Offline rendering: drives the same [`Pipeline`] as live mode, as fast as possible ([`render_file`]: `adamesh
//! render`).

use super::{AppliedProfile, Pipeline, PipelineFrame, PipelineMode, StreamingStage};
use crate::audio::wav;
use crate::config::Config;
use crate::error::{AudioError, Error};
use crate::frame::{FaceState, OutputFrame, FPS};
use crate::sink::{open_file_sink, FrameSink};
use std::path::Path;
use std::time::Instant;

/// Runs `mono` (at the pipeline's source rate) through the pipeline in `block`-sample pushes, calling
/// `on_frame` for every frame in order and `on_progress(done, total)` after each block.
pub fn render_mono(
    pipeline: &mut Pipeline,
    mono: &[f32],
    block: usize,
    on_frame: impl FnMut(&OutputFrame) -> Result<(), Error>,
    mut on_progress: impl FnMut(usize, usize),
) -> Result<u64, Error> {
    let mut r = BlockRenderer::new(on_frame);
    for (i, chunk) in mono.chunks(block.max(1)).enumerate() {
        r.step(pipeline, chunk)?;
        on_progress(((i + 1) * block).min(mono.len()), mono.len());
    }
    r.finish(pipeline)
}

/// Pushes blocks of audio through a pipeline and hands every frame out in order (as an [`OutputFrame`]).
struct BlockRenderer<F> {
    frames: Vec<PipelineFrame>,
    count: u64,
    on_frame: F,
}

impl<F: FnMut(&OutputFrame) -> Result<(), Error>> BlockRenderer<F> {
    fn new(on_frame: F) -> Self {
        Self {
            frames: Vec::with_capacity(64),
            count: 0,
            on_frame,
        }
    }

    fn step(&mut self, pipeline: &mut Pipeline, block: &[f32]) -> Result<(), Error> {
        pipeline.step(block, &mut self.frames)?;
        self.emit()
    }

    /// Flushes the pipeline; returns the frames handed out in all.
    fn finish(mut self, pipeline: &mut Pipeline) -> Result<u64, Error> {
        pipeline.finish(&mut self.frames)?;
        self.emit()?;
        Ok(self.count)
    }

    fn emit(&mut self) -> Result<(), Error> {
        for f in self.frames.drain(..) {
            (self.on_frame)(&to_output(&f))?;
            self.count += 1;
        }
        Ok(())
    }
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

/// The file sink for `path`, its folder created.
fn open_output(path: &Path) -> Result<Box<dyn FrameSink + Send>, Error> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|source| Error::Write {
            path: dir.to_path_buf(),
            source,
        })?;
    }
    Ok(open_file_sink(path, FPS)?)
}

/// What [`render_file`] renders.
#[derive(Debug, Clone, Copy)]
pub struct RenderRequest<'a> {
    /// Input WAV (any rate and channel count).
    pub speech: &'a Path,
    /// Output animation file (.jsonl or .csv); its folder is created. None: no file (keep the faces instead,
    /// e.g. for a glTF take).
    pub output: Option<&'a Path>,
    /// Keep every face in [`Rendered::faces`] (for video or PNG output, or a glTF take).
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

/// Renders `req.speech` to `req.output` with the pipeline `cfg` describes, as fast as possible, in constant
/// memory: the WAV is decoded and pushed one second at a time (only [`Rendered::faces`], when asked for, grows
/// with the length). `on_progress(done, total)` (seconds of audio; `total` from the WAV header, capped by the
/// file's length) after each second of audio.
pub fn render_file(
    cfg: &Config,
    req: &RenderRequest,
    mut on_progress: impl FnMut(f64, f64),
) -> Result<Rendered, Error> {
    let mut wav = wav::WavStream::open(req.speech)?;
    let sample_rate = wav.sample_rate();
    let rate = f64::from(sample_rate);
    let block = sample_rate as usize;
    let total = wav.frames_bound() as f64 / rate;
    let (mut scratch, mut mono) = (Vec::new(), Vec::with_capacity(block));
    // The first block before the models load and the output is created: an empty file is an error.
    if wav.read_mono(block, &mut scratch, &mut mono)? == 0 {
        return Err(AudioError::Empty {
            path: req.speech.to_path_buf(),
        }
        .into());
    }
    let mode = if req.stream_windows {
        PipelineMode::Live
    } else {
        PipelineMode::Offline
    };
    let (mut pipeline, profile) = Pipeline::from_config(cfg, sample_rate, mode)?;
    let mut sink = req.output.map(open_output).transpose()?;
    let t = Instant::now();
    let mut faces = Vec::new();
    let mut renderer = BlockRenderer::new(|f: &OutputFrame| {
        if req.keep_faces {
            faces.push(f.face);
        }
        match sink.as_mut() {
            Some(s) => s.write(f).map_err(Error::from),
            None => Ok(()),
        }
    });
    let mut done = 0u64;
    while !mono.is_empty() {
        renderer.step(&mut pipeline, &mono)?;
        done += mono.len() as u64;
        let done_seconds = done as f64 / rate;
        on_progress(done_seconds, total.max(done_seconds));
        mono.clear();
        wav.read_mono(block, &mut scratch, &mut mono)?;
    }
    let frames = renderer.finish(&mut pipeline)?;
    if let Some(s) = sink.as_mut() {
        s.finish()?;
    }
    let report = wav.report();
    Ok(Rendered {
        frames,
        faces,
        sample_rate,
        channels: wav.channels(),
        audio_seconds: done as f64 / rate,
        render_seconds: t.elapsed().as_secs_f64(),
        profile,
        audio_warning: (!report.is_clean())
            .then(|| format!("{}: {}", req.speech.display(), report.describe())),
        non_finite_outputs: pipeline.non_finite_outputs(),
    })
}
