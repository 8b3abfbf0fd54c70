//! Finds and loads the ONNX Runtime shared library (ort's `load-dynamic`), once per process.
//!
//! Search order: `ADAMESH_ORT_DYLIB`, `ORT_DYLIB_PATH`, the project-local `.deps/onnxruntime` (installed by
//! `scripts/setup-ort.sh`) next to the working directory, the executable or the source tree, then the system
//! library directories.

use crate::error::ModelError;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// The loaded environment and its library, or why loading failed: `None` = no candidate found, else the
/// library tried and the reason.
type Loaded = Result<(ort::environment::Environment, PathBuf), Option<(PathBuf, String)>>;

static ENV: OnceLock<Loaded> = OnceLock::new();

fn local_candidates(root: &Path) -> Vec<PathBuf> {
    let capi = root.join(".deps/onnxruntime/onnxruntime/capi");
    let mut libs: Vec<PathBuf> = std::fs::read_dir(&capi)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("libonnxruntime.so"))
        })
        .collect();
    libs.sort();
    libs.reverse();
    libs
}

/// Candidate library paths in search order (existing files only, except the explicit variables).
pub fn candidates() -> Vec<PathBuf> {
    let mut out = Vec::new();
    for var in ["ADAMESH_ORT_DYLIB", "ORT_DYLIB_PATH"] {
        if let Some(v) = std::env::var_os(var) {
            if !v.is_empty() {
                out.push(PathBuf::from(v));
            }
        }
    }
    let mut roots: Vec<PathBuf> = Vec::new();
    if let Ok(cwd) = std::env::current_dir() {
        roots.extend(cwd.ancestors().map(Path::to_path_buf));
    }
    if let Ok(exe) = std::env::current_exe() {
        roots.extend(exe.ancestors().skip(1).map(Path::to_path_buf));
    }
    roots.push(PathBuf::from(env!("CARGO_MANIFEST_DIR")));
    for r in roots {
        for c in local_candidates(&r) {
            if !out.contains(&c) {
                out.push(c);
            }
        }
    }
    for dir in [
        "/usr/local/lib",
        "/usr/lib",
        "/usr/lib/x86_64-linux-gnu",
        "/usr/lib/aarch64-linux-gnu",
    ] {
        let p = Path::new(dir).join("libonnxruntime.so");
        if p.exists() {
            out.push(p);
        }
    }
    out
}

/// The process-wide ONNX Runtime environment, loading the library on first use.
pub fn environment() -> Result<&'static ort::environment::Environment, ModelError> {
    let r = ENV.get_or_init(|| {
        let cands = candidates();
        let Some(path) = cands.first().cloned() else {
            return Err(None);
        };
        if !path.exists() {
            return Err(Some((
                path,
                "does not exist (named by ADAMESH_ORT_DYLIB or ORT_DYLIB_PATH)".into(),
            )));
        }
        let builder = ort::init_from(&path).map_err(|e| Some((path.clone(), e.to_string())))?;
        let env = builder
            .with_name("adamesh")
            .build()
            .map_err(|e| Some((path.clone(), e.to_string())))?;
        Ok((env, path))
    });
    match r {
        Ok((env, _)) => Ok(env),
        Err(None) => Err(ModelError::LibraryNotFound {
            tried: "ADAMESH_ORT_DYLIB, ORT_DYLIB_PATH, .deps/onnxruntime, /usr/lib, /usr/local/lib"
                .into(),
        }),
        Err(Some((path, reason))) => Err(ModelError::Library {
            path: path.clone(),
            reason: reason.clone(),
        }),
    }
}

/// The path of the loaded library, if loaded.
pub fn loaded_library() -> Option<&'static Path> {
    ENV.get()
        .and_then(|r| r.as_ref().ok())
        .map(|(_, p)| p.as_path())
}
