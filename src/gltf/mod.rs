//! glTF 2.0 export (`adamesh render --gltf take.glb`): the avatar head with its 52 ARKit morph targets and,
//! for a take, an animation of the morph weights and the head rotation, written as one binary `.glb` file.
//!
//! - [`head`]: the mesh, morph targets, materials and nodes ([`head_glb`] writes just the head, no animation).
//! - [`take`]: the animation of a rendered take ([`take_glb`]).
//! - [`look`]: the viewer's colours as materials and vertex colours.
//! - [`glb`]: the buffer, accessors and the GLB container.
//!
//! The document structure is `gltf-json`'s. Tests: `tests/gltf_take.rs` checks a take our binary wrote with
//! the Khronos glTF validator, Blender's importer and three.js in headless Chromium (`tools/gltf-check/`).

pub mod glb;
pub mod head;
pub mod look;
pub mod take;

pub use take::Take;

use crate::safe_io::{self, SafeIoError};
use crate::viewer::avatar::Avatar;
use gltf_json as json;
use std::path::{Path, PathBuf};

/// Why a glTF file could not be made.
#[derive(Debug, thiserror::Error)]
pub enum GltfError {
    #[error("cannot serialise the glTF document")]
    Json(#[from] json::Error),
    #[error("the GLB would be {0} bytes, more than a GLB can hold (4 GiB)")]
    TooLarge(usize),
    #[error("a take needs at least one frame")]
    NoFrames,
    #[error("the avatar has no triangles")]
    NoTriangles,
    #[error(transparent)]
    Io(#[from] SafeIoError),
}

/// Largest audio file copied beside a take.
pub const MAX_AUDIO_BYTES: u64 = 4 << 30;

fn document() -> json::Root {
    json::Root {
        asset: json::Asset {
            generator: Some(format!("adamesh {}", env!("CARGO_PKG_VERSION"))),
            version: "2.0".into(),
            copyright: None,
            extensions: None,
            extras: None,
            min_version: None,
        },
        ..Default::default()
    }
}

fn finish(mut root: json::Root, buf: glb::BufferBuilder) -> Result<Vec<u8>, GltfError> {
    if !buf.bin.is_empty() {
        root.push(json::Buffer {
            byte_length: json::validation::USize64::from(buf.bin.len()),
            name: None,
            uri: None,
            extensions: None,
            extras: None,
        });
    }
    let text = root.to_vec()?;
    let out = glb::container(&text, &buf.bin);
    if u32::try_from(out.len()).is_err() {
        return Err(GltfError::TooLarge(out.len()));
    }
    Ok(out)
}

/// The avatar head alone (mesh, 52 named morph targets, materials, neck and head joints; no animation) as GLB bytes.
pub fn head_glb(avatar: &Avatar) -> Result<Vec<u8>, GltfError> {
    let mut root = document();
    let mut buf = glb::BufferBuilder::new();
    head::add_head(&mut root, &mut buf, avatar)?;
    finish(root, buf)
}

/// A take as GLB bytes: the head and the animation "take". `audio`, when given, is the file name of the take's
/// audio (recorded in the asset's `extras.audio`).
pub fn take_glb(avatar: &Avatar, take: &Take, audio: Option<&str>) -> Result<Vec<u8>, GltfError> {
    if take.faces.is_empty() {
        return Err(GltfError::NoFrames);
    }
    let mut root = document();
    root.asset.extras = head::raw(&serde_json::json!({
        "audio": audio,
        "fps": take.fps,
        "duration": take.duration,
    }));
    let mut buf = glb::BufferBuilder::new();
    let nodes = head::add_head(&mut root, &mut buf, avatar)?;
    take::add_take(&mut root, &mut buf, &nodes, take);
    finish(root, buf)
}

/// The audio file written beside a take: `take.glb` -> `take.wav`.
pub fn audio_path(glb: &Path) -> PathBuf {
    glb.with_extension("wav")
}

/// Writes a take to `path` (atomically) and copies the audio it was rendered from (`speech`, a WAV file)
/// beside it ([`audio_path`]), unless that is `speech` itself; the folder is created. Returns the audio's path.
pub fn write_take(
    avatar: &Avatar,
    take: &Take,
    path: &Path,
    speech: &Path,
) -> Result<PathBuf, GltfError> {
    let audio = audio_path(path);
    let name = audio.file_name().map(|n| n.to_string_lossy().into_owned());
    let bytes = take_glb(avatar, take, name.as_deref())?;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|source| SafeIoError::Write {
            path: dir.to_path_buf(),
            source,
        })?;
    }
    let same = match (std::fs::canonicalize(speech), std::fs::canonicalize(&audio)) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    };
    if !same {
        copy_atomic(speech, &audio)?;
    }
    safe_io::write_atomic(path, &bytes)?;
    Ok(audio)
}

