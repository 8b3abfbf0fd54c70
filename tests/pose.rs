//! The pose adapter in the runtime. Fixture pose models (random weights) for plumbing; agreement with the
//! toolkit on its golden vectors (tests/fixtures/golden/pose_*.amdb, made from the shipped models by
//! `python -m adamesh_train.pose golden`).

mod common;

use adamesh::container::Container;
use adamesh::model::{OnnxModel, Role};
use adamesh::pose::mel::{MelSpectrogram, MelStream};
use adamesh::pose::style::{latent_labels, Clusters, StyleDb, StyleMatrix};
use adamesh::pose::{PoseSampling, PoseStage};
use common::*;
use std::path::{Path, PathBuf};

fn golden(name: &str) -> Container {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/golden")
        .join(name);
    Container::read(&p).unwrap_or_else(|e| panic!("golden file {}: {e}", p.display()))
}

fn model(dir: &Path, file: &str, role: Role) -> OnnxModel {
    OnnxModel::load(&dir.join(file), Some(role), 1).unwrap()
}

fn fixture_stage(sampling: PoseSampling) -> PoseStage {
    let d = fixture_models();
    let gpt = model(&d, "fixture_pose_gpt_step.onnx", Role::PoseGpt);
    let dec = model(&d, "fixture_pose_vq_decoder.onnx", Role::PoseVqDecoder);
    let db = StyleDb::load(&d.join("fixture_pose_styles.amdb")).unwrap();
    let style = db.embedding(db.default_entry()).to_vec();
    PoseStage::new(
        gpt,
        dec,
        MelStream::new(MelSpectrogram::new(40, 0.0, 8000.0)),
        style,
        sampling,
    )
    .unwrap()
}

/// Runs a stage over `frames` feature rows of `audio`, pushing `chunk` encoder frames at a time.
fn run_stage(
    stage: &mut PoseStage,
    audio: &[f32],
    feats: &[Vec<f32>],
    chunk: usize,
) -> Vec<(u64, [f32; 3])> {
    let mut out = Vec::new();
    let total_frames = feats.len() as u64 / 2;
    for (i, part) in feats.chunks(chunk).enumerate() {
        let a = (i * chunk * 320).min(audio.len());
        let b = ((i + 1) * chunk * 320).min(audio.len());
        let rows: Vec<&[f32]> = part.iter().map(|r| r.as_slice()).collect();
        stage.push(&audio[a..b], &rows).unwrap();
        while let Some((k, p)) = stage.ready.pop_front() {
            out.push((k, [p.pitch, p.yaw, p.roll]));
        }
    }
    stage.finish(total_frames).unwrap();
    while let Some((k, p)) = stage.ready.pop_front() {
        out.push((k, [p.pitch, p.yaw, p.roll]));
    }
    out
}

fn synthetic(frames: usize) -> (Vec<f32>, Vec<Vec<f32>>) {
    let audio: Vec<f32> = (0..frames * 320 + 80)
        .map(|i| ((i as f32 * 0.013).sin() * (i as f32 * 0.0007).cos()) * 0.4)
        .collect();
    let feats = (0..frames)
        .map(|t| {
            (0..256)
                .map(|d| ((t * 31 + d * 7) % 17) as f32 * 0.1 - 0.8)
                .collect()
        })
        .collect();
    (audio, feats)
}

