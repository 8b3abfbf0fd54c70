//! `adamesh profile create`: a profile from ~10 s of reference speech and its face track. The pose style is
//! retrieved here (semantic-aware pose style matrix, nearest stored style by L1); the expression adaptation comes
//! from the toolkit's profile, stored together with it.

use super::{Profile, ProfileError};
use crate::audio::{resample::resample_all, wav, MODEL_RATE};
use crate::config::Config;
use crate::container::ContainerError;
use crate::error::Error;
use crate::model::{Manifest, Role};
use crate::pose::reference::{retrieve_pose_style, Retrieval};
use crate::safe_io::AtomicFile;
use crate::track::Track;
use std::path::Path;

/// What to make a profile from.
#[derive(Debug, Clone, Copy)]
pub struct CreateRequest<'a> {
    /// Reference speech (WAV, any rate and channel count).
    pub audio: &'a Path,
    /// Its face track (LiveLink Face CSV or the project's JSONL).
    pub track: &'a Path,
    /// The toolkit's expression profile for the same person.
    pub expression: Option<&'a Path>,
    /// Profile name; None: the output file's stem.
    pub name: Option<&'a str>,
    pub output: &'a Path,
}

/// A profile written by [`create`].
pub struct Created {
    pub name: String,
    pub retrieval: Retrieval,
    /// The profile holds the toolkit's expression adaptation.
    pub has_expression: bool,
    /// What the WAV decoder repaired in the reference speech, when anything.
    pub audio_warning: Option<String>,
}

impl Created {
    /// The line `adamesh profile create` prints.
    pub fn summary(&self, output: &Path, seconds: f64) -> String {
        let r = &self.retrieval;
        format!(
            "profile {} -> {}: pose style = database entry {} of {}{} (rule {}, matrix L1 {}, score {}), from {} \
             codes over {} of 512 clusters; expression: {}; {seconds:.2} s",
            self.name,
            output.display(),
            r.style.index,
            r.db_entries,
            r.family.as_ref().map(|f| format!(", family {f}")).unwrap_or_default(),
            r.rule,
            r.distance.map_or("n/a".into(), |d| format!("{d:.3}")),
            r.score.map_or("n/a".into(), |d| format!("{d:.3}")),
            r.codes,
            r.style.clusters.len(),
            if self.has_expression {
                "from the toolkit profile"
            } else {
                "none (neutral)"
            },
        )
    }
}

/// Makes the profile `req` asks for with the models of `cfg.models.dir` and writes it to `req.output`
/// (creating its folder). The output is opened first, through [`AtomicFile`]: a target that is not a regular
/// file (`/dev/full`, a symlink) is refused before any work, and the profile appears only complete (an error or
/// an interruption leaves `req.output` as it was).
pub fn create(cfg: &Config, req: &CreateRequest) -> Result<Created, Error> {
    if let Some(dir) = req.output.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|source| Error::Write {
            path: dir.to_path_buf(),
            source,
        })?;
    }
    let out = AtomicFile::create(req.output)
        .map_err(|e| ProfileError::Container(ContainerError::File(e)))?;
    let audio = wav::read_wav(req.audio)?;
    let audio_warning = (!audio.report.is_clean())
        .then(|| format!("{}: {}", req.audio.display(), audio.report.describe()));
    let samples_16k = resample_all(&audio.to_mono(), audio.sample_rate, MODEL_RATE)?;
    let track = Track::read(req.track)?;
    let expression = match req.expression {
        Some(p) => Some(read_expression(cfg, p)?),
        None => None,
    };
    let retrieval = retrieve_pose_style(
        &cfg.models.dir,
        &samples_16k,
        &track,
        cfg.runtime.intra_threads,
    )?;
    let name = req.name.map(str::to_string).unwrap_or_else(|| {
        req.output
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "profile".into())
    });
    Profile::write_combined(
        out,
        req.output,
        &name,
        expression.as_ref(),
        &retrieval.style,
        retrieval.dz,
        pose_meta(&retrieval),
    )?;
    Ok(Created {
        name,
        has_expression: expression.is_some(),
        retrieval,
        audio_warning,
    })
}

/// The toolkit's expression profile at `path`, checked to hold an adaptation of the manifest's expression model.
fn read_expression(cfg: &Config, path: &Path) -> Result<Profile, Error> {
    let profile = Profile::read(path)?;
    if !profile.has_expression() {
        return Err(ProfileError::Invalid {
            path: path.to_path_buf(),
            reason: "holds no expression adaptation".into(),
        }
        .into());
    }
    let manifest = Manifest::load(&cfg.models.dir)?;
    if let Some(e) = manifest.entry(Role::Expression) {
        profile.check_adapted_from(&e.sha256, &manifest.dir.join(&e.file))?;
    }
    Ok(profile)
}

/// The profile's meta entries about its pose part.
fn pose_meta(r: &Retrieval) -> serde_json::Map<String, serde_json::Value> {
    let mut meta = serde_json::Map::new();
    meta.insert("pose_db_sha256".into(), r.db_sha256.clone().into());
    meta.insert(
        "pose_distance".into(),
        r.distance.map_or(serde_json::Value::Null, Into::into),
    );
    meta.insert(
        "pose_score".into(),
        r.score.map_or(serde_json::Value::Null, Into::into),
    );
    meta.insert("pose_retrieval".into(), r.rule.into());
    meta.insert("pose_reference_codes".into(), r.codes.into());
    meta.insert(
        "created_by".into(),
        format!("adamesh {} profile create", env!("CARGO_PKG_VERSION")).into(),
    );
    meta
}
