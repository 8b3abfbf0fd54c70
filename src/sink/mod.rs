//! Frame sinks: where played-out or rendered frames go.

pub mod csv;
pub mod face_channel;
pub mod jsonl;
pub mod osc;
pub mod vmc;

use crate::error::SinkError;
use crate::frame::OutputFrame;
use std::path::Path;

pub trait FrameSink {
    fn write(&mut self, frame: &OutputFrame) -> Result<(), SinkError>;
    /// Flushes and closes; called once at the end.
    fn finish(&mut self) -> Result<(), SinkError>;
}

/// Opens a sink by file extension: `.jsonl` or `.csv`.
pub fn open_file_sink(path: &Path, fps: f64) -> Result<Box<dyn FrameSink + Send>, SinkError> {
    match path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .as_deref()
    {
        Some("jsonl") | Some("json") => Ok(Box::new(jsonl::JsonlSink::create(path, fps)?)),
        Some("csv") => Ok(Box::new(csv::LiveLinkCsvSink::create(path, fps)?)),
        _ => Err(SinkError::UnknownFormat {
            path: path.to_path_buf(),
        }),
    }
}

pub(crate) fn io_err(path: &Path) -> impl Fn(std::io::Error) -> SinkError + '_ {
    move |source| SinkError::Io {
        path: path.to_path_buf(),
        source,
    }
}
