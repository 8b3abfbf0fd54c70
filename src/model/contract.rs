//! The model contract (DESIGN.md): every ONNX file carries `metadata_props` that say what it is, and its inputs and
//! outputs have fixed names, dtypes and ranks per role. Checked at load; a mismatch is a typed error naming the
//! file and the difference.
//!
//! Metadata keys (all values are strings):
//! - `role`: `speech_encoder` | `expression`
//! - `version`: model version string
//! - `sample_rate`: input audio rate (speech encoder: 16000)
//! - `frame_rate`: output frames per second (speech encoder: 50; expression: 25)
//! - `input_rate`: input frames per second (expression: 50)
//! - `feature_dim`: width of the encoder's features / the expression model's input features
//! - `hop`: input samples per output frame (speech encoder: 320)
//! - `receptive_field`: input samples that produce one output frame (speech encoder: 400)
//! - `context`: left context the model was trained with, in its output frames
//! - `lookahead`: right context the model was trained with, in its output frames
//! - `output_names`: comma-separated output channel names (expression: the 52 ARKit names in order)
//!
//! Tensors:
//! - speech_encoder: `input_values` f32 [1, samples] -> `last_hidden_state` f32 [1, frames, feature_dim]
//! - expression: `features` f32 [1, frames, feature_dim] (+ optional `identity` f32 [1, I], `style` f32 [1, S])
//!   -> `blendshapes` f32 [1, frames / 2, 52]

use crate::arkit;
use crate::error::ModelError;
use std::collections::BTreeMap;
use std::path::Path;
use std::str::FromStr;

#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    SpeechEncoder,
    Expression,
    /// The bundled default profile (a container file, not ONNX).
    Profile,
    PoseVqEncoder,
    PoseVqDecoder,
    PoseGpt,
    /// The pose style database (container file).
    PoseStyles,
    /// The 512 k-means centroids of the speech encoder's features (.npy), for pose style matrices.
    SpeechClusters,
}

const ROLES: [(Role, &str); 8] = [
    (Role::SpeechEncoder, "speech_encoder"),
    (Role::Expression, "expression"),
    (Role::Profile, "profile"),
    (Role::PoseVqEncoder, "pose_vq_encoder"),
    (Role::PoseVqDecoder, "pose_vq_decoder"),
    (Role::PoseGpt, "pose_gpt"),
    (Role::PoseStyles, "pose_styles"),
    (Role::SpeechClusters, "speech_clusters"),
];

impl Role {
    pub fn as_str(self) -> &'static str {
        ROLES
            .iter()
            .find(|(r, _)| *r == self)
            .map_or("unknown", |(_, n)| n)
    }

    /// Roles whose files are ONNX models.
    pub fn is_onnx(self) -> bool {
        matches!(
            self,
            Role::SpeechEncoder
                | Role::Expression
                | Role::PoseVqEncoder
                | Role::PoseVqDecoder
                | Role::PoseGpt
        )
    }
}

impl FromStr for Role {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        ROLES
            .iter()
            .find(|(_, n)| *n == s)
            .map(|(r, _)| *r)
            .ok_or_else(|| {
                let known: Vec<&str> = ROLES.iter().map(|(_, n)| *n).collect();
                format!("unknown role {s:?} (known: {})", known.join(", "))
            })
    }
}

impl std::fmt::Display for Role {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A tensor as declared by the model: name, element type name, shape (-1 = dynamic).
#[derive(Debug, Clone, PartialEq)]
pub struct TensorDecl {
    pub name: String,
    pub dtype: String,
    pub shape: Vec<i64>,
}

/// The validated description of a model.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelInfo {
    pub role: Role,
    pub version: String,
    pub sample_rate: u32,
    pub frame_rate: u32,
    pub input_rate: u32,
    pub feature_dim: usize,
    pub hop: usize,
    pub receptive_field: usize,
    pub context: usize,
    pub lookahead: usize,
    pub output_names: Vec<String>,
    /// Optional conditioning inputs and their widths (expression: identity, style).
    pub conditioning: BTreeMap<String, usize>,
    pub metadata: BTreeMap<String, String>,
}

impl ModelInfo {
    /// True when the model declares a bounded receptive field inside its `context` + `lookahead` (speech
    /// encoder: band-limited attention, `attention_left`/`attention_right`; expression: `receptive_field_frames`
    /// <= `context`). Then a longer window gives the same frames as the live 40 ms windows, so offline
    /// rendering may batch. A model with full attention (e.g. a stock HuBERT) depends on its window length.
    pub fn window_independent(&self) -> bool {
        match self.role {
            Role::SpeechEncoder => {
                self.metadata.contains_key("attention_left")
                    && self.metadata.contains_key("attention_right")
            }
            Role::Expression => self
                .metadata
                .get("receptive_field_frames")
                .and_then(|v| v.trim().parse::<usize>().ok())
                .is_some_and(|rf| rf <= self.context),
            _ => false,
        }
    }
}

