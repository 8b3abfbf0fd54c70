//! The adaptation loop, mirroring the toolkit's `adapt()` (train.py) with `cmd_adapt`'s defaults: MoLoRA
//! branches on every layer outside the speech path, everything else frozen; Adam (lr 2e-3, betas 0.9 / 0.999,
//! eps 1e-8, no weight decay); each step a batch of 8 random 48-frame crops of the reference (features 2 x 48
//! frames); the identity and style references are the whole reference track; train-mode dropout (p from the
//! config); the loss of [`super::loss::expression_loss`] with lip weight 10 and bilabial weight 300 on the
//! sealed frames of each crop; at most 60 steps or 60 s.
//!
//! Exact shortcuts (the same numbers, less work):
//! - The speech path has no branches and nothing trainable, so it runs outside the autodiff graph. Without
//!   dropout its output depends on the crop start only and is computed once per start; with dropout (the
//!   default, as in the toolkit) it runs every step with fresh masks.
//! - Without dropout the 8 copies of the reference give one identity and one style vector; they are computed
//!   once per step at batch 1 and broadcast (the gradient sums over the batch either way). The identity encoder
//!   has no dropout, so it always runs at batch 1.
//!
//! The random stream (crop starts, dropout masks, initial A) is the Rust `StdRng` seeded with `seed`, not
//! numpy's: a run is reproducible for a seed, but it is not the toolkit's run of that seed. [`Injected`] replays
//! the toolkit's crops and initial A exactly (the golden test).

use super::loss::{expression_loss, sealed_mask, Parts};
use super::model::{BaseWeights, Dropout, Net, N_OUT};
use super::molora::{adaptable_layers, effective, Branches, AUDIO_PATH, DEFAULT_RANKS};
use super::AdaptError;
use candle_core::{Device, Tensor, Var};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use std::collections::BTreeMap;
use std::time::Instant;

/// Settings of one adaptation (defaults: the toolkit's `adamesh_train.expression adapt`).
#[derive(Debug, Clone, PartialEq)]
pub struct AdaptOptions {
    pub steps: usize,
    pub lr: f64,
    pub crop: usize,
    pub batch: usize,
    pub seed: u64,
    pub lip_weight: f64,
    pub bilabial_weight: f64,
    /// Train-mode dropout (the toolkit's behaviour); off for the golden replay.
    pub dropout: bool,
    pub ranks: Vec<usize>,
    /// Stop after the step that passes this many seconds.
    pub time_limit_s: f64,
}

impl Default for AdaptOptions {
    fn default() -> Self {
        AdaptOptions {
            steps: 60,
            lr: 2e-3,
            crop: 48,
            batch: 8,
            seed: 0,
            lip_weight: 10.0,
            bilabial_weight: 300.0,
            dropout: true,
            ranks: DEFAULT_RANKS.to_vec(),
            time_limit_s: 60.0,
        }
    }
}

/// The reference: encoder features [2T, D] (50 Hz) and the face track [T, 52] (25 fps), aligned.
#[derive(Debug, Clone)]
pub struct Reference {
    pub features: Vec<f32>,
    pub feature_dim: usize,
    pub track: Vec<f32>,
}

impl Reference {
    pub fn frames(&self) -> usize {
        self.track.len() / N_OUT
    }
}

/// Replayed randomness: the initial A of every branch (layer -> [A0, A1, ..] row-major) and every step's crop
/// starts.
#[derive(Debug, Clone, Default)]
pub struct Injected {
    pub a: BTreeMap<String, Vec<Vec<f32>>>,
    pub starts: Vec<Vec<usize>>,
}

/// What the loop reports after each step.
#[derive(Debug, Clone, Copy)]
pub struct StepReport {
    pub step: usize,
    pub steps: usize,
    pub parts: Parts,
    pub seconds: f64,
}

/// The result: the branches, per-step losses and a report for the profile's `adaptation` meta.
pub struct Adapted {
    pub branches: BTreeMap<String, Branches>,
    pub parts: Vec<Parts>,
    pub seconds: f64,
    pub trainable_parameters: usize,
    pub stopped_by_time: bool,
}

