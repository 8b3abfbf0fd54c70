//! Loader for the `.amav` avatar file written by `training/adamesh_train/avatar.py` (format documented there):
//! neutral head mesh in millimetres, 52 sparse ARKit blendshapes, per-vertex part, lip and head weights.

use crate::arkit;
use glam::Vec3;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// File magic.
pub const MAGIC: &[u8; 4] = b"AMAV";
/// The format version this build reads.
pub const VERSION: u32 = 1;
const HEADER_SIZE: usize = 64;

/// Why an avatar file could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum AvatarError {
    #[error("cannot read avatar file {path}")]
    Io {
        path: PathBuf,
        #[source]
        source: crate::safe_io::SafeIoError,
    },
    #[error("avatar {what} {index} is not finite (NaN or infinite)")]
    NonFinite { what: &'static str, index: usize },
    #[error("not an AMAV avatar file (bad magic)")]
    BadMagic,
    #[error("unsupported AMAV version {0} (this build reads version {VERSION})")]
    UnsupportedVersion(u32),
    #[error("avatar header says {header} bytes but the file has {actual}")]
    SizeMismatch { header: usize, actual: usize },
    #[error("avatar file truncated: {needed} bytes needed at offset {offset}, file has {len}")]
    Truncated {
        offset: usize,
        needed: usize,
        len: usize,
    },
    #[error("avatar file has {0} trailing bytes")]
    TrailingBytes(usize),
    #[error("name at offset {0} is not valid UTF-8")]
    BadName(usize),
    #[error("expected {expected} blendshapes, the file has {found}")]
    ShapeCount { expected: usize, found: usize },
    #[error("blendshape {index} is {found:?}, expected {expected:?} (canonical ARKit order)")]
    ShapeName {
        index: usize,
        found: String,
        expected: &'static str,
    },
    #[error("{what}: vertex index {index} out of range ({count} vertices)")]
    IndexOutOfRange {
        what: &'static str,
        index: u32,
        count: usize,
    },
    #[error("invalid avatar file: {0}")]
    Invalid(&'static str),
}

/// Largest avatar file read (the shipped head is well under 1 MB).
pub const MAX_AVATAR_BYTES: u64 = 256 << 20;

/// The materials the renderer knows; a part's material comes from its name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum Material {
    Skin = 0,
    MouthCavity = 1,
    EyeCavity = 2,
    Eye = 3,
    Eyelashes = 4,
    Teeth = 5,
    Tongue = 6,
}

impl Material {
    /// Material of a part by its file name; unknown parts are drawn as skin.
    pub fn from_part_name(name: &str) -> Material {
        match name {
            "mouth_cavity" => Material::MouthCavity,
            "eye_cavity" => Material::EyeCavity,
            "eye_left" | "eye_right" => Material::Eye,
            "eyelashes" => Material::Eyelashes,
            "teeth_upper" | "teeth_lower" => Material::Teeth,
            "tongue" => Material::Tongue,
            _ => Material::Skin,
        }
    }

    /// Whether the parts of this material are open sheets, drawn from both sides.
    pub fn two_sided(self) -> bool {
        matches!(
            self,
            Material::Eyelashes | Material::MouthCavity | Material::Teeth | Material::Tongue
        )
    }
}

/// A contiguous range of triangles sharing one part (and material).
#[derive(Debug, Clone, PartialEq)]
pub struct Part {
    pub name: String,
    pub first_triangle: u32,
    pub triangle_count: u32,
    pub material: Material,
}

/// One sparse blendshape: displaced vertices and their displacement in millimetres.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Shape {
    pub vertices: Vec<u32>,
    pub deltas: Vec<Vec3>,
}

/// A loaded avatar.
#[derive(Debug, Clone)]
pub struct Avatar {
    /// Neutral positions, millimetres (+y up, +z out of the face, +x the character's left).
    pub positions: Vec<Vec3>,
    /// Neutral unit normals.
    pub normals: Vec<Vec3>,
    /// Part index (into `parts`) of each vertex.
    pub vertex_part: Vec<u8>,
    /// Lip colour weight in [0, 1].
    pub lip_weight: Vec<f32>,
    /// Share of the head rotation in [0, 1] (0 at the bottom of the neck).
    pub head_weight: Vec<f32>,
    /// Counter-clockwise triangles, sorted by part.
    pub triangles: Vec<[u32; 3]>,
    /// Part index of each triangle.
    pub triangle_part: Vec<u8>,
    pub parts: Vec<Part>,
    /// The 52 ARKit blendshapes in canonical order.
    pub shapes: Vec<Shape>,
    /// Head rotation pivot, millimetres.
    pub pivot: Vec3,
    /// Named vertex sets (lips, eyes, ...), for metrics.
    pub regions: BTreeMap<String, Vec<u32>>,
}

