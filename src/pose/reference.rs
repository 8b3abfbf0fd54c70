//! A reference clip's pose style (`adamesh profile create`): encoder features of the whole clip, their
//! clusters, the VQ encoder's latents of the clip's head pose, the style matrix (eq. 3), and the nearest
//! database entry by L1 (see [`super::style`] for the exact rules, shared with the toolkit).

use super::descriptor::PoseDescriptor;
use super::style::{dynamics, latent_labels, Clusters, StyleDb, StyleMatrix};
use crate::error::{Error, ModelError};
use crate::model::{names, Manifest, OnnxModel, Role};
use crate::profile::PoseStyle;
use crate::track::Track;
use std::path::Path;

/// The most reference audio accepted (the encoder runs over the whole clip at once).
pub const MAX_REFERENCE_SECONDS: f64 = 120.0;

/// The result of a retrieval.
pub struct Retrieval {
    pub style: PoseStyle,
    pub dz: usize,
    /// The style-matrix distance of the retrieved entry (`None`: no common cluster).
    pub distance: Option<f64>,
    /// Its `pose_descriptor` or `matrix+dynamics` score, where the database's rule uses one.
    pub score: Option<f64>,
    /// The rule that chose it: "pose_descriptor", "matrix+dynamics" or "matrix".
    pub rule: &'static str,
    pub codes: usize,
    pub family: Option<String>,
    pub db_sha256: String,
    pub db_entries: usize,
}

/// Computes the reference's style matrix and retrieves the nearest stored style. `audio16k`: mono 16 kHz.
pub fn retrieve_pose_style(
    models_dir: &Path,
    audio16k: &[f32],
    track: &Track,
    threads: usize,
) -> Result<Retrieval, Error> {
    let secs = audio16k.len() as f64 / 16000.0;
    if secs > MAX_REFERENCE_SECONDS {
        return Err(Error::Reference(format!(
            "reference audio is {secs:.0} s; use at most {MAX_REFERENCE_SECONDS:.0} s (about 10 s is enough)"
        )));
    }
    let manifest = Manifest::load(models_dir)?;
    let mut encoder = OnnxModel::load(
        &manifest.verified_path(Role::SpeechEncoder)?,
        Some(Role::SpeechEncoder),
        threads,
    )?;
    let mut vq = OnnxModel::load(
        &manifest.verified_path(Role::PoseVqEncoder)?,
        Some(Role::PoseVqEncoder),
        threads,
    )?;
    let clusters_path = manifest.verified_path(Role::SpeechClusters)?;
    let clusters =
        Clusters::load(&clusters_path, encoder.info.feature_dim).map_err(|e| ModelError::Load {
            path: clusters_path.clone(),
            reason: e.to_string(),
        })?;
    let db_path = manifest.verified_path(Role::PoseStyles)?;
    let db = StyleDb::load(&db_path).map_err(|e| ModelError::Load {
        path: db_path.clone(),
        reason: e.to_string(),
    })?;
    let w = vq
        .info
        .pose_vq_encoder()
        .map(|e| e.token_frames)
        .ok_or_else(|| ModelError::Contract {
            path: vq.path.clone(),
            mismatch: format!("role is {}, expected {}", vq.info.role, Role::PoseVqEncoder),
        })?;
    let dz = vq.info.feature_dim;
    if dz != db.dz {
        return Err(Error::Reference(format!(
            "pose style database {} has latents of width {}, the VQ encoder {} gives {dz}",
            db_path.display(),
            db.dz,
            vq.path.display()
        )));
    }
    let rf = encoder.info.receptive_field;
    if audio16k.len() < rf {
        return Err(Error::Reference(
            "reference audio is shorter than one encoder frame".into(),
        ));
    }
    let (shape, feats) = encoder.run(
        &[(names::INPUT_VALUES, &[1, audio16k.len()], audio16k)],
        names::LAST_HIDDEN_STATE,
    )?;
    let (fe, d) = (shape.get(1).copied().unwrap_or(0), encoder.info.feature_dim);
    let n = (fe / 2).min(track.len()) / w;
    if n == 0 {
        return Err(Error::Reference(format!(
            "reference too short: {fe} encoder frames and {} track frames make no {w}-frame pose code",
            track.len()
        )));
    }
    let frame_clusters: Vec<usize> = feats[..2 * n * w * d]
        .chunks_exact(d)
        .map(|f| clusters.assign(f))
        .collect();
    let pose: Vec<f32> = track.head[..n * w]
        .iter()
        .flat_map(|h| [h.pitch, h.yaw, h.roll])
        .collect();
    let (lshape, latents) = vq.run(&[(names::POSE, &[1, n * w, 3], &pose)], names::LATENTS)?;
    if lshape.get(1).copied() != Some(n) || latents.len() != n * dz {
        return Err(Error::ModelOutput(format!(
            "VQ encoder returned shape {lshape:?} for {} pose frames",
            n * w
        )));
    }
    let labels = latent_labels(&frame_clusters, n, w);
    let m = StyleMatrix::from_latents(&latents, &labels, dz);
    let head: Vec<[f32; 3]> = track.head[..n * w]
        .iter()
        .map(|h| [h.pitch, h.yaw, h.roll])
        .collect();
    let descriptor = PoseDescriptor::from_clips(&[&head]);
    let found = db.retrieve_by_rule(&m, &dynamics(&latents, dz), descriptor.as_ref());
    let idx = found.index;
    Ok(Retrieval {
        style: PoseStyle {
            embedding: db.embedding(idx).to_vec(),
            index: idx as i64,
            clusters: m.clusters.clone(),
            vectors: m.vectors.clone(),
        },
        dz,
        distance: found.distances.get(idx).copied().flatten(),
        score: found.scores.as_ref().map(|s| s[idx]),
        rule: found.rule,
        codes: n,
        family: db
            .family
            .get(idx)
            .and_then(|&f| db.families.get(f.max(0) as usize).cloned()),
        db_sha256: db.sha256.clone(),
        db_entries: db.len(),
    })
}
