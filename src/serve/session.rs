//! One `/v1/stream` session: the connection thread that reads the client's messages and the session's
//! inference thread that runs its [`Pipeline`] and writes the frames.
//!
//! Threads (two per session, both blocking, neither on any shared executor):
//! - the connection thread (`adamesh-conn`) waits for the `start`, leases a pipeline, sends the `header`,
//!   then reads messages: it waits for bytes with `peek` on a clone of the socket (holding no lock), then
//!   takes the WebSocket's lock only to parse what arrived, stamping each PCM message with its arrival time;
//!   it hands the audio to the inference thread over a bounded channel ([`AUDIO_QUEUE`] messages; full =
//!   the connection thread waits, so a client sending faster than its pipeline runs is slowed by TCP, alone).
//! - the inference thread (`adamesh-sess`) steps the pipeline per PCM message and writes each frame as soon as
//!   it exists (the WebSocket's lock for the write only).
//!
//! Output queue and overflow policy: frames not yet taken by the client wait in the WebSocket's write buffer
//! (the socket's write timeout is short, so a full send buffer never blocks the inference thread for long);
//! with `queue_frames` frames waiting, each new frame is dropped and counted (`frames_dropped` in `done` and
//! `/metrics`). A slow client thus loses its own frames and delays nobody: no other session shares its
//! threads, lock or queue.
//!
//! Latency of a frame: from the arrival of the PCM message holding the last sample of the frame's own 40 ms
//! to the moment its write was flushed to the socket (`adamesh_serve_frame_latency_seconds`); the arrival of
//! the newest sample the frame depends on (the lookahead's end) gives the compute-and-queue part
//! (`adamesh_serve_compute_latency_seconds`).

use super::profiles::Choice;
use super::protocol::{
    decode_pcm, frame_f32, parse_client, ClientMessage, Done, FrameEncoding, FrameMsg, Header,
    ProtocolError, ServerMessage, Start,
};
use super::{SessionPermit, Shared};
use crate::frame::FPS;
use crate::pipeline::{Pipeline, PipelineFrame, ProfileSwitch, StreamingStage};
use crossbeam_channel::{Receiver, Sender};
use parking_lot::Mutex;
use std::collections::VecDeque;
use std::io::Read;
use std::net::TcpStream;
use std::sync::atomic::{AtomicBool, Ordering::Relaxed};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tungstenite::protocol::frame::CloseFrame;
use tungstenite::{Message, WebSocket};

/// PCM messages waiting for the inference thread.
pub const AUDIO_QUEUE: usize = 32;
/// How often a waiting connection thread checks its deadlines (idle, session length, drain cut).
const TICK: Duration = Duration::from_millis(100);
/// How long a read under the lock waits for more bytes before giving the lock back.
const READ_SLICE: Duration = Duration::from_millis(1);
/// The longest a frame write waits for room in the socket's send buffer (then the frame is queued).
const WRITE_WAIT: Duration = Duration::from_millis(5);
/// Most messages parsed under one hold of the lock.
const READ_BATCH: usize = 16;
/// How long a closing session waits for the client's close reply or the flush of its last frames.
const CLOSE_WAIT: Duration = Duration::from_secs(3);

type Ws = WebSocket<TcpStream>;

enum ToInference {
    Audio { samples: Vec<f32>, arrival: Instant },
    End { arrival: Instant },
}

/// Runs a session on an upgraded connection until it ends (the calling thread is its connection thread).
pub fn run(shared: Arc<Shared>, ws: Ws, permit: Result<SessionPermit, ProtocolError>) {
    let mut ws = ws;
    let permit = match permit {
        Ok(p) => p,
        Err(e) => {
            refuse(&mut ws, &e);
            return;
        }
    };
    let id = shared.next_session.fetch_add(1, Relaxed) + 1;
    match Session::start(&shared, &mut ws, id) {
        Ok(Some(session)) => session.run(&shared, ws, permit),
        Ok(None) => {}
        Err(e) => {
            log::info!("session {id}: {e}");
            shared.metrics.session_error(e.reason());
            fail(&mut ws, &e);
            drop(permit);
            linger(&mut ws);
        }
    }
}