impl Avatar {
    /// Reads an avatar file.
    pub fn load(path: impl AsRef<Path>) -> Result<Avatar, AvatarError> {
        let path = path.as_ref();
        let data = crate::safe_io::read_regular(path, MAX_AVATAR_BYTES).map_err(|source| {
            AvatarError::Io {
                path: path.to_path_buf(),
                source,
            }
        })?;
        Avatar::from_bytes(&data)
    }

    /// The avatar shipped with the project (`assets/avatar/head.amav`), looked up from `ADAMESH_AVATAR`, the
    /// working directory, or this crate's source directory.
    pub fn default_path() -> PathBuf {
        if let Some(p) = std::env::var_os("ADAMESH_AVATAR") {
            return PathBuf::from(p);
        }
        let rel = Path::new("assets/avatar/head.amav");
        if rel.exists() {
            return rel.to_path_buf();
        }
        Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)
    }

    /// Parses an avatar from the bytes of a `.amav` file.
    pub fn from_bytes(data: &[u8]) -> Result<Avatar, AvatarError> {
        let mut r = Reader { data, off: 0 };
        if data.len() < HEADER_SIZE {
            return Err(AvatarError::Truncated {
                offset: 0,
                needed: HEADER_SIZE,
                len: data.len(),
            });
        }
        if r.bytes(4)? != MAGIC {
            return Err(AvatarError::BadMagic);
        }
        let version = r.u32()?;
        if version != VERSION {
            return Err(AvatarError::UnsupportedVersion(version));
        }
        let nv = r.u32()? as usize;
        let nt = r.u32()? as usize;
        let ns = r.u32()? as usize;
        let nd = r.u32()? as usize;
        let np = r.u32()? as usize;
        let nr = r.u32()? as usize;
        let delta_scale = r.f32()?;
        let pivot = Vec3::new(r.f32()?, r.f32()?, r.f32()?);
        let file_size = r.u32()? as usize;
        if file_size != data.len() {
            return Err(AvatarError::SizeMismatch {
                header: file_size,
                actual: data.len(),
            });
        }
        if ns != arkit::COUNT {
            return Err(AvatarError::ShapeCount {
                expected: arkit::COUNT,
                found: ns,
            });
        }
        if np == 0 || np > 255 {
            return Err(AvatarError::Invalid("part count must be 1..=255"));
        }
        if !(delta_scale.is_finite() && delta_scale > 0.0) {
            return Err(AvatarError::Invalid("delta scale"));
        }
        r.off = HEADER_SIZE;

        for (index, expected) in arkit::NAMES.iter().enumerate() {
            let found = r.name()?;
            if !found.eq_ignore_ascii_case(expected) {
                return Err(AvatarError::ShapeName {
                    index,
                    found,
                    expected,
                });
            }
        }
        r.align();
        let mut parts = Vec::with_capacity(np);
        for _ in 0..np {
            let name = r.name()?;
            let first_triangle = r.u32()?;
            let triangle_count = r.u32()?;
            let material = Material::from_part_name(&name);
            parts.push(Part {
                name,
                first_triangle,
                triangle_count,
                material,
            });
        }
        r.align();

        let positions = r.vec3s(nv)?;
        let normals = r.vec3s(nv)?;
        // A NaN or infinite vertex renders as nothing (blank frames, no error): refuse it here.
        if let Some(i) = positions.iter().position(|p| !p.is_finite()) {
            return Err(AvatarError::NonFinite {
                what: "position",
                index: i,
            });
        }
        if let Some(i) = normals.iter().position(|n| !n.is_finite()) {
            return Err(AvatarError::NonFinite {
                what: "normal",
                index: i,
            });
        }
        let vertex_part = r.bytes(nv)?.to_vec();
        r.align();
        let lip_weight = r.unorm8s(nv)?;
        let head_weight = r.unorm8s(nv)?;
        let flat = r.u32s(nt * 3)?;
        let triangles: Vec<[u32; 3]> = flat.chunks_exact(3).map(|t| [t[0], t[1], t[2]]).collect();
        let offsets = r.u32s(ns + 1)?;
        let delta_vertex = r.u32s(nd)?;
        let delta_value = r.i16s(nd * 3)?;
        let mut regions = BTreeMap::new();
        for _ in 0..nr {
            let name = r.name()?;
            r.align();
            let count = r.u32()? as usize;
            let idx = r.u32s(count)?;
            check_indices("region", &idx, nv)?;
            regions.insert(name, idx);
        }
        if r.off != data.len() {
            return Err(AvatarError::TrailingBytes(data.len() - r.off));
        }

        check_indices("triangle", &flat, nv)?;
        check_indices("blendshape delta", &delta_vertex, nv)?;
        if vertex_part.iter().any(|&p| p as usize >= np) {
            return Err(AvatarError::Invalid("vertex part id out of range"));
        }
        let mut triangle_part = vec![0u8; nt];
        let mut end = 0usize;
        for (pi, p) in parts.iter().enumerate() {
            let (a, n) = (p.first_triangle as usize, p.triangle_count as usize);
            if n > 0 && a != end {
                return Err(AvatarError::Invalid(
                    "part triangle ranges are not contiguous",
                ));
            }
            end += n;
            if end > nt {
                return Err(AvatarError::Invalid("part triangle range past the end"));
            }
            if n > 0 {
                triangle_part[a..a + n].fill(pi as u8);
            }
        }
        if end != nt {
            return Err(AvatarError::Invalid("parts do not cover all triangles"));
        }
        if offsets.first() != Some(&0)
            || offsets.last().map(|&o| o as usize) != Some(nd)
            || offsets.windows(2).any(|w| w[1] < w[0])
        {
            return Err(AvatarError::Invalid("blendshape offsets"));
        }
        let shapes = offsets
            .windows(2)
            .map(|w| {
                let (a, b) = (w[0] as usize, w[1] as usize);
                Shape {
                    vertices: delta_vertex[a..b].to_vec(),
                    deltas: delta_value[a * 3..b * 3]
                        .chunks_exact(3)
                        .map(|d| Vec3::new(d[0] as f32, d[1] as f32, d[2] as f32) * delta_scale)
                        .collect(),
                }
            })
            .collect();

        Ok(Avatar {
            positions,
            normals,
            vertex_part,
            lip_weight,
            head_weight,
            triangles,
            triangle_part,
            parts,
            shapes,
            pivot,
            regions,
        })
    }

    pub fn vertex_count(&self) -> usize {
        self.positions.len()
    }

    /// Indices of the parts whose material is `m`.
    pub fn parts_with(&self, m: Material) -> impl Iterator<Item = &Part> {
        self.parts.iter().filter(move |p| p.material == m)
    }

    /// Axis-aligned bounds of the vertices of the parts with material `m` (neutral pose).
    pub fn bounds(&self, m: Material) -> Option<(Vec3, Vec3)> {
        let mut lo = Vec3::splat(f32::INFINITY);
        let mut hi = Vec3::splat(f32::NEG_INFINITY);
        let mut any = false;
        for (p, &part) in self.positions.iter().zip(&self.vertex_part) {
            if self.parts[part as usize].material == m {
                lo = lo.min(*p);
                hi = hi.max(*p);
                any = true;
            }
        }
        any.then_some((lo, hi))
    }
}

