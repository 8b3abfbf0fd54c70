//! The model contract (DESIGN.md): every ONNX file carries `metadata_props` that say what it is, and its inputs and
//! outputs have fixed names, dtypes and ranks per role. Checked at load; a mismatch is a typed error naming the
//! file and the difference. [`CONTRACTS`] is the one table of what each role requires (metadata keys with their
//! types, tensors with names, dtypes and dimensions; the names are the constants of [`super::names`]);
//! validation parses every key once into [`ModelInfo`] and the typed per-role info ([`RoleInfo`]).
//!
//! Metadata keys (all values are strings; see the table for which role needs which):
//! - `role`: a [`Role`]; `version`: model version string
//! - `sample_rate`: input audio rate (speech encoder: 16000)
//! - `frame_rate`: output frames per second (speech encoder: 50; expression and pose models: 25)
//! - `input_rate`: input frames per second (expression: 50)
//! - `feature_dim`: width of the encoder's features / the expression model's and Pose GPT's input features
//! - `hop`: input samples per output frame (speech encoder: 320)
//! - `receptive_field`: input samples that produce one output frame (speech encoder: 400)
//! - `context`: left context the model was trained with, in its output frames
//! - `lookahead`: right context the model was trained with, in its output frames
//! - `output_names`: comma-separated output channel names (expression: the 52 ARKit names in order)
//! - pose models: `frames_per_code` (w), `codebook_size`, `latent_dim`, `context_codes`, and for Pose GPT
//!   `bos_id`, `max_context`, `layers`, `heads`, `head_dim`, `style_dim`, `mel_*`, `temperature`, `top_k`
//!
//! Tensors:
//! - speech_encoder: `input_values` f32 [1, samples] -> `last_hidden_state` f32 [1, frames, feature_dim]
//! - expression: `features` f32 [1, frames, feature_dim] (+ optional `identity` f32 [1, I], `style` f32 [1, S])
//!   -> `blendshapes` f32 [1, frames / 2, 52]
//! - pose models: see [`PoseGptInfo`] and the table.

use super::names;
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
    /// The speech encoder's conv front-end (`input_values` -> `frame_features`), for incremental streaming.
    SpeechEncoderFrontend,
    /// The rest of the speech encoder (`frame_features` -> `last_hidden_state`).
    SpeechEncoderContext,
    /// The expression model's step graph: one output frame per call with caches (same weights as `expression`).
    ExpressionStep,
    /// The context part as a streaming step graph: new `frame_features` + `state` -> the newest frames +
    /// `state_out` (training/adamesh_train/encoder/stream.py).
    SpeechEncoderStream,
}

const ROLES: [(Role, &str); 12] = [
    (Role::SpeechEncoderFrontend, "speech_encoder_frontend"),
    (Role::SpeechEncoderContext, "speech_encoder_context"),
    (Role::SpeechEncoderStream, "speech_encoder_stream"),
    (Role::SpeechEncoder, "speech_encoder"),
    (Role::Expression, "expression"),
    (Role::ExpressionStep, "expression_step"),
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
                | Role::SpeechEncoderFrontend
                | Role::SpeechEncoderContext
                | Role::SpeechEncoderStream
                | Role::Expression
                | Role::ExpressionStep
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

/// Element type of a contract tensor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DType {
    F32,
    I64,
}

impl DType {
    /// The name [`TensorDecl::dtype`] uses.
    pub fn as_str(self) -> &'static str {
        match self {
            DType::F32 => "f32",
            DType::I64 => "i64",
        }
    }
}

/// One dimension of a contract tensor. A dimension the model leaves dynamic (-1) passes every rule.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dim {
    /// Any size.
    Any,
    /// Exactly this size.
    Is(i64),
    /// The value of a numeric metadata key.
    Meta(&'static str),
    /// Twice the value of a numeric metadata key.
    TwiceMeta(&'static str),
    /// A static width the model chooses (conditioning inputs); must not be dynamic.
    Width,
}

/// A tensor the contract requires (or allows).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TensorSpec {
    pub name: &'static str,
    pub dtype: DType,
    pub dims: &'static [Dim],
}

/// How a metadata value is parsed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MetaType {
    /// A non-negative integer.
    Uint,
    /// A signed integer.
    Int,
    Float,
    Text,
}

/// A metadata key of a role. A required key must be present and parse; an optional one that is absent or does
/// not parse counts as absent (its default applies).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MetaSpec {
    pub key: &'static str,
    pub ty: MetaType,
    pub required: bool,
}