fn mismatch(path: &Path, m: impl Into<String>) -> ModelError {
    ModelError::Contract {
        path: path.to_path_buf(),
        mismatch: m.into(),
    }
}

fn get<'a>(
    meta: &'a BTreeMap<String, String>,
    key: &str,
    path: &Path,
) -> Result<&'a str, ModelError> {
    meta.get(key)
        .map(String::as_str)
        .ok_or_else(|| mismatch(path, format!("metadata key `{key}` is missing")))
}

fn num<T: FromStr>(
    meta: &BTreeMap<String, String>,
    key: &str,
    path: &Path,
) -> Result<T, ModelError> {
    let v = get(meta, key, path)?;
    v.trim().parse::<T>().map_err(|_| {
        mismatch(
            path,
            format!("metadata `{key}` = {v:?} is not a valid number"),
        )
    })
}

fn find<'a>(
    list: &'a [TensorDecl],
    name: &str,
    what: &str,
    path: &Path,
) -> Result<&'a TensorDecl, ModelError> {
    list.iter().find(|t| t.name == name).ok_or_else(|| {
        let have: Vec<&str> = list.iter().map(|t| t.name.as_str()).collect();
        mismatch(
            path,
            format!("{what} `{name}` is missing (the model has {have:?})"),
        )
    })
}

fn expect_tensor(
    t: &TensorDecl,
    rank: usize,
    fixed: &[(usize, i64)],
    path: &Path,
) -> Result<(), ModelError> {
    if t.dtype != "f32" {
        return Err(mismatch(
            path,
            format!("`{}` has dtype {}, expected f32", t.name, t.dtype),
        ));
    }
    if t.shape.len() != rank {
        return Err(mismatch(
            path,
            format!(
                "`{}` has shape {:?} (rank {}), expected rank {rank}",
                t.name,
                t.shape,
                t.shape.len()
            ),
        ));
    }
    for &(axis, want) in fixed {
        let got = t.shape[axis];
        if got >= 0 && got != want {
            return Err(mismatch(
                path,
                format!(
                    "`{}` dimension {axis} is {got}, expected {want} (shape {:?})",
                    t.name, t.shape
                ),
            ));
        }
    }
    Ok(())
}

/// Checks a tensor's dtype, rank and fixed dimensions.
fn expect_typed(
    t: &TensorDecl,
    dtype: &str,
    rank: usize,
    fixed: &[(usize, i64)],
    path: &Path,
) -> Result<(), ModelError> {
    if t.dtype != dtype {
        return Err(mismatch(
            path,
            format!("`{}` has dtype {}, expected {dtype}", t.name, t.dtype),
        ));
    }
    let as_f32 = TensorDecl {
        dtype: "f32".into(),
        ..t.clone()
    };
    expect_tensor(&as_f32, rank, fixed, path)
}