/// Copies a regular file through [`safe_io::AtomicFile`], in constant memory.
fn copy_atomic(from: &Path, to: &Path) -> Result<(), SafeIoError> {
    let (mut src, _) = safe_io::open_regular(from, MAX_AUDIO_BYTES)?;
    let mut dst = safe_io::AtomicFile::create(to)?;
    std::io::copy(&mut src, dst.file()).map_err(|source| SafeIoError::Write {
        path: to.to_path_buf(),
        source,
    })?;
    dst.commit()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arkit;
    use crate::frame::FaceState;

    fn json_of(glb: &[u8]) -> serde_json::Value {
        let n = u32::from_le_bytes([glb[12], glb[13], glb[14], glb[15]]) as usize;
        serde_json::from_slice(&glb[20..20 + n]).unwrap()
    }

    #[test]
    fn head_has_52_named_targets_and_no_animation() {
        let av = Avatar::load(Avatar::default_path()).unwrap();
        let g = head_glb(&av).unwrap();
        assert_eq!(g.len() % 4, 0);
        let j = json_of(&g);
        let names = j["meshes"][0]["extras"]["targetNames"].as_array().unwrap();
        assert_eq!(names.len(), arkit::COUNT);
        assert_eq!(names[arkit::idx::JAW_OPEN], "jawOpen");
        for p in j["meshes"][0]["primitives"].as_array().unwrap() {
            assert_eq!(p["targets"].as_array().unwrap().len(), arkit::COUNT);
        }
        assert!(j.get("animations").is_none());
        // Skinned to the neck and head joints, the neck a root node at the pivot (metres).
        let skin = &j["skins"][0];
        assert_eq!(skin["joints"].as_array().unwrap().len(), 2);
        let neck = &j["nodes"][skin["joints"][0].as_u64().unwrap() as usize];
        assert_eq!(neck["name"], "neck");
        let y = neck["translation"][1].as_f64().unwrap();
        assert!((y - f64::from(av.pivot.y) * 1e-3).abs() < 1e-6);
        // Metres: the head is a few tens of centimetres tall.
        let pos = &j["accessors"][0];
        let h = pos["max"][1].as_f64().unwrap() - pos["min"][1].as_f64().unwrap();
        assert!((0.1..0.5).contains(&h), "{h}");
    }

    #[test]
    fn take_animates_weights_and_rotation() {
        let av = Avatar::load(Avatar::default_path()).unwrap();
        let mut faces = vec![FaceState::NEUTRAL; 10];
        faces[5].weights[arkit::idx::JAW_OPEN] = 0.7;
        faces[5].head.yaw = 20.0;
        let take = Take {
            faces: &faces,
            fps: 25.0,
            duration: 0.41,
        };
        let j = json_of(&take_glb(&av, &take, Some("t.wav")).unwrap());
        assert_eq!(j["asset"]["extras"]["audio"], "t.wav");
        let a = &j["animations"][0];
        assert_eq!(a["channels"].as_array().unwrap().len(), 2);
        let input = &j["accessors"][a["samplers"][0]["input"].as_u64().unwrap() as usize];
        assert_eq!(input["count"], 11);
        assert!((input["max"][0].as_f64().unwrap() - 0.41).abs() < 1e-6);
        let w = &j["accessors"][a["samplers"][0]["output"].as_u64().unwrap() as usize];
        assert_eq!(w["count"], 11 * arkit::COUNT);
        assert!(matches!(
            take_glb(&av, &Take { faces: &[], ..take }, None),
            Err(GltfError::NoFrames)
        ));
        let mut bare = av.clone();
        bare.triangles.clear();
        assert!(matches!(head_glb(&bare), Err(GltfError::NoTriangles)));
    }
}
