//! `adamesh serve` end to end: the real binary with the bundled models on an ephemeral port, driven by a
//! `tungstenite` client (and, once, by the `websockets` Python package and Prometheus' own text parser):
//! the protocol's happy path, every protocol error with its close code, the bearer token, the capacity
//! refusal (1013), a slow client that loses only its own frames, the probes and metrics, and the SIGTERM drain.

mod common;

use common::read_png;
use serde_json::Value;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use tungstenite::client::IntoClientRequest;
use tungstenite::{Message, WebSocket};

const TOKEN: &str = "test-token-7f3a";
/// Source samples per 40 ms frame at 16 kHz.
const HOP: usize = 640;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

struct Server {
    child: Child,
    addr: SocketAddr,
    stdout: std::sync::mpsc::Receiver<String>,
}

impl Server {
    /// Starts `adamesh serve` on 127.0.0.1:0 with `args` and waits until `/readyz` says ready.
    fn start(args: &[&str]) -> Server {
        let mut child = Command::new(env!("CARGO_BIN_EXE_adamesh"))
            .current_dir(root())
            .args(["serve", "--listen", "127.0.0.1:0"])
            .args(if args.contains(&"--preload") {
                &[][..]
            } else {
                &["--preload", "1"][..]
            })
            .args(args)
            .env_remove(adamesh::serve::TOKEN_ENV)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap();
        let out = child.stdout.take().unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(out).lines().map_while(Result::ok) {
                let _ = tx.send(line);
            }
        });
        let line = rx
            .recv_timeout(Duration::from_secs(60))
            .expect("the server printed no address");
        let addr = line
            .rsplit_once("http://")
            .unwrap_or_else(|| panic!("not an address line: {line}"))
            .1
            .parse()
            .unwrap();
        let s = Server {
            child,
            addr,
            stdout: rx,
        };
        let until = Instant::now() + Duration::from_secs(180);
        while s.get("/readyz").0 != 200 {
            assert!(Instant::now() < until, "the server never got ready");
            std::thread::sleep(Duration::from_millis(100));
        }
        s
    }

    /// A plain HTTP GET: (status, body).
    fn get(&self, path: &str) -> (u16, String) {
        self.get_with(path, None)
    }

    fn get_with(&self, path: &str, token: Option<&str>) -> (u16, String) {
        let mut s = TcpStream::connect(self.addr).unwrap();
        s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
        let auth = token.map_or(String::new(), |t| format!("Authorization: Bearer {t}\r\n"));
        write!(s, "GET {path} HTTP/1.1\r\nHost: x\r\n{auth}\r\n").unwrap();
        let mut text = String::new();
        s.read_to_string(&mut text).unwrap();
        let status = text[9..12].parse().unwrap();
        let body = text
            .split_once("\r\n\r\n")
            .map_or("", |(_, b)| b)
            .to_string();
        (status, body)
    }

    fn metric(&self, token: Option<&str>, name: &str) -> f64 {
        let (code, body) = self.get_with("/metrics", token);
        assert_eq!(code, 200, "{body}");
        body.lines()
            .find_map(|l| l.strip_prefix(name)?.strip_prefix(' '))
            .unwrap_or_else(|| panic!("no {name} in\n{body}"))
            .parse()
            .unwrap()
    }

    fn connect(&self, token: Option<&str>) -> Result<WebSocket<TcpStream>, tungstenite::Error> {
        connect_stream(TcpStream::connect(self.addr).unwrap(), self.addr, token)
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn connect_stream(
    stream: TcpStream,
    addr: SocketAddr,
    token: Option<&str>,
) -> Result<WebSocket<TcpStream>, tungstenite::Error> {
    stream
        .set_read_timeout(Some(Duration::from_secs(120)))
        .unwrap();
    let mut req = format!("ws://{addr}/v1/stream")
        .into_client_request()
        .unwrap();
    if let Some(t) = token {
        req.headers_mut()
            .insert("authorization", format!("Bearer {t}").parse().unwrap());
    }
    match tungstenite::client::client(req, stream) {
        Ok((ws, _)) => Ok(ws),
        Err(tungstenite::HandshakeError::Failure(e)) => Err(e),
        Err(tungstenite::HandshakeError::Interrupted(_)) => {
            panic!("blocking handshake interrupted")
        }
    }
}

/// The demo speech as 16 kHz mono samples.
fn demo() -> Vec<i16> {
    let mut r = hound::WavReader::open(root().join("assets/demo/demo.wav")).unwrap();
    assert_eq!(r.spec().sample_rate, 16_000);
    r.samples::<i16>().map(Result::unwrap).collect()
}

fn s16(samples: &[i16]) -> Vec<u8> {
    samples.iter().flat_map(|s| s.to_le_bytes()).collect()
}

fn start_msg(extra: Value) -> Message {
    let mut m =
        serde_json::json!({"type":"start","sample_rate":16000,"channels":1,"format":"s16le"});
    if let (Some(m), Some(e)) = (m.as_object_mut(), extra.as_object()) {
        for (k, v) in e {
            m.insert(k.clone(), v.clone());
        }
    }
    Message::text(m.to_string())
}

/// What a session got back.
#[derive(Debug, Default)]
struct Outcome {
    header: Option<Value>,
    frames: Vec<Value>,
    binary_frames: Vec<Vec<u8>>,
    done: Option<Value>,
    error: Option<String>,
    close: Option<u16>,
}

/// Reads until the server closes.
fn collect(ws: &mut WebSocket<TcpStream>) -> Outcome {
    let mut o = Outcome::default();
    loop {
        match ws.read() {
            Ok(Message::Text(t)) => {
                let v: Value = serde_json::from_str(t.as_str()).unwrap();
                match v["type"].as_str().unwrap() {
                    "header" => o.header = Some(v),
                    "frame" => o.frames.push(v),
                    "done" => o.done = Some(v),
                    "error" => o.error = Some(v["message"].as_str().unwrap().to_string()),
                    other => panic!("unknown message type {other}"),
                }
            }
            Ok(Message::Binary(b)) => o.binary_frames.push(b.to_vec()),
            Ok(Message::Close(c)) => o.close = c.map(|c| u16::from(c.code)),
            Ok(_) => {}
            Err(tungstenite::Error::ConnectionClosed) => break,
            Err(e) => panic!("reading: {e} ({o:?})"),
        }
    }
    o
}

/// Streams `samples` (20 ms messages, as fast as the server takes them) and `end`; returns the outcome.
fn stream_all(
    ws: &mut WebSocket<TcpStream>,
    start: Message,
    bytes: &[u8],
    chunk: usize,
) -> Outcome {
    ws.send(start).unwrap();
    for c in bytes.chunks(chunk) {
        ws.send(Message::binary(c.to_vec())).unwrap();
    }
    ws.send(Message::text(r#"{"type":"end"}"#)).unwrap();
    collect(ws)
}

/// Frames a stream of `n` samples at 16 kHz gives: one per started 40 ms.
fn expected_frames(n: usize) -> usize {
    n.div_ceil(HOP)
}

/// Sends `start` (and waits for the header), for sessions kept open.
fn open_session(s: &Server, token: Option<&str>) -> WebSocket<TcpStream> {
    let mut ws = s.connect(token).unwrap();
    ws.send(start_msg(serde_json::json!({}))).unwrap();
    match ws.read().unwrap() {
        Message::Text(t) => assert!(t.as_str().contains(r#""type":"header""#), "{t}"),
        m => panic!("expected the header, got {m:?}"),
    }
    ws
}

/// Sends `messages` and returns the outcome: for protocol errors.
fn exchange(s: &Server, messages: Vec<Message>) -> Outcome {
    let mut ws = s.connect(Some(TOKEN)).unwrap();
    for m in messages {
        // The server may close before the last of them (that is what is tested).
        if ws.send(m).is_err() {
            break;
        }
    }
    collect(&mut ws)
}

#[test]
fn happy_path_then_every_protocol_error_then_probes_and_metrics() {
    let s = Server::start(&[
        "--token",
        TOKEN,
        "--max-message-bytes",
        "65536",
        "--idle-seconds",
        "2",
    ]);
    let samples = demo();
    let mut ws = s.connect(Some(TOKEN)).unwrap();
    let o = stream_all(
        &mut ws,
        start_msg(serde_json::json!({"lookahead_ms": 40})),
        &s16(&samples),
        HOP,
    );
    assert_eq!(o.error, None);
    assert_eq!(o.close, Some(1000));
    let header = o.header.unwrap();
    assert_eq!(header["format"], "adamesh-animation");
    assert_eq!(header["version"], 1);
    assert_eq!(header["fps"], 25.0);
    assert_eq!(header["head_units"], "degrees");
    assert_eq!(header["lookahead_ms"], 40);
    assert_eq!(
        header["blendshape_names"],
        serde_json::json!(adamesh::arkit::NAMES.to_vec())
    );
    let n = expected_frames(samples.len());
    assert_eq!(o.frames.len(), n, "frames for {} samples", samples.len());
    let jaw = adamesh::arkit::index_of("jawOpen").unwrap();
    let mut max_jaw = 0.0f64;
    for (i, f) in o.frames.iter().enumerate() {
        assert_eq!(f["frame"], i as u64);
        assert!((f["time"].as_f64().unwrap() - i as f64 / 25.0).abs() < 1e-9);
        let w = f["blendshapes"].as_array().unwrap();
        assert_eq!(w.len(), 52);
        max_jaw = max_jaw.max(w[jaw].as_f64().unwrap());
        for k in ["pitch", "yaw", "roll"] {
            assert!(f["head"][k].as_f64().unwrap().is_finite(), "{f}");
        }
        assert!(f["latency_ms"].as_f64().unwrap() >= 0.0, "{f}");
    }
    assert!(max_jaw > 0.2, "the mouth never opened on speech: {max_jaw}");
    let done = o.done.unwrap();
    assert_eq!(done["frames"], n as u64);
    assert_eq!(done["frames_sent"], n as u64);
    assert_eq!(done["frames_dropped"], 0);
    assert_eq!(done["audio_samples"], samples.len() as u64);

    // Every protocol error: its message, its close code, and the server goes on.
    let start = || start_msg(serde_json::json!({}));
    let cases: Vec<(&str, Vec<Message>, u16, &str)> = vec![
        (
            "binary before start",
            vec![Message::binary(vec![0u8; 640])],
            1002,
            "before the start",
        ),
        (
            "bad JSON",
            vec![Message::text("{not json")],
            1007,
            "cannot read",
        ),
        (
            "unknown type",
            vec![Message::text(r#"{"type":"hello"}"#)],
            1007,
            "cannot read",
        ),
        (
            "end before start",
            vec![Message::text(r#"{"type":"end"}"#)],
            1002,
            "end before start",
        ),
        (
            "wrong sample rate",
            vec![start_msg(serde_json::json!({"sample_rate": 1000}))],
            1003,
            "sample_rate",
        ),
        (
            "wrong format",
            vec![start_msg(serde_json::json!({"format": "mp3"}))],
            1003,
            "format",
        ),
        (
            "wrong channels",
            vec![start_msg(serde_json::json!({"channels": 6}))],
            1003,
            "channels",
        ),
        (
            "unknown profile",
            vec![start_msg(serde_json::json!({"profile": "nobody"}))],
            1008,
            "unknown profile",
        ),
        (
            "a path as profile",
            vec![start_msg(
                serde_json::json!({"profile": "../profiles/default"}),
            )],
            1008,
            "unknown profile",
        ),
        (
            "oversized message",
            vec![start(), Message::binary(vec![0u8; 100_000])],
            1009,
            "larger than 65536",
        ),
        (
            "partial sample",
            vec![start(), Message::binary(vec![0u8; 641])],
            1007,
            "whole number",
        ),
        ("second start", vec![start(), start()], 1002, "second start"),
        (
            "audio after end",
            vec![
                start(),
                Message::text(r#"{"type":"end"}"#),
                Message::binary(vec![0u8; 640]),
            ],
            1002,
            "after end",
        ),
        ("idle before start", vec![], 1008, "no message for 2 s"),
    ];
    let mut completed = 1;
    for (what, msgs, code, text) in cases {
        let o = exchange(&s, msgs);
        // "audio after end": the (empty) stream may be done and closed before the violation is read.
        if what == "audio after end" && o.done.is_some() {
            completed += 1;
            continue;
        }
        let e = o
            .error
            .unwrap_or_else(|| panic!("{what}: no error message ({:?})", o.close));
        assert!(e.contains(text), "{what}: {e}");
        assert_eq!(o.close, Some(code), "{what}: {e}");
    }

    // The bearer token: none or a wrong one get 401 before any WebSocket exists.
    for t in [None, Some("wrong")] {
        match s.connect(t) {
            Err(tungstenite::Error::Http(r)) => assert_eq!(r.status(), 401),
            other => panic!("token {t:?}: expected 401, got {other:?}"),
        }
    }
    assert_eq!(s.get("/metrics").0, 401);
    assert_eq!(s.get("/v1/profiles").0, 401);
    // The browser client's files are public (the page passes ?token= to /v1/stream).
    assert_eq!(s.get("/").0, 200);
    assert_eq!(s.get("/nothing-here").0, 401);

    // Still serving: a short session completes.
    let mut ws = s.connect(Some(TOKEN)).unwrap();
    let o = stream_all(
        &mut ws,
        start_msg(serde_json::json!({"profile": "none"})),
        &s16(&samples[..16_000]),
        3200,
    );
    assert_eq!(o.frames.len(), 25);
    assert_eq!(o.header.unwrap()["profile"], Value::Null);

    // Probes and metrics.
    assert_eq!(s.get("/healthz"), (200, "ok\n".into()));
    assert_eq!(s.get("/readyz"), (200, "ready\n".into()));
    let m = |name: &str| s.metric(Some(TOKEN), name);
    assert_eq!(m("adamesh_serve_sessions"), 0.0);
    assert_eq!(
        m("adamesh_serve_sessions_completed_total"),
        f64::from(completed + 1)
    );
    assert_eq!(m("adamesh_serve_frames_sent_total"), (n + 25) as f64);
    assert_eq!(m("adamesh_serve_frames_dropped_total"), 0.0);
    assert_eq!(
        m("adamesh_serve_frame_latency_seconds_count"),
        (n + 25) as f64
    );
    assert_eq!(
        m("adamesh_serve_frame_latency_seconds_bucket{le=\"+Inf\"}"),
        (n + 25) as f64
    );
    assert_eq!(
        m("adamesh_serve_refusals_total{reason=\"unauthorized\"}"),
        5.0
    );
    assert_eq!(
        m("adamesh_serve_session_errors_total{reason=\"too_big\"}"),
        1.0
    );
    assert_eq!(
        m("adamesh_serve_session_errors_total{reason=\"unknown_profile\"}"),
        2.0
    );
    assert_eq!(
        m("adamesh_serve_session_errors_total{reason=\"idle\"}"),
        1.0
    );
    assert_eq!(m("adamesh_serve_capacity"), 8.0);
    let (code, profiles) = s.get_with("/v1/profiles", Some(TOKEN));
    assert_eq!(code, 200);
    let v: Value = serde_json::from_str(&profiles).unwrap();
    assert!(
        v["profiles"]
            .as_array()
            .unwrap()
            .contains(&Value::from("default")),
        "{v}"
    );

    // Prometheus' own parser reads the whole exposition.
    let (_, text) = s.get_with("/metrics", Some(TOKEN));
    let parsed = python(
        "import sys, json\nfrom prometheus_client.parser import text_string_to_metric_families as f\n\
         print(json.dumps({m.name: [m.type, len(m.samples)] for m in f(sys.stdin.read())}))",
        &[],
        Some(&text),
    );
    assert_eq!(
        parsed["adamesh_serve_frame_latency_seconds"][0], "histogram",
        "{parsed}"
    );
    assert_eq!(
        parsed["adamesh_serve_frames_sent"][0], "counter",
        "{parsed}"
    );
    assert_eq!(parsed["adamesh_serve_sessions"][0], "gauge", "{parsed}");
}

/// Runs Python code (`.venv/bin/python`) with `args`, `stdin`; returns its stdout as JSON.
fn python(code: &str, args: &[&str], stdin: Option<&str>) -> Value {
    let py = root().join(".venv/bin/python");
    assert!(
        py.exists(),
        "{} missing: run scripts/setup-python.sh",
        py.display()
    );
    let mut child = Command::new(&py)
        .arg("-c")
        .arg(code)
        .args(args)
        .current_dir(root())
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    if let Some(t) = stdin {
        child.stdin.take().unwrap().write_all(t.as_bytes()).unwrap();
    }
    drop(child.stdin.take());
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "python failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn f32_audio_at_48k_and_binary_frames() {
    let s = Server::start(&[]);
    let samples = demo();
    // 48 kHz by repeating each sample three times (the content only needs to be speech-like).
    let pcm: Vec<u8> = samples
        .iter()
        .flat_map(|&v| std::iter::repeat_n(v as f32 / 32768.0, 3))
        .flat_map(f32::to_le_bytes)
        .collect();
    let mut ws = s.connect(None).unwrap();
    let start =
        start_msg(serde_json::json!({"sample_rate": 48000, "format": "f32le", "frames": "f32"}));
    let o = stream_all(&mut ws, start, &pcm, 960 * 4);
    assert_eq!(o.error, None);
    assert_eq!(o.header.unwrap()["frames"], "f32");
    assert!(o.frames.is_empty());
    let n = expected_frames(samples.len());
    assert_eq!(o.binary_frames.len(), n);
    for (i, b) in o.binary_frames.iter().enumerate() {
        assert_eq!(b.len(), adamesh::serve::protocol::F32_FRAME_BYTES);
        assert_eq!(u32::from_le_bytes([b[0], b[1], b[2], b[3]]), i as u32);
        let time = f32::from_le_bytes([b[4], b[5], b[6], b[7]]);
        assert!((time - i as f32 / 25.0).abs() < 1e-4);
    }
    assert_eq!(o.done.unwrap()["frames_sent"], n as u64);
}

#[test]
fn capacity_refuses_with_1013_and_readyz_follows() {
    let s = Server::start(&[
        "--capacity",
        "2",
        "--preload",
        "2",
        "--max-session-seconds",
        "2",
    ]);
    let mut a = open_session(&s, None);
    let _b = open_session(&s, None);
    assert_eq!(s.get("/readyz"), (503, "at capacity\n".into()));
    let mut c = s.connect(None).unwrap();
    let _ = c.send(start_msg(serde_json::json!({})));
    let o = collect(&mut c);
    assert_eq!(o.close, Some(1013));
    assert!(o.error.unwrap().contains("capacity"));
    assert_eq!(
        s.metric(None, "adamesh_serve_refusals_total{reason=\"capacity\"}"),
        1.0
    );
    assert_eq!(s.metric(None, "adamesh_serve_sessions"), 2.0);
    // One session ends; a place is free again.
    a.send(Message::binary(s16(&demo()[..8000]))).unwrap();
    a.send(Message::text(r#"{"type":"end"}"#)).unwrap();
    let o = collect(&mut a);
    assert_eq!(o.frames.len(), expected_frames(8000));
    let until = Instant::now() + Duration::from_secs(10);
    while s.get("/readyz").0 != 200 {
        assert!(Instant::now() < until, "readyz never recovered");
        std::thread::sleep(Duration::from_millis(50));
    }
    let mut d = open_session(&s, None);
    d.send(Message::text(r#"{"type":"end"}"#)).unwrap();
    assert_eq!(collect(&mut d).close, Some(1000));
    // The session length limit (2 s here): 3 s of audio end the session with 1008.
    let mut e = open_session(&s, None);
    for c in s16(&demo()[..48_000]).chunks(HOP * 2) {
        if e.send(Message::binary(c.to_vec())).is_err() {
            break;
        }
    }
    let o = collect(&mut e);
    assert_eq!(o.close, Some(1008));
    assert!(o.error.unwrap().contains("longer than 2 s"));
}

#[test]
fn a_slow_client_loses_its_own_frames_and_delays_nobody() {
    let s = Server::start(&[
        "--preload",
        "2",
        "--queue-frames",
        "5",
        "--send-buffer-bytes",
        "4096",
    ]);
    let samples = demo();
    let bytes = s16(&samples);
    // The slow client: a small receive buffer, sends all its audio, then reads nothing for a while.
    let sock = socket2::Socket::new(socket2::Domain::IPV4, socket2::Type::STREAM, None).unwrap();
    sock.set_recv_buffer_size(4096).unwrap();
    sock.connect(&s.addr.into()).unwrap();
    let mut slow = connect_stream(sock.into(), s.addr, None).unwrap();
    slow.send(start_msg(serde_json::json!({}))).unwrap();
    for c in bytes.chunks(HOP * 2) {
        slow.send(Message::binary(c.to_vec())).unwrap();
    }
    // Meanwhile a normal client streams the same speech and gets every frame.
    let mut fast = s.connect(None).unwrap();
    let o = stream_all(&mut fast, start_msg(serde_json::json!({})), &bytes, HOP);
    let n = expected_frames(samples.len());
    assert_eq!(o.frames.len(), n);
    assert_eq!(o.done.unwrap()["frames_dropped"], 0);
    // Give the slow session time to compute all its frames, then end it and read.
    let until = Instant::now() + Duration::from_secs(60);
    while s.metric(None, "adamesh_serve_frames_dropped_total") < 100.0 {
        assert!(
            Instant::now() < until,
            "the slow session dropped too little"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    slow.send(Message::text(r#"{"type":"end"}"#)).unwrap();
    let o = collect(&mut slow);
    let done = o.done.expect("the slow client got no done");
    let (frames, sent, dropped) = (
        done["frames"].as_u64().unwrap(),
        done["frames_sent"].as_u64().unwrap(),
        done["frames_dropped"].as_u64().unwrap(),
    );
    assert_eq!(frames, n as u64);
    assert!(dropped >= 100, "{done}");
    assert_eq!(sent + dropped, frames, "{done}");
    assert_eq!(o.frames.len() as u64, sent, "{done}");
    // The frames that came are in order, with gaps where frames were dropped.
    let idx: Vec<u64> = o
        .frames
        .iter()
        .map(|f| f["frame"].as_u64().unwrap())
        .collect();
    assert!(idx.windows(2).all(|w| w[0] < w[1]), "{idx:?}");
}

#[test]
fn sigterm_drains_running_sessions_and_refuses_new_ones() {
    let mut s = Server::start(&["--preload", "1"]);
    let samples = demo();
    let mut a = open_session(&s, None);
    a.send(Message::binary(s16(&samples[..32_000]))).unwrap();
    let pid = s.child.id().to_string();
    assert!(Command::new("kill")
        .args(["-TERM", &pid])
        .status()
        .unwrap()
        .success());
    let until = Instant::now() + Duration::from_secs(10);
    while s.get("/readyz") != (503, "draining\n".into()) {
        assert!(Instant::now() < until, "readyz never said draining");
        std::thread::sleep(Duration::from_millis(20));
    }
    assert_eq!(s.get("/healthz").0, 200);
    let mut b = s.connect(None).unwrap();
    let _ = b.send(start_msg(serde_json::json!({})));
    let o = collect(&mut b);
    assert_eq!(o.close, Some(1013));
    assert!(o.error.unwrap().contains("draining"));
    // The running session finishes normally.
    a.send(Message::binary(s16(&samples[32_000..48_000])))
        .unwrap();
    a.send(Message::text(r#"{"type":"end"}"#)).unwrap();
    let o = collect(&mut a);
    assert_eq!(o.frames.len(), expected_frames(48_000));
    assert_eq!(o.close, Some(1000));
    let until = Instant::now() + Duration::from_secs(20);
    let status = loop {
        if let Some(st) = s.child.try_wait().unwrap() {
            break st;
        }
        assert!(
            Instant::now() < until,
            "the server did not exit after draining"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(status.success(), "{status}");
    let lines: Vec<String> = s.stdout.try_iter().collect();
    assert!(
        lines
            .iter()
            .any(|l| l.contains("stopped after 1 sessions (1 completed)")),
        "{lines:?}"
    );
}

#[test]
fn python_websockets_client_streams_two_sessions() {
    let s = Server::start(&["--token", TOKEN, "--preload", "2"]);
    let url = format!("ws://{}/v1/stream", s.addr);
    let wav = root().join("assets/demo/demo.wav");
    let script = std::fs::read_to_string(root().join("scripts/serve_client.py")).unwrap();
    let v = python(
        &script,
        &[
            "--url",
            &url,
            "--wav",
            path_str(&wav),
            "--sessions",
            "2",
            "--token",
            TOKEN,
            "--lookahead-ms",
            "40",
        ],
        None,
    );
    let sum = &v["summary"];
    assert_eq!(sum["completed"], 2, "{v}");
    assert_eq!(sum["errors"], serde_json::json!([]), "{v}");
    assert_eq!(sum["frames_dropped"], 0, "{v}");
    let n = expected_frames(demo().len()) as u64;
    for r in v["results"].as_array().unwrap() {
        assert_eq!(r["frames"], n, "{r}");
        assert_eq!(r["frame_indices_ok"], true, "{r}");
        assert_eq!(r["close_code"], 1000, "{r}");
        assert_eq!(r["first"]["blendshapes"], 52, "{r}");
        assert!(r["max_jaw_open"].as_f64().unwrap() > 0.2, "{r}");
    }
}

fn path_str(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn browser_client_streams_a_fake_microphone_and_the_mouth_opens() {
    let s = Server::start(&["--token", TOKEN]);
    let dir = tempfile::tempdir().unwrap();
    let url = format!("http://{}/?token={TOKEN}&lookahead_ms=40", s.addr);
    let out = Command::new("node")
        .arg(root().join("tools/gltf-check/serve-client.mjs"))
        .arg(&url)
        .arg(root().join("assets/demo/demo.wav"))
        .arg(dir.path())
        .output()
        .unwrap_or_else(|e| {
            panic!(
                "cannot run node ({e}): install it with scripts/setup.sh (scripts/setup.d/gltf.sh)"
            )
        });
    assert!(
        out.status.success(),
        "serve-client.mjs failed: {}\n{}",
        String::from_utf8_lossy(&out.stderr),
        String::from_utf8_lossy(&out.stdout)
    );
    let r: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(r["blendshapes"], 52, "{r}");
    assert!(r["jawOpen"].as_f64().unwrap() >= 0.3, "{r}");
    assert!(r["frames"].as_u64().unwrap() >= 25, "{r}");
    // The page's own capture rate (Chromium's fake device), resampled by the server.
    assert!(r["sampleRate"].as_u64().unwrap() >= 8000, "{r}");
    let (open, closed) = (
        read_png(&dir.path().join("open.png")),
        read_png(&dir.path().join("closed.png")),
    );
    let size = r["size"].as_u64().unwrap() as u32;
    assert_eq!((open.width, open.height), (size, size));
    // The mouth region: the union of the mouth cavity's boxes in both shots.
    let bx: Vec<u32> = (0..4)
        .map(|i| {
            let (p, q) = (
                r["openBox"][i].as_i64().unwrap(),
                r["closedBox"][i].as_i64().unwrap(),
            );
            (if i < 2 { p.min(q) } else { p.max(q) }).clamp(0, i64::from(size)) as u32
        })
        .collect();
    assert!(
        bx[2] > bx[0] && bx[3] > bx[1],
        "empty mouth box {bx:?}: {r}"
    );
    let (mut diff, mut dark_open, mut dark_closed, mut n) = (0.0, 0.0, 0.0, 0.0);
    let luma = |p: [u8; 4]| u32::from(p[0]) + u32::from(p[1]) + u32::from(p[2]);
    for y in bx[1]..bx[3] {
        for x in bx[0]..bx[2] {
            let (p, q) = (open.pixel(x, y), closed.pixel(x, y));
            diff += (0..3)
                .map(|c| (f64::from(p[c]) - f64::from(q[c])).abs())
                .sum::<f64>()
                / 3.0;
            dark_open += f64::from(u8::from(luma(p) < 90));
            dark_closed += f64::from(u8::from(luma(q) < 90));
            n += 1.0;
        }
    }
    let (diff, dark_open, dark_closed) = (diff / n, dark_open / n, dark_closed / n);
    eprintln!("mouth region {bx:?}: mean difference {diff:.1}, dark share {dark_open:.3} open, {dark_closed:.3} closed");
    assert!(
        diff > 8.0,
        "the mouth looks the same open and closed: {diff}"
    );
    assert!(
        dark_open > dark_closed + 0.03,
        "the open mouth shows no more of its dark inside: {dark_open} vs {dark_closed}"
    );
    assert_ne!(
        open.pixel(size / 2, size / 2),
        open.pixel(2, 2),
        "a blank render"
    );
    // Keep the screenshots for the record.
    let keep = root().join("out/serve");
    std::fs::create_dir_all(&keep).unwrap();
    for f in ["open.png", "closed.png"] {
        std::fs::copy(dir.path().join(f), keep.join(format!("browser-{f}"))).unwrap();
    }
}

/// The deploy files agree with the server: readiness on /readyz, the port, the HPA's metric exists.
#[test]
fn deploy_manifests_parse_and_name_what_the_server_has() {
    let v = python(
        "import json, glob, yaml\n\
         docs = {d['kind']: d for f in sorted(glob.glob('deploy/k8s/*.yaml')) for d in yaml.safe_load_all(open(f))}\n\
         c = docs['Deployment']['spec']['template']['spec']['containers'][0]\n\
         print(json.dumps({'kinds': sorted(docs), 'readiness': c['readinessProbe']['httpGet']['path'],\n\
           'liveness': c['livenessProbe']['httpGet']['path'], 'port': c['ports'][0]['containerPort'],\n\
           'env': [e['name'] for e in c['env']],\n\
           'hpa_metric': docs['HorizontalPodAutoscaler']['spec']['metrics'][0]['pods']['metric']['name'],\n\
           'service_target': docs['Service']['spec']['ports'][0]['targetPort']}))",
        &[],
        None,
    );
    assert_eq!(
        v["kinds"],
        serde_json::json!(["Deployment", "HorizontalPodAutoscaler", "Secret", "Service"])
    );
    assert_eq!(v["readiness"], "/readyz");
    assert_eq!(v["liveness"], "/healthz");
    assert_eq!(v["port"], 8750);
    assert_eq!(v["service_target"], "http");
    assert_eq!(v["env"], serde_json::json!([adamesh::serve::TOKEN_ENV]));
    let metrics = adamesh::serve::metrics::Metrics::default().render(8, false, 0);
    let name = v["hpa_metric"].as_str().unwrap();
    assert!(metrics.contains(&format!("# TYPE {name} gauge")), "{name}");
    let containerfile = std::fs::read_to_string(root().join("deploy/Containerfile")).unwrap();
    assert!(containerfile.contains("EXPOSE 8750"));
    assert!(containerfile.contains("\"0.0.0.0:8750\""));
}
