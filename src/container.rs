//! The project's tensor container: profiles, the pose style database, the expression base weights and the
//! toolkit's golden vectors. A safetensors file read and written with the `safetensors` crate, the same layout
//! as `training/adamesh_train/container.py`; checksums and meta live in its `__metadata__`. safetensors
//! metadata maps strings to strings, so everything is one key holding a JSON object (keys sorted, which keeps
//! files byte-for-byte reproducible):
//!
//! ```text
//! __metadata__ = {"adamesh": JSON {"format": "adamesh-profile", "version": 2, "meta": {...},
//!                                  "data_sha256": hex of the data section (the bytes after the header),
//!                                  "tensor_sha256": {name: hex of that tensor's bytes}}}
//! tensors      F32 | I64 | U8, little-endian; safetensors checks that every tensor lies inside the file,
//!              matches its shape and that none overlaps another
//! ```
//!
//! Files in the old `AMPROF` layout (version 1: magic, u64 header length, JSON header, raw data) are still read,
//! with a warning, for one release; `python -m adamesh_train.container convert OLD NEW` rewrites them.
//! Reading never executes anything: a JSON header and checksummed raw arrays. Files are read through
//! [`safe_io::read_regular`] (regular files of at most [`MAX_CONTAINER_BYTES`]: a FIFO or `/dev/zero` is refused
//! at once) and written through [`safe_io::AtomicFile`] (an exclusive random temporary file renamed over the
//! target; a device, a symlink or a directory as the target is refused, and an error or an interruption leaves
//! the target as it was).

use crate::safe_io::{self, AtomicFile, SafeIoError};
use safetensors::tensor::{Dtype, TensorView};
use serde_json::{json, Map, Value};
use sha2::{Digest, Sha256};
use std::collections::{BTreeMap, HashMap};
use std::io::Write;
use std::path::{Path, PathBuf};

/// The `__metadata__` key that holds the container's JSON.
pub const METADATA_KEY: &str = "adamesh";
pub const FORMAT: &str = "adamesh-profile";
pub const VERSION: u64 = 2;
/// The old layout's magic (read only).
pub const LEGACY_MAGIC: &[u8; 8] = b"AMPROF\x00\x01";
pub const LEGACY_VERSION: u64 = 1;
/// Largest header accepted (a hostile length must not allocate gigabytes).
const MAX_HEADER: u64 = 64 << 20;
/// Largest container file read: 256 MiB (the shipped profiles are 8 MB, the pose database 5 MB; a profile
/// with a merged expression model is about the model's size).
pub const MAX_CONTAINER_BYTES: u64 = 256 << 20;

