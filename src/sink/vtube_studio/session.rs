//! One WebSocket connection to VTube Studio's public API (JSON text messages, the envelope
//! `{"apiName": "VTubeStudioPublicAPI", "apiVersion": "1.0", "requestID", "messageType", "data"}`):
//! authentication (`AuthenticationTokenRequest` once per token, then `AuthenticationRequest` per session) and
//! `InjectParameterDataRequest`s. Blocking I/O on the plugin's own thread, with a short read timeout so the
//! thread can interleave reading replies, sending frames and noticing a stop.

use super::params::{self, PARAMS};
use super::token::TokenStore;
use serde_json::{json, Value};
use std::net::{TcpStream, ToSocketAddrs};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use tungstenite::protocol::WebSocketConfig;
use tungstenite::{HandshakeError, Message, WebSocket};

pub const PLUGIN_NAME: &str = "AdaMesh Live";
pub const PLUGIN_DEVELOPER: &str = "AdaMesh project";

/// How long one read waits before the thread does something else.
const READ_TICK: Duration = Duration::from_millis(5);
/// A write that takes longer than this means VTS stopped reading: the connection is dropped.
const WRITE_TIMEOUT: Duration = Duration::from_secs(2);
const CONNECT_TIMEOUT: Duration = Duration::from_secs(2);
/// Replies to everything but the token request (which waits for the user) must come within this.
const REPLY_TIMEOUT: Duration = Duration::from_secs(5);
/// Messages VTS sends us are small; anything bigger is refused.
const MAX_MESSAGE_BYTES: usize = 1 << 20;
/// Bytes waiting to be written before a send fails (then the connection is dropped and reopened).
const MAX_WRITE_BUFFER: usize = 1 << 20;

/// API error ids (VTS's `ErrorID.cs`).
pub mod error_id {
    /// The request needs an authenticated session (after the user revoked the plugin, for instance).
    pub const REQUIRES_AUTHENTICATION: i64 = 8;
    /// The user denied the token request, or revoked the plugin's access.
    pub const TOKEN_REQUEST_DENIED: i64 = 50;
    /// A token request is already waiting for the user.
    pub const TOKEN_REQUEST_ONGOING: i64 = 51;
}

