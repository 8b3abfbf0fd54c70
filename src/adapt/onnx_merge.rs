//! The merged per-profile expression ONNX: the base model (`models/expression.onnx`) with the initializers of
//! the adapted layers replaced by their merged weights, and its metadata extended with the profile's entries
//! (as the toolkit's `merged_model_bytes` + `profile_model_meta`). Every other byte of the graph is kept.
//!
//! Which initializer holds a layer's weight: `m.<layer>.weight` when the export kept the name (convolutions,
//! Gemm), else the constant second input of the MatMul node `/<layer path>/MatMul` (PyTorch exports a Linear
//! without a Gemm as `x @ W^T`, so that initializer is W transposed, [n, m]).

use super::AdaptError;
use onnx_protobuf::{Message, ModelProto, StringStringEntryProto, TensorProto};
use std::collections::HashMap;

/// ONNX TensorProto data type FLOAT.
const ONNX_FLOAT: i32 = 1;

/// How a layer's weight is stored in the graph.
enum Slot {
    /// Same layout as the weight.
    Direct(usize),
    /// Transposed 2-D ([n, m] for a weight [m, n]).
    Transposed(usize),
}

fn layout(model: &ModelProto) -> HashMap<String, Slot> {
    let g = &model.graph;
    let index: HashMap<&str, usize> = g
        .initializer
        .iter()
        .enumerate()
        .map(|(i, t)| (t.name.as_str(), i))
        .collect();
    let mut out = HashMap::new();
    for (name, &i) in &index {
        if let Some(w) = name.strip_prefix("m.") {
            out.insert(w.to_string(), Slot::Direct(i));
        }
    }
    for n in &g.node {
        if n.op_type != "MatMul" {
            continue;
        }
        let Some(path) = n
            .name
            .strip_prefix('/')
            .and_then(|p| p.strip_suffix("/MatMul"))
        else {
            continue;
        };
        if let Some(&i) = n.input.get(1).and_then(|x| index.get(x.as_str())) {
            out.insert(
                format!("{}.weight", path.replace('/', ".")),
                Slot::Transposed(i),
            );
        }
    }
    out
}

fn floats(t: &TensorProto) -> Result<usize, AdaptError> {
    if t.data_type != ONNX_FLOAT {
        return Err(AdaptError::Onnx(format!(
            "initializer {} has data type {}, expected float",
            t.name, t.data_type
        )));
    }
    Ok(t.dims.iter().map(|&d| d.max(0) as usize).product())
}

/// The base ONNX bytes with `merged` (weight name -> (shape, values) of the toolkit's state dict) written in, and
/// `meta` set in its metadata (replacing equal keys).
pub fn merge_onnx(
    base: &[u8],
    merged: &super::model::HostTensors,
    meta: &[(String, String)],
) -> Result<Vec<u8>, AdaptError> {
    let mut model = ModelProto::parse_from_bytes(base)
        .map_err(|e| AdaptError::Onnx(format!("base model does not parse: {e}")))?;
    let slots = layout(&model);
    let g = model.graph.mut_or_insert_default();
    for (name, (shape, v)) in merged {
        let Some(slot) = slots.get(name) else {
            // A layer outside the runtime graph (identity / style encoders): only their vectors are exported.
            continue;
        };
        let (i, data) = match *slot {
            Slot::Direct(i) => (i, v.clone()),
            Slot::Transposed(i) => {
                let [m, n] = shape[..] else {
                    return Err(AdaptError::Onnx(format!(
                        "{name}: shape {shape:?} is not 2-D"
                    )));
                };
                let mut t = vec![0f32; m * n];
                for r in 0..m {
                    for c in 0..n {
                        t[c * m + r] = v[r * n + c];
                    }
                }
                (i, t)
            }
        };
        let init = &mut g.initializer[i];
        if floats(init)? != data.len() {
            return Err(AdaptError::Onnx(format!(
                "{name}: initializer {} has {:?}, the merged weight {} values",
                init.name,
                init.dims,
                data.len()
            )));
        }
        init.float_data.clear();
        init.raw_data = data.iter().flat_map(|x| x.to_le_bytes()).collect();
    }
    for (k, v) in meta {
        match model.metadata_props.iter_mut().find(|p| &p.key == k) {
            Some(p) => p.value = v.clone(),
            None => {
                let mut p = StringStringEntryProto::new();
                p.key = k.clone();
                p.value = v.clone();
                model.metadata_props.push(p);
            }
        }
    }
    model
        .write_to_bytes()
        .map_err(|e| AdaptError::Onnx(format!("serialising: {e}")))
}

/// The weight names `merge_onnx` can place in `base` (for checks: every adapted runtime layer must be there).
pub fn placeable(base: &[u8]) -> Result<Vec<String>, AdaptError> {
    let model = ModelProto::parse_from_bytes(base)
        .map_err(|e| AdaptError::Onnx(format!("base model does not parse: {e}")))?;
    let mut v: Vec<String> = layout(&model).into_keys().collect();
    v.sort();
    Ok(v)
}

fn initializer_values(t: &TensorProto) -> Vec<f32> {
    if t.raw_data.is_empty() {
        t.float_data.clone()
    } else {
        t.raw_data
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect()
    }
}

/// Checks that `base` (the expression ONNX) is an export of `weights`: every weight the merge would replace
/// holds the same values (within 1e-6) in both, and every adapted runtime layer has a place in the graph.
pub fn check_base(base: &[u8], weights: &super::model::BaseWeights) -> Result<(), AdaptError> {
    let model = ModelProto::parse_from_bytes(base)
        .map_err(|e| AdaptError::Onnx(format!("base model does not parse: {e}")))?;
    let slots = layout(&model);
    let inits = &model.graph.initializer;
    let mut checked = 0usize;
    for (name, (shape, v)) in &weights.host {
        let Some(slot) = slots.get(name) else {
            continue;
        };
        let (i, transposed) = match *slot {
            Slot::Direct(i) => (i, false),
            Slot::Transposed(i) => (i, true),
        };
        let got = initializer_values(&inits[i]);
        if got.len() != v.len() {
            return Err(AdaptError::Onnx(format!(
                "{name}: {} values in the ONNX, {} in the weights",
                got.len(),
                v.len()
            )));
        }
        let (m, n) = (shape[0], v.len() / shape[0].max(1));
        let worst = (0..v.len())
            .map(|k| {
                let g = if transposed {
                    got[(k % n) * m + k / n]
                } else {
                    got[k]
                };
                (g - v[k]).abs()
            })
            .fold(0f32, f32::max);
        if worst > 1e-6 {
            return Err(AdaptError::Onnx(format!(
                "{name} differs by {worst:e} between the ONNX and the weights"
            )));
        }
        checked += 1;
    }
    let runtime = ["cond.weight", "head.weight"];
    if let Some(missing) = runtime.iter().find(|k| !slots.contains_key(**k)) {
        return Err(AdaptError::Onnx(format!("no initializer for {missing}")));
    }
    if checked == 0 {
        return Err(AdaptError::Onnx(
            "no weight of the graph found in the weights".into(),
        ));
    }
    Ok(())
}
