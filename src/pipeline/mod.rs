//! The inference pipeline: source-rate mono audio -> 16 kHz -> speech encoder -> expression -> face frames.
//!
//! [`Pipeline`] is the whole chain behind one [`StreamingStage`]; the offline renderer and the live worker
//! drive the same object, so the same audio gives the same frames in both modes.

pub mod encoder;
pub mod expression;
pub mod expression_step;
pub mod offline;
pub mod stage;
pub mod timing;
pub mod window;

use crate::audio::resample::StreamResampler;
use crate::audio::MODEL_RATE;
use crate::config::{Config, StreamConfig};
use crate::error::{Error, ModelError};
use crate::frame::FaceState;
use crate::model::{Manifest, ModelInfo, OnnxModel, Role};
pub use encoder::{EncoderStage, EncoderWindow};
pub use expression::{ExpressionStage, ExpressionWindow, PROFILE_FADE_FRAMES};
pub use stage::{ExpressionFrame, FeatureFrame, StreamingStage};
use std::path::Path;

/// A frame out of the pipeline, before scheduling.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PipelineFrame {
    pub index: u64,
    pub face: FaceState,
    /// Source-rate stream position of the newest input sample this frame depends on.
    pub newest_source_sample: u64,
}

/// The loaded models of one pipeline.
pub struct Models {
    pub encoder: OnnxModel,
    pub expression: OnnxModel,
    /// The manifest's sha256 of each file (profiles name the model they were adapted from).
    pub encoder_sha256: String,
    pub expression_sha256: String,
    /// The pose adapter, when the manifest lists one.
    pub pose: Option<crate::pose::PoseModels>,
    /// The encoder's incremental graphs (front-end + context), when the manifest lists them for this encoder.
    pub encoder_split: Option<encoder::SplitEncoder>,
    /// The expression model's step graph and its file, when the manifest lists one for this expression model.
    pub expression_step: Option<(OnnxModel, expression_step::StepSource)>,
}

/// The profile file `setting` (config `models.profile`) selects for the models in `dir`: "none" = no
/// profile; "default" = the manifest's `profile` entry (verified), if it lists one; otherwise a path.
pub fn resolve_profile(
    dir: &Path,
    setting: &str,
) -> Result<Option<std::path::PathBuf>, ModelError> {
    match setting.trim() {
        "none" => Ok(None),
        "default" => {
            let m = Manifest::load(dir)?;
            if m.entry(Role::Profile).is_some() {
                Ok(Some(m.verified_path(Role::Profile)?))
            } else {
                Ok(None)
            }
        }
        path => Ok(Some(std::path::PathBuf::from(path))),
    }
}

/// The split encoder graphs, if the manifest lists both and they were cut from this encoder file; with the
/// stream graph when the manifest lists it too (made from the same file).
fn load_split(
    manifest: &Manifest,
    encoder: &OnnxModel,
    encoder_sha: &str,
    threads: usize,
) -> Result<Option<encoder::SplitEncoder>, ModelError> {
    let (Some(_), Some(_)) = (
        manifest.entry(Role::SpeechEncoderFrontend),
        manifest.entry(Role::SpeechEncoderContext),
    ) else {
        return Ok(None);
    };
    let load = |role| -> Result<OnnxModel, ModelError> {
        let path = manifest.verified_path(role)?;
        let m = OnnxModel::load(&path, Some(role), threads)?;
        let parent = m.info.metadata.get("parent_sha256").map(String::as_str);
        if parent.is_none_or(|p| !p.eq_ignore_ascii_case(encoder_sha)) {
            return Err(ModelError::Contract {
                path,
                mismatch: format!(
                    "was cut from speech encoder {}, but the manifest's encoder {} is {encoder_sha} \
                     (rerun `python -m adamesh_train.encoder split`)",
                    parent.unwrap_or("?"),
                    encoder.path.display()
                ),
            });
        }
        if m.info.feature_dim != encoder.info.feature_dim || m.info.hop != encoder.info.hop {
            return Err(ModelError::Contract {
                path,
                mismatch: "feature width or hop differ from the speech encoder's".into(),
            });
        }
        Ok(m)
    };
    Ok(Some(encoder::SplitEncoder {
        frontend: load(Role::SpeechEncoderFrontend)?,
        context: load(Role::SpeechEncoderContext)?,
        stream: match manifest.entry(Role::SpeechEncoderStream) {
            Some(_) => Some(load(Role::SpeechEncoderStream)?),
            None => None,
        },
    }))
}