/// The pose models' contract (see `training/adamesh_train/pose/export.py`):
/// - `pose_vq_encoder`: `pose` f32 [1, T, 3] (degrees) -> `latents` f32 [1, T/w, latent_dim];
/// - `pose_vq_decoder`: `codes` i64 [1, N] -> `pose` f32 [1, N w, 3], causal in codes within `context_codes`;
/// - `pose_gpt`: one token: `code` i64 [1, 1], `position` i64 [1], `features` f32 [1, 2w, feature_dim],
///   `mel` f32 [1, 2w, mel_bins], `style` f32 [1, style_dim], `past_key`/`past_value` f32 [L, H, C, Dh],
///   `past_length` i64 [1] -> `logits` f32 [1, codebook_size], `present_key`/`present_value` (rolled by one).
fn validate_pose(
    path: &Path,
    role: Role,
    version: String,
    meta: &BTreeMap<String, String>,
    inputs: &[TensorDecl],
    outputs: &[TensorDecl],
) -> Result<ModelInfo, ModelError> {
    let w: usize = num(meta, "frames_per_code", path)?;
    if w == 0 {
        return Err(mismatch(path, "frames_per_code is 0"));
    }
    let frame_rate: u32 = num(meta, "frame_rate", path)?;
    if frame_rate != 25 {
        return Err(mismatch(
            path,
            format!("frame_rate is {frame_rate}, expected 25"),
        ));
    }
    let mut info = ModelInfo {
        role,
        version,
        sample_rate: 0,
        frame_rate,
        input_rate: 0,
        feature_dim: 0,
        hop: 0,
        receptive_field: 0,
        context: 0,
        lookahead: 0,
        output_names: Vec::new(),
        conditioning: BTreeMap::new(),
        metadata: meta.clone(),
    };
    match role {
        Role::PoseVqEncoder => {
            let dz: i64 = num(meta, "latent_dim", path)?;
            expect_typed(
                find(inputs, "pose", "input", path)?,
                "f32",
                3,
                &[(0, 1), (2, 3)],
                path,
            )?;
            expect_typed(
                find(outputs, "latents", "output", path)?,
                "f32",
                3,
                &[(0, 1), (2, dz)],
                path,
            )?;
            info.feature_dim = dz as usize;
        }
        Role::PoseVqDecoder => {
            let _: usize = num(meta, "codebook_size", path)?;
            info.context = num(meta, "context_codes", path)?;
            expect_typed(
                find(inputs, "codes", "input", path)?,
                "i64",
                2,
                &[(0, 1)],
                path,
            )?;
            expect_typed(
                find(outputs, "pose", "output", path)?,
                "f32",
                3,
                &[(0, 1), (2, 3)],
                path,
            )?;
        }
        _ => {
            let k: i64 = num(meta, "codebook_size", path)?;
            let bos: i64 = num(meta, "bos_id", path)?;
            if bos < k {
                return Err(mismatch(
                    path,
                    format!("bos_id {bos} is inside the codebook (size {k})"),
                ));
            }
            let c: i64 = num(meta, "max_context", path)?;
            let l: i64 = num(meta, "layers", path)?;
            let h: i64 = num(meta, "heads", path)?;
            let dh: i64 = num(meta, "head_dim", path)?;
            let d: i64 = num(meta, "feature_dim", path)?;
            let e: i64 = num(meta, "style_dim", path)?;
            let m: i64 = num(meta, "mel_bins", path)?;
            let aw = 2 * w as i64;
            let cache = [(0, l), (1, h), (2, c), (3, dh)];
            expect_typed(
                find(inputs, "code", "input", path)?,
                "i64",
                2,
                &[(0, 1), (1, 1)],
                path,
            )?;
            expect_typed(
                find(inputs, "position", "input", path)?,
                "i64",
                1,
                &[(0, 1)],
                path,
            )?;
            expect_typed(
                find(inputs, "past_length", "input", path)?,
                "i64",
                1,
                &[(0, 1)],
                path,
            )?;
            expect_typed(
                find(inputs, "features", "input", path)?,
                "f32",
                3,
                &[(0, 1), (1, aw), (2, d)],
                path,
            )?;
            expect_typed(
                find(inputs, "mel", "input", path)?,
                "f32",
                3,
                &[(0, 1), (1, aw), (2, m)],
                path,
            )?;
            expect_typed(
                find(inputs, "style", "input", path)?,
                "f32",
                2,
                &[(0, 1), (1, e)],
                path,
            )?;
            for name in ["past_key", "past_value"] {
                expect_typed(find(inputs, name, "input", path)?, "f32", 4, &cache, path)?;
            }
            for name in ["present_key", "present_value"] {
                expect_typed(find(outputs, name, "output", path)?, "f32", 4, &cache, path)?;
            }
            expect_typed(
                find(outputs, "logits", "output", path)?,
                "f32",
                2,
                &[(0, 1), (1, k)],
                path,
            )?;
            info.feature_dim = d as usize;
            info.context = c as usize;
        }
    }
    Ok(info)
}

impl ModelInfo {
    /// A numeric metadata value (pose models keep their sizes there).
    pub fn meta_num<T: FromStr>(&self, key: &str, path: &Path) -> Result<T, ModelError> {
        num(&self.metadata, key, path)
    }

