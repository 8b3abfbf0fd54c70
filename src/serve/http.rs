//! The HTTP side of the server: reading one request head (bounded), routing, plain responses, the bearer
//! token check and the WebSocket upgrade's `101` answer (RFC 6455 §4.2.2).
//!
//! Every connection carries one request (`Connection: close`); the WebSocket endpoint then keeps the socket.

use super::ServeError;
use std::io::{Read, Write};
use std::net::TcpStream;

/// Longest request head accepted (request line and headers).
pub const MAX_HEAD_BYTES: usize = 8 * 1024;
/// Most headers parsed in a request.
const MAX_HEADERS: usize = 48;

/// One parsed request head.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Request {
    pub method: String,
    /// The path without the query.
    pub path: String,
    pub query: Option<String>,
    /// (lower-case name, value) pairs.
    pub headers: Vec<(String, String)>,
}

impl Request {
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, v)| v.as_str())
    }

    /// A query parameter's raw value (no percent-decoding: the token is plain URL-safe text).
    pub fn query_param(&self, name: &str) -> Option<&str> {
        self.query.as_deref()?.split('&').find_map(|kv| {
            let (k, v) = kv.split_once('=')?;
            (k == name).then_some(v)
        })
    }

    /// True when this asks for a WebSocket upgrade.
    pub fn is_upgrade(&self) -> bool {
        let has = |h: &str, token: &str| {
            self.header(h)
                .is_some_and(|v| v.split(',').any(|t| t.trim().eq_ignore_ascii_case(token)))
        };
        has("upgrade", "websocket") && has("connection", "upgrade")
    }

    /// The bearer token the client presented: `Authorization: Bearer T`, or `?token=T` (browsers cannot set
    /// headers on a WebSocket).
    pub fn token(&self) -> Option<&str> {
        self.header("authorization")
            .and_then(|v| v.strip_prefix("Bearer "))
            .map(str::trim)
            .or_else(|| self.query_param("token"))
    }
}

/// Reads a request head from `stream` (its read timeout bounds the wait); returns the request and the bytes
/// read after the head (the start of a WebSocket stream).
pub fn read_request(stream: &mut TcpStream) -> Result<(Request, Vec<u8>), ServeError> {
    let mut buf = Vec::with_capacity(1024);
    let mut chunk = [0u8; 1024];
    loop {
        let n = match stream.read(&mut chunk) {
            Ok(0) => {
                return Err(ServeError::BadRequest(
                    "connection closed in the request".into(),
                ))
            }
            Ok(n) => n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(ServeError::Io(e)),
        };
        buf.extend_from_slice(&chunk[..n]);
        let mut headers = [httparse::EMPTY_HEADER; MAX_HEADERS];
        let mut req = httparse::Request::new(&mut headers);
        match req.parse(&buf) {
            Ok(httparse::Status::Complete(len)) => {
                let target = req.path.unwrap_or("/");
                let (path, query) = match target.split_once('?') {
                    Some((p, q)) => (p.to_string(), Some(q.to_string())),
                    None => (target.to_string(), None),
                };
                let headers = req
                    .headers
                    .iter()
                    .map(|h| {
                        (
                            h.name.to_ascii_lowercase(),
                            String::from_utf8_lossy(h.value).into_owned(),
                        )
                    })
                    .collect();
                let request = Request {
                    method: req.method.unwrap_or("").to_string(),
                    path,
                    query,
                    headers,
                };
                return Ok((request, buf[len..].to_vec()));
            }
            Ok(httparse::Status::Partial) if buf.len() < MAX_HEAD_BYTES => continue,
            Ok(httparse::Status::Partial) => {
                return Err(ServeError::BadRequest(format!(
                    "request head longer than {MAX_HEAD_BYTES} bytes"
                )))
            }
            Err(e) => return Err(ServeError::BadRequest(e.to_string())),
        }
    }
}

/// A complete response with `Connection: close`.
pub fn respond(
    stream: &mut impl Write,
    status: u16,
    content_type: &str,
    body: &[u8],
    extra_headers: &[(&str, &str)],
) -> std::io::Result<()> {
    let reason = match status {
        200 => "OK",
        400 => "Bad Request",
        401 => "Unauthorized",
        404 => "Not Found",
        405 => "Method Not Allowed",
        426 => "Upgrade Required",
        503 => "Service Unavailable",
        _ => "Error",
    };
    let mut head = format!(
        "HTTP/1.1 {status} {reason}\r\nContent-Type: {content_type}\r\nContent-Length: {}\r\n\
         Cache-Control: no-store\r\nConnection: close\r\n",
        body.len()
    );
    for (k, v) in extra_headers {
        head.push_str(&format!("{k}: {v}\r\n"));
    }
    head.push_str("\r\n");
    stream.write_all(head.as_bytes())?;
    stream.write_all(body)?;
    stream.flush()
}

