//! The avatar head as glTF: one mesh (a primitive per material, each with its own vertices), its 52 ARKit
//! morph targets (sparse POSITION and NORMAL deltas, named in the mesh's `extras.targetNames`), and a
//! two-joint skin: a `neck` joint at the neck pivot and a `head` joint under it, whose rotation is the head pose.
//!
//! Coordinate frame: the avatar file is in millimetres with +y up, +z out of the face and +x the character's
//! left, right-handed. glTF is right-handed with +Y up and the front of an asset facing +Z, in metres, so the
//! axes map one to one and only the unit changes: every position and delta is multiplied by 0.001. The head
//! pose's quaternion ([`crate::frame::HeadPose::to_quat`], the one the viewer applies in model space) is
//! therefore the head joint's rotation as it is (the joint sits at the pivot).
//!
//! The viewer blends the head rotation per vertex (`head_weight`: less of it towards the bottom of the neck);
//! here each vertex is skinned to the head joint by its head weight and to the (still) neck joint by the rest,
//! which is the same blend of the rotation about the pivot up to the interpolation (linear blend skinning
//! mixes the rotated and unrotated positions; the viewer rotates by the weighted angle).

use super::glb::{BufferBuilder, Elem};
use super::look;
use super::GltfError;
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
    /// The neck joint ("neck", a root node at the neck pivot; it does not move).
    pub neck: Index<json::Node>,
    /// The head joint ("head", the neck's child at the same place): the head pose is its rotation.
    pub head: Index<json::Node>,
    /// The skinned mesh node ("face", a root node): the ARKit weights are its morph weights.
    pub face: Index<json::Node>,
}

