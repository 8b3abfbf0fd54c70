//! Personal profiles: the expression adaptation (made by `adamesh profile create` ([`crate::adapt`]) or by the
//! toolkit, `python -m adamesh_train.expression adapt`) and the pose style retrieved for the person (`adamesh
//! profile create`), in one checksummed
//! [`Container`] file. Loading a profile never executes code.
//!
//! Tensors (all optional unless marked):
//! - `identity` f32 [I], `style` f32 [S] (required for an expression adaptation): the values of the expression
//!   model's `identity` / `style` inputs (offsets from the model's neutral zero points).
//! - `expression_model` u8: a complete expression ONNX with the person's MoLoRA branches merged, with the base
//!   model's inputs, outputs and zero points; absent = the base model with this identity/style.
//! - `style_sequence` f32 [T, 52]: the reference track (kept for inspection and re-adaptation).
//! - `pose_style` f32 [E]: the pose style embedding fed to Pose GPT (the retrieved database entry's).
//! - `pose_style_index` i64 [1]: the retrieved database entry; `pose_style_clusters` i64 [K] and
//!   `pose_style_vectors` f32 [K, dz]: the reference's own semantic-aware pose style matrix (observed clusters).
//!
//! Meta: `name`, `base_model_sha256` (the expression model it was adapted from), `encoder_sha256`, and
//! `pose_db_sha256` for the pose part.
//!
//! Values: every f32 tensor must be finite and within ±[`MAX_PROFILE_VALUE`], checked when a profile is read
//! and before one is written (a profile that breaks the rule is refused with the tensor's name, never used or
//! stored).

pub mod create;

use crate::container::{Container, ContainerError, Data, Tensor};
use crate::error::ModelError;
use crate::model::{OnnxModel, Role};
use crate::safe_io::AtomicFile;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum ProfileError {
    #[error(transparent)]
    Container(#[from] ContainerError),
    #[error("profile {path}: {reason}")]
    Invalid { path: PathBuf, reason: String },
    #[error("profile {path}: its merged expression model does not load")]
    Model {
        path: PathBuf,
        #[source]
        source: ModelError,
    },
    #[error("profile {path}: pose style is {width} wide, the Pose GPT expects {expected} (made for other pose models?)")]
    PoseStyleWidth {
        path: PathBuf,
        width: usize,
        expected: usize,
    },
}

/// The largest magnitude accepted for a profile's f32 values. The shipped profiles stay within 12 (identity and
/// style within 2.2, the pose style embedding within 0.2, its latent vectors within 12, the MoLoRA factors
/// within 1.1); 100 leaves room for other people and models while refusing absurd values (1e38 was used as is).
pub const MAX_PROFILE_VALUE: f32 = 100.0;

/// The first f32 tensor of `c` with a non-finite value or one beyond ±[`MAX_PROFILE_VALUE`], as a reason.
fn check_values(c: &Container) -> Result<(), String> {
    for (name, t) in &c.tensors {
        let Data::F32(v) = &t.data else { continue };
        if let Some((i, x)) = v
            .iter()
            .enumerate()
            .find(|(_, x)| !(x.is_finite() && x.abs() <= MAX_PROFILE_VALUE))
        {
            return Err(format!(
                "tensor `{name}` holds {x:?} at index {i}; values must be finite and within ±{MAX_PROFILE_VALUE}"
            ));
        }
    }
    Ok(())
}

/// The pose part of a profile.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseStyle {
    pub embedding: Vec<f32>,
    pub index: i64,
    pub clusters: Vec<i64>,
    pub vectors: Vec<f32>,
}

/// A profile file as read (validated, not yet bound to models).
#[derive(Debug, Clone)]
pub struct Profile {
    pub container: Container,
}

impl Profile {
    pub fn read(path: &Path) -> Result<Profile, ProfileError> {
        let container = Container::read(path)?;
        let p = Profile { container };
        check_values(&p.container).map_err(|r| p.invalid(r))?;
        if p.container.has("expression_model") && !p.has_expression() {
            return Err(p.invalid("has `expression_model` without `identity`/`style`"));
        }
        if !p.has_expression() && !p.container.has("pose_style") {
            return Err(p.invalid("holds neither an expression adaptation nor a pose style"));
        }
        Ok(p)
    }

