//! Offline video output: rendered frames to a PNG sequence, or piped as raw RGBA into ffmpeg with the input
//! audio muxed in (when ffmpeg is installed).

use crate::frame::FaceState;
use crate::viewer::{Avatar, OffscreenRenderer, RenderOptions};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

#[derive(Debug, thiserror::Error)]
pub enum VideoError {
    #[error("rendering: {0}")]
    Render(#[from] crate::viewer::OffscreenError),
    #[error("avatar: {0}")]
    Avatar(#[from] crate::viewer::AvatarError),
    #[error("ffmpeg was not found on PATH: install it (apt-get install ffmpeg) or write PNG frames with --png-dir")]
    NoFfmpeg,
    #[error("ffmpeg: {0}")]
    Ffmpeg(String),
    #[error("cannot write {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

fn renderer(avatar: &Path, width: u32, height: u32) -> Result<OffscreenRenderer, VideoError> {
    let avatar = Avatar::load(avatar)?;
    Ok(OffscreenRenderer::new(
        avatar,
        width,
        height,
        RenderOptions::default(),
    )?)
}

/// Renders `faces` (25 fps) to `dir/frame_000000.png` ...; returns the number written.
pub fn write_png_sequence(
    avatar: &Path,
    faces: &[FaceState],
    dir: &Path,
    width: u32,
    height: u32,
) -> Result<usize, VideoError> {
    std::fs::create_dir_all(dir).map_err(|source| VideoError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let mut r = renderer(avatar, width, height)?;
    for (i, f) in faces.iter().enumerate() {
        r.render(f)?
            .write_png(dir.join(format!("frame_{i:06}.png")))?;
    }
    Ok(faces.len())
}

/// Renders `faces` (25 fps) into an H.264 video at `out` with `audio` muxed in, through ffmpeg.
pub fn write_video(
    avatar: &Path,
    faces: &[FaceState],
    audio: &Path,
    out: &Path,
    width: u32,
    height: u32,
) -> Result<(), VideoError> {
    let ffmpeg = which("ffmpeg").ok_or(VideoError::NoFfmpeg)?;
    let mut r = renderer(avatar, width, height)?;
    let size = format!("{width}x{height}");
    let mut child = Command::new(ffmpeg)
        .args([
            "-y",
            "-loglevel",
            "error",
            "-f",
            "rawvideo",
            "-pix_fmt",
            "rgba",
            "-s",
            &size,
            "-r",
            "25",
        ])
        .args(["-i", "-"])
        .arg("-i")
        .arg(audio)
        .args([
            "-map",
            "0:v",
            "-map",
            "1:a",
            "-c:v",
            "libx264",
            "-pix_fmt",
            "yuv420p",
            "-c:a",
            "aac",
            "-shortest",
        ])
        .arg(out)
        .stdin(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| VideoError::Ffmpeg(e.to_string()))?;
    {
        let stdin = child
            .stdin
            .as_mut()
            .ok_or_else(|| VideoError::Ffmpeg("no stdin".into()))?;
        for f in faces {
            let img = r.render(f)?;
            stdin
                .write_all(&img.pixels)
                .map_err(|e| VideoError::Ffmpeg(e.to_string()))?;
        }
    }
    let o = child
        .wait_with_output()
        .map_err(|e| VideoError::Ffmpeg(e.to_string()))?;
    if !o.status.success() {
        return Err(VideoError::Ffmpeg(
            String::from_utf8_lossy(&o.stderr).trim().to_string(),
        ));
    }
    Ok(())
}

fn which(name: &str) -> Option<PathBuf> {
    std::env::var_os("PATH")?
        .to_str()?
        .split(':')
        .map(|d| Path::new(d).join(name))
        .find(|p| p.is_file())
}