impl Models {
    /// Loads and verifies the models listed in `<dir>/manifest.toml`, the pose adapter included when listed.
    pub fn load(dir: &Path, threads: usize) -> Result<Models, ModelError> {
        Self::load_with(dir, threads, true)
    }

    /// [`Models::load`]; the pose adapter only when `pose` (a config with pose off loads no pose models).
    pub fn load_with(dir: &Path, threads: usize, pose: bool) -> Result<Models, ModelError> {
        let manifest = Manifest::load(dir)?;
        let enc_path = manifest.verified_path(Role::SpeechEncoder)?;
        let expr_path = manifest.verified_path(Role::Expression)?;
        let encoder = OnnxModel::load(&enc_path, Some(Role::SpeechEncoder), threads)?;
        let expression = OnnxModel::load(&expr_path, Some(Role::Expression), threads)?;
        ModelInfo::check_pair(&encoder.info, &expression.info, &expr_path)?;
        let sha = |role| {
            manifest
                .entry(role)
                .map(|e| e.sha256.to_ascii_lowercase())
                .unwrap_or_default()
        };
        let encoder_split = load_split(&manifest, &encoder, &sha(Role::SpeechEncoder), threads)?;
        let expression_step =
            expression_step::load_step(&manifest, &expression, &sha(Role::Expression), threads)?;
        let pose = if pose {
            crate::pose::PoseModels::load(&manifest, threads)?
        } else {
            None
        };
        if let Some(p) = &pose {
            let want = p
                .gpt
                .info
                .metadata
                .get("encoder_sha256")
                .map(String::as_str);
            let have = sha(Role::SpeechEncoder);
            if want.is_some_and(|w| !w.eq_ignore_ascii_case(&have)) {
                return Err(ModelError::Contract {
                    path: p.gpt.path.clone(),
                    mismatch: format!(
                        "was trained on speech encoder sha256 {}, but the manifest's encoder is {have}",
                        want.unwrap_or_default()
                    ),
                });
            }
            if p.gpt.info.feature_dim != encoder.info.feature_dim {
                return Err(ModelError::Contract {
                    path: p.gpt.path.clone(),
                    mismatch: format!(
                        "expects {}-wide features, the speech encoder gives {}",
                        p.gpt.info.feature_dim, encoder.info.feature_dim
                    ),
                });
            }
        }
        Ok(Models {
            encoder,
            expression,
            encoder_sha256: sha(Role::SpeechEncoder),
            expression_sha256: sha(Role::Expression),
            pose,
            encoder_split,
            expression_step,
        })
    }
}

/// Output frames per model call in offline rendering (5.12 s): long enough that the left context is a
/// small overhead, short enough that the attention's quadratic cost stays small.
pub const OFFLINE_BATCH_FRAMES: usize = 128;

/// A profile switch for a running pipeline (see [`Pipeline::profile_sender`]).
pub struct ProfileSwitch {
    /// The expression adaptation; `None` = the base model's neutral style.
    pub expression: Option<crate::profile::ExpressionProfile>,
    /// The pose style embedding for Pose GPT; `None` = the database's default style.
    pub pose_style: Option<Vec<f32>>,
}

impl From<crate::profile::BoundProfile> for ProfileSwitch {
    fn from(p: crate::profile::BoundProfile) -> Self {
        ProfileSwitch {
            expression: p.expression,
            pose_style: p.pose_style,
        }
    }
}

/// How a pipeline built by [`Pipeline::from_config`] runs its models.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PipelineMode {
    /// `stream.hop_frames` output frames per step (live, and `render --stream-windows`).
    Live,
    /// [`Pipeline::offline`]'s batches (offline rendering).
    Offline,
}

/// The profile a pipeline was started with.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AppliedProfile {
    pub name: String,
    pub path: std::path::PathBuf,
}

/// Pending profile switches a running pipeline accepts; a sender finding the slot full gets
/// `TrySendError::Full` (overflow policy: the newest request is refused, the caller retries or reports).
pub const PROFILE_QUEUE: usize = 2;

