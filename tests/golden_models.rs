//! The runtime's speech encoder and expression stages against the toolkit's golden vectors
//! (tests/fixtures/golden/encoder_expression.amdb, `python -m adamesh_train.golden`), with the bundled models.

mod common;

use adamesh::container::Container;
use adamesh::pipeline::{offline, EncoderStage, EncoderWindow, Models, Pipeline, StreamingStage};
use common::*;

fn golden() -> Container {
    let p = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/golden/encoder_expression.amdb");
    Container::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

fn check_shas(g: &Container) {
    let m = adamesh::model::Manifest::load(&bundled_models_dir()).unwrap();
    for (key, role) in [
        ("speech_encoder_sha256", adamesh::model::Role::SpeechEncoder),
        ("expression_sha256", adamesh::model::Role::Expression),
    ] {
        assert_eq!(
            g.meta_str(key),
            Some(m.entry(role).unwrap().sha256.as_str()),
            "golden file made from other models: rerun `python -m adamesh_train.golden`"
        );
    }
}

#[test]
fn encoder_stage_equals_the_toolkit_features() {
    let g = golden();
    check_shas(&g);
    let (_, audio) = g.f32("audio").unwrap();
    let (fs, want) = g.f32("features").unwrap();
    let models = Models::load(&bundled_models_dir(), 1).unwrap();
    let ctx = models.encoder.info.context;
    let mut stage = EncoderStage::new(
        models.encoder,
        EncoderWindow {
            context: ctx,
            step: 2,
            lookahead: g.meta_u64("lookahead").unwrap() as usize,
        },
    );
    if let Some(split) = models.encoder_split {
        stage = stage.with_split(split).unwrap();
    }
    let mut out = Vec::new();
    for c in audio.chunks(320 * 2) {
        stage.step(c, &mut out).unwrap();
    }
    stage.finish(&mut out).unwrap();
    assert_eq!(out.len(), fs[0]);
    let mut worst = 0.0f32;
    for (f, row) in out.iter().zip(want.chunks(fs[1])) {
        for (a, b) in f.values.iter().zip(row) {
            worst = worst.max((a - b).abs());
        }
    }
    assert!(worst < 1e-4, "features differ from the toolkit by {worst}");
}

#[test]
fn pipeline_blendshapes_equal_the_toolkit() {
    let g = golden();
    check_shas(&g);
    let (_, audio) = g.f32("audio").unwrap();
    let (bs, want) = g.f32("blendshapes").unwrap();
    let mut cfg = adamesh::config::Config::default();
    cfg.stream.lookahead_ms = 20 * g.meta_u64("lookahead").unwrap() as u32;
    for batched in [false, true] {
        let models = Models::load(&bundled_models_dir(), 1).unwrap();
        let mut p = if batched {
            Pipeline::offline(models, 16000, &cfg.stream).unwrap()
        } else {
            Pipeline::new(models, 16000, &cfg.stream).unwrap()
        };
        let mut frames = Vec::new();
        offline::render_mono(
            &mut p,
            audio,
            640,
            |f| {
                frames.push(*f);
                Ok(())
            },
            |_, _| {},
        )
        .unwrap();
        assert_eq!(frames.len(), bs[0]);
        let mut worst = 0.0f32;
        for (f, row) in frames.iter().zip(want.chunks(52)) {
            for (a, b) in f.face.weights.iter().zip(row) {
                worst = worst.max((a - b.clamp(0.0, 1.0)).abs());
            }
        }
        assert!(
            worst < 1e-4,
            "batched {batched}: blendshapes differ from the toolkit by {worst}"
        );
    }
}