/// Sends `error` and closes with its code, then waits briefly for the client's close reply.
fn refuse(ws: &mut Ws, e: &ProtocolError) {
    fail(ws, e);
    linger(ws);
}

fn fail(ws: &mut Ws, e: &ProtocolError) {
    let _ = ws.get_ref().set_write_timeout(Some(CLOSE_WAIT));
    let msg = ServerMessage::Error {
        message: e.to_string(),
    };
    let _ = ws.write(Message::text(msg.to_text()));
    let _ = ws.close(Some(CloseFrame {
        code: e.close_code(),
        reason: e.reason().into(),
    }));
    let _ = ws.flush();
}

/// Ends the connection after our close frame: flushes what is still buffered (a slow client's frames go out
/// as it reads), shuts our sending side (the client sees the close frame, then the end of the stream) and
/// discards what the client still sends (its close reply) until it closes, for at most [`CLOSE_WAIT`].
/// It never reads through the WebSocket again: after some read errors (an oversized message) its reader
/// is in no state to continue.
fn linger(ws: &mut Ws) {
    let until = Instant::now() + CLOSE_WAIT;
    let _ = ws.get_ref().set_write_timeout(Some(TICK));
    while Instant::now() < until {
        match ws.flush() {
            Err(tungstenite::Error::Io(e)) if is_timeout(&e) => {}
            _ => break,
        }
    }
    let s = ws.get_mut();
    let _ = s.shutdown(std::net::Shutdown::Write);
    let _ = s.set_read_timeout(Some(TICK));
    let mut buf = [0u8; 4096];
    while Instant::now() < until {
        match s.read(&mut buf) {
            Ok(0) => break,
            Ok(_) => {}
            Err(e) if is_timeout(&e) || e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(_) => break,
        }
    }
}

/// Counts a session in `adamesh_serve_sessions` while it lives (also when its thread unwinds).
struct Active<'a>(&'a Shared);

impl<'a> Active<'a> {
    fn new(shared: &'a Shared) -> Self {
        shared.metrics.sessions_active.fetch_add(1, Relaxed);
        Active(shared)
    }
}

impl Drop for Active<'_> {
    fn drop(&mut self) {
        self.0.metrics.sessions_active.fetch_sub(1, Relaxed);
    }
}

fn is_timeout(e: &std::io::Error) -> bool {
    matches!(
        e.kind(),
        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
    )
}

fn read_error(e: tungstenite::Error, limit: usize) -> Option<ProtocolError> {
    match e {
        tungstenite::Error::Capacity(_) => Some(ProtocolError::TooBig { limit }),
        tungstenite::Error::Utf8(_) => Some(ProtocolError::BadJson("text is not UTF-8".into())),
        tungstenite::Error::Protocol(p) => Some(ProtocolError::Order(format!(
            "WebSocket protocol violation: {p}"
        ))),
        _ => None,
    }
}

/// A session whose `start` was accepted and whose pipeline is ready (the header is sent).
struct Session {
    id: u64,
    start: Start,
    probe: TcpStream,
    lookahead_ms: u32,
    pipeline: Pipeline,
}

