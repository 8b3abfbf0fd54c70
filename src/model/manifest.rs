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

impl Manifest {
    /// Reads `<dir>/manifest.toml`.
    pub fn load(dir: &Path) -> Result<Manifest, ModelError> {
        let path = dir.join(MANIFEST_FILE);
        let err = |reason: String| ModelError::Manifest {
            path: path.clone(),
            reason,
        };
        let text = std::fs::read_to_string(&path).map_err(|e| err(e.to_string()))?;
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

/// Checks a file's size and sha256.
pub fn verify_file(path: &Path, bytes: u64, sha256: &str) -> Result<(), ModelError> {
    let meta = std::fs::metadata(path).map_err(|e| ModelError::Load {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })?;
    if meta.len() != bytes {
        return Err(ModelError::Load {
            path: path.to_path_buf(),
            reason: format!("size is {} bytes, the manifest says {bytes}", meta.len()),
        });
    }
    let actual = sha256_file(path)?;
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

pub fn sha256_file(path: &Path) -> Result<String, ModelError> {
    let mut f = std::fs::File::open(path).map_err(|e| ModelError::Load {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 16];
    loop {
        let n = f.read(&mut buf).map_err(|e| ModelError::Load {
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
}
