//! The streamed speech encoder (front-end + `speech_encoder.stream.onnx`, the bundled models) against the
//! windowed one (front-end + context graph on the window): the same features at every lookahead the runtime
//! allows, from the start of a stream, after a reset mid-stream, and at the end (`finish` pads with silence).

mod common;

use adamesh::pipeline::encoder::SplitEncoder;
use adamesh::pipeline::{EncoderStage, EncoderWindow, FeatureFrame, Models, StreamingStage};
use common::*;

/// An encoder stage on the bundled models: streamed (`stream`) or windowed, at `lookahead` frames.
fn stage(lookahead: usize, stream: bool) -> EncoderStage {
    let models = Models::load(&bundled_models_dir(), 1).unwrap();
    let mut split: SplitEncoder = models
        .encoder_split
        .expect("the bundle lists the split graphs");
    assert!(split.stream.is_some(), "the bundle lists the stream graph");
    if !stream {
        split.stream = None;
    }
    let window = EncoderWindow {
        context: models.encoder.info.context,
        step: 2,
        lookahead,
    };
    let s = EncoderStage::new(models.encoder, window)
        .with_split(split)
        .unwrap();
    assert_eq!(s.is_streamed(), stream);
    s
}

/// Features of `audio` fed in `chunk`-sample pieces, then `finish`.
fn run(stage: &mut EncoderStage, audio: &[f32], chunk: usize) -> Vec<FeatureFrame> {
    let mut out = Vec::new();
    for c in audio.chunks(chunk) {
        stage.step(c, &mut out).unwrap();
    }
    stage.finish(&mut out).unwrap();
    out
}

fn worst(a: &[FeatureFrame], b: &[FeatureFrame]) -> f32 {
    assert_eq!(a.len(), b.len());
    let mut w = 0.0f32;
    for (x, y) in a.iter().zip(b) {
        assert_eq!(x.index, y.index);
        assert_eq!(x.newest_sample, y.newest_sample);
        for (p, q) in x.values.iter().zip(&y.values) {
            w = w.max((p - q).abs());
        }
    }
    w
}

fn speech() -> Vec<f32> {
    let (mono, rate) = demo_mono();
    assert_eq!(rate, 16000);
    mono[..(rate as usize * 6).min(mono.len())].to_vec()
}

#[test]
fn streamed_features_equal_the_windowed_ones_at_every_lookahead() {
    let audio = speech();
    // 20, 40 and 80 ms (the contract's 4 frames), and 0 and 120 ms (beyond the contract: the same as 80).
    for lookahead in [1usize, 2, 4, 0, 6] {
        let windowed = run(&mut stage(lookahead, false), &audio, 640);
        let streamed = run(&mut stage(lookahead, true), &audio, 640);
        assert!(windowed.len() >= 290, "{} frames", windowed.len());
        let w = worst(&windowed, &streamed);
        println!("lookahead {lookahead}: streamed vs windowed max abs {w:e}");
        assert!(w < 1e-4, "lookahead {lookahead}: streamed differs by {w}");
        // Odd pushes (several windows in one step, frames split across pushes) change nothing.
        let odd = run(&mut stage(lookahead, true), &audio, 1111);
        let w = worst(&windowed, &odd);
        assert!(w < 1e-4, "lookahead {lookahead}, 1111-sample pushes: {w}");
    }
}

#[test]
fn a_reset_mid_stream_starts_the_stream_graph_afresh() {
    let audio = speech();
    let (a, b) = audio.split_at(16000 * 2 + 777);
    for lookahead in [1usize, 2, 4] {
        let want = run(&mut stage(lookahead, false), b, 640);
        let mut s = stage(lookahead, true);
        let mut out = Vec::new();
        for c in a.chunks(640) {
            s.step(c, &mut out).unwrap();
        }
        assert!(!out.is_empty());
        s.reset();
        let got = run(&mut s, b, 640);
        let w = worst(&want, &got);
        assert!(
            w < 1e-4,
            "lookahead {lookahead}: after a reset, differs by {w}"
        );
    }
}

#[test]
fn the_stream_state_matters() {
    // Sensitivity of the tests above: the features after the first window depend on the stream's state, so
    // a stage whose state was not reset (a stream continued on other audio) gives other features.
    let audio = speech();
    let (a, b) = audio.split_at(16000 * 2);
    let want = run(&mut stage(2, true), b, 640);
    let mut s = stage(2, true);
    let mut out = Vec::new();
    for c in a.chunks(640) {
        s.step(c, &mut out).unwrap();
    }
    let mut got = Vec::new();
    for c in b.chunks(640) {
        s.step(c, &mut got).unwrap();
    }
    assert!(got.len() >= 20);
    let diff = want
        .iter()
        .zip(&got)
        .take(20)
        .flat_map(|(x, y)| x.values.iter().zip(&y.values).map(|(p, q)| (p - q).abs()))
        .fold(0.0f32, f32::max);
    assert!(diff > 1e-2, "continued stream equals a fresh one ({diff})");
}

#[test]
fn a_file_that_is_not_a_stream_graph_is_refused_at_load() {
    // The manifest's stream entry pointing at the context graph (same checksum lines): the contract check
    // names the file and the role instead of running it.
    let dir = bundled_subset(&[
        "speech_encoder",
        "speech_encoder_frontend",
        "speech_encoder_context",
        "speech_encoder_stream",
        "expression",
    ]);
    let path = dir.path().join("manifest.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    let blocks: Vec<&str> = text.split("[[models]]").collect();
    let ctx = blocks
        .iter()
        .find(|b| b.contains("role = \"speech_encoder_context\""))
        .unwrap();
    let fake = ctx.replace("speech_encoder_context", "speech_encoder_stream");
    let out: Vec<String> = blocks
        .iter()
        .map(|b| {
            if b.contains("role = \"speech_encoder_stream\"") {
                fake.clone()
            } else {
                b.to_string()
            }
        })
        .collect();
    std::fs::write(&path, out.join("[[models]]")).unwrap();
    let err = match Models::load(dir.path(), 1) {
        Ok(_) => panic!("a context graph loaded as the stream graph"),
        Err(e) => adamesh::error::chain(&e),
    };
    assert!(
        err.contains("speech_encoder.context.onnx")
            && err.contains("expected speech_encoder_stream"),
        "{err}"
    );
}
