//! `adamesh live --vtube-studio`: the plugin against a local mock of VTube Studio's public WebSocket API that
//! answers as the published schema says (github.com/DenchiSoft/VTubeStudio, README "API Details"). The mock
//! checks every request's envelope and payload as JSON, independently of the runtime's own types.
//!
//! Two runs share one config directory:
//! 1. A token is asked for once and stored (0600); parameters are injected at the frame rate (~25 Hz) with
//!    VTS's default parameter ids and within their ranges; the mock then "restarts" (drops the connection,
//!    refuses connections for a second): the plugin reconnects and authenticates with the stored token.
//! 2. The stored token is reused without a new request; the mock then revokes it (APIError 50 on an
//!    injection, `authenticated: false` for the old token): the plugin asks for a new token, stores it and
//!    goes on injecting.

mod common;

use common::*;
use serde_json::{json, Value};
use std::collections::HashMap;
use std::net::{TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tungstenite::Message;

/// VTS's default input parameters and their ranges (the ones a plugin may set without creating them).
const DEFAULT_PARAMS: &[(&str, f64, f64)] = &[
    ("FacePositionX", -10.0, 10.0),
    ("FacePositionY", -10.0, 10.0),
    ("FacePositionZ", -10.0, 10.0),
    ("FaceAngleX", -30.0, 30.0),
    ("FaceAngleY", -30.0, 30.0),
    ("FaceAngleZ", -30.0, 30.0),
    ("MouthSmile", 0.0, 1.0),
    ("MouthOpen", 0.0, 1.0),
    ("MouthX", -1.0, 1.0),
    ("Brows", 0.0, 1.0),
    ("BrowLeftY", 0.0, 1.0),
    ("BrowRightY", 0.0, 1.0),
    ("EyeOpenLeft", 0.0, 1.0),
    ("EyeOpenRight", 0.0, 1.0),
    ("EyeLeftX", -1.0, 1.0),
    ("EyeLeftY", -1.0, 1.0),
    ("EyeRightX", -1.0, 1.0),
    ("EyeRightY", -1.0, 1.0),
    ("CheekPuff", 0.0, 1.0),
    ("TongueOut", 0.0, 1.0),
];

/// The parameters the issue asks for, which every injection must carry.
const REQUIRED: &[&str] = &[
    "MouthOpen",
    "MouthSmile",
    "FaceAngleX",
    "FaceAngleY",
    "FaceAngleZ",
    "EyeOpenLeft",
    "EyeOpenRight",
    "BrowLeftY",
    "BrowRightY",
];

#[derive(Default)]
struct State {
    /// Tokens VTS would accept.
    valid: Vec<String>,
    issued: u32,
    token_requests: u32,
    /// (token, accepted)
    auths: Vec<(String, bool)>,
    /// (connection number, arrival) of every injection.
    injections: Vec<(u64, Instant)>,
    violations: Vec<String>,
    /// Revoke all tokens at the next injection.
    revoke: bool,
}

struct Mock {
    port: u16,
    state: Arc<Mutex<State>>,
    /// Bumped to drop every connection (a VTS restart).
    epoch: Arc<AtomicU64>,
    /// While set, connections are refused (the listener is closed).
    down: Arc<AtomicBool>,
    connections: Arc<AtomicU64>,
    quit: Arc<AtomicBool>,
}

impl Drop for Mock {
    fn drop(&mut self) {
        self.quit.store(true, Ordering::SeqCst);
    }
}

fn reply(id: &Value, message_type: &str, data: Value) -> Message {
    Message::text(
        json!({
            "apiName": "VTubeStudioPublicAPI",
            "apiVersion": "1.0",
            "timestamp": 1625405710728u64,
            "requestID": id,
            "messageType": message_type,
            "data": data,
        })
        .to_string(),
    )
}

fn api_error(id: &Value, error_id: i64, message: &str) -> Message {
    reply(
        id,
        "APIError",
        json!({"errorID": error_id, "message": message}),
    )
}

fn name_ok(v: &Value) -> bool {
    v.as_str()
        .is_some_and(|s| (3..=32).contains(&s.chars().count()))
}

/// Checks an InjectParameterDataRequest's data against the schema; the violations found.
fn check_injection(data: &Value) -> Vec<String> {
    let mut bad = Vec::new();
    if !data["faceFound"].is_boolean() {
        bad.push("faceFound is not a boolean".into());
    }
    if !matches!(data["mode"].as_str(), Some("set") | Some("add") | None) {
        bad.push(format!("mode {}", data["mode"]));
    }
    let Some(list) = data["parameterValues"].as_array() else {
        return vec!["parameterValues is not an array".into()];
    };
    for req in REQUIRED {
        if !list.iter().any(|p| p["id"] == *req) {
            bad.push(format!("{req} missing"));
        }
    }
    for p in list {
        let id = p["id"].as_str().unwrap_or_default();
        let Some(&(_, lo, hi)) = DEFAULT_PARAMS.iter().find(|d| d.0 == id) else {
            bad.push(format!("unknown parameter {id:?}"));
            continue;
        };
        match p["value"].as_f64() {
            Some(v) if (lo..=hi).contains(&v) => {}
            other => bad.push(format!("{id} = {other:?} outside {lo}..={hi}")),
        }
        if let Some(w) = p.get("weight") {
            if !w.as_f64().is_some_and(|w| (0.0..=1.0).contains(&w)) {
                bad.push(format!("{id} weight {w}"));
            }
        }
    }
    bad
}

fn serve_connection(stream: TcpStream, conn: u64, m: Arc<Mock>, epoch: u64) {
    stream
        .set_read_timeout(Some(Duration::from_millis(20)))
        .unwrap();
    let mut ws = match tungstenite::accept(stream) {
        Ok(ws) => ws,
        Err(_) => return,
    };
    let mut authed = false;
    loop {
        if m.quit.load(Ordering::SeqCst) || m.epoch.load(Ordering::SeqCst) != epoch {
            return; // dropped without a close frame, as a killed VTS would
        }
        let msg = match ws.read() {
            Ok(Message::Text(t)) => t.to_string(),
            Ok(Message::Close(_)) => {
                let _ = ws.flush();
                return;
            }
            Ok(_) => continue,
            Err(tungstenite::Error::Io(e))
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                continue
            }
            Err(_) => return,
        };
        let v: Value = match serde_json::from_str(&msg) {
            Ok(v) => v,
            Err(e) => {
                m.state
                    .lock()
                    .unwrap()
                    .violations
                    .push(format!("not JSON: {e}"));
                continue;
            }
        };
        let mut st = m.state.lock().unwrap();
        if v["apiName"] != "VTubeStudioPublicAPI" || v["apiVersion"] != "1.0" {
            st.violations.push(format!("bad envelope {v}"));
        }
        let id = v["requestID"].clone();
        if !id
            .as_str()
            .is_some_and(|s| (1..=64).contains(&s.len()) && s.is_ascii())
        {
            st.violations.push(format!("bad requestID {id}"));
        }
        let data = &v["data"];
        let out = match v["messageType"].as_str().unwrap_or_default() {
            "APIStateRequest" => reply(
                &id,
                "APIStateResponse",
                json!({"active": true, "vTubeStudioVersion": "1.28.0", "currentSessionAuthenticated": authed}),
            ),
            "AuthenticationTokenRequest" => {
                st.token_requests += 1;
                if !name_ok(&data["pluginName"]) || !name_ok(&data["pluginDeveloper"]) {
                    st.violations.push(format!("bad plugin names {data}"));
                }
                st.issued += 1;
                let token = format!("token-{}", st.issued);
                st.valid.push(token.clone());
                reply(
                    &id,
                    "AuthenticationTokenResponse",
                    json!({"authenticationToken": token}),
                )
            }
            "AuthenticationRequest" => {
                let token = data["authenticationToken"]
                    .as_str()
                    .unwrap_or_default()
                    .to_string();
                if !name_ok(&data["pluginName"]) || !name_ok(&data["pluginDeveloper"]) {
                    st.violations.push(format!("bad plugin names {data}"));
                }
                authed = st.valid.contains(&token);
                st.auths.push((token, authed));
                let reason = if authed {
                    "Token valid. The plugin is authenticated for the duration of this session."
                } else {
                    "Token invalid."
                };
                reply(
                    &id,
                    "AuthenticationResponse",
                    json!({"authenticated": authed, "reason": reason}),
                )
            }
            "InjectParameterDataRequest" if !authed => {
                api_error(&id, 8, "Request requires authentication.")
            }
            "InjectParameterDataRequest" if st.revoke => {
                st.revoke = false;
                st.valid.clear();
                authed = false;
                api_error(&id, 50, "User has denied API access for your plugin.")
            }
            "InjectParameterDataRequest" => {
                let bad = check_injection(data);
                st.violations.extend(bad);
                st.injections.push((conn, Instant::now()));
                reply(&id, "InjectParameterDataResponse", json!({}))
            }
            other => {
                st.violations.push(format!("unexpected request {other}"));
                api_error(&id, 7, "Request type unknown.")
            }
        };
        drop(st);
        if ws.send(out).is_err() {
            return;
        }
    }
}

