//! MoLoRA branches (`training/adamesh_train/expression/molora.py`): on every linear and conv1d weight W0 [m, ..]
//! outside the speech path, rank branches A_i [r_i, n] (Kaiming-uniform, bound 1/sqrt(n)), B_i [m, r_i] (zeros) and
//! gates g (ones); W = W0 + sum_i g_i (alpha / r_i) B_i A_i, viewed as W0's shape (a conv weight [m, c, k] is the
//! linear map of its [c * k] sliding window). Ranks are capped at min(m, n), as the toolkit does.

use super::model::{BaseWeights, HostTensors};
use super::AdaptError;
use candle_core::{Device, Tensor, Var};
use rand::rngs::StdRng;
use rand::Rng;
use std::collections::BTreeMap;

/// The mixture's ranks.
pub const DEFAULT_RANKS: [usize; 4] = [4, 8, 16, 32];
/// The branches' scale numerator (alpha / r_i).
pub const ALPHA: f64 = 8.0;
/// Module name prefixes that get no branches: the speech path (`molora.AUDIO_PATH`).
pub const AUDIO_PATH: [&str; 2] = ["down", "audio."];

/// A profile tensor: name, shape, values.
pub type NamedTensor = (String, Vec<usize>, Vec<f32>);

/// The branches of one layer.
pub struct Branches {
    /// The weight's shape (W0's).
    pub shape: Vec<usize>,
    pub ranks: Vec<usize>,
    pub a: Vec<Var>,
    pub b: Vec<Var>,
    pub gate: Var,
}

/// The adaptable layers of `base` (module names, weight shapes): every `<layer>.weight` of two or more
/// dimensions (the linear and conv1d layers; LayerNorm weights are vectors) whose name does not start with a
/// prefix in `skip`.
pub fn adaptable_layers(base: &BaseWeights, skip: &[&str]) -> Vec<(String, Vec<usize>)> {
    base.host
        .iter()
        .filter_map(|(k, (shape, _))| {
            let layer = k.strip_suffix(".weight")?;
            (shape.len() >= 2 && !skip.iter().any(|p| layer.starts_with(p)))
                .then(|| (layer.to_string(), shape.clone()))
        })
        .collect()
}

impl Branches {
    /// Branches for a weight of `shape` with `ranks`; A from `a_init` (row-major [r_i, n] each, as the toolkit's
    /// fixture gives them) or drawn from `rng`.
    pub fn new(
        shape: &[usize],
        ranks: &[usize],
        a_init: Option<&[Vec<f32>]>,
        rng: &mut StdRng,
    ) -> Result<Branches, AdaptError> {
        let m = shape[0];
        let n: usize = shape[1..].iter().product();
        let bound = 1.0 / (n as f32).sqrt();
        let mut out = Branches {
            shape: shape.to_vec(),
            ranks: Vec::new(),
            a: Vec::new(),
            b: Vec::new(),
            gate: Var::ones(ranks.len(), candle_core::DType::F32, &Device::Cpu)?,
        };
        for (i, &r) in ranks.iter().enumerate() {
            let r = r.min(m).min(n);
            let a = match a_init.and_then(|v| v.get(i)) {
                Some(v) if v.len() == r * n => v.clone(),
                Some(v) => {
                    return Err(AdaptError::Reference(format!(
                        "initial A{i} has {} values, expected {r} x {n}",
                        v.len()
                    )))
                }
                None => (0..r * n)
                    .map(|_| rng.random_range(-bound..bound))
                    .collect(),
            };
            out.a.push(Var::from_tensor(&Tensor::from_vec(
                a,
                (r, n),
                &Device::Cpu,
            )?)?);
            out.b
                .push(Var::zeros((m, r), candle_core::DType::F32, &Device::Cpu)?);
            out.ranks.push(r);
        }
        Ok(out)
    }

    /// sum_i g_i (alpha / r_i) B_i A_i, in W0's shape.
    pub fn delta(&self) -> Result<Tensor, AdaptError> {
        let mut d: Option<Tensor> = None;
        for (i, &r) in self.ranks.iter().enumerate() {
            let g = self.gate.as_tensor().narrow(0, i, 1)?;
            let t = self.b[i]
                .as_tensor()
                .matmul(self.a[i].as_tensor())?
                .broadcast_mul(&(g * (ALPHA / r as f64))?)?;
            d = Some(match d {
                Some(d) => (d + t)?,
                None => t,
            });
        }
        match d {
            Some(d) => Ok(d.reshape(self.shape.as_slice())?),
            None => Ok(Tensor::zeros(
                self.shape.as_slice(),
                candle_core::DType::F32,
                &Device::Cpu,
            )?),
        }
    }

    pub fn vars(&self) -> Vec<Var> {
        self.a
            .iter()
            .chain(&self.b)
            .cloned()
            .chain(std::iter::once(self.gate.clone()))
            .collect()
    }

    pub fn parameter_count(&self) -> usize {
        self.vars().iter().map(|v| v.elem_count()).sum()
    }

    /// The profile's tensors of this layer (`{layer}.lora.A{i}`, `B{i}`, `gate`), as the toolkit's `lora_tensors`.
    pub fn tensors(&self, layer: &str) -> Result<Vec<NamedTensor>, AdaptError> {
        let mut out = Vec::new();
        for (i, (a, b)) in self.a.iter().zip(&self.b).enumerate() {
            out.push((
                format!("{layer}.lora.A{i}"),
                a.dims().to_vec(),
                a.flatten_all()?.to_vec1()?,
            ));
            out.push((
                format!("{layer}.lora.B{i}"),
                b.dims().to_vec(),
                b.flatten_all()?.to_vec1()?,
            ));
        }
        out.push((
            format!("{layer}.lora.gate"),
            self.gate.dims().to_vec(),
            self.gate.flatten_all()?.to_vec1()?,
        ));
        Ok(out)
    }
}

/// Effective weights: W0 + delta on the adapted layers (tracked for backprop), W0 elsewhere.
pub fn effective(
    base: &BaseWeights,
    branches: &BTreeMap<String, Branches>,
) -> Result<BTreeMap<String, Tensor>, AdaptError> {
    let mut w = base.tensors.clone();
    for (layer, br) in branches {
        let k = format!("{layer}.weight");
        if let Some(w0) = base.tensors.get(&k) {
            let e = (w0 + br.delta()?)?;
            w.insert(k, e);
        }
    }
    Ok(w)
}

/// The merged weights (`merge_all`): every adapted layer's W0 + delta, detached, as host data.
pub fn merged(
    base: &BaseWeights,
    branches: &BTreeMap<String, Branches>,
) -> Result<HostTensors, AdaptError> {
    let mut out = BTreeMap::new();
    for (layer, br) in branches {
        let k = format!("{layer}.weight");
        if let Some(w0) = base.tensors.get(&k) {
            let e = (w0 + br.delta()?.detach())?;
            out.insert(k, (br.shape.clone(), e.flatten_all()?.to_vec1()?));
        }
    }
    Ok(out)
}
