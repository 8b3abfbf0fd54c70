//! Expression stage: 50 Hz encoder features -> 52 ARKit weights at 25 fps, in windows of context + new frames +
//! lookahead (in output frames), matching how the model was trained.

use super::stage::{ExpressionFrame, FeatureFrame, StreamingStage};
use crate::arkit;
use crate::error::Error;
use crate::model::OnnxModel;
use std::collections::BTreeMap;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ExpressionWindow {
    pub context: usize,
    pub step: usize,
    pub lookahead: usize,
}

pub struct ExpressionStage {
    model: OnnxModel,
    win: ExpressionWindow,
    dim: usize,
    /// Feature frames from index `buf_start` on, flattened.
    buf: Vec<f32>,
    deps: Vec<u64>,
    buf_start: u64,
    received: u64,
    next_frame: u64,
    conditioning: BTreeMap<String, Vec<f32>>,
    /// The active profile's merged model (None = the base model).
    custom: Option<OnnxModel>,
    /// The profile being faded out after a switch: its model, conditioning, and the frames left.
    fading: Option<Fade>,
    finished: bool,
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
    let shape = [1usize, frames, dim];
    let cond_shapes: Vec<[usize; 2]> = conditioning.values().map(|v| [1usize, v.len()]).collect();
    let mut inputs: Vec<(&str, &[usize], &[f32])> = vec![("features", &shape, feats)];
    for ((k, v), s) in conditioning.iter().zip(&cond_shapes) {
        inputs.push((k.as_str(), s, v.as_slice()));
    }
    let (oshape, data) = model.run(&inputs, "blendshapes")?;
    if oshape.get(2).copied() != Some(arkit::COUNT)
        || oshape.get(1).copied().unwrap_or(0) < need_out
    {
        return Err(Error::ModelOutput(format!(
            "expression model {} returned shape {oshape:?} for {frames} feature frames",
            model.path.display()
        )));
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
            win: ExpressionWindow {
                step: win.step.max(1),
                ..win
            },
            dim,
            buf: Vec::new(),
            deps: Vec::new(),
            buf_start: 0,
            received: 0,
            next_frame: 0,
            conditioning,
            custom: None,
            fading: None,
            finished: false,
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
        self.win
    }

    /// Feature frames (exclusive end) needed to emit output frames up to `last` inclusive.
    fn needed(&self, last: u64) -> u64 {
        2 * (last + 1 + self.win.lookahead as u64)
    }

    fn run_window(
        &mut self,
        first: u64,
        count: usize,
        out: &mut Vec<ExpressionFrame>,
    ) -> Result<(), Error> {
        let last = first + count as u64 - 1;
        let w_first = first.saturating_sub(self.win.context as u64);
        let f_from = 2 * w_first;
        let f_to = self.needed(last);
        let a = (f_from - self.buf_start) as usize;
        let b = (f_to - self.buf_start) as usize;
        let frames = b - a;
        let feats = &self.buf[a * self.dim..b * self.dim];
        let newest = self.deps[a..b].iter().copied().max().unwrap_or(0);
        let dim = self.dim;
        let offset = (first - w_first) as usize;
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
        let keep_from = 2 * (first + count as u64).saturating_sub(self.win.context as u64);
        if keep_from > self.buf_start {
            let n = ((keep_from - self.buf_start) as usize).min(self.deps.len());
            self.buf.drain(..n * self.dim);
            self.deps.drain(..n);
            self.buf_start += n as u64;
        }
        Ok(())
    }

    fn emit_ready(&mut self, out: &mut Vec<ExpressionFrame>) -> Result<(), Error> {
        loop {
            let last = self.next_frame + self.win.step as u64 - 1;
            if self.needed(last) > self.received {
                return Ok(());
            }
            let first = self.next_frame;
            self.run_window(first, self.win.step, out)?;
            self.next_frame += self.win.step as u64;
        }
    }
}

impl StreamingStage for ExpressionStage {
    type Input = [FeatureFrame];
    type Output = ExpressionFrame;

    fn step(
        &mut self,
        input: &[FeatureFrame],
        out: &mut Vec<ExpressionFrame>,
    ) -> Result<(), Error> {
        if self.finished {
            return Err(Error::Stream(
                "expression stage: step after finish (call reset)".into(),
            ));
        }
        for f in input {
            if f.index != self.received || f.values.len() != self.dim {
                return Err(Error::Stream(format!(
                    "expression stage: got feature frame {} of width {}, expected frame {} of width {}",
                    f.index,
                    f.values.len(),
                    self.received,
                    self.dim
                )));
            }
            self.buf.extend_from_slice(&f.values);
            self.deps.push(f.newest_sample);
            self.received += 1;
        }
        self.emit_ready(out)
    }

    /// Emits the remaining output frames covering the received features; missing lookahead features are zeros.
    fn finish(&mut self, out: &mut Vec<ExpressionFrame>) -> Result<(), Error> {
        if self.finished {
            return Ok(());
        }
        let total_out = self.received / 2;
        if total_out > self.next_frame {
            let need = self.needed(total_out - 1);
            let last_dep = self.deps.last().copied().unwrap_or(0);
            while self.received < need {
                self.buf.extend(std::iter::repeat_n(0.0, self.dim));
                self.deps.push(last_dep);
                self.received += 1;
            }
            // Full steps while they fit, then one shorter window for the rest: no frames past the audio.
            let mut tmp = Vec::new();
            while self.next_frame < total_out {
                let count = ((total_out - self.next_frame) as usize).min(self.win.step);
                let first = self.next_frame;
                self.run_window(first, count, &mut tmp)?;
                self.next_frame += count as u64;
            }
            out.extend(tmp);
        }
        self.finished = true;
        Ok(())
    }

    fn reset(&mut self) {
        self.fading = None;
        self.buf.clear();
        self.deps.clear();
        self.buf_start = 0;
        self.received = 0;
        self.next_frame = 0;
        self.finished = false;
        self.non_finite_outputs = 0;
    }
}
