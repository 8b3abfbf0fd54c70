//! An ONNX session with its validated contract. One intra-op thread, no spinning (2-core target).

use super::contract::{DType, ModelInfo, Role, TensorDecl};
use super::runtime;
use crate::error::ModelError;
use crate::pipeline::timing;
use ort::session::builder::GraphOptimizationLevel;
use ort::session::Session;
use ort::value::{TensorElementType, TensorRef, ValueType};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

pub struct OnnxModel {
    session: Session,
    pub info: ModelInfo,
    pub path: PathBuf,
}

fn dtype_name(t: TensorElementType) -> String {
    match t {
        TensorElementType::Float32 => DType::F32.as_str().into(),
        TensorElementType::Float16 => "f16".into(),
        TensorElementType::Float64 => "f64".into(),
        TensorElementType::Int64 => DType::I64.as_str().into(),
        TensorElementType::Int32 => "i32".into(),
        TensorElementType::Int8 => "i8".into(),
        TensorElementType::Uint8 => "u8".into(),
        TensorElementType::Bool => "bool".into(),
        other => format!("{other:?}"),
    }
}

fn decl(name: &str, ty: &ValueType) -> TensorDecl {
    match ty {
        ValueType::Tensor { ty, shape, .. } => TensorDecl {
            name: name.to_string(),
            dtype: dtype_name(*ty),
            shape: shape.iter().copied().collect(),
        },
        other => TensorDecl {
            name: name.to_string(),
            dtype: format!("{other:?}"),
            shape: Vec::new(),
        },
    }
}

impl OnnxModel {
    /// Loads `path`, checks it against the contract (optionally for `role`), with `threads` intra-op threads.
    pub fn load(path: &Path, role: Option<Role>, threads: usize) -> Result<OnnxModel, ModelError> {
        if !path.is_file() {
            return Err(ModelError::Load {
                path: path.to_path_buf(),
                reason: "file not found".into(),
            });
        }
        Self::load_from(path, None, role, threads)
    }

    /// Loads a model held in memory (e.g. the merged expression model inside a profile); `label` names it in
    /// errors.
    pub fn load_bytes(
        label: &Path,
        bytes: &[u8],
        role: Option<Role>,
        threads: usize,
    ) -> Result<OnnxModel, ModelError> {
        Self::load_from(label, Some(bytes), role, threads)
    }

    fn load_from(
        path: &Path,
        bytes: Option<&[u8]>,
        role: Option<Role>,
        threads: usize,
    ) -> Result<OnnxModel, ModelError> {
        let load_err = |reason: String| ModelError::Load {
            path: path.to_path_buf(),
            reason,
        };
        let env = runtime::environment()?;
        let mut builder = Session::builder(env)
            .map_err(|e| load_err(e.to_string()))?
            .with_optimization_level(GraphOptimizationLevel::Level3)
            .map_err(|e| load_err(e.to_string()))?
            .with_intra_threads(threads.max(1))
            .map_err(|e| load_err(e.to_string()))?
            .with_inter_threads(1)
            .map_err(|e| load_err(e.to_string()))?
            .with_intra_op_spinning(false)
            .map_err(|e| load_err(e.to_string()))?;
        let session = match bytes {
            Some(b) => builder.commit_from_memory(b),
            None => builder.commit_from_file(path),
        }
        .map_err(|e| load_err(format!("not a loadable ONNX model: {e}")))?;
        let inputs: Vec<TensorDecl> = session
            .inputs()
            .iter()
            .map(|o| decl(o.name(), o.dtype()))
            .collect();
        let outputs: Vec<TensorDecl> = session
            .outputs()
            .iter()
            .map(|o| decl(o.name(), o.dtype()))
            .collect();
        let mut meta = BTreeMap::new();
        {
            let md = session.metadata().map_err(|e| load_err(e.to_string()))?;
            for key in md.custom_keys().map_err(|e| load_err(e.to_string()))? {
                if let Some(v) = md.custom(&key) {
                    meta.insert(key, v);
                }
            }
        }
        let info = ModelInfo::validate(path, &meta, &inputs, &outputs, role)?;
        Ok(OnnxModel {
            session,
            info,
            path: path.to_path_buf(),
        })
    }

    fn run_err(&self, e: impl std::fmt::Display) -> ModelError {
        ModelError::Run {
            path: self.path.clone(),
            reason: e.to_string(),
        }
    }

    /// Runs with f32 inputs given as (name, shape, data); returns the named output's shape and data.
    pub fn run(
        &mut self,
        inputs: &[(&str, &[usize], &[f32])],
        output: &str,
    ) -> Result<(Vec<usize>, Vec<f32>), ModelError> {
        let typed: Vec<Input<'_>> = inputs.iter().map(|(n, s, d)| Input::F32(n, s, d)).collect();
        let mut outs = self.run_typed(&typed, &[output])?;
        Ok(outs.remove(0))
    }

