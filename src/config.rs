//! Every setting in one TOML file (`--config`), validated with messages that name the field.

use crate::error::ConfigError;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, Default, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    pub models: ModelsConfig,
    pub audio: AudioConfig,
    pub stream: StreamConfig,
    pub pose: PoseConfig,
    pub scheduler: SchedulerConfig,
    pub runtime: RuntimeConfig,
}

#[derive(Debug, Clone, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct PoseConfig {
    /// Run the pose adapter when the manifest lists pose models (false = neutral head).
    pub enabled: bool,
    /// Sampling temperature; None = the Pose GPT's metadata default. <= 0 = greedy.
    pub temperature: Option<f32>,
    /// Top-k; None = the model's default; 1 = greedy.
    pub top_k: Option<usize>,
    /// Sampling seed (the same seed and audio give the same head motion).
    pub seed: u64,
}

impl Default for PoseConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            temperature: None,
            top_k: None,
            seed: 0,
        }
    }
}

#[derive(Debug, Clone, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct ModelsConfig {
    /// Folder with manifest.toml and the ONNX files.
    pub dir: PathBuf,
    /// Personal profile: "default" = the profile the manifest lists (role `profile`; none listed = the
    /// neutral style), "none" = the neutral style, anything else = a profile file's path.
    pub profile: String,
}

#[derive(Debug, Clone, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct AudioConfig {
    /// Audio host the microphone is opened on: auto (ALSA, then PulseAudio: the first that has the device),
    /// alsa, pulseaudio.
    pub host: crate::audio::host::AudioHost,
    /// Input device name (substring of its id or description); None = the default input.
    pub device: Option<String>,
    /// Capacity of the capture ring, seconds.
    pub ring_seconds: f32,
    /// Audio waiting beyond this is dropped (oldest first) so latency cannot grow, milliseconds.
    pub max_backlog_ms: u32,
    /// Capture block (device period) to ask for, milliseconds (the device may round it); also the block of a
    /// paced file (`live --wav`). A frame's newest sample waits up to one block: smaller is less latency.
    pub block_ms: u32,
}

#[derive(Debug, Clone, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct StreamConfig {
    /// Encoder lookahead: audio after a frame the encoder may see, milliseconds (multiple of 20).
    pub lookahead_ms: u32,
    /// Output frames (40 ms) per inference step: 1 or 2.
    pub hop_frames: usize,
    /// Encoder left context in 50 Hz frames; None = the model's trained context.
    pub encoder_context_frames: Option<usize>,
    /// Expression left context in 25 fps frames; None = the model's trained context.
    pub expression_context_frames: Option<usize>,
}

#[derive(Debug, Clone, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct SchedulerConfig {
    /// Output frame rate.
    pub fps: f64,
    /// Frames are shown at capture time + this delay, milliseconds; None (default) = the pipeline's algorithmic
    /// latency (lookahead + chunking) + `playout_margin_ms`. A fixed delay below the algorithmic latency + 10 ms
    /// is refused when the live pipeline is built (every frame would be late).
    pub playout_delay_ms: Option<f64>,
    /// Margin for compute time and callback jitter on top of the algorithmic latency, milliseconds.
    pub playout_margin_ms: f64,
    /// A missing frame is held this long, then the face decays toward neutral, milliseconds.
    pub hold_ms: f64,
    /// Time constant of the decay toward neutral, milliseconds.
    pub decay_ms: f64,
    /// Capacity of the worker -> scheduler frame queue (frames). Full: the oldest frame is dropped.
    pub queue_frames: usize,
}

#[derive(Debug, Clone, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct RuntimeConfig {
    /// ONNX Runtime intra-op threads per session.
    pub intra_threads: usize,
    /// Print p50/p99 latency, late frames and CPU share once a second.
    pub stats: bool,
    /// Run the frame scheduler at this SCHED_FIFO priority where the OS allows it (0 = normal priority).
    pub scheduler_rt_priority: i32,
}

impl Default for ModelsConfig {
    fn default() -> Self {
        Self {
            dir: PathBuf::from("models"),
            profile: "default".into(),
        }
    }
}