/// What one ONNX role requires.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RoleContract {
    pub role: Role,
    pub metadata: &'static [MetaSpec],
    pub inputs: &'static [TensorSpec],
    pub outputs: &'static [TensorSpec],
    /// Inputs the model may also have (their [`Dim::Width`] is recorded as conditioning).
    pub optional_inputs: &'static [TensorSpec],
    /// No inputs beyond `inputs` and `optional_inputs` are allowed.
    pub closed_inputs: bool,
}

const fn req(key: &'static str, ty: MetaType) -> MetaSpec {
    MetaSpec {
        key,
        ty,
        required: true,
    }
}

const fn opt(key: &'static str, ty: MetaType) -> MetaSpec {
    MetaSpec {
        key,
        ty,
        required: false,
    }
}

const fn f32_tensor(name: &'static str, dims: &'static [Dim]) -> TensorSpec {
    TensorSpec {
        name,
        dtype: DType::F32,
        dims,
    }
}

const fn i64_tensor(name: &'static str, dims: &'static [Dim]) -> TensorSpec {
    TensorSpec {
        name,
        dtype: DType::I64,
        dims,
    }
}

use Dim::{Any, Is, Meta, TwiceMeta, Width};
use MetaType::{Float, Int, Text, Uint};

const SPEECH_META: &[MetaSpec] = &[
    req("feature_dim", Uint),
    req("frame_rate", Uint),
    req("context", Uint),
    req("lookahead", Uint),
    req("sample_rate", Uint),
    req("hop", Uint),
    req("receptive_field", Uint),
    // Band-limited attention (presence is what counts: [`ModelInfo::window_independent`]).
    opt("attention_left", Text),
    opt("attention_right", Text),
];
/// The streaming step graph: the speech contract plus its state geometry and the file it was made from.
const STREAM_META: &[MetaSpec] = &[
    req("feature_dim", Uint),
    req("frame_rate", Uint),
    req("context", Uint),
    req("lookahead", Uint),
    req("sample_rate", Uint),
    req("hop", Uint),
    req("receptive_field", Uint),
    req("attention_left", Text),
    req("attention_right", Text),
    // Rows of `state` (frames of feature_dim values) and the frames the output has beyond the new ones.
    req("state_rows", Uint),
    req("stream_lookahead", Uint),
    req("parent_sha256", Text),
];
const SAMPLES: TensorSpec = f32_tensor(names::INPUT_VALUES, &[Is(1), Any]);
const FRAME_ROWS: TensorSpec =
    f32_tensor(names::FRAME_FEATURES, &[Is(1), Any, Meta("feature_dim")]);
const HIDDEN: TensorSpec = f32_tensor(names::LAST_HIDDEN_STATE, &[Is(1), Any, Meta("feature_dim")]);
const CACHE: &[Dim] = &[
    Meta("layers"),
    Meta("heads"),
    Meta("max_context"),
    Meta("head_dim"),
];

/// The expression step graph's cache: per layer keys, values, depthwise conv inputs.
const EXPR_CACHE: &[Dim] = &[Meta("layers"), Is(3), Meta("cache_frames"), Meta("width")];

const fn onnx_role(
    role: Role,
    metadata: &'static [MetaSpec],
    inputs: &'static [TensorSpec],
    outputs: &'static [TensorSpec],
) -> RoleContract {
    RoleContract {
        role,
        metadata,
        inputs,
        outputs,
        optional_inputs: &[],
        closed_inputs: false,
    }
}

