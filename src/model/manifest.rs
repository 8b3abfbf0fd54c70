//! `models/manifest.toml`: which files the runtime loads for each role, with sizes and sha256 checksums.
//!
//! ```toml
//! format = 1
//! [[models]]
//! role = "speech_encoder"
//! file = "speech_encoder.onnx"
//! bytes = 1234567
//! sha256 = "…64 hex digits…"
//! ```

use super::contract::Role;
use crate::error::ModelError;
use sha2::{Digest, Sha256};
use std::io::Read;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct ManifestEntry {
    pub role: Role,
    pub file: String,
    pub bytes: u64,
    pub sha256: String,
    #[serde(default)]
    pub description: String,
}

#[derive(Debug, Clone, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    pub format: u32,
    #[serde(default)]
    pub models: Vec<ManifestEntry>,
    #[serde(skip)]
    pub dir: PathBuf,
}

pub const MANIFEST_FILE: &str = "manifest.toml";
/// Largest manifest read (a real one is a few kilobytes).
const MAX_MANIFEST_BYTES: u64 = 1 << 20;

impl Manifest {
    /// Reads `<dir>/manifest.toml`.
    pub fn load(dir: &Path) -> Result<Manifest, ModelError> {
        let path = dir.join(MANIFEST_FILE);
        let err = |reason: String| ModelError::Manifest {
            path: path.clone(),
            reason,
        };
        let text = crate::safe_io::read_regular_text(&path, MAX_MANIFEST_BYTES)
            .map_err(|e| err(crate::error::chain(&e)))?;
        let mut m: Manifest = toml::from_str(&text).map_err(|e| err(e.to_string()))?;
        if m.format != 1 {
            return Err(err(format!(
                "format {} is not supported (expected 1)",
                m.format
            )));
        }
        for (i, e) in m.models.iter().enumerate() {
            if e.file.contains("..") || Path::new(&e.file).is_absolute() {
                return Err(err(format!(
                    "entry {i}: file {:?} must be a plain name inside the models folder",
                    e.file
                )));
            }
            if e.sha256.len() != 64 || !e.sha256.chars().all(|c| c.is_ascii_hexdigit()) {
                return Err(err(format!(
                    "entry {i}: sha256 {:?} is not 64 hex digits",
                    e.sha256
                )));
            }
            if m.models[..i].iter().any(|o| o.role == e.role) {
                return Err(err(format!("role {} is listed twice", e.role)));
            }
        }
        m.dir = dir.to_path_buf();
        Ok(m)
    }

    pub fn entry(&self, role: Role) -> Option<&ManifestEntry> {
        self.models.iter().find(|e| e.role == role)
    }

    /// The path of the model for `role`, verified (size and sha256).
    pub fn verified_path(&self, role: Role) -> Result<PathBuf, ModelError> {
        let e = self.entry(role).ok_or_else(|| ModelError::Missing {
            dir: self.dir.clone(),
            reason: format!("{MANIFEST_FILE} lists no {role} model"),
        })?;
        let path = self.dir.join(&e.file);
        verify_file(&path, e.bytes, &e.sha256)?;
        Ok(path)
    }
}

/// Checks a file's size and sha256. Only a regular file (after symlinks) of exactly the stated size is read:
/// a FIFO, a device or a symlink to one is refused before reading a byte.
pub fn verify_file(path: &Path, bytes: u64, sha256: &str) -> Result<(), ModelError> {
    let load = |reason: String| ModelError::Load {
        path: path.to_path_buf(),
        reason,
    };
    let (file, len) = match crate::safe_io::open_regular(path, bytes) {
        Ok(v) => v,
        Err(crate::safe_io::SafeIoError::TooLarge { len, .. }) => {
            return Err(load(format!(
                "size is {len} bytes, the manifest says {bytes}"
            )))
        }
        Err(e) => return Err(load(crate::error::chain(&e))),
    };
    if len != bytes {
        return Err(load(format!(
            "size is {len} bytes, the manifest says {bytes}"
        )));
    }
    let actual = sha256_reader(file.take(bytes), path)?;
    if !actual.eq_ignore_ascii_case(sha256) {
        return Err(ModelError::Checksum {
            path: path.to_path_buf(),
            expected: sha256.to_string(),
            actual,
        });
    }
    Ok(())
}