/// Adds the head (materials, mesh with its morph targets, nodes and the default scene) to `root`. An avatar
/// without triangles has no glTF mesh: [`GltfError::NoTriangles`].
pub fn add_head(
    root: &mut json::Root,
    buf: &mut BufferBuilder,
    avatar: &Avatar,
) -> Result<HeadNodes, GltfError> {
    if avatar.triangles.is_empty() {
        return Err(GltfError::NoTriangles);
    }
    let colours = look::vertex_colours(avatar);
    let deltas = shape_deltas(avatar);
    let mut primitives = Vec::new();
    for m in materials_in(avatar) {
        let triangles: Vec<[u32; 3]> = avatar
            .triangles
            .iter()
            .zip(&avatar.triangle_part)
            .filter(|(_, &tp)| avatar.parts[tp as usize].material == m)
            .map(|(t, _)| *t)
            .collect();
        if triangles.is_empty() {
            continue;
        }
        primitives.push(primitive(
            root, buf, avatar, &colours, &deltas, m, &triangles,
        ));
    }
    let names: Vec<&str> = arkit::NAMES.to_vec();
    let mesh = root.push(json::Mesh {
        extensions: None,
        extras: raw(&serde_json::json!({ "targetNames": names })),
        name: Some("face".into()),
        primitives,
        weights: Some(vec![0.0; arkit::COUNT]),
    });
    let pivot = avatar.pivot * MM_TO_M;
    let head = root.push(json::Node {
        name: Some("head".into()),
        ..Default::default()
    });
    let neck = root.push(json::Node {
        children: Some(vec![head]),
        name: Some("neck".into()),
        translation: Some(pivot.to_array()),
        ..Default::default()
    });
    // Both joints sit at the pivot in the bind pose: their inverse bind matrix moves the pivot to the origin.
    let inverse_bind = glam::Mat4::from_translation(-pivot).to_cols_array();
    let matrices: Vec<f32> = [inverse_bind, inverse_bind].concat();
    let inverse_bind_matrices = buf.floats(root, &matrices, Elem::Mat4, None, None);
    let skin = root.push(json::Skin {
        extensions: None,
        extras: None,
        inverse_bind_matrices: Some(inverse_bind_matrices),
        joints: vec![neck, head],
        name: Some("neck_head".into()),
        skeleton: Some(neck),
    });
    let face = root.push(json::Node {
        mesh: Some(mesh),
        name: Some("face".into()),
        skin: Some(skin),
        ..Default::default()
    });
    let scene = root.push(json::Scene {
        extensions: None,
        extras: None,
        name: Some("adamesh".into()),
        nodes: vec![neck, face],
    });
    root.scene = Some(scene);
    Ok(HeadNodes { neck, head, face })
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

/// One material's primitive: its own vertices (those its triangles use, in file order), their attributes
/// and their part of the 52 morph targets.
fn primitive(
    root: &mut json::Root,
    buf: &mut BufferBuilder,
    avatar: &Avatar,
    colours: &[[f32; 3]],
    deltas: &[ShapeDeltas],
    m: Material,
    triangles: &[[u32; 3]],
) -> json::mesh::Primitive {
    let mut verts: Vec<u32> = triangles.iter().flatten().copied().collect();
    verts.sort_unstable();
    verts.dedup();
    // Old vertex index -> index in this primitive (increasing with the old index, so sparse indices stay sorted).
    let mut local = vec![u32::MAX; avatar.vertex_count()];
    for (i, &v) in verts.iter().enumerate() {
        local[v as usize] = i as u32;
    }
    let gather = |f: &dyn Fn(usize) -> [f32; 3]| -> Vec<f32> {
        verts.iter().flat_map(|&v| f(v as usize)).collect()
    };
    let positions = gather(&|v| (avatar.positions[v] * MM_TO_M).to_array());
    let normals = gather(&|v| avatar.normals[v].to_array());
    let colours = gather(&|v| colours[v]);
    let vertex_view = Some(Target::ArrayBuffer);
    let mut attributes = BTreeMap::new();
    let pos = buf.floats(root, &positions, Elem::Vec3, vertex_view, None);
    attributes.insert(Checked::Valid(json::mesh::Semantic::Positions), pos);
    let nrm = buf.floats(root, &normals, Elem::Vec3, vertex_view, None);
    attributes.insert(Checked::Valid(json::mesh::Semantic::Normals), nrm);
    let col = buf.floats(root, &colours, Elem::Vec3, vertex_view, None);
    attributes.insert(Checked::Valid(json::mesh::Semantic::Colors(0)), col);
    // Joint 1 (head) by the head weight, joint 0 (neck) by the rest.
    let joints = buf.joints(root, &vec![[1, 0, 0, 0]; verts.len()]);
    attributes.insert(Checked::Valid(json::mesh::Semantic::Joints(0)), joints);
    let weights: Vec<f32> = verts
        .iter()
        .flat_map(|&v| {
            let w = avatar.head_weight[v as usize].clamp(0.0, 1.0);
            [w, 1.0 - w, 0.0, 0.0]
        })
        .collect();
    let weights = buf.floats(root, &weights, Elem::Vec4, vertex_view, None);
    attributes.insert(Checked::Valid(json::mesh::Semantic::Weights(0)), weights);
    let n = verts.len();
    let mut sparse = |pairs: &[(u32, [f32; 3])]| {
        let (vs, ds): (Vec<u32>, Vec<[f32; 3]>) = pairs
            .iter()
            .filter(|(v, _)| local[*v as usize] != u32::MAX)
            .map(|(v, d)| (local[*v as usize], *d))
            .unzip();
        buf.sparse_vec3(root, n, &vs, &ds, None)
    };
    let targets = deltas
        .iter()
        .map(|d| json::mesh::MorphTarget {
            positions: Some(sparse(&d.positions)),
            normals: Some(sparse(&d.normals)),
            tangents: None,
        })
        .collect();
    let indices: Vec<u32> = triangles
        .iter()
        .flatten()
        .map(|&v| local[v as usize])
        .collect();
    let indices = buf.indices(root, &indices);
    let material = root.push(material(m));
    json::mesh::Primitive {
        attributes,
        extensions: None,
        extras: None,
        indices: Some(indices),
        material: Some(material),
        mode: Checked::Valid(json::mesh::Mode::Triangles),
        targets: Some(targets),
    }
}

/// One blendshape's sparse deltas, by vertex (sorted, unique).
struct ShapeDeltas {
    /// Position deltas, metres.
    positions: Vec<(u32, [f32; 3])>,
    /// The change the shape makes to the vertex normals (the viewer recomputes normals after blending; here
    /// they are blended too).
    normals: Vec<(u32, [f32; 3])>,
}

fn shape_deltas(avatar: &Avatar) -> Vec<ShapeDeltas> {
    let nv = avatar.vertex_count();
    let mut base = vec![Vec3::ZERO; nv];
    compute_normals(avatar, &avatar.positions, &mut base);
    let mut moved = avatar.positions.clone();
    let mut shaped = vec![Vec3::ZERO; nv];
    avatar
        .shapes
        .iter()
        .map(|shape| {
            let mut positions: Vec<(u32, [f32; 3])> = shape
                .vertices
                .iter()
                .zip(&shape.deltas)
                .map(|(&v, d)| (v, (*d * MM_TO_M).to_array()))
                .collect();
            positions.sort_by_key(|p| p.0);
            positions.dedup_by_key(|p| p.0);
            moved.copy_from_slice(&avatar.positions);
            for (&v, d) in shape.vertices.iter().zip(&shape.deltas) {
                moved[v as usize] += *d;
            }
            compute_normals(avatar, &moved, &mut shaped);
            let normals = (0..nv)
                .filter_map(|i| {
                    let d = shaped[i] - base[i];
                    (d.abs().max_element() > MIN_NORMAL_DELTA).then_some((i as u32, d.to_array()))
                })
                .collect();
            ShapeDeltas { positions, normals }
        })
        .collect()
}

/// `value` as glTF extras.
pub(crate) fn raw(value: &serde_json::Value) -> json::Extras {
    serde_json::value::to_raw_value(value).ok()
}
