//! What the design buys, measured on this machine with these models (`adamesh bench`):
//!
//! - streaming: the streamed encoder (front-end on the new samples, the stream graph on the new frame rows
//!   with its cached state) vs the incremental encoder (front-end on the new samples, context graph on cached
//!   frame features) vs the whole-window encoder on the live window vs re-encoding a whole sliding window of
//!   audio every hop;
//! - the expression step graph vs the window graph per hop ([`super::expression_cost`]);
//! - Pose GPT with its key-value cache (one step at full context) vs without (every token re-runs its whole
//!   context: emulated as `max_context` cached steps from an empty cache, which is what the exported step
//!   graph can do; a batched prefill graph would be somewhat cheaper per token);
//! - the int8 encoder vs fp32, when the models folder ships `speech_encoder.int8.onnx`: time per live window and
//!   what it changes in the expression weights (the whole pipeline run on the same speech both ways).
//!
//! Times are wall clock per call on the calling thread (median and p99 over the runs), so a loaded machine
//! shows in them: the report carries the load average.

use crate::audio::MODEL_RATE;
use crate::config::{Config, StreamConfig};
use crate::error::Error;
use crate::model::{names, Manifest, OnnxModel, Role};
use crate::pipeline::{
    EncoderStage, EncoderWindow, Models, Pipeline, PipelineFrame, StreamingStage,
};
use serde::Serialize;
use std::time::Instant;

/// The int8 encoder's file name in a models folder (not in the manifest: an alternative to the fp32 encoder).
pub const INT8_ENCODER: &str = "speech_encoder.int8.onnx";

/// Median, p99 and mean of a set of times (ms).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct Timing {
    pub runs: usize,
    pub p50_ms: f64,
    pub p99_ms: f64,
    pub mean_ms: f64,
}

impl Timing {
    pub fn of(mut ms: Vec<f64>) -> Timing {
        if ms.is_empty() {
            return Timing::default();
        }
        ms.sort_by(f64::total_cmp);
        let at = |q: f64| ms[((q * ms.len() as f64).ceil() as usize).clamp(1, ms.len()) - 1];
        Timing {
            runs: ms.len(),
            p50_ms: at(0.5),
            p99_ms: at(0.99),
            mean_ms: ms.iter().sum::<f64>() / ms.len() as f64,
        }
    }

    /// Share of one core at one call per `period` seconds.
    pub fn share_at(&self, period: f64) -> f64 {
        self.mean_ms * 1e-3 / period
    }
}

/// Streaming vs re-encoding, per 40 ms hop.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StreamingCost {
    /// The incremental encoder (split graphs, context graph on the window), when the manifest lists them.
    pub incremental: Option<Timing>,
    /// The streamed encoder (front-end + stream graph), when the manifest lists the stream graph too.
    pub streamed: Option<Timing>,
    /// The whole-window encoder on the live window (context + step + lookahead).
    pub live_window: Timing,
    pub live_window_samples: usize,
    /// The encoder on the last `reencode_seconds` of audio, every hop.
    pub reencode: Timing,
    pub reencode_seconds: f64,
}

/// Pose GPT with and without its cache.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PoseCacheCost {
    pub max_context: usize,
    /// One step with a full cache (what the runtime does per token).
    pub with_cache: Timing,
    /// Per token without a cache: `max_context` steps (its whole context re-run; the median of three passes).
    pub without_cache_per_token_ms: f64,
    /// Tokens per second (25 fps / frames per token): the share of a core each way.
    pub tokens_per_second: f64,
    pub with_cache_share: f64,
    pub without_cache_share: f64,
}

/// The int8 encoder against fp32.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Int8Cost {
    /// Whether `speech_encoder.int8.onnx` is in the models folder.
    pub shipped: bool,
    /// What was measured, or why not.
    pub note: String,
    /// Per live window, whole-window encoders.
    pub fp32: Option<Timing>,
    pub int8: Option<Timing>,
    /// Expression weights of the whole pipeline with the int8 encoder vs fp32 (same speech, same windows).
    pub weights_max_abs_diff: Option<f64>,
    pub weights_mean_abs_diff: Option<f64>,
    pub frames_compared: usize,
}