pub struct Pipeline {
    expression_sha256: String,
    pose: Option<crate::pose::PoseStage>,
    /// Decoded head poses not yet attached to an expression frame (the pose stage's output).
    poses: Vec<crate::pose::PoseFrame>,
    /// The last step's audio and features are not through the pose stage yet ([`Pipeline::run_deferred`]).
    pose_pending: bool,
    /// Steps whose frames needed a pose not decoded yet, so the pose ran on the critical path.
    pose_early: u64,
    default_pose_style: Vec<f32>,
    /// The last head pose attached to a frame (held if a pose frame is ever missing).
    last_head: crate::frame::HeadPose,
    profiles: (
        crossbeam_channel::Sender<ProfileSwitch>,
        crossbeam_channel::Receiver<ProfileSwitch>,
    ),
    resampler: StreamResampler,
    encoder: EncoderStage,
    expression: ExpressionStage,
    source_rate: u32,
    /// This step's input resampled to 16 kHz.
    samples_16k: Vec<f32>,
    /// The input after `audio::sanitize` (reused; the pipeline accepts any f32 from a library caller).
    clean: Vec<f32>,
    /// Input samples that were not finite (-> 0) or beyond full scale (-> clamped), since creation.
    repaired_input: u64,
    feats: Vec<FeatureFrame>,
    exprs: Vec<ExpressionFrame>,
}

impl Pipeline {
    /// The one way the runtime assembles a pipeline from its config: loads the models of `cfg.models.dir`
    /// (the pose adapter only when `cfg.pose.enabled`), builds the pipeline for input at `source_rate` Hz in
    /// `mode`, applies the pose settings and binds the profile `cfg.models.profile` selects. Returns the
    /// profile applied, if any. Warm-up is left to the caller (live only).
    pub fn from_config(
        cfg: &Config,
        source_rate: u32,
        mode: PipelineMode,
    ) -> Result<(Pipeline, Option<AppliedProfile>), Error> {
        let threads = cfg.runtime.intra_threads;
        let models = Models::load_with(&cfg.models.dir, threads, cfg.pose.enabled)?;
        let mut pipeline = match mode {
            PipelineMode::Live => Pipeline::new(models, source_rate, &cfg.stream)?,
            PipelineMode::Offline => Pipeline::offline(models, source_rate, &cfg.stream)?,
        };
        pipeline.configure_pose(&cfg.pose);
        let applied = match resolve_profile(&cfg.models.dir, &cfg.models.profile)? {
            Some(path) => {
                let name = pipeline.apply_profile_file(&path, threads)?;
                Some(AppliedProfile { name, path })
            }
            None => None,
        };
        Ok((pipeline, applied))
    }

    /// Builds a pipeline for input at `source_rate` Hz, stepping `cfg.hop_frames` output frames at a time
    /// (live streaming).
    pub fn new(models: Models, source_rate: u32, cfg: &StreamConfig) -> Result<Pipeline, Error> {
        Self::with_hop(models, source_rate, cfg, cfg.hop_frames)
    }

    /// The pipeline for offline rendering: the same models, context and lookahead as live, but each model
    /// call covers [`OFFLINE_BATCH_FRAMES`] output frames. Both models see exactly the context they see live
    /// (band-limited attention), so the frames equal the live ones up to float rounding (tested); the context
    /// is paid once per batch instead of once per 40 ms.
    /// Models that do not declare a bounded receptive field ([`ModelInfo::window_independent`]) keep the
    /// live windows, so the frames stay those of `live`.
    pub fn offline(
        models: Models,
        source_rate: u32,
        cfg: &StreamConfig,
    ) -> Result<Pipeline, Error> {
        let batch = models.encoder.info.window_independent()
            && models.expression.info.window_independent()
            && cfg.encoder_context_frames.is_none()
            && cfg.expression_context_frames.is_none();
        if !batch {
            log::info!(
                "offline render runs in the live windows: the models do not declare a bounded receptive field"
            );
        }
        let hop = if batch {
            OFFLINE_BATCH_FRAMES
        } else {
            cfg.hop_frames
        };
        Self::with_hop(models, source_rate, cfg, hop)
    }

    /// True when this pipeline runs batched windows (offline rendering of window-independent models).
    pub fn is_batched(&self) -> bool {
        self.expression.window().step >= OFFLINE_BATCH_FRAMES
    }