impl Adapted {
    /// The toolkit's report keys (`adapt()`'s `report`), plus `made_by`.
    pub fn report(&self, opts: &AdaptOptions, reference_frames: usize) -> serde_json::Value {
        let last: Vec<f32> = self.parts.iter().rev().take(25).map(|p| p.l1).collect();
        let final_l1 = last.iter().sum::<f32>() / last.len().max(1) as f32;
        serde_json::json!({
            "mode": "molora",
            "ranks": opts.ranks,
            "trainable_parameters": self.trainable_parameters,
            "steps": self.parts.len(),
            "seconds": (self.seconds * 10.0).round() / 10.0,
            "final_l1": final_l1,
            "reference_frames": reference_frames,
            "lr": opts.lr,
            "lip_weight": opts.lip_weight,
            "skip": AUDIO_PATH,
            "seed": opts.seed,
            "dropout": opts.dropout,
            "made_by": format!("adamesh {} (Rust, candle)", env!("CARGO_PKG_VERSION")),
        })
    }
}

/// The whole reference track as a [1, T, 52] tensor.
fn track_tensor(r: &Reference) -> Result<Tensor, AdaptError> {
    Ok(Tensor::from_slice(
        &r.track,
        (1, r.frames(), N_OUT),
        &Device::Cpu,
    )?)
}

