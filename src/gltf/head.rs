//! The avatar head as glTF: one mesh (a primitive per material, sharing the vertex accessors), its 52 ARKit
//! morph targets (sparse POSITION and NORMAL deltas, named in the mesh's `extras.targetNames`), and a node
//! hierarchy with a head node at the neck pivot.
//!
//! Coordinate frame: the avatar file is in millimetres with +y up, +z out of the face and +x the character's
//! left, right-handed. glTF is right-handed with +Y up and the front of an asset facing +Z, in metres, so the
//! axes map one to one and only the unit changes: every position and delta is multiplied by 0.001. The head
//! pose's quaternion ([`crate::frame::HeadPose::to_quat`], the one the viewer applies in model space) is
//! therefore the head node's rotation as it is.
//!
//! The viewer blends the head rotation per vertex (`head_weight`: less of it towards the bottom of the neck);
//! here the whole mesh turns rigidly with the head node about the pivot.

use super::glb::{BufferBuilder, Elem};
use super::look;
use crate::arkit;
use crate::viewer::avatar::{Avatar, Material};
use crate::viewer::blend::compute_normals;
use glam::Vec3;
use gltf_json as json;
use json::buffer::Target;
use json::validation::Checked;
use json::Index;
use std::collections::BTreeMap;

/// Millimetres (the avatar file) to metres (glTF).
pub const MM_TO_M: f32 = 0.001;
/// Normal deltas smaller than this (per component) are left out of the sparse targets.
const MIN_NORMAL_DELTA: f32 = 1e-4;

/// The nodes [`add_head`] made.
#[derive(Debug, Clone, Copy)]
pub struct HeadNodes {
    /// The scene's root node ("avatar").
    pub root: Index<json::Node>,
    /// The head node ("head"): at the neck pivot, the head pose is its rotation.
    pub head: Index<json::Node>,
    /// The mesh node ("face", a child of the head): the ARKit weights are its morph weights.
    pub face: Index<json::Node>,
}

/// Adds the head (materials, mesh with its morph targets, nodes and the default scene) to `root`.
pub fn add_head(root: &mut json::Root, buf: &mut BufferBuilder, avatar: &Avatar) -> HeadNodes {
    let nv = avatar.vertex_count();
    let positions: Vec<f32> = avatar
        .positions
        .iter()
        .flat_map(|p| (*p * MM_TO_M).to_array())
        .collect();
    let normals: Vec<f32> = avatar.normals.iter().flat_map(|n| n.to_array()).collect();
    let colours: Vec<f32> = look::vertex_colours(avatar).into_iter().flatten().collect();
    let mut attributes = BTreeMap::new();
    let semantic = json::mesh::Semantic::Positions;
    let pos = buf.floats(root, &positions, Elem::Vec3, Some(Target::ArrayBuffer), Some("positions"));
    attributes.insert(Checked::Valid(semantic), pos);
    let nrm = buf.floats(root, &normals, Elem::Vec3, Some(Target::ArrayBuffer), Some("normals"));
    attributes.insert(Checked::Valid(json::mesh::Semantic::Normals), nrm);
    let col = buf.floats(root, &colours, Elem::Vec3, Some(Target::ArrayBuffer), Some("colours"));
    attributes.insert(Checked::Valid(json::mesh::Semantic::Colors(0)), col);

    let targets = morph_targets(root, buf, avatar, nv);
    let mut primitives = Vec::new();
    for m in materials_in(avatar) {
        let indices: Vec<u32> = avatar
            .triangles
            .iter()
            .zip(&avatar.triangle_part)
            .filter(|(_, &tp)| avatar.parts[tp as usize].material == m)
            .flat_map(|(t, _)| *t)
            .collect();
        if indices.is_empty() {
            continue;
        }
        let material = root.push(material(m));
        let indices = buf.indices(root, &indices);
        primitives.push(json::mesh::Primitive {
            attributes: attributes.clone(),
            extensions: None,
            extras: None,
            indices: Some(indices),
            material: Some(material),
            mode: Checked::Valid(json::mesh::Mode::Triangles),
            targets: Some(targets.clone()),
        });
    }
    let names: Vec<&str> = arkit::NAMES.to_vec();
    let mesh = root.push(json::Mesh {
        extensions: None,
        extras: raw(&serde_json::json!({ "targetNames": names })),
        name: Some("head".into()),
        primitives,
        weights: Some(vec![0.0; arkit::COUNT]),
    });
    let pivot = avatar.pivot * MM_TO_M;
    let face = root.push(json::Node {
        mesh: Some(mesh),
        name: Some("face".into()),
        translation: Some((-pivot).to_array()),
        ..Default::default()
    });
    let head = root.push(json::Node {
        children: Some(vec![face]),
        name: Some("head".into()),
        translation: Some(pivot.to_array()),
        ..Default::default()
    });
    let top = root.push(json::Node {
        children: Some(vec![head]),
        name: Some("avatar".into()),
        ..Default::default()
    });
    let scene = root.push(json::Scene {
        extensions: None,
        extras: None,
        name: Some("adamesh".into()),
        nodes: vec![top],
    });
    root.scene = Some(scene);
    HeadNodes {
        root: top,
        head,
        face,
    }
}

