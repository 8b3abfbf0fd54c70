//! The plugin's VTube Studio authentication tokens, one per VTS endpoint, kept in
//! `<config dir>/adamesh/vtube-studio.json` (`$XDG_CONFIG_HOME` or `~/.config` on Linux): a token is asked
//! for (and the user approves the plugin in VTS) once, then reused on every later run. The file is written
//! atomically (`safe_io::AtomicFile`) with permissions 0600: a token lets any local program act as this plugin.
//!
//! ```json
//! { "tokens": { "127.0.0.1:8001": "adcd-123-ef09-..." } }
//! ```

use crate::safe_io::{self, SafeIoError};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The largest token file read (it holds a few 64-character tokens).
const MAX_FILE_BYTES: u64 = 64 * 1024;

#[derive(Debug, Default, serde::Serialize, serde::Deserialize)]
struct TokenFile {
    #[serde(default)]
    tokens: BTreeMap<String, String>,
}

#[derive(Debug, thiserror::Error)]
pub enum TokenStoreError {
    #[error(transparent)]
    Io(#[from] SafeIoError),
    #[error("{path} is not a token file")]
    Parse {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    #[error("cannot create the folder {path}")]
    Folder {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

/// The token file (or none: tokens then last for this run only).
#[derive(Debug, Clone)]
pub struct TokenStore {
    path: Option<PathBuf>,
}

impl TokenStore {
    /// `<config dir>/adamesh/vtube-studio.json`, or none when the system names no config directory.
    pub fn default_path() -> Option<PathBuf> {
        dirs::config_dir().map(|d| d.join("adamesh").join("vtube-studio.json"))
    }

    pub fn new(path: Option<PathBuf>) -> TokenStore {
        TokenStore { path }
    }

    pub fn path(&self) -> Option<&Path> {
        self.path.as_deref()
    }

    fn read(&self) -> Result<TokenFile, TokenStoreError> {
        let Some(path) = &self.path else {
            return Ok(TokenFile::default());
        };
        if !path.exists() {
            return Ok(TokenFile::default());
        }
        let text = safe_io::read_regular_text(path, MAX_FILE_BYTES)?;
        serde_json::from_str(&text).map_err(|source| TokenStoreError::Parse {
            path: path.clone(),
            source,
        })
    }

    /// The stored token for `endpoint` ("host:port").
    pub fn get(&self, endpoint: &str) -> Result<Option<String>, TokenStoreError> {
        Ok(self.read()?.tokens.remove(endpoint))
    }

    /// Stores (`Some`) or forgets (`None`) the token for `endpoint`, keeping the others. An unreadable or
    /// malformed file is replaced.
    pub fn set(&self, endpoint: &str, token: Option<&str>) -> Result<(), TokenStoreError> {
        let Some(path) = &self.path else {
            return Ok(());
        };
        let mut file = self.read().unwrap_or_default();
        match token {
            Some(t) => file.tokens.insert(endpoint.to_string(), t.to_string()),
            None => file.tokens.remove(endpoint),
        };
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|source| TokenStoreError::Folder {
                path: dir.to_path_buf(),
                source,
            })?;
        }
        let text =
            serde_json::to_string_pretty(&file).map_err(|source| TokenStoreError::Parse {
                path: path.clone(),
                source,
            })?;
        let werr = |source| SafeIoError::Write {
            path: path.clone(),
            source,
        };
        let mut out = safe_io::AtomicFile::create(path)?;
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            // Before the token is written: the temporary file is private from its first byte.
            out.file()
                .set_permissions(std::fs::Permissions::from_mode(0o600))
                .map_err(werr)?;
        }
        std::io::Write::write_all(&mut out, text.as_bytes()).map_err(werr)?;
        out.commit()?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_are_stored_per_endpoint_privately_and_forgotten() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sub/vtube-studio.json");
        let store = TokenStore::new(Some(path.clone()));
        assert_eq!(store.get("a:1").unwrap(), None);
        store.set("a:1", Some("t1")).unwrap();
        store.set("b:2", Some("t2")).unwrap();
        assert_eq!(store.get("a:1").unwrap().as_deref(), Some("t1"));
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = std::fs::metadata(&path).unwrap().permissions().mode();
            assert_eq!(mode & 0o777, 0o600);
        }
        store.set("a:1", None).unwrap();
        assert_eq!(store.get("a:1").unwrap(), None);
        assert_eq!(store.get("b:2").unwrap().as_deref(), Some("t2"));
        std::fs::write(&path, "not json").unwrap();
        assert!(store.get("b:2").is_err());
        store.set("c:3", Some("t3")).unwrap();
        assert_eq!(store.get("c:3").unwrap().as_deref(), Some("t3"));
    }

    #[test]
    fn without_a_path_nothing_is_kept() {
        let store = TokenStore::new(None);
        store.set("a:1", Some("t")).unwrap();
        assert_eq!(store.get("a:1").unwrap(), None);
    }
}
