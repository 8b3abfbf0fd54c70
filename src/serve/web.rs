//! The browser client's files, all held in memory and served from a fixed table (a request path is only
//! ever a key, never a file name): the page, its scripts (compiled into the binary), the head as GLB
//! ([`crate::gltf::head_glb`] of the project's avatar, made at startup), and the five three.js files the
//! page imports, read once at startup from a three.js npm package folder (by default the one
//! `scripts/setup.d/gltf.sh` installs in `tools/gltf-check/node_modules/three`, as locked there).

use super::ServeError;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

const INDEX_HTML: &str = include_str!("web/index.html");
const CLIENT_JS: &str = include_str!("web/client.js");
const WORKLET_JS: &str = include_str!("web/capture-worklet.js");

/// The three.js files the page imports: (URL under `/vendor/three/`, path inside the npm package).
const THREE_FILES: [&str; 5] = [
    "build/three.module.js",
    "build/three.core.js",
    "examples/jsm/loaders/GLTFLoader.js",
    "examples/jsm/utils/BufferGeometryUtils.js",
    "examples/jsm/utils/SkeletonUtils.js",
];
/// Largest three.js file read (three.core.js is about 1.4 MB).
const MAX_VENDOR_FILE: u64 = 8 << 20;

const JS: &str = "text/javascript; charset=utf-8";

#[derive(Default)]
pub struct WebFiles {
    files: HashMap<String, (&'static str, Vec<u8>)>,
}

impl WebFiles {
    /// The page and scripts; the head GLB when the avatar loads; three.js from `vendor` (a three npm package
    /// folder; None = look for the default one). A missing three.js or avatar is logged: the page then
    /// reports it, the stream endpoint is unaffected.
    pub fn load(vendor: Option<&Path>) -> Result<WebFiles, ServeError> {
        let mut files = HashMap::new();
        let mut put = |k: &str, mime: &'static str, body: Vec<u8>| {
            files.insert(k.to_string(), (mime, body));
        };
        put(
            "/",
            "text/html; charset=utf-8",
            INDEX_HTML.as_bytes().to_vec(),
        );
        put("/client.js", JS, CLIENT_JS.as_bytes().to_vec());
        put("/capture-worklet.js", JS, WORKLET_JS.as_bytes().to_vec());
        let avatar = crate::viewer::Avatar::default_path();
        match crate::viewer::Avatar::load(&avatar)
            .map_err(|e| e.to_string())
            .and_then(|a| crate::gltf::head_glb(&a).map_err(|e| e.to_string()))
        {
            Ok(glb) => put("/head.glb", "model/gltf-binary", glb),
            Err(e) => log::warn!("serve: no /head.glb ({}): {e}", avatar.display()),
        }
        let dir = vendor.map(Path::to_path_buf).or_else(default_three_dir);
        match &dir {
            Some(dir) => {
                for f in THREE_FILES {
                    let path = dir.join(f);
                    let body = crate::safe_io::read_regular(&path, MAX_VENDOR_FILE).map_err(|e| {
                        ServeError::Invalid(format!("cannot read {}: {e}", path.display()))
                    })?;
                    put(&format!("/vendor/three/{f}"), JS, body);
                }
            }
            None => log::warn!(
                "serve: no three.js (run scripts/setup.d/gltf.sh or pass --web-vendor): the page at / cannot draw"
            ),
        }
        Ok(WebFiles { files })
    }

    /// The content type and body served at `path`.
    pub fn get(&self, path: &str) -> Option<(&'static str, &[u8])> {
        let key = if path == "/index.html" { "/" } else { path };
        self.files.get(key).map(|(m, b)| (*m, b.as_slice()))
    }
}

/// `tools/gltf-check/node_modules/three` under the working directory or this crate's source directory.
fn default_three_dir() -> Option<PathBuf> {
    let rel = Path::new("tools/gltf-check/node_modules/three");
    [
        rel.to_path_buf(),
        Path::new(env!("CARGO_MANIFEST_DIR")).join(rel),
    ]
    .into_iter()
    .find(|p| p.join(THREE_FILES[0]).is_file())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn serves_the_fixed_table_only() {
        let w = WebFiles::load(None).unwrap();
        assert!(w.get("/").is_some());
        assert!(w.get("/index.html").is_some());
        assert!(w.get("/client.js").is_some());
        assert_eq!(
            w.get("/head.glb").map(|(m, _)| m),
            Some("model/gltf-binary")
        );
        assert!(w.get("/../Cargo.toml").is_none());
        assert!(w.get("/vendor/three/package.json").is_none());
        let bad = WebFiles::load(Some(Path::new("/nonexistent")));
        assert!(bad.is_err());
    }
}
