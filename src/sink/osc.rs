//! Minimal OSC 1.0 encoding (messages with int32 / float32 / string arguments, and bundles), enough for the
//! VMC protocol. Big-endian, 4-byte aligned, as the spec says. Encoding appends to a reused buffer.

pub enum Arg<'a> {
    I(i32),
    F(f32),
    S(&'a str),
}

fn pad(buf: &mut Vec<u8>) {
    while !buf.len().is_multiple_of(4) {
        buf.push(0);
    }
}

fn string(buf: &mut Vec<u8>, s: &str) {
    buf.extend_from_slice(s.as_bytes());
    buf.push(0);
    pad(buf);
}

/// Appends one OSC message.
pub fn message(buf: &mut Vec<u8>, address: &str, args: &[Arg<'_>]) {
    string(buf, address);
    buf.push(b',');
    for a in args {
        buf.push(match a {
            Arg::I(_) => b'i',
            Arg::F(_) => b'f',
            Arg::S(_) => b's',
        });
    }
    buf.push(0);
    pad(buf);
    for a in args {
        match a {
            Arg::I(v) => buf.extend_from_slice(&v.to_be_bytes()),
            Arg::F(v) => buf.extend_from_slice(&v.to_be_bytes()),
            Arg::S(s) => string(buf, s),
        }
    }
}

/// Builds a bundle ("immediately" time tag) of messages written by `fill` into `scratch`, one element each.
pub struct Bundle {
    pub bytes: Vec<u8>,
    element: Vec<u8>,
}

impl Default for Bundle {
    fn default() -> Self {
        Self::new()
    }
}

impl Bundle {
    pub fn new() -> Bundle {
        Bundle {
            bytes: Vec::with_capacity(8192),
            element: Vec::with_capacity(256),
        }
    }

    pub fn begin(&mut self) {
        self.bytes.clear();
        string(&mut self.bytes, "#bundle");
        self.bytes.extend_from_slice(&1u64.to_be_bytes());
    }

    pub fn add(&mut self, address: &str, args: &[Arg<'_>]) {
        self.element.clear();
        message(&mut self.element, address, args);
        self.bytes
            .extend_from_slice(&(self.element.len() as i32).to_be_bytes());
        self.bytes.extend_from_slice(&self.element);
    }
}

/// Decodes one message (tests, tools): address and arguments.
pub fn decode_message(b: &[u8]) -> Option<(String, Vec<String>)> {
    fn read_str(b: &[u8], at: &mut usize) -> Option<String> {
        let end = b[*at..].iter().position(|&c| c == 0)? + *at;
        let s = String::from_utf8(b[*at..end].to_vec()).ok()?;
        *at = (end + 4) & !3;
        Some(s)
    }
    let mut at = 0;
    let addr = read_str(b, &mut at)?;
    let tags = read_str(b, &mut at)?;
    let mut out = Vec::new();
    for t in tags.chars().skip(1) {
        match t {
            'i' => {
                let v = i32::from_be_bytes(b.get(at..at + 4)?.try_into().ok()?);
                out.push(v.to_string());
                at += 4;
            }
            'f' => {
                let v = f32::from_be_bytes(b.get(at..at + 4)?.try_into().ok()?);
                out.push(format!("{v}"));
                at += 4;
            }
            's' => out.push(read_str(b, &mut at)?),
            _ => return None,
        }
    }
    Some((addr, out))
}

/// Splits a bundle into its messages (tests, tools).
pub fn decode_bundle(b: &[u8]) -> Option<Vec<(String, Vec<String>)>> {
    if b.len() < 16 || &b[..8] != b"#bundle\0" {
        return None;
    }
    let mut at = 16;
    let mut out = Vec::new();
    while at + 4 <= b.len() {
        let n = i32::from_be_bytes(b[at..at + 4].try_into().ok()?) as usize;
        at += 4;
        out.push(decode_message(b.get(at..at + n)?)?);
        at += n;
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_are_aligned_and_round_trip() {
        let mut b = Vec::new();
        message(
            &mut b,
            "/VMC/Ext/Blend/Val",
            &[Arg::S("JawOpen"), Arg::F(0.5)],
        );
        assert_eq!(b.len() % 4, 0);
        let (a, args) = decode_message(&b).unwrap();
        assert_eq!(a, "/VMC/Ext/Blend/Val");
        assert_eq!(args, vec!["JawOpen".to_string(), "0.5".to_string()]);
        let mut bundle = Bundle::new();
        bundle.begin();
        bundle.add("/VMC/Ext/OK", &[Arg::I(1)]);
        bundle.add("/VMC/Ext/Blend/Apply", &[]);
        let msgs = decode_bundle(&bundle.bytes).unwrap();
        assert_eq!(msgs.len(), 2);
        assert_eq!(msgs[0], ("/VMC/Ext/OK".to_string(), vec!["1".to_string()]));
        assert_eq!(msgs[1].0, "/VMC/Ext/Blend/Apply");
    }
}