    fn with_hop(
        models: Models,
        source_rate: u32,
        cfg: &StreamConfig,
        hop_frames: usize,
    ) -> Result<Pipeline, Error> {
        let enc_info = models.encoder.info.clone();
        let expr_info = models.expression.info.clone();
        let frame_ms = 1000 / enc_info.frame_rate.max(1) as u64;
        let lookahead_enc = (cfg.lookahead_ms as u64).div_ceil(frame_ms) as usize;
        let enc_win = EncoderWindow {
            context: cfg.encoder_context_frames.unwrap_or(enc_info.context),
            step: 2 * hop_frames,
            lookahead: lookahead_enc,
        };
        let expr_win = ExpressionWindow {
            context: cfg.expression_context_frames.unwrap_or(expr_info.context),
            step: hop_frames,
            lookahead: expr_info.lookahead,
        };
        let (pose, default_pose_style) = match models.pose {
            Some(p) => {
                let style = p.db.embedding(p.db.default_entry()).to_vec();
                let mel = crate::pose::mel::MelStream::new(p.mel()?);
                let sampling = p.default_sampling(0);
                let stage =
                    crate::pose::PoseStage::new(p.gpt, p.decoder, mel, style.clone(), sampling)?;
                (Some(stage), style)
            }
            None => (None, Vec::new()),
        };
        Ok(Pipeline {
            expression_sha256: models.expression_sha256.clone(),
            pose,
            poses: Vec::with_capacity(64),
            pose_pending: false,
            pose_early: 0,
            default_pose_style,
            last_head: Default::default(),
            profiles: crossbeam_channel::bounded(PROFILE_QUEUE),
            resampler: StreamResampler::new(source_rate, MODEL_RATE)?,
            encoder: match models.encoder_split {
                Some(split) => EncoderStage::new(models.encoder, enc_win).with_split(split)?,
                None => EncoderStage::new(models.encoder, enc_win),
            },
            // Offline batches keep the window graph: one call per 128 frames beats 128 step calls.
            expression: match models.expression_step {
                Some((step, source)) if hop_frames < OFFLINE_BATCH_FRAMES => {
                    ExpressionStage::new(models.expression, expr_win).with_step(step, source)
                }
                _ => ExpressionStage::new(models.expression, expr_win),
            },
            source_rate,
            samples_16k: Vec::with_capacity(4096),
            clean: Vec::with_capacity(4096),
            repaired_input: 0,
            feats: Vec::with_capacity(16),
            exprs: Vec::with_capacity(8),
        })
    }

    /// Runs one full step on silence and resets, so the first live frame does not pay for ONNX Runtime's lazy
    /// initialisation (first-run allocations, kernel selection).
    pub fn warm_up(&mut self) -> Result<(), Error> {
        let mut out = Vec::new();
        let silence = vec![0.0f32; self.source_rate as usize / 2];
        self.step(&silence, &mut out)?;
        self.reset();
        Ok(())
    }

    /// The same pipeline for another input rate (a reopened device); the stream state is reset.
    pub fn with_source_rate(mut self, rate: u32) -> Result<Pipeline, Error> {
        self.resampler = StreamResampler::new(rate, MODEL_RATE)?;
        self.source_rate = rate;
        self.reset();
        Ok(self)
    }

    /// Where to send profile switches while the pipeline runs on another thread: applied at the start of the
    /// next step, cross-faded, without a gap in the frames. Build the [`ProfileSwitch`] off the inference
    /// thread (loading a merged model takes a while).
    pub fn profile_sender(&self) -> crossbeam_channel::Sender<ProfileSwitch> {
        self.profiles.0.clone()
    }

    /// Applies a profile now (before the stream starts, or from the thread that owns the pipeline). A pose
    /// style of the wrong width is refused with a log line (the previous style stays).
    pub fn set_profile(&mut self, switch: ProfileSwitch) {
        self.expression.set_profile(switch.expression);
        if let Some(pose) = self.pose.as_mut() {
            let style = switch
                .pose_style
                .as_deref()
                .unwrap_or(&self.default_pose_style);
            if let Err(e) = pose.set_style(style) {
                log::warn!("profile switch: {e}");
            }
        }
    }

    /// Pose settings: off (neutral head: the pose stage is dropped; [`Pipeline::from_config`] does not load
    /// the pose models at all then), or the sampling temperature / top-k / seed.
    pub fn configure_pose(&mut self, cfg: &crate::config::PoseConfig) {
        if !cfg.enabled {
            self.pose = None;
            return;
        }
        if let Some(p) = self.pose.as_mut() {
            p.configure_sampling(cfg.temperature, cfg.top_k, cfg.seed);
        }
    }

    /// The Pose GPT's style width, when the pose adapter runs.
    pub fn pose_style_width(&self) -> Option<usize> {
        self.pose.as_ref().map(|p| p.geometry().style_dim)
    }

