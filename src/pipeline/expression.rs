//! Expression stage: 50 Hz encoder features -> 52 ARKit weights at 25 fps, in windows of context + new frames +
//! lookahead (in output frames), matching how the model was trained.
//!
//! With the bundle's step graph ([`super::expression_step`]; [`ExpressionStage::with_step`]) each output frame is
//! one call on its two feature frames and rolling caches instead of a window of context + 1 frames: the same
//! frames (the window's context covers the model's receptive field, which `with_step` requires), at a fraction of
//! the cost. A profile runs its own step graph (its merged weights in the base step graph) or, if it has a merged
//! model that could not become one, its merged window model. After a switch the new profile runs windows while
//! its caches are filled from the buffered feature history (the window's context), a few frames per emitted
//! frame, then steps: every frame is the one the window path gives.

use super::expression_step::{StepCache, StepSource};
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
    /// The step graph path, when the bundle has one and the window allows it.
    step: Option<Stepper>,
}

/// The step graph path: the base step graph, the active profile's own (None = the base one) and the caches of
/// the active profile. A profile with a merged window model but no step graph runs windows (`windowed`).
struct Stepper {
    base: OnnxModel,
    source: StepSource,
    custom: Option<OnnxModel>,
    windowed: bool,
    cache: StepCache,
    /// After a switch: the next buffered frame the caches still have to take in (None = warm). Until they are
    /// warm the active profile runs windows; each emitted frame advances the caches by [`WARM_STEPS_PER_FRAME`].
    warm_from: Option<u64>,
}

/// Step calls per emitted frame that fill a new profile's caches from the feature history after a switch: 8
/// covers the 32-frame context within the 5-frame cross-fade (the caches gain 7 frames on the stream per
/// frame), so a switch costs about what the two windows of a fade did instead of 32 step calls at once.
const WARM_STEPS_PER_FRAME: u64 = 8;

/// Output frames over which a profile switch cross-fades (200 ms): no jump in the face.
pub const PROFILE_FADE_FRAMES: u32 = 5;