/// Runs the adaptation. `on_step` sees every step and returns false to stop (Ctrl-C): the result is then
/// [`AdaptError::Interrupted`].
pub fn adapt(
    base: &BaseWeights,
    reference: &Reference,
    opts: &AdaptOptions,
    inject: Option<&Injected>,
    mut on_step: impl FnMut(&StepReport) -> bool,
) -> Result<Adapted, AdaptError> {
    let cfg = &base.cfg;
    let frames = reference.frames();
    if reference.feature_dim != cfg.feature_dim {
        return Err(AdaptError::Reference(format!(
            "features are {} wide, the expression model expects {}",
            reference.feature_dim, cfg.feature_dim
        )));
    }
    if reference.features.len() < 2 * frames * cfg.feature_dim || frames < 2 {
        return Err(AdaptError::Reference(format!(
            "{frames} track frames need {} feature frames, got {}",
            2 * frames,
            reference.features.len() / cfg.feature_dim.max(1)
        )));
    }
    let crop = opts.crop.min(frames);
    let mut rng = StdRng::seed_from_u64(opts.seed);
    let mut branches = BTreeMap::new();
    for (layer, shape) in adaptable_layers(base, &AUDIO_PATH) {
        let a = inject.and_then(|i| i.a.get(&layer)).map(Vec::as_slice);
        if inject.is_some() && a.is_none() {
            return Err(AdaptError::Reference(format!(
                "injected initial A lacks layer {layer}"
            )));
        }
        branches.insert(layer, Branches::new(&shape, &opts.ranks, a, &mut rng)?);
    }
    let vars: Vec<Var> = branches.values().flat_map(Branches::vars).collect();
    let trainable_parameters = vars.iter().map(|v| v.elem_count()).sum();
    let mut opt = AdamW::new(
        vars,
        ParamsAdamW {
            lr: opts.lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 0.0,
        },
    )?;
    let mut dropout = opts.dropout.then(|| Dropout {
        p: cfg.dropout as f32,
        rng: StdRng::seed_from_u64(opts.seed ^ 0x5eed_d0d0),
    });
    let d = cfg.feature_dim;
    let feats = Tensor::from_slice(
        &reference.features[..2 * frames * d],
        (1, 2 * frames, d),
        &Device::Cpu,
    )?;
    let track = track_tensor(reference)?;
    let sealed: Vec<f32> = sealed_mask(&reference.track)
        .into_iter()
        .map(|b| f32::from(u8::from(b)))
        .collect();
    let mut audio_cache: BTreeMap<usize, Tensor> = BTreeMap::new();
    let t0 = Instant::now();
    let mut parts = Vec::new();
    let mut stopped_by_time = false;
    for step in 1..=opts.steps {
        let starts: Vec<usize> = match inject {
            Some(i) => {
                let s = i.starts.get(step - 1).ok_or_else(|| {
                    AdaptError::Reference(format!("injected crops end before step {step}"))
                })?;
                if s.len() != opts.batch || s.iter().any(|&s| s + crop > frames) {
                    return Err(AdaptError::Reference(format!(
                        "injected crops of step {step} are {s:?} (batch {}, {frames} frames)",
                        opts.batch
                    )));
                }
                s.clone()
            }
            None => (0..opts.batch)
                .map(|_| rng.random_range(0..=frames - crop))
                .collect(),
        };
        let weights = effective(base, &branches)?;
        let mut target = Vec::with_capacity(opts.batch * crop * N_OUT);
        let mut mask = Vec::with_capacity(opts.batch * crop);
        for &s in &starts {
            target.extend_from_slice(&reference.track[s * N_OUT..(s + crop) * N_OUT]);
            mask.extend_from_slice(&sealed[s..s + crop]);
        }
        let target = Tensor::from_vec(target, (opts.batch, crop, N_OUT), &Device::Cpu)?;
        let mask = Tensor::from_vec(mask, (opts.batch, crop), &Device::Cpu)?;
        let h =
            match &mut dropout {
                // Train mode: the 8 crops in one batch, fresh masks each step.
                Some(dr) => {
                    let crops = starts
                        .iter()
                        .map(|&s| feats.narrow(1, 2 * s, 2 * crop))
                        .collect::<Result<Vec<_>, _>>()?;
                    Net {
                        cfg,
                        w: &base.tensors,
                        dropout: Some(dr),
                    }
                    .audio(&Tensor::cat(&crops, 0)?)?
                }
                // No dropout: the speech path's output of a crop depends on its start only.
                None => {
                    let mut rows = Vec::with_capacity(starts.len());
                    for &s in &starts {
                        let h =
                            match audio_cache.entry(s) {
                                std::collections::btree_map::Entry::Occupied(e) => e.get().clone(),
                                std::collections::btree_map::Entry::Vacant(e) => e
                                    .insert(
                                        Net {
                                            cfg,
                                            w: &base.tensors,
                                            dropout: None,
                                        }
                                        .audio(&feats.narrow(1, 2 * s, 2 * crop)?)?,
                                    )
                                    .clone(),
                            };
                        rows.push(h);
                    }
                    Tensor::cat(&rows, 0)?
                }
            }
            .detach();
        let mut net = Net {
            cfg,
            w: &weights,
            dropout: dropout.as_mut(),
        };
        let identity = net
            .identity(&track)?
            .broadcast_as((opts.batch, cfg.identity_dim))?;
        let style = if net.dropout.is_some() {
            let tr = track
                .broadcast_as((opts.batch, frames, N_OUT))?
                .contiguous()?;
            net.style(&tr)?
        } else {
            net.style(&track)?
                .broadcast_as((opts.batch, cfg.style_dim))?
        };
        let pred = net.decode_audio(&h, &identity.contiguous()?, &style.contiguous()?)?;
        let (loss, p) =
            expression_loss(&pred, &target, &mask, opts.lip_weight, opts.bilabial_weight)?;
        if !p.loss.is_finite() {
            return Err(AdaptError::Diverged { step, loss: p.loss });
        }
        opt.backward_step(&loss)?;
        parts.push(p);
        let seconds = t0.elapsed().as_secs_f64();
        if !on_step(&StepReport {
            step,
            steps: opts.steps,
            parts: p,
            seconds,
        }) {
            return Err(AdaptError::Interrupted(step));
        }
        if seconds > opts.time_limit_s {
            stopped_by_time = true;
            break;
        }
    }
    Ok(Adapted {
        branches,
        parts,
        seconds: t0.elapsed().as_secs_f64(),
        trainable_parameters,
        stopped_by_time,
    })
}

/// The profile's `identity` and `style` tensors: the adapted encoders (eval mode) on the whole reference track,
/// as offsets from the model's zero points (`identity_ref`, `style_ref`), as `make_profile` computes them.
pub fn reference_vectors(
    base: &BaseWeights,
    adapted: &Adapted,
    reference: &Reference,
) -> Result<(Vec<f32>, Vec<f32>), AdaptError> {
    let weights = effective(base, &adapted.branches)?;
    let mut net = Net {
        cfg: &base.cfg,
        w: &weights,
        dropout: None,
    };
    let track = track_tensor(reference)?;
    let zero = |name: &str| -> Result<Tensor, AdaptError> {
        base.tensors
            .get(name)
            .cloned()
            .ok_or_else(|| AdaptError::Weights {
                path: "expression weights".into(),
                reason: format!("no tensor {name}"),
            })
    };
    let i = (net.identity(&track)?.squeeze(0)? - zero("identity_ref")?)?;
    let s = (net.style(&track)?.squeeze(0)? - zero("style_ref")?)?;
    Ok((i.to_vec1()?, s.to_vec1()?))
}
