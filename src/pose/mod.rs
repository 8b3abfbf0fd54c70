//! The pose adapter in the runtime (AdaMesh Sec. 3.2): mel (rustfft) + encoder features -> Pose GPT (one VQ
//! code per token, rolling KV cache, seeded temperature/top-k sampling) -> causal VQ decoder -> head pose;
//! and the semantic-aware pose style matrix with L1 retrieval for profiles.

pub mod mel;
pub mod sampler;
pub mod stage;
pub mod style;

use crate::error::ModelError;
use crate::model::{Manifest, OnnxModel, Role};
pub use stage::{PoseGeometry, PoseSampling, PoseStage};
pub use style::{Clusters, StyleDb, StyleMatrix};

/// The pose models of a manifest.
pub struct PoseModels {
    pub gpt: OnnxModel,
    pub decoder: OnnxModel,
    pub db: StyleDb,
}

impl PoseModels {
    /// Loads the pose models if the manifest lists a Pose GPT (then the decoder and the style database are
    /// required too); `None` when it lists none (head pose stays neutral).
    pub fn load(manifest: &Manifest, threads: usize) -> Result<Option<PoseModels>, ModelError> {
        if manifest.entry(Role::PoseGpt).is_none() {
            return Ok(None);
        }
        let gpt_path = manifest.verified_path(Role::PoseGpt)?;
        let gpt = OnnxModel::load(&gpt_path, Some(Role::PoseGpt), threads)?;
        let dec_path = manifest.verified_path(Role::PoseVqDecoder)?;
        let decoder = OnnxModel::load(&dec_path, Some(Role::PoseVqDecoder), threads)?;
        let db_path = manifest.verified_path(Role::PoseStyles)?;
        let db = StyleDb::load(&db_path).map_err(|e| ModelError::Load {
            path: db_path.clone(),
            reason: e.to_string(),
        })?;
        let geo = PoseGeometry::read(&gpt, &decoder)?;
        if db.style_dim != geo.style_dim {
            return Err(ModelError::Contract {
                path: db_path,
                mismatch: format!(
                    "style embeddings are {} wide, the Pose GPT expects {}",
                    db.style_dim, geo.style_dim
                ),
            });
        }
        Ok(Some(PoseModels { gpt, decoder, db }))
    }

    /// A mel spectrogram with the Pose GPT's parameters (checked against the runtime's implementation).
    pub fn mel(&self) -> Result<mel::MelSpectrogram, ModelError> {
        let (g, p) = (&self.gpt.info, self.gpt.path.as_path());
        let bad = |m: String| ModelError::Contract {
            path: p.to_path_buf(),
            mismatch: m,
        };
        for (key, want) in [
            ("mel_n_fft", mel::N_FFT),
            ("mel_win", mel::WIN),
            ("mel_hop", mel::HOP),
        ] {
            let v: usize = g.meta_num(key, p)?;
            if v != want {
                return Err(bad(format!("{key} is {v}; the runtime's mel uses {want}")));
            }
        }
        for (key, want) in [
            ("mel_window", "hann_periodic"),
            ("mel_scale", "htk"),
            ("mel_norm", "none"),
            ("mel_log", "ln"),
        ] {
            let v = g.metadata.get(key).map(String::as_str).unwrap_or("");
            if v != want {
                return Err(bad(format!(
                    "{key} is {v:?}; the runtime's mel uses {want:?}"
                )));
            }
        }
        let bins: usize = g.meta_num("mel_bins", p)?;
        let fmin: f64 = g.meta_num("mel_fmin", p)?;
        let fmax: f64 = g.meta_num("mel_fmax", p)?;
        Ok(mel::MelSpectrogram::new(bins, fmin, fmax))
    }

    /// The Pose GPT's default sampling (metadata `temperature`, `top_k`) with `seed`.
    pub fn default_sampling(&self, seed: u64) -> PoseSampling {
        let p = self.gpt.path.as_path();
        PoseSampling {
            temperature: self.gpt.info.meta_num("temperature", p).unwrap_or(1.0),
            top_k: self.gpt.info.meta_num("top_k", p).unwrap_or(0),
            seed,
        }
    }
}
