//! The profiles a client may name: the `*.profile` files of the server's own profile folder, listed once at
//! startup by file stem. A client sends a name; the server looks it up here, so nothing a client sends is
//! ever used as a path.

use super::protocol::valid_profile_name;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The name a client sends for the neutral style (no profile).
pub const NEUTRAL: &str = "none";

#[derive(Debug, Clone, Default)]
pub struct ProfileCatalog {
    by_name: BTreeMap<String, PathBuf>,
    /// The profile a session gets when its `start` names none (the config's `models.profile`).
    default: Option<PathBuf>,
}

/// What a session's profile resolves to.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Choice {
    Neutral,
    File(PathBuf),
}

impl ProfileCatalog {
    /// Lists `dir`'s `*.profile` files whose stems are valid names (others are skipped with a log line); a
    /// missing folder gives an empty catalog. `default` is the profile of sessions that name none.
    pub fn scan(dir: &Path, default: Option<PathBuf>) -> std::io::Result<ProfileCatalog> {
        let mut by_name = BTreeMap::new();
        let entries = match std::fs::read_dir(dir) {
            Ok(e) => e,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Ok(ProfileCatalog { by_name, default })
            }
            Err(e) => return Err(e),
        };
        for entry in entries {
            let path = entry?.path();
            if path.extension().and_then(|e| e.to_str()) != Some("profile") || !path.is_file() {
                continue;
            }
            match path.file_stem().and_then(|s| s.to_str()) {
                Some(name) if valid_profile_name(name) && name != NEUTRAL => {
                    by_name.insert(name.to_string(), path);
                }
                _ => log::warn!(
                    "serve: skipping {} (a profile's name is 1..=64 of A-Z a-z 0-9 - _, not \"{NEUTRAL}\")",
                    path.display()
                ),
            }
        }
        Ok(ProfileCatalog { by_name, default })
    }

    /// The names clients may use (`GET /v1/profiles`), `none` included.
    pub fn names(&self) -> Vec<String> {
        let mut v: Vec<String> = self.by_name.keys().cloned().collect();
        v.push(NEUTRAL.into());
        v
    }

    /// What `requested` (None = the default) selects, or None for a name this server does not have.
    pub fn resolve(&self, requested: Option<&str>) -> Option<Choice> {
        match requested {
            None => Some(self.default.clone().map_or(Choice::Neutral, Choice::File)),
            Some(NEUTRAL) => Some(Choice::Neutral),
            Some(name) => self.by_name.get(name).cloned().map(Choice::File),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lists_profiles_by_stem_and_resolves_only_known_names() {
        let d = tempfile::tempdir().unwrap();
        std::fs::write(d.path().join("anna.profile"), b"x").unwrap();
        std::fs::write(d.path().join("bad name.profile"), b"x").unwrap();
        std::fs::write(d.path().join("notes.txt"), b"x").unwrap();
        let c = ProfileCatalog::scan(d.path(), None).unwrap();
        assert_eq!(c.names(), vec!["anna".to_string(), "none".to_string()]);
        assert_eq!(
            c.resolve(Some("anna")),
            Some(Choice::File(d.path().join("anna.profile")))
        );
        assert_eq!(c.resolve(Some("none")), Some(Choice::Neutral));
        assert_eq!(c.resolve(None), Some(Choice::Neutral));
        assert_eq!(c.resolve(Some("notes")), None);
        assert_eq!(c.resolve(Some("../anna")), None);
        let missing = ProfileCatalog::scan(&d.path().join("nope"), Some("x".into())).unwrap();
        assert_eq!(missing.resolve(None), Some(Choice::File("x".into())));
    }
}