    /// True when the pose adapter runs.
    pub fn has_pose(&self) -> bool {
        self.pose.is_some()
    }

    /// What binding a profile needs of this pipeline's base expression model; bind with
    /// [`crate::profile::Profile::expression_for`] on any thread, then send the switch.
    pub fn expression_base(&self) -> crate::profile::ExpressionBase {
        let m = self.expression.base_model();
        crate::profile::ExpressionBase {
            info: m.info.clone(),
            path: m.path.clone(),
            sha256: self.expression_sha256.clone(),
            step: self.expression.step_source().cloned(),
        }
    }

    /// What binding a profile for this pipeline needs (send it to another thread and bind there with
    /// [`crate::profile::ProfileTarget::bind`]).
    pub fn profile_target(&self, threads: usize) -> crate::profile::ProfileTarget {
        crate::profile::ProfileTarget {
            expression: self.expression_base(),
            pose_style_width: self.pose_style_width(),
            threads,
        }
    }

    /// Reads a profile file, binds it to this pipeline's models and applies it now, without a cross-fade (the
    /// start of a stream); returns its name.
    pub fn apply_profile_file(&mut self, path: &Path, threads: usize) -> Result<String, Error> {
        let bound = self.profile_target(threads).bind(path)?;
        let name = bound.name.clone();
        self.set_profile_now(bound.into());
        Ok(name)
    }

    /// Applies a profile now without a cross-fade (the start of a stream; `adamesh serve` readies a reused
    /// pipeline for its next session with it).
    pub fn set_profile_now(&mut self, switch: ProfileSwitch) {
        self.set_profile(switch);
        self.expression.end_fade();
    }

    pub fn source_rate(&self) -> u32 {
        self.source_rate
    }

    /// Algorithmic latency in seconds: for the first frame of each inference step, the audio after the frame's
    /// time stamp that must be captured before the frame can be computed (the step, the expression model's
    /// lookahead, the encoder's lookahead and receptive field). Compute time comes on top.
    pub fn algorithmic_latency(&self) -> f64 {
        let enc = self.encoder.window();
        let expr = self.expression.window();
        let (hop, rf) = self.encoder.geometry();
        // Frame n (first of a step of s frames) needs output frames up to n+s-1 plus lookahead A, i.e. encoder
        // frames up to 2(n+s+A)-1, plus the encoder's lookahead L: samples up to (2(n+s+A)-1+L)*hop + rf,
        // measured from sample 2n*hop (the frame's time stamp).
        let enc_last = 2 * (expr.step + expr.lookahead) as i64 - 1 + enc.lookahead as i64;
        let samples = enc_last * hop as i64 + rf as i64;
        samples as f64 / MODEL_RATE as f64
    }

    pub fn encoder_window(&self) -> EncoderWindow {
        self.encoder.window()
    }

    pub fn expression_window(&self) -> ExpressionWindow {
        self.expression.window()
    }

    /// True when the expression stage runs the step graph now (one call per output frame with caches).
    pub fn expression_is_stepped(&self) -> bool {
        self.expression.is_stepped()
    }

    /// Input samples repaired before resampling (non-finite -> 0, beyond full scale -> clamped).
    pub fn repaired_input_samples(&self) -> u64 {
        self.repaired_input
    }

    /// Expression outputs that were not finite (replaced by 0).
    pub fn non_finite_outputs(&self) -> u64 {
        self.expression.non_finite_outputs()
    }

    /// Feeds this step's audio and features to the pose stage; `finish_at` = the end of the stream (total
    /// output frames), when known.
    fn run_pose(&mut self, finish_at: Option<u64>) -> Result<(), Error> {
        let Some(pose) = self.pose.as_mut() else {
            return Ok(());
        };
        let input = crate::pose::PoseInput {
            audio_16k: &self.samples_16k,
            features: &self.feats,
        };
        pose.step(&input, &mut self.poses)?;
        if finish_at.is_some() {
            pose.finish(&mut self.poses)?;
        }
        Ok(())
    }

