//! Speech encoder stage: 16 kHz samples -> 50 Hz feature frames, in windows of left context + new hop +
//! lookahead, so that live chunks see exactly what offline rendering sees.
//!
//! Three ways to compute a window, fastest first, all giving the same features (tested to 1e-4):
//! - the stream graph (`speech_encoder.stream.onnx`, with the split graphs): the front-end on the new samples,
//!   then one step of the context part on the new frame rows only, with a fixed-size state of final rows
//!   (training/adamesh_train/encoder/stream.py says why that equals the window);
//! - the split graphs: the front-end on the new samples, the context graph on the window of cached rows;
//! - the whole encoder on the window of samples.

use super::stage::{FeatureFrame, StageError, StreamingStage};
use super::timing::{self, Stage};
use super::window::{Span, StreamWindow, Window};
use crate::error::Error;
use crate::model::onnx::Input;
use crate::model::{names, OnnxModel};

/// Window geometry, in encoder frames.
pub type EncoderWindow = Window;

/// The incremental form of the encoder: the conv front-end runs once per new frame, on new samples only; the
/// context graph (position conv + band-limited transformer) runs on the window of cached frame features, or,
/// with `stream`, its streaming step graph on the new rows only.
pub struct SplitEncoder {
    pub frontend: OnnxModel,
    pub context: OnnxModel,
    /// The streaming step graph of the context part (role `speech_encoder_stream`), when the bundle has one.
    pub stream: Option<OnnxModel>,
}

struct SplitState {
    frontend: OnnxModel,
    context: OnnxModel,
    stream: Option<StreamState>,
    /// Frame-feature rows from `rows_start` on; `rows_done` frames computed so far.
    rows: Vec<f32>,
    rows_start: u64,
    rows_done: u64,
}

/// The stream graph with its state and output buffers (allocated once, reused every call).
struct StreamState {
    model: OnnxModel,
    /// Frames the output has beyond the new ones (the graph's provisional tail = the contract's lookahead).
    tail: usize,
    state_shape: [usize; 3],
    /// The state fed next (zeros at the start of a stream), and where the call writes the next one.
    state: Vec<f32>,
    next: Vec<f32>,
    next_shape: Vec<usize>,
    out: Vec<f32>,
    out_shape: Vec<usize>,
    /// Frame rows fed so far (the `past_frames` of the next call).
    fed: u64,
}

/// `past_frames` only masks frames before the stream's start (state rows reach back < 100 frames): larger
/// counts are all the same to the graph, so the value fed is capped here.
const PAST_FRAMES_CAP: u64 = 1 << 20;

impl StreamState {
    fn new(model: OnnxModel, feature_dim: usize) -> Result<StreamState, Error> {
        let meta = |key: &str| {
            model
                .info
                .metadata
                .get(key)
                .and_then(|v| v.trim().parse::<usize>().ok())
                .unwrap_or(0)
        };
        let (rows, tail) = (meta("state_rows"), meta("stream_lookahead"));
        // Sizes from the file are untrusted: a state beyond 4096 rows is not a streaming state of this design.
        // The output's tail must be the lookahead the model was made with: the frames before it are final.
        if rows == 0
            || rows > 4096
            || model.info.feature_dim != feature_dim
            || tail != model.info.lookahead
        {
            return Err(crate::error::ModelError::Contract {
                path: model.path.clone(),
                mismatch: format!(
                    "stream graph state_rows {rows} (1..=4096), feature_dim {} (speech encoder: \
                     {feature_dim}), stream_lookahead {tail} (lookahead: {})",
                    model.info.feature_dim, model.info.lookahead
                ),
            }
            .into());
        }
        let n = rows * feature_dim;
        Ok(StreamState {
            model,
            tail,
            state_shape: [1, rows, feature_dim],
            state: vec![0.0; n],
            next: Vec::with_capacity(n),
            next_shape: Vec::with_capacity(3),
            out: Vec::with_capacity(16 * feature_dim),
            out_shape: Vec::with_capacity(3),
            fed: 0,
        })
    }

    fn reset(&mut self) {
        self.state.fill(0.0);
        self.fed = 0;
    }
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

    /// Runs incrementally with the split graphs (same features up to float rounding; tested); with the
    /// stream graph too when `split.stream` is given and the window has the model's full left context (the
    /// stream's state is that context: a shorter `stream.encoder_context_frames` keeps the context graph).
    pub fn with_split(mut self, split: SplitEncoder) -> Result<Self, Error> {
        let d = self.model.info.feature_dim;
        let full_context = self.input.window().context == self.model.info.context;
        let stream = match split.stream {
            Some(m) if full_context => Some(StreamState::new(m, d)?),
            Some(_) => {
                log::info!(
                    "speech encoder: left context {} frames is not the model's {}: the context graph runs \
                     instead of the stream graph",
                    self.input.window().context,
                    self.model.info.context
                );
                None
            }
            None => None,
        };
        self.split = Some(SplitState {
            frontend: split.frontend,
            context: split.context,
            stream,
            rows: Vec::with_capacity(64 * d),
            rows_start: 0,
            rows_done: 0,
        });
        Ok(self)
    }