struct Fade {
    model: Option<OnnxModel>,
    conditioning: BTreeMap<String, Vec<f32>>,
    left: u32,
    /// In step mode: the old profile's step graph (None = the base one) and caches, which keep rolling; None
    /// when the old profile runs windows.
    step: Option<(Option<OnnxModel>, StepCache)>,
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

/// Runs the span's output frames one by one on a step graph; returns their [count, 52] values.
fn steps(
    input: &StreamWindow,
    model: &mut OnnxModel,
    cache: &mut StepCache,
    conditioning: &BTreeMap<String, Vec<f32>>,
    span: &Span,
    dim: usize,
) -> Result<Vec<f32>, Error> {
    let t0 = std::time::Instant::now();
    let mut data = vec![0.0f32; span.count * arkit::COUNT];
    let hop = FEATURES_PER_FRAME as u64;
    let mut result = Ok(());
    for j in 0..span.count {
        let f = span.first + j as u64;
        let feats = input.units(f * hop, (f + 1) * hop);
        match cache.run(model, conditioning, feats, dim) {
            Ok(row) => data[j * arkit::COUNT..(j + 1) * arkit::COUNT].copy_from_slice(row),
            Err(e) => {
                result = Err(e);
                break;
            }
        }
    }
    timing::add_since(timing::Stage::Expression, t0);
    result?;
    Ok(data)
}

/// Runs a window graph once on a zero window of `frames` output frames (the live window: context + step), so
/// that ONNX Runtime's lazy first-run work happens off the inference thread (a profile's merged model, bound on
/// a profile thread).
pub fn warm_up_window(model: &mut OnnxModel, frames: usize) -> Result<(), Error> {
    let dim = model.info.feature_dim;
    let conditioning: BTreeMap<String, Vec<f32>> = model
        .info
        .conditioning
        .iter()
        .map(|(k, &w)| (k.clone(), vec![0.0; w]))
        .collect();
    let n = FEATURES_PER_FRAME * frames.max(1);
    infer(
        model,
        &conditioning,
        &vec![0.0; n * dim],
        n,
        dim,
        frames.max(1),
    )?;
    Ok(())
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
            step: None,
        }
    }

    /// Runs one output frame per call on `step` (the base model's step graph, checked against it with
    /// [`super::expression_step::check_fits`]; `source` its file) when the window's frames are those of a
    /// whole-stream pass: no lookahead and a context that covers the declared receptive field (any step: a
    /// window of several frames becomes as many calls). Otherwise (or when the caches cannot be made) the stage
    /// keeps its windows and says so in the log.
    pub fn with_step(mut self, step: OnnxModel, source: StepSource) -> Self {
        let win = self.input.window();
        let rf = self.model.info.receptive_field_frames;
        if win.lookahead != 0 || rf.is_none_or(|rf| rf > win.context) {
            log::info!(
                "expression: windows of {} context frames (the step graph needs a context >= the receptive \
                 field {rf:?} and no lookahead)",
                win.context
            );
            return self;
        }
        match StepCache::new(&step) {
            Ok(cache) => {
                self.step = Some(Stepper {
                    base: step,
                    source,
                    custom: None,
                    windowed: false,
                    cache,
                    warm_from: None,
                })
            }
            Err(e) => log::warn!("expression: step graph not used: {e}"),
        }
        self
    }

    /// True when the active profile runs the step graph now (not windows: no step graph, a merged model without
    /// one, or caches still filling after a switch).
    pub fn is_stepped(&self) -> bool {
        self.step
            .as_ref()
            .is_some_and(|st| !st.windowed && st.warm_from.is_none())
    }

    /// The base step graph's file, when the stage runs it (profiles build theirs from it).
    pub fn step_source(&self) -> Option<&StepSource> {
        self.step.as_ref().map(|st| &st.source)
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
        let (model, step_model, conditioning) = match profile {
            Some(p) => (p.model, p.step_model, p.conditioning),
            None => (
                None,
                None,
                self.conditioning
                    .iter()
                    .map(|(k, v)| (k.clone(), vec![0.0; v.len()]))
                    .collect(),
            ),
        };
        let windowed = model.is_some() && step_model.is_none();
        let old_model = std::mem::replace(&mut self.custom, model);
        let old_cond = std::mem::replace(&mut self.conditioning, conditioning);
        let next = self.input.next_frame();
        // The first buffered frame the new caches must take in: the window's context before the next frame.
        let warm_from = (FEATURES_PER_FRAME as u64 * next)
            .min(self.input.start())
            .div_ceil(FEATURES_PER_FRAME as u64)
            .max(next.saturating_sub(self.input.window().context as u64));
        let old_step = match self.step.as_mut() {
            Some(st) => {
                let old_custom = std::mem::replace(&mut st.custom, step_model);
                // A profile whose caches were still filling fades out in windows.
                let old_windowed =
                    std::mem::replace(&mut st.windowed, windowed) || st.warm_from.is_some();
                st.warm_from = (!windowed && warm_from < next).then_some(warm_from);
                if windowed {
                    log::warn!(
                        "expression: the profile's merged model has no step graph; it runs in windows"
                    );
                }
                // Same geometry: the profile's step graph is the base one with other weights.
                let fresh = st.cache.fresh();
                let old_cache = std::mem::replace(&mut st.cache, fresh);
                (!old_windowed).then_some((old_custom, old_cache))
            }
            None => None,
        };
        self.fading = Some(Fade {
            model: old_model,
            conditioning: old_cond,
            left: PROFILE_FADE_FRAMES,
            step: old_step,
        });
    }

    /// Advances the active profile's caches over the buffered frames before `upto` (the next frame to emit), at
    /// most [`WARM_STEPS_PER_FRAME`] per frame of `frames`; true when they are warm (caught up with `upto`).
    fn warm(&mut self, upto: u64, frames: usize) -> Result<bool, Error> {
        let Some(st) = self.step.as_mut() else {
            return Ok(false);
        };
        let Some(from) = st.warm_from else {
            return Ok(!st.windowed);
        };
        let hop = FEATURES_PER_FRAME as u64;
        let until = upto.min(from + WARM_STEPS_PER_FRAME * frames as u64);
        let model = st.custom.as_mut().unwrap_or(&mut st.base);
        let t0 = std::time::Instant::now();
        let mut result = Ok(());
        for f in from..until {
            let feats = self.input.units(f * hop, (f + 1) * hop);
            if let Err(e) = st.cache.run(model, &self.conditioning, feats, self.dim) {
                result = Err(e);
                break;
            }
        }
        timing::add_since(timing::Stage::Expression, t0);
        result?;
        st.warm_from = (until < upto).then_some(until);
        Ok(st.warm_from.is_none())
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
        let warm = self.warm(first, count)?;
        let frames = span.to - span.from;
        let feats = self.input.values(&span);
        let newest = self.deps[span.from..span.to]
            .iter()
            .copied()
            .max()
            .unwrap_or(0);
        let dim = self.dim;
        let offset = span.offset();
        // Each path's values and the row of the span's first frame in them (windows: after the context).
        let (mut data, row0) = match self.step.as_mut().filter(|_| warm) {
            Some(st) => {
                let model = st.custom.as_mut().unwrap_or(&mut st.base);
                let d = steps(
                    &self.input,
                    model,
                    &mut st.cache,
                    &self.conditioning,
                    &span,
                    dim,
                )?;
                (d, 0)
            }
            None => {
                let model = self.custom.as_mut().unwrap_or(&mut self.model);
                let d = infer(
                    model,
                    &self.conditioning,
                    feats,
                    frames,
                    dim,
                    offset + count,
                )?;
                (d, offset)
            }
        };
        if let Some(fade) = self.fading.as_mut() {
            let (old, old0) = match (fade.step.as_mut(), self.step.as_mut()) {
                (Some((custom, cache)), Some(st)) => {
                    let model = custom.as_mut().unwrap_or(&mut st.base);
                    let d = steps(&self.input, model, cache, &fade.conditioning, &span, dim)?;
                    (d, 0)
                }
                _ => {
                    let model = fade.model.as_mut().unwrap_or(&mut self.model);
                    let d = infer(
                        model,
                        &fade.conditioning,
                        feats,
                        frames,
                        dim,
                        offset + count,
                    )?;
                    (d, offset)
                }
            };
            for j in 0..count {
                // Linear cross-fade: frame k after the switch is (k + 1) / (N + 1) new.
                let k = PROFILE_FADE_FRAMES.saturating_sub(fade.left) + 1;
                let a = (k as f32 / (PROFILE_FADE_FRAMES + 1) as f32).min(1.0);
                let (r, ro) = ((row0 + j) * arkit::COUNT, (old0 + j) * arkit::COUNT);
                for (n, o) in data[r..r + arkit::COUNT]
                    .iter_mut()
                    .zip(&old[ro..ro + arkit::COUNT])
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
            let row = &data[(row0 + j) * arkit::COUNT..(row0 + j + 1) * arkit::COUNT];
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
        if let Some(st) = self.step.as_mut() {
            st.cache.reset();
            st.warm_from = None;
        }
    }
}