impl Session {
    /// Waits for `start`, leases and prepares a pipeline, sends the header. Ok(None): the client left.
    fn start(shared: &Arc<Shared>, ws: &mut Ws, id: u64) -> Result<Option<Session>, ProtocolError> {
        let opts = &shared.opts;
        let limit = opts.max_message_bytes;
        let idle_until = Instant::now() + opts.idle;
        let _ = ws.get_ref().set_read_timeout(Some(TICK));
        let start = loop {
            if Instant::now() >= idle_until {
                return Err(ProtocolError::Idle(opts.idle.as_secs()));
            }
            if shared.cut.load(Relaxed) {
                return Err(ProtocolError::Shutdown);
            }
            match ws.read() {
                Ok(Message::Text(t)) => match parse_client(t.as_str()) {
                    Ok(ClientMessage::Start(s)) => match s.validate() {
                        Ok(s) => break s,
                        Err(e) => return Err(e),
                    },
                    Ok(ClientMessage::End {}) => {
                        return Err(ProtocolError::Order("end before start".into()))
                    }
                    Err(e) => return Err(e),
                },
                Ok(Message::Binary(_)) => {
                    return Err(ProtocolError::Order(
                        "binary audio before the start message".into(),
                    ))
                }
                Ok(Message::Close(_)) => {
                    linger(ws);
                    return Ok(None);
                }
                Ok(_) => {}
                Err(tungstenite::Error::Io(e)) if is_timeout(&e) => {}
                Err(e) => match read_error(e, limit) {
                    Some(p) => return Err(p),
                    None => return Ok(None),
                },
            }
        };
        let choice = match shared.catalog.resolve(start.profile.as_deref()) {
            Some(c) => c,
            None => {
                let name = start.profile.clone().unwrap_or_default();
                return Err(ProtocolError::UnknownProfile(name));
            }
        };
        let lookahead_ms = start
            .lookahead_ms
            .unwrap_or(shared.pool.default_lookahead());
        let internal = |e: crate::error::Error| ProtocolError::Internal(crate::error::chain(&e));
        let lease = match shared.pool.take(lookahead_ms) {
            Ok(l) => l,
            Err(e) => return Err(internal(e)),
        };
        let mut pipeline = lease.pipeline;
        if pipeline.source_rate() != start.sample_rate {
            pipeline = match pipeline.with_source_rate(start.sample_rate) {
                Ok(p) => p,
                Err(e) => {
                    shared.pool.discard();
                    return Err(internal(e));
                }
            };
        }
        let threads = shared.cfg.runtime.intra_threads;
        let profile = match &choice {
            Choice::Neutral => {
                pipeline.set_profile_now(ProfileSwitch {
                    expression: None,
                    pose_style: None,
                });
                None
            }
            Choice::File(path) => match pipeline.apply_profile_file(path, threads) {
                Ok(name) => Some(name),
                Err(e) => {
                    shared.pool.give_back(super::pool::Lease {
                        pipeline,
                        lookahead_ms,
                    });
                    return Err(internal(e));
                }
            },
        };
        let header = Header::new(
            id,
            &start,
            lookahead_ms,
            pipeline.algorithmic_latency() * 1e3,
            profile,
        );
        let probe = match ws.get_ref().try_clone() {
            Ok(p) => p,
            Err(e) => {
                shared.pool.give_back(super::pool::Lease {
                    pipeline,
                    lookahead_ms,
                });
                return Err(ProtocolError::Internal(e.to_string()));
            }
        };
        if ws
            .send(Message::text(ServerMessage::Header(header).to_text()))
            .is_err()
        {
            shared.pool.give_back(super::pool::Lease {
                pipeline,
                lookahead_ms,
            });
            return Ok(None);
        }
        let _ = ws.get_ref().set_write_timeout(Some(WRITE_WAIT));
        log::info!(
            "session {id}: {} Hz {:?} x{}, lookahead {lookahead_ms} ms",
            start.sample_rate,
            start.format,
            start.channels
        );
        Ok(Some(Session {
            id,
            start,
            probe,
            lookahead_ms,
            pipeline,
        }))
    }

