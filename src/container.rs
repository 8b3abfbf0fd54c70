//! The project's tensor container (`AMPROF`): profiles, the pose style database and the toolkit's golden
//! vectors. Same layout as `training/adamesh_train/expression/profile.py` (all little-endian):
//!
//! ```text
//! 8 bytes  magic b"AMPROF\x00\x01"
//! 8 bytes  u64 header length H
//! H bytes  UTF-8 JSON: {"format": "adamesh-profile", "version": 1, "meta": {...},
//!          "tensors": {name: {"dtype": "f32"|"i64"|"u8", "shape": [...], "offset": o, "nbytes": n,
//!                             "sha256": hex}}, "data_sha256": hex}
//! data     the raw tensors, each at its offset in the data section, 8-byte aligned
//! ```
//!
//! Reading never executes anything: a fixed header, JSON, and checksummed raw arrays.

use serde_json::{json, Map, Value};
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

pub const MAGIC: &[u8; 8] = b"AMPROF\x00\x01";
pub const FORMAT: &str = "adamesh-profile";
pub const VERSION: u64 = 1;
/// Largest header accepted (a hostile length must not allocate gigabytes).
const MAX_HEADER: u64 = 64 << 20;

#[derive(Debug, thiserror::Error)]
pub enum ContainerError {
    #[error("cannot read {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {reason}")]
    Format { path: PathBuf, reason: String },
    #[error("{path}: tensor `{name}`: {reason}")]
    Tensor {
        path: PathBuf,
        name: String,
        reason: String,
    },
}

/// One tensor's values.
#[derive(Debug, Clone, PartialEq)]
pub enum Data {
    F32(Vec<f32>),
    I64(Vec<i64>),
    U8(Vec<u8>),
}

