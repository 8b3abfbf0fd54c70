//! Shared parts of the adaptation-step benchmark: the workload's shapes (those of
//! `training/adamesh_train/expression` `ExpressionConfig` and `train.adapt()`), a seeded generator for the
//! random weights (timing does not depend on trained values), and the timing statistics.

use std::time::Instant;

/// Shapes of one adaptation step. `full()` is the real one; `tiny()` is the gradient-check case.
#[derive(Clone, Copy, Debug)]
pub struct Shape {
    /// Model width d.
    pub width: usize,
    /// Attention heads.
    pub heads: usize,
    /// Conformer depthwise-conv kernel and identity-encoder conv kernel.
    pub kernel: usize,
    /// Banded causal attention of the decoder: frames t - band ..= t.
    pub band: usize,
    /// Feed-forward expansion.
    pub ff_mult: usize,
    /// Style and identity embedding sizes.
    pub emb: usize,
    /// Output channels (ARKit blendshapes).
    pub n_out: usize,
    /// Reference track frames (style + identity encoders, batch 1).
    pub ref_frames: usize,
    /// Decoder batch and crop (frames).
    pub batch: usize,
    pub crop: usize,
    /// Conformer layers in the style encoder and in the decoder.
    pub style_layers: usize,
    pub decoder_layers: usize,
}

impl Shape {
    pub fn full() -> Self {
        Shape {
            width: 128,
            heads: 4,
            kernel: 5,
            band: 4,
            ff_mult: 2,
            emb: 128,
            n_out: 52,
            ref_frames: 250,
            batch: 8,
            crop: 48,
            style_layers: 2,
            decoder_layers: 2,
        }
    }

    pub fn tiny() -> Self {
        Shape {
            width: 8,
            heads: 2,
            kernel: 5,
            band: 2,
            ff_mult: 2,
            emb: 6,
            n_out: 5,
            ref_frames: 7,
            batch: 2,
            crop: 6,
            style_layers: 1,
            decoder_layers: 1,
        }
    }
}

/// MoLoRA ranks (molora.DEFAULT_RANKS) and scale numerator (molora.ALPHA).
pub const RANKS: [usize; 4] = [4, 8, 16, 32];
pub const ALPHA: f64 = 8.0;
/// Adam learning rate of `adapt()` for mode molora.
pub const LR: f64 = 2e-3;

/// SplitMix64: deterministic random weights without a dependency.
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Rng(seed)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [-a, a).
    pub fn uniform(&mut self, n: usize, a: f64) -> Vec<f64> {
        (0..n)
            .map(|_| ((self.next_u64() >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0) * a)
            .collect()
    }
}

/// Rank of a branch after molora's clamp `min(r, m, n)`.
pub fn clamp_rank(r: usize, m: usize, n: usize) -> usize {
    r.min(m).min(n)
}

/// Times `steps` calls of `f` after `warmup` calls; returns milliseconds per call.
pub fn time_steps<E>(
    warmup: usize,
    steps: usize,
    mut f: impl FnMut() -> Result<(), E>,
) -> Result<Vec<f64>, E> {
    for _ in 0..warmup {
        f()?;
    }
    let mut out = Vec::with_capacity(steps);
    for _ in 0..steps {
        let t = Instant::now();
        f()?;
        out.push(t.elapsed().as_secs_f64() * 1e3);
    }
    Ok(out)
}

pub fn percentile(v: &[f64], p: f64) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(|a, b| a.total_cmp(b));
    if s.is_empty() {
        return f64::NAN;
    }
    let i = ((s.len() - 1) as f64 * p).round() as usize;
    s[i]
}

/// Command-line options shared by the candidate binaries: `--steps N --warmup N --gradcheck`.
pub struct Opts {
    pub steps: usize,
    pub warmup: usize,
    pub gradcheck: bool,
}

impl Opts {
    pub fn parse() -> Self {
        let mut o = Opts {
            steps: 30,
            warmup: 5,
            gradcheck: false,
        };
        let args: Vec<String> = std::env::args().skip(1).collect();
        let mut i = 0;
        while i < args.len() {
            match args[i].as_str() {
                "--steps" => {
                    o.steps = args
                        .get(i + 1)
                        .and_then(|s| s.parse().ok())
                        .unwrap_or(o.steps)
                }
                "--warmup" => {
                    o.warmup = args
                        .get(i + 1)
                        .and_then(|s| s.parse().ok())
                        .unwrap_or(o.warmup)
                }
                "--gradcheck" => {
                    o.gradcheck = true;
                    i += 1;
                    continue;
                }
                _ => {}
            }
            i += 2;
        }
        o
    }
}

/// Threads the candidate's CPU kernels use (rayon and matrixmultiply read these variables).
pub fn threads() -> usize {
    std::env::var("RAYON_NUM_THREADS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(0)
}

/// One JSON line with the timing result.
pub fn report_timing(candidate: &str, ms: &[f64], trainable: usize, loss0: f64, loss_last: f64) {
    println!(
        "{{\"candidate\":\"{candidate}\",\"kind\":\"timing\",\"threads\":{},\"steps\":{},\"median_ms\":{:.3},\"p10_ms\":{:.3},\"p90_ms\":{:.3},\"trainable_parameters\":{trainable},\"loss_first\":{loss0:.6},\"loss_last\":{loss_last:.6}}}",
        threads(),
        ms.len(),
        percentile(ms, 0.5),
        percentile(ms, 0.1),
        percentile(ms, 0.9)
    );
}

/// One JSON line with the gradient check: autodiff vs central finite differences (f64, tiny shapes).
pub fn report_gradcheck(candidate: &str, checked: usize, max_abs_err: f64, max_rel_err: f64) {
    let pass = max_rel_err < 1e-4 || max_abs_err < 1e-8;
    println!(
        "{{\"candidate\":\"{candidate}\",\"kind\":\"gradcheck\",\"checked\":{checked},\"max_abs_err\":{max_abs_err:.3e},\"max_rel_err\":{max_rel_err:.3e},\"pass\":{pass}}}"
    );
}