#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    #[error("{0}")]
    Io(#[from] std::io::Error),
    #[error("WebSocket: {0}")]
    Ws(#[from] tungstenite::Error),
    #[error("no reply to {0} within {REPLY_TIMEOUT:?}")]
    NoReply(&'static str),
    #[error("the user denied the plugin access in VTube Studio")]
    Denied,
    #[error("VTube Studio refused the new token: {0}")]
    Refused(String),
    #[error("VTube Studio answered {message_type}: {detail}")]
    Unexpected {
        message_type: String,
        detail: String,
    },
    #[error("stopped")]
    Stopped,
}

/// Where VTS listens: `host:port` and the URL for the handshake.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Endpoint {
    pub url: String,
    pub host_port: String,
}

/// Parses `ws://HOST[:PORT][/PATH]` (port 8001, VTS's default, when omitted). Only plain `ws`: VTS serves no TLS.
pub fn parse_endpoint(url: &str) -> Result<Endpoint, String> {
    let uri: tungstenite::http::Uri = url
        .parse()
        .map_err(|e| format!("{url:?} is not a URL: {e}"))?;
    match uri.scheme_str() {
        Some("ws") => {}
        Some(s) => {
            return Err(format!(
                "{url:?}: scheme {s}:// is not supported (use ws://)"
            ))
        }
        None => return Err(format!("{url:?}: expected ws://HOST[:PORT]")),
    }
    let host = uri
        .host()
        .filter(|h| !h.is_empty())
        .ok_or_else(|| format!("{url:?} names no host"))?;
    let port = uri.port_u16().unwrap_or(super::DEFAULT_PORT);
    let host_port = format!("{host}:{port}");
    let path = uri.path_and_query().map_or("/", |p| p.as_str());
    Ok(Endpoint {
        url: format!("ws://{host_port}{path}"),
        host_port,
    })
}

/// What the session counts (read by the sink for its summary and by tests).
#[derive(Debug, Default)]
pub struct Counters {
    pub sent: std::sync::atomic::AtomicU64,
    pub acked: std::sync::atomic::AtomicU64,
    pub api_errors: std::sync::atomic::AtomicU64,
    pub token_requests: std::sync::atomic::AtomicU64,
    pub connects: std::sync::atomic::AtomicU64,
}

fn bump(c: &std::sync::atomic::AtomicU64) {
    c.fetch_add(1, Ordering::Relaxed);
}

/// Why [`Session::pump`] stopped reading.
#[derive(Debug)]
pub enum Event {
    /// VTS says the session is no longer authenticated (access revoked): authenticate again.
    Unauthenticated,
}

pub struct Session {
    ws: WebSocket<TcpStream>,
    next_id: u64,
    /// The request number of the last successful authentication: a "not authenticated" error answering an
    /// earlier request (an injection sent before it) is stale.
    authed_at: u64,
    /// API error ids already logged this session (each is logged once).
    logged_errors: Vec<i64>,
}

fn is_timeout(e: &tungstenite::Error) -> bool {
    matches!(e, tungstenite::Error::Io(io) if matches!(io.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut))
}

fn envelope(id: &str, message_type: &str, data: Value) -> Value {
    json!({
        "apiName": "VTubeStudioPublicAPI",
        "apiVersion": "1.0",
        "requestID": id,
        "messageType": message_type,
        "data": data,
    })
}

/// The injection of one frame's values (`faceFound` true: our face is always "found").
pub fn inject_message(id: &str, values: &[f32; params::COUNT]) -> Value {
    let list: Vec<Value> = PARAMS
        .iter()
        .zip(values)
        .map(|(p, &v)| json!({"id": p.id, "value": v, "weight": 1.0}))
        .collect();
    envelope(
        id,
        "InjectParameterDataRequest",
        json!({"faceFound": true, "mode": "set", "parameterValues": list}),
    )
}

impl Session {
    /// Connects and completes the WebSocket handshake (each step bounded in time).
    pub fn open(ep: &Endpoint) -> Result<Session, SessionError> {
        let mut last = None;
        let mut stream = None;
        for addr in ep.host_port.to_socket_addrs()? {
            match TcpStream::connect_timeout(&addr, CONNECT_TIMEOUT) {
                Ok(s) => {
                    stream = Some(s);
                    break;
                }
                Err(e) => last = Some(e),
            }
        }
        let stream = stream.ok_or_else(|| {
            last.unwrap_or_else(|| std::io::Error::other("the address resolves to nothing"))
        })?;
        stream.set_nodelay(true)?;
        stream.set_read_timeout(Some(READ_TICK))?;
        stream.set_write_timeout(Some(WRITE_TIMEOUT))?;
        let config = WebSocketConfig::default()
            .max_message_size(Some(MAX_MESSAGE_BYTES))
            .max_frame_size(Some(MAX_MESSAGE_BYTES))
            .max_write_buffer_size(MAX_WRITE_BUFFER);
        let deadline = Instant::now() + REPLY_TIMEOUT;
        let mut attempt =
            tungstenite::client::client_with_config(ep.url.as_str(), stream, Some(config));
        let ws = loop {
            match attempt {
                Ok((ws, _)) => break ws,
                Err(HandshakeError::Interrupted(mid)) if Instant::now() < deadline => {
                    attempt = mid.handshake();
                }
                Err(HandshakeError::Interrupted(_)) => {
                    return Err(SessionError::NoReply("the handshake"))
                }
                Err(HandshakeError::Failure(e)) => return Err(e.into()),
            }
        };
        Ok(Session {
            ws,
            next_id: 0,
            authed_at: 0,
            logged_errors: Vec::new(),
        })
    }

    fn request_id(&mut self, kind: &str) -> String {
        self.next_id += 1;
        format!("adamesh-{kind}-{}", self.next_id)
    }

    fn send(&mut self, msg: &Value) -> Result<(), SessionError> {
        self.ws.send(Message::text(msg.to_string()))?;
        Ok(())
    }

    /// The next message, or None when none arrived within one read tick.
    fn read(&mut self) -> Result<Option<Value>, SessionError> {
        match self.ws.read() {
            Ok(Message::Text(t)) => Ok(serde_json::from_str(t.as_str()).ok()),
            Ok(Message::Binary(b)) => Ok(serde_json::from_slice(&b).ok()),
            Ok(Message::Close(_)) => Err(tungstenite::Error::ConnectionClosed.into()),
            Ok(_) => Ok(None),
            Err(e) if is_timeout(&e) => {
                // A pong or close reply may be queued: keep the writing side moving.
                match self.ws.flush() {
                    Ok(()) => Ok(None),
                    Err(e) if is_timeout(&e) => Ok(None),
                    Err(e) => Err(e.into()),
                }
            }
            Err(e) => Err(e.into()),
        }
    }

    /// Handles a message that answers none of our pending requests: counts injection replies, logs API errors
    /// (each id once), and reports a lost authentication.
    fn handle(&mut self, msg: &Value, counters: &Counters) -> Option<Event> {
        match msg["messageType"].as_str() {
            Some("InjectParameterDataResponse") => bump(&counters.acked),
            Some("APIError") => {
                bump(&counters.api_errors);
                let id = msg["data"]["errorID"].as_i64().unwrap_or(-1);
                if id == error_id::REQUIRES_AUTHENTICATION || id == error_id::TOKEN_REQUEST_DENIED {
                    let number = msg["requestID"]
                        .as_str()
                        .and_then(|r| r.rsplit('-').next())
                        .and_then(|n| n.parse::<u64>().ok());
                    if number.is_none_or(|n| n > self.authed_at) {
                        return Some(Event::Unauthenticated);
                    }
                    return None;
                }
                if !self.logged_errors.contains(&id) {
                    self.logged_errors.push(id);
                    log::warn!(
                        "VTube Studio: API error {id}: {}",
                        msg["data"]["message"].as_str().unwrap_or("?")
                    );
                }
            }
            _ => {}
        }
        None
    }

    /// Sends `msg` and waits for the reply with its request id (other messages are handled on the way).
    fn call(
        &mut self,
        msg: &Value,
        what: &'static str,
        deadline: Option<Instant>,
        stop: &AtomicBool,
        counters: &Counters,
    ) -> Result<Value, SessionError> {
        let id = msg["requestID"].as_str().unwrap_or_default().to_string();
        self.send(msg)?;
        loop {
            if stop.load(Ordering::Relaxed) {
                return Err(SessionError::Stopped);
            }
            if deadline.is_some_and(|d| Instant::now() > d) {
                return Err(SessionError::NoReply(what));
            }
            let Some(reply) = self.read()? else { continue };
            if reply["requestID"].as_str() == Some(id.as_str()) {
                return Ok(reply);
            }
            // Replies to injections sent before: the session state is settled by this call's own reply.
            let _ = self.handle(&reply, counters);
        }
    }

    /// Authenticates this session: with the stored token when there is one, else (or when VTS refuses it) with
    /// a new token, which the user must approve in VTS (logged); the new token is stored for later runs.
    pub fn authenticate(
        &mut self,
        ep: &Endpoint,
        store: &TokenStore,
        stop: &AtomicBool,
        counters: &Counters,
    ) -> Result<(), SessionError> {
        let stored = store.get(&ep.host_port).unwrap_or_else(|e| {
            log::warn!(
                "VTube Studio: {}; asking for a new token",
                crate::error::chain(&e)
            );
            None
        });
        let (token, fresh) = match stored {
            Some(t) => (t, false),
            None => (self.request_token(ep, store, stop, counters)?, true),
        };
        if self.auth_with(&token, stop, counters)? {
            return Ok(());
        }
        if fresh {
            return Err(SessionError::Refused("authenticated: false".into()));
        }
        log::warn!("VTube Studio refused the stored token (access revoked?): asking for a new one");
        if let Err(e) = store.set(&ep.host_port, None) {
            log::warn!("VTube Studio: {}", crate::error::chain(&e));
        }
        let token = self.request_token(ep, store, stop, counters)?;
        if self.auth_with(&token, stop, counters)? {
            Ok(())
        } else {
            Err(SessionError::Refused("authenticated: false".into()))
        }
    }

    fn auth_with(
        &mut self,
        token: &str,
        stop: &AtomicBool,
        counters: &Counters,
    ) -> Result<bool, SessionError> {
        let id = self.request_id("auth");
        let msg = envelope(
            &id,
            "AuthenticationRequest",
            json!({
                "pluginName": PLUGIN_NAME,
                "pluginDeveloper": PLUGIN_DEVELOPER,
                "authenticationToken": token,
            }),
        );
        let reply = self.call(
            &msg,
            "AuthenticationRequest",
            Some(Instant::now() + REPLY_TIMEOUT),
            stop,
            counters,
        )?;
        match reply["messageType"].as_str() {
            Some("AuthenticationResponse") => {
                let ok = reply["data"]["authenticated"].as_bool() == Some(true);
                if ok {
                    self.authed_at = self.next_id;
                }
                Ok(ok)
            }
            Some("APIError")
                if reply["data"]["errorID"].as_i64() == Some(error_id::TOKEN_REQUEST_DENIED) =>
            {
                Ok(false)
            }
            other => Err(unexpected(other, &reply)),
        }
    }

    /// Asks VTS for a token (it shows the user a popup: no deadline, only a stop ends the wait) and stores it.
    fn request_token(
        &mut self,
        ep: &Endpoint,
        store: &TokenStore,
        stop: &AtomicBool,
        counters: &Counters,
    ) -> Result<String, SessionError> {
        loop {
            bump(&counters.token_requests);
            log::warn!(
                "VTube Studio at {}: asking for plugin access; click \"Allow\" in VTube Studio's popup for \
                 \"{PLUGIN_NAME}\" (once: the token is kept in {})",
                ep.url,
                store.path().map_or("memory only".into(), |p| p.display().to_string())
            );
            let id = self.request_id("token");
            let msg = envelope(
                &id,
                "AuthenticationTokenRequest",
                json!({"pluginName": PLUGIN_NAME, "pluginDeveloper": PLUGIN_DEVELOPER}),
            );
            let reply = self.call(&msg, "AuthenticationTokenRequest", None, stop, counters)?;
            match reply["messageType"].as_str() {
                Some("AuthenticationTokenResponse") => {
                    let token = reply["data"]["authenticationToken"]
                        .as_str()
                        .filter(|t| !t.is_empty())
                        .ok_or_else(|| unexpected(Some("AuthenticationTokenResponse"), &reply))?
                        .to_string();
                    match store.set(&ep.host_port, Some(&token)) {
                        Ok(()) => log::info!("VTube Studio: plugin approved; token stored"),
                        Err(e) => log::warn!(
                            "VTube Studio: plugin approved, but the token could not be stored ({}): it will be \
                             asked for again next run",
                            crate::error::chain(&e)
                        ),
                    }
                    return Ok(token);
                }
                Some("APIError") => match reply["data"]["errorID"].as_i64() {
                    Some(error_id::TOKEN_REQUEST_DENIED) => return Err(SessionError::Denied),
                    Some(error_id::TOKEN_REQUEST_ONGOING) => {
                        // Another request of ours still waits for the user (after a reconnect): ask again later.
                        sleep_unless(stop, Duration::from_secs(1));
                    }
                    _ => return Err(unexpected(Some("APIError"), &reply)),
                },
                other => return Err(unexpected(other, &reply)),
            }
        }
    }

    /// Sends one frame's values (not waiting for the reply; [`Session::pump`] reads replies).
    pub fn inject(
        &mut self,
        values: &[f32; params::COUNT],
        counters: &Counters,
    ) -> Result<(), SessionError> {
        let id = self.request_id("inject");
        self.send(&inject_message(&id, values))?;
        bump(&counters.sent);
        Ok(())
    }

    /// Reads what arrived (one read tick at most when nothing did).
    pub fn pump(&mut self, counters: &Counters) -> Result<Option<Event>, SessionError> {
        while let Some(msg) = self.read()? {
            if let Some(ev) = self.handle(&msg, counters) {
                return Ok(Some(ev));
            }
        }
        Ok(None)
    }

    /// Closes the connection politely (best effort, bounded by the write timeout).
    pub fn close(mut self) {
        let _ = self.ws.close(None);
        let t = Instant::now();
        while t.elapsed() < Duration::from_millis(200) {
            match self.ws.read() {
                Ok(_) => {}
                Err(e) if is_timeout(&e) => {}
                Err(_) => break,
            }
        }
    }
}

fn unexpected(message_type: Option<&str>, reply: &Value) -> SessionError {
    SessionError::Unexpected {
        message_type: message_type.unwrap_or("nothing").to_string(),
        detail: reply["data"].to_string(),
    }
}

/// Sleeps `d` in short steps, returning early when `stop` is set.
pub fn sleep_unless(stop: &AtomicBool, d: Duration) {
    let end = Instant::now() + d;
    while !stop.load(Ordering::Relaxed) {
        let now = Instant::now();
        if now >= end {
            return;
        }
        std::thread::sleep((end - now).min(Duration::from_millis(20)));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_parse_with_the_default_port() {
        let e = parse_endpoint("ws://127.0.0.1").unwrap();
        assert_eq!(e.host_port, "127.0.0.1:8001");
        assert_eq!(e.url, "ws://127.0.0.1:8001/");
        let e = parse_endpoint("ws://localhost:9000").unwrap();
        assert_eq!(e.url, "ws://localhost:9000/");
        assert!(parse_endpoint("wss://x:1").is_err());
        assert!(parse_endpoint("127.0.0.1:8001").is_err());
        assert!(parse_endpoint("http://x").is_err());
    }

    #[test]
    fn an_injection_follows_the_published_envelope() {
        let v = params::map_face(&crate::frame::FaceState::NEUTRAL);
        let m = inject_message("id-1", &v);
        assert_eq!(m["apiName"], "VTubeStudioPublicAPI");
        assert_eq!(m["apiVersion"], "1.0");
        assert_eq!(m["messageType"], "InjectParameterDataRequest");
        assert_eq!(m["data"]["mode"], "set");
        assert_eq!(m["data"]["faceFound"], true);
        let list = m["data"]["parameterValues"].as_array().unwrap();
        assert_eq!(list.len(), params::COUNT);
        assert_eq!(list[0]["id"], "FaceAngleX");
    }
}