/// Everything `adamesh bench` measures offline.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DesignReport {
    pub streaming: StreamingCost,
    /// The expression step graph vs the window graph, when the manifest lists the step graph.
    pub expression_step: Option<super::expression_cost::ExpressionStepCost>,
    pub pose_cache: Option<PoseCacheCost>,
    pub int8: Int8Cost,
}

/// How much to measure.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DesignOptions {
    /// Hops timed per variant.
    pub hops: usize,
    /// The sliding window re-encoded every hop (seconds).
    pub reencode_seconds: f64,
}

impl Default for DesignOptions {
    fn default() -> Self {
        DesignOptions {
            hops: 100,
            reencode_seconds: 4.0,
        }
    }
}

fn ms_since(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// Samples of 16 kHz speech, at least `n` long (the clip repeated).
fn at_least(speech: &[f32], n: usize) -> Vec<f32> {
    if speech.is_empty() {
        return vec![0.0; n];
    }
    speech
        .iter()
        .copied()
        .cycle()
        .take(n.max(speech.len()))
        .collect()
}

/// Feeds `audio` in 40 ms hops to an encoder stage; the time of each hop that produced features.
fn time_encoder_stage(
    stage: &mut EncoderStage,
    audio: &[f32],
    hops: usize,
) -> Result<Timing, Error> {
    let hop = MODEL_RATE as usize / 25;
    let mut out = Vec::new();
    let mut times = Vec::with_capacity(hops);
    for chunk in audio.chunks(hop) {
        out.clear();
        let t = Instant::now();
        stage.step(chunk, &mut out)?;
        if !out.is_empty() {
            times.push(ms_since(t));
            if times.len() >= hops {
                break;
            }
        }
    }
    Ok(Timing::of(times))
}

fn streaming_cost(
    cfg: &Config,
    manifest: &Manifest,
    speech: &[f32],
    o: DesignOptions,
) -> Result<StreamingCost, Error> {
    let threads = cfg.runtime.intra_threads;
    let load = |role| -> Result<OnnxModel, Error> {
        Ok(OnnxModel::load(
            &manifest.verified_path(role)?,
            Some(role),
            threads,
        )?)
    };
    let info = load(Role::SpeechEncoder)?.info;
    let window = encoder_window(&cfg.stream, &info);
    let hop = MODEL_RATE as usize / 25;
    let audio = at_least(speech, (o.hops + window.context + 8) * hop * 2);
    let split_timing = |stream: bool| -> Result<Option<Timing>, Error> {
        let listed = manifest.entry(Role::SpeechEncoderFrontend).is_some()
            && manifest.entry(Role::SpeechEncoderContext).is_some()
            && (!stream || manifest.entry(Role::SpeechEncoderStream).is_some());
        if !listed {
            return Ok(None);
        }
        let split = crate::pipeline::encoder::SplitEncoder {
            frontend: load(Role::SpeechEncoderFrontend)?,
            context: load(Role::SpeechEncoderContext)?,
            stream: if stream {
                Some(load(Role::SpeechEncoderStream)?)
            } else {
                None
            },
        };
        let mut stage = EncoderStage::new(load(Role::SpeechEncoder)?, window).with_split(split)?;
        if stream && !stage.is_streamed() {
            return Ok(None);
        }
        Ok(Some(time_encoder_stage(&mut stage, &audio, o.hops)?))
    };
    let incremental = split_timing(false)?;
    let streamed = split_timing(true)?;
    let mut whole = EncoderStage::new(load(Role::SpeechEncoder)?, window);
    let live_window = time_encoder_stage(&mut whole, &audio, o.hops)?;
    let frames = window.context + window.step + window.lookahead;
    let live_window_samples = (frames.saturating_sub(1)) * info.hop + info.receptive_field;
    let n = (o.reencode_seconds * MODEL_RATE as f64) as usize;
    let long = at_least(speech, n + o.hops * hop);
    let mut model = load(Role::SpeechEncoder)?;
    let mut times = Vec::with_capacity(o.hops);
    for k in 0..o.hops {
        let w = &long[k * hop..k * hop + n];
        let t = Instant::now();
        model.run(
            &[(names::INPUT_VALUES, &[1, w.len()], w)],
            names::LAST_HIDDEN_STATE,
        )?;
        times.push(ms_since(t));
    }
    Ok(StreamingCost {
        incremental,
        streamed,
        live_window,
        live_window_samples,
        reencode: Timing::of(times),
        reencode_seconds: o.reencode_seconds,
    })
}

/// The live encoder window for `stream` (as `Pipeline::new` builds it).
fn encoder_window(stream: &StreamConfig, info: &crate::model::ModelInfo) -> EncoderWindow {
    let frame_ms = 1000 / info.frame_rate.max(1) as u64;
    EncoderWindow {
        context: stream.encoder_context_frames.unwrap_or(info.context),
        step: 2 * stream.hop_frames,
        lookahead: (stream.lookahead_ms as u64).div_ceil(frame_ms) as usize,
    }
}

fn pose_cache_cost(
    cfg: &Config,
    manifest: &Manifest,
    o: DesignOptions,
) -> Result<Option<PoseCacheCost>, Error> {
    if manifest.entry(Role::PoseGpt).is_none() {
        return Ok(None);
    }
    let path = manifest.verified_path(Role::PoseGpt)?;
    let mut gpt = OnnxModel::load(&path, Some(Role::PoseGpt), cfg.runtime.intra_threads)?;
    let Some(g) = gpt.info.pose_gpt().cloned() else {
        return Ok(None);
    };
    use crate::model::onnx::Input;
    let aw = 2 * g.token_frames;
    let feats = vec![0.0f32; aw * g.feature_dim];
    let mel = vec![0.0f32; aw * g.mel_bins];
    let style = vec![0.0f32; g.style_dim];
    let key = vec![0.0f32; g.cache_len()];
    let value = vec![0.0f32; g.cache_len()];
    let cache = [g.layers, g.heads, g.max_context, g.head_dim];
    let mut step = |past: i64| -> Result<f64, Error> {
        let t = Instant::now();
        gpt.run_typed(
            &[
                Input::I64(names::CODE, &[1, 1], &[0]),
                Input::I64(names::POSITION, &[1], &[past]),
                Input::F32(names::FEATURES, &[1, aw, g.feature_dim], &feats),
                Input::F32(names::MEL, &[1, aw, g.mel_bins], &mel),
                Input::F32(names::STYLE, &[1, g.style_dim], &style),
                Input::F32(names::PAST_KEY, &cache, &key),
                Input::F32(names::PAST_VALUE, &cache, &value),
                Input::I64(names::PAST_LENGTH, &[1], &[past]),
            ],
            &[names::LOGITS],
        )?;
        Ok(ms_since(t))
    };
    let full = (g.max_context as i64 - 1).max(0);
    let mut with = Vec::with_capacity(o.hops);
    for _ in 0..o.hops {
        with.push(step(full)?);
    }
    // Three passes over the whole context; the median pass (a loaded machine shows in one pass, not all).
    let mut passes = Vec::with_capacity(3);
    for _ in 0..3 {
        let mut sum = 0.0;
        for past in 0..g.max_context as i64 {
            sum += step(past)?;
        }
        passes.push(sum);
    }
    passes.sort_by(f64::total_cmp);
    let without = passes[1];
    let with_cache = Timing::of(with);
    let tokens_per_second = crate::frame::FPS / g.token_frames.max(1) as f64;
    Ok(Some(PoseCacheCost {
        max_context: g.max_context,
        with_cache,
        without_cache_per_token_ms: without,
        tokens_per_second,
        with_cache_share: with_cache.mean_ms * 1e-3 * tokens_per_second,
        without_cache_share: without * 1e-3 * tokens_per_second,
    }))
}

/// Runs `pipeline` over `speech` (16 kHz) in 20 ms pops; the frames and each step's time (steps with frames).
fn run_pipeline(
    pipeline: &mut Pipeline,
    speech: &[f32],
) -> Result<(Vec<PipelineFrame>, Vec<f64>), Error> {
    let mut frames = Vec::new();
    let mut times = Vec::new();
    let mut out = Vec::new();
    for chunk in speech.chunks(MODEL_RATE as usize / 50) {
        out.clear();
        let t = Instant::now();
        pipeline.step(chunk, &mut out)?;
        if !out.is_empty() {
            times.push(ms_since(t));
        }
        frames.extend_from_slice(&out);
    }
    out.clear();
    pipeline.finish(&mut out)?;
    frames.extend_from_slice(&out);
    Ok((frames, times))
}

fn int8_cost(cfg: &Config, speech: &[f32]) -> Result<Int8Cost, Error> {
    let path = cfg.models.dir.join(INT8_ENCODER);
    if !path.is_file() {
        return Ok(Int8Cost {
            shipped: false,
            note: format!(
                "no int8 encoder in {} (looked for {INT8_ENCODER}): not measured",
                cfg.models.dir.display()
            ),
            fp32: None,
            int8: None,
            weights_max_abs_diff: None,
            weights_mean_abs_diff: None,
            frames_compared: 0,
        });
    }
    let threads = cfg.runtime.intra_threads;
    let build = |int8: bool| -> Result<Pipeline, Error> {
        let mut models = Models::load_with(&cfg.models.dir, threads, false)?;
        models.encoder_split = None;
        if int8 {
            let m = OnnxModel::load(&path, Some(Role::SpeechEncoder), threads)?;
            crate::model::ModelInfo::check_pair(&m.info, &models.expression.info, &path)?;
            models.encoder = m;
        }
        Pipeline::new(models, MODEL_RATE, &cfg.stream)
    };
    let (a, ta) = run_pipeline(&mut build(false)?, speech)?;
    let (b, tb) = run_pipeline(&mut build(true)?, speech)?;
    let n = a.len().min(b.len());
    let (mut max, mut sum, mut count) = (0.0f64, 0.0f64, 0usize);
    for (x, y) in a.iter().zip(&b).take(n) {
        for (p, q) in x.face.weights.iter().zip(&y.face.weights) {
            let d = f64::from((p - q).abs());
            max = max.max(d);
            sum += d;
            count += 1;
        }
    }
    Ok(Int8Cost {
        shipped: true,
        note: "whole-window encoders on the live windows (the split graphs are fp32 only); the expression model \
               without a profile; pose off"
            .into(),
        fp32: Some(Timing::of(ta)),
        int8: Some(Timing::of(tb)),
        weights_max_abs_diff: (count > 0).then_some(max),
        weights_mean_abs_diff: (count > 0).then(|| sum / count as f64),
        frames_compared: n,
    })
}

/// Measures the comparisons on `speech` (16 kHz mono) with the models of `cfg`.
pub fn measure(cfg: &Config, speech: &[f32], o: DesignOptions) -> Result<DesignReport, Error> {
    let manifest = Manifest::load(&cfg.models.dir)?;
    Ok(DesignReport {
        streaming: streaming_cost(cfg, &manifest, speech, o)?,
        expression_step: super::expression_cost::expression_step_cost(cfg, speech, o)?,
        pose_cache: pose_cache_cost(cfg, &manifest, o)?,
        int8: int8_cost(cfg, speech)?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn timing_quantiles_and_share() {
        let t = Timing::of((1..=100).map(f64::from).collect());
        assert_eq!((t.runs, t.p50_ms, t.p99_ms), (100, 50.0, 99.0));
        assert!((t.mean_ms - 50.5).abs() < 1e-9);
        assert!((t.share_at(0.04) - 50.5e-3 / 0.04).abs() < 1e-9);
        assert_eq!(Timing::of(Vec::new()), Timing::default());
    }

    #[test]
    fn repeated_speech_is_long_enough() {
        assert_eq!(at_least(&[1.0, 2.0], 5), vec![1.0, 2.0, 1.0, 2.0, 1.0]);
        assert_eq!(at_least(&[], 3), vec![0.0; 3]);
    }
}