fn start_mock() -> Arc<Mock> {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    let m = Arc::new(Mock {
        port,
        state: Arc::default(),
        epoch: Arc::default(),
        down: Arc::default(),
        connections: Arc::default(),
        quit: Arc::default(),
    });
    let mm = m.clone();
    std::thread::spawn(move || {
        let mut listener = Some(listener);
        while !mm.quit.load(Ordering::SeqCst) {
            if mm.down.load(Ordering::SeqCst) {
                listener = None;
                std::thread::sleep(Duration::from_millis(10));
                continue;
            }
            let l = listener.get_or_insert_with(|| {
                TcpListener::bind(("127.0.0.1", mm.port)).expect("rebind the mock's port")
            });
            l.set_nonblocking(true).unwrap();
            match l.accept() {
                Ok((s, _)) => {
                    s.set_nonblocking(false).unwrap();
                    let conn = mm.connections.fetch_add(1, Ordering::SeqCst) + 1;
                    let epoch = mm.epoch.load(Ordering::SeqCst);
                    let m3 = mm.clone();
                    std::thread::spawn(move || serve_connection(s, conn, m3, epoch));
                }
                Err(_) => std::thread::sleep(Duration::from_millis(10)),
            }
        }
    });
    m
}

fn spawn_live(m: &Mock, config_home: &std::path::Path, seconds: &str) -> std::process::Child {
    std::process::Command::new(env!("CARGO_BIN_EXE_adamesh"))
        .args([
            "--models",
            fixture_models().to_str().unwrap(),
            "-v",
            "live",
            "--headless",
            "--wav",
            demo_wav().to_str().unwrap(),
            "--duration",
            seconds,
            "--vtube-studio",
            &format!("ws://127.0.0.1:{}", m.port),
            "-o",
        ])
        .arg(config_home.join("out.jsonl"))
        .env("XDG_CONFIG_HOME", config_home)
        .env("HOME", config_home)
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap()
}