/// Checks the upgrade request's WebSocket headers; returns the `101` response to send.
pub fn upgrade_response(req: &Request) -> Result<String, ServeError> {
    if req.method != "GET" {
        return Err(ServeError::BadRequest(
            "a WebSocket upgrade is a GET".into(),
        ));
    }
    if req.header("sec-websocket-version") != Some("13") {
        return Err(ServeError::BadRequest(
            "Sec-WebSocket-Version must be 13".into(),
        ));
    }
    let key = req
        .header("sec-websocket-key")
        .ok_or_else(|| ServeError::BadRequest("no Sec-WebSocket-Key".into()))?;
    let accept = tungstenite::handshake::derive_accept_key(key.trim().as_bytes());
    Ok(format!(
        "HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\
         Sec-WebSocket-Accept: {accept}\r\n\r\n"
    ))
}

/// Compares a presented token with the expected one in time independent of where they differ.
pub fn token_matches(presented: Option<&str>, expected: &str) -> bool {
    let Some(p) = presented else {
        return false;
    };
    let (a, b) = (p.as_bytes(), expected.as_bytes());
    let mut diff = u8::from(a.len() != b.len());
    for i in 0..a.len().max(b.len()) {
        diff |= a.get(i).copied().unwrap_or(0) ^ b.get(i).copied().unwrap_or(0);
    }
    diff == 0
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::net::TcpListener;

    fn request_from(bytes: &[u8]) -> Result<(Request, Vec<u8>), ServeError> {
        let l = TcpListener::bind("127.0.0.1:0").unwrap();
        let mut c = TcpStream::connect(l.local_addr().unwrap()).unwrap();
        c.write_all(bytes).unwrap();
        let (mut s, _) = l.accept().unwrap();
        s.set_read_timeout(Some(std::time::Duration::from_secs(2)))
            .unwrap();
        drop(c);
        read_request(&mut s)
    }

    #[test]
    fn parses_head_query_token_and_keeps_the_rest() {
        let (r, rest) = request_from(
            b"GET /v1/stream?token=abc&x=1 HTTP/1.1\r\nHost: h\r\nUpgrade: WebSocket\r\n\
              Connection: keep-alive, Upgrade\r\nSec-WebSocket-Version: 13\r\n\
              Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n\r\nEXTRA",
        )
        .unwrap();
        assert_eq!((r.method.as_str(), r.path.as_str()), ("GET", "/v1/stream"));
        assert_eq!(rest, b"EXTRA");
        assert!(r.is_upgrade());
        assert_eq!(r.token(), Some("abc"));
        // RFC 6455's example key and accept value.
        assert!(upgrade_response(&r)
            .unwrap()
            .contains("Sec-WebSocket-Accept: s3pPLMBiTxaQ9kYGzzhZRbK+xOo=\r\n"));
        let (r, _) =
            request_from(b"GET /metrics HTTP/1.1\r\nAuthorization: Bearer t0k\r\n\r\n").unwrap();
        assert_eq!(r.token(), Some("t0k"));
        assert!(!r.is_upgrade());
        assert!(upgrade_response(&r).is_err());
    }

    #[test]
    fn oversized_and_malformed_heads_are_refused() {
        let mut big = b"GET / HTTP/1.1\r\nX: ".to_vec();
        big.extend(std::iter::repeat_n(b'a', MAX_HEAD_BYTES + 10));
        assert!(matches!(request_from(&big), Err(ServeError::BadRequest(_))));
        assert!(matches!(
            request_from(b"\x00\x01 nonsense\r\n\r\n"),
            Err(ServeError::BadRequest(_))
        ));
    }

    #[test]
    fn tokens_compare_exactly() {
        assert!(token_matches(Some("secret"), "secret"));
        assert!(!token_matches(Some("secreT"), "secret"));
        assert!(!token_matches(Some("secret2"), "secret"));
        assert!(!token_matches(Some(""), "secret"));
        assert!(!token_matches(None, "secret"));
    }
}