    /// Validates metadata and declared tensors against the contract for the role in the metadata.
    pub fn validate(
        path: &Path,
        meta: &BTreeMap<String, String>,
        inputs: &[TensorDecl],
        outputs: &[TensorDecl],
        expected_role: Option<Role>,
    ) -> Result<ModelInfo, ModelError> {
        let role: Role = get(meta, "role", path)?
            .parse()
            .map_err(|e: String| mismatch(path, e))?;
        if let Some(want) = expected_role {
            if want != role {
                return Err(mismatch(path, format!("role is {role}, expected {want}")));
            }
        }
        let version = get(meta, "version", path)?.to_string();
        if matches!(
            role,
            Role::PoseVqEncoder | Role::PoseVqDecoder | Role::PoseGpt
        ) {
            return validate_pose(path, role, version, meta, inputs, outputs);
        }
        let feature_dim: usize = num(meta, "feature_dim", path)?;
        if feature_dim == 0 {
            return Err(mismatch(path, "feature_dim is 0"));
        }
        let frame_rate: u32 = num(meta, "frame_rate", path)?;
        let context: usize = num(meta, "context", path)?;
        let lookahead: usize = num(meta, "lookahead", path)?;
        let mut info = ModelInfo {
            role,
            version,
            sample_rate: 0,
            frame_rate,
            input_rate: 0,
            feature_dim,
            hop: 0,
            receptive_field: 0,
            context,
            lookahead,
            output_names: Vec::new(),
            conditioning: BTreeMap::new(),
            metadata: meta.clone(),
        };
        match role {
            Role::SpeechEncoder => {
                info.sample_rate = num(meta, "sample_rate", path)?;
                info.hop = num(meta, "hop", path)?;
                info.receptive_field = num(meta, "receptive_field", path)?;
                if info.sample_rate != crate::audio::MODEL_RATE {
                    return Err(mismatch(
                        path,
                        format!("sample_rate is {}, expected 16000", info.sample_rate),
                    ));
                }
                if info.hop == 0 || !(info.sample_rate as usize).is_multiple_of(info.hop) {
                    return Err(mismatch(
                        path,
                        format!("hop {} does not divide the sample rate", info.hop),
                    ));
                }
                if info.sample_rate as usize / info.hop != frame_rate as usize {
                    return Err(mismatch(
                        path,
                        format!(
                            "frame_rate {frame_rate} != sample_rate / hop = {}",
                            info.sample_rate as usize / info.hop
                        ),
                    ));
                }
                if info.receptive_field < info.hop {
                    return Err(mismatch(path, "receptive_field is smaller than hop"));
                }
                let x = find(inputs, "input_values", "input", path)?;
                expect_tensor(x, 2, &[(0, 1)], path)?;
                let y = find(outputs, "last_hidden_state", "output", path)?;
                expect_tensor(y, 3, &[(0, 1), (2, feature_dim as i64)], path)?;
            }
            Role::Expression => {
                info.input_rate = num(meta, "input_rate", path)?;
                if frame_rate == 0 || info.input_rate != 2 * frame_rate {
                    return Err(mismatch(
                        path,
                        format!(
                            "input_rate {} must be twice frame_rate {frame_rate}",
                            info.input_rate
                        ),
                    ));
                }
                let names = get(meta, "output_names", path)?;
                info.output_names = names.split(',').map(|s| s.trim().to_string()).collect();
                if info.output_names.len() != arkit::COUNT {
                    return Err(mismatch(
                        path,
                        format!(
                            "output_names lists {} channels, expected the 52 ARKit names",
                            info.output_names.len()
                        ),
                    ));
                }
                for (i, (got, want)) in info
                    .output_names
                    .iter()
                    .zip(arkit::NAMES.iter())
                    .enumerate()
                {
                    if got != want {
                        return Err(mismatch(
                            path,
                            format!("output channel {i} is {got:?}, expected {want:?}"),
                        ));
                    }
                }
                let x = find(inputs, "features", "input", path)?;
                expect_tensor(x, 3, &[(0, 1), (2, feature_dim as i64)], path)?;
                for t in inputs.iter().filter(|t| t.name != "features") {
                    match t.name.as_str() {
                        "identity" | "style" => {
                            expect_tensor(t, 2, &[(0, 1)], path)?;
                            let w = t.shape[1];
                            if w <= 0 {
                                return Err(mismatch(
                                    path,
                                    format!("`{}` needs a static width", t.name),
                                ));
                            }
                            info.conditioning.insert(t.name.clone(), w as usize);
                        }
                        other => {
                            return Err(mismatch(
                                path,
                                format!(
                                "unexpected input `{other}` (allowed: features, identity, style)"
                            ),
                            ))
                        }
                    }
                }
                let y = find(outputs, "blendshapes", "output", path)?;
                expect_tensor(y, 3, &[(0, 1), (2, arkit::COUNT as i64)], path)?;
            }
            Role::PoseVqEncoder | Role::PoseVqDecoder | Role::PoseGpt => {
                return validate_pose(path, role, info.version, meta, inputs, outputs)
            }
            Role::Profile | Role::PoseStyles | Role::SpeechClusters => {
                return Err(mismatch(
                    path,
                    format!("role `{role}` is a data file, not an ONNX model"),
                ))
            }
        }
        Ok(info)
    }

