//! The expression model's step graph (`models/expression.step.onnx`, role `expression_step`, made by `python -m
//! adamesh_train.expression export-step`): one output frame per call from its two feature frames and fixed-shape
//! caches (per layer the attention keys / values and the depthwise conv inputs of the last frames), instead of a
//! window of context + 1 frames. It is an export of the same weights as the window graph, with the window graph's
//! initializer names (metadata `parent_initializers`), so a profile's merged window model becomes a step graph
//! by copying those initializers in ([`with_parent_weights`]).
//!
//! The caches start at zero (the stream start: the window graph's zero-padded causal conv and its attention over
//! the frames that exist), so a stream run one frame at a time gives the window graph's frames whenever its
//! context covers the receptive field.

use crate::arkit;
use crate::error::ModelError;
use crate::model::manifest::{sha256_hex, Manifest};
use crate::model::onnx::Input;
use crate::model::{names, OnnxModel, Role};
use onnx_protobuf::{Message, ModelProto};
use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::{Path, PathBuf};

/// Largest cache accepted from a model's metadata (values): the real one is 4 x 3 x 4 x 128 = 6144.
const MAX_CACHE_VALUES: usize = 1 << 22;

/// Where the base step graph lives, for building a profile's (cheap to clone, `Send`).
#[derive(Debug, Clone)]
pub struct StepSource {
    pub path: PathBuf,
    pub bytes: u64,
    pub sha256: String,
}

impl StepSource {
    /// The verified bytes of the base step graph.
    pub fn read(&self) -> Result<Vec<u8>, ModelError> {
        let bytes =
            crate::safe_io::read_regular(&self.path, self.bytes).map_err(|e| ModelError::Load {
                path: self.path.clone(),
                reason: crate::error::chain(&e),
            })?;
        let actual = sha256_hex(&bytes);
        if !actual.eq_ignore_ascii_case(&self.sha256) {
            return Err(ModelError::Checksum {
                path: self.path.clone(),
                expected: self.sha256.clone(),
                actual,
            });
        }
        Ok(bytes)
    }
}

/// The base step graph of a bundle, if the manifest lists one: loaded and checked against the window graph it
/// must have been exported from (`parent_sha256` = the manifest's expression sha256, same feature width,
/// conditioning and context).
pub fn load_step(
    manifest: &Manifest,
    expression: &OnnxModel,
    expression_sha: &str,
    threads: usize,
) -> Result<Option<(OnnxModel, StepSource)>, ModelError> {
    let Some(entry) = manifest.entry(Role::ExpressionStep) else {
        return Ok(None);
    };
    let path = manifest.verified_path(Role::ExpressionStep)?;
    let m = OnnxModel::load(&path, Some(Role::ExpressionStep), threads)?;
    check_fits(&m, expression, expression_sha)?;
    let source = StepSource {
        path,
        bytes: entry.bytes,
        sha256: entry.sha256.to_ascii_lowercase(),
    };
    Ok(Some((m, source)))
}

/// Checks that `step` is the step graph of the window graph `window` (of sha256 `window_sha`).
pub fn check_fits(
    step: &OnnxModel,
    window: &OnnxModel,
    window_sha: &str,
) -> Result<(), ModelError> {
    let err = |mismatch: String| ModelError::Contract {
        path: step.path.clone(),
        mismatch,
    };
    let parent = step
        .info
        .metadata
        .get("parent_sha256")
        .map(String::as_str)
        .unwrap_or("?");
    if !parent.eq_ignore_ascii_case(window_sha) {
        return Err(err(format!(
            "was exported from expression model {parent}, but {} is {window_sha} (rerun `python -m \
             adamesh_train.expression export-step`)",
            window.path.display()
        )));
    }
    let (s, w) = (&step.info, &window.info);
    if s.feature_dim != w.feature_dim
        || s.conditioning != w.conditioning
        || s.context != w.context
        || s.lookahead != w.lookahead
    {
        return Err(err(
            "feature width, conditioning, context or lookahead differ from the expression model's"
                .into(),
        ));
    }
    Ok(())
}