    fn run(self, shared: &Arc<Shared>, ws: Ws, permit: SessionPermit) {
        let Session {
            id,
            start,
            probe,
            lookahead_ms,
            pipeline,
        } = self;
        let ws = Arc::new(Mutex::new(ws));
        shared.metrics.sessions_started.fetch_add(1, Relaxed);
        let active = Active::new(shared);
        let (tx, rx) = crossbeam_channel::bounded(AUDIO_QUEUE);
        let abort = Arc::new(AtomicBool::new(false));
        let writer = Writer {
            ws: ws.clone(),
            shared: shared.clone(),
            abort: abort.clone(),
            encoding: start.frames,
            rate: start.sample_rate,
            queue_frames: shared.opts.queue_frames.max(1),
            pending: Vec::new(),
            arrivals: Arrivals::default(),
            latencies: Vec::new(),
            frames: 0,
            sent: 0,
            dropped: 0,
            samples: 0,
            gone: false,
        };
        let worker = std::thread::Builder::new()
            .name("adamesh-sess".into())
            .spawn(move || inference(pipeline, writer, rx));
        let worker = match worker {
            Ok(w) => w,
            Err(e) => {
                let mut g = ws.lock();
                fail(
                    &mut g,
                    &ProtocolError::Internal(format!("cannot start a thread: {e}")),
                );
                shared.pool.discard();
                linger(&mut g);
                return;
            }
        };
        let outcome = read_loop(shared, &ws, &probe, &start, tx, &abort);
        if let Err(e) = &outcome {
            log::info!("session {id}: {e}");
            shared.metrics.session_error(e.reason());
            abort.store(true, Relaxed);
            fail(&mut ws.lock(), e);
        }
        match worker.join() {
            Ok((pipeline, result)) => {
                if let Err(e) = result {
                    log::warn!("session {id}: {e}");
                    shared.metrics.session_error(e.reason());
                }
                shared.pool.give_back(super::pool::Lease {
                    pipeline,
                    lookahead_ms,
                });
            }
            Err(_) => {
                log::error!("session {id}: the inference thread panicked");
                shared.metrics.session_error("internal");
                fail(
                    &mut ws.lock(),
                    &ProtocolError::Internal("the inference thread panicked".into()),
                );
                shared.pool.discard();
            }
        }
        // The session's work is done, its place free; what is left is the socket's end.
        drop(active);
        drop(permit);
        linger(&mut ws.lock());
    }
}

/// The connection thread's loop after the header: Ok when the client sent `end` and the inference thread
/// finished (or the client left), Err for a protocol violation or a limit.
fn read_loop(
    shared: &Arc<Shared>,
    ws: &Arc<Mutex<Ws>>,
    probe: &TcpStream,
    start: &Start,
    tx: Sender<ToInference>,
    abort: &AtomicBool,
) -> Result<(), ProtocolError> {
    let opts = &shared.opts;
    let max_samples = (opts.max_session.as_secs_f64() * start.sample_rate as f64) as u64;
    let mut tx = Some(tx);
    let mut last_message = Instant::now();
    let began = last_message;
    let mut samples: u64 = 0;
    let mut batch: Vec<(Result<Message, tungstenite::Error>, Instant)> =
        Vec::with_capacity(READ_BATCH);
    let mut byte = [0u8; 1];
    let _ = probe.set_read_timeout(Some(TICK));
    loop {
        if tx.is_some() && last_message.elapsed() >= opts.idle {
            return Err(ProtocolError::Idle(opts.idle.as_secs()));
        }
        if shared.cut.load(Relaxed) {
            return Err(ProtocolError::Shutdown);
        }
        // The length limit holds for wall time too (a client trickling audio cannot hold a place forever).
        if tx.is_some() && began.elapsed() >= opts.max_session {
            return Err(ProtocolError::TooLong(opts.max_session.as_secs()));
        }
        if tx.is_none() && abort.load(Relaxed) {
            // `end` was sent and the inference thread wrote `done` and the close (or gave up).
            return Ok(());
        }
        match probe.peek(&mut byte) {
            Ok(0) => {
                abort.store(true, Relaxed);
                return Ok(());
            }
            Ok(_) => {}
            Err(e) if is_timeout(&e) || e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(_) => {
                abort.store(true, Relaxed);
                return Ok(());
            }
        }
        {
            let mut g = ws.lock();
            let _ = probe.set_read_timeout(Some(READ_SLICE));
            while batch.len() < READ_BATCH {
                match g.read() {
                    Err(tungstenite::Error::Io(e)) if is_timeout(&e) => break,
                    r => {
                        let stop = r.is_err();
                        batch.push((r, Instant::now()));
                        if stop {
                            break;
                        }
                    }
                }
            }
            let _ = probe.set_read_timeout(Some(TICK));
        }
        for (r, arrival) in batch.drain(..) {
            last_message = arrival;
            let msg = match r {
                Ok(m) => m,
                Err(tungstenite::Error::ConnectionClosed | tungstenite::Error::AlreadyClosed) => {
                    abort.store(true, Relaxed);
                    return Ok(());
                }
                Err(e) => {
                    return match read_error(e, opts.max_message_bytes) {
                        Some(p) => Err(p),
                        None => {
                            abort.store(true, Relaxed);
                            Ok(())
                        }
                    }
                }
            };
            match msg {
                Message::Binary(bytes) => {
                    let Some(sender) = &tx else {
                        return Err(ProtocolError::Order("audio after end".into()));
                    };
                    let mut pcm = Vec::new();
                    decode_pcm(&bytes, start.format, start.channels, &mut pcm)?;
                    samples += pcm.len() as u64;
                    if samples > max_samples {
                        return Err(ProtocolError::TooLong(opts.max_session.as_secs()));
                    }
                    shared
                        .metrics
                        .audio_samples
                        .fetch_add(pcm.len() as u64, Relaxed);
                    if sender
                        .send(ToInference::Audio {
                            samples: pcm,
                            arrival,
                        })
                        .is_err()
                    {
                        // The inference thread gave up (its error is reported by the caller).
                        return Ok(());
                    }
                }
                Message::Text(t) => match parse_client(t.as_str())? {
                    ClientMessage::Start(_) => {
                        return Err(ProtocolError::Order("a second start".into()))
                    }
                    ClientMessage::End {} => {
                        let Some(sender) = tx.take() else {
                            return Err(ProtocolError::Order("a second end".into()));
                        };
                        let _ = sender.send(ToInference::End { arrival });
                    }
                },
                Message::Close(_) => {
                    if tx.is_some() {
                        abort.store(true, Relaxed);
                    }
                    return Ok(());
                }
                Message::Ping(_) | Message::Pong(_) | Message::Frame(_) => {}
            }
        }
    }
}