impl Data {
    fn code(&self) -> &'static str {
        match self {
            Data::F32(_) => "f32",
            Data::I64(_) => "i64",
            Data::U8(_) => "u8",
        }
    }

    fn len(&self) -> usize {
        match self {
            Data::F32(v) => v.len(),
            Data::I64(v) => v.len(),
            Data::U8(v) => v.len(),
        }
    }

    fn bytes(&self) -> Vec<u8> {
        match self {
            Data::F32(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            Data::I64(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            Data::U8(v) => v.clone(),
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct Tensor {
    pub shape: Vec<usize>,
    pub data: Data,
}

impl Tensor {
    pub fn f32(shape: Vec<usize>, v: Vec<f32>) -> Tensor {
        Tensor {
            shape,
            data: Data::F32(v),
        }
    }
    pub fn i64(shape: Vec<usize>, v: Vec<i64>) -> Tensor {
        Tensor {
            shape,
            data: Data::I64(v),
        }
    }
    pub fn u8(v: Vec<u8>) -> Tensor {
        Tensor {
            shape: vec![v.len()],
            data: Data::U8(v),
        }
    }
}

/// A whole container: metadata (JSON object) and named tensors.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Container {
    pub path: PathBuf,
    pub meta: Map<String, Value>,
    pub tensors: BTreeMap<String, Tensor>,
}

fn hex(b: &[u8]) -> String {
    Sha256::digest(b)
        .iter()
        .map(|x| format!("{x:02x}"))
        .collect()
}

impl Container {
    pub fn new(meta: Map<String, Value>) -> Container {
        Container {
            path: PathBuf::new(),
            meta,
            tensors: BTreeMap::new(),
        }
    }

    fn format_err(path: &Path, reason: impl Into<String>) -> ContainerError {
        ContainerError::Format {
            path: path.to_path_buf(),
            reason: reason.into(),
        }
    }

    fn tensor_err(&self, name: &str, reason: impl Into<String>) -> ContainerError {
        ContainerError::Tensor {
            path: self.path.clone(),
            name: name.to_string(),
            reason: reason.into(),
        }
    }

    pub fn read(path: &Path) -> Result<Container, ContainerError> {
        let raw = std::fs::read(path).map_err(|source| ContainerError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::parse(path, &raw)
    }

    /// Parses and verifies every checksum; `path` only labels errors.
    pub fn parse(path: &Path, raw: &[u8]) -> Result<Container, ContainerError> {
        if raw.len() < 16 || &raw[..8] != MAGIC {
            return Err(Self::format_err(
                path,
                "not an AdaMesh container (bad magic; expected a .profile / .amdb / .golden file)",
            ));
        }
        let mut len8 = [0u8; 8];
        len8.copy_from_slice(&raw[8..16]);
        let hl = u64::from_le_bytes(len8);
        if hl > MAX_HEADER || 16 + hl > raw.len() as u64 {
            return Err(Self::format_err(path, "truncated or oversized header"));
        }
        let hl = hl as usize;
        let header: Value = serde_json::from_slice(&raw[16..16 + hl])
            .map_err(|e| Self::format_err(path, format!("unreadable header: {e}")))?;
        let fmt = header.get("format").and_then(Value::as_str);
        let ver = header.get("version").and_then(Value::as_u64);
        if fmt != Some(FORMAT) || ver != Some(VERSION) {
            return Err(Self::format_err(
                path,
                format!("format {fmt:?} version {ver:?}, expected {FORMAT} {VERSION}"),
            ));
        }
        let data = &raw[16 + hl..];
        if header.get("data_sha256").and_then(Value::as_str) != Some(hex(data).as_str()) {
            return Err(Self::format_err(
                path,
                "data checksum mismatch (corrupt or truncated file)",
            ));
        }
        let mut c = Container {
            path: path.to_path_buf(),
            meta: header
                .get("meta")
                .and_then(Value::as_object)
                .cloned()
                .unwrap_or_default(),
            tensors: BTreeMap::new(),
        };
        let entries = header
            .get("tensors")
            .and_then(Value::as_object)
            .ok_or_else(|| Self::format_err(path, "header has no `tensors` object"))?;
        for (name, e) in entries {
            let field = |k: &str| {
                e.get(k)
                    .ok_or_else(|| c.tensor_err(name, format!("no `{k}`")))
            };
            let dtype = field("dtype")?.as_str().unwrap_or_default().to_string();
            let off = field("offset")?.as_u64().unwrap_or(u64::MAX);
            let n = field("nbytes")?.as_u64().unwrap_or(u64::MAX);
            let shape: Vec<usize> = field("shape")?
                .as_array()
                .map(|a| a.iter().map(|d| d.as_u64().unwrap_or(0) as usize).collect())
                .unwrap_or_default();
            if off.checked_add(n).is_none_or(|end| end > data.len() as u64) {
                return Err(c.tensor_err(name, "lies outside the data section"));
            }
            let b = &data[off as usize..(off + n) as usize];
            if field("sha256")?.as_str() != Some(hex(b).as_str()) {
                return Err(c.tensor_err(name, "checksum mismatch"));
            }
            let count: usize = shape.iter().product();
            let item = match dtype.as_str() {
                "f32" => 4,
                "i64" => 8,
                "u8" => 1,
                other => return Err(c.tensor_err(name, format!("unknown dtype {other:?}"))),
            };
            if count.checked_mul(item) != Some(b.len()) {
                return Err(c.tensor_err(name, "size does not match its shape"));
            }
            let data = match item {
                4 => Data::F32(
                    b.chunks_exact(4)
                        .map(|x| f32::from_le_bytes([x[0], x[1], x[2], x[3]]))
                        .collect(),
                ),
                8 => Data::I64(
                    b.chunks_exact(8)
                        .map(|x| {
                            let mut a = [0u8; 8];
                            a.copy_from_slice(x);
                            i64::from_le_bytes(a)
                        })
                        .collect(),
                ),
                _ => Data::U8(b.to_vec()),
            };
            c.tensors.insert(name.clone(), Tensor { shape, data });
        }
        Ok(c)
    }

    /// Serialises (tensors sorted by name, 8-byte aligned, checksums).
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut entries = Map::new();
        let mut data: Vec<u8> = Vec::new();
        for (name, t) in &self.tensors {
            let pad = (8 - data.len() % 8) % 8;
            data.extend(std::iter::repeat_n(0u8, pad));
            let b = t.data.bytes();
            entries.insert(
                name.clone(),
                json!({"dtype": t.data.code(), "shape": t.shape, "offset": data.len(),
                       "nbytes": b.len(), "sha256": hex(&b)}),
            );
            data.extend_from_slice(&b);
        }
        let header = json!({"format": FORMAT, "version": VERSION, "meta": self.meta,
                            "tensors": entries, "data_sha256": hex(&data)});
        let h = header.to_string().into_bytes();
        let mut out = Vec::with_capacity(16 + h.len() + data.len());
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&(h.len() as u64).to_le_bytes());
        out.extend_from_slice(&h);
        out.extend_from_slice(&data);
        out
    }

    /// Writes atomically (temporary file + rename).
    pub fn write(&self, path: &Path) -> Result<(), ContainerError> {
        let io = |source| ContainerError::Io {
            path: path.to_path_buf(),
            source,
        };
        let tmp = path.with_extension("tmp-write");
        std::fs::write(&tmp, self.to_bytes()).map_err(io)?;
        std::fs::rename(&tmp, path).map_err(io)
    }

    pub fn insert(&mut self, name: &str, t: Tensor) {
        self.tensors.insert(name.to_string(), t);
    }

    pub fn has(&self, name: &str) -> bool {
        self.tensors.contains_key(name)
    }

    fn get(&self, name: &str) -> Result<&Tensor, ContainerError> {
        self.tensors
            .get(name)
            .ok_or_else(|| self.tensor_err(name, "missing"))
    }

    /// An f32 tensor's shape and values.
    pub fn f32(&self, name: &str) -> Result<(&[usize], &[f32]), ContainerError> {
        let t = self.get(name)?;
        match &t.data {
            Data::F32(v) => Ok((&t.shape, v)),
            other => Err(self.tensor_err(name, format!("is {}, expected f32", other.code()))),
        }
    }

    pub fn i64(&self, name: &str) -> Result<(&[usize], &[i64]), ContainerError> {
        let t = self.get(name)?;
        match &t.data {
            Data::I64(v) => Ok((&t.shape, v)),
            other => Err(self.tensor_err(name, format!("is {}, expected i64", other.code()))),
        }
    }

    pub fn u8(&self, name: &str) -> Result<&[u8], ContainerError> {
        let t = self.get(name)?;
        match &t.data {
            Data::U8(v) => Ok(v),
            other => Err(self.tensor_err(name, format!("is {}, expected u8", other.code()))),
        }
    }

    /// An f32 tensor that must have exactly `len` values.
    pub fn f32_len(&self, name: &str, len: usize) -> Result<&[f32], ContainerError> {
        let (_, v) = self.f32(name)?;
        if v.len() != len {
            return Err(self.tensor_err(name, format!("has {} values, expected {len}", v.len())));
        }
        Ok(v)
    }

    pub fn meta_str(&self, key: &str) -> Option<&str> {
        self.meta.get(key).and_then(Value::as_str)
    }

    pub fn meta_u64(&self, key: &str) -> Option<u64> {
        self.meta.get(key).and_then(|v| {
            v.as_u64()
                .or_else(|| v.as_str().and_then(|s| s.trim().parse().ok()))
        })
    }

    /// Number of values in a tensor (0 when absent).
    pub fn len_of(&self, name: &str) -> usize {
        self.tensors.get(name).map_or(0, |t| t.data.len())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Container {
        let mut m = Map::new();
        m.insert("who".into(), json!("test"));
        let mut c = Container::new(m);
        c.insert(
            "a",
            Tensor::f32(vec![2, 3], vec![0.5, -1.0, 2.0, 3.0, 4.0, 5.0]),
        );
        c.insert("b", Tensor::i64(vec![3], vec![-7, 0, 1 << 40]));
        c.insert("c", Tensor::u8(vec![1, 2, 3]));
        c
    }

    #[test]
    fn round_trip() {
        let c = sample();
        let back = Container::parse(Path::new("x"), &c.to_bytes()).unwrap();
        assert_eq!(back.tensors, c.tensors);
        assert_eq!(back.meta_str("who"), Some("test"));
    }

    #[test]
    fn corruption_is_a_clear_error() {
        let bytes = sample().to_bytes();
        let p = Path::new("x");
        let mut flipped = bytes.clone();
        let last = flipped.len() - 1;
        flipped[last] ^= 1;
        let e = Container::parse(p, &flipped).unwrap_err().to_string();
        assert!(e.contains("checksum"), "{e}");
        let e = Container::parse(p, &bytes[..bytes.len() - 5])
            .unwrap_err()
            .to_string();
        assert!(e.contains("checksum"), "{e}");
        let e = Container::parse(p, b"RIFF....WAVEfmt ")
            .unwrap_err()
            .to_string();
        assert!(e.contains("bad magic"), "{e}");
        let mut huge = bytes.clone();
        huge[8..16].copy_from_slice(&u64::MAX.to_le_bytes());
        assert!(Container::parse(p, &huge).is_err());
        assert!(Container::parse(p, &bytes[..10]).is_err());
    }

    #[test]
    fn typed_access_checks_dtype() {
        let c = sample();
        assert!(c.f32("b").is_err());
        assert!(c.i64("missing").is_err());
        assert_eq!(c.u8("c").unwrap(), &[1, 2, 3]);
        assert!(c.f32_len("a", 5).is_err());
    }
}