/// The materials the avatar's parts use, in the viewer's order.
fn materials_in(avatar: &Avatar) -> Vec<Material> {
    let mut ms: Vec<Material> = avatar.parts.iter().map(|p| p.material).collect();
    ms.sort_by_key(|m| *m as u32);
    ms.dedup();
    ms
}

fn material(m: Material) -> json::Material {
    let l = look::look(m);
    json::Material {
        name: Some(l.name.into()),
        double_sided: l.double_sided,
        pbr_metallic_roughness: json::material::PbrMetallicRoughness {
            base_color_factor: json::material::PbrBaseColorFactor([1.0, 1.0, 1.0, 1.0]),
            metallic_factor: json::material::StrengthFactor(0.0),
            roughness_factor: json::material::StrengthFactor(l.roughness),
            ..Default::default()
        },
        ..Default::default()
    }
}

/// The 52 targets: each shape's sparse position deltas (metres) and the change it makes to the vertex normals
/// (the viewer recomputes normals after blending; here they are blended too).
fn morph_targets(
    root: &mut json::Root,
    buf: &mut BufferBuilder,
    avatar: &Avatar,
    nv: usize,
) -> Vec<json::mesh::MorphTarget> {
    let mut base = vec![Vec3::ZERO; nv];
    compute_normals(avatar, &avatar.positions, &mut base);
    let mut moved = avatar.positions.clone();
    let mut shaped = vec![Vec3::ZERO; nv];
    let mut out = Vec::with_capacity(arkit::COUNT);
    for (shape, name) in avatar.shapes.iter().zip(arkit::NAMES) {
        let mut pairs: Vec<(u32, [f32; 3])> = shape
            .vertices
            .iter()
            .zip(&shape.deltas)
            .map(|(&v, d)| (v, (*d * MM_TO_M).to_array()))
            .collect();
        pairs.sort_by_key(|p| p.0);
        pairs.dedup_by_key(|p| p.0);
        let (vs, ds): (Vec<u32>, Vec<[f32; 3]>) = pairs.into_iter().unzip();
        let positions = buf.sparse_vec3(root, nv, &vs, &ds, Some(name));

        moved.copy_from_slice(&avatar.positions);
        for (&v, d) in shape.vertices.iter().zip(&shape.deltas) {
            moved[v as usize] += *d;
        }
        compute_normals(avatar, &moved, &mut shaped);
        let (nvs, nds): (Vec<u32>, Vec<[f32; 3]>) = (0..nv)
            .filter_map(|i| {
                let d = shaped[i] - base[i];
                (d.abs().max_element() > MIN_NORMAL_DELTA).then_some((i as u32, d.to_array()))
            })
            .unzip();
        let normals = buf.sparse_vec3(root, nv, &nvs, &nds, None);
        out.push(json::mesh::MorphTarget {
            positions: Some(positions),
            normals: Some(normals),
            tangents: None,
        });
    }
    out
}

/// `value` as glTF extras.
pub(crate) fn raw(value: &serde_json::Value) -> json::Extras {
    serde_json::value::to_raw_value(value).ok()
}