/// Arrival times of the PCM messages not yet needed by every frame: (end sample, exclusive; arrival).
#[derive(Default)]
struct Arrivals {
    chunks: VecDeque<(u64, Instant)>,
    end: Option<Instant>,
    received: u64,
}

impl Arrivals {
    fn push(&mut self, n: usize, at: Instant) {
        self.received += n as u64;
        self.chunks.push_back((self.received, at));
    }

    /// When source sample `s` arrived (the end message's arrival for samples past the stream's end, which
    /// exist only as padding).
    fn of(&self, s: u64) -> Option<Instant> {
        self.chunks
            .iter()
            .find(|(end, _)| *end > s)
            .map(|(_, t)| *t)
            .or(self.end)
            .or(self.chunks.back().map(|(_, t)| *t))
    }

    /// Forgets chunks that end at or before sample `s` (frames come in order).
    fn prune(&mut self, s: u64) {
        while self.chunks.len() > 1 && self.chunks.front().is_some_and(|(end, _)| *end <= s) {
            self.chunks.pop_front();
        }
    }
}

/// The inference thread's writing half: frames to the socket, with the queue bound and the counts.
struct Writer {
    ws: Arc<Mutex<Ws>>,
    shared: Arc<Shared>,
    abort: Arc<AtomicBool>,
    encoding: FrameEncoding,
    rate: u32,
    queue_frames: usize,
    /// Frames written into the WebSocket's buffer but not yet flushed: (own-audio arrival, newest-dependency
    /// arrival).
    pending: Vec<(Option<Instant>, Option<Instant>)>,
    arrivals: Arrivals,
    /// Latencies of the frames sent, seconds (for `done`; bounded by the session length limit).
    latencies: Vec<f32>,
    frames: u64,
    sent: u64,
    dropped: u64,
    samples: u64,
    /// The connection failed or was closed: nothing more is written.
    gone: bool,
}

