//! `adamesh profile create`: a profile from ~10 s of reference speech and its face track. The pose style is
//! retrieved here (semantic-aware pose style matrix, nearest stored style by L1). The expression adaptation is
//! made here too ([`crate::adapt`]: MoLoRA on the bundled `expression.weights.amdb`, merged into a per-profile
//! expression ONNX, as the toolkit's `adapt` makes it), or taken from a toolkit profile (`--expression`).

use super::{Profile, ProfileError};
use crate::adapt::model::BaseWeights;
use crate::adapt::train::{adapt, reference_vectors, AdaptOptions, StepReport};
use crate::adapt::{onnx_merge, reference as adapt_ref};
use crate::audio::{resample::resample_all, wav, MODEL_RATE};
use crate::config::Config;
use crate::container::ContainerError;
use crate::container::{Container, Tensor};
use crate::error::Error;
use crate::model::{names, OnnxModel};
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
    /// The toolkit's expression profile for the same person (None: adapt here).
    pub expression: Option<&'a Path>,
    /// The expression adaptation's settings (used when `expression` is None).
    pub adapt: &'a AdaptOptions,
    /// Pre-trained expression weights; None: `expression.weights.amdb` in the models folder. When that file is
    /// absent (and no `expression` is given) the profile gets the pose style only.
    pub weights: Option<&'a Path>,
    /// Profile name; None: the output file's stem.
    pub name: Option<&'a str>,
    pub output: &'a Path,
}

/// The expression part of a created profile.
#[derive(Debug, Clone, PartialEq)]
pub enum ExpressionSource {
    /// None (the base model's neutral style): no `--expression` and no expression weights.
    None,
    /// Taken from a toolkit profile (`--expression`).
    Toolkit,
    /// Adapted here: steps run, seconds, the last step's loss.
    Adapted {
        steps: usize,
        seconds: f64,
        loss: f32,
    },
}

impl ExpressionSource {
    fn describe(&self) -> String {
        match self {
            ExpressionSource::None => "none (neutral)".into(),
            ExpressionSource::Toolkit => "from the toolkit profile".into(),
            ExpressionSource::Adapted {
                steps,
                seconds,
                loss,
            } => format!(
                "adapted here (MoLoRA, {steps} steps in {seconds:.1} s, last loss {loss:.4})"
            ),
        }
    }
}

/// A profile written by [`create`].
pub struct Created {
    pub name: String,
    pub retrieval: Retrieval,
    /// Where the profile's expression adaptation came from.
    pub expression: ExpressionSource,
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
            self.expression.describe(),
        )
    }
}

/// Makes the profile `req` asks for with the models of `cfg.models.dir` and writes it to `req.output`
/// (creating its folder). The output is opened first, through [`AtomicFile`]: a target that is not a regular
/// file (`/dev/full`, a symlink) is refused before any work, and the profile appears only complete (an error or
/// an interruption leaves `req.output` as it was).
/// `on_step` sees every adaptation step and returns false to stop (Ctrl-C): nothing is written then.
pub fn create(
    cfg: &Config,
    req: &CreateRequest,
    on_step: &mut dyn FnMut(&StepReport) -> bool,
) -> Result<Created, Error> {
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
    let name = req.name.map(str::to_string).unwrap_or_else(|| {
        req.output
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "profile".into())
    });
    let weights = req
        .weights
        .map(Path::to_path_buf)
        .unwrap_or_else(|| cfg.models.dir.join(WEIGHTS_FILE));
    let adapt_here = req.expression.is_none() && (req.weights.is_some() || weights.is_file());
    let prepared = if adapt_here {
        Some(prepare(cfg, &weights, &samples_16k, &track)?)
    } else {
        None
    };
    let trim_note = prepared.as_ref().and_then(|p| p.trim_note.clone());
    let retrieval = retrieve_pose_style(
        &cfg.models.dir,
        &samples_16k,
        &track,
        cfg.runtime.intra_threads,
    )?;
    let (expression, source) = match (req.expression, prepared) {
        (Some(p), _) => (Some(read_expression(cfg, p)?), ExpressionSource::Toolkit),
        (None, Some(prep)) => {
            let (p, src) = adapt_expression(prep, &name, req.adapt, on_step)?;
            (Some(p), src)
        }
        (None, None) => (None, ExpressionSource::None),
    };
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
        expression: source,
        retrieval,
        audio_warning: match (audio_warning, trim_note) {
            (Some(a), Some(t)) => Some(format!("{a}; {t}")),
            (a, t) => a.or(t),
        },
    })
}

/// The pre-trained weights' file name, next to the expression ONNX in the models folder.
pub const WEIGHTS_FILE: &str = "expression.weights.amdb";

/// Everything the adaptation needs, checked before the pose retrieval and the long part.
struct Prepared {
    base: BaseWeights,
    reference: crate::adapt::train::Reference,
    base_onnx: Vec<u8>,
    base_onnx_sha256: String,
    base_version: String,
    encoder_sha256: String,
    trim_note: Option<String>,
}

