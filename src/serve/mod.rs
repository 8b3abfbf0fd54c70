//! `adamesh serve`: many avatars from one process. Clients stream speech over a WebSocket (`/v1/stream`,
//! protocol in [`protocol`]) and get the face frames back as they are computed; `/healthz`, `/readyz` and
//! `/metrics` serve orchestration, `/` a browser client ([`web`]).
//!
//! Design: one blocking thread per connection and one inference thread per streaming session, on
//! `tungstenite` (already the VTube Studio sink's WebSocket), no async runtime. The work is CPU-bound
//! inference, a few sessions per core (capacity is measured in the tens, not thousands), and each
//! session's inference is sequential; an async executor would only add a hand-off to a blocking pool per
//! step, while dedicated threads let the OS scheduler share the cores fairly between sessions, keep a slow
//! client's socket from touching anyone else's thread, and make a stuck session visible as one thread. The
//! number of threads is bounded by [`admission`] (capacity and connection limit).
//!
//! Modules: [`protocol`] (messages, validation, close codes), [`http`] (request head, routes' responses,
//! upgrade, token), [`admission`] (capacity, draining), [`pool`] (loaded pipelines lent to sessions),
//! [`profiles`] (profile names a client may use), [`session`] (a session's two threads, queue, latency),
//! [`metrics`] (Prometheus text), [`server`] (listener, routing, drain), [`web`] (the browser client's files).

pub mod admission;
pub mod http;
pub mod metrics;
pub mod pool;
pub mod profiles;
pub mod protocol;
pub mod server;
pub mod session;
pub mod web;

pub use admission::{Admission, SessionPermit};
pub use server::{serve, ServeReport};

use crate::config::Config;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64};
use std::sync::Arc;
use std::time::Duration;

/// Environment variable holding the bearer token when `--token` is not given.
pub const TOKEN_ENV: &str = "ADAMESH_SERVE_TOKEN";

/// Why the server could not start or a request could not be served.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error("cannot listen on {addr}")]
    Bind {
        addr: SocketAddr,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot list the profiles in {path}")]
    Profiles {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(transparent)]
    Runtime(#[from] crate::error::Error),
    #[error("bad request: {0}")]
    BadRequest(String),
    #[error("{0}")]
    Invalid(String),
    #[error(transparent)]
    Io(#[from] std::io::Error),
}

/// The server's settings (`adamesh serve` flags).
#[derive(Debug, Clone)]
pub struct ServeOptions {
    pub listen: SocketAddr,
    /// Sessions streaming at once; beyond: close 1013.
    pub capacity: usize,
    /// Connections holding a thread at once (sessions, refusals in progress, HTTP requests); beyond: 503.
    pub max_connections: usize,
    /// Bearer token `/v1/stream`, `/metrics` and `/v1/profiles` require (the probes and the browser client's
    /// files are public); None = open.
    pub token: Option<String>,
    /// Largest WebSocket message accepted, bytes (close 1009 beyond).
    pub max_message_bytes: usize,
    /// Longest session, in seconds of audio and of wall time after `start` (close 1008 beyond).
    pub max_session: Duration,
    /// Longest silence from a client (no message), before and after `start` (close 1008).
    pub idle: Duration,
    /// Frames a session's client may leave unread before new frames are dropped.
    pub queue_frames: usize,
    /// After SIGTERM, how long running sessions may go on before they are cut (close 1001).
    pub drain: Duration,
    /// Pipelines loaded before the server reports ready (more are loaded on demand, up to capacity).
    pub preload: usize,
    /// The profile folder clients choose from by name (default: `<models>/profiles`).
    pub profiles_dir: Option<PathBuf>,
    /// The kernel send buffer of each session's socket, bytes (None = the system's default): a small
    /// buffer makes a slow client's queue fill, and its frames drop, instead of piling up in the kernel.
    pub send_buffer_bytes: Option<usize>,
    /// Folder with the browser client's three.js build (`three.module.min.js`), served at `/vendor/`.
    pub web_vendor_dir: Option<PathBuf>,
}

impl Default for ServeOptions {
    fn default() -> Self {
        ServeOptions {
            listen: SocketAddr::from(([127, 0, 0, 1], 8750)),
            capacity: DEFAULT_CAPACITY,
            max_connections: 64,
            token: None,
            max_message_bytes: 256 * 1024,
            max_session: Duration::from_secs(3600),
            idle: Duration::from_secs(10),
            queue_frames: 50,
            drain: Duration::from_secs(30),
            preload: 2,
            profiles_dir: None,
            send_buffer_bytes: Some(64 * 1024),
            web_vendor_dir: None,
        }
    }
}

/// Sessions admitted at once by default (README: the load test on 2 cores).
pub const DEFAULT_CAPACITY: usize = 8;

impl ServeOptions {
    pub fn validate(&self) -> Result<(), ServeError> {
        let bad = |m: &str| Err(ServeError::Invalid(m.into()));
        if !(1..=1024).contains(&self.capacity) {
            return bad("capacity must be 1..=1024");
        }
        if self.max_connections < self.capacity + 1 {
            return bad(
                "max_connections must exceed capacity (refusals and probes need threads too)",
            );
        }
        if !(1024..=64 << 20).contains(&self.max_message_bytes) {
            return bad("max_message_bytes must be 1 KiB..=64 MiB");
        }
        if self.max_session.is_zero() || self.idle.is_zero() {
            return bad("max_session and idle must be more than 0");
        }
        if !(1..=10_000).contains(&self.queue_frames) {
            return bad("queue_frames must be 1..=10000");
        }
        if self.token.as_deref().is_some_and(|t| t.trim().is_empty()) {
            return bad("the token must not be empty");
        }
        Ok(())
    }
}

/// What every connection thread shares.
pub struct Shared {
    pub opts: ServeOptions,
    pub cfg: Config,
    pub admission: Arc<Admission>,
    pub metrics: metrics::Metrics,
    pub pool: pool::PipelinePool,
    pub catalog: profiles::ProfileCatalog,
    pub web: web::WebFiles,
    /// Sessions numbered from 1.
    pub next_session: AtomicU64,
    /// The preload finished: `/readyz` may say ready.
    pub loaded: AtomicBool,
    /// The drain time is over: running sessions close with 1001.
    pub cut: AtomicBool,
}
