//! The listener: accepts connections, gives each a thread (bounded by [`super::Admission`]), routes its one
//! request, and on a stop request drains: `/readyz` turns 503, new sessions are refused with 1013, running
//! ones finish (or are cut with 1001 after the drain time), then the server returns.

use super::http::{self, Request};
use super::profiles::ProfileCatalog;
use super::{session, Admission, ServeError, ServeOptions, Shared};
use crate::config::Config;
use crate::pipeline::resolve_profile;
use std::io::Write;
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tungstenite::protocol::{Role, WebSocketConfig};
use tungstenite::WebSocket;

/// How often the accept loop looks at the stop flag.
const ACCEPT_POLL: Duration = Duration::from_millis(20);
/// How long a connection may take to send its request head.
const HEAD_TIMEOUT: Duration = Duration::from_secs(5);
/// After the drain cut, how long the server waits for sessions to close.
const CUT_WAIT: Duration = Duration::from_secs(5);

/// What a server run did (returned when it stops).
#[derive(Debug, Clone, PartialEq)]
pub struct ServeReport {
    pub sessions_started: u64,
    pub sessions_completed: u64,
    pub frames_sent: u64,
    pub frames_dropped: u64,
    /// Sessions still running when the server returned (cut at the drain limit and not closed in time).
    pub sessions_left: usize,
}

/// Runs the server until `stop` is set, then drains. `on_listening` gets the bound address (port 0 picks
/// one) once the listener exists, before the models are loaded (`/healthz` answers during the load).
pub fn serve(
    opts: ServeOptions,
    cfg: Config,
    stop: Arc<AtomicBool>,
    on_listening: impl FnOnce(SocketAddr),
) -> Result<ServeReport, ServeError> {
    opts.validate()?;
    let profiles_dir = opts
        .profiles_dir
        .clone()
        .unwrap_or_else(|| cfg.models.dir.join("profiles"));
    let default_profile =
        resolve_profile(&cfg.models.dir, &cfg.models.profile).map_err(crate::error::Error::from)?;
    let catalog = ProfileCatalog::scan(&profiles_dir, default_profile).map_err(|source| {
        ServeError::Profiles {
            path: profiles_dir.clone(),
            source,
        }
    })?;
    let web = super::web::WebFiles::load(opts.web_vendor_dir.as_deref())?;
    let listener = TcpListener::bind(opts.listen).map_err(|source| ServeError::Bind {
        addr: opts.listen,
        source,
    })?;
    let addr = listener.local_addr()?;
    listener.set_nonblocking(true)?;
    let shared = Arc::new(Shared {
        admission: Admission::new(opts.capacity, opts.max_connections),
        metrics: Default::default(),
        pool: super::pool::PipelinePool::new(cfg.clone(), opts.capacity),
        catalog,
        web,
        next_session: AtomicU64::new(0),
        loaded: AtomicBool::new(false),
        cut: AtomicBool::new(false),
        opts,
        cfg,
    });
    on_listening(addr);
    let preload = {
        let shared = shared.clone();
        std::thread::Builder::new()
            .name("adamesh-preload".into())
            .spawn(move || {
                let r = shared.pool.preload(shared.opts.preload);
                shared.loaded.store(true, Ordering::SeqCst);
                r
            })?
    };
    let mut preload = Some(preload);
    while !stop.load(Ordering::SeqCst) {
        if preload.as_ref().is_some_and(|p| p.is_finished()) {
            if let Some(p) = preload.take() {
                match p.join() {
                    Ok(Ok(())) => log::info!("serve: {} pipelines loaded", shared.pool.loaded()),
                    // A model that cannot load now will not load for a session either: stop.
                    Ok(Err(e)) => return Err(e.into()),
                    Err(_) => return Err(ServeError::Invalid("the model preload panicked".into())),
                }
            }
        }
        match listener.accept() {
            Ok((stream, peer)) => accept(&shared, stream, peer),
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => std::thread::sleep(ACCEPT_POLL),
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => {
                log::warn!("serve: accept: {e}");
                std::thread::sleep(ACCEPT_POLL);
            }
        }
    }
    drain(&shared, &listener)
}

/// Refuses new sessions, lets running ones finish up to the drain time, cuts the rest.
fn drain(shared: &Arc<Shared>, listener: &TcpListener) -> Result<ServeReport, ServeError> {
    shared.admission.start_draining();
    log::info!(
        "serve: draining {} sessions (up to {:?})",
        shared.admission.sessions(),
        shared.opts.drain
    );
    let until = Instant::now() + shared.opts.drain;
    let mut cut_at: Option<Instant> = None;
    while shared.admission.sessions() > 0 {
        let now = Instant::now();
        if now >= until && cut_at.is_none() {
            shared.cut.store(true, Ordering::SeqCst);
            cut_at = Some(now);
        }
        if cut_at.is_some_and(|c| now >= c + CUT_WAIT) {
            break;
        }
        // Keep answering probes (readyz says draining) and refusing new sessions meanwhile.
        match listener.accept() {
            Ok((stream, peer)) => accept(shared, stream, peer),
            Err(_) => std::thread::sleep(ACCEPT_POLL),
        }
    }
    let m = &shared.metrics;
    Ok(ServeReport {
        sessions_started: m.sessions_started.load(Ordering::Relaxed),
        sessions_completed: m.sessions_completed.load(Ordering::Relaxed),
        frames_sent: m.frames_sent.load(Ordering::Relaxed),
        frames_dropped: m.frames_dropped.load(Ordering::Relaxed),
        sessions_left: shared.admission.sessions(),
    })
}

