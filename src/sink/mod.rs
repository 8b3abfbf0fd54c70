//! Frame sinks: where played-out or rendered frames go.

pub mod csv;
pub mod face_channel;
pub mod jsonl;
pub mod livelink;
pub mod osc;
pub mod vmc;
pub mod vtube_studio;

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

/// A file sink's output: written through an exclusive temporary file next to the target, renamed over it when
/// the sink finishes (`safe_io::AtomicFile`). A run that fails or is killed leaves the previous file (or none),
/// never a truncated one, and a target that is a device, a directory or a symlink is refused at once.
pub(crate) struct AtomicOut {
    out: Option<std::io::BufWriter<crate::safe_io::AtomicFile>>,
    path: std::path::PathBuf,
}

impl AtomicOut {
    pub(crate) fn create(path: &Path) -> Result<AtomicOut, SinkError> {
        let f = crate::safe_io::AtomicFile::create(path).map_err(|source| SinkError::File {
            path: path.to_path_buf(),
            source,
        })?;
        Ok(AtomicOut {
            out: Some(std::io::BufWriter::new(f)),
            path: path.to_path_buf(),
        })
    }

    pub(crate) fn path(&self) -> &Path {
        &self.path
    }

    /// Writes one line (after `finish`: an error).
    pub(crate) fn line(&mut self, text: &str) -> Result<(), SinkError> {
        use std::io::Write;
        let path = &self.path;
        match self.out.as_mut() {
            Some(w) => writeln!(w, "{text}").map_err(io_err(path)),
            None => Err(io_err(path)(std::io::Error::other("written after finish"))),
        }
    }

    /// Flushes and renames the temporary file over the target (once; later calls do nothing).
    pub(crate) fn commit(&mut self) -> Result<(), SinkError> {
        let Some(w) = self.out.take() else {
            return Ok(());
        };
        let f = w
            .into_inner()
            .map_err(|e| io_err(&self.path)(e.into_error()))?;
        f.commit().map_err(|source| SinkError::File {
            path: self.path.clone(),
            source,
        })
    }
}

pub(crate) fn io_err(path: &Path) -> impl Fn(std::io::Error) -> SinkError + '_ {
    move |source| SinkError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// A non-blocking UDP socket for sending to `target` ("host:port", or "host" for `default_port`); errors name
/// the target as `scheme://host:port`.
pub(crate) fn udp_to(
    target: &str,
    default_port: u16,
    scheme: &str,
) -> Result<(std::net::UdpSocket, std::net::SocketAddr), SinkError> {
    use std::net::{SocketAddr, ToSocketAddrs};
    let spec = if target.contains(':') {
        target.to_string()
    } else {
        format!("{target}:{default_port}")
    };
    let err = |e: std::io::Error| SinkError::Io {
        path: format!("{scheme}://{spec}").into(),
        source: e,
    };
    let addr = spec
        .to_socket_addrs()
        .map_err(err)?
        .next()
        .ok_or_else(|| err(std::io::Error::other("the address resolves to nothing")))?;
    let bind: SocketAddr = if addr.is_ipv4() {
        ([0, 0, 0, 0], 0).into()
    } else {
        (std::net::Ipv6Addr::UNSPECIFIED, 0).into()
    };
    let socket = std::net::UdpSocket::bind(bind).map_err(err)?;
    socket.set_nonblocking(true).map_err(err)?;
    Ok((socket, addr))
}
