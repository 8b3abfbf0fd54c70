//! The expression adapter's forward pass in candle, mirroring `ExpressionAdapter` of
//! `training/adamesh_train/expression/model.py` operation for operation (LayerNorm eps 1e-5, attention scaled by
//! 1/sqrt(head width), banded attention with the learned relative bias and the frames outside the band masked
//! out, causal depthwise conv in the audio path and decoder, "same" padding in the style encoder, the conv layers
//! as linear maps of their sliding windows). Layout: [batch, time, channels] throughout.

use super::AdaptError;
use crate::container::{Container, Data};
use candle_core::{DType, Device, Tensor, D};
use rand::rngs::StdRng;
use rand::Rng;
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::path::Path;

/// Output channels (ARKit blendshapes).
pub const N_OUT: usize = 52;
/// The weights container's role.
pub const WEIGHTS_ROLE: &str = "expression_weights";
/// The most elements one weight tensor of the adapter may have (the largest shipped one has 65 536).
const MAX_TENSOR_ELEMENTS: usize = 1 << 22;
/// Attention logits outside the band: exp() of it is exactly 0 in f32, as the toolkit's -inf.
const MASKED: f32 = -1e9;

/// `ExpressionConfig` of the toolkit (the weights container's `config` meta).
#[derive(Debug, Clone, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(default)]
pub struct ModelConfig {
    pub feature_dim: usize,
    pub width: usize,
    pub heads: usize,
    pub audio_layers: usize,
    pub decoder_layers: usize,
    pub style_layers: usize,
    pub conv_kernel: usize,
    pub band: usize,
    pub ff_mult: usize,
    pub identity_dim: usize,
    pub style_dim: usize,
    pub dropout: f64,
    pub use_identity: bool,
    pub use_style: bool,
}

impl Default for ModelConfig {
    fn default() -> Self {
        ModelConfig {
            feature_dim: 64,
            width: 128,
            heads: 4,
            audio_layers: 2,
            decoder_layers: 2,
            style_layers: 2,
            conv_kernel: 5,
            band: 4,
            ff_mult: 2,
            identity_dim: 128,
            style_dim: 128,
            dropout: 0.1,
            use_identity: true,
            use_style: true,
        }
    }
}

/// Named host tensors: name -> (shape, row-major values).
pub type HostTensors = BTreeMap<String, (Vec<usize>, Vec<f32>)>;

/// The pre-trained weights (`save_weights` of the toolkit), as host data and as candle tensors.
pub struct BaseWeights {
    pub cfg: ModelConfig,
    /// name -> (shape, values), sorted by name.
    pub host: HostTensors,
    pub tensors: BTreeMap<String, Tensor>,
    /// The toolkit's `weights_sha256`: sha256 over the sorted names and their little-endian f32 values.
    pub sha256: String,
}