#[test]
fn pose_stage_covers_every_frame_and_ignores_chunking() {
    let greedy = PoseSampling {
        temperature: 0.0,
        top_k: 1,
        seed: 0,
    };
    let (audio, feats) = synthetic(300); // 150 output frames = 38 tokens > max_context 8 (rolling cache)
    let whole = run_stage(&mut fixture_stage(greedy), &audio, &feats, 300);
    assert!(whole.len() >= 150, "{} pose frames", whole.len());
    for (i, (k, p)) in whole.iter().enumerate() {
        assert_eq!(*k, i as u64);
        assert!(p.iter().all(|v| v.is_finite() && v.abs() <= 90.0));
    }
    for chunk in [1usize, 2, 7, 64] {
        assert_eq!(
            run_stage(&mut fixture_stage(greedy), &audio, &feats, chunk),
            whole,
            "chunk {chunk}"
        );
    }
    // Sampling: the same seed gives the same motion, another seed another.
    let s = |seed| PoseSampling {
        temperature: 1.0,
        top_k: 8,
        seed,
    };
    let a = run_stage(&mut fixture_stage(s(1)), &audio, &feats, 2);
    assert_eq!(a, run_stage(&mut fixture_stage(s(1)), &audio, &feats, 5));
    assert_ne!(a, run_stage(&mut fixture_stage(s(2)), &audio, &feats, 2));
    // Reset equals fresh.
    let mut st = fixture_stage(greedy);
    let _ = run_stage(&mut st, &audio, &feats[..40], 3);
    st.reset();
    assert_eq!(run_stage(&mut st, &audio, &feats, 300), whole);
}

#[test]
fn mel_equals_the_toolkit_within_1e_4() {
    let g = golden("pose_mel.amdb");
    let (_, audio) = g.f32("audio").unwrap();
    let (shape, want) = g.f32("mel").unwrap();
    let bins = shape[1];
    let got = MelSpectrogram::new(bins, 0.0, 8000.0).frames(audio);
    assert_eq!(got.len(), want.len());
    let worst = got
        .iter()
        .zip(want)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(worst <= 1e-4, "mel differs by {worst}");
    // Streaming in odd pieces gives the same frames.
    let mut s = MelStream::new(MelSpectrogram::new(bins, 0.0, 8000.0));
    let mut streamed = Vec::new();
    for c in audio.chunks(123) {
        s.push(c, &mut streamed);
    }
    assert_eq!(streamed, got);
}

#[test]
fn vq_models_and_windowed_decoding_match_the_toolkit() {
    let g = golden("pose_vq.amdb");
    let dir = bundled_models_dir();
    let mut enc = model(&dir, "pose_vq_encoder.onnx", Role::PoseVqEncoder);
    let mut dec = model(&dir, "pose_vq_decoder.onnx", Role::PoseVqDecoder);
    let (ps, pose) = g.f32("enc_pose").unwrap();
    let (_, lat) = g.f32("enc_latents").unwrap();
    let got = enc.run(&[("pose", ps, pose)], "latents").unwrap().1;
    let worst = got
        .iter()
        .zip(lat)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(worst < 1e-4, "latents differ by {worst}");
    let (_, codes) = g.i64("dec_codes").unwrap();
    let (_, want) = g.f32("dec_pose").unwrap();
    let ctx = dec.info.context;
    let w: usize = dec.info.meta_num("frames_per_code", &dec.path).unwrap();
    // The runtime decodes each new code with its `context_codes` predecessors: equal to the full decode.
    for n in 0..codes.len() {
        let lo = n.saturating_sub(ctx);
        let c = &codes[lo..=n];
        let out = dec
            .run_typed(
                &[adamesh::model::onnx::Input::I64("codes", &[1, c.len()], c)],
                &["pose"],
            )
            .unwrap()
            .remove(0)
            .1;
        let last = &out[(c.len() - 1) * w * 3..];
        let full = &want[n * w * 3..(n + 1) * w * 3];
        let worst = last
            .iter()
            .zip(full)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(
            worst < 1e-3,
            "code {n}: windowed decode differs by {worst} degrees"
        );
    }
}

