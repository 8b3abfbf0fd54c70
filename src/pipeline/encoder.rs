//! Speech encoder stage: 16 kHz samples -> 50 Hz feature frames, in windows of left context + new hop +
//! lookahead, so that live chunks see exactly what offline rendering sees.

use super::stage::{FeatureFrame, StageError, StreamingStage};
use super::timing::{self, Stage};
use super::window::{Span, StreamWindow, Window};
use crate::error::Error;
use crate::model::{names, OnnxModel};

/// Window geometry, in encoder frames.
pub type EncoderWindow = Window;

/// The incremental form of the encoder: the conv front-end runs once per new frame, on new samples only; the
/// context graph (position conv + band-limited transformer) runs on the window of cached frame features.
pub struct SplitEncoder {
    pub frontend: OnnxModel,
    pub context: OnnxModel,
}

struct SplitState {
    frontend: OnnxModel,
    context: OnnxModel,
    /// Frame-feature rows from `rows_start` on; `rows_done` frames computed so far.
    rows: Vec<f32>,
    rows_start: u64,
    rows_done: u64,
}

pub struct EncoderStage {
    model: OnnxModel,
    split: Option<SplitState>,
    hop: usize,
    rf: usize,
    /// 16 kHz samples (one value per input unit; output frames are encoder frames).
    input: StreamWindow,
}

impl EncoderStage {
    pub fn new(model: OnnxModel, win: EncoderWindow) -> Self {
        let hop = model.info.hop;
        let rf = model.info.receptive_field;
        Self {
            model,
            split: None,
            hop,
            rf,
            input: StreamWindow::new(win, hop, rf, 1, 16_000 * 4),
        }
    }

    /// Runs incrementally with the split graphs (same features up to float rounding; tested).
    pub fn with_split(mut self, split: SplitEncoder) -> Self {
        self.split = Some(SplitState {
            frontend: split.frontend,
            context: split.context,
            rows: Vec::with_capacity(64 * self.model.info.feature_dim),
            rows_start: 0,
            rows_done: 0,
        });
        self
    }

    pub fn is_incremental(&self) -> bool {
        self.split.is_some()
    }

    /// Front-end rows for every frame up to `upto` (exclusive) whose samples are in the buffer.
    fn frontend_rows(&mut self, upto: u64) -> Result<(), Error> {
        let (hop, rf, d) = (self.hop as u64, self.rf as u64, self.model.info.feature_dim);
        let Some(sp) = self.split.as_mut() else {
            return Ok(());
        };
        if upto <= sp.rows_done {
            return Ok(());
        }
        let (f0, f1) = (sp.rows_done, upto);
        let seg = self.input.units(f0 * hop, (f1 - 1) * hop + rf);
        let (shape, data) = timing::timed(Stage::EncoderFrontend, || {
            sp.frontend.run(
                &[(names::INPUT_VALUES, &[1, seg.len()], seg)],
                names::FRAME_FEATURES,
            )
        })?;
        let n = (f1 - f0) as usize;
        if shape.get(1).copied() != Some(n) || data.len() != n * d {
            return Err(StageError::OutputShape {
                what: "speech encoder front-end",
                model: sp.frontend.path.clone(),
                shape,
                input: format!("{} samples", seg.len()),
                expected: format!("[1, {n}, {d}]"),
            }
            .into());
        }
        sp.rows.extend_from_slice(&data);
        sp.rows_done = f1;
        Ok(())
    }

    /// The context graph on rows [w_frame, end_frame); returns [1, T, D].
    fn context_window(
        &mut self,
        w_frame: u64,
        end_frame: u64,
    ) -> Result<(Vec<usize>, Vec<f32>), Error> {
        self.frontend_rows(end_frame)?;
        let d = self.model.info.feature_dim;
        let Some(sp) = self.split.as_mut() else {
            return Err(StageError::NoSplitGraphs.into());
        };
        let a = (w_frame - sp.rows_start) as usize * d;
        let b = (end_frame - sp.rows_start) as usize * d;
        let rows = &sp.rows[a..b];
        let t = (end_frame - w_frame) as usize;
        let r = timing::timed(Stage::EncoderContext, || {
            sp.context.run(
                &[(names::FRAME_FEATURES, &[1, t, d], rows)],
                names::LAST_HIDDEN_STATE,
            )
        })?;
        Ok(r)
    }