fn weights_err(path: &Path, reason: impl Into<String>) -> AdaptError {
    AdaptError::Weights {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

impl BaseWeights {
    /// Reads `models/expression.weights.amdb` (or another `save_weights` container).
    pub fn load(path: &Path) -> Result<BaseWeights, AdaptError> {
        let c = Container::read(path).map_err(|e| weights_err(path, e.to_string()))?;
        Self::from_container(path, &c)
    }

    pub fn from_container(path: &Path, c: &Container) -> Result<BaseWeights, AdaptError> {
        if c.meta_str("role") != Some(WEIGHTS_ROLE) {
            return Err(weights_err(
                path,
                format!("role is {:?}, expected {WEIGHTS_ROLE}", c.meta.get("role")),
            ));
        }
        let cfg: ModelConfig = c
            .meta
            .get("config")
            .cloned()
            .map(serde_json::from_value)
            .transpose()
            .map_err(|e| weights_err(path, format!("config: {e}")))?
            .ok_or_else(|| weights_err(path, "no `config` meta"))?;
        if cfg.heads == 0 || !cfg.width.is_multiple_of(cfg.heads) || cfg.conv_kernel == 0 {
            return Err(weights_err(path, format!("unusable config {cfg:?}")));
        }
        let mut host = BTreeMap::new();
        let mut tensors = BTreeMap::new();
        let mut h = Sha256::new();
        for (name, t) in &c.tensors {
            let Data::F32(v) = &t.data else {
                return Err(weights_err(path, format!("tensor {name} is not f32")));
            };
            if v.len() > MAX_TENSOR_ELEMENTS || t.shape.iter().product::<usize>() != v.len() {
                return Err(weights_err(
                    path,
                    format!("tensor {name} has shape {:?}", t.shape),
                ));
            }
            if let Some(x) = v.iter().find(|x| !x.is_finite()) {
                return Err(weights_err(path, format!("tensor {name} holds {x}")));
            }
            if !name.contains(".lora_") {
                h.update(name.as_bytes());
                for x in v {
                    h.update(x.to_le_bytes());
                }
            }
            tensors.insert(
                name.clone(),
                Tensor::from_slice(v, t.shape.as_slice(), &Device::Cpu)?,
            );
            host.insert(name.clone(), (t.shape.clone(), v.clone()));
        }
        let sha256 = h.finalize().iter().map(|b| format!("{b:02x}")).collect();
        let w = BaseWeights {
            cfg,
            host,
            tensors,
            sha256,
        };
        w.check_shapes(path)?;
        Ok(w)
    }

    /// The shapes the forward pass relies on.
    fn check_shapes(&self, path: &Path) -> Result<(), AdaptError> {
        let c = &self.cfg;
        let (d, k) = (c.width, c.conv_kernel);
        let mut want: Vec<(String, Vec<usize>)> = vec![
            ("down.weight".into(), vec![d, c.feature_dim, 2]),
            ("cond.weight".into(), vec![d, c.identity_dim + c.style_dim]),
            ("head.weight".into(), vec![N_OUT, d]),
            ("identity_encoder.c1.weight".into(), vec![d, N_OUT, k]),
            ("identity_encoder.c2.weight".into(), vec![d, d, k]),
            (
                "identity_encoder.out.weight".into(),
                vec![c.identity_dim, d],
            ),
            ("style_encoder.inp.weight".into(), vec![d, N_OUT]),
            ("style_encoder.out.weight".into(), vec![c.style_dim, d]),
            ("identity_ref".into(), vec![c.identity_dim]),
            ("style_ref".into(), vec![c.style_dim]),
        ];
        let layers = (0..c.audio_layers)
            .map(|i| (format!("audio.{i}"), true))
            .chain((0..c.decoder_layers).map(|i| (format!("decoder.{i}"), true)))
            .chain((0..c.style_layers).map(|i| (format!("style_encoder.layers.{i}"), false)));
        for (p, banded) in layers {
            want.push((format!("{p}.ff1.l1.weight"), vec![c.ff_mult * d, d]));
            want.push((format!("{p}.ff2.l2.weight"), vec![d, c.ff_mult * d]));
            want.push((format!("{p}.att.qkv.weight"), vec![3 * d, d]));
            want.push((format!("{p}.conv.pw1.weight"), vec![2 * d, d]));
            want.push((format!("{p}.conv.dw.weight"), vec![d, 1, k]));
            if banded {
                want.push((format!("{p}.att.rel"), vec![c.heads, c.band + 1]));
            }
        }
        for (name, shape) in want {
            match self.host.get(&name) {
                Some((s, _)) if *s == shape => {}
                Some((s, _)) => {
                    return Err(weights_err(
                        path,
                        format!("{name} has shape {s:?}, the config needs {shape:?}"),
                    ))
                }
                None => return Err(weights_err(path, format!("no tensor {name}"))),
            }
        }
        Ok(())
    }
}

/// Train-mode dropout with its own seeded generator (the toolkit's `nn.Dropout`: zero with probability p, scale
/// the rest by 1 / (1 - p)).
pub struct Dropout {
    pub p: f32,
    pub rng: StdRng,
}

impl Dropout {
    fn apply(&mut self, x: &Tensor) -> Result<Tensor, AdaptError> {
        if self.p <= 0.0 {
            return Ok(x.clone());
        }
        let keep = 1.0 / (1.0 - self.p);
        // Bulk random words (the generator's block function, not a call per element): u < p * 2^32 drops.
        let mut words = vec![0u32; x.elem_count()];
        self.rng.fill(words.as_mut_slice());
        let cut = (f64::from(self.p) * 4_294_967_296.0) as u64;
        let mask: Vec<f32> = words
            .iter()
            .map(|&u| if u64::from(u) < cut { 0.0 } else { keep })
            .collect();
        Ok(x.mul(&Tensor::from_vec(mask, x.shape(), x.device())?)?)
    }
}

/// One forward pass over a set of (effective) weights.
pub struct Net<'a> {
    pub cfg: &'a ModelConfig,
    pub w: &'a BTreeMap<String, Tensor>,
    pub dropout: Option<&'a mut Dropout>,
}

type R<T> = Result<T, AdaptError>;

impl Net<'_> {
    fn t(&self, name: &str) -> R<&Tensor> {
        self.w.get(name).ok_or_else(|| AdaptError::Weights {
            path: "expression weights".into(),
            reason: format!("no tensor {name}"),
        })
    }

    fn drop(&mut self, x: Tensor) -> R<Tensor> {
        match self.dropout.as_deref_mut() {
            Some(d) => d.apply(&x),
            None => Ok(x),
        }
    }

    /// x [.., n] @ w [m, n]^T + b [m].
    fn affine(x: &Tensor, w: &Tensor, b: &Tensor) -> R<Tensor> {
        let dims = x.dims().to_vec();
        let n = *dims.last().unwrap_or(&0);
        let lead = x.elem_count() / n.max(1);
        let m = w.dim(0)?;
        let y = x.reshape((lead, n))?.matmul(&w.t()?)?.broadcast_add(b)?;
        let mut out = dims;
        if let Some(l) = out.last_mut() {
            *l = m;
        }
        Ok(y.reshape(out)?)
    }

    fn linear(&self, x: &Tensor, p: &str) -> R<Tensor> {
        Self::affine(
            x,
            self.t(&format!("{p}.weight"))?,
            self.t(&format!("{p}.bias"))?,
        )
    }

    fn norm(x: &Tensor) -> R<Tensor> {
        let mean = x.mean_keepdim(D::Minus1)?;
        let xc = x.broadcast_sub(&mean)?;
        let var = xc.sqr()?.mean_keepdim(D::Minus1)?;
        Ok(xc.broadcast_div(&(var + 1e-5)?.sqrt()?)?)
    }

    fn layer_norm(&self, x: &Tensor, p: &str) -> R<Tensor> {
        Ok(Self::norm(x)?
            .broadcast_mul(self.t(&format!("{p}.weight"))?)?
            .broadcast_add(self.t(&format!("{p}.bias"))?)?)
    }

    fn feed_forward(&mut self, x: &Tensor, p: &str) -> R<Tensor> {
        let y = self.linear(
            &self.layer_norm(x, &format!("{p}.norm"))?,
            &format!("{p}.l1"),
        )?;
        let y = self.drop(y.silu()?)?;
        let y = self.linear(&y, &format!("{p}.l2"))?;
        self.drop(y)
    }

    /// The relative position bias of `rel` [h, band + 1] over t frames, -1e9 outside t - band .. t: [1, h, t, t].
    fn band_bias(&self, p: &str, t: usize) -> R<Tensor> {
        let rel = self.t(&format!("{p}.rel"))?;
        let (h, nb) = rel.dims2()?;
        let band = nb - 1;
        let rel: Vec<f32> = rel.flatten_all()?.to_vec1()?;
        let mut v = vec![MASKED; h * t * t];
        for hi in 0..h {
            for q in 0..t {
                for k in q.saturating_sub(band)..=q {
                    v[(hi * t + q) * t + k] = rel[hi * nb + (q - k)];
                }
            }
        }
        Ok(Tensor::from_vec(v, (1, h, t, t), &Device::Cpu)?)
    }

    fn attention(&mut self, x: &Tensor, p: &str, banded: bool) -> R<Tensor> {
        let (b, t, d) = x.dims3()?;
        let h = self.cfg.heads;
        let dh = d / h;
        let qkv = self.linear(
            &self.layer_norm(x, &format!("{p}.norm"))?,
            &format!("{p}.qkv"),
        )?;
        let split = |i: usize| -> R<Tensor> {
            Ok(qkv
                .narrow(2, i * d, d)?
                .reshape((b, t, h, dh))?
                .transpose(1, 2)?
                .contiguous()?)
        };
        let (q, k, v) = (split(0)?, split(1)?, split(2)?);
        let mut att = (q.matmul(&k.t()?.contiguous()?)? / (dh as f64).sqrt())?;
        if banded {
            att = att.broadcast_add(&self.band_bias(p, t)?)?;
        }
        let att = candle_nn::ops::softmax(&att, D::Minus1)?;
        let y = att.matmul(&v)?.transpose(1, 2)?.reshape((b, t, d))?;
        let y = self.linear(&y, &format!("{p}.proj"))?;
        self.drop(y)
    }

    fn conv_module(&mut self, x: &Tensor, p: &str, causal: bool) -> R<Tensor> {
        let (_, t, d) = x.dims3()?;
        let k = self.cfg.conv_kernel;
        let y = self.linear(
            &self.layer_norm(x, &format!("{p}.norm"))?,
            &format!("{p}.pw1"),
        )?;
        let y = y
            .narrow(2, 0, d)?
            .mul(&candle_nn::ops::sigmoid(&y.narrow(2, d, d)?)?)?;
        let (l, r) = if causal {
            (k - 1, 0)
        } else {
            ((k - 1) / 2, k / 2)
        };
        let yp = y.pad_with_zeros(1, l, r)?;
        let w = self.t(&format!("{p}.dw.weight"))?.reshape((d, k))?;
        let mut acc = self
            .t(&format!("{p}.dw.bias"))?
            .reshape((1, 1, d))?
            .broadcast_as(y.shape())?
            .contiguous()?;
        for j in 0..k {
            acc = (acc
                + yp.narrow(1, j, t)?
                    .broadcast_mul(&w.narrow(1, j, 1)?.reshape(d)?)?)?;
        }
        let y = self.layer_norm(&acc, &format!("{p}.norm2"))?.silu()?;
        let y = self.linear(&y, &format!("{p}.pw2"))?;
        self.drop(y)
    }

    fn conformer(&mut self, x: &Tensor, p: &str, banded: bool, causal: bool) -> R<Tensor> {
        let x = (x + (self.feed_forward(x, &format!("{p}.ff1"))? * 0.5)?)?;
        let x = (&x + self.attention(&x, &format!("{p}.att"), banded)?)?;
        let x = (&x + self.conv_module(&x, &format!("{p}.conv"), causal)?)?;
        let x = (&x + (self.feed_forward(&x, &format!("{p}.ff2"))? * 0.5)?)?;
        self.layer_norm(&x, &format!("{p}.norm"))
    }

    /// A full conv1d (groups 1, stride 1, `pad` zeros each side) of x [B, T, C] with weight [m, C, k].
    fn conv_full(&self, x: &Tensor, p: &str, pad: usize) -> R<Tensor> {
        let (b, t, c) = x.dims3()?;
        let w = self.t(&format!("{p}.weight"))?;
        let (m, _, k) = w.dims3()?;
        let tout = (t + 2 * pad + 1).saturating_sub(k);
        let xp = x.pad_with_zeros(1, pad, pad)?;
        let cols = (0..k)
            .map(|j| xp.narrow(1, j, tout))
            .collect::<Result<Vec<_>, _>>()?;
        let u = Tensor::stack(&cols, 3)?.reshape((b, tout, c * k))?;
        Self::affine(&u, &w.reshape((m, c * k))?, self.t(&format!("{p}.bias"))?)
    }

    fn cond_norm(&self, x: &Tensor, p: &str, c: &Tensor) -> R<Tensor> {
        let g = self.linear(c, &format!("{p}.g"))?.unsqueeze(1)?;
        let b = self.linear(c, &format!("{p}.b"))?.unsqueeze(1)?;
        Ok(Self::norm(x)?.broadcast_mul(&g)?.broadcast_add(&b)?)
    }

    /// `IdentityEncoder`: track [B, T, 52] -> [B, I].
    pub fn identity(&mut self, track: &Tensor) -> R<Tensor> {
        if !self.cfg.use_identity {
            return Ok(Tensor::zeros(
                (track.dim(0)?, self.cfg.identity_dim),
                DType::F32,
                &Device::Cpu,
            )?);
        }
        let k = self.cfg.conv_kernel;
        let c = track.mean(1)?;
        let x = self.conv_full(track, "identity_encoder.c1", k / 2)?;
        let x = self.cond_norm(&x, "identity_encoder.n1", &c)?.relu()?;
        let x = self.conv_full(&x, "identity_encoder.c2", k / 2)?;
        let x = self.cond_norm(&x, "identity_encoder.n2", &c)?.relu()?;
        self.linear(&x.mean(1)?, "identity_encoder.out")
    }

    /// `StyleEncoder`: track [B, T, 52] -> [B, S].
    pub fn style(&mut self, track: &Tensor) -> R<Tensor> {
        if !self.cfg.use_style {
            return Ok(Tensor::zeros(
                (track.dim(0)?, self.cfg.style_dim),
                DType::F32,
                &Device::Cpu,
            )?);
        }
        let mut x = self.linear(track, "style_encoder.inp")?;
        for l in 0..self.cfg.style_layers {
            x = self.conformer(&x, &format!("style_encoder.layers.{l}"), false, false)?;
        }
        self.linear(&x.mean(1)?, "style_encoder.out")
    }

    /// The speech path: features [B, 2T, D] -> [B, T, d] (stride-2 conv, `in_norm`, audio Conformers).
    pub fn audio(&mut self, features: &Tensor) -> R<Tensor> {
        let (b, t2, dd) = features.dims3()?;
        let t = t2 / 2;
        let u = features
            .narrow(1, 0, 2 * t)?
            .reshape((b, t, 2, dd))?
            .transpose(2, 3)?
            .reshape((b, t, 2 * dd))?;
        let w = self.t("down.weight")?;
        let x = Self::affine(&u, &w.reshape((w.dim(0)?, 2 * dd))?, self.t("down.bias")?)?;
        let mut x = self.layer_norm(&x, "in_norm")?;
        for l in 0..self.cfg.audio_layers {
            x = self.conformer(&x, &format!("audio.{l}"), true, true)?;
        }
        Ok(x)
    }

    /// The rest of `decode`: audio-path output h [B, T, d], identity [B, I], style [B, S] (absolute vectors)
    /// -> blendshapes [B, T, 52].
    pub fn decode_audio(&mut self, h: &Tensor, identity: &Tensor, style: &Tensor) -> R<Tensor> {
        let c = self.linear(&Tensor::cat(&[identity, style], 1)?, "cond")?;
        let mut x = h.broadcast_add(&c.unsqueeze(1)?)?;
        for l in 0..self.cfg.decoder_layers {
            x = self.conformer(&x, &format!("decoder.{l}"), true, true)?;
        }
        Ok(candle_nn::ops::sigmoid(&self.linear(&x, "head")?)?)
    }
}
