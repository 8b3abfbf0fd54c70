//! Typed errors of the library. The binary wraps them with anyhow context.

use std::path::PathBuf;

/// Errors reading or capturing audio.
#[derive(Debug, thiserror::Error)]
pub enum AudioError {
    #[error("cannot read audio file {path}")]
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
    #[error("audio host {host}: {reason}")]
    Host { host: String, reason: String },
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
    #[error("cannot read config file {path}")]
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
    #[error("cannot write {path}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("output {path}: unknown format (use a .jsonl or .csv file name)")]
    UnknownFormat { path: PathBuf },
    /// A network sink's address that cannot be used.
    #[error("{target}: {reason}")]
    Address { target: String, reason: String },
    #[error("output {path}")]
    File {
        path: PathBuf,
        #[source]
        source: crate::safe_io::SafeIoError,
    },
}

/// Why a runtime thread failed (the source of [`Error::Thread`]).
#[derive(Debug, thiserror::Error)]
pub enum ThreadFailure {
    #[error("cannot start it")]
    Spawn(#[source] std::io::Error),
    #[error("it panicked: {0}")]
    Panicked(String),
    #[error("it ended before it was ready")]
    EndedEarly,
}

/// Any error of the runtime.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error(transparent)]
    Audio(#[from] AudioError),
    /// The expression adaptation of `adamesh profile create` ([`crate::adapt`]).
    #[error(transparent)]
    Adapt(#[from] crate::adapt::AdaptError),
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    Sink(#[from] SinkError),
    #[error(transparent)]
    Stage(#[from] crate::pipeline::stage::StageError),
    #[error(transparent)]
    Profile(#[from] crate::profile::ProfileError),
    #[error(transparent)]
    Track(#[from] crate::track::TrackError),
    #[error(transparent)]
    Style(#[from] crate::pose::style::StyleError),
    /// `adamesh bench` could not write its report or plots.
    #[error(transparent)]
    Bench(#[from] crate::bench::BenchError),
    /// A runtime thread could not start, panicked or ended too early.
    #[error("thread {name}")]
    Thread {
        name: &'static str,
        #[source]
        source: ThreadFailure,
    },
    /// A model returned outputs of an unexpected shape or size (the message names the model file).
    #[error("{0}")]
    ModelOutput(String),
    /// A streaming stage was driven against its contract (input width or order, step after finish) or built
    /// from parts that do not fit together.
    #[error("{0}")]
    Stream(String),
    /// Reference speech and track that cannot give a pose style (`adamesh profile create`).
    #[error("{0}")]
    Reference(String),
    /// A failure injected on purpose (`ADAMESH_FAILPOINT`), or a malformed failpoint list.
    #[error("{0}")]
    Failpoint(String),
    /// The inference worker gave up after failing too many steps in a row.
    #[error("inference failed {failures} times in a row; the last: {last}")]
    InferenceFailed { failures: u32, last: String },
    /// A file or folder the runtime writes (outside the sinks) could not be written.
    #[error("cannot write {path}")]
    Write {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

impl Error {
    /// A thread that could not be started.
    pub fn spawn(name: &'static str, source: std::io::Error) -> Error {
        Error::Thread {
            name,
            source: ThreadFailure::Spawn(source),
        }
    }

    /// A thread that panicked, with its panic message.
    pub fn panicked(name: &'static str, payload: &(dyn std::any::Any + Send)) -> Error {
        Error::Thread {
            name,
            source: ThreadFailure::Panicked(panic_message(payload)),
        }
    }
}

/// The message of a caught panic.
pub fn panic_message(p: &(dyn std::any::Any + Send)) -> String {
    p.downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| p.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "a panic without a message".into())
}

/// `e` and its sources, joined by ": ", each message once (a message that repeats its source's is not
/// repeated). What the binary prints.
pub fn chain(e: &(dyn std::error::Error + 'static)) -> String {
    let mut out = e.to_string();
    let mut last = out.clone();
    let mut cur = e.source();
    while let Some(s) = cur {
        let m = s.to_string();
        if !m.is_empty() && !last.ends_with(&m) {
            out.push_str(": ");
            out.push_str(&m);
        }
        last = m;
        cur = s.source();
    }
    out
}

pub type Result<T, E = Error> = std::result::Result<T, E>;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_io_error_chain_prints_the_os_message_once() {
        let path = PathBuf::from("/nonexistent/adamesh-test.wav");
        let source = std::fs::File::open(&path).expect_err("the path does not exist");
        let os = source.to_string();
        let e = Error::from(AudioError::Io {
            path: path.clone(),
            source,
        });
        let text = chain(&e);
        assert_eq!(text.matches(&os).count(), 1, "{text}");
        assert!(
            text.starts_with("cannot read audio file /nonexistent/adamesh-test.wav: "),
            "{text}"
        );
        // Each level's own message leaves its source out.
        let mut cur: Option<&(dyn std::error::Error + 'static)> = Some(&e);
        while let Some(level) = cur {
            if let Some(s) = level.source() {
                assert!(
                    !level.to_string().contains(&s.to_string()),
                    "{level} repeats {s}"
                );
            }
            cur = level.source();
        }
    }

    #[test]
    fn a_thread_error_names_the_thread_and_its_cause() {
        let e = Error::spawn(
            "adamesh-sink-writer",
            std::io::Error::from_raw_os_error(libc::EAGAIN),
        );
        let text = chain(&e);
        assert!(
            text.starts_with("thread adamesh-sink-writer: cannot start it: "),
            "{text}"
        );
        assert_eq!(
            text.matches("Resource temporarily unavailable").count(),
            1,
            "{text}"
        );
    }
}