/// Checks the reference (not silence, audio and track of one recording, at least 3 s), runs the speech encoder
/// over the whole clip (as the toolkit's encoder wrapper does) and loads the weights, checked against the
/// manifest's expression ONNX.
fn prepare(
    cfg: &Config,
    weights: &Path,
    audio16k: &[f32],
    track: &Track,
) -> Result<Prepared, Error> {
    adapt_ref::check_not_silent(audio16k)?;
    let audio_s = audio16k.len() as f64 / f64::from(MODEL_RATE);
    // The lengths first (cheap, and a clear message before any model runs).
    adapt_ref::check_lengths(audio_s, track.len() as f64 / crate::track::FPS)?;
    let manifest = Manifest::load(&cfg.models.dir)?;
    let enc_path = manifest.verified_path(Role::SpeechEncoder)?;
    let mut encoder = OnnxModel::load(
        &enc_path,
        Some(Role::SpeechEncoder),
        cfg.runtime.intra_threads,
    )?;
    if audio16k.len() < encoder.info.receptive_field {
        return Err(Error::Reference(
            "reference audio is shorter than one encoder frame".into(),
        ));
    }
    let (_, feats) = encoder.run(
        &[(names::INPUT_VALUES, &[1, audio16k.len()], audio16k)],
        names::LAST_HIDDEN_STATE,
    )?;
    let d = encoder.info.feature_dim;
    let (reference, trim_note) = adapt_ref::align(&feats, d, audio_s, track)?;
    let base = BaseWeights::load(weights)?;
    let onnx_path = manifest.verified_path(Role::Expression)?;
    let base_onnx = std::fs::read(&onnx_path).map_err(|e| {
        crate::adapt::AdaptError::Onnx(format!("reading {}: {e}", onnx_path.display()))
    })?;
    onnx_merge::check_base(&base_onnx, &base).map_err(|e| {
        Error::Reference(format!(
            "{} does not match {}: {e}",
            weights.display(),
            onnx_path.display()
        ))
    })?;
    let base_model = OnnxModel::load_bytes(&onnx_path, &base_onnx, Some(Role::Expression), 1)?;
    let sha = |role: Role| {
        manifest
            .entry(role)
            .map(|e| e.sha256.clone())
            .unwrap_or_default()
    };
    Ok(Prepared {
        base,
        reference,
        base_onnx_sha256: sha(Role::Expression),
        base_version: base_model.info.version.clone(),
        base_onnx,
        encoder_sha256: sha(Role::SpeechEncoder),
        trim_note,
    })
}

/// Runs the adaptation and builds the expression profile as the toolkit's `make_profile` does: `identity` /
/// `style` offsets, `style_sequence`, the merged `expression_model`, the MoLoRA tensors and the same meta keys,
/// with `adaptation.made_by` naming this program.
fn adapt_expression(
    prep: Prepared,
    name: &str,
    opts: &AdaptOptions,
    on_step: &mut dyn FnMut(&StepReport) -> bool,
) -> Result<(Profile, ExpressionSource), Error> {
    let Prepared {
        base,
        reference,
        base_onnx,
        base_onnx_sha256,
        base_version,
        encoder_sha256,
        ..
    } = prep;
    let adapted = adapt(&base, &reference, opts, None, on_step)?;
    let (identity, style) = reference_vectors(&base, &adapted, &reference)?;
    let merged = crate::adapt::molora::merged(&base, &adapted.branches)?;
    let model_meta = vec![
        ("profile".to_string(), name.to_string()),
        ("base_model_sha256".to_string(), base_onnx_sha256.clone()),
    ];
    let model = onnx_merge::merge_onnx(&base_onnx, &merged, &model_meta)?;
    let model_sha: String =
        sha2::Digest::finalize(<sha2::Sha256 as sha2::Digest>::new_with_prefix(&model))
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect();
    let frames = reference.frames();
    let report = adapted.report(opts, frames);
    let mut meta = serde_json::Map::new();
    meta.insert("name".into(), name.into());
    meta.insert("base_weights_sha256".into(), base.sha256.clone().into());
    meta.insert("base_model_sha256".into(), base_onnx_sha256.into());
    meta.insert("encoder_sha256".into(), encoder_sha256.into());
    meta.insert("expression_model_sha256".into(), model_sha.into());
    meta.insert("expression_model_version".into(), base_version.into());
    meta.insert("adaptation".into(), report);
    meta.insert("identity_dim".into(), identity.len().into());
    meta.insert("style_dim".into(), style.len().into());
    meta.insert("fps".into(), 25.into());
    meta.insert(
        "inputs".into(),
        "identity/style are offsets from the base model's zero points; feed them as they are to the base \
         expression ONNX or to the embedded expression_model"
            .into(),
    );
    let mut c = Container::new(meta);
    c.insert("identity", Tensor::f32(vec![identity.len()], identity));
    c.insert("style", Tensor::f32(vec![style.len()], style));
    c.insert(
        "style_sequence",
        Tensor::f32(
            vec![frames, crate::adapt::model::N_OUT],
            reference.track.clone(),
        ),
    );
    c.insert("expression_model", Tensor::u8(model));
    for (layer, br) in &adapted.branches {
        for (k, shape, v) in br.tensors(layer)? {
            c.insert(&k, Tensor::f32(shape, v));
        }
    }
    let last = adapted.parts.last().map_or(f32::NAN, |p| p.loss);
    Ok((
        Profile { container: c },
        ExpressionSource::Adapted {
            steps: adapted.parts.len(),
            seconds: adapted.seconds,
            loss: last,
        },
    ))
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