#[derive(Debug, thiserror::Error)]
pub enum ContainerError {
    #[error(transparent)]
    File(#[from] SafeIoError),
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

    fn dtype(&self) -> Dtype {
        match self {
            Data::F32(_) => Dtype::F32,
            Data::I64(_) => Dtype::I64,
            Data::U8(_) => Dtype::U8,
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

/// Little-endian bytes of a supported dtype as values (`None` for another dtype).
fn decode(dtype: Dtype, b: &[u8]) -> Option<Data> {
    Some(match dtype {
        Dtype::F32 => Data::F32(
            b.chunks_exact(4)
                .map(|x| f32::from_le_bytes([x[0], x[1], x[2], x[3]]))
                .collect(),
        ),
        Dtype::I64 => Data::I64(
            b.chunks_exact(8)
                .map(|x| {
                    let mut a = [0u8; 8];
                    a.copy_from_slice(x);
                    i64::from_le_bytes(a)
                })
                .collect(),
        ),
        Dtype::U8 => Data::U8(b.to_vec()),
        _ => return None,
    })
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

    /// Reads and parses the container at `path`: a regular file of at most [`MAX_CONTAINER_BYTES`].
    pub fn read(path: &Path) -> Result<Container, ContainerError> {
        let raw = safe_io::read_regular(path, MAX_CONTAINER_BYTES)?;
        Self::parse(path, &raw)
    }

    /// Parses and verifies every checksum; `path` only labels errors. An old `AMPROF` file is read too, with a
    /// warning saying how to convert it.
    pub fn parse(path: &Path, raw: &[u8]) -> Result<Container, ContainerError> {
        if raw.starts_with(LEGACY_MAGIC) {
            log::warn!(
                "{} is in the old AMPROF container format, read for this release only; convert it with \
                 `python -m adamesh_train.container convert {} NEW` (or in place: OLD OLD)",
                path.display(),
                path.display()
            );
            return Self::parse_legacy(path, raw);
        }
        let not_ours = "not an AdaMesh container, or truncated (expected a .profile / .amdb file in the safetensors layout)";
        if raw.len() < 8 {
            return Err(Self::format_err(path, not_ours));
        }
        let mut len8 = [0u8; 8];
        len8.copy_from_slice(&raw[..8]);
        if u64::from_le_bytes(len8) > MAX_HEADER {
            return Err(Self::format_err(
                path,
                format!("{not_ours}: oversized header"),
            ));
        }
        let (header_len, md) = safetensors::SafeTensors::read_metadata(raw)
            .map_err(|e| Self::format_err(path, format!("{not_ours}: {e}")))?;
        let info: Value = md
            .metadata()
            .as_ref()
            .and_then(|m| m.get(METADATA_KEY))
            .map(|s| serde_json::from_str(s))
            .transpose()
            .map_err(|e| {
                Self::format_err(path, format!("unreadable `{METADATA_KEY}` metadata: {e}"))
            })?
            .unwrap_or(Value::Null);
        let fmt = info.get("format").and_then(Value::as_str);
        let ver = info.get("version").and_then(Value::as_u64);
        if fmt != Some(FORMAT) || ver != Some(VERSION) {
            return Err(Self::format_err(
                path,
                format!("format {fmt:?} version {ver:?}, expected {FORMAT} {VERSION} (not an AdaMesh container?)"),
            ));
        }
        let data = &raw[8 + header_len..];
        if info.get("data_sha256").and_then(Value::as_str) != Some(hex(data).as_str()) {
            return Err(Self::format_err(
                path,
                "data checksum mismatch (corrupt or truncated file)",
            ));
        }
        let (Some(meta), Some(sums)) = (
            info.get("meta").and_then(Value::as_object),
            info.get("tensor_sha256").and_then(Value::as_object),
        ) else {
            return Err(Self::format_err(
                path,
                "`meta` and `tensor_sha256` must be JSON objects",
            ));
        };
        let st = safetensors::SafeTensors::deserialize(raw)
            .map_err(|e| Self::format_err(path, format!("invalid safetensors layout: {e}")))?;
        let mut c = Container {
            path: path.to_path_buf(),
            meta: meta.clone(),
            tensors: BTreeMap::new(),
        };
        for (name, view) in st.iter() {
            let b = view.data();
            if sums.get(name).and_then(Value::as_str) != Some(hex(b).as_str()) {
                return Err(c.tensor_err(name, "checksum mismatch"));
            }
            let data = decode(view.dtype(), b).ok_or_else(|| {
                c.tensor_err(
                    name,
                    format!("unsupported dtype {:?} (F32, I64 or U8)", view.dtype()),
                )
            })?;
            c.tensors.insert(
                name.to_string(),
                Tensor {
                    shape: view.shape().to_vec(),
                    data,
                },
            );
        }
        Ok(c)
    }

    /// The version-1 `AMPROF` layout (read only).
    fn parse_legacy(path: &Path, raw: &[u8]) -> Result<Container, ContainerError> {
        if raw.len() < 16 {
            return Err(Self::format_err(path, "truncated or oversized header"));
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
        if fmt != Some(FORMAT) || ver != Some(LEGACY_VERSION) {
            return Err(Self::format_err(
                path,
                format!("format {fmt:?} version {ver:?}, expected {FORMAT} {LEGACY_VERSION}"),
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
        // Every tensor's extent lies inside the data section and none overlaps another, so the tensors decoded
        // together never exceed the file (aliased entries once made an 8 MB file decode to 882 MB). Checked
        // before any tensor is decoded.
        let mut extents: Vec<(u64, u64, &str)> = Vec::with_capacity(entries.len());
        for (name, e) in entries {
            let off = e.get("offset").and_then(Value::as_u64).unwrap_or(u64::MAX);
            let n = e.get("nbytes").and_then(Value::as_u64).unwrap_or(u64::MAX);
            let Some(end) = off.checked_add(n).filter(|&end| end <= data.len() as u64) else {
                return Err(c.tensor_err(name, "lies outside the data section"));
            };
            extents.push((off, end, name.as_str()));
        }
        extents.sort_unstable();
        for w in extents.windows(2) {
            if w[1].0 < w[0].1 {
                return Err(c.tensor_err(
                    w[1].2,
                    format!("overlaps tensor `{}` in the data section", w[0].2),
                ));
            }
        }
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
                .ok_or_else(|| c.tensor_err(name, "`shape` is not an array"))?
                .iter()
                .map(|d| d.as_u64().and_then(|d| usize::try_from(d).ok()))
                .collect::<Option<_>>()
                .ok_or_else(|| {
                    c.tensor_err(name, "`shape` holds a non-integer or negative extent")
                })?;
            let Some(end) = off.checked_add(n).filter(|&end| end <= data.len() as u64) else {
                return Err(c.tensor_err(name, "lies outside the data section"));
            };
            let b = &data[off as usize..end as usize];
            if field("sha256")?.as_str() != Some(hex(b).as_str()) {
                return Err(c.tensor_err(name, "checksum mismatch"));
            }
            let (dt, item) = match dtype.as_str() {
                "f32" => (Dtype::F32, 4),
                "i64" => (Dtype::I64, 8),
                "u8" => (Dtype::U8, 1),
                other => return Err(c.tensor_err(name, format!("unknown dtype {other:?}"))),
            };
            let count = shape.iter().try_fold(1usize, |a, &d| a.checked_mul(d));
            if count.and_then(|n| n.checked_mul(item)) != Some(b.len()) {
                return Err(c.tensor_err(name, "size does not match its shape"));
            }
            let data = decode(dt, b).ok_or_else(|| c.tensor_err(name, "unknown dtype"))?;
            c.tensors.insert(name.clone(), Tensor { shape, data });
        }
        Ok(c)
    }

    /// Serialises in the safetensors layout (tensors ordered by the `safetensors` crate, as the toolkit's),
    /// with the checksums and meta in `__metadata__`.
    pub fn to_bytes(&self) -> Result<Vec<u8>, ContainerError> {
        let bytes: Vec<(&String, Vec<u8>)> = self
            .tensors
            .iter()
            .map(|(name, t)| (name, t.data.bytes()))
            .collect();
        let mut views = Vec::with_capacity(bytes.len());
        for ((name, b), t) in bytes.iter().zip(self.tensors.values()) {
            let v = TensorView::new(t.data.dtype(), t.shape.clone(), b)
                .map_err(|e| self.tensor_err(name, format!("cannot be stored: {e}")))?;
            views.push((name.as_str(), v));
        }
        let sums: Map<String, Value> = bytes
            .iter()
            .map(|(name, b)| ((*name).clone(), Value::from(hex(b))))
            .collect();
        let serialize = |info: String| {
            safetensors::tensor::serialize(
                views.iter().map(|(n, v)| (*n, v)),
                Some(HashMap::from([(METADATA_KEY.to_string(), info)])),
            )
            .map_err(|e| Self::format_err(&self.path, format!("cannot serialise: {e}")))
        };
        // The data section does not depend on the header: its checksum comes from a first serialisation.
        let first = serialize("{}".into())?;
        let mut len8 = [0u8; 8];
        len8.copy_from_slice(&first[..8]);
        let data_sha = hex(&first[8 + u64::from_le_bytes(len8) as usize..]);
        let info = json!({"format": FORMAT, "version": VERSION, "meta": self.meta,
                          "data_sha256": data_sha, "tensor_sha256": sums});
        serialize(info.to_string())
    }

    /// Writes atomically through [`AtomicFile`]: refuses a target that exists and is not a regular file
    /// (`/dev/full`, a symlink, a directory); on an error the target is left as it was.
    pub fn write(&self, path: &Path) -> Result<(), ContainerError> {
        self.write_to(AtomicFile::create(path)?, path)
    }

    /// Serialises into `out`, the [`AtomicFile`] of `target` (opened early, e.g. to refuse a bad output path
    /// before long work), and commits it. Dropped on an error, `out` removes its temporary file.
    pub fn write_to(&self, mut out: AtomicFile, target: &Path) -> Result<(), ContainerError> {
        let bytes = self.to_bytes()?;
        out.write_all(&bytes).map_err(|source| SafeIoError::Write {
            path: target.to_path_buf(),
            source,
        })?;
        out.commit()?;
        Ok(())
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

    /// The old AMPROF layout, written independently of the reader.
    fn legacy_bytes(c: &Container) -> Vec<u8> {
        let mut entries = Map::new();
        let mut data: Vec<u8> = Vec::new();
        for (name, t) in &c.tensors {
            data.extend(std::iter::repeat_n(0u8, (8 - data.len() % 8) % 8));
            let b = t.data.bytes();
            let code = match t.data {
                Data::F32(_) => "f32",
                Data::I64(_) => "i64",
                Data::U8(_) => "u8",
            };
            entries.insert(
                name.clone(),
                json!({"dtype": code, "shape": t.shape, "offset": data.len(),
                       "nbytes": b.len(), "sha256": hex(&b)}),
            );
            data.extend_from_slice(&b);
        }
        let h = json!({"format": FORMAT, "version": 1, "meta": c.meta, "tensors": entries,
                       "data_sha256": hex(&data)})
        .to_string()
        .into_bytes();
        let mut out = LEGACY_MAGIC.to_vec();
        out.extend_from_slice(&(h.len() as u64).to_le_bytes());
        out.extend_from_slice(&h);
        out.extend_from_slice(&data);
        out
    }

    /// A file's header JSON and data section.
    fn split(bytes: &[u8]) -> (Value, Vec<u8>) {
        let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        (
            serde_json::from_slice(&bytes[8..8 + n]).unwrap(),
            bytes[8 + n..].to_vec(),
        )
    }

    fn join(header: &Value, data: &[u8]) -> Vec<u8> {
        let mut h = header.to_string().into_bytes();
        h.resize(h.len().div_ceil(8) * 8, b' ');
        let mut out = (h.len() as u64).to_le_bytes().to_vec();
        out.extend_from_slice(&h);
        out.extend_from_slice(data);
        out
    }

    #[test]
    fn round_trip() {
        let c = sample();
        let bytes = c.to_bytes().unwrap();
        let back = Container::parse(Path::new("x"), &bytes).unwrap();
        assert_eq!(back.tensors, c.tensors);
        assert_eq!(back.meta_str("who"), Some("test"));
        // A plain safetensors reader sees the same tensors; the meta is one JSON string in `__metadata__`.
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        assert_eq!(st.tensor("b").unwrap().dtype(), Dtype::I64);
        assert_eq!(st.tensor("a").unwrap().shape(), &[2, 3]);
        let (header, data) = split(&bytes);
        let info: Value =
            serde_json::from_str(header["__metadata__"][METADATA_KEY].as_str().unwrap()).unwrap();
        assert_eq!(info["version"], json!(VERSION));
        assert_eq!(info["meta"]["who"], json!("test"));
        assert_eq!(info["data_sha256"], json!(hex(&data)));
        assert_eq!(info["tensor_sha256"]["c"], json!(hex(&[1, 2, 3])));
        assert_eq!(bytes, back.to_bytes().unwrap(), "not reproducible");
    }

    #[test]
    fn legacy_amprof_files_are_still_read() {
        let c = sample();
        let back = Container::parse(Path::new("old.profile"), &legacy_bytes(&c)).unwrap();
        assert_eq!(back.tensors, c.tensors);
        assert_eq!(back.meta, c.meta);
        let mut bad = legacy_bytes(&c);
        let last = bad.len() - 1;
        bad[last] ^= 1;
        let e = Container::parse(Path::new("old.profile"), &bad)
            .unwrap_err()
            .to_string();
        assert!(e.contains("checksum"), "{e}");
    }

    /// A legacy file's header and data, and the reverse.
    fn legacy_split(bytes: &[u8]) -> (Value, Vec<u8>) {
        let n = u64::from_le_bytes(bytes[8..16].try_into().unwrap()) as usize;
        (
            serde_json::from_slice(&bytes[16..16 + n]).unwrap(),
            bytes[16 + n..].to_vec(),
        )
    }

    fn legacy_join(header: &Value, data: &[u8]) -> Vec<u8> {
        let h = header.to_string().into_bytes();
        let mut out = LEGACY_MAGIC.to_vec();
        out.extend_from_slice(&(h.len() as u64).to_le_bytes());
        out.extend_from_slice(&h);
        out.extend_from_slice(data);
        out
    }

    #[test]
    fn legacy_tensors_must_not_overlap_and_shapes_must_be_extents() {
        let (header, data) = legacy_split(&legacy_bytes(&sample()));
        let p = Path::new("old.profile");
        // 200 entries aliasing the bytes of `a` (each with a valid checksum): decoded 200 times before.
        let mut h = header.clone();
        for i in 0..200 {
            h["tensors"][format!("alias{i}")] = header["tensors"]["a"].clone();
        }
        let e = Container::parse(p, &legacy_join(&h, &data))
            .unwrap_err()
            .to_string();
        assert!(e.contains("overlaps tensor"), "{e}");
        // A partial overlap: `c` starting inside `b`.
        let mut h = header.clone();
        let b_off = header["tensors"]["b"]["offset"].as_u64().unwrap();
        h["tensors"]["c"]["offset"] = json!(b_off + 1);
        let e = Container::parse(p, &legacy_join(&h, &data))
            .unwrap_err()
            .to_string();
        assert!(e.contains("overlaps tensor"), "{e}");
        // Extents that are not whole numbers, and products that overflow.
        for shape in [json!([-1, 6]), json!([2.5, 3]), json!("6")] {
            let mut h = header.clone();
            h["tensors"]["a"]["shape"] = shape.clone();
            let e = Container::parse(p, &legacy_join(&h, &data))
                .unwrap_err()
                .to_string();
            assert!(e.contains("`a`") && e.contains("shape"), "{shape}: {e}");
        }
        let mut h = header.clone();
        h["tensors"]["a"]["shape"] = json!([u64::MAX, 2, 3]);
        assert!(Container::parse(p, &legacy_join(&h, &data)).is_err());
        // Unchanged, it still reads.
        assert!(Container::parse(p, &legacy_join(&header, &data)).is_ok());
    }

    #[cfg(unix)]
    #[test]
    fn reads_only_regular_files() {
        let e = Container::read(Path::new("/dev/zero"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("character device"), "{e}");
        let dir = tempfile::tempdir().unwrap();
        let fifo = dir.path().join("p.profile");
        let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
        let e = Container::read(&fifo).unwrap_err().to_string();
        assert!(e.contains("FIFO"), "{e}");
        let big = dir.path().join("big.profile");
        std::fs::File::create(&big)
            .unwrap()
            .set_len(MAX_CONTAINER_BYTES + 1)
            .unwrap();
        let e = Container::read(&big).unwrap_err().to_string();
        assert!(e.contains("more than"), "{e}");
    }

    #[cfg(unix)]
    #[test]
    fn writing_refuses_devices_and_symlinks_and_leaves_no_temporary_file() {
        use std::os::unix::fs::FileTypeExt;
        let c = sample();
        for dev in ["/dev/null", "/dev/full"] {
            if !Path::new(dev).exists() {
                continue;
            }
            let e = c.write(Path::new(dev)).unwrap_err().to_string();
            assert!(e.contains("refusing to replace") && e.contains(dev), "{e}");
            let m = std::fs::symlink_metadata(dev).unwrap();
            assert!(m.file_type().is_char_device(), "{dev} was replaced");
        }
        let dir = tempfile::tempdir().unwrap();
        let victim = dir.path().join("victim");
        std::fs::write(&victim, b"keep").unwrap();
        let link = dir.path().join("out.profile");
        std::os::unix::fs::symlink(&victim, &link).unwrap();
        let e = c.write(&link).unwrap_err().to_string();
        assert!(e.contains("symlink"), "{e}");
        assert_eq!(std::fs::read(&victim).unwrap(), b"keep");
        assert!(std::fs::symlink_metadata(&link)
            .unwrap()
            .file_type()
            .is_symlink());
        // The old predictable temporary name is not used: a symlink planted there is left alone.
        let planted = dir.path().join("new.tmp-write");
        std::os::unix::fs::symlink(&victim, &planted).unwrap();
        let out = dir.path().join("new.profile");
        c.write(&out).unwrap();
        assert_eq!(std::fs::read(&victim).unwrap(), b"keep");
        assert_eq!(Container::read(&out).unwrap().tensors, c.tensors);
        // A container that cannot be serialised leaves neither the target nor a temporary file.
        let mut bad = sample();
        bad.insert("x", Tensor::f32(vec![5], vec![1.0]));
        let failed = dir.path().join("failed.profile");
        assert!(bad.write(&failed).is_err());
        let mut names: Vec<String> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        assert_eq!(
            names,
            ["new.profile", "new.tmp-write", "out.profile", "victim"]
        );
    }

    #[test]
    fn corruption_is_a_clear_error() {
        let bytes = sample().to_bytes().unwrap();
        let p = Path::new("x");
        let err = |b: &[u8]| Container::parse(p, b).unwrap_err().to_string();
        let mut flipped = bytes.clone();
        let last = flipped.len() - 1;
        flipped[last] ^= 1;
        assert!(err(&flipped).contains("data checksum"), "{}", err(&flipped));
        // With the data checksum recomputed, the tensor's own checksum still catches it.
        let (header, data) = split(&flipped);
        let mut info: Value =
            serde_json::from_str(header["__metadata__"][METADATA_KEY].as_str().unwrap()).unwrap();
        info["data_sha256"] = json!(hex(&data));
        let mut h2 = header.clone();
        h2["__metadata__"][METADATA_KEY] = json!(info.to_string());
        let e = err(&join(&h2, &data));
        assert!(e.contains("checksum mismatch") && e.contains('`'), "{e}");
        let e = err(&bytes[..bytes.len() - 5]);
        assert!(e.contains("not an AdaMesh container"), "{e}");
        let e = err(b"RIFF....WAVEfmt ");
        assert!(e.contains("not an AdaMesh container"), "{e}");
        let mut huge = bytes.clone();
        huge[..8].copy_from_slice(&u64::MAX.to_le_bytes());
        assert!(err(&huge).contains("oversized"));
        assert!(Container::parse(p, &bytes[..6]).is_err());
        // A tensor whose extent leaves the file, or overlaps another: refused by the safetensors checks.
        let (header, data) = split(&bytes);
        let mut h3 = header.clone();
        h3["c"]["data_offsets"] = json!([data.len() - 3, data.len() + 5]);
        assert!(err(&join(&h3, &data)).contains("not an AdaMesh container"));
        let mut h4 = header.clone();
        h4["c"]["data_offsets"] = h4["a"]["data_offsets"].clone();
        h4["c"]["shape"] = json!([24]);
        assert!(Container::parse(p, &join(&h4, &data)).is_err());
        // A plain safetensors file (no AdaMesh metadata) and another version.
        let mut h5 = header.clone();
        h5.as_object_mut().unwrap().remove("__metadata__");
        assert!(err(&join(&h5, &data)).contains("format None"));
        let mut h6 = header.clone();
        h6["__metadata__"][METADATA_KEY] =
            json!(json!({"format": FORMAT, "version": 1}).to_string());
        assert!(err(&join(&h6, &data)).contains("version Some(1)"));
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
