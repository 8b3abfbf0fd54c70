//! The pipeline on the random-weight fixture models: coverage, chunking invariance, rates and settings.

mod common;

use adamesh::audio::resample;
use common::*;

#[test]
fn offline_frames_cover_the_audio_at_25_fps() {
    let cfg = fixture_config();
    let (mono, rate) = demo_mono();
    let frames = offline_frames(&cfg, &mono, rate, 16000);
    let expect = (mono.len() as f64 / rate as f64 * 25.0).ceil() as usize;
    assert_eq!(frames.len(), expect);
    for (i, f) in frames.iter().enumerate() {
        assert_eq!(f.index, i as u64);
        assert!(f.face.weights.iter().all(|w| (0.0..=1.0).contains(w)));
    }
    // The random model still reacts to the audio: frames are not all equal.
    let first = frames[0].face.weights;
    assert!(frames.iter().any(|f| f.face.weights != first));
}

#[test]
fn push_sizes_do_not_change_frames() {
    let cfg = fixture_config();
    let (mono, rate) = demo_mono();
    let mono = &mono[..rate as usize * 3];
    let reference = offline_frames(&cfg, mono, rate, 16000);
    for block in [1usize, 37, 160, 641, 5000] {
        let got = offline_frames(&cfg, mono, rate, block);
        assert_eq!(got, reference, "block {block}");
    }
}

#[test]
fn batched_offline_render_equals_stream_windows() {
    // The bundled models declare bounded receptive fields: `render` batches 5 s windows and must give the
    // live frames up to float rounding, at every length (partial last batch, shorter than one batch).
    let (mono, rate) = demo_mono();
    for len in [rate as usize / 3, rate as usize * 7 + 123, mono.len()] {
        let (batched, stream, is_batched) = render_both(&bundled_models_dir(), &mono[..len], rate);
        assert!(is_batched);
        assert_eq!(stream.len(), batched.len(), "length {len}");
        let mut worst = 0.0f32;
        for (a, b) in stream.iter().zip(&batched) {
            assert_eq!(a.index, b.index);
            for (x, y) in a.face.weights.iter().zip(&b.face.weights) {
                worst = worst.max((x - y).abs());
            }
        }
        assert!(worst < 1e-4, "length {len}: batched differs by {worst}");
    }
}

#[test]
fn incremental_encoder_equals_the_whole_window_encoder() {
    // The bundled manifest lists the split encoder graphs: the live pipeline runs the conv front-end on new
    // samples only. Its frames must equal those of the whole-window encoder (a manifest without the split).
    use adamesh::pipeline::{Models, Pipeline};
    let plain = bundled_subset(&["speech_encoder", "expression"]);
    let (mono, rate) = demo_mono();
    let mono = &mono[..rate as usize * 4];
    let cfg = adamesh::config::Config::default();
    let run = |dir: &std::path::Path| {
        let models = Models::load(dir, 1).unwrap();
        let split = models.encoder_split.is_some();
        let mut p = Pipeline::new(models, rate, &cfg.stream).unwrap();
        let mut out = Vec::new();
        adamesh::pipeline::offline::render_mono(
            &mut p,
            mono,
            640,
            |f| {
                out.push(*f);
                Ok(())
            },
            |_, _| {},
        )
        .unwrap();
        (out, split)
    };
    let (inc, split) = run(&bundled_models_dir());
    let (whole, no_split) = run(plain.path());
    assert!(split && !no_split);
    assert_eq!(inc.len(), whole.len());
    let worst = inc
        .iter()
        .zip(&whole)
        .flat_map(|(a, b)| {
            a.face
                .weights
                .iter()
                .zip(&b.face.weights)
                .map(|(x, y)| (x - y).abs())
        })
        .fold(0.0f32, f32::max);
    assert!(worst < 1e-4, "incremental encoder frames differ by {worst}");
}

#[test]
fn models_with_full_attention_render_in_live_windows() {
    // The fixture encoder is a stock HubertModel (full attention): its frames depend on the window, so
    // offline rendering must not batch, and gives the live frames exactly.
    let (mono, rate) = demo_mono();
    let (batched, stream, is_batched) =
        render_both(&fixture_models(), &mono[..rate as usize * 2], rate);
    assert!(!is_batched);
    assert_eq!(batched, stream);
}

#[test]
fn settings_change_windows_but_frames_stay_complete() {
    let (mono, rate) = demo_mono();
    let mono = &mono[..rate as usize * 2];
    for (lookahead, hop) in [(0u32, 1usize), (40, 1), (80, 2), (160, 2)] {
        let mut cfg = fixture_config();
        cfg.stream.lookahead_ms = lookahead;
        cfg.stream.hop_frames = hop;
        let frames = offline_frames(&cfg, mono, rate, 3200);
        assert_eq!(frames.len(), 50, "lookahead {lookahead} hop {hop}");
    }
}

#[test]
fn other_rates_and_channels_give_the_same_frame_count() {
    let cfg = fixture_config();
    let (mono, rate) = demo_mono();
    let mono = &mono[..rate as usize * 2];
    for r in [8000u32, 44100, 48000, 192000] {
        let x = resample::resample_all(mono, rate, r).unwrap();
        let frames = offline_frames(&cfg, &x, r, 4096);
        assert_eq!(frames.len(), 50, "rate {r}");
    }
}

#[test]
fn reset_pipeline_equals_a_fresh_one() {
    use adamesh::pipeline::{offline, Pipeline, StreamingStage};
    let cfg = fixture_config();
    let (mono, rate) = demo_mono();
    let a = &mono[..rate as usize * 2];
    let b = &mono[rate as usize * 3..rate as usize * 5];
    let fresh_b = offline_frames(&cfg, b, rate, 4000);
    let mut p = Pipeline::new(load_models(), rate, &cfg.stream).unwrap();
    // Leave it mid-stream (no finish), reset, then render b: must equal a fresh pipeline's frames.
    let mut sink = Vec::new();
    p.step(&a[..a.len() - 1234], &mut sink).unwrap();
    p.reset();
    let mut got = Vec::new();
    offline::render_mono(
        &mut p,
        b,
        4000,
        |f| {
            got.push(*f);
            Ok(())
        },
        |_, _| {},
    )
    .unwrap();
    assert_eq!(got, fresh_b);
}

#[test]
fn any_f32_input_is_repaired_before_resampling() {
    // A library caller (or a broken device) can hand the pipeline any f32: here the demo's s16 bytes read as f32
    // bit patterns (NaN, inf, denormals, values up to 3.4e38), at 48 kHz so that the FFT resampler runs. Huge
    // values overflowed rubato's FFT, which panics inside rubato; the pipeline repairs its input first.
    use adamesh::pipeline::Pipeline;
    let cfg = fixture_config();
    let bytes = std::fs::read(demo_wav()).unwrap();
    let garbage: Vec<f32> = bytes[44..]
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    assert!(garbage.iter().any(|v| !v.is_finite() || v.abs() > 1e6));
    let mut p = Pipeline::new(load_models(), 48000, &cfg.stream).unwrap();
    let frames = render_with(&mut p, &garbage, 4000);
    let want = (garbage.len() as f64 / 48000.0 * 25.0).ceil() as usize;
    assert!(
        frames.len().abs_diff(want) <= 1,
        "{} frames for {} samples at 48 kHz",
        frames.len(),
        garbage.len()
    );
    assert!(frames
        .iter()
        .all(|f| f.face.weights.iter().all(|w| w.is_finite())));
    assert!(p.repaired_input_samples() > 0);
}