/// A step graph's caches, preallocated: `cache` [layers, 3, frames, width] and `cache_valid` [1, frames], each
/// with a second buffer the next call writes into (then swapped).
pub struct StepCache {
    shape: [usize; 4],
    valid_shape: [usize; 2],
    cache: Vec<f32>,
    valid: Vec<f32>,
    next_cache: Vec<f32>,
    next_valid: Vec<f32>,
    out: [f32; arkit::COUNT],
}

impl StepCache {
    /// Zeroed caches of the shape `model`'s metadata gives (checked against its bound).
    pub fn new(model: &OnnxModel) -> Result<StepCache, ModelError> {
        let meta = |k: &str| {
            model
                .info
                .metadata
                .get(k)
                .and_then(|v| v.parse::<usize>().ok())
                .ok_or_else(|| ModelError::Contract {
                    path: model.path.clone(),
                    mismatch: format!("metadata `{k}` is missing or not a number"),
                })
        };
        let (layers, frames, width) = (meta("layers")?, meta("cache_frames")?, meta("width")?);
        let n = layers
            .checked_mul(3 * frames)
            .and_then(|v| v.checked_mul(width))
            .filter(|&v| v > 0 && v <= MAX_CACHE_VALUES)
            .ok_or_else(|| ModelError::Contract {
                path: model.path.clone(),
                mismatch: format!(
                    "cache [{layers}, 3, {frames}, {width}] is empty or larger than {MAX_CACHE_VALUES} values"
                ),
            })?;
        Ok(StepCache {
            shape: [layers, 3, frames, width],
            valid_shape: [1, frames],
            cache: vec![0.0; n],
            valid: vec![0.0; frames],
            next_cache: vec![0.0; n],
            next_valid: vec![0.0; frames],
            out: [0.0; arkit::COUNT],
        })
    }

    /// Zeroed caches of the same shape (another profile's, on the same step graph).
    pub fn fresh(&self) -> StepCache {
        StepCache {
            shape: self.shape,
            valid_shape: self.valid_shape,
            cache: vec![0.0; self.cache.len()],
            valid: vec![0.0; self.valid.len()],
            next_cache: vec![0.0; self.cache.len()],
            next_valid: vec![0.0; self.valid.len()],
            out: [0.0; arkit::COUNT],
        }
    }

    /// Back to the stream start.
    pub fn reset(&mut self) {
        self.cache.fill(0.0);
        self.valid.fill(0.0);
    }

    /// Runs one output frame: `feats` = its two feature frames (2 x `dim` values); the caches roll by one.
    /// Returns the frame's 52 values.
    pub fn run(
        &mut self,
        model: &mut OnnxModel,
        conditioning: &BTreeMap<String, Vec<f32>>,
        feats: &[f32],
        dim: usize,
    ) -> Result<&[f32; arkit::COUNT], ModelError> {
        let fshape = [1usize, 2, dim];
        let cond_shapes: Vec<[usize; 2]> =
            conditioning.values().map(|v| [1usize, v.len()]).collect();
        let mut inputs: Vec<Input<'_>> = Vec::with_capacity(3 + conditioning.len());
        inputs.push(Input::F32(names::FEATURES, &fshape, feats));
        for ((k, v), s) in conditioning.iter().zip(&cond_shapes) {
            inputs.push(Input::F32(k.as_str(), s, v.as_slice()));
        }
        inputs.push(Input::F32(names::CACHE, &self.shape, &self.cache));
        inputs.push(Input::F32(
            names::CACHE_VALID,
            &self.valid_shape,
            &self.valid,
        ));
        model.run_into_slices(
            &inputs,
            &mut [
                (names::BLENDSHAPES, &mut self.out[..]),
                (names::CACHE_OUT, &mut self.next_cache[..]),
                (names::CACHE_VALID_OUT, &mut self.next_valid[..]),
            ],
        )?;
        std::mem::swap(&mut self.cache, &mut self.next_cache);
        std::mem::swap(&mut self.valid, &mut self.next_valid);
        Ok(&self.out)
    }
}

