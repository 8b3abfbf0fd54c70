//! VTube Studio plugin: the played-out face drives a VTS (Live2D) model through VTS's public WebSocket API
//! (<https://github.com/DenchiSoft/VTubeStudio>), as `InjectParameterDataRequest`s of its default input
//! parameters ([`params`]: `MouthOpen`, `MouthSmile`, `FaceAngleX/Y/Z`, `EyeOpenLeft/Right`, brows, ...) at the
//! output frame rate.
//!
//! - Authentication: on first connect VTS shows the user a popup to allow the plugin (logged as a warning);
//!   the token it grants is kept in the user's config directory ([`token`]) and reused on later runs. A token
//!   VTS refuses (the user revoked the plugin) is forgotten and a new one asked for.
//! - Threading: the WebSocket runs on its own `adamesh-vts` thread ([`session`], blocking `tungstenite`).
//!   [`VtsSink::write`] never blocks: it hands the frame over a one-slot channel whose overflow policy is
//!   *keep the newest* (a frame not yet taken is replaced, counted in [`VtsSink::replaced`]), since VTS only
//!   wants the current face.
//! - Rate: at most one injection per 1/60 s ([`MAX_RATE_HZ`]; VTS slows down above 60 requests a second), and
//!   the last values are re-sent every [`KEEPALIVE`] when no new frame comes (VTS gives a parameter back to
//!   its own tracking after a second without data).
//! - Reconnection: a refused or dropped connection (VTS not running yet, restarted) is retried with
//!   exponential backoff from [`MIN_BACKOFF`] to [`MAX_BACKOFF`]; frames meanwhile are dropped (newest kept).
//!   Connection trouble is never an error of the run: it is logged (the first failure as a warning).

pub mod params;
pub mod session;
pub mod token;

use super::FrameSink;
use crate::error::SinkError;
use crate::frame::OutputFrame;
use crossbeam_channel::{Receiver, RecvTimeoutError, Sender, TrySendError};
use session::{sleep_unless, Counters, Endpoint, Event, Session, SessionError};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use token::TokenStore;

/// VTS's default API port.
pub const DEFAULT_PORT: u16 = 8001;
/// `--vtube-studio` without a URL.
pub const DEFAULT_URL: &str = "ws://127.0.0.1:8001";
/// The most injections per second.
pub const MAX_RATE_HZ: f64 = 60.0;
/// Idle time after which the last values are sent again.
pub const KEEPALIVE: Duration = Duration::from_millis(500);
pub const MIN_BACKOFF: Duration = Duration::from_millis(250);
pub const MAX_BACKOFF: Duration = Duration::from_secs(5);

const THREAD: &str = "adamesh-vts";

type Values = [f32; params::COUNT];

/// The sink: maps each frame to VTS parameters and hands them to the plugin thread.
pub struct VtsSink {
    tx: Option<Sender<Values>>,
    /// The sink's own receiver of the one-slot channel: takes out a stale frame to make room for the newest.
    drain: Receiver<Values>,
    stop: Arc<AtomicBool>,
    counters: Arc<Counters>,
    replaced: AtomicU64,
    endpoint: Endpoint,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl VtsSink {
    /// Starts the plugin thread for `url` (`ws://HOST[:PORT]`), with tokens in `store`. Returns at once: the
    /// connection is made (and remade) on the thread.
    pub fn connect(url: &str, store: TokenStore) -> Result<VtsSink, SinkError> {
        let endpoint = session::parse_endpoint(url).map_err(|reason| SinkError::Address {
            target: "--vtube-studio".into(),
            reason,
        })?;
        let (tx, rx) = crossbeam_channel::bounded::<Values>(1);
        let stop = Arc::new(AtomicBool::new(false));
        let counters = Arc::new(Counters::default());
        let thread = {
            let (ep, stop, counters, rx) =
                (endpoint.clone(), stop.clone(), counters.clone(), rx.clone());
            std::thread::Builder::new()
                .name(THREAD.into())
                .spawn(move || run_plugin(&ep, &store, &rx, &stop, &counters))
                .map_err(|e| SinkError::Io {
                    path: url.into(),
                    source: e,
                })?
        };
        Ok(VtsSink {
            tx: Some(tx),
            drain: rx,
            stop,
            counters,
            replaced: AtomicU64::new(0),
            endpoint,
            thread: Some(thread),
        })
    }

    /// Frames replaced by a newer one before the plugin thread took them.
    pub fn replaced(&self) -> u64 {
        self.replaced.load(Ordering::Relaxed)
    }

    pub fn counters(&self) -> &Counters {
        &self.counters
    }

    fn stop_thread(&mut self) {
        self.tx.take();
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            if t.join().is_err() {
                log::error!("VTube Studio: the plugin thread panicked");
            }
        }
    }
}

impl FrameSink for VtsSink {
    fn write(&mut self, frame: &OutputFrame) -> Result<(), SinkError> {
        let values = params::map_face(&frame.face);
        let Some(tx) = &self.tx else { return Ok(()) };
        if let Err(TrySendError::Full(v)) = tx.try_send(values) {
            // Keep the newest: take out the stale frame (unless the thread just did) and put this one in.
            if self.drain.try_recv().is_ok() {
                self.replaced.fetch_add(1, Ordering::Relaxed);
            }
            let _ = tx.try_send(v);
        }
        Ok(())
    }