/// The contract of every ONNX role (see `training/adamesh_train/pose/export.py` for the pose models).
pub const CONTRACTS: &[RoleContract] = &[
    onnx_role(Role::SpeechEncoder, SPEECH_META, &[SAMPLES], &[HIDDEN]),
    onnx_role(
        Role::SpeechEncoderFrontend,
        SPEECH_META,
        &[SAMPLES],
        &[FRAME_ROWS],
    ),
    onnx_role(
        Role::SpeechEncoderContext,
        SPEECH_META,
        &[FRAME_ROWS],
        &[HIDDEN],
    ),
    onnx_role(
        Role::SpeechEncoderStream,
        STREAM_META,
        &[
            FRAME_ROWS,
            f32_tensor(
                names::STATE,
                &[Is(1), Meta("state_rows"), Meta("feature_dim")],
            ),
            i64_tensor(names::PAST_FRAMES, &[Is(1)]),
        ],
        &[
            HIDDEN,
            f32_tensor(
                names::STATE_OUT,
                &[Is(1), Meta("state_rows"), Meta("feature_dim")],
            ),
        ],
    ),
    RoleContract {
        role: Role::Expression,
        metadata: &[
            req("feature_dim", Uint),
            req("frame_rate", Uint),
            req("context", Uint),
            req("lookahead", Uint),
            req("input_rate", Uint),
            req("output_names", Text),
            opt("receptive_field_frames", Uint),
        ],
        inputs: &[f32_tensor(
            names::FEATURES,
            &[Is(1), Any, Meta("feature_dim")],
        )],
        outputs: &[f32_tensor(
            names::BLENDSHAPES,
            &[Is(1), Any, Is(arkit::COUNT as i64)],
        )],
        optional_inputs: &[
            f32_tensor(names::IDENTITY, &[Is(1), Width]),
            f32_tensor(names::STYLE, &[Is(1), Width]),
        ],
        closed_inputs: true,
    },
    // One output frame: its 2 feature frames + the rolling caches -> its 52 weights + the caches rolled by one.
    RoleContract {
        role: Role::ExpressionStep,
        metadata: &[
            req("feature_dim", Uint),
            req("frame_rate", Uint),
            req("context", Uint),
            req("lookahead", Uint),
            req("input_rate", Uint),
            req("output_names", Text),
            req("layers", Uint),
            req("cache_frames", Uint),
            req("width", Uint),
            req("parent_sha256", Text),
            opt("receptive_field_frames", Uint),
            opt("parent_initializers", Text),
        ],
        inputs: &[
            f32_tensor(names::FEATURES, &[Is(1), Is(2), Meta("feature_dim")]),
            f32_tensor(names::CACHE, EXPR_CACHE),
            f32_tensor(names::CACHE_VALID, &[Is(1), Meta("cache_frames")]),
        ],
        outputs: &[
            f32_tensor(names::BLENDSHAPES, &[Is(1), Is(1), Is(arkit::COUNT as i64)]),
            f32_tensor(names::CACHE_OUT, EXPR_CACHE),
            f32_tensor(names::CACHE_VALID_OUT, &[Is(1), Meta("cache_frames")]),
        ],
        optional_inputs: &[
            f32_tensor(names::IDENTITY, &[Is(1), Width]),
            f32_tensor(names::STYLE, &[Is(1), Width]),
        ],
        closed_inputs: true,
    },
    // `pose` f32 [1, T, 3] (degrees) -> `latents` f32 [1, T/w, latent_dim].
    onnx_role(
        Role::PoseVqEncoder,
        &[
            req("frames_per_code", Uint),
            req("frame_rate", Uint),
            req("latent_dim", Uint),
        ],
        &[f32_tensor(names::POSE, &[Is(1), Any, Is(3)])],
        &[f32_tensor(
            names::LATENTS,
            &[Is(1), Any, Meta("latent_dim")],
        )],
    ),
    // `codes` i64 [1, N] -> `pose` f32 [1, N w, 3], causal in codes within `context_codes`.
    onnx_role(
        Role::PoseVqDecoder,
        &[
            req("frames_per_code", Uint),
            req("frame_rate", Uint),
            req("codebook_size", Uint),
            req("context_codes", Uint),
        ],
        &[i64_tensor(names::CODES, &[Is(1), Any])],
        &[f32_tensor(names::POSE, &[Is(1), Any, Is(3)])],
    ),
    // One token: the previous code, its position, the audio window (encoder features and mel, 2 w frames),
    // the style, and the rolling cache -> the next code's logits and the cache rolled by one.
    onnx_role(
        Role::PoseGpt,
        &[
            req("frames_per_code", Uint),
            req("frame_rate", Uint),
            req("codebook_size", Uint),
            req("bos_id", Int),
            req("max_context", Uint),
            req("layers", Uint),
            req("heads", Uint),
            req("head_dim", Uint),
            req("feature_dim", Uint),
            req("style_dim", Uint),
            req("mel_bins", Uint),
            req("mel_n_fft", Uint),
            req("mel_win", Uint),
            req("mel_hop", Uint),
            req("mel_fmin", Float),
            req("mel_fmax", Float),
            opt("mel_window", Text),
            opt("mel_scale", Text),
            opt("mel_norm", Text),
            opt("mel_log", Text),
            opt("temperature", Float),
            opt("top_k", Uint),
            opt("encoder_sha256", Text),
        ],
        &[
            i64_tensor(names::CODE, &[Is(1), Is(1)]),
            i64_tensor(names::POSITION, &[Is(1)]),
            i64_tensor(names::PAST_LENGTH, &[Is(1)]),
            f32_tensor(
                names::FEATURES,
                &[Is(1), TwiceMeta("frames_per_code"), Meta("feature_dim")],
            ),
            f32_tensor(
                names::MEL,
                &[Is(1), TwiceMeta("frames_per_code"), Meta("mel_bins")],
            ),
            f32_tensor(names::STYLE, &[Is(1), Meta("style_dim")]),
            f32_tensor(names::PAST_KEY, CACHE),
            f32_tensor(names::PAST_VALUE, CACHE),
        ],
        &[
            f32_tensor(names::PRESENT_KEY, CACHE),
            f32_tensor(names::PRESENT_VALUE, CACHE),
            f32_tensor(names::LOGITS, &[Is(1), Meta("codebook_size")]),
        ],
    ),
];