    /// Runs with f32 and i64 inputs and copies each named f32 output into its buffer, whose length must be the
    /// output's (no allocation for the results; the stages' preallocated caches).
    pub fn run_into_slices(
        &mut self,
        inputs: &[Input<'_>],
        outputs: &mut [(&str, &mut [f32])],
    ) -> Result<(), ModelError> {
        self.run_with(inputs, |outs| {
            for (name, buf) in outputs.iter_mut() {
                let (_, data) = f32_output(outs, name)?;
                if data.len() != buf.len() {
                    return Err(format!(
                        "output `{name}` has {} values, expected {}",
                        data.len(),
                        buf.len()
                    ));
                }
                buf.copy_from_slice(data);
            }
            Ok(())
        })
    }

    /// Runs with f32 and i64 inputs; returns each named f32 output's shape and data, in `outputs` order.
    pub fn run_typed(
        &mut self,
        inputs: &[Input<'_>],
        outputs: &[&str],
    ) -> Result<Vec<Output>, ModelError> {
        let mut result: Vec<Output> = outputs.iter().map(|_| (Vec::new(), Vec::new())).collect();
        {
            let mut dst: Vec<OutputInto<'_>> = outputs
                .iter()
                .zip(result.iter_mut())
                .map(|(name, (shape, data))| (*name, shape, data))
                .collect();
            self.run_into(inputs, &mut dst)?;
        }
        Ok(result)
    }

    /// [`OnnxModel::run_typed`] into caller-owned buffers: each output's shape and values replace the contents
    /// of its two vectors (their capacity is kept, so a caller that reuses them does not allocate per call).
    pub fn run_into(
        &mut self,
        inputs: &[Input<'_>],
        outputs: &mut [OutputInto<'_>],
    ) -> Result<(), ModelError> {
        self.run_with(inputs, |outs| {
            for (output, shape_out, data_out) in outputs.iter_mut() {
                let (shape, data) = f32_output(outs, output)?;
                shape_out.clear();
                shape_out.extend(shape.iter().map(|&d| d.max(0) as usize));
                data_out.clear();
                data_out.extend_from_slice(data);
            }
            Ok(())
        })
    }

    /// The one place a session runs: binds `inputs` as tensor views, runs, and hands the outputs to `read`
    /// (which copies what it needs, see [`f32_output`]); what this costs beyond the session's own run (tensor
    /// views in, `read`'s copies out) goes to the ONNX Runtime overhead stage.
    fn run_with(
        &mut self,
        inputs: &[Input<'_>],
        read: impl FnOnce(&ort::session::SessionOutputs<'_>) -> Result<(), String>,
    ) -> Result<(), ModelError> {
        let t0 = std::time::Instant::now();
        let mut values: Vec<(&str, ort::session::SessionInputValue<'_>)> =
            Vec::with_capacity(inputs.len());
        for input in inputs {
            match input {
                Input::F32(name, shape, data) => {
                    let t = TensorRef::from_array_view((shape.to_vec(), *data))
                        .map_err(|e| self.run_err(e))?;
                    values.push((name, t.into()));
                }
                Input::I64(name, shape, data) => {
                    let t = TensorRef::from_array_view((shape.to_vec(), *data))
                        .map_err(|e| self.run_err(e))?;
                    values.push((name, t.into()));
                }
            }
        }
        let path = self.path.clone();
        let before_run = t0.elapsed();
        let outs = self.session.run(values).map_err(|e| ModelError::Run {
            path: path.clone(),
            reason: e.to_string(),
        })?;
        let after_run = std::time::Instant::now();
        read(&outs).map_err(|reason| ModelError::Run { path, reason })?;
        timing::add(
            timing::Stage::OrtOverhead,
            (before_run + after_run.elapsed()).as_nanos() as u64,
        );
        Ok(())
    }
}

/// The named f32 output of a run: its shape and values.
fn f32_output<'a>(
    outs: &'a ort::session::SessionOutputs<'_>,
    name: &str,
) -> Result<(&'a [i64], &'a [f32]), String> {
    let v = outs
        .get(name)
        .ok_or_else(|| format!("no output `{name}`"))?;
    let (shape, data) = v
        .try_extract_tensor::<f32>()
        .map_err(|e| format!("output `{name}`: {e}"))?;
    Ok((&**shape, data))
}

/// Where [`OnnxModel::run_into`] writes one output: (name, shape, values).
pub type OutputInto<'a> = (&'a str, &'a mut Vec<usize>, &'a mut Vec<f32>);

/// One output tensor: shape and values.
pub type Output = (Vec<usize>, Vec<f32>);

/// One named input tensor: (name, shape, data).
pub enum Input<'a> {
    F32(&'a str, &'a [usize], &'a [f32]),
    I64(&'a str, &'a [usize], &'a [i64]),
}