#[test]
fn pose_gpt_rolling_cache_rollout_matches_the_toolkit() {
    let g = golden("pose_gpt.amdb");
    let dir = bundled_models_dir();
    let gpt = model(&dir, "pose_gpt_step.onnx", Role::PoseGpt);
    let dec = model(&dir, "pose_vq_decoder.onnx", Role::PoseVqDecoder);
    let (fs, feats) = g.f32("features").unwrap();
    let (ms, mel) = g.f32("mel").unwrap();
    let (_, style) = g.f32("style").unwrap();
    let (_, codes) = g.i64("codes").unwrap();
    let (_, want_pose) = g.f32("pose").unwrap();
    let greedy = PoseSampling {
        temperature: 0.0,
        top_k: 1,
        seed: 0,
    };
    let mel_spec = MelSpectrogram::new(ms[1], 0.0, 8000.0);
    let mut st =
        PoseStage::new(gpt, dec, MelStream::new(mel_spec), style.to_vec(), greedy).unwrap();
    let d = fs[1];
    let rows: Vec<&[f32]> = feats.chunks(d).collect();
    let w = st.geometry().w;
    assert!(
        codes.len() > st.geometry().max_context,
        "the golden rollout must pass the cache size"
    );
    // Features and mel arrive 2 frames (one 40 ms step) at a time, as live.
    let mut got = Vec::new();
    for (i, r) in rows.chunks(2).enumerate() {
        st.push_rows(&mel[i * 2 * ms[1]..(i * 2 + r.len()) * ms[1]], r)
            .unwrap();
        while let Some((k, p)) = st.ready.pop_front() {
            got.push((k, [p.pitch, p.yaw, p.roll]));
        }
    }
    // Every token whose audio window is complete was sampled: tokens 0..=N-1 need frames < 2 w (N - 1).
    assert!(got.len() >= (codes.len() - 1) * w);
    let mut worst = 0.0f32;
    for (k, p) in &got {
        let k = *k as usize;
        if k >= codes.len() * w {
            break;
        }
        for j in 0..3 {
            worst = worst.max((p[j] - want_pose[k * 3 + j]).abs());
        }
    }
    assert!(
        worst < 1e-3,
        "greedy rollout pose differs by {worst} degrees (codes diverged?)"
    );
}

#[test]
fn style_matrix_and_retrieval_match_the_toolkit() {
    let g = golden("pose_retrieval.amdb");
    let dir = bundled_models_dir();
    let (fs, feats) = g.f32("features").unwrap();
    let clusters = Clusters::load(&dir.join("speech_encoder.kmeans512.npy"), fs[1]).unwrap();
    let (_, want_fc) = g.i64("frame_clusters").unwrap();
    let fc: Vec<usize> = feats.chunks(fs[1]).map(|f| clusters.assign(f)).collect();
    let same = fc
        .iter()
        .zip(want_fc)
        .filter(|(a, b)| **a as i64 == **b)
        .count();
    assert_eq!(same, fc.len(), "frame clusters differ");
    let (ls, lat) = g.f32("latents").unwrap();
    let (_, want_labels) = g.i64("labels").unwrap();
    let w: usize = g.meta_u64("frames_per_code").unwrap() as usize;
    let labels = latent_labels(&fc, ls[0], w);
    assert_eq!(
        labels.iter().map(|&l| l as i64).collect::<Vec<_>>(),
        want_labels
    );
    let m = StyleMatrix::from_latents(lat, &labels, ls[1]);
    assert_eq!(m.clusters, g.i64("clusters").unwrap().1);
    let (_, want_v) = g.f32("vectors").unwrap();
    let worst = m
        .vectors
        .iter()
        .zip(want_v)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(worst < 1e-5);
    let db = StyleDb::load(&dir.join("pose_styles.amdb")).unwrap();
    let (idx, dist) = db.retrieve(&m);
    assert_eq!(idx as i64, g.i64("retrieved").unwrap().1[0]);
    let (_, want_d) = g.f32("distances").unwrap();
    for (a, b) in dist.iter().zip(want_d) {
        match a {
            Some(a) => assert!((*a as f32 - b).abs() < 1e-3 * b.abs().max(1.0)),
            None => assert!(b.is_infinite()),
        }
    }
}