fn check_indices(what: &'static str, idx: &[u32], count: usize) -> Result<(), AvatarError> {
    match idx.iter().find(|&&i| i as usize >= count) {
        Some(&index) => Err(AvatarError::IndexOutOfRange { what, index, count }),
        None => Ok(()),
    }
}

/// Bounds-checked little-endian cursor; every array section is padded to 4 bytes.
struct Reader<'a> {
    data: &'a [u8],
    off: usize,
}

impl<'a> Reader<'a> {
    fn bytes(&mut self, n: usize) -> Result<&'a [u8], AvatarError> {
        let end = self.off.checked_add(n).filter(|&e| e <= self.data.len());
        let Some(end) = end else {
            return Err(AvatarError::Truncated {
                offset: self.off,
                needed: n,
                len: self.data.len(),
            });
        };
        let s = &self.data[self.off..end];
        self.off = end;
        Ok(s)
    }

    fn align(&mut self) {
        self.off = (self.off + 3) & !3;
    }

    fn array<const N: usize>(&mut self) -> Result<[u8; N], AvatarError> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.bytes(N)?);
        Ok(a)
    }

    fn u32(&mut self) -> Result<u32, AvatarError> {
        Ok(u32::from_le_bytes(self.array()?))
    }

    fn f32(&mut self) -> Result<f32, AvatarError> {
        Ok(f32::from_le_bytes(self.array()?))
    }

    fn name(&mut self) -> Result<String, AvatarError> {
        let at = self.off;
        let n = self.bytes(1)?[0] as usize;
        let b = self.bytes(n)?;
        String::from_utf8(b.to_vec()).map_err(|_| AvatarError::BadName(at))
    }

    fn sized(&mut self, count: usize, elem: usize) -> Result<&'a [u8], AvatarError> {
        let n = count
            .checked_mul(elem)
            .ok_or(AvatarError::Invalid("count overflow"))?;
        let b = self.bytes(n)?;
        self.align();
        Ok(b)
    }

    fn u32s(&mut self, count: usize) -> Result<Vec<u32>, AvatarError> {
        let b = self.sized(count, 4)?;
        Ok(b.chunks_exact(4)
            .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect())
    }

    fn i16s(&mut self, count: usize) -> Result<Vec<i16>, AvatarError> {
        let b = self.sized(count, 2)?;
        Ok(b.chunks_exact(2)
            .map(|c| i16::from_le_bytes([c[0], c[1]]))
            .collect())
    }

    fn vec3s(&mut self, count: usize) -> Result<Vec<Vec3>, AvatarError> {
        let b = self.sized(count, 12)?;
        Ok(b.chunks_exact(12)
            .map(|c| {
                let f = |i: usize| f32::from_le_bytes([c[i], c[i + 1], c[i + 2], c[i + 3]]);
                Vec3::new(f(0), f(4), f(8))
            })
            .collect())
    }

    fn unorm8s(&mut self, count: usize) -> Result<Vec<f32>, AvatarError> {
        let b = self.sized(count, 1)?;
        Ok(b.iter().map(|&v| v as f32 / 255.0).collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shipped() -> Vec<u8> {
        std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/avatar/head.amav"))
            .expect("assets/avatar/head.amav")
    }

    #[test]
    fn a_nan_vertex_is_an_error_not_a_blank_frame() {
        let mut data = shipped();
        let av = Avatar::from_bytes(&data).unwrap();
        let p = av.positions[7];
        let pattern: Vec<u8> = [p.x, p.y, p.z]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let at = data
            .windows(12)
            .position(|w| w == pattern.as_slice())
            .unwrap();
        data[at..at + 4].copy_from_slice(&f32::NAN.to_le_bytes());
        let e = Avatar::from_bytes(&data).unwrap_err();
        assert!(
            matches!(
                e,
                AvatarError::NonFinite {
                    what: "position",
                    index: 7
                }
            ),
            "{e}"
        );
    }

    #[test]
    fn loads_shipped_avatar() {
        let av = Avatar::from_bytes(&shipped()).unwrap();
        assert!(av.vertex_count() > 3000);
        assert_eq!(av.shapes.len(), arkit::COUNT);
        assert!(av.shapes.iter().all(|s| !s.vertices.is_empty()));
        assert!(av.regions.get("lips").is_some_and(|r| !r.is_empty()));
        assert!(av.parts_with(Material::Eye).count() == 2);
        let jaw = &av.shapes[arkit::idx::JAW_OPEN];
        let min_dy = jaw.deltas.iter().map(|d| d.y).fold(0.0f32, f32::min);
        assert!(
            min_dy < -20.0,
            "jawOpen should move the chin down by centimetres: {min_dy}"
        );
    }

    #[test]
    fn rejects_bad_files() {
        let data = shipped();
        let mut bad = data.clone();
        bad[0] = b'X';
        assert!(matches!(
            Avatar::from_bytes(&bad),
            Err(AvatarError::BadMagic)
        ));
        let mut bad = data.clone();
        bad[4] = 9;
        assert!(matches!(
            Avatar::from_bytes(&bad),
            Err(AvatarError::UnsupportedVersion(9))
        ));
        assert!(matches!(
            Avatar::from_bytes(&data[..data.len() - 4]),
            Err(AvatarError::SizeMismatch { .. })
        ));
        assert!(matches!(
            Avatar::from_bytes(&data[..10]),
            Err(AvatarError::Truncated { .. })
        ));
        // A corrupt triangle index (the first triangle's first index is after positions, normals, ...).
        let av = Avatar::from_bytes(&data).unwrap();
        let nv = av.vertex_count();
        let names: usize = arkit::NAMES.iter().map(|n| 1 + n.len()).sum();
        let parts: usize = av.parts.iter().map(|p| 9 + p.name.len()).sum();
        let tri_off = HEADER_SIZE + align4(names) + align4(parts) + 24 * nv + 3 * align4(nv);
        let mut bad = data.clone();
        bad[tri_off..tri_off + 4].copy_from_slice(&(nv as u32 + 7).to_le_bytes());
        assert!(matches!(
            Avatar::from_bytes(&bad),
            Err(AvatarError::IndexOutOfRange {
                what: "triangle",
                ..
            })
        ));
    }

    fn align4(n: usize) -> usize {
        (n + 3) & !3
    }
}
