//! Tensor names of the model contract ([`super::contract::CONTRACTS`]); the stages use these, never literals.

/// Speech encoder (and its front-end): 16 kHz samples f32 [1, samples].
pub const INPUT_VALUES: &str = "input_values";
/// The speech encoder front-end's per-frame features, the context graph's input: f32 [1, frames, feature_dim].
pub const FRAME_FEATURES: &str = "frame_features";
/// Speech encoder stream graph: its state in, f32 [1, state_rows, feature_dim] (zeros at a stream's start),
/// the state after the call out, and the frames fed before the call, i64 [1].
pub const STATE: &str = "state";
pub const STATE_OUT: &str = "state_out";
pub const PAST_FRAMES: &str = "past_frames";
/// Speech encoder features: f32 [1, frames, feature_dim].
pub const LAST_HIDDEN_STATE: &str = "last_hidden_state";
/// Expression model input (encoder features) and Pose GPT audio features: f32 [1, frames, feature_dim].
pub const FEATURES: &str = "features";
/// Expression conditioning: identity embedding f32 [1, I].
pub const IDENTITY: &str = "identity";
/// Expression conditioning f32 [1, S]; Pose GPT style embedding f32 [1, style_dim].
pub const STYLE: &str = "style";
/// Expression output: 52 ARKit weights per frame, f32 [1, frames / 2, 52].
pub const BLENDSHAPES: &str = "blendshapes";
/// Head pose in degrees (pitch, yaw, roll): VQ encoder input and VQ decoder output, f32 [1, frames, 3].
pub const POSE: &str = "pose";
/// VQ encoder output: f32 [1, frames / w, latent_dim].
pub const LATENTS: &str = "latents";
/// VQ decoder input: i64 [1, N].
pub const CODES: &str = "codes";
/// Pose GPT: the previous code (or BOS), i64 [1, 1].
pub const CODE: &str = "code";
/// Pose GPT: the token's position, i64 [1].
pub const POSITION: &str = "position";
/// Pose GPT: log-mel frames of the token's audio window, f32 [1, 2 w, mel_bins].
pub const MEL: &str = "mel";
/// Pose GPT rolling key-value cache in, f32 [layers, heads, max_context, head_dim].
pub const PAST_KEY: &str = "past_key";
pub const PAST_VALUE: &str = "past_value";
/// Pose GPT: valid cache entries, i64 [1].
pub const PAST_LENGTH: &str = "past_length";
/// Pose GPT: next-code logits, f32 [1, codebook_size].
pub const LOGITS: &str = "logits";
/// Pose GPT rolling key-value cache out (rolled by one entry).
pub const PRESENT_KEY: &str = "present_key";
pub const PRESENT_VALUE: &str = "present_value";
/// Expression step graph: the rolling cache in / out, f32 [layers, 3, cache_frames, width].
pub const CACHE: &str = "cache";
pub const CACHE_OUT: &str = "cache_out";
/// Expression step graph: 1 where a cached key row holds a frame, f32 [1, cache_frames].
pub const CACHE_VALID: &str = "cache_valid";
pub const CACHE_VALID_OUT: &str = "cache_valid_out";
