//! CPU blendshape evaluation: neutral + sum of weighted sparse deltas, then vertex normals.

use super::avatar::Avatar;
use crate::arkit;
use glam::Vec3;

/// Weights below this are skipped.
const MIN_WEIGHT: f32 = 1e-4;

/// Evaluates an avatar's blendshapes into reusable buffers (no allocation after construction).
#[derive(Debug, Clone)]
pub struct Deformer {
    positions: Vec<Vec3>,
    normals: Vec<Vec3>,
    last: Option<[f32; arkit::COUNT]>,
}

impl Deformer {
    pub fn new(avatar: &Avatar) -> Deformer {
        Deformer {
            positions: avatar.positions.clone(),
            normals: avatar.normals.clone(),
            last: None,
        }
    }

    /// Deforms for `weights` (canonical ARKit order; non-finite weights count as 0). Returns whether the mesh
    /// changed since the previous call.
    pub fn apply(&mut self, avatar: &Avatar, weights: &[f32; arkit::COUNT]) -> bool {
        if self.last.as_ref() == Some(weights) {
            return false;
        }
        self.positions.copy_from_slice(&avatar.positions);
        let mut any = false;
        for (shape, &w) in avatar.shapes.iter().zip(weights.iter()) {
            if !w.is_finite() || w.abs() < MIN_WEIGHT {
                continue;
            }
            any = true;
            for (&v, &d) in shape.vertices.iter().zip(&shape.deltas) {
                self.positions[v as usize] += d * w;
            }
        }
        if any {
            compute_normals(avatar, &self.positions, &mut self.normals);
        } else {
            self.normals.copy_from_slice(&avatar.normals);
        }
        self.last = Some(*weights);
        true
    }

    pub fn positions(&self) -> &[Vec3] {
        &self.positions
    }

    pub fn normals(&self) -> &[Vec3] {
        &self.normals
    }
}

/// Area-weighted vertex normals from the triangles of the vertex's own part (the converter's rule).
pub fn compute_normals(avatar: &Avatar, positions: &[Vec3], normals: &mut [Vec3]) {
    normals.fill(Vec3::ZERO);
    for (t, &tp) in avatar.triangles.iter().zip(&avatar.triangle_part) {
        let [a, b, c] = t.map(|i| positions[i as usize]);
        let n = (b - a).cross(c - a);
        for &i in t {
            if avatar.vertex_part[i as usize] == tp {
                normals[i as usize] += n;
            }
        }
    }
    for n in normals.iter_mut() {
        *n = n.normalize_or(Vec3::Y);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn avatar() -> Avatar {
        Avatar::load(Avatar::default_path()).unwrap()
    }

    #[test]
    fn neutral_is_identity_and_normals_match_file() {
        let av = avatar();
        let mut d = Deformer::new(&av);
        assert!(d.apply(&av, &[0.0; arkit::COUNT]));
        assert_eq!(d.positions(), &av.positions[..]);
        let mut n = vec![Vec3::ZERO; av.vertex_count()];
        compute_normals(&av, &av.positions, &mut n);
        let worst = n
            .iter()
            .zip(&av.normals)
            .map(|(a, b)| a.dot(*b))
            .fold(1.0f32, f32::min);
        assert!(
            worst > 0.999,
            "runtime normals differ from the converter's: {worst}"
        );
    }

    #[test]
    fn jaw_open_is_linear_and_cached() {
        let av = avatar();
        let mut d = Deformer::new(&av);
        let mut w = [0.0; arkit::COUNT];
        w[arkit::idx::JAW_OPEN] = 0.5;
        assert!(d.apply(&av, &w));
        assert!(!d.apply(&av, &w), "same weights: no work");
        let shape = &av.shapes[arkit::idx::JAW_OPEN];
        for (&v, &delta) in shape.vertices.iter().zip(&shape.deltas).take(50) {
            let got = d.positions()[v as usize] - av.positions[v as usize];
            assert!((got - delta * 0.5).length() < 1e-4);
        }
    }
}
