//! A take's animation: the 52 morph weights of the face node and the head joint's rotation, one LINEAR
//! keyframe per frame (times in seconds), with a last keyframe at the end of the audio so that the animation
//! lasts as long as the take.

use super::glb::{BufferBuilder, Elem};
use super::head::HeadNodes;
use crate::arkit;
use crate::frame::FaceState;
use gltf_json as json;
use json::animation::{Interpolation, Property};
use json::validation::Checked;
use json::Index;

/// The frames of a take.
#[derive(Debug, Clone, Copy)]
pub struct Take<'a> {
    /// One face per frame, frame `i` at `i / fps` seconds.
    pub faces: &'a [FaceState],
    pub fps: f64,
    /// Seconds of audio the take covers (at least the last frame's time).
    pub duration: f64,
}

impl Take<'_> {
    /// Keyframe times: one per face, and `duration` when it is later than the last face.
    pub fn times(&self) -> Vec<f32> {
        let mut t: Vec<f32> = (0..self.faces.len())
            .map(|i| (i as f64 / self.fps) as f32)
            .collect();
        let end = self.duration as f32;
        if t.last().is_some_and(|&last| end > last + 1e-4) {
            t.push(end);
        }
        t
    }
}

/// Adds the animation "take" (weights of `nodes.face`, rotation of `nodes.head`) to `root`. `take.faces` must
/// not be empty.
pub fn add_take(root: &mut json::Root, buf: &mut BufferBuilder, nodes: &HeadNodes, take: &Take) {
    let times = take.times();
    let faces: Vec<FaceState> = (0..times.len())
        .map(|i| take.faces[i.min(take.faces.len() - 1)].sanitized())
        .collect();
    let input = buf.floats(root, &times, Elem::Scalar, None, Some("take times"));
    let weights: Vec<f32> = faces.iter().flat_map(|f| f.weights).collect();
    let weights = buf.floats(root, &weights, Elem::Scalar, None, Some("take weights"));
    let mut rotations: Vec<[f32; 4]> = Vec::with_capacity(faces.len());
    for f in &faces {
        let mut q = f.head.to_quat().normalize();
        // Keep neighbours in one hemisphere (q and -q are the same rotation), so that no step goes the long way.
        if rotations
            .last()
            .is_some_and(|p| glam::Quat::from_array(*p).dot(q) < 0.0)
        {
            q = -q;
        }
        rotations.push(q.to_array());
    }
    let flat: Vec<f32> = rotations.into_iter().flatten().collect();
    let rotations = buf.floats(root, &flat, Elem::Vec4, None, Some("take head rotation"));
    let sampler = |output| json::animation::Sampler {
        extensions: None,
        extras: None,
        input,
        interpolation: Checked::Valid(Interpolation::Linear),
        output,
    };
    let channel = |i: u32, node, path| json::animation::Channel {
        sampler: Index::new(i),
        target: json::animation::Target {
            extensions: None,
            extras: None,
            node,
            path: Checked::Valid(path),
        },
        extensions: None,
        extras: None,
    };
    root.push(json::Animation {
        extensions: None,
        extras: super::head::raw(&serde_json::json!({
            "fps": take.fps,
            "frames": take.faces.len(),
            "targets": arkit::COUNT,
        })),
        channels: vec![
            channel(0, nodes.face, Property::MorphTargetWeights),
            channel(1, nodes.head, Property::Rotation),
        ],
        name: Some("take".into()),
        samplers: vec![sampler(weights), sampler(rotations)],
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn times_cover_the_audio() {
        let faces = vec![FaceState::NEUTRAL; 3];
        let t = Take {
            faces: &faces,
            fps: 25.0,
            duration: 0.1,
        };
        assert_eq!(t.times(), vec![0.0, 0.04, 0.08, 0.1]);
        let t = Take {
            duration: 0.08,
            ..t
        };
        assert_eq!(t.times(), vec![0.0, 0.04, 0.08]);
    }
}