    fn invalid(&self, reason: impl Into<String>) -> ProfileError {
        ProfileError::Invalid {
            path: self.container.path.clone(),
            reason: reason.into(),
        }
    }

    pub fn path(&self) -> &Path {
        &self.container.path
    }

    pub fn name(&self) -> String {
        self.container
            .meta_str("name")
            .map(str::to_string)
            .unwrap_or_else(|| {
                self.path()
                    .file_stem()
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_default()
            })
    }

    pub fn has_expression(&self) -> bool {
        self.container.has("identity") || self.container.has("style")
    }

    pub fn pose_style(&self) -> Result<Option<PoseStyle>, ProfileError> {
        if !self.container.has("pose_style") {
            return Ok(None);
        }
        let c = &self.container;
        let (_, emb) = c.f32("pose_style")?;
        let index = c.i64("pose_style_index")?.1.first().copied().unwrap_or(-1);
        let clusters = if c.has("pose_style_clusters") {
            c.i64("pose_style_clusters")?.1.to_vec()
        } else {
            Vec::new()
        };
        let vectors = if c.has("pose_style_vectors") {
            c.f32("pose_style_vectors")?.1.to_vec()
        } else {
            Vec::new()
        };
        Ok(Some(PoseStyle {
            embedding: emb.to_vec(),
            index,
            clusters,
            vectors,
        }))
    }

    /// Checks that the expression adaptation was made from the expression model `model` of sha256 `sha256`
    /// (meta `base_model_sha256`; a profile without it, or an unknown `sha256` (empty), passes).
    pub fn check_adapted_from(&self, sha256: &str, model: &Path) -> Result<(), ProfileError> {
        match self.container.meta_str("base_model_sha256") {
            Some(s) if !sha256.is_empty() && !s.eq_ignore_ascii_case(sha256) => Err(self.invalid(format!(
                "was adapted from expression model sha256 {s}, but {} is {sha256}; adapt it again for this model",
                model.display()
            ))),
            _ => Ok(()),
        }
    }

    /// Binds the expression part to the loaded base model: checks the widths of `identity` / `style` against the
    /// model's inputs and the base sha256, and loads the merged model if there is one (slow: do it off the
    /// inference thread).
    pub fn expression_for(
        &self,
        base: &ExpressionBase,
        threads: usize,
    ) -> Result<Option<ExpressionProfile>, ProfileError> {
        if !self.has_expression() {
            return Ok(None);
        }
        self.check_adapted_from(&base.sha256, &base.path)?;
        let mut conditioning = BTreeMap::new();
        for (name, &width) in &base.info.conditioning {
            let v = self.container.f32_len(name, width)?;
            if v.iter().any(|x| !x.is_finite()) {
                return Err(self.invalid(format!("`{name}` has non-finite values")));
            }
            conditioning.insert(name.clone(), v.to_vec());
        }
        let model = if self.container.has("expression_model") {
            let bytes = self.container.u8("expression_model")?;
            let label = self.path().join("expression_model");
            let mut m = OnnxModel::load_bytes(&label, bytes, Some(Role::Expression), threads)
                .map_err(|source| ProfileError::Model {
                    path: self.path().to_path_buf(),
                    source,
                })?;
            if m.info.context != base.info.context
                || m.info.feature_dim != base.info.feature_dim
                || m.info.conditioning != base.info.conditioning
            {
                return Err(self.invalid(
                    "its merged expression model's contract (context, feature width, conditioning) differs \
                     from the base model's",
                ));
            }
            // Its first run's lazy work here, on the binding thread, not in the inference thread's switch.
            if let Err(e) =
                crate::pipeline::expression::warm_up_window(&mut m, base.info.context + 1)
            {
                log::warn!(
                    "profile {}: warming up its merged model: {}",
                    self.path().display(),
                    crate::error::chain(&e)
                );
            }
            Some(m)
        } else {
            None
        };
        let step_model = match (&model, &base.step) {
            (Some(_), Some(src)) => {
                let bytes = self.container.u8("expression_model")?;
                match self.step_model(bytes, src, threads) {
                    Ok(m) => Some(m),
                    Err(e) => {
                        log::warn!(
                            "profile {}: its merged model runs in windows (no step graph: {})",
                            self.path().display(),
                            crate::error::chain(&e)
                        );
                        None
                    }
                }
            }
            _ => None,
        };
        Ok(Some(ExpressionProfile {
            name: self.name(),
            conditioning,
            model,
            step_model,
        }))
    }

