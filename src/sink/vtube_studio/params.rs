//! Our face (52 ARKit weights in [0, 1] and the head pose in degrees) as VTube Studio's default input
//! parameters, the ones its own face trackers (webcam, iPhone) feed and that a VTS model's parameter bindings
//! read by default. Every value is clamped to the parameter's range:
//!
//! | VTS parameter | range | from |
//! |---|---|---|
//! | `FaceAngleX` | -30..30 | head yaw (degrees; + turns the face towards the screen's right) |
//! | `FaceAngleY` | -30..30 | -pitch (+ looks up; our pitch is + down) |
//! | `FaceAngleZ` | -30..30 | -roll (+ tilts the top of the head towards the screen's right) |
//! | `MouthOpen` | 0..1 | `jawOpen - mouthClose` |
//! | `MouthSmile` | 0..1 | `0.5 + 0.5 * (smile - frown)`, left/right averaged (0.5 is a neutral mouth) |
//! | `MouthX` | -1..1 | `mouthLeft - mouthRight` (+ towards the screen's right) |
//! | `EyeOpenLeft`, `EyeOpenRight` | 0..1 | `1 - eyeBlink*` |
//! | `EyeLeftX`, `EyeRightX` | -1..1 | gaze towards the screen's right (`eyeLookOutLeft - eyeLookInLeft`, `eyeLookInRight - eyeLookOutRight`) |
//! | `EyeLeftY`, `EyeRightY` | -1..1 | `eyeLookUp* - eyeLookDown*` |
//! | `BrowLeftY`, `BrowRightY` | 0..1 | `0.5 + 0.5 * (browOuterUp* + browInnerUp) / 2 - 0.5 * browDown*` (0.5 is neutral) |
//! | `Brows` | 0..1 | the mean of `BrowLeftY` and `BrowRightY` |
//! | `CheekPuff` | 0..1 | `cheekPuff` |
//! | `TongueOut` | 0..1 | `tongueOut` |
//!
//! "Left" and "right" are the subject's, as in ARKit. The angle signs follow Live2D's standard parameters (the
//! screen's right is +); they have not been checked against a running VTube Studio here (none on these
//! machines), so a binding may need "invert" ticked in VTS.

use crate::arkit;
use crate::frame::FaceState;

/// One VTS input parameter: its id and the range VTS gives it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VtsParam {
    pub id: &'static str,
    pub min: f32,
    pub max: f32,
}

const fn p(id: &'static str, min: f32, max: f32) -> VtsParam {
    VtsParam { id, min, max }
}

/// Number of parameters sent per frame.
pub const COUNT: usize = 17;

/// The parameters, in the order [`map_face`] returns their values.
pub const PARAMS: [VtsParam; COUNT] = [
    p("FaceAngleX", -30.0, 30.0),
    p("FaceAngleY", -30.0, 30.0),
    p("FaceAngleZ", -30.0, 30.0),
    p("MouthOpen", 0.0, 1.0),
    p("MouthSmile", 0.0, 1.0),
    p("MouthX", -1.0, 1.0),
    p("EyeOpenLeft", 0.0, 1.0),
    p("EyeOpenRight", 0.0, 1.0),
    p("EyeLeftX", -1.0, 1.0),
    p("EyeLeftY", -1.0, 1.0),
    p("EyeRightX", -1.0, 1.0),
    p("EyeRightY", -1.0, 1.0),
    p("BrowLeftY", 0.0, 1.0),
    p("BrowRightY", 0.0, 1.0),
    p("Brows", 0.0, 1.0),
    p("CheekPuff", 0.0, 1.0),
    p("TongueOut", 0.0, 1.0),
];

