//! The 52 ARKit blendshape names in the project's canonical order (Apple ARKit and LiveLink Face CSV order).
//!
//! The toolkit (`training/adamesh_train/arkit.py`) uses the same order; a test checks both agree.

/// Number of ARKit blendshapes.
pub const COUNT: usize = 52;

/// ARKit blendshape names, lowerCamelCase as ARKit spells them.
pub const NAMES: [&str; COUNT] = [
    "eyeBlinkLeft",
    "eyeLookDownLeft",
    "eyeLookInLeft",
    "eyeLookOutLeft",
    "eyeLookUpLeft",
    "eyeSquintLeft",
    "eyeWideLeft",
    "eyeBlinkRight",
    "eyeLookDownRight",
    "eyeLookInRight",
    "eyeLookOutRight",
    "eyeLookUpRight",
    "eyeSquintRight",
    "eyeWideRight",
    "jawForward",
    "jawRight",
    "jawLeft",
    "jawOpen",
    "mouthClose",
    "mouthFunnel",
    "mouthPucker",
    "mouthRight",
    "mouthLeft",
    "mouthSmileLeft",
    "mouthSmileRight",
    "mouthFrownLeft",
    "mouthFrownRight",
    "mouthDimpleLeft",
    "mouthDimpleRight",
    "mouthStretchLeft",
    "mouthStretchRight",
    "mouthRollLower",
    "mouthRollUpper",
    "mouthShrugLower",
    "mouthShrugUpper",
    "mouthPressLeft",
    "mouthPressRight",
    "mouthLowerDownLeft",
    "mouthLowerDownRight",
    "mouthUpperUpLeft",
    "mouthUpperUpRight",
    "browDownLeft",
    "browDownRight",
    "browInnerUp",
    "browOuterUpLeft",
    "browOuterUpRight",
    "cheekPuff",
    "cheekSquintLeft",
    "cheekSquintRight",
    "noseSneerLeft",
    "noseSneerRight",
    "tongueOut",
];

/// Index of a blendshape by its ARKit name (case-insensitive, so LiveLink's `JawOpen` matches `jawOpen`).
pub fn index_of(name: &str) -> Option<usize> {
    NAMES.iter().position(|n| n.eq_ignore_ascii_case(name))
}

/// The name in LiveLink Face CSV spelling (UpperCamelCase): `jawOpen` -> `JawOpen`.
pub fn livelink_name(index: usize) -> Option<String> {
    let name = NAMES.get(index)?;
    let mut chars = name.chars();
    let first = chars.next()?;
    Some(first.to_ascii_uppercase().to_string() + chars.as_str())
}

/// Commonly used indices.
pub mod idx {
    pub const EYE_BLINK_LEFT: usize = 0;
    pub const EYE_BLINK_RIGHT: usize = 7;
    pub const JAW_OPEN: usize = 17;
    pub const MOUTH_CLOSE: usize = 18;
    pub const MOUTH_FUNNEL: usize = 19;
    pub const MOUTH_PUCKER: usize = 20;
    pub const MOUTH_SMILE_LEFT: usize = 23;
    pub const MOUTH_SMILE_RIGHT: usize = 24;
    pub const TONGUE_OUT: usize = 51;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_unique_and_indexed() {
        for (i, n) in NAMES.iter().enumerate() {
            assert_eq!(index_of(n), Some(i));
        }
        assert_eq!(index_of("JawOpen"), Some(idx::JAW_OPEN));
        assert_eq!(index_of("mouthClose"), Some(idx::MOUTH_CLOSE));
        assert_eq!(index_of("tongueOut"), Some(idx::TONGUE_OUT));
        assert_eq!(index_of("eyeBlinkRight"), Some(idx::EYE_BLINK_RIGHT));
        assert_eq!(index_of("mouthSmileRight"), Some(idx::MOUTH_SMILE_RIGHT));
        assert_eq!(index_of("nope"), None);
    }

    #[test]
    fn livelink_spelling() {
        assert_eq!(livelink_name(idx::JAW_OPEN).as_deref(), Some("JawOpen"));
        assert_eq!(livelink_name(0).as_deref(), Some("EyeBlinkLeft"));
        assert_eq!(livelink_name(52), None);
    }

    #[test]
    fn same_order_as_toolkit() {
        let py = include_str!("../training/adamesh_train/arkit.py");
        let quoted: Vec<&str> = py
            .split('"')
            .skip(1)
            .step_by(2)
            .filter(|s| index_of(s).is_some() && !s.is_empty())
            .collect();
        assert_eq!(
            quoted.len(),
            COUNT,
            "toolkit lists {} ARKit names",
            quoted.len()
        );
        for (i, n) in quoted.iter().enumerate() {
            assert_eq!(*n, NAMES[i], "order differs at {i}");
        }
    }
}