    fn finish(&mut self) -> Result<(), SinkError> {
        self.stop_thread();
        let c = &self.counters;
        let n = |a: &AtomicU64| a.load(Ordering::Relaxed);
        log::info!(
            "VTube Studio {}: {} injections sent, {} acknowledged, {} API errors, {} connections, {} token \
             requests, {} frames replaced by newer ones",
            self.endpoint.url,
            n(&c.sent),
            n(&c.acked),
            n(&c.api_errors),
            n(&c.connects),
            n(&c.token_requests),
            self.replaced()
        );
        Ok(())
    }
}

impl Drop for VtsSink {
    fn drop(&mut self) {
        self.stop_thread();
    }
}

/// The plugin thread: connect, authenticate, inject until stopped; reconnect with backoff when anything fails.
fn run_plugin(
    ep: &Endpoint,
    store: &TokenStore,
    rx: &Receiver<Values>,
    stop: &AtomicBool,
    counters: &Counters,
) {
    let mut backoff = MIN_BACKOFF;
    let mut warned = false;
    while !stop.load(Ordering::Relaxed) {
        let outcome = Session::open(ep).and_then(|mut s| {
            counters.connects.fetch_add(1, Ordering::Relaxed);
            log::info!("VTube Studio: connected to {}", ep.url);
            let r = serve(
                &mut s,
                ep,
                store,
                rx,
                stop,
                counters,
                &mut backoff,
                &mut warned,
            );
            s.close();
            r
        });
        match outcome {
            Ok(()) | Err(SessionError::Stopped) => return,
            Err(SessionError::Denied) => {
                log::warn!(
                    "VTube Studio: the plugin was denied access; allow \"{}\" in VTube Studio's plugin settings \
                     (retrying in {MAX_BACKOFF:?})",
                    session::PLUGIN_NAME
                );
                backoff = MAX_BACKOFF;
            }
            Err(e) if !warned => {
                warned = true;
                log::warn!(
                    "VTube Studio at {}: {e}; retrying (is VTube Studio running, with \"Start API\" on in its \
                     settings?)",
                    ep.url
                );
            }
            Err(e) => log::debug!("VTube Studio at {}: {e}", ep.url),
        }
        sleep_unless(stop, backoff);
        backoff = (backoff * 2).min(MAX_BACKOFF);
    }
}

/// One connection: authenticate, then inject frames; authenticates again when VTS says the session lost it.
/// Ok when the sink finished.
#[allow(clippy::too_many_arguments)]
fn serve(
    s: &mut Session,
    ep: &Endpoint,
    store: &TokenStore,
    rx: &Receiver<Values>,
    stop: &AtomicBool,
    counters: &Counters,
    backoff: &mut Duration,
    warned: &mut bool,
) -> Result<(), SessionError> {
    let min_interval = Duration::from_secs_f64(1.0 / MAX_RATE_HZ);
    let mut last: Option<(Values, Instant)> = None;
    let mut pending: Option<Values> = None;
    'auth: loop {
        s.authenticate(ep, store, stop, counters)?;
        log::info!("VTube Studio: authenticated; injecting parameters");
        *backoff = MIN_BACKOFF;
        *warned = false;
        loop {
            if stop.load(Ordering::Relaxed) {
                return Err(SessionError::Stopped);
            }
            match rx.recv_timeout(Duration::from_millis(10)) {
                Ok(v) => pending = Some(v),
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => return Ok(()),
            }
            let now = Instant::now();
            let due = last.is_none_or(|(_, t)| now.duration_since(t) >= min_interval);
            if let (Some(v), true) = (pending, due) {
                s.inject(&v, counters)?;
                pending = None;
                last = Some((v, now));
            } else if let Some((v, _)) = last.filter(|(_, t)| now.duration_since(*t) >= KEEPALIVE) {
                s.inject(&v, counters)?;
                last = Some((v, now));
            }
            match s.pump(counters)? {
                Some(Event::Unauthenticated) => {
                    log::warn!("VTube Studio: the session is no longer authenticated; authenticating again");
                    continue 'auth;
                }
                None => {}
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::FaceState;

    #[test]
    fn writes_never_wait_for_vts_and_keep_only_the_newest_frame() {
        // Nothing listens on the discard port: the plugin thread is connecting or backing off.
        let mut sink = VtsSink::connect("ws://127.0.0.1:9", TokenStore::new(None)).unwrap();
        let frame = OutputFrame {
            index: 0,
            time: 0.0,
            face: FaceState::NEUTRAL,
            latency: None,
        };
        let t = Instant::now();
        for _ in 0..200 {
            sink.write(&frame).unwrap();
        }
        assert!(
            t.elapsed() < Duration::from_millis(200),
            "{:?}",
            t.elapsed()
        );
        assert!(sink.replaced() >= 198, "{}", sink.replaced());
        assert_eq!(sink.counters().sent.load(Ordering::Relaxed), 0);
        let t = Instant::now();
        sink.finish().unwrap();
        assert!(
            t.elapsed() < Duration::from_secs(3),
            "finish waited {:?}",
            t.elapsed()
        );
    }
}