    /// Checks that an encoder's features fit an expression model.
    pub fn check_pair(
        encoder: &ModelInfo,
        expression: &ModelInfo,
        expression_path: &Path,
    ) -> Result<(), ModelError> {
        if encoder.feature_dim != expression.feature_dim {
            return Err(mismatch(
                expression_path,
                format!(
                    "expects {}-wide features but the speech encoder gives {}",
                    expression.feature_dim, encoder.feature_dim
                ),
            ));
        }
        if encoder.frame_rate != expression.input_rate {
            return Err(mismatch(
                expression_path,
                format!(
                    "expects features at {} Hz but the speech encoder gives {} Hz",
                    expression.input_rate, encoder.frame_rate
                ),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(name: &str, shape: &[i64]) -> TensorDecl {
        TensorDecl {
            name: name.into(),
            dtype: "f32".into(),
            shape: shape.to_vec(),
        }
    }

    fn enc_meta() -> BTreeMap<String, String> {
        [
            ("role", "speech_encoder"),
            ("version", "1"),
            ("sample_rate", "16000"),
            ("frame_rate", "50"),
            ("feature_dim", "64"),
            ("hop", "320"),
            ("receptive_field", "400"),
            ("context", "50"),
            ("lookahead", "2"),
        ]
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect()
    }

    #[test]
    fn encoder_contract_ok_and_mismatches_named() {
        let p = Path::new("enc.onnx");
        let ins = [t("input_values", &[1, -1])];
        let outs = [t("last_hidden_state", &[1, -1, 64])];
        let info =
            ModelInfo::validate(p, &enc_meta(), &ins, &outs, Some(Role::SpeechEncoder)).unwrap();
        assert_eq!(info.hop, 320);
        assert_eq!(info.feature_dim, 64);

        let bad_out = [t("last_hidden_state", &[1, -1, 32])];
        let e = ModelInfo::validate(p, &enc_meta(), &ins, &bad_out, None).unwrap_err();
        assert!(
            e.to_string().contains("enc.onnx") && e.to_string().contains("dimension 2 is 32"),
            "{e}"
        );

        let mut m = enc_meta();
        m.remove("hop");
        let e = ModelInfo::validate(p, &m, &ins, &outs, None).unwrap_err();
        assert!(e.to_string().contains("`hop` is missing"), "{e}");

        let mut m = enc_meta();
        m.insert("sample_rate".into(), "8000".into());
        assert!(ModelInfo::validate(p, &m, &ins, &outs, None).is_err());

        let e =
            ModelInfo::validate(p, &enc_meta(), &ins, &outs, Some(Role::Expression)).unwrap_err();
        assert!(e.to_string().contains("expected expression"), "{e}");

        let wrong_name = [t("audio", &[1, -1])];
        let e = ModelInfo::validate(p, &enc_meta(), &wrong_name, &outs, None).unwrap_err();
        assert!(
            e.to_string().contains("input `input_values` is missing"),
            "{e}"
        );
    }

    #[test]
    fn expression_contract_checks_names() {
        let p = Path::new("expr.onnx");
        let mut m: BTreeMap<String, String> = [
            ("role", "expression"),
            ("version", "1"),
            ("frame_rate", "25"),
            ("input_rate", "50"),
            ("feature_dim", "64"),
            ("context", "8"),
            ("lookahead", "1"),
        ]
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
        m.insert("output_names".into(), arkit::NAMES.join(","));
        let ins = [t("features", &[1, -1, 64]), t("identity", &[1, 16])];
        let outs = [t("blendshapes", &[1, -1, 52])];
        let info = ModelInfo::validate(p, &m, &ins, &outs, None).unwrap();
        assert_eq!(info.conditioning.get("identity"), Some(&16));

        let mut swapped = arkit::NAMES.to_vec();
        swapped.swap(0, 1);
        m.insert("output_names".into(), swapped.join(","));
        let e = ModelInfo::validate(p, &m, &ins, &outs, None).unwrap_err();
        assert!(e.to_string().contains("output channel 0"), "{e}");

        let enc = ModelInfo::validate(
            Path::new("enc.onnx"),
            &{
                let mut e = enc_meta();
                e.insert("feature_dim".into(), "32".into());
                e
            },
            &[t("input_values", &[1, -1])],
            &[t("last_hidden_state", &[1, -1, 32])],
            None,
        )
        .unwrap();
        m.insert("output_names".into(), arkit::NAMES.join(","));
        let expr = ModelInfo::validate(p, &m, &ins, &outs, None).unwrap();
        assert!(ModelInfo::check_pair(&enc, &expr, p).is_err());
    }
}
