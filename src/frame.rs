//! The animation frame that flows from the inference worker to the scheduler and the sinks.

use crate::arkit;
use glam::{EulerRot, Quat};

/// The model frame rate: every pipeline frame covers 1 / `FPS` s of audio (the display rate is
/// `scheduler.fps`, interpolated from these).
pub const FPS: f64 = 25.0;

/// Head rotation as Euler angles in degrees (pitch about X, yaw about Y, roll about Z).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct HeadPose {
    pub pitch: f32,
    pub yaw: f32,
    pub roll: f32,
}

impl HeadPose {
    pub fn to_quat(self) -> Quat {
        Quat::from_euler(
            EulerRot::YXZ,
            self.yaw.to_radians(),
            self.pitch.to_radians(),
            self.roll.to_radians(),
        )
    }

    pub fn from_quat(q: Quat) -> Self {
        let (yaw, pitch, roll) = q.to_euler(EulerRot::YXZ);
        Self {
            pitch: pitch.to_degrees(),
            yaw: yaw.to_degrees(),
            roll: roll.to_degrees(),
        }
    }
}

/// One 25 fps animation frame: the 52 ARKit weights in [0, 1] and the head pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FaceState {
    pub weights: [f32; arkit::COUNT],
    pub head: HeadPose,
}

impl Default for FaceState {
    fn default() -> Self {
        Self::NEUTRAL
    }
}

impl FaceState {
    pub const NEUTRAL: FaceState = FaceState {
        weights: [0.0; arkit::COUNT],
        head: HeadPose {
            pitch: 0.0,
            yaw: 0.0,
            roll: 0.0,
        },
    };

    /// Interpolates: weights linearly, head rotation by quaternion slerp. `t` in [0, 1].
    pub fn interpolate(&self, other: &FaceState, t: f32) -> FaceState {
        let t = t.clamp(0.0, 1.0);
        let mut weights = [0.0; arkit::COUNT];
        for (w, (a, b)) in weights
            .iter_mut()
            .zip(self.weights.iter().zip(other.weights.iter()))
        {
            *w = a + (b - a) * t;
        }
        let q = self.head.to_quat().slerp(other.head.to_quat(), t);
        FaceState {
            weights,
            head: HeadPose::from_quat(q),
        }
    }

    /// Replaces non-finite values by neutral and clamps weights to [0, 1].
    pub fn sanitized(mut self) -> FaceState {
        for w in self.weights.iter_mut() {
            *w = if w.is_finite() {
                w.clamp(0.0, 1.0)
            } else {
                0.0
            };
        }
        for a in [
            &mut self.head.pitch,
            &mut self.head.yaw,
            &mut self.head.roll,
        ] {
            if !a.is_finite() {
                *a = 0.0;
            }
        }
        self
    }
}

/// A frame produced by the inference worker.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AnimationFrame {
    /// Frame number since the stream started (frame `n` covers audio time `n / fps`).
    pub index: u64,
    /// Clock time (seconds) at which the audio at this frame's time stamp (`index / FPS` s into the stream) was
    /// captured. Latency is measured from here (it includes the lookahead); the scheduler shows the frame at
    /// `audio_time + playout_delay`.
    pub audio_time: f64,
    /// Audio-clock capture time (seconds since the clock's origin) of the newest sample this frame depends on.
    pub capture_time: f64,
    /// Time (same clock) the worker finished computing this frame.
    pub ready_time: f64,
    pub face: FaceState,
}

/// A frame as played out by the scheduler or written by an offline render.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OutputFrame {
    /// Output frame number.
    pub index: u64,
    /// Stream time of this frame in seconds (`index / fps`).
    pub time: f64,
    pub face: FaceState,
    /// Latency from capture of the audio this frame shows to its emission, seconds; None when held.
    pub latency: Option<f64>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quat_round_trip() {
        let p = HeadPose {
            pitch: 10.0,
            yaw: -25.0,
            roll: 5.0,
        };
        let back = HeadPose::from_quat(p.to_quat());
        assert!((back.pitch - p.pitch).abs() < 1e-3);
        assert!((back.yaw - p.yaw).abs() < 1e-3);
        assert!((back.roll - p.roll).abs() < 1e-3);
    }

    #[test]
    fn interpolate_midpoint() {
        let mut a = FaceState::NEUTRAL;
        let mut b = FaceState::NEUTRAL;
        a.weights[arkit::idx::JAW_OPEN] = 0.2;
        b.weights[arkit::idx::JAW_OPEN] = 0.6;
        b.head.yaw = 20.0;
        let m = a.interpolate(&b, 0.5);
        assert!((m.weights[arkit::idx::JAW_OPEN] - 0.4).abs() < 1e-6);
        assert!((m.head.yaw - 10.0).abs() < 1e-3);
    }

    #[test]
    fn sanitize_removes_nan() {
        let mut a = FaceState::NEUTRAL;
        a.weights[0] = f32::NAN;
        a.weights[1] = 3.0;
        a.head.yaw = f32::INFINITY;
        let s = a.sanitized();
        assert_eq!(s.weights[0], 0.0);
        assert_eq!(s.weights[1], 1.0);
        assert_eq!(s.head.yaw, 0.0);
    }
}
