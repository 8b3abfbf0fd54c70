//! The pose adapter in the runtime (AdaMesh Sec. 3.2): mel (rustfft) + encoder features -> Pose GPT (one VQ
//! code per token, rolling KV cache, seeded temperature/top-k sampling) -> causal VQ decoder -> head pose;
//! and the semantic-aware pose style matrix with L1 retrieval for profiles.

pub mod descriptor;
pub mod mel;
pub mod reference;
pub mod sampler;
pub mod stage;
pub mod style;

use crate::error::ModelError;
use crate::model::{Manifest, OnnxModel, Role};
pub use stage::{pose_pair, take_pose, PoseFrame, PoseInput, PoseSampling, PoseStage};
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
        let (geo, _) = pose_pair(&gpt, &decoder)?;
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

    /// The Pose GPT's typed contract info.
    fn gpt_info(&self) -> Result<&crate::model::contract::PoseGptInfo, ModelError> {
        self.gpt
            .info
            .pose_gpt()
            .ok_or_else(|| ModelError::Contract {
                path: self.gpt.path.clone(),
                mismatch: format!("role is {}, expected {}", self.gpt.info.role, Role::PoseGpt),
            })
    }

    /// A mel spectrogram with the Pose GPT's parameters (checked against the runtime's implementation).
    pub fn mel(&self) -> Result<mel::MelSpectrogram, ModelError> {
        let m = &self.gpt_info()?.mel;
        let bad = |m: String| ModelError::Contract {
            path: self.gpt.path.clone(),
            mismatch: m,
        };
        for (key, v, want) in [
            ("mel_n_fft", m.n_fft, mel::N_FFT),
            ("mel_win", m.win, mel::WIN),
            ("mel_hop", m.hop, mel::HOP),
        ] {
            if v != want {
                return Err(bad(format!("{key} is {v}; the runtime's mel uses {want}")));
            }
        }
        for (key, v, want) in [
            ("mel_window", &m.window, "hann_periodic"),
            ("mel_scale", &m.scale, "htk"),
            ("mel_norm", &m.norm, "none"),
            ("mel_log", &m.log, "ln"),
        ] {
            if v != want {
                return Err(bad(format!(
                    "{key} is {v:?}; the runtime's mel uses {want:?}"
                )));
            }
        }
        Ok(mel::MelSpectrogram::new(m.bins, m.fmin, m.fmax))
    }

    /// The Pose GPT's default sampling (metadata `temperature`, `top_k`) with `seed`.
    pub fn default_sampling(&self, seed: u64) -> PoseSampling {
        let g = self.gpt.info.pose_gpt();
        PoseSampling {
            temperature: g.and_then(|g| g.temperature).unwrap_or(1.0),
            top_k: g.and_then(|g| g.top_k).unwrap_or(0),
            seed,
        }
    }
}