    /// The base step graph `src` with the weights of this profile's merged model `merged`.
    fn step_model(
        &self,
        merged: &[u8],
        src: &crate::pipeline::expression_step::StepSource,
        threads: usize,
    ) -> Result<OnnxModel, ModelError> {
        let label = self.path().join("expression_model.step");
        let step =
            crate::pipeline::expression_step::with_parent_weights(&src.read()?, merged, &label)?;
        let mut m = OnnxModel::load_bytes(&label, &step, Some(Role::ExpressionStep), threads)?;
        crate::pipeline::expression_step::warm_up(&mut m)?;
        Ok(m)
    }

    /// Writes a profile that holds `pose` and, when given, the tensors of an expression profile from the
    /// toolkit (kept byte for byte), through `out` (the [`AtomicFile`] of `path`). Refuses, writing nothing,
    /// when a value is non-finite or beyond ±[`MAX_PROFILE_VALUE`] (a NaN pose style is never stored).
    pub fn write_combined(
        out: AtomicFile,
        path: &Path,
        name: &str,
        expression: Option<&Profile>,
        pose: &PoseStyle,
        dz: usize,
        pose_meta: serde_json::Map<String, serde_json::Value>,
    ) -> Result<(), ProfileError> {
        let mut c = match expression {
            Some(p) => {
                let mut c = p.container.clone();
                for k in [
                    "pose_style",
                    "pose_style_index",
                    "pose_style_clusters",
                    "pose_style_vectors",
                ] {
                    c.tensors.remove(k);
                }
                c
            }
            None => Container::new(serde_json::Map::new()),
        };
        c.meta.insert("name".into(), name.into());
        for (k, v) in pose_meta {
            c.meta.insert(k, v);
        }
        c.insert(
            "pose_style",
            Tensor::f32(vec![pose.embedding.len()], pose.embedding.clone()),
        );
        c.insert("pose_style_index", Tensor::i64(vec![1], vec![pose.index]));
        c.insert(
            "pose_style_clusters",
            Tensor::i64(vec![pose.clusters.len()], pose.clusters.clone()),
        );
        c.insert(
            "pose_style_vectors",
            Tensor::f32(vec![pose.clusters.len(), dz], pose.vectors.clone()),
        );
        check_values(&c).map_err(|reason| ProfileError::Invalid {
            path: path.to_path_buf(),
            reason: format!("not written: {reason}"),
        })?;
        c.write_to(out, path)?;
        Ok(())
    }

    /// Who made the expression adaptation: `adaptation.made_by` of the Rust adapter (`adamesh profile create`),
    /// else the toolkit (its profiles carry an `adaptation` report without `made_by`). None without one.
    pub fn expression_made_by(&self) -> Option<String> {
        if !self.has_expression() {
            return None;
        }
        let a = self.container.meta.get("adaptation");
        Some(
            match a.and_then(|a| a.get("made_by")).and_then(|v| v.as_str()) {
                Some(by) => format!("{by}, `adamesh profile create`"),
                None if a.is_some() => {
                    "the toolkit (`python -m adamesh_train.expression adapt`)".into()
                }
                None => "unknown (no adaptation report)".into(),
            },
        )
    }