impl RoleContract {
    /// The contract of an ONNX role; `None` for data files.
    pub fn of(role: Role) -> Option<&'static RoleContract> {
        CONTRACTS.iter().find(|c| c.role == role)
    }
}

/// A parsed metadata value.
#[derive(Debug, Clone, PartialEq)]
enum MetaValue {
    Uint(usize),
    Int(i64),
    Float(f64),
    Text(String),
}

/// The metadata of one model, each key of its role's table parsed once.
struct Parsed(BTreeMap<&'static str, MetaValue>);

impl Parsed {
    fn read(
        spec: &[MetaSpec],
        meta: &BTreeMap<String, String>,
        path: &Path,
    ) -> Result<Parsed, ModelError> {
        let mut out = BTreeMap::new();
        for s in spec {
            let Some(raw) = meta.get(s.key) else {
                if s.required {
                    return Err(mismatch(
                        path,
                        format!("metadata key `{}` is missing", s.key),
                    ));
                }
                continue;
            };
            let t = raw.trim();
            let v = match s.ty {
                Uint => t.parse().ok().map(MetaValue::Uint),
                Int => t.parse().ok().map(MetaValue::Int),
                Float => t.parse().ok().map(MetaValue::Float),
                Text => Some(MetaValue::Text(raw.clone())),
            };
            match v {
                Some(v) => {
                    out.insert(s.key, v);
                }
                None if s.required => {
                    return Err(mismatch(
                        path,
                        format!("metadata `{}` = {raw:?} is not a valid number", s.key),
                    ))
                }
                None => {}
            }
        }
        Ok(Parsed(out))
    }

    /// A numeric key of the table (0 when absent: only required keys are read this way).
    fn uint(&self, key: &str) -> usize {
        match self.0.get(key) {
            Some(MetaValue::Uint(v)) => *v,
            Some(MetaValue::Int(v)) => (*v).max(0) as usize,
            _ => 0,
        }
    }

    fn int(&self, key: &str) -> i64 {
        match self.0.get(key) {
            Some(MetaValue::Int(v)) => *v,
            Some(MetaValue::Uint(v)) => *v as i64,
            _ => 0,
        }
    }

    fn opt_uint(&self, key: &str) -> Option<usize> {
        match self.0.get(key) {
            Some(MetaValue::Uint(v)) => Some(*v),
            _ => None,
        }
    }

    fn opt_float(&self, key: &str) -> Option<f64> {
        match self.0.get(key) {
            Some(MetaValue::Float(v)) => Some(*v),
            _ => None,
        }
    }

    fn float(&self, key: &str) -> f64 {
        self.opt_float(key).unwrap_or(0.0)
    }

    fn text(&self, key: &str) -> Option<&str> {
        match self.0.get(key) {
            Some(MetaValue::Text(v)) => Some(v.as_str()),
            _ => None,
        }
    }

    /// The size a contract dimension requires (`None` = any).
    fn dim(&self, d: Dim) -> Option<i64> {
        match d {
            Any | Width => None,
            Is(n) => Some(n),
            Meta(k) => Some(self.int(k)),
            TwiceMeta(k) => Some(2 * self.int(k)),
        }
    }
}

/// The VQ encoder's sizes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PoseVqEncoderInfo {
    /// Pose frames per code (w).
    pub token_frames: usize,
    pub latent_dim: usize,
}

/// The VQ decoder's sizes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PoseVqDecoderInfo {
    /// Pose frames per code (w).
    pub token_frames: usize,
    pub codebook: usize,
    /// Earlier codes each decoded code depends on.
    pub context_codes: usize,
}

/// The mel spectrogram Pose GPT was trained on.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseMelInfo {
    pub n_fft: usize,
    pub win: usize,
    pub hop: usize,
    pub bins: usize,
    pub fmin: f64,
    pub fmax: f64,
    /// `mel_window`, `mel_scale`, `mel_norm`, `mel_log` ("" when absent).
    pub window: String,
    pub scale: String,
    pub norm: String,
    pub log: String,
}

