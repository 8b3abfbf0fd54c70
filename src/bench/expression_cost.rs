//! `adamesh bench`: the expression model's step graph (one call per output frame with caches) vs the window graph
//! (one call on context + 1 frames), per 40 ms hop, on the speech's real encoder features; and how far their
//! frames differ (they should agree to float rounding).

use super::design::{DesignOptions, Timing};
use crate::audio::MODEL_RATE;
use crate::config::Config;
use crate::error::Error;
use crate::model::{Manifest, OnnxModel, Role};
use crate::pipeline::expression_step::load_step;
use crate::pipeline::{
    EncoderStage, EncoderWindow, ExpressionFrame, ExpressionStage, ExpressionWindow, FeatureFrame,
    StreamingStage,
};
use serde::Serialize;
use std::time::Instant;

/// Step graph vs window graph, per hop of one output frame.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ExpressionStepCost {
    pub stepped: Timing,
    pub windowed: Timing,
    /// Output frames of the window graph's call (context + 1).
    pub window_frames: usize,
    /// Largest |stepped - windowed| over the frames compared.
    pub max_abs_diff: f64,
    pub frames_compared: usize,
}

/// Times both paths when the manifest lists the step graph (None otherwise).
pub fn expression_step_cost(
    cfg: &Config,
    speech: &[f32],
    o: DesignOptions,
) -> Result<Option<ExpressionStepCost>, Error> {
    let manifest = Manifest::load(&cfg.models.dir)?;
    let threads = cfg.runtime.intra_threads;
    let load = |role| -> Result<OnnxModel, Error> {
        Ok(OnnxModel::load(
            &manifest.verified_path(role)?,
            Some(role),
            threads,
        )?)
    };
    let expr_sha = manifest
        .entry(Role::Expression)
        .map(|e| e.sha256.to_ascii_lowercase())
        .unwrap_or_default();
    let window_model = load(Role::Expression)?;
    let Some((step_model, source)) = load_step(&manifest, &window_model, &expr_sha, threads)?
    else {
        return Ok(None);
    };
    let info = window_model.info.clone();
    let win = ExpressionWindow {
        context: cfg.stream.expression_context_frames.unwrap_or(info.context),
        step: 1,
        lookahead: info.lookahead,
    };
    // Real features: the whole-window encoder over the speech (repeated to cover the runs and the context).
    let hop = MODEL_RATE as usize / 25;
    let frames = o.hops + win.context + 8;
    let audio: Vec<f32> = if speech.is_empty() {
        vec![0.0; frames * hop]
    } else {
        speech.iter().copied().cycle().take(frames * hop).collect()
    };
    let enc = load(Role::SpeechEncoder)?;
    let frame_ms = 1000 / enc.info.frame_rate.max(1) as u64;
    let mut encoder = EncoderStage::new(
        enc,
        EncoderWindow {
            context: cfg.stream.encoder_context_frames.unwrap_or(info.context),
            step: 2,
            lookahead: (cfg.stream.lookahead_ms as u64).div_ceil(frame_ms) as usize,
        },
    );
    let mut feats: Vec<FeatureFrame> = Vec::new();
    encoder.step(&audio, &mut feats)?;
    let mut stepped =
        ExpressionStage::new(load(Role::Expression)?, win).with_step(step_model, source);
    if !stepped.is_stepped() {
        return Ok(None);
    }
    let mut windowed = ExpressionStage::new(window_model, win);
    let run = |stage: &mut ExpressionStage| -> Result<(Timing, Vec<ExpressionFrame>), Error> {
        let mut out = Vec::new();
        let mut times = Vec::new();
        for pair in feats.chunks_exact(2) {
            let before = out.len();
            let t = Instant::now();
            stage.step(pair, &mut out)?;
            let ms = t.elapsed().as_secs_f64() * 1e3;
            // Time the hops in steady state (a full context), as live.
            if out.len() > before && out.len() > win.context {
                times.push(ms);
            }
        }
        Ok((Timing::of(times), out))
    };
    let (ts, a) = run(&mut stepped)?;
    let (tw, b) = run(&mut windowed)?;
    let max_abs_diff = a
        .iter()
        .zip(&b)
        .flat_map(|(x, y)| x.weights.iter().zip(&y.weights).map(|(p, q)| (p - q).abs()))
        .fold(0.0f32, f32::max) as f64;
    Ok(Some(ExpressionStepCost {
        stepped: ts,
        windowed: tw,
        window_frames: win.context + 1,
        max_abs_diff,
        frames_compared: a.len().min(b.len()),
    }))
}
