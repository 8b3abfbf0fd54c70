//! The binary side of a glTF 2.0 file: one buffer assembled from 4-byte aligned views, typed accessors on it,
//! and the GLB container (12-byte header, a JSON chunk padded with spaces and a BIN chunk padded with zeros).

use gltf_json as json;
use json::accessor::{ComponentType, GenericComponentType, Type};
use json::buffer::Target;
use json::validation::{Checked, USize64};
use json::Index;

/// Accumulates the binary buffer and pushes views and accessors into the document.
pub struct BufferBuilder {
    pub bin: Vec<u8>,
}

/// What an accessor's elements are.
#[derive(Debug, Clone, Copy)]
pub enum Elem {
    Scalar,
    Vec3,
    Vec4,
    Mat4,
}

impl Elem {
    fn width(self) -> usize {
        match self {
            Elem::Scalar => 1,
            Elem::Vec3 => 3,
            Elem::Vec4 => 4,
            Elem::Mat4 => 16,
        }
    }

    fn gltf(self) -> Type {
        match self {
            Elem::Scalar => Type::Scalar,
            Elem::Vec3 => Type::Vec3,
            Elem::Vec4 => Type::Vec4,
            Elem::Mat4 => Type::Mat4,
        }
    }
}

impl BufferBuilder {
    pub fn new() -> Self {
        Self { bin: Vec::new() }
    }

    /// Appends `bytes` as a buffer view (starting on a 4-byte boundary).
    pub fn view(
        &mut self,
        root: &mut json::Root,
        bytes: &[u8],
        target: Option<Target>,
    ) -> Index<json::buffer::View> {
        pad(&mut self.bin, 0);
        let offset = self.bin.len();
        self.bin.extend_from_slice(bytes);
        root.push(json::buffer::View {
            buffer: Index::new(0),
            byte_length: USize64::from(bytes.len()),
            byte_offset: Some(USize64::from(offset)),
            byte_stride: None,
            name: None,
            target: target.map(Checked::Valid),
            extensions: None,
            extras: None,
        })
    }

    /// A float accessor over `values` (`elem`-wide elements) in a new view, with the per-component min and max
    /// (required for positions and animation inputs, allowed everywhere).
    pub fn floats(
        &mut self,
        root: &mut json::Root,
        values: &[f32],
        elem: Elem,
        target: Option<Target>,
        name: Option<&str>,
    ) -> Index<json::Accessor> {
        let view = self.view(root, bytemuck::cast_slice(values), target);
        let (min, max) = bounds(values, elem.width());
        root.push(accessor(
            Some(view),
            values.len() / elem.width(),
            ComponentType::F32,
            elem,
            Some((min, max)),
            name,
        ))
    }

    /// An unsigned-byte VEC4 accessor (vertex joints).
    pub fn joints(&mut self, root: &mut json::Root, values: &[[u8; 4]]) -> Index<json::Accessor> {
        let view = self.view(root, values.as_flattened(), Some(Target::ArrayBuffer));
        root.push(accessor(
            Some(view),
            values.len(),
            ComponentType::U8,
            Elem::Vec4,
            None,
            None,
        ))
    }

    /// An unsigned-int scalar accessor (triangle indices).
    pub fn indices(&mut self, root: &mut json::Root, values: &[u32]) -> Index<json::Accessor> {
        let view = self.view(
            root,
            bytemuck::cast_slice(values),
            Some(Target::ElementArrayBuffer),
        );
        root.push(accessor(
            Some(view),
            values.len(),
            ComponentType::U32,
            Elem::Scalar,
            None,
            None,
        ))
    }

    /// A sparse VEC3 float accessor of `count` elements, zero except at `vertices` (strictly increasing) where
    /// it is `values`; min and max cover the zeros too.
    pub fn sparse_vec3(
        &mut self,
        root: &mut json::Root,
        count: usize,
        vertices: &[u32],
        values: &[[f32; 3]],
        name: Option<&str>,
    ) -> Index<json::Accessor> {
        let flat: Vec<f32> = values.iter().flatten().copied().collect();
        let (mut min, mut max) = bounds(&flat, 3);
        if vertices.len() < count {
            for (lo, hi) in min.iter_mut().zip(max.iter_mut()) {
                *lo = lo.min(0.0);
                *hi = hi.max(0.0);
            }
        }
        if vertices.is_empty() {
            return root.push(accessor(
                None,
                count,
                ComponentType::F32,
                Elem::Vec3,
                Some((min, max)),
                name,
            ));
        }
        let index_view = self.view(root, bytemuck::cast_slice(vertices), None);
        let value_view = self.view(root, bytemuck::cast_slice(&flat), None);
        let mut a = accessor(
            None,
            count,
            ComponentType::F32,
            Elem::Vec3,
            Some((min, max)),
            name,
        );
        a.sparse = Some(json::accessor::sparse::Sparse {
            count: USize64::from(vertices.len()),
            indices: json::accessor::sparse::Indices {
                buffer_view: index_view,
                byte_offset: USize64(0),
                component_type: Checked::Valid(json::accessor::IndexComponentType(
                    ComponentType::U32,
                )),
                extensions: None,
                extras: None,
            },
            values: json::accessor::sparse::Values {
                buffer_view: value_view,
                byte_offset: USize64(0),
                extensions: None,
                extras: None,
            },
            extensions: None,
            extras: None,
        });
        root.push(a)
    }
}

