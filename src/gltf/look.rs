//! The viewer's look (`shaders/avatar.wgsl`) as glTF metallic-roughness materials and a COLOR_0 vertex
//! colour: the per-part albedo, the lips blended into the skin by the lip weight, the iris painted on the
//! eyeballs and the mouth interior darkened with depth, all baked per vertex (the shader does it per pixel).

use crate::viewer::avatar::{Avatar, Material};
use glam::Vec3;

/// Linear RGB albedos from the shader's `surface_of`.
const SKIN: Vec3 = Vec3::new(0.53, 0.25, 0.155);
const LIPS: Vec3 = Vec3::new(0.36, 0.06, 0.06);
const SCLERA: Vec3 = Vec3::new(0.78, 0.74, 0.70);
const IRIS_IN: Vec3 = Vec3::new(0.16, 0.10, 0.05);
const IRIS_OUT: Vec3 = Vec3::new(0.05, 0.035, 0.02);
/// Depth behind the front of the lips over which the mouth interior darkens (the viewer's `MOUTH_DEPTH_MM`).
const MOUTH_DEPTH_MM: f32 = 30.0;

/// A material's glTF parameters.
#[derive(Debug, Clone, Copy)]
pub struct Look {
    pub name: &'static str,
    pub roughness: f32,
    pub double_sided: bool,
}

/// The glTF material of one of the viewer's materials (the colour comes from COLOR_0).
pub fn look(m: Material) -> Look {
    let (name, roughness) = match m {
        Material::Skin => ("skin", 0.6),
        Material::MouthCavity => ("mouth_cavity", 0.8),
        Material::EyeCavity => ("eye_cavity", 1.0),
        Material::Eye => ("eye", 0.15),
        Material::Eyelashes => ("eyelashes", 0.9),
        Material::Teeth => ("teeth", 0.4),
        Material::Tongue => ("tongue", 0.5),
    };
    Look {
        name,
        roughness,
        double_sided: m.two_sided(),
    }
}

/// Flat albedo of a material (the skin's is blended with the lips per vertex).
fn albedo(m: Material) -> Vec3 {
    match m {
        Material::Skin => SKIN,
        Material::MouthCavity => Vec3::new(0.30, 0.05, 0.05),
        Material::EyeCavity => Vec3::new(0.08, 0.03, 0.03) * 0.4,
        Material::Eye => SCLERA,
        Material::Eyelashes => Vec3::new(0.025, 0.016, 0.012),
        Material::Teeth => Vec3::new(0.74, 0.70, 0.60),
        Material::Tongue => Vec3::new(0.42, 0.10, 0.10),
    }
}

fn smoothstep(e0: f32, e1: f32, x: f32) -> f32 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// The shader's iris: `c` is the cosine between the eyeball direction and +z (where the eye looks at rest).
fn iris(c: f32) -> Vec3 {
    if c < 0.0 {
        return SCLERA * 0.6;
    }
    let r = (1.0 - c * c).max(0.0).sqrt();
    let (iris_r, pupil_r) = (0.40, 0.15);
    let t = ((r - pupil_r) / (iris_r - pupil_r)).clamp(0.0, 1.0);
    let iris = IRIS_IN.lerp(IRIS_OUT, t * t);
    let col = iris.lerp(SCLERA, smoothstep(iris_r - 0.02, iris_r + 0.02, r));
    Vec3::splat(0.005).lerp(col, smoothstep(pupil_r - 0.02, pupil_r + 0.02, r))
}

/// Linear RGB colour of every vertex.
pub fn vertex_colours(avatar: &Avatar) -> Vec<[f32; 3]> {
    let material = |i: usize| avatar.parts[avatar.vertex_part[i] as usize].material;
    // Centre of each eye part's bounds, for the iris.
    let mut eye_centre = vec![None; avatar.parts.len()];
    for (pi, part) in avatar.parts.iter().enumerate() {
        if part.material != Material::Eye {
            continue;
        }
        let (mut lo, mut hi) = (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY));
        for (p, &vp) in avatar.positions.iter().zip(&avatar.vertex_part) {
            if vp as usize == pi {
                lo = lo.min(*p);
                hi = hi.max(*p);
            }
        }
        eye_centre[pi] = lo.is_finite().then(|| 0.5 * (lo + hi));
    }
    let mouth_front_z = avatar
        .regions
        .get("lips")
        .filter(|r| !r.is_empty())
        .map(|r| {
            r.iter()
                .filter_map(|&i| avatar.positions.get(i as usize))
                .map(|p| p.z)
                .fold(f32::NEG_INFINITY, f32::max)
        })
        .or_else(|| avatar.bounds(Material::Skin).map(|(_, hi)| hi.z))
        .unwrap_or(0.0);
    (0..avatar.vertex_count())
        .map(|i| {
            let p = avatar.positions[i];
            let m = material(i);
            let c = match m {
                Material::Skin => SKIN.lerp(LIPS, smoothstep(0.1, 0.6, avatar.lip_weight[i])),
                Material::Eye => match eye_centre[avatar.vertex_part[i] as usize] {
                    Some(centre) => iris((p - centre).normalize_or(Vec3::Z).z),
                    None => SCLERA,
                },
                Material::MouthCavity | Material::Teeth | Material::Tongue => {
                    let t = ((mouth_front_z - p.z) / MOUTH_DEPTH_MM).clamp(0.0, 1.0);
                    albedo(m) * (1.0 + (0.08 - 1.0) * t.sqrt())
                }
                _ => albedo(m),
            };
            c.to_array()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn colours_are_in_range_and_lips_are_redder() {
        let av = Avatar::load(Avatar::default_path()).unwrap();
        let c = vertex_colours(&av);
        assert_eq!(c.len(), av.vertex_count());
        assert!(c.iter().flatten().all(|v| (0.0..=1.0).contains(v)));
        let lips = &av.regions["lips"];
        let red = |i: usize| c[i][0] / (c[i][1] + 1e-3);
        let lip_red = lips.iter().map(|&i| red(i as usize)).sum::<f32>() / lips.len() as f32;
        assert!(lip_red > SKIN.x / SKIN.y, "{lip_red}");
        // The iris is painted: the darkest eye vertex is far darker than the sclera (the eye mesh is too coarse
        // for a vertex inside the pupil).
        let darkest = (0..av.vertex_count())
            .filter(|&i| av.parts[av.vertex_part[i] as usize].material == Material::Eye)
            .map(|i| c[i][0])
            .fold(1.0f32, f32::min);
        assert!(darkest < SCLERA.x / 3.0, "{darkest}");
    }
}