/// Lowercase hex sha256 of bytes in memory.
pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// Lowercase hex sha256 of a regular file (see [`crate::safe_io::open_regular`]).
pub fn sha256_file(path: &Path) -> Result<String, ModelError> {
    let (file, _) = crate::safe_io::open_regular(path, u64::MAX).map_err(|e| ModelError::Load {
        path: path.to_path_buf(),
        reason: crate::error::chain(&e),
    })?;
    sha256_reader(file, path)
}

fn sha256_reader(mut r: impl Read, path: &Path) -> Result<String, ModelError> {
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 16];
    loop {
        let n = r.read(&mut buf).map_err(|e| ModelError::Load {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
    }
    Ok(h.finalize().iter().map(|b| format!("{b:02x}")).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parse_verify_and_reject() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("a.onnx"), b"hello").unwrap();
        let sha = sha256_file(&dir.path().join("a.onnx")).unwrap();
        assert_eq!(
            sha,
            "2cf24dba5fb0a30e26e83b2ac5b9e29e1b161e5c1fa7425e73043362938b9824"
        );
        let good = format!("format = 1\n[[models]]\nrole = \"speech_encoder\"\nfile = \"a.onnx\"\nbytes = 5\nsha256 = \"{sha}\"\n");
        std::fs::write(dir.path().join(MANIFEST_FILE), &good).unwrap();
        let m = Manifest::load(dir.path()).unwrap();
        assert!(m.verified_path(Role::SpeechEncoder).is_ok());
        assert!(matches!(
            m.verified_path(Role::Expression),
            Err(ModelError::Missing { .. })
        ));

        std::fs::write(dir.path().join("a.onnx"), b"hellO").unwrap();
        assert!(matches!(
            m.verified_path(Role::SpeechEncoder),
            Err(ModelError::Checksum { .. })
        ));

        std::fs::write(
            dir.path().join(MANIFEST_FILE),
            good.replace("a.onnx", "../a.onnx"),
        )
        .unwrap();
        assert!(Manifest::load(dir.path()).is_err());
        std::fs::write(
            dir.path().join(MANIFEST_FILE),
            "format = 1\n[[models]]\nrole = \"nope\"\n",
        )
        .unwrap();
        let e = Manifest::load(dir.path()).unwrap_err();
        assert!(e.to_string().contains("manifest.toml"), "{e}");
    }

    #[cfg(unix)]
    #[test]
    fn entries_that_are_fifos_or_devices_are_refused_without_blocking() {
        let dir = tempfile::tempdir().unwrap();
        let fifo = dir.path().join("fifo.onnx");
        let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
        std::os::unix::fs::symlink("/dev/zero", dir.path().join("zero.onnx")).unwrap();
        let sha = "0".repeat(64);
        std::fs::write(
            dir.path().join(MANIFEST_FILE),
            format!(
                "format = 1\n[[models]]\nrole = \"speech_encoder\"\nfile = \"fifo.onnx\"\nbytes = 5\nsha256 = \"{sha}\"\n\
                 [[models]]\nrole = \"expression\"\nfile = \"zero.onnx\"\nbytes = 5\nsha256 = \"{sha}\"\n"
            ),
        )
        .unwrap();
        let m = Manifest::load(dir.path()).unwrap();
        let t = std::time::Instant::now();
        let e = m
            .verified_path(Role::SpeechEncoder)
            .unwrap_err()
            .to_string();
        assert!(e.contains("FIFO"), "{e}");
        let e = m.verified_path(Role::Expression).unwrap_err().to_string();
        assert!(e.contains("character device"), "{e}");
        assert!(t.elapsed() < std::time::Duration::from_secs(2));
    }
}