impl Writer {
    fn emit(&mut self, f: &PipelineFrame) {
        self.frames += 1;
        let fps = FPS as u64;
        let own_end = ((f.index + 1) * self.rate as u64)
            .div_ceil(fps)
            .saturating_sub(1);
        let own = self.arrivals.of(own_end);
        let dep = self.arrivals.of(f.newest_source_sample.max(own_end));
        self.arrivals.prune(own_end);
        if self.gone || self.abort.load(Relaxed) {
            return;
        }
        if self.pending.len() >= self.queue_frames {
            self.dropped += 1;
            self.shared.metrics.frames_dropped.fetch_add(1, Relaxed);
            self.flush();
            return;
        }
        let msg = FrameMsg {
            frame: f.index,
            time: f.index as f64 / FPS,
            blendshapes: f.face.weights.to_vec(),
            head: f.face.head,
            latency_ms: own.map(|t| t.elapsed().as_secs_f64() * 1e3),
        };
        let message = match self.encoding {
            FrameEncoding::Json => Message::text(ServerMessage::Frame(msg).to_text()),
            FrameEncoding::F32 => Message::binary(frame_f32(&msg)),
        };
        let r = self.ws.lock().write(message);
        match r {
            Ok(()) => self.pending.push((own, dep)),
            Err(tungstenite::Error::Io(e)) if is_timeout(&e) => self.pending.push((own, dep)),
            Err(tungstenite::Error::WriteBufferFull(_)) => {
                self.dropped += 1;
                self.shared.metrics.frames_dropped.fetch_add(1, Relaxed);
            }
            Err(_) => self.gone = true,
        }
        self.flush();
    }

    /// Flushes the WebSocket's buffer; on success the pending frames have departed.
    fn flush(&mut self) {
        if self.gone {
            return;
        }
        let r = self.ws.lock().flush();
        match r {
            Ok(()) => {
                let now = Instant::now();
                let m = &self.shared.metrics;
                for (own, dep) in self.pending.drain(..) {
                    if let Some(t) = own {
                        let l = now.duration_since(t).as_secs_f64();
                        m.latency.observe(l);
                        self.latencies.push(l as f32);
                    }
                    if let Some(t) = dep {
                        m.compute_latency
                            .observe(now.duration_since(t).as_secs_f64());
                    }
                    self.sent += 1;
                    m.frames_sent.fetch_add(1, Relaxed);
                }
            }
            Err(tungstenite::Error::Io(e)) if is_timeout(&e) => {}
            Err(_) => self.gone = true,
        }
    }

    /// Sends `done` (after the last frames are flushed, waiting up to [`CLOSE_WAIT`]) and the close.
    fn finish(&mut self) {
        let until = Instant::now() + CLOSE_WAIT;
        while !self.pending.is_empty() && !self.gone && Instant::now() < until {
            self.flush();
            if !self.pending.is_empty() {
                std::thread::sleep(Duration::from_millis(5));
            }
        }
        // Frames still waiting after CLOSE_WAIT never leave: they count as dropped.
        let stuck = self.pending.len() as u64;
        self.pending.clear();
        self.dropped += stuck;
        self.shared.metrics.frames_dropped.fetch_add(stuck, Relaxed);
        let (p50, p99) = percentiles(&mut self.latencies);
        let done = Done {
            frames: self.frames,
            frames_sent: self.sent,
            frames_dropped: self.dropped,
            audio_samples: self.samples,
            audio_seconds: self.samples as f64 / self.rate as f64,
            latency_p50_ms: p50,
            latency_p99_ms: p99,
        };
        // A session the connection thread ended (an error it reports) gets no `done`.
        if !self.gone && !self.abort.load(Relaxed) {
            let mut g = self.ws.lock();
            let _ = g.get_ref().set_write_timeout(Some(CLOSE_WAIT));
            let _ = g.write(Message::text(ServerMessage::Done(done).to_text()));
            let _ = g.close(Some(CloseFrame {
                code: tungstenite::protocol::frame::coding::CloseCode::Normal,
                reason: "done".into(),
            }));
            let _ = g.flush();
            self.shared.metrics.sessions_completed.fetch_add(1, Relaxed);
        }
    }
}

