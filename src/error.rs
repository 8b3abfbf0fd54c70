//! Typed errors of the library. The binary wraps them with anyhow context.

use std::path::PathBuf;

/// Errors reading or capturing audio.
#[derive(Debug, thiserror::Error)]
pub enum AudioError {
    #[error("cannot read audio file {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: not a readable WAV file: {reason}")]
    InvalidWav { path: PathBuf, reason: String },
    #[error("{path}: unsupported WAV format: {reason} (supported: 8/16/24/32-bit integer PCM and 32-bit float)")]
    UnsupportedFormat { path: PathBuf, reason: String },
    #[error("{path}: contains no audio samples")]
    Empty { path: PathBuf },
    #[error("{path}: {seconds:.0} s of audio is more than the {limit_seconds:.0} s read into memory here")]
    TooLong {
        path: PathBuf,
        seconds: f64,
        limit_seconds: f64,
    },
    #[error("unsupported sample rate {rate} Hz (supported: 4000 to 384000 Hz)")]
    SampleRate { rate: u32 },
    #[error("unsupported channel count {channels}")]
    Channels { channels: u16 },
    #[error("raw PCM input: {0}")]
    RawPcm(String),
    #[error("audio device {name:?} not found; available input devices: {available}")]
    DeviceNotFound { name: String, available: String },
    #[error(
        "no default audio input device (is a microphone connected? `adamesh devices` lists them)"
    )]
    NoDefaultDevice,
    #[error("audio device {name:?}: {reason}")]
    Device { name: String, reason: String },
    #[error("resampler: {0}")]
    Resample(String),
}

/// Errors loading or running models.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("ONNX Runtime library not found (tried: {tried}). Run `bash scripts/setup.sh` (installs it into .deps/onnxruntime) or set ADAMESH_ORT_DYLIB to a libonnxruntime.so of version >= 1.31")]
    LibraryNotFound { tried: String },
    #[error("ONNX Runtime library {path}: {reason}")]
    Library { path: PathBuf, reason: String },
    #[error("model file {path}: {reason}")]
    Load { path: PathBuf, reason: String },
    #[error("model file {path} does not match the model contract: {mismatch}")]
    Contract { path: PathBuf, mismatch: String },
    #[error("model manifest {path}: {reason}")]
    Manifest { path: PathBuf, reason: String },
    #[error("model file {path}: sha256 {actual} does not match the manifest's {expected}")]
    Checksum {
        path: PathBuf,
        expected: String,
        actual: String,
    },
    #[error("model {path}: inference failed: {reason}")]
    Run { path: PathBuf, reason: String },
    #[error("models in {dir}: {reason}")]
    Missing { dir: PathBuf, reason: String },
}

/// Errors in the configuration file or settings.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read config file {path}: {source}")]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("config file {path}: {reason}")]
    Parse { path: PathBuf, reason: String },
    #[error("invalid setting `{field}`: {reason}")]
    Invalid { field: &'static str, reason: String },
}

/// Errors writing frames to a sink.
#[derive(Debug, thiserror::Error)]
pub enum SinkError {
    #[error("cannot write {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("output {path}: unknown format (use a .jsonl or .csv file name)")]
    UnknownFormat { path: PathBuf },
}

/// Any error of the runtime.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error(transparent)]
    Audio(#[from] AudioError),
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    Sink(#[from] SinkError),
    #[error("pipeline: {0}")]
    Pipeline(String),
    #[error(transparent)]
    Stage(#[from] crate::pipeline::stage::StageError),
}

pub type Result<T, E = Error> = std::result::Result<T, E>;
