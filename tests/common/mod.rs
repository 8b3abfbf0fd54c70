#![allow(dead_code)]
//! Shared helpers of the integration tests.

pub mod vmic;
pub mod xvfb;

use adamesh::audio::wav;
use adamesh::config::Config;
use adamesh::frame::OutputFrame;
use adamesh::pipeline::{offline, Models, Pipeline};
use std::path::{Path, PathBuf};

pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The random-weight fixture models (plumbing tests only; never the product's default).
pub fn fixture_models() -> PathBuf {
    root().join("tests/fixtures/models")
}

pub fn demo_wav() -> PathBuf {
    root().join("assets/demo/demo.wav")
}

pub fn fixture_config() -> Config {
    let mut c = Config::default();
    c.models.dir = fixture_models();
    c
}

pub fn load_models() -> Models {
    Models::load(&fixture_models(), 1).expect("fixture models load")
}

/// Offline frames of mono audio at `rate`, pushed in `block`-sample pieces, in the live pipeline's windows.
pub fn offline_frames(cfg: &Config, mono: &[f32], rate: u32, block: usize) -> Vec<OutputFrame> {
    render_with(
        Pipeline::new(load_models(), rate, &cfg.stream).expect("pipeline"),
        mono,
        block,
    )
}

/// The shipped models of models/ (the bundled default).
pub fn bundled_models_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models")
}

/// Frames of `adamesh render` (batched windows where the models allow it) with the models in `dir`; and
/// those of the live windows with the same models.
pub fn render_both(
    dir: &Path,
    mono: &[f32],
    rate: u32,
) -> (Vec<OutputFrame>, Vec<OutputFrame>, bool) {
    let cfg = Config::default();
    let batched = Pipeline::offline(Models::load(dir, 1).expect("models"), rate, &cfg.stream)
        .expect("pipeline");
    let is_batched = batched.is_batched();
    let live =
        Pipeline::new(Models::load(dir, 1).expect("models"), rate, &cfg.stream).expect("pipeline");
    (
        render_with(batched, mono, rate as usize),
        render_with(live, mono, 4000),
        is_batched,
    )
}

fn render_with(mut p: Pipeline, mono: &[f32], block: usize) -> Vec<OutputFrame> {
    let mut out = Vec::new();
    offline::render_mono(
        &mut p,
        mono,
        block,
        |f| {
            out.push(*f);
            Ok(())
        },
        |_, _| {},
    )
    .expect("render");
    out
}

pub fn demo_mono() -> (Vec<f32>, u32) {
    let a = wav::read_wav(&demo_wav()).expect("demo wav");
    (a.to_mono(), a.sample_rate)
}

pub fn write_wav(path: &Path, spec: hound::WavSpec, samples: &[f32]) {
    let mut w = hound::WavWriter::create(path, spec).unwrap();
    match (spec.sample_format, spec.bits_per_sample) {
        (hound::SampleFormat::Float, 32) => {
            samples.iter().for_each(|&s| w.write_sample(s).unwrap())
        }
        (hound::SampleFormat::Int, bits) => {
            let full = ((1i64 << (bits - 1)) - 1) as f32;
            samples
                .iter()
                .for_each(|&s| w.write_sample((s.clamp(-1.0, 1.0) * full) as i32).unwrap())
        }
        other => panic!("unsupported spec {other:?}"),
    }
    w.finalize().unwrap();
}