    pub fn feature_dim(&self) -> usize {
        self.model.info.feature_dim
    }

    /// (hop, receptive field) in samples.
    pub fn geometry(&self) -> (usize, usize) {
        (self.hop, self.rf)
    }

    pub fn window(&self) -> EncoderWindow {
        self.input.window()
    }

    fn run_window(&mut self, span: Span, out: &mut Vec<FeatureFrame>) -> Result<(), Error> {
        let (first, count) = (span.first, span.count);
        let w_end = span.end;
        let window_len = span.to - span.from;
        let (shape, data) = if self.split.is_some() {
            // Frames [w_frame, last + lookahead]: the last one ends at w_end.
            let end_frame = (w_end - self.rf as u64) / self.hop as u64 + 1;
            self.context_window(span.window_first, end_frame)?
        } else {
            let window = self.input.values(&span);
            let model = &mut self.model;
            timing::timed(Stage::EncoderContext, || {
                model.run(
                    &[(names::INPUT_VALUES, &[1, window.len()], window)],
                    names::LAST_HIDDEN_STATE,
                )
            })?
        };
        let (t, d) = (
            shape.get(1).copied().unwrap_or(0),
            shape.get(2).copied().unwrap_or(0),
        );
        let offset = span.offset();
        if d != self.model.info.feature_dim || t < offset + count {
            return Err(StageError::OutputShape {
                what: "speech encoder",
                model: self.model.path.clone(),
                shape,
                input: format!("{window_len} samples"),
                expected: format!("[1, >={}, {}]", offset + count, self.model.info.feature_dim),
            }
            .into());
        }
        for j in 0..count {
            let row = &data[(offset + j) * d..(offset + j + 1) * d];
            let mut values = row.to_vec();
            for v in values.iter_mut() {
                if !v.is_finite() {
                    *v = 0.0;
                }
            }
            out.push(FeatureFrame {
                index: first + j as u64,
                values,
                newest_sample: w_end - 1,
            });
        }
        // Drop frame-feature rows and samples no later window needs.
        if let Some(sp) = self.split.as_mut() {
            let keep = (first + count as u64).saturating_sub(self.input.window().context as u64);
            if keep > sp.rows_start {
                let n = ((keep - sp.rows_start) as usize * self.model.info.feature_dim)
                    .min(sp.rows.len());
                sp.rows.drain(..n);
                sp.rows_start = keep;
            }
        }
        self.input.complete(&span);
        Ok(())
    }
}

impl StreamingStage for EncoderStage {
    type Input<'a> = [f32];
    type Output = FeatureFrame;

    fn step(&mut self, input: &[f32], out: &mut Vec<FeatureFrame>) -> Result<(), Error> {
        if self.input.is_finished() {
            return Err(StageError::AfterFinish {
                stage: "speech encoder",
            }
            .into());
        }
        self.input.push(input);
        while let Some(span) = self.input.next_full() {
            self.run_window(span, out)?;
        }
        Ok(())
    }

    /// Emits every frame whose start lies inside the audio, padding the lookahead with silence.
    fn finish(&mut self, out: &mut Vec<FeatureFrame>) -> Result<(), Error> {
        if self.input.is_finished() {
            return Ok(());
        }
        // Every frame that saw audio, rounded up to whole 25 fps output frames (2 encoder frames each). The
        // tail runs in windows of at most `step` frames, the last one shorter: no compute on padding beyond it.
        let want_frames = self
            .input
            .received()
            .div_ceil(self.hop as u64)
            .next_multiple_of(2);
        if want_frames > self.input.next_frame() {
            self.input
                .pad_to(self.input.needed_end(want_frames - 1), 0.0);
            while let Some(span) = self.input.next_until(want_frames) {
                self.run_window(span, out)?;
            }
        }
        self.input.set_finished();
        Ok(())
    }

    fn reset(&mut self) {
        if let Some(sp) = self.split.as_mut() {
            sp.rows.clear();
            sp.rows_start = 0;
            sp.rows_done = 0;
        }
        self.input.reset();
    }
}