fn accept(shared: &Arc<Shared>, mut stream: TcpStream, peer: SocketAddr) {
    let _ = stream.set_nonblocking(false);
    let Some(permit) = shared.admission.connect() else {
        shared.metrics.refused(super::metrics::Refusal::Connections);
        let _ = stream.set_write_timeout(Some(Duration::from_millis(100)));
        let _ = http::respond(
            &mut stream,
            503,
            "text/plain",
            b"too many connections\n",
            &[],
        );
        return;
    };
    let shared = shared.clone();
    let spawned = std::thread::Builder::new()
        .name("adamesh-conn".into())
        .spawn(move || {
            if let Err(e) = connection(&shared, stream) {
                log::debug!("serve: {peer}: {e}");
            }
            drop(permit);
        });
    if let Err(e) = spawned {
        log::warn!("serve: cannot start a connection thread: {e}");
    }
}

/// Serves one connection: one HTTP request, or a WebSocket session.
fn connection(shared: &Arc<Shared>, mut stream: TcpStream) -> Result<(), ServeError> {
    stream.set_read_timeout(Some(HEAD_TIMEOUT))?;
    stream.set_write_timeout(Some(HEAD_TIMEOUT))?;
    let _ = stream.set_nodelay(true);
    let (req, rest) = match http::read_request(&mut stream) {
        Ok(r) => r,
        Err(ServeError::BadRequest(m)) => {
            http::respond(
                &mut stream,
                400,
                "text/plain",
                format!("{m}\n").as_bytes(),
                &[],
            )?;
            return Ok(());
        }
        Err(e) => return Err(e),
    };
    // The probes and the browser client's files (public code) need no token; streaming, metrics and the
    // profile list do.
    let open =
        matches!(req.path.as_str(), "/healthz" | "/readyz") || shared.web.get(&req.path).is_some();
    if !open {
        if let Some(expected) = &shared.opts.token {
            if !http::token_matches(req.token(), expected) {
                shared
                    .metrics
                    .refused(super::metrics::Refusal::Unauthorized);
                http::respond(
                    &mut stream,
                    401,
                    "text/plain",
                    b"a bearer token is required (Authorization: Bearer T, or ?token=T)\n",
                    &[("WWW-Authenticate", "Bearer")],
                )?;
                return Ok(());
            }
        }
    }
    if req.path == "/v1/stream" {
        return stream_endpoint(shared, stream, &req, rest);
    }
    if req.method != "GET" && req.method != "HEAD" {
        http::respond(
            &mut stream,
            405,
            "text/plain",
            b"only GET\n",
            &[("Allow", "GET")],
        )?;
        return Ok(());
    }
    route(shared, &mut stream, &req)
}

fn route(shared: &Arc<Shared>, stream: &mut TcpStream, req: &Request) -> Result<(), ServeError> {
    let text = "text/plain; charset=utf-8";
    match req.path.as_str() {
        "/healthz" => http::respond(stream, 200, text, b"ok\n", &[])?,
        "/readyz" => {
            let a = &shared.admission;
            let (code, body): (u16, &[u8]) = if a.draining() {
                (503, b"draining\n")
            } else if !shared.loaded.load(Ordering::SeqCst) {
                (503, b"loading models\n")
            } else if !a.ready() {
                (503, b"at capacity\n")
            } else {
                (200, b"ready\n")
            };
            http::respond(stream, code, text, body, &[])?
        }
        "/metrics" => {
            let body = shared.metrics.render(
                shared.admission.capacity(),
                shared.admission.draining(),
                shared.pool.loaded(),
            );
            http::respond(
                stream,
                200,
                "text/plain; version=0.0.4; charset=utf-8",
                body.as_bytes(),
                &[],
            )?
        }
        "/v1/profiles" => {
            let body = serde_json::json!({ "profiles": shared.catalog.names() }).to_string();
            http::respond(stream, 200, "application/json", body.as_bytes(), &[])?
        }
        path => match shared.web.get(path) {
            Some((mime, body)) => http::respond(stream, 200, mime, body, &[])?,
            None => http::respond(stream, 404, text, b"not found\n", &[])?,
        },
    }
    Ok(())
}

/// `/v1/stream`: the upgrade, then admission and the session on this thread.
fn stream_endpoint(
    shared: &Arc<Shared>,
    mut stream: TcpStream,
    req: &Request,
    rest: Vec<u8>,
) -> Result<(), ServeError> {
    if !req.is_upgrade() {
        http::respond(
            &mut stream,
            426,
            "text/plain",
            b"/v1/stream is a WebSocket endpoint\n",
            &[("Upgrade", "websocket")],
        )?;
        return Ok(());
    }
    let response = match http::upgrade_response(req) {
        Ok(r) => r,
        Err(e) => {
            http::respond(
                &mut stream,
                400,
                "text/plain",
                format!("{e}\n").as_bytes(),
                &[],
            )?;
            return Ok(());
        }
    };
    stream.write_all(response.as_bytes())?;
    stream.flush()?;
    if let Some(n) = shared.opts.send_buffer_bytes {
        let _ = socket2::SockRef::from(&stream).set_send_buffer_size(n);
    }
    let limit = shared.opts.max_message_bytes;
    let config = WebSocketConfig::default()
        .read_buffer_size(16 * 1024)
        .write_buffer_size(0)
        .max_write_buffer_size(shared.opts.queue_frames.saturating_mul(4096) + limit.max(64 * 1024))
        .max_message_size(Some(limit))
        .max_frame_size(Some(limit));
    let ws = WebSocket::from_partially_read(stream, rest, Role::Server, Some(config));
    let permit = shared.admission.admit();
    if let Err(e) = &permit {
        let reason = match e {
            super::protocol::ProtocolError::Draining => super::metrics::Refusal::Draining,
            _ => super::metrics::Refusal::Capacity,
        };
        shared.metrics.refused(reason);
    }
    session::run(shared.clone(), ws, permit);
    Ok(())
}