/// Pose GPT's sizes and defaults.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseGptInfo {
    /// Pose frames per token (w); each token's audio window is 2 w encoder / mel frames.
    pub token_frames: usize,
    pub codebook: usize,
    /// The start token (outside the codebook).
    pub bos: i64,
    /// Tokens the rolling key-value cache holds.
    pub max_context: usize,
    pub layers: usize,
    pub heads: usize,
    pub head_dim: usize,
    pub feature_dim: usize,
    pub style_dim: usize,
    pub mel_bins: usize,
    pub mel: PoseMelInfo,
    /// Default sampling (metadata `temperature`, `top_k`), when given.
    pub temperature: Option<f32>,
    pub top_k: Option<usize>,
    /// The speech encoder the model was trained on, when recorded.
    pub encoder_sha256: Option<String>,
}

impl PoseGptInfo {
    /// Values in one cache tensor (`layers * heads * max_context * head_dim`).
    pub fn cache_len(&self) -> usize {
        self.layers * self.heads * self.max_context * self.head_dim
    }
}

/// What is known of a model beyond the common [`ModelInfo`] fields.
#[derive(Debug, Clone, PartialEq)]
pub enum RoleInfo {
    /// Speech encoder graphs and the expression model: the common fields say it all.
    Common,
    PoseVqEncoder(PoseVqEncoderInfo),
    PoseVqDecoder(PoseVqDecoderInfo),
    PoseGpt(Box<PoseGptInfo>),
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
    /// The typed per-role information.
    pub role_info: RoleInfo,
    /// Speech encoder: declares band-limited attention (`attention_left` and `attention_right`).
    pub bounded_attention: bool,
    /// Expression: `receptive_field_frames`, when declared.
    pub receptive_field_frames: Option<usize>,
    pub metadata: BTreeMap<String, String>,
}

impl ModelInfo {
    /// True when the model declares a bounded receptive field inside its `context` + `lookahead` (speech
    /// encoder: band-limited attention, `attention_left`/`attention_right`; expression: `receptive_field_frames`
    /// <= `context`). Then a longer window gives the same frames as the live 40 ms windows, so offline
    /// rendering may batch. A model with full attention (e.g. a stock HuBERT) depends on its window length.
    pub fn window_independent(&self) -> bool {
        match self.role {
            Role::SpeechEncoder | Role::SpeechEncoderContext => self.bounded_attention,
            Role::Expression => self
                .receptive_field_frames
                .is_some_and(|rf| rf <= self.context),
            _ => false,
        }
    }

    /// Pose GPT's typed info (`None` for other roles).
    pub fn pose_gpt(&self) -> Option<&PoseGptInfo> {
        match &self.role_info {
            RoleInfo::PoseGpt(g) => Some(g),
            _ => None,
        }
    }

    /// The VQ decoder's typed info (`None` for other roles).
    pub fn pose_vq_decoder(&self) -> Option<PoseVqDecoderInfo> {
        match &self.role_info {
            RoleInfo::PoseVqDecoder(d) => Some(*d),
            _ => None,
        }
    }

    /// The VQ encoder's typed info (`None` for other roles).
    pub fn pose_vq_encoder(&self) -> Option<PoseVqEncoderInfo> {
        match &self.role_info {
            RoleInfo::PoseVqEncoder(e) => Some(*e),
            _ => None,
        }
    }
}

