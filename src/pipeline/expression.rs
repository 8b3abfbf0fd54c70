//! Expression stage: 50 Hz encoder features -> 52 ARKit weights at 25 fps, in windows of context + new frames +
//! lookahead (in output frames), matching how the model was trained.

use super::stage::{ExpressionFrame, FeatureFrame, StageError, StreamingStage};
use super::timing;
use super::window::{Span, StreamWindow, Window};
use crate::arkit;
use crate::error::Error;
use crate::model::{names, OnnxModel};
use std::collections::BTreeMap;

/// Window geometry, in output frames (25 fps; two feature frames each).
pub type ExpressionWindow = Window;

/// Feature frames per output frame.
const FEATURES_PER_FRAME: usize = 2;

pub struct ExpressionStage {
    model: OnnxModel,
    dim: usize,
    /// Feature frames, `dim` values each.
    input: StreamWindow,
    /// The newest 16 kHz sample each buffered feature frame depends on (in step with `input`).
    deps: Vec<u64>,
    conditioning: BTreeMap<String, Vec<f32>>,
    /// The active profile's merged model (None = the base model).
    custom: Option<OnnxModel>,
    /// The profile being faded out after a switch: its model, conditioning, and the frames left.
    fading: Option<Fade>,
    non_finite_outputs: u64,
}

/// Output frames over which a profile switch cross-fades (200 ms): no jump in the face.
pub const PROFILE_FADE_FRAMES: u32 = 5;

struct Fade {
    model: Option<OnnxModel>,
    conditioning: BTreeMap<String, Vec<f32>>,
    left: u32,
}

/// Runs `model` on a window of features with the given conditioning; returns [T, 52] values.
fn infer(
    model: &mut OnnxModel,
    conditioning: &BTreeMap<String, Vec<f32>>,
    feats: &[f32],
    frames: usize,
    dim: usize,
    need_out: usize,
) -> Result<Vec<f32>, Error> {
    let t0 = std::time::Instant::now();
    let shape = [1usize, frames, dim];
    let cond_shapes: Vec<[usize; 2]> = conditioning.values().map(|v| [1usize, v.len()]).collect();
    let mut inputs: Vec<(&str, &[usize], &[f32])> = vec![(names::FEATURES, &shape, feats)];
    for ((k, v), s) in conditioning.iter().zip(&cond_shapes) {
        inputs.push((k.as_str(), s, v.as_slice()));
    }
    let run = model.run(&inputs, names::BLENDSHAPES);
    timing::add_since(timing::Stage::Expression, t0);
    let (oshape, data) = run?;
    if oshape.get(2).copied() != Some(arkit::COUNT)
        || oshape.get(1).copied().unwrap_or(0) < need_out
    {
        return Err(StageError::OutputShape {
            what: "expression model",
            model: model.path.clone(),
            shape: oshape,
            input: format!("{frames} feature frames"),
            expected: format!("[1, >={need_out}, {}]", arkit::COUNT),
        }
        .into());
    }
    Ok(data)
}

impl ExpressionStage {
    pub fn new(model: OnnxModel, win: ExpressionWindow) -> Self {
        let dim = model.info.feature_dim;
        // Conditioning inputs default to zeros (the neutral profile) until a profile sets them.
        let conditioning = model
            .info
            .conditioning
            .iter()
            .map(|(k, &w)| (k.clone(), vec![0.0; w]))
            .collect();
        Self {
            model,
            dim,
            input: StreamWindow::new(win, FEATURES_PER_FRAME, FEATURES_PER_FRAME, dim, 0),
            deps: Vec::new(),
            conditioning,
            custom: None,
            fading: None,
            non_finite_outputs: 0,
        }
    }

    /// Drops a pending cross-fade (a profile applied before the first frame).
    pub fn end_fade(&mut self) {
        self.fading = None;
    }

    /// The base model (shapes and metadata for binding profiles).
    pub fn base_model(&self) -> &OnnxModel {
        &self.model
    }

    /// Switches to a profile (None = the base model's neutral style) from the next window on, cross-fading
    /// over [`PROFILE_FADE_FRAMES`] frames. The feature history is kept, so nothing is recomputed or skipped.
    pub fn set_profile(&mut self, profile: Option<crate::profile::ExpressionProfile>) {
        let (model, conditioning) = match profile {
            Some(p) => (p.model, p.conditioning),
            None => (
                None,
                self.conditioning
                    .iter()
                    .map(|(k, v)| (k.clone(), vec![0.0; v.len()]))
                    .collect(),
            ),
        };
        let old_model = std::mem::replace(&mut self.custom, model);
        let old_cond = std::mem::replace(&mut self.conditioning, conditioning);
        self.fading = Some(Fade {
            model: old_model,
            conditioning: old_cond,
            left: PROFILE_FADE_FRAMES,
        });
    }