    pub fn is_incremental(&self) -> bool {
        self.split.is_some()
    }

    /// True when the windows run on the stream graph.
    pub fn is_streamed(&self) -> bool {
        self.split.as_ref().is_some_and(|s| s.stream.is_some())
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

    /// The stream graph for the frames `first .. first + count` of a window ending at frame `end_frame`: feeds
    /// the rows not fed yet (at most `tail` beyond the last frame: later rows cannot change these frames) and
    /// copies the frames into `out`.
    fn stream_frames(
        &mut self,
        first: u64,
        count: usize,
        end_frame: u64,
        newest_sample: u64,
        out: &mut Vec<FeatureFrame>,
    ) -> Result<(), Error> {
        let d = self.model.info.feature_dim;
        let tail = match self.split.as_ref().and_then(|s| s.stream.as_ref()) {
            Some(st) => st.tail as u64,
            None => return Err(StageError::NoSplitGraphs.into()),
        };
        let end = end_frame.min(first + count as u64 + tail);
        self.frontend_rows(end)?;
        let Some(sp) = self.split.as_mut() else {
            return Err(StageError::NoSplitGraphs.into());
        };
        let Some(st) = sp.stream.as_mut() else {
            return Err(StageError::NoSplitGraphs.into());
        };
        let n = end.saturating_sub(st.fed) as usize;
        let a = (st.fed.saturating_sub(sp.rows_start)) as usize * d;
        let rows = sp.rows.get(a..a + n * d).unwrap_or(&[]);
        let shape_ok = |shape: &[usize], frames: usize| shape == [1, frames, d];
        if n == 0
            || rows.len() != n * d
            || first + (count as u64) > end
            || end - first > n as u64 + tail
        {
            return Err(StageError::OutputShape {
                what: "speech encoder stream graph",
                model: st.model.path.clone(),
                shape: vec![1, n, d],
                input: format!(
                    "frames {first}..{} fed up to {}",
                    first + count as u64,
                    st.fed
                ),
                expected: format!("new rows up to frame {end}"),
            }
            .into());
        }
        let past = [st.fed.min(PAST_FRAMES_CAP) as i64];
        let frames_shape = [1, n, d];
        let state_shape = st.state_shape;
        let StreamState {
            model,
            state,
            next,
            next_shape,
            out: y,
            out_shape,
            ..
        } = &mut *st;
        timing::timed(Stage::EncoderContext, || {
            model.run_into(
                &[
                    Input::F32(names::FRAME_FEATURES, &frames_shape, rows),
                    Input::F32(names::STATE, &state_shape, state),
                    Input::I64(names::PAST_FRAMES, &[1], &past),
                ],
                &mut [
                    (names::LAST_HIDDEN_STATE, out_shape, y),
                    (names::STATE_OUT, next_shape, next),
                ],
            )
        })?;
        let t = n + tail as usize;
        if !shape_ok(out_shape, t) || !shape_ok(next_shape, state_shape[1]) {
            return Err(StageError::OutputShape {
                what: "speech encoder stream graph",
                model: st.model.path.clone(),
                shape: st.out_shape.clone(),
                input: format!("{n} new frames"),
                expected: format!("[1, {t}, {d}] and state [1, {}, {d}]", state_shape[1]),
            }
            .into());
        }
        std::mem::swap(&mut st.state, &mut st.next);
        st.fed = end;
        // Output row r is frame end - t + r (rows before the stream's start are frames < 0).
        for j in 0..count {
            let r = (first + j as u64 + t as u64 - end) as usize;
            let mut values = st.out[r * d..(r + 1) * d].to_vec();
            for v in values.iter_mut() {
                if !v.is_finite() {
                    *v = 0.0;
                }
            }
            out.push(FeatureFrame {
                index: first + j as u64,
                values,
                newest_sample,
            });
        }
        // The rows are fed: drop them.
        if st.fed > sp.rows_start {
            let k = ((st.fed - sp.rows_start) as usize * d).min(sp.rows.len());
            sp.rows.drain(..k);
            sp.rows_start = st.fed;
        }
        Ok(())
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
        if self.is_streamed() {
            let end_frame = (w_end - self.rf as u64) / self.hop as u64 + 1;
            self.stream_frames(first, count, end_frame, w_end - 1, out)?;
            self.input.complete(&span);
            return Ok(());
        }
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
            if let Some(st) = sp.stream.as_mut() {
                st.reset();
            }
        }
        self.input.reset();
    }
}