/// The values of [`PARAMS`] for one face (each within its range; a non-finite input gives the neutral value).
pub fn map_face(face: &FaceState) -> [f32; COUNT] {
    let w = |name: &str| {
        arkit::index_of(name)
            .map(|i| face.weights[i])
            .filter(|v| v.is_finite())
            .map_or(0.0, |v| v.clamp(0.0, 1.0))
    };
    let angle = |deg: f32| if deg.is_finite() { deg } else { 0.0 };
    let h = face.head;
    let smile = 0.5 * (w("mouthSmileLeft") + w("mouthSmileRight"));
    let frown = 0.5 * (w("mouthFrownLeft") + w("mouthFrownRight"));
    let brow = |outer: &str, down: &str| 0.5 + 0.25 * (w(outer) + w("browInnerUp")) - 0.5 * w(down);
    let brow_l = brow("browOuterUpLeft", "browDownLeft");
    let brow_r = brow("browOuterUpRight", "browDownRight");
    let raw = [
        angle(h.yaw),
        -angle(h.pitch),
        -angle(h.roll),
        w("jawOpen") - w("mouthClose"),
        0.5 + 0.5 * (smile - frown),
        w("mouthLeft") - w("mouthRight"),
        1.0 - w("eyeBlinkLeft"),
        1.0 - w("eyeBlinkRight"),
        w("eyeLookOutLeft") - w("eyeLookInLeft"),
        w("eyeLookUpLeft") - w("eyeLookDownLeft"),
        w("eyeLookInRight") - w("eyeLookOutRight"),
        w("eyeLookUpRight") - w("eyeLookDownRight"),
        brow_l,
        brow_r,
        0.5 * (brow_l + brow_r),
        w("cheekPuff"),
        w("tongueOut"),
    ];
    let mut out = [0.0; COUNT];
    for ((o, v), prm) in out.iter_mut().zip(raw).zip(PARAMS.iter()) {
        *o = v.clamp(prm.min, prm.max);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::HeadPose;

    fn value(values: &[f32; COUNT], id: &str) -> f32 {
        let i = PARAMS.iter().position(|p| p.id == id).unwrap();
        values[i]
    }

    #[test]
    fn neutral_face_gives_neutral_parameters() {
        let v = map_face(&FaceState::NEUTRAL);
        assert_eq!(value(&v, "MouthOpen"), 0.0);
        assert_eq!(value(&v, "MouthSmile"), 0.5);
        assert_eq!(value(&v, "EyeOpenLeft"), 1.0);
        assert_eq!(value(&v, "BrowLeftY"), 0.5);
        assert_eq!(value(&v, "FaceAngleX"), 0.0);
    }

    #[test]
    fn weights_and_pose_map_with_their_signs_and_stay_in_range() {
        let mut f = FaceState::NEUTRAL;
        let set = |f: &mut FaceState, n: &str, v: f32| f.weights[arkit::index_of(n).unwrap()] = v;
        set(&mut f, "jawOpen", 0.8);
        set(&mut f, "mouthClose", 0.1);
        set(&mut f, "eyeBlinkRight", 1.0);
        set(&mut f, "mouthSmileLeft", 1.0);
        set(&mut f, "mouthSmileRight", 1.0);
        set(&mut f, "browDownLeft", 1.0);
        set(&mut f, "tongueOut", f32::NAN);
        f.head = HeadPose {
            pitch: 10.0,
            yaw: 50.0,
            roll: -5.0,
        };
        let v = map_face(&f);
        assert!((value(&v, "MouthOpen") - 0.7).abs() < 1e-6);
        assert_eq!(value(&v, "EyeOpenRight"), 0.0);
        assert_eq!(value(&v, "MouthSmile"), 1.0);
        assert_eq!(value(&v, "BrowLeftY"), 0.0);
        assert_eq!(value(&v, "TongueOut"), 0.0);
        assert_eq!(value(&v, "FaceAngleX"), 30.0, "clamped to VTS's range");
        assert_eq!(value(&v, "FaceAngleY"), -10.0);
        assert_eq!(value(&v, "FaceAngleZ"), 5.0);
        for (x, prm) in v.iter().zip(PARAMS.iter()) {
            assert!((prm.min..=prm.max).contains(x), "{} = {x}", prm.id);
        }
    }
}
