//! Headless rendering of a sequence of face states to numbered PNG files.

use super::avatar::Avatar;
use super::offscreen::{OffscreenError, OffscreenRenderer};
use super::render::RenderOptions;
use crate::frame::FaceState;
use std::path::{Path, PathBuf};

/// Renders `frames` at `width` x `height` into `dir/frame_000000.png`, ... (creating `dir`) with the default
/// look; returns the written paths in order.
pub fn render_png_sequence(
    avatar: &Avatar,
    frames: &[FaceState],
    dir: impl AsRef<Path>,
    width: u32,
    height: u32,
) -> Result<Vec<PathBuf>, OffscreenError> {
    render_png_sequence_with(avatar, frames, dir, width, height, RenderOptions::default())
}

/// [`render_png_sequence`] with explicit render options.
pub fn render_png_sequence_with(
    avatar: &Avatar,
    frames: &[FaceState],
    dir: impl AsRef<Path>,
    width: u32,
    height: u32,
    options: RenderOptions,
) -> Result<Vec<PathBuf>, OffscreenError> {
    let dir = dir.as_ref();
    std::fs::create_dir_all(dir).map_err(|source| OffscreenError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let mut r = OffscreenRenderer::new(avatar.clone(), width, height, options)?;
    let mut out = Vec::with_capacity(frames.len());
    for (i, face) in frames.iter().enumerate() {
        let path = dir.join(format!("frame_{i:06}.png"));
        r.render(face)?.write_png(&path)?;
        out.push(path);
    }
    Ok(out)
}
