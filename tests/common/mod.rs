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
        &mut Pipeline::new(load_models(), rate, &cfg.stream).expect("pipeline"),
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
    let mut batched = Pipeline::offline(Models::load(dir, 1).expect("models"), rate, &cfg.stream)
        .expect("pipeline");
    let is_batched = batched.is_batched();
    let mut live =
        Pipeline::new(Models::load(dir, 1).expect("models"), rate, &cfg.stream).expect("pipeline");
    (
        render_with(&mut batched, mono, rate as usize),
        render_with(&mut live, mono, 4000),
        is_batched,
    )
}

/// Renders `mono` through `p` in blocks of `block` samples; every frame.
pub fn render_with(p: &mut Pipeline, mono: &[f32], block: usize) -> Vec<OutputFrame> {
    let mut out = Vec::new();
    offline::render_mono(
        p,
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

/// A models folder with the shipped speech encoder, expression model and k-means plus the random-weight pose
/// fixtures (plumbing tests of the whole stack with pose; the fixture Pose GPT takes the shipped encoder's
/// 256-wide features).
pub fn models_with_fixture_pose() -> tempfile::TempDir {
    use adamesh::model::manifest::sha256_file;
    let dir = tempfile::tempdir().expect("tempdir");
    let shipped = bundled_models_dir();
    let fx = fixture_models();
    let files: [(&str, PathBuf, &str); 7] = [
        (
            "speech_encoder",
            shipped.join("speech_encoder.onnx"),
            "speech_encoder.onnx",
        ),
        (
            "expression",
            shipped.join("expression.onnx"),
            "expression.onnx",
        ),
        (
            "speech_clusters",
            shipped.join("speech_encoder.kmeans512.npy"),
            "kmeans.npy",
        ),
        (
            "pose_gpt",
            fx.join("fixture_pose_gpt_step.onnx"),
            "gpt.onnx",
        ),
        (
            "pose_vq_encoder",
            fx.join("fixture_pose_vq_encoder.onnx"),
            "vq_enc.onnx",
        ),
        (
            "pose_vq_decoder",
            fx.join("fixture_pose_vq_decoder.onnx"),
            "vq_dec.onnx",
        ),
        (
            "pose_styles",
            fx.join("fixture_pose_styles.amdb"),
            "styles.amdb",
        ),
    ];
    let mut toml = String::from("format = 1\n");
    for (role, src, name) in files {
        let dst = dir.path().join(name);
        std::fs::copy(&src, &dst).unwrap_or_else(|e| panic!("copy {}: {e}", src.display()));
        let bytes = std::fs::metadata(&dst).unwrap().len();
        let sha = sha256_file(&dst).unwrap();
        toml.push_str(&format!(
            "\n[[models]]\nrole = \"{role}\"\nfile = \"{name}\"\nbytes = {bytes}\nsha256 = \"{sha}\"\n"
        ));
    }
    std::fs::write(dir.path().join("manifest.toml"), toml).unwrap();
    dir
}

/// A models folder with only the given roles of the bundled manifest (files copied).
pub fn bundled_subset(roles: &[&str]) -> tempfile::TempDir {
    let dir = tempfile::tempdir().expect("tempdir");
    let src = bundled_models_dir();
    let text = std::fs::read_to_string(src.join("manifest.toml")).expect("manifest");
    let mut out = String::from("format = 1\n");
    for block in text.split("[[models]]").skip(1) {
        let field = |k: &str| {
            block
                .lines()
                .find_map(|l| l.strip_prefix(&format!("{k} = ")))
                .map(|v| v.trim().trim_matches('"').to_string())
                .unwrap_or_default()
        };
        if roles.contains(&field("role").as_str()) {
            let file = field("file");
            let dst = dir.path().join(&file);
            if let Some(p) = dst.parent() {
                std::fs::create_dir_all(p).unwrap();
            }
            std::fs::copy(src.join(&file), &dst).unwrap();
            out.push_str("\n[[models]]");
            out.push_str(block);
        }
    }
    std::fs::write(dir.path().join("manifest.toml"), out).unwrap();
    dir
}

/// An 8-bit RGB or RGBA PNG (Chromium's screenshots are RGB) as RGBA.
pub fn read_png(path: &Path) -> adamesh::viewer::RgbaImage {
    let file = std::io::BufReader::new(std::fs::File::open(path).unwrap());
    let mut reader = png::Decoder::new(file).read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!(info.bit_depth, png::BitDepth::Eight, "{}", path.display());
    let px = &buf[..info.buffer_size()];
    let rgba = match info.color_type {
        png::ColorType::Rgba => px.to_vec(),
        png::ColorType::Rgb => px
            .chunks_exact(3)
            .flat_map(|p| [p[0], p[1], p[2], 255])
            .collect(),
        c => panic!("{}: unexpected PNG colour type {c:?}", path.display()),
    };
    adamesh::viewer::RgbaImage {
        width: info.width,
        height: info.height,
        pixels: rgba,
    }
}