    /// Outputs that were NaN/inf and replaced by 0 (a model health signal).
    pub fn non_finite_outputs(&self) -> u64 {
        self.non_finite_outputs
    }

    pub fn window(&self) -> ExpressionWindow {
        self.input.window()
    }

    fn run_window(&mut self, span: Span, out: &mut Vec<ExpressionFrame>) -> Result<(), Error> {
        let (first, count) = (span.first, span.count);
        let frames = span.to - span.from;
        let feats = self.input.values(&span);
        let newest = self.deps[span.from..span.to]
            .iter()
            .copied()
            .max()
            .unwrap_or(0);
        let dim = self.dim;
        let offset = span.offset();
        let model = self.custom.as_mut().unwrap_or(&mut self.model);
        let mut data = infer(
            model,
            &self.conditioning,
            feats,
            frames,
            dim,
            offset + count,
        )?;
        if let Some(fade) = self.fading.as_mut() {
            let model = fade.model.as_mut().unwrap_or(&mut self.model);
            let old = infer(
                model,
                &fade.conditioning,
                feats,
                frames,
                dim,
                offset + count,
            )?;
            for j in 0..count {
                // Linear cross-fade: frame k after the switch is (k + 1) / (N + 1) new.
                let k = PROFILE_FADE_FRAMES.saturating_sub(fade.left) + 1;
                let a = (k as f32 / (PROFILE_FADE_FRAMES + 1) as f32).min(1.0);
                let r = (offset + j) * arkit::COUNT;
                for (n, o) in data[r..r + arkit::COUNT]
                    .iter_mut()
                    .zip(&old[r..r + arkit::COUNT])
                {
                    *n = a * *n + (1.0 - a) * *o;
                }
                fade.left = fade.left.saturating_sub(1);
            }
            if fade.left == 0 {
                self.fading = None;
            }
        }
        for j in 0..count {
            let row = &data[(offset + j) * arkit::COUNT..(offset + j + 1) * arkit::COUNT];
            let mut weights = [0.0f32; arkit::COUNT];
            for (w, &v) in weights.iter_mut().zip(row) {
                *w = if v.is_finite() {
                    v.clamp(0.0, 1.0)
                } else {
                    self.non_finite_outputs += 1;
                    0.0
                };
            }
            out.push(ExpressionFrame {
                index: first + j as u64,
                weights,
                newest_sample: newest,
            });
        }
        let dropped = self.input.complete(&span);
        self.deps.drain(..dropped.min(self.deps.len()));
        Ok(())
    }
}

impl StreamingStage for ExpressionStage {
    type Input<'a> = [FeatureFrame];
    type Output = ExpressionFrame;

    fn step(
        &mut self,
        input: &[FeatureFrame],
        out: &mut Vec<ExpressionFrame>,
    ) -> Result<(), Error> {
        if self.input.is_finished() {
            return Err(StageError::AfterFinish {
                stage: "expression",
            }
            .into());
        }
        for f in input {
            if f.index != self.input.received() || f.values.len() != self.dim {
                return Err(StageError::OutOfOrder {
                    stage: "expression",
                    what: "feature frame",
                    index: f.index,
                    width: f.values.len(),
                    expected_index: self.input.received(),
                    expected_width: self.dim,
                }
                .into());
            }
            self.input.push(&f.values);
            self.deps.push(f.newest_sample);
        }
        while let Some(span) = self.input.next_full() {
            self.run_window(span, out)?;
        }
        Ok(())
    }

    /// Emits the remaining output frames covering the received features; missing lookahead features are zeros.
    fn finish(&mut self, out: &mut Vec<ExpressionFrame>) -> Result<(), Error> {
        if self.input.is_finished() {
            return Ok(());
        }
        let total_out = self.input.received() / FEATURES_PER_FRAME as u64;
        if total_out > self.input.next_frame() {
            let last_dep = self.deps.last().copied().unwrap_or(0);
            let padded = self.input.pad_to(self.input.needed_end(total_out - 1), 0.0);
            self.deps
                .extend(std::iter::repeat_n(last_dep, padded as usize));
            // Full steps while they fit, then one shorter window for the rest: no frames past the audio.
            let mut tmp = Vec::new();
            while let Some(span) = self.input.next_until(total_out) {
                self.run_window(span, &mut tmp)?;
            }
            out.extend(tmp);
        }
        self.input.set_finished();
        Ok(())
    }

    fn reset(&mut self) {
        self.fading = None;
        self.input.reset();
        self.deps.clear();
        self.non_finite_outputs = 0;
    }
}
