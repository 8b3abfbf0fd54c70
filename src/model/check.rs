//! `adamesh models` / `adamesh doctor`: verifies every file of a model bundle (size and sha256 from the manifest,
//! then its contract or its content) and that the models fit together. Returns one line per file, for printing.

use super::manifest::{self, Manifest, MANIFEST_FILE};
use super::{OnnxModel, Role};
use crate::audio::MODEL_RATE;
use crate::error::{Error, ModelError};
use crate::pipeline::Models;
use std::path::Path;

/// Checks the bundle in `dir`; the first problem is an error naming its file.
pub fn check_bundle(dir: &Path) -> Result<Vec<String>, Error> {
    let m = Manifest::load(dir)?;
    if m.models.is_empty() {
        return Err(ModelError::Missing {
            dir: dir.to_path_buf(),
            reason: format!("{MANIFEST_FILE} lists no models"),
        }
        .into());
    }
    let mut lines = Vec::new();
    for e in &m.models {
        let path = m.dir.join(&e.file);
        manifest::verify_file(&path, e.bytes, &e.sha256)?;
        let what = match e.role {
            Role::Profile => format!("profile {}", crate::profile::Profile::read(&path)?.name()),
            Role::PoseStyles => {
                let d = crate::pose::StyleDb::load(&path)?;
                format!(
                    "{} pose styles, latent width {}, embedding width {}",
                    d.len(),
                    d.dz,
                    d.style_dim
                )
            }
            role if !role.is_onnx() => {
                let (k, d, _) = crate::pose::style::read_npy_f32_2d(&path)?;
                format!("{k} centroids of width {d}")
            }
            role => {
                let model = OnnxModel::load(&path, Some(role), 1)?;
                let i = &model.info;
                format!(
                    "version {}, {} Hz frames, feature_dim {}, context {}, lookahead {}",
                    i.version, i.frame_rate, i.feature_dim, i.context, i.lookahead
                )
            }
        };
        lines.push(format!(
            "{} {} ({} bytes, sha256 ok): {what}",
            e.role,
            path.display(),
            e.bytes
        ));
    }
    let loaded = Models::load(dir, 1)?;
    lines.push(format!(
        "models in {} fit together (16 kHz -> {MODEL_RATE} Hz input); encoder {}; pose adapter {}",
        dir.display(),
        if loaded.encoder_split.is_some() {
            "incremental (split graphs)"
        } else {
            "whole-window"
        },
        if loaded.pose.is_some() {
            "on"
        } else {
            "absent (still head)"
        }
    ));
    Ok(lines)
}