impl Default for BufferBuilder {
    fn default() -> Self {
        Self::new()
    }
}

fn accessor(
    view: Option<Index<json::buffer::View>>,
    count: usize,
    component: ComponentType,
    elem: Elem,
    bounds: Option<(Vec<f32>, Vec<f32>)>,
    name: Option<&str>,
) -> json::Accessor {
    let (min, max) = match bounds {
        Some((lo, hi)) => (Some(lo.into()), Some(hi.into())),
        None => (None, None),
    };
    json::Accessor {
        buffer_view: view,
        byte_offset: view.map(|_| USize64(0)),
        count: USize64::from(count),
        component_type: Checked::Valid(GenericComponentType(component)),
        extensions: None,
        extras: None,
        type_: Checked::Valid(elem.gltf()),
        min,
        max,
        name: name.map(str::to_string),
        normalized: false,
        sparse: None,
    }
}

/// Per-component min and max of `values` taken `width` at a time (zeros when empty).
fn bounds(values: &[f32], width: usize) -> (Vec<f32>, Vec<f32>) {
    let mut lo = vec![f32::INFINITY; width];
    let mut hi = vec![f32::NEG_INFINITY; width];
    for e in values.chunks_exact(width) {
        for (k, &v) in e.iter().enumerate() {
            lo[k] = lo[k].min(v);
            hi[k] = hi[k].max(v);
        }
    }
    if values.is_empty() {
        lo.fill(0.0);
        hi.fill(0.0);
    }
    (lo, hi)
}

/// Pads `v` to a multiple of 4 bytes with `byte`.
fn pad(v: &mut Vec<u8>, byte: u8) {
    while !v.len().is_multiple_of(4) {
        v.push(byte);
    }
}

const GLB_MAGIC: &[u8; 4] = b"glTF";
const CHUNK_JSON: u32 = 0x4E4F_534A;
const CHUNK_BIN: u32 = 0x004E_4942;

/// The GLB container around a JSON document and its binary buffer (`bin` empty: no BIN chunk).
pub fn container(json: &[u8], bin: &[u8]) -> Vec<u8> {
    let mut j = json.to_vec();
    pad(&mut j, b' ');
    let mut b = bin.to_vec();
    pad(&mut b, 0);
    let total = 12 + 8 + j.len() + if b.is_empty() { 0 } else { 8 + b.len() };
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(GLB_MAGIC);
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(j.len() as u32).to_le_bytes());
    out.extend_from_slice(&CHUNK_JSON.to_le_bytes());
    out.extend_from_slice(&j);
    if !b.is_empty() {
        out.extend_from_slice(&(b.len() as u32).to_le_bytes());
        out.extend_from_slice(&CHUNK_BIN.to_le_bytes());
        out.extend_from_slice(&b);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn container_is_aligned_and_sized() {
        let g = container(b"{\"a\":1}", &[1, 2, 3, 4, 5]);
        assert_eq!(&g[..4], b"glTF");
        assert_eq!(
            u32::from_le_bytes([g[8], g[9], g[10], g[11]]) as usize,
            g.len()
        );
        let jlen = u32::from_le_bytes([g[12], g[13], g[14], g[15]]) as usize;
        assert_eq!(jlen % 4, 0);
        assert_eq!(&g[20..20 + jlen], b"{\"a\":1} ");
        let at = 20 + jlen;
        let blen = u32::from_le_bytes([g[at], g[at + 1], g[at + 2], g[at + 3]]) as usize;
        assert_eq!(blen, 8);
        assert_eq!(&g[at + 8..], &[1, 2, 3, 4, 5, 0, 0, 0]);
    }

    #[test]
    fn sparse_bounds_include_the_zeros() {
        let mut root = json::Root::default();
        let mut b = BufferBuilder::new();
        let a = b.sparse_vec3(
            &mut root,
            10,
            &[2, 5],
            &[[1.0, 2.0, 3.0], [2.0, -1.0, 4.0]],
            None,
        );
        let acc = &root.accessors[a.value()];
        assert_eq!(
            acc.min.as_ref().map(|v| v.to_string()),
            Some("[0.0,-1.0,0.0]".into())
        );
        assert_eq!(
            acc.max.as_ref().map(|v| v.to_string()),
            Some("[2.0,2.0,4.0]".into())
        );
        assert_eq!(b.bin.len(), 8 + 24);
    }
}