/// Runs `model` (a step graph) once on zeros, so that ONNX Runtime's lazy first-run work (allocations, kernel
/// selection) happens here (a profile thread binding a profile), not on the inference thread's first frame.
pub fn warm_up(model: &mut OnnxModel) -> Result<(), ModelError> {
    let mut cache = StepCache::new(model)?;
    let dim = model.info.feature_dim;
    let conditioning: BTreeMap<String, Vec<f32>> = model
        .info
        .conditioning
        .iter()
        .map(|(k, &w)| (k.clone(), vec![0.0; w]))
        .collect();
    cache.run(model, &conditioning, &vec![0.0; 2 * dim], dim)?;
    Ok(())
}

/// The step graph `step` with its `parent_initializers` replaced by the initializers of the same names in
/// `parent` (a window graph of the same export, e.g. a profile's merged expression model). An initializer the
/// parent lacks, or holds with other dimensions or type, is an error naming it.
pub fn with_parent_weights(
    step: &[u8],
    parent: &[u8],
    label: &Path,
) -> Result<Vec<u8>, ModelError> {
    let err = |reason: String| ModelError::Load {
        path: label.to_path_buf(),
        reason,
    };
    let mut s = ModelProto::parse_from_bytes(step)
        .map_err(|e| err(format!("step graph does not parse: {e}")))?;
    let p = ModelProto::parse_from_bytes(parent)
        .map_err(|e| err(format!("expression model does not parse: {e}")))?;
    let shared: HashSet<&str> = s
        .metadata_props
        .iter()
        .find(|e| e.key == "parent_initializers")
        .map(|e| e.value.split(',').filter(|n| !n.is_empty()).collect())
        .unwrap_or_default();
    if shared.is_empty() {
        return Err(err(
            "the step graph names no parent initializers (metadata `parent_initializers`)".into(),
        ));
    }
    let shared: HashSet<String> = shared.into_iter().map(str::to_string).collect();
    let src: HashMap<&str, &onnx_protobuf::TensorProto> = p
        .graph
        .initializer
        .iter()
        .map(|t| (t.name.as_str(), t))
        .collect();
    let g = s.graph.mut_or_insert_default();
    let mut replaced = 0usize;
    for t in g.initializer.iter_mut() {
        if !shared.contains(&t.name) {
            continue;
        }
        let o = src
            .get(t.name.as_str())
            .filter(|o| o.dims == t.dims && o.data_type == t.data_type)
            .ok_or_else(|| {
                err(format!(
                    "the expression model has no initializer {} {:?} for the step graph",
                    t.name, t.dims
                ))
            })?;
        *t = (*o).clone();
        replaced += 1;
    }
    if replaced != shared.len() {
        return Err(err(format!(
            "the step graph holds {replaced} of its {} parent initializers",
            shared.len()
        )));
    }
    s.write_to_bytes()
        .map_err(|e| err(format!("serialising the step graph: {e}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bundled(name: &str) -> Vec<u8> {
        std::fs::read(
            Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("models")
                .join(name),
        )
        .unwrap()
    }

    fn weights(bytes: &[u8]) -> BTreeMap<String, (Vec<i64>, Vec<u8>)> {
        ModelProto::parse_from_bytes(bytes)
            .unwrap()
            .graph
            .initializer
            .iter()
            .map(|t| (t.name.clone(), (t.dims.clone(), t.raw_data.clone())))
            .collect()
    }

    #[test]
    fn parent_weights_come_by_name_and_a_foreign_parent_is_refused() {
        let step = bundled("expression.step.onnx");
        let parent = bundled("expression.onnx");
        // The base step graph holds the base window graph's weights already: copying them changes nothing.
        let same = with_parent_weights(&step, &parent, Path::new("t")).unwrap();
        assert_eq!(weights(&same), weights(&step));
        let shared = weights(&step)
            .keys()
            .filter(|k| weights(&parent).contains_key(*k))
            .count();
        assert!(shared > 100, "{shared} shared initializers");
        // Another model's weights: refused, naming the missing initializer.
        let e = with_parent_weights(&step, &bundled("pose_vq_decoder.onnx"), Path::new("t"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("has no initializer"), "{e}");
        let e = with_parent_weights(&step, b"not onnx", Path::new("t"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("does not parse"), "{e}");
        // A window graph as the "step graph": it names no parent initializers.
        let e = with_parent_weights(&parent, &parent, Path::new("t"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("parent_initializers"), "{e}");
    }
}
