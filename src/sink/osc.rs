//! Minimal OSC 1.0 encoding (messages with int32 / float32 / string arguments, and bundles), enough for the
//! VMC protocol. Big-endian, 4-byte aligned, as the spec says. Encoding appends to a reused buffer.

#[derive(Debug, Clone, Copy)]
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

/// Messages packed into as many OSC bundles as it takes to keep every datagram at most `max` bytes: a message
/// that would push the current bundle past `max` opens the next one. Messages keep their order (a receiver that
/// acts on the last message of a frame sees it last). A single message longer than `max - 20` bytes still gets
/// a bundle of its own (over `max`); the VMC messages are under 100 bytes. Buffers are reused from frame to frame.
pub struct SplitBundles {
    max: usize,
    bytes: Vec<u8>,
    /// End offset in `bytes` of every closed bundle.
    ends: Vec<usize>,
    /// Start of the open bundle.
    start: usize,
    element: Vec<u8>,
}

/// A bundle's header: `#bundle\0` and the "immediately" time tag.
const BUNDLE_HEADER: usize = 16;

impl SplitBundles {
    pub fn new(max: usize) -> SplitBundles {
        SplitBundles {
            max,
            bytes: Vec::with_capacity(8192),
            ends: Vec::with_capacity(16),
            start: 0,
            element: Vec::with_capacity(256),
        }
    }

    /// Starts a new set of bundles (drops the previous one).
    pub fn begin(&mut self) {
        self.bytes.clear();
        self.ends.clear();
        self.open();
    }

    fn open(&mut self) {
        self.start = self.bytes.len();
        string(&mut self.bytes, "#bundle");
        self.bytes.extend_from_slice(&1u64.to_be_bytes());
    }

    pub fn add(&mut self, address: &str, args: &[Arg<'_>]) {
        self.element.clear();
        message(&mut self.element, address, args);
        let open_len = self.bytes.len() - self.start;
        if open_len > BUNDLE_HEADER && open_len + 4 + self.element.len() > self.max {
            self.ends.push(self.bytes.len());
            self.open();
        }
        self.bytes
            .extend_from_slice(&(self.element.len() as i32).to_be_bytes());
        self.bytes.extend_from_slice(&self.element);
    }

    /// Closes the open bundle; `datagrams` then yields every bundle.
    pub fn finish(&mut self) {
        if self.ends.last() != Some(&self.bytes.len()) {
            self.ends.push(self.bytes.len());
        }
    }

    /// The closed bundles, one datagram each, in order.
    pub fn datagrams(&self) -> impl Iterator<Item = &[u8]> + '_ {
        let starts = std::iter::once(0).chain(self.ends.iter().copied());
        starts
            .zip(self.ends.iter().copied())
            .map(move |(a, b)| &self.bytes[a..b])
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

    #[test]
    fn split_bundles_stay_under_the_limit_and_keep_order() {
        let mut b = SplitBundles::new(200);
        b.begin();
        for i in 0..40 {
            b.add(
                "/VMC/Ext/Blend/Val",
                &[Arg::S("MouthSmileLeft"), Arg::F(i as f32)],
            );
        }
        b.add("/VMC/Ext/Blend/Apply", &[]);
        b.finish();
        b.finish();
        let grams: Vec<&[u8]> = b.datagrams().collect();
        assert!(grams.len() > 1);
        let mut all = Vec::new();
        for g in &grams {
            assert!(g.len() <= 200, "{}", g.len());
            all.extend(decode_bundle(g).unwrap());
        }
        assert_eq!(all.len(), 41);
        for (i, m) in all[..40].iter().enumerate() {
            assert_eq!(m.1[1], format!("{}", i as f32));
        }
        assert_eq!(all[40].0, "/VMC/Ext/Blend/Apply");
    }
}