/// p50 and p99 of `v` (seconds) in ms.
fn percentiles(v: &mut [f32]) -> (Option<f64>, Option<f64>) {
    if v.is_empty() {
        return (None, None);
    }
    v.sort_by(f32::total_cmp);
    let at = |q: f64| {
        let i = ((v.len() - 1) as f64 * q).round() as usize;
        v[i.min(v.len() - 1)] as f64 * 1e3
    };
    (Some(at(0.5)), Some(at(0.99)))
}

/// The inference thread: steps the pipeline per PCM message, writes the frames; returns the pipeline.
fn inference(
    mut pipeline: Pipeline,
    mut w: Writer,
    rx: Receiver<ToInference>,
) -> (Pipeline, Result<(), ProtocolError>) {
    let mut frames = Vec::with_capacity(8);
    let internal = |e: crate::error::Error| ProtocolError::Internal(crate::error::chain(&e));
    let result = loop {
        let msg = match rx.recv() {
            Ok(m) => m,
            // The connection thread ended the session (the client left, or an error it reports).
            Err(_) => break Ok(()),
        };
        frames.clear();
        let t0 = Instant::now();
        let (step, end) = match msg {
            ToInference::Audio { samples, arrival } => {
                w.arrivals.push(samples.len(), arrival);
                w.samples += samples.len() as u64;
                // The frames first, the pose stage's deferred work after they are sent (as the live worker).
                (pipeline.step_critical(&samples, &mut frames), false)
            }
            ToInference::End { arrival } => {
                w.arrivals.end = Some(arrival);
                (pipeline.finish(&mut frames), true)
            }
        };
        w.shared
            .metrics
            .inference_ns
            .fetch_add(t0.elapsed().as_nanos() as u64, Relaxed);
        if let Err(e) = step {
            let e = internal(e);
            w.abort.store(true, Relaxed);
            fail(&mut w.ws.lock(), &e);
            break Err(e);
        }
        for f in &frames {
            w.emit(f);
        }
        if !end {
            let t1 = Instant::now();
            let deferred = pipeline.run_deferred();
            w.shared
                .metrics
                .inference_ns
                .fetch_add(t1.elapsed().as_nanos() as u64, Relaxed);
            if let Err(e) = deferred {
                let e = internal(e);
                w.abort.store(true, Relaxed);
                fail(&mut w.ws.lock(), &e);
                break Err(e);
            }
        }
        if end {
            w.finish();
            w.abort.store(true, Relaxed);
            break Ok(());
        }
    };
    (pipeline, result)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arrivals_map_samples_to_their_message() {
        let t0 = Instant::now();
        let t1 = t0 + Duration::from_millis(20);
        let t2 = t0 + Duration::from_millis(40);
        let mut a = Arrivals::default();
        a.push(320, t0);
        a.push(320, t1);
        assert_eq!(a.of(0), Some(t0));
        assert_eq!(a.of(319), Some(t0));
        assert_eq!(a.of(320), Some(t1));
        assert_eq!(a.of(10_000), Some(t1));
        a.end = Some(t2);
        assert_eq!(a.of(10_000), Some(t2));
        a.prune(400);
        assert_eq!(a.chunks.len(), 1);
        assert_eq!(a.of(500), Some(t1));
    }

    #[test]
    fn percentiles_of_a_sorted_copy() {
        let mut v: Vec<f32> = (1..=100).rev().map(|i| i as f32 / 1000.0).collect();
        let (p50, p99) = percentiles(&mut v);
        assert!((p50.unwrap() - 51.0).abs() < 1e-3, "{p50:?}");
        assert!((p99.unwrap() - 99.0).abs() < 1e-3, "{p99:?}");
        assert_eq!(percentiles(&mut []), (None, None));
    }
}