    /// A human-readable summary (`adamesh profile show`).
    pub fn describe(&self) -> String {
        let c = &self.container;
        let mut s = format!(
            "profile {}\n  name: {}\n",
            self.path().display(),
            self.name()
        );
        for (k, v) in &c.meta {
            if k != "name" {
                let v = v.to_string();
                // At most 100 characters (not bytes: a multi-byte character may straddle byte 100).
                let v = match v.char_indices().nth(100) {
                    Some((cut, _)) => format!("{}…", &v[..cut]),
                    None => v,
                };
                s.push_str(&format!("  meta {k}: {v}\n"));
            }
        }
        s.push_str(&format!(
            "  expression: {}\n",
            if !self.has_expression() {
                "none (the base model's neutral style)".to_string()
            } else if c.has("expression_model") {
                format!(
                    "identity + style + merged MoLoRA model ({} bytes)",
                    c.len_of("expression_model")
                )
            } else {
                "identity + style offsets (base model weights)".to_string()
            }
        ));
        if let Some(by) = self.expression_made_by() {
            s.push_str(&format!("  expression made by: {by}\n"));
        }
        match self.pose_style() {
            Ok(Some(p)) => s.push_str(&format!(
                "  pose: database entry {} (embedding width {}, reference observed {} of 512 clusters)\n",
                p.index,
                p.embedding.len(),
                p.clusters.len()
            )),
            Ok(None) => s.push_str("  pose: none (the default pose style)\n"),
            Err(e) => s.push_str(&format!("  pose: unreadable: {e}\n")),
        }
        for (name, t) in &c.tensors {
            s.push_str(&format!("  tensor {name}: {:?}\n", t.shape));
        }
        s
    }
}

/// What binding a profile needs to know of a pipeline (cheap to clone, `Send`: bind on any thread). From
/// `Pipeline::profile_target`.
#[derive(Debug, Clone)]
pub struct ProfileTarget {
    pub expression: ExpressionBase,
    /// The Pose GPT's style width; None when the pipeline runs no pose adapter (a pose style is then unused).
    pub pose_style_width: Option<usize>,
    /// ONNX Runtime intra-op threads for a merged expression model.
    pub threads: usize,
}

/// A profile read and bound to a pipeline's models, ready to apply or to send to a running pipeline.
pub struct BoundProfile {
    pub name: String,
    pub expression: Option<ExpressionProfile>,
    /// The pose style embedding, of the Pose GPT's width (checked) when the pipeline has one.
    pub pose_style: Option<Vec<f32>>,
}

impl ProfileTarget {
    /// Reads the profile at `path` and binds it to the target: the expression part to the base model (loading a
    /// merged model: slow, keep it off the inference thread), the pose style checked against the Pose GPT's
    /// width. The one way the runtime loads a profile (startup, `Pipeline::apply_profile_file`, the live
    /// profile cycler).
    pub fn bind(&self, path: &Path) -> Result<BoundProfile, ProfileError> {
        let p = Profile::read(path)?;
        let expression = p.expression_for(&self.expression, self.threads)?;
        let pose_style = p.pose_style()?.map(|s| s.embedding);
        if let (Some(style), Some(expected)) = (&pose_style, self.pose_style_width) {
            if style.len() != expected {
                return Err(ProfileError::PoseStyleWidth {
                    path: path.to_path_buf(),
                    width: style.len(),
                    expected,
                });
            }
        }
        Ok(BoundProfile {
            name: p.name(),
            expression,
            pose_style,
        })
    }
}

/// What binding a profile needs to know of the base expression model (cheap to clone, `Send`).
#[derive(Debug, Clone)]
pub struct ExpressionBase {
    pub info: crate::model::ModelInfo,
    pub path: PathBuf,
    pub sha256: String,
    /// The base step graph the pipeline runs (None = windows only): a merged model becomes a step graph too.
    pub step: Option<crate::pipeline::expression_step::StepSource>,
}

/// The expression part of a profile, bound to the loaded base model: what the expression stage needs.
pub struct ExpressionProfile {
    pub name: String,
    /// Values for the model's conditioning inputs (`identity`, `style`).
    pub conditioning: BTreeMap<String, Vec<f32>>,
    /// The merged per-person model; `None` = the base model.
    pub model: Option<OnnxModel>,
    /// The merged model's weights in the base step graph (when the pipeline runs one and the merged model has
    /// the step graph's weights); `None` with a merged model = it runs in windows.
    pub step_model: Option<OnnxModel>,
}