impl Default for AudioConfig {
    fn default() -> Self {
        Self {
            host: crate::audio::host::AudioHost::Auto,
            device: None,
            ring_seconds: 2.0,
            max_backlog_ms: 400,
            block_ms: crate::audio::capture::DEFAULT_BLOCK_MS,
        }
    }
}

impl Default for StreamConfig {
    fn default() -> Self {
        Self {
            lookahead_ms: 80,
            hop_frames: 1,
            encoder_context_frames: None,
            expression_context_frames: None,
        }
    }
}

impl Default for SchedulerConfig {
    fn default() -> Self {
        Self {
            fps: crate::frame::FPS,
            playout_delay_ms: None,
            playout_margin_ms: 30.0,
            hold_ms: 200.0,
            decay_ms: 300.0,
            queue_frames: 64,
        }
    }
}

impl Default for RuntimeConfig {
    fn default() -> Self {
        Self {
            intra_threads: 1,
            stats: false,
            scheduler_rt_priority: 20,
        }
    }
}

fn invalid(field: &'static str, reason: impl Into<String>) -> ConfigError {
    ConfigError::Invalid {
        field,
        reason: reason.into(),
    }
}

impl Config {
    /// Reads and validates a config file.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        let cfg: Config = toml::from_str(&text).map_err(|e| ConfigError::Parse {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.models.profile.trim().is_empty() {
            return Err(invalid(
                "models.profile",
                "is empty (use \"default\", \"none\" or a file path)",
            ));
        }
        if let Some(t) = self.pose.temperature {
            if !t.is_finite() || t > 10.0 {
                return Err(invalid(
                    "pose.temperature",
                    format!("{t} must be finite and at most 10"),
                ));
            }
        }
        let a = &self.audio;
        if !(0.1..=30.0).contains(&a.ring_seconds) {
            return Err(invalid(
                "audio.ring_seconds",
                format!("{} is outside 0.1..=30", a.ring_seconds),
            ));
        }
        if !(1..=50).contains(&a.block_ms) {
            return Err(invalid(
                "audio.block_ms",
                format!("{} ms is outside 1..=50", a.block_ms),
            ));
        }
        if a.max_backlog_ms < 50 {
            return Err(invalid(
                "audio.max_backlog_ms",
                format!("{} ms is below the minimum 50 ms", a.max_backlog_ms),
            ));
        }
        let ring_ms = f64::from(a.ring_seconds) * 1000.0;
        if f64::from(a.max_backlog_ms) > ring_ms {
            return Err(invalid(
                "audio.max_backlog_ms",
                format!(
                    "{} ms does not fit in the capture ring (audio.ring_seconds = {} s holds {ring_ms:.0} ms): \
                     raise audio.ring_seconds to at least {} or lower audio.max_backlog_ms to at most {ring_ms:.0}",
                    a.max_backlog_ms,
                    a.ring_seconds,
                    f64::from(a.max_backlog_ms) / 1000.0
                ),
            ));
        }
        let s = &self.stream;
        if !s.lookahead_ms.is_multiple_of(20) || s.lookahead_ms > 1000 {
            return Err(invalid(
                "stream.lookahead_ms",
                format!(
                    "{} must be a multiple of 20 ms (one encoder frame), at most 1000",
                    s.lookahead_ms
                ),
            ));
        }
        if !(1..=2).contains(&s.hop_frames) {
            return Err(invalid(
                "stream.hop_frames",
                format!("{} must be 1 or 2", s.hop_frames),
            ));
        }
        if s.encoder_context_frames.is_some_and(|c| c > 500) {
            return Err(invalid(
                "stream.encoder_context_frames",
                "at most 500 (10 s)",
            ));
        }
        if s.expression_context_frames.is_some_and(|c| c > 250) {
            return Err(invalid(
                "stream.expression_context_frames",
                "at most 250 (10 s)",
            ));
        }
        let sc = &self.scheduler;
        if !(sc.fps.is_finite() && (1.0..=240.0).contains(&sc.fps)) {
            return Err(invalid(
                "scheduler.fps",
                format!("{} is outside 1..=240", sc.fps),
            ));
        }
        if sc
            .playout_delay_ms
            .is_some_and(|d| !(d.is_finite() && (0.0..=2000.0).contains(&d)))
        {
            return Err(invalid(
                "scheduler.playout_delay_ms",
                "must be within 0..=2000",
            ));
        }
        if !(sc.playout_margin_ms.is_finite() && (0.0..=1000.0).contains(&sc.playout_margin_ms)) {
            return Err(invalid(
                "scheduler.playout_margin_ms",
                "must be within 0..=1000",
            ));
        }
        if !(sc.hold_ms.is_finite() && sc.hold_ms >= 0.0) {
            return Err(invalid("scheduler.hold_ms", "must be >= 0"));
        }
        if !(sc.decay_ms.is_finite() && sc.decay_ms > 0.0) {
            return Err(invalid("scheduler.decay_ms", "must be > 0"));
        }
        if !(4..=4096).contains(&sc.queue_frames) {
            return Err(invalid("scheduler.queue_frames", "must be within 4..=4096"));
        }
        if !(0..=99).contains(&self.runtime.scheduler_rt_priority) {
            return Err(invalid(
                "runtime.scheduler_rt_priority",
                "must be within 0..=99",
            ));
        }
        if !(1..=16).contains(&self.runtime.intra_threads) {
            return Err(invalid("runtime.intra_threads", "must be within 1..=16"));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_round_trip() {
        let c = Config::default();
        c.validate().unwrap();
        let text = toml::to_string(&c).unwrap();
        let back: Config = toml::from_str(&text).unwrap();
        assert_eq!(back, c);
    }

    #[test]
    fn shipped_default_file_equals_defaults() {
        let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/default.toml");
        assert_eq!(Config::load(&p).unwrap(), Config::default());
    }

    #[test]
    fn errors_name_the_field() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c.toml");
        std::fs::write(&p, "[stream]\nlookahead_ms = 30\n").unwrap();
        let e = Config::load(&p).unwrap_err();
        assert!(e.to_string().contains("stream.lookahead_ms"), "{e}");
        std::fs::write(&p, "[stream]\nlookahed_ms = 40\n").unwrap();
        let e = Config::load(&p).unwrap_err();
        assert!(e.to_string().contains("lookahed_ms"), "{e}");
        std::fs::write(&p, "[scheduler]\nfps = 0\n").unwrap();
        assert!(Config::load(&p)
            .unwrap_err()
            .to_string()
            .contains("scheduler.fps"));
        // A capture ring smaller than the backlog it must hold is refused, naming both fixes.
        std::fs::write(&p, "[audio]\nring_seconds = 0.3\nmax_backlog_ms = 400\n").unwrap();
        let e = Config::load(&p).unwrap_err().to_string();
        assert!(e.contains("audio.max_backlog_ms"), "{e}");
        assert!(
            e.contains("raise audio.ring_seconds to at least 0.4")
                && e.contains("lower audio.max_backlog_ms to at most 300"),
            "{e}"
        );
        std::fs::write(&p, "[audio]\nring_seconds = 0.4\nmax_backlog_ms = 400\n").unwrap();
        Config::load(&p).unwrap();
        // audio.host: the three names (and "pulse"); anything else is refused naming the key.
        for (name, want) in [
            ("auto", crate::audio::host::AudioHost::Auto),
            ("alsa", crate::audio::host::AudioHost::Alsa),
            ("pulseaudio", crate::audio::host::AudioHost::PulseAudio),
            ("pulse", crate::audio::host::AudioHost::PulseAudio),
        ] {
            std::fs::write(&p, format!("[audio]\nhost = \"{name}\"\n")).unwrap();
            assert_eq!(Config::load(&p).unwrap().audio.host, want);
        }
        std::fs::write(&p, "[audio]\nhost = \"jack\"\n").unwrap();
        let e = Config::load(&p).unwrap_err().to_string();
        assert!(e.contains("host") && e.contains("jack"), "{e}");
        assert!(matches!(
            Config::load(&dir.path().join("none.toml")),
            Err(ConfigError::Read { .. })
        ));
    }
}