fn wait_for(what: &str, limit: Duration, mut f: impl FnMut() -> bool) {
    let t = Instant::now();
    while !f() {
        assert!(t.elapsed() < limit, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(10));
    }
}

fn finish(child: std::process::Child) -> String {
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(out.status.success(), "{err}");
    err
}

fn stored_token(config_home: &std::path::Path) -> String {
    let path = config_home.join("adamesh/vtube-studio.json");
    let text = std::fs::read_to_string(&path).expect("the token file");
    use std::os::unix::fs::PermissionsExt;
    let mode = std::fs::metadata(&path).unwrap().permissions().mode();
    assert_eq!(mode & 0o777, 0o600, "the token file must be private");
    let v: Value = serde_json::from_str(&text).unwrap();
    let tokens: HashMap<String, String> = serde_json::from_value(v["tokens"].clone()).unwrap();
    assert_eq!(tokens.len(), 1, "{text}");
    tokens.into_values().next().unwrap()
}

#[test]
fn vts_plugin_authenticates_once_injects_reconnects_and_renews_a_revoked_token() {
    let m = start_mock();
    let home = tempfile::tempdir().unwrap();

    // Run 1: a new token, injection at the frame rate, a VTS restart.
    let child = spawn_live(&m, home.path(), "7");
    let count = |m: &Mock| m.state.lock().unwrap().injections.len();
    wait_for("30 injections", Duration::from_secs(30), || count(&m) >= 30);
    {
        let st = m.state.lock().unwrap();
        assert_eq!(st.token_requests, 1);
        assert_eq!(st.auths, vec![("token-1".to_string(), true)]);
        // ~25 Hz: the interval between the 10th and the 30th injection.
        let (a, b) = (st.injections[9].1, st.injections[29].1);
        let hz = 20.0 / b.duration_since(a).as_secs_f64();
        assert!((18.0..=32.0).contains(&hz), "injection rate {hz:.1} Hz");
        assert!(st.violations.is_empty(), "{:?}", st.violations);
    }
    m.down.store(true, Ordering::SeqCst);
    m.epoch.fetch_add(1, Ordering::SeqCst);
    std::thread::sleep(Duration::from_secs(1));
    let before = count(&m);
    m.down.store(false, Ordering::SeqCst);
    wait_for(
        "injections after the restart",
        Duration::from_secs(10),
        || {
            m.state
                .lock()
                .unwrap()
                .injections
                .iter()
                .skip(before)
                .filter(|(conn, _)| *conn >= 2)
                .count()
                >= 10
        },
    );
    let err = finish(child);
    {
        let st = m.state.lock().unwrap();
        assert_eq!(
            st.token_requests, 1,
            "the token is not asked for again: {err}"
        );
        assert!(st.auths.len() >= 2 && st.auths.iter().all(|(t, ok)| t == "token-1" && *ok));
        assert!(st.violations.is_empty(), "{:?}", st.violations);
    }
    assert!(
        err.contains("click \"Allow\""),
        "the approval is asked for: {err}"
    );
    assert_eq!(stored_token(home.path()), "token-1");

    // Run 2: the stored token is reused; then VTS revokes it.
    let auths_before = m.state.lock().unwrap().auths.len();
    let child = spawn_live(&m, home.path(), "5");
    let start = count(&m);
    wait_for("injections in run 2", Duration::from_secs(30), || {
        count(&m) >= start + 10
    });
    {
        let st = m.state.lock().unwrap();
        assert_eq!(st.token_requests, 1, "the stored token is reused");
        assert_eq!(st.auths[auths_before], ("token-1".to_string(), true));
    }
    m.state.lock().unwrap().revoke = true;
    let revoked_at = count(&m);
    wait_for(
        "injections with a new token",
        Duration::from_secs(10),
        || count(&m) >= revoked_at + 10,
    );
    let err = finish(child);
    let st = m.state.lock().unwrap();
    assert_eq!(
        st.token_requests, 2,
        "a new token after the revocation: {err}"
    );
    let last: Vec<_> = st.auths[auths_before..].to_vec();
    assert_eq!(
        last,
        vec![
            ("token-1".to_string(), true),
            ("token-1".to_string(), false),
            ("token-2".to_string(), true)
        ]
    );
    assert!(st.violations.is_empty(), "{:?}", st.violations);
    drop(st);
    assert_eq!(stored_token(home.path()), "token-2");
}

#[test]
fn a_bad_vts_url_is_refused_when_parsed() {
    for url in ["wss://127.0.0.1:8001", "127.0.0.1:8001", "ws://:8001"] {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_adamesh"))
            .args(["live", "--headless", "--vtube-studio", url])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{url}: {err}");
        assert!(err.contains("--vtube-studio"), "{url}: {err}");
    }
}