fn mismatch(path: &Path, m: impl Into<String>) -> ModelError {
    ModelError::Contract {
        path: path.to_path_buf(),
        mismatch: m.into(),
    }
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

/// Checks a declared tensor against its spec; returns its static [`Dim::Width`], if the spec has one.
fn check_tensor(
    t: &TensorDecl,
    spec: &TensorSpec,
    meta: &Parsed,
    path: &Path,
) -> Result<Option<usize>, ModelError> {
    let dtype = spec.dtype.as_str();
    if t.dtype != dtype {
        return Err(mismatch(
            path,
            format!("`{}` has dtype {}, expected {dtype}", t.name, t.dtype),
        ));
    }
    let rank = spec.dims.len();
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
    let mut width = None;
    for (axis, (&d, &got)) in spec.dims.iter().zip(&t.shape).enumerate() {
        if d == Width {
            if got <= 0 {
                return Err(mismatch(path, format!("`{}` needs a static width", t.name)));
            }
            width = Some(got as usize);
        }
        if let Some(want) = meta.dim(d) {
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
    }
    Ok(width)
}

/// Checks the declared tensors against the role's table; returns the widths of the optional inputs present.
fn check_tensors(
    c: &RoleContract,
    meta: &Parsed,
    inputs: &[TensorDecl],
    outputs: &[TensorDecl],
    path: &Path,
) -> Result<BTreeMap<String, usize>, ModelError> {
    for spec in c.inputs {
        check_tensor(find(inputs, spec.name, "input", path)?, spec, meta, path)?;
    }
    let mut conditioning = BTreeMap::new();
    for t in inputs
        .iter()
        .filter(|t| !c.inputs.iter().any(|s| s.name == t.name))
    {
        match c.optional_inputs.iter().find(|s| s.name == t.name) {
            Some(spec) => {
                if let Some(w) = check_tensor(t, spec, meta, path)? {
                    conditioning.insert(t.name.clone(), w);
                }
            }
            None if c.closed_inputs => {
                let allowed: Vec<&str> = c
                    .inputs
                    .iter()
                    .chain(c.optional_inputs)
                    .map(|s| s.name)
                    .collect();
                return Err(mismatch(
                    path,
                    format!(
                        "unexpected input `{}` (allowed: {})",
                        t.name,
                        allowed.join(", ")
                    ),
                ));
            }
            None => {}
        }
    }
    for spec in c.outputs {
        check_tensor(find(outputs, spec.name, "output", path)?, spec, meta, path)?;
    }
    Ok(conditioning)
}

/// The checks beyond single keys and tensors, and the typed info, per role.
fn role_info(
    role: Role,
    m: &Parsed,
    info: &mut ModelInfo,
    path: &Path,
) -> Result<RoleInfo, ModelError> {
    match role {
        Role::SpeechEncoder
        | Role::SpeechEncoderFrontend
        | Role::SpeechEncoderContext
        | Role::SpeechEncoderStream => {
            if info.feature_dim == 0 {
                return Err(mismatch(path, "feature_dim is 0"));
            }
            info.sample_rate = m.uint("sample_rate") as u32;
            info.hop = m.uint("hop");
            info.receptive_field = m.uint("receptive_field");
            info.bounded_attention =
                m.text("attention_left").is_some() && m.text("attention_right").is_some();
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
            if info.sample_rate as usize / info.hop != info.frame_rate as usize {
                return Err(mismatch(
                    path,
                    format!(
                        "frame_rate {} != sample_rate / hop = {}",
                        info.frame_rate,
                        info.sample_rate as usize / info.hop
                    ),
                ));
            }
            if info.receptive_field < info.hop {
                return Err(mismatch(path, "receptive_field is smaller than hop"));
            }
            Ok(RoleInfo::Common)
        }
        Role::Expression | Role::ExpressionStep => {
            if info.feature_dim == 0 {
                return Err(mismatch(path, "feature_dim is 0"));
            }
            info.input_rate = m.uint("input_rate") as u32;
            info.receptive_field_frames = m.opt_uint("receptive_field_frames");
            let frame_rate = info.frame_rate;
            if frame_rate == 0 || info.input_rate != 2 * frame_rate {
                return Err(mismatch(
                    path,
                    format!(
                        "input_rate {} must be twice frame_rate {frame_rate}",
                        info.input_rate
                    ),
                ));
            }
            let names = m.text("output_names").unwrap_or_default();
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
            Ok(RoleInfo::Common)
        }
        Role::PoseVqEncoder | Role::PoseVqDecoder | Role::PoseGpt => {
            let w = m.uint("frames_per_code");
            if w == 0 {
                return Err(mismatch(path, "frames_per_code is 0"));
            }
            if info.frame_rate != 25 {
                return Err(mismatch(
                    path,
                    format!("frame_rate is {}, expected 25", info.frame_rate),
                ));
            }
            Ok(match role {
                Role::PoseVqEncoder => {
                    let latent_dim = m.uint("latent_dim");
                    info.feature_dim = latent_dim;
                    RoleInfo::PoseVqEncoder(PoseVqEncoderInfo {
                        token_frames: w,
                        latent_dim,
                    })
                }
                Role::PoseVqDecoder => {
                    let context_codes = m.uint("context_codes");
                    info.context = context_codes;
                    RoleInfo::PoseVqDecoder(PoseVqDecoderInfo {
                        token_frames: w,
                        codebook: m.uint("codebook_size"),
                        context_codes,
                    })
                }
                _ => {
                    let codebook = m.uint("codebook_size");
                    let bos = m.int("bos_id");
                    if bos < codebook as i64 {
                        return Err(mismatch(
                            path,
                            format!("bos_id {bos} is inside the codebook (size {codebook})"),
                        ));
                    }
                    let text = |k| m.text(k).unwrap_or_default().to_string();
                    let g = PoseGptInfo {
                        token_frames: w,
                        codebook,
                        bos,
                        max_context: m.uint("max_context"),
                        layers: m.uint("layers"),
                        heads: m.uint("heads"),
                        head_dim: m.uint("head_dim"),
                        feature_dim: m.uint("feature_dim"),
                        style_dim: m.uint("style_dim"),
                        mel_bins: m.uint("mel_bins"),
                        mel: PoseMelInfo {
                            n_fft: m.uint("mel_n_fft"),
                            win: m.uint("mel_win"),
                            hop: m.uint("mel_hop"),
                            bins: m.uint("mel_bins"),
                            fmin: m.float("mel_fmin"),
                            fmax: m.float("mel_fmax"),
                            window: text("mel_window"),
                            scale: text("mel_scale"),
                            norm: text("mel_norm"),
                            log: text("mel_log"),
                        },
                        temperature: m.opt_float("temperature").map(|t| t as f32),
                        top_k: m.opt_uint("top_k"),
                        encoder_sha256: m.text("encoder_sha256").map(str::to_string),
                    };
                    info.feature_dim = g.feature_dim;
                    info.context = g.max_context;
                    RoleInfo::PoseGpt(Box::new(g))
                }
            })
        }
        Role::Profile | Role::PoseStyles | Role::SpeechClusters => Err(mismatch(
            path,
            format!("role `{role}` is a data file, not an ONNX model"),
        )),
    }
}

impl ModelInfo {
    /// Validates metadata and declared tensors against the contract ([`CONTRACTS`]) for the role in the
    /// metadata.
    pub fn validate(
        path: &Path,
        meta: &BTreeMap<String, String>,
        inputs: &[TensorDecl],
        outputs: &[TensorDecl],
        expected_role: Option<Role>,
    ) -> Result<ModelInfo, ModelError> {
        let get = |key: &str| {
            meta.get(key)
                .ok_or_else(|| mismatch(path, format!("metadata key `{key}` is missing")))
        };
        let role: Role = get("role")?
            .parse()
            .map_err(|e: String| mismatch(path, e))?;
        if let Some(want) = expected_role {
            if want != role {
                return Err(mismatch(path, format!("role is {role}, expected {want}")));
            }
        }
        let version = get("version")?.to_string();
        let Some(contract) = RoleContract::of(role) else {
            return Err(mismatch(
                path,
                format!("role `{role}` is a data file, not an ONNX model"),
            ));
        };
        let m = Parsed::read(contract.metadata, meta, path)?;
        let mut info = ModelInfo {
            role,
            version,
            sample_rate: 0,
            frame_rate: m.uint("frame_rate") as u32,
            input_rate: 0,
            feature_dim: m.uint("feature_dim"),
            hop: 0,
            receptive_field: 0,
            context: m.uint("context"),
            lookahead: m.uint("lookahead"),
            output_names: Vec::new(),
            conditioning: BTreeMap::new(),
            role_info: RoleInfo::Common,
            bounded_attention: false,
            receptive_field_frames: None,
            metadata: meta.clone(),
        };
        info.role_info = role_info(role, &m, &mut info, path)?;
        info.conditioning = check_tensors(contract, &m, inputs, outputs, path)?;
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

    #[test]
    fn every_dimension_key_is_a_required_number_of_its_role() {
        for c in CONTRACTS {
            for spec in c.inputs.iter().chain(c.outputs).chain(c.optional_inputs) {
                for d in spec.dims {
                    if let Meta(k) | TwiceMeta(k) = d {
                        assert!(
                            c.metadata
                                .iter()
                                .any(|m| m.key == *k && m.required && matches!(m.ty, Uint | Int)),
                            "{}: `{}` uses `{k}`, not a required number of the role",
                            c.role,
                            spec.name
                        );
                    }
                }
            }
        }
        assert!(RoleContract::of(Role::Profile).is_none());
    }

    fn gpt_meta() -> BTreeMap<String, String> {
        [
            ("role", "pose_gpt"),
            ("version", "1"),
            ("frames_per_code", "4"),
            ("frame_rate", "25"),
            ("codebook_size", "16"),
            ("bos_id", "16"),
            ("max_context", "8"),
            ("layers", "2"),
            ("heads", "2"),
            ("head_dim", "16"),
            ("feature_dim", "256"),
            ("style_dim", "8"),
            ("mel_bins", "40"),
            ("mel_n_fft", "512"),
            ("mel_win", "400"),
            ("mel_hop", "320"),
            ("mel_fmin", "0.0"),
            ("mel_fmax", "8000.0"),
            ("mel_window", "hann_periodic"),
            ("top_k", "not a number"),
        ]
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect()
    }

    fn gpt_tensors(window: i64) -> (Vec<TensorDecl>, Vec<TensorDecl>) {
        let i = |name: &str, shape: &[i64]| TensorDecl {
            dtype: "i64".into(),
            ..t(name, shape)
        };
        let cache = [2, 2, 8, 16];
        (
            vec![
                i(names::CODE, &[1, 1]),
                i(names::POSITION, &[1]),
                i(names::PAST_LENGTH, &[1]),
                t(names::FEATURES, &[1, window, 256]),
                t(names::MEL, &[1, window, 40]),
                t(names::STYLE, &[1, 8]),
                t(names::PAST_KEY, &cache),
                t(names::PAST_VALUE, &cache),
            ],
            vec![
                t(names::PRESENT_KEY, &cache),
                t(names::PRESENT_VALUE, &cache),
                t(names::LOGITS, &[1, 16]),
            ],
        )
    }

    #[test]
    fn pose_gpt_contract_gives_typed_info() {
        let p = Path::new("gpt.onnx");
        let (ins, outs) = gpt_tensors(8);
        let info = ModelInfo::validate(p, &gpt_meta(), &ins, &outs, Some(Role::PoseGpt)).unwrap();
        let g = info.pose_gpt().unwrap();
        assert_eq!((g.token_frames, g.codebook, g.bos), (4, 16, 16));
        assert_eq!((g.max_context, g.cache_len()), (8, 2 * 2 * 8 * 16));
        assert_eq!((g.mel.bins, g.mel.fmax), (40, 8000.0));
        assert_eq!(g.mel.window, "hann_periodic");
        assert_eq!(g.mel.scale, "");
        assert_eq!(
            g.top_k, None,
            "an optional key that does not parse is absent"
        );
        assert_eq!((info.feature_dim, info.context), (256, 8));
        assert!(info.pose_vq_decoder().is_none());

        // The audio window is 2 w frames.
        let (ins, outs) = gpt_tensors(6);
        let e = ModelInfo::validate(p, &gpt_meta(), &ins, &outs, None).unwrap_err();
        assert!(
            e.to_string().contains("dimension 1 is 6, expected 8"),
            "{e}"
        );
        let mut m = gpt_meta();
        m.insert("bos_id".into(), "3".into());
        let (ins, outs) = gpt_tensors(8);
        let e = ModelInfo::validate(p, &m, &ins, &outs, None).unwrap_err();
        assert!(e.to_string().contains("inside the codebook"), "{e}");
        let mut m = gpt_meta();
        m.insert("layers".into(), "two".into());
        let e = ModelInfo::validate(p, &m, &ins, &outs, None).unwrap_err();
        assert!(e.to_string().contains("`layers` = \"two\""), "{e}");
    }

    #[test]
    fn expression_inputs_outside_the_table_are_refused() {
        let mut m: BTreeMap<String, String> = [
            ("role", "expression"),
            ("version", "1"),
            ("frame_rate", "25"),
            ("input_rate", "50"),
            ("feature_dim", "64"),
            ("context", "8"),
            ("lookahead", "1"),
            ("receptive_field_frames", "8"),
        ]
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
        m.insert("output_names".into(), arkit::NAMES.join(","));
        let p = Path::new("expr.onnx");
        let outs = [t(names::BLENDSHAPES, &[1, -1, 52])];
        let ok = [t(names::FEATURES, &[1, -1, 64]), t(names::STYLE, &[1, 4])];
        let info = ModelInfo::validate(p, &m, &ok, &outs, None).unwrap();
        assert!(info.window_independent());
        let extra = [t(names::FEATURES, &[1, -1, 64]), t("speaker", &[1, 4])];
        let e = ModelInfo::validate(p, &m, &extra, &outs, None).unwrap_err();
        assert!(
            e.to_string()
                .contains("unexpected input `speaker` (allowed: features, identity, style)"),
            "{e}"
        );
        let dynamic = [
            t(names::FEATURES, &[1, -1, 64]),
            t(names::IDENTITY, &[1, -1]),
        ];
        let e = ModelInfo::validate(p, &m, &dynamic, &outs, None).unwrap_err();
        assert!(e.to_string().contains("needs a static width"), "{e}");
    }
}