    /// The part of a step a frame waits for: resample, encoder, expression; the frames in `out`. The pose stage's
    /// work on this step's audio and features (the poses of later frames: token n's audio ends where its frames
    /// start) is left pending for [`Pipeline::run_deferred`], which the caller runs after sending the frames, so
    /// Pose GPT and the VQ decoder are off the critical path. The frames are the same as [`StreamingStage::step`]'s:
    /// the next step runs a pending pose first, and a frame whose pose is not decoded yet (larger steps than one
    /// token's lead) runs it before the frame is emitted.
    pub fn step_critical(
        &mut self,
        input: &[f32],
        out: &mut Vec<PipelineFrame>,
    ) -> Result<(), Error> {
        self.run_deferred()?;
        while let Ok(switch) = self.profiles.1.try_recv() {
            self.set_profile(switch);
        }
        self.samples_16k.clear();
        // Every source already repairs its samples (WAV reader, capture ring), so this is one read-only pass;
        // it keeps a library caller's NaN / inf / huge values from overflowing the resampler's FFT (which panics
        // inside rubato), copying only input that needs repair.
        let input = if input.iter().all(|v| v.abs() <= 1.0) {
            input
        } else {
            self.clean.clear();
            self.clean.extend_from_slice(input);
            let (non_finite, clipped) = crate::audio::sanitize(&mut self.clean);
            self.repaired_input += non_finite + clipped;
            &self.clean
        };
        let (resampler, samples) = (&mut self.resampler, &mut self.samples_16k);
        timing::timed(timing::Stage::Resample, || resampler.push(input, samples))?;
        if self.samples_16k.is_empty() {
            return Ok(());
        }
        self.feats.clear();
        self.encoder.step(&self.samples_16k, &mut self.feats)?;
        self.pose_pending = self.pose.is_some();
        if !self.feats.is_empty() {
            self.expression.step(&self.feats, &mut self.exprs)?;
            let missing_pose = self
                .exprs
                .iter()
                .any(|e| !self.poses.iter().any(|p| p.index == e.index));
            if self.pose_pending && missing_pose {
                self.pose_early += 1;
                self.run_deferred()?;
            }
            self.drain_exprs(out);
        }
        Ok(())
    }

    /// Steps (since creation) whose frames needed a pose that was not decoded yet, so that the pose stage ran
    /// before the frames were emitted (on the critical path): 0 in steady state with one-frame steps.
    pub fn early_pose_runs(&self) -> u64 {
        self.pose_early
    }

    /// Runs the pose stage on the last [`Pipeline::step_critical`]'s audio and features, if not done yet.
    pub fn run_deferred(&mut self) -> Result<(), Error> {
        if !std::mem::take(&mut self.pose_pending) {
            return Ok(());
        }
        self.run_pose(None)
    }

    fn drain_exprs(&mut self, out: &mut Vec<PipelineFrame>) {
        for e in self.exprs.drain(..) {
            let newest = (((e.newest_sample + 1) as u128 * self.source_rate as u128)
                .div_ceil(MODEL_RATE as u128) as u64)
                .saturating_sub(1);
            if self.pose.is_some() {
                if let Some(h) = crate::pose::take_pose(&mut self.poses, e.index) {
                    self.last_head = h;
                }
            }
            out.push(PipelineFrame {
                index: e.index,
                face: FaceState {
                    weights: e.weights,
                    head: self.last_head,
                },
                newest_source_sample: newest,
            });
        }
    }
}

impl StreamingStage for Pipeline {
    type Input<'a> = [f32];
    type Output = PipelineFrame;

    /// One step: [`Pipeline::step_critical`], then [`Pipeline::run_deferred`].
    fn step(&mut self, input: &[f32], out: &mut Vec<PipelineFrame>) -> Result<(), Error> {
        self.step_critical(input, out)?;
        self.run_deferred()
    }

    fn finish(&mut self, out: &mut Vec<PipelineFrame>) -> Result<(), Error> {
        self.run_deferred()?;
        self.samples_16k.clear();
        self.resampler.finish(&mut self.samples_16k)?;
        self.feats.clear();
        self.encoder.step(&self.samples_16k, &mut self.feats)?;
        self.encoder.finish(&mut self.feats)?;
        self.expression.step(&self.feats, &mut self.exprs)?;
        self.expression.finish(&mut self.exprs)?;
        let total = self.exprs.last().map(|e| e.index + 1);
        self.run_pose(total)?;
        self.drain_exprs(out);
        Ok(())
    }

    fn reset(&mut self) {
        // A rebuilt resampler cannot fail for a rate that built once.
        let _ = self.resampler.reset();
        self.encoder.reset();
        self.expression.reset();
        if let Some(p) = self.pose.as_mut() {
            p.reset();
        }
        self.poses.clear();
        self.pose_pending = false;
        self.last_head = Default::default();
        self.samples_16k.clear();
        self.feats.clear();
        self.exprs.clear();
    }
}
