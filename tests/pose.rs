//! The pose adapter in the runtime. Fixture pose models (random weights) for plumbing; agreement with the
//! toolkit on its golden vectors (tests/fixtures/golden/pose_*.amdb, made from the shipped models by
//! `python -m adamesh_train.pose golden`).

mod common;

use adamesh::container::Container;
use adamesh::model::{names, OnnxModel, Role};
use adamesh::pipeline::{FeatureFrame, StreamingStage};
use adamesh::pose::descriptor::PoseDescriptor;
use adamesh::pose::mel::{MelSpectrogram, MelStream};
use adamesh::pose::style::{dynamics, latent_labels, Clusters, StyleDb, StyleMatrix};
use adamesh::pose::{PoseInput, PoseSampling, PoseStage};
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
    let mut poses = Vec::new();
    let frames: Vec<FeatureFrame> = feats
        .iter()
        .enumerate()
        .map(|(i, v)| FeatureFrame {
            index: i as u64,
            values: v.clone(),
            newest_sample: 0,
        })
        .collect();
    for (i, part) in frames.chunks(chunk).enumerate() {
        let a = (i * chunk * 320).min(audio.len());
        let b = ((i + 1) * chunk * 320).min(audio.len());
        let input = PoseInput {
            audio_16k: &audio[a..b],
            features: part,
        };
        stage.step(&input, &mut poses).unwrap();
    }
    stage.finish(&mut poses).unwrap();
    poses
        .iter()
        .map(|p| (p.index, [p.head.pitch, p.head.yaw, p.head.roll]))
        .collect()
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
    let got = enc
        .run(&[(names::POSE, ps, pose)], names::LATENTS)
        .unwrap()
        .1;
    let worst = got
        .iter()
        .zip(lat)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(worst < 1e-4, "latents differ by {worst}");
    let (_, codes) = g.i64("dec_codes").unwrap();
    let (_, want) = g.f32("dec_pose").unwrap();
    let ctx = dec.info.context;
    let w = dec.info.pose_vq_decoder().unwrap().token_frames;
    // The runtime decodes each new code with its `context_codes` predecessors: equal to the full decode.
    for n in 0..codes.len() {
        let lo = n.saturating_sub(ctx);
        let c = &codes[lo..=n];
        let out = dec
            .run_typed(
                &[adamesh::model::onnx::Input::I64(
                    names::CODES,
                    &[1, c.len()],
                    c,
                )],
                &[names::POSE],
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
    let w = st.geometry().token_frames;
    assert!(
        codes.len() > st.geometry().max_context,
        "the golden rollout must pass the cache size"
    );
    // Features and mel arrive 2 frames (one 40 ms step) at a time, as live.
    let mut poses = Vec::new();
    for (i, r) in rows.chunks(2).enumerate() {
        st.push_rows(
            &mel[i * 2 * ms[1]..(i * 2 + r.len()) * ms[1]],
            r,
            &mut poses,
        )
        .unwrap();
    }
    let got: Vec<(u64, [f32; 3])> = poses
        .iter()
        .map(|p| (p.index, [p.head.pitch, p.head.yaw, p.head.roll]))
        .collect();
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
    // The bundled database (3.0.0) uses the pose_descriptor rule and still stores the 1.1.0 dynamics; the
    // toolkit stored the query's dynamics, descriptor and both rules' scores.
    assert!(
        db.has_dynamics() && db.has_descriptor(),
        "the bundled pose style database lacks dynamics or descriptors"
    );
    let q_dyn = dynamics(lat, ls[1]);
    let (_, want_dyn) = g.f32("dynamics").unwrap();
    for (a, b) in q_dyn.iter().zip(want_dyn) {
        assert!((*a as f32 - b).abs() < 1e-5, "dynamics {a} vs {b}");
    }
    let (ps, pose) = g.f32("pose").unwrap();
    let head: Vec<[f32; 3]> = pose[..ls[0] * w * 3]
        .chunks_exact(3)
        .map(|r| [r[0], r[1], r[2]])
        .collect();
    assert_eq!(ps[1], 3);
    let q_desc = PoseDescriptor::from_clips(&[&head]).expect("a non-empty pose");
    let (_, want_desc) = g.f32("descriptor").unwrap();
    let (_, want_mean) = g.f32("mean_pose").unwrap();
    for (a, b) in q_desc
        .values
        .iter()
        .chain(&q_desc.mean)
        .zip(want_desc.iter().chain(want_mean))
    {
        assert!((*a as f32 - b).abs() < 1e-4, "descriptor {a} vs {b}");
    }
    let found = db.retrieve_by_rule(&m, &q_dyn, Some(&q_desc));
    assert_eq!(found.rule, "pose_descriptor");
    assert_eq!(found.index as i64, g.i64("retrieved").unwrap().1[0]);
    let (_, want_d) = g.f32("distances").unwrap();
    for (a, b) in found.distances.iter().zip(want_d) {
        match a {
            Some(a) => assert!((*a as f32 - b).abs() < 1e-3 * b.abs().max(1.0)),
            None => assert!(b.is_infinite()),
        }
    }
    let close = |got: &[f64], want: &[f32], what: &str| {
        assert_eq!(got.len(), want.len(), "{what}: entries");
        for (a, b) in got.iter().zip(want) {
            if b.is_infinite() {
                assert!(a.is_infinite(), "{what}: {a} vs inf");
            } else {
                assert!(
                    (*a as f32 - b).abs() < 1e-4 * b.abs().max(1.0),
                    "{what}: {a} vs {b}"
                );
            }
        }
    };
    let (_, want_ds) = g.f32("descriptor_scores").unwrap();
    close(
        found.scores.as_deref().expect("descriptor scores"),
        want_ds,
        "descriptor score",
    );
    // The 1.1.0 rule is still there for databases without descriptors (and queries without a pose).
    let old = db.retrieve_by_rule(&m, &q_dyn, None);
    assert_eq!(old.rule, "matrix+dynamics");
    let (_, want_s) = g.f32("scores").unwrap();
    close(
        old.scores.as_deref().expect("combined scores"),
        want_s,
        "combined score",
    );
    // The style-matrix rule alone is still there (1.0.0 databases).
    let (idx_matrix, _) = db.retrieve(&m);
    assert!(idx_matrix < db.len());
}

/// The live worker's split step (frames first, pose work after) gives exactly the frames of the one-call step,
/// heads included, at any pop size; and the pose frames were ready before their expression frames (the deferred
/// part never had to run early in steady state).
#[test]
fn deferred_pose_gives_the_same_frames_as_the_whole_step() {
    use adamesh::pipeline::{Models, Pipeline, PipelineFrame};
    let dir = models_with_fixture_pose();
    let (mono, rate) = demo_mono();
    let mono = &mono[..rate as usize * 4];
    let cfg = adamesh::config::Config::default();
    let build = || {
        Pipeline::new(
            Models::load(dir.path(), 1).expect("models"),
            rate,
            &cfg.stream,
        )
        .expect("pipeline")
    };
    let mut whole = build();
    let mut split = build();
    assert!(whole.has_pose());
    for pop in [rate as usize / 50, rate as usize / 200, 4000] {
        whole.reset();
        split.reset();
        let early = split.early_pose_runs();
        let (mut a, mut b) = (Vec::<PipelineFrame>::new(), Vec::<PipelineFrame>::new());
        for chunk in mono.chunks(pop) {
            whole.step(chunk, &mut a).expect("step");
            split.step_critical(chunk, &mut b).expect("critical part");
            split.run_deferred().expect("deferred part");
        }
        whole.finish(&mut a).expect("finish");
        split.finish(&mut b).expect("finish");
        assert!(a.len() > 50, "{} frames", a.len());
        assert_eq!(a, b, "pop of {pop} samples");
        if pop <= rate as usize / 50 {
            assert_eq!(
                split.early_pose_runs(),
                early,
                "the pose ran on the critical path"
            );
        }
        assert!(
            b.windows(2).any(|w| w[0].face.head != w[1].face.head),
            "the head never moves"
        );
    }
}

#[test]
fn full_stack_with_pose_moves_the_head_and_batching_keeps_the_frames() {
    let dir = models_with_fixture_pose();
    let (mono, rate) = demo_mono();
    let mono = &mono[..rate as usize * 6];
    let (batched, stream, is_batched) = render_both(dir.path(), mono, rate);
    assert!(is_batched);
    assert_eq!(batched.len(), stream.len());
    let heads: Vec<[f32; 3]> = stream
        .iter()
        .map(|f| [f.face.head.pitch, f.face.head.yaw, f.face.head.roll])
        .collect();
    assert!(heads.iter().all(|h| h.iter().all(|v| v.is_finite())));
    assert!(
        heads.windows(2).any(|w| w[0] != w[1]),
        "the head never moves"
    );
    // Same features up to float rounding -> the same codes -> the same head (sampling is seeded).
    let mut worst = 0.0f32;
    for (a, b) in stream.iter().zip(&batched) {
        worst = worst.max((a.face.head.yaw - b.face.head.yaw).abs());
    }
    assert!(
        worst < 1e-2,
        "head yaw differs by {worst} degrees between batched and live windows"
    );
}

#[test]
fn profile_create_retrieves_a_style_and_the_runtime_uses_it() {
    let dir = models_with_fixture_pose();
    let work = tempfile::tempdir().unwrap();
    // A reference: 4 s of the demo and a JSONL track whose head nods.
    let (mono, rate) = demo_mono();
    let wav = work.path().join("ref.wav");
    let spec = hound::WavSpec {
        channels: 1,
        sample_rate: rate,
        bits_per_sample: 16,
        sample_format: hound::SampleFormat::Int,
    };
    write_wav(&wav, spec, &mono[..rate as usize * 4]);
    let track = work.path().join("ref.jsonl");
    let mut t = String::from(
        "{\"format\":\"adamesh-animation\",\"version\":1,\"fps\":25.0,\"blendshape_names\":[",
    );
    t.push_str(
        &adamesh::arkit::NAMES
            .iter()
            .map(|n| format!("\"{n}\""))
            .collect::<Vec<_>>()
            .join(","),
    );
    t.push_str("],\"head_units\":\"degrees\"}\n");
    for i in 0..100 {
        let pitch = 8.0 * (i as f32 * 0.4).sin();
        t.push_str(&format!(
            "{{\"frame\":{i},\"time\":{},\"blendshapes\":[{}],\"head\":{{\"pitch\":{pitch},\"yaw\":1.0,\"roll\":0.0}}}}\n",
            i as f64 / 25.0,
            vec!["0.1"; 52].join(",")
        ));
    }
    std::fs::write(&track, t).unwrap();
    let out = work.path().join("me.profile");
    let run = std::process::Command::new(env!("CARGO_BIN_EXE_adamesh"))
        .args([
            "--models",
            dir.path().to_str().unwrap(),
            "profile",
            "create",
            "--audio",
        ])
        .arg(&wav)
        .arg("--track")
        .arg(&track)
        .arg("-o")
        .arg(&out)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{err}");
    assert!(err.contains("database entry"), "{err}");
    let p = adamesh::profile::Profile::read(&out).unwrap();
    let pose = p.pose_style().unwrap().unwrap();
    let db = StyleDb::load(&dir.path().join("styles.amdb")).unwrap();
    assert!((pose.index as usize) < db.len());
    assert_eq!(pose.embedding, db.embedding(pose.index as usize));
    assert!(!pose.clusters.is_empty());
    let show = std::process::Command::new(env!("CARGO_BIN_EXE_adamesh"))
        .args(["profile", "show"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        String::from_utf8_lossy(&show.stdout).contains(&format!("database entry {}", pose.index))
    );
    // Rendering with the profile uses its pose style: the head differs from the default style's (unless
    // the retrieved entry is the default one).
    let render = |profile: &str| {
        let o = work.path().join(format!("{}.jsonl", profile.len()));
        let r = std::process::Command::new(env!("CARGO_BIN_EXE_adamesh"))
            .args([
                "--models",
                dir.path().to_str().unwrap(),
                "--profile",
                profile,
                "render",
            ])
            .arg(&wav)
            .arg("-o")
            .arg(&o)
            .output()
            .unwrap();
        assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
        std::fs::read_to_string(o).unwrap()
    };
    let with = render(out.to_str().unwrap());
    let without = render("none");
    if pose.index as usize != db.default_entry() {
        assert_ne!(with, without);
    }
}

#[test]
fn a_profile_is_bound_once_with_its_pose_style_width_checked_and_pose_off_loads_no_pose_models() {
    use adamesh::container::Tensor;
    use adamesh::pipeline::{Pipeline, PipelineMode};
    let dir = models_with_fixture_pose();
    let work = tempfile::tempdir().unwrap();
    let mut cfg = adamesh::config::Config::default();
    cfg.models.dir = dir.path().to_path_buf();
    cfg.models.profile = "none".into();
    let (pipeline, applied) = Pipeline::from_config(&cfg, 16000, PipelineMode::Live).unwrap();
    assert!(applied.is_none());
    let width = pipeline
        .pose_style_width()
        .expect("the fixture pose models run");
    // A pose style one wider than the Pose GPT's is refused when binding, naming both widths.
    let wide = work.path().join("wide-pose.profile");
    let mut c = Container::new(serde_json::Map::new());
    c.insert(
        "pose_style",
        Tensor::f32(vec![width + 1], vec![0.1; width + 1]),
    );
    c.insert("pose_style_index", Tensor::i64(vec![1], vec![0]));
    c.write(&wide).unwrap();
    let e = pipeline
        .profile_target(1)
        .bind(&wide)
        .err()
        .expect("a pose style of the wrong width is refused")
        .to_string();
    assert!(
        e.contains(&format!("{} wide", width + 1)) && e.contains(&format!("expects {width}")),
        "{e}"
    );
    // The startup path (config -> from_config) refuses it the same way.
    cfg.models.profile = wide.to_str().unwrap().into();
    let e = Pipeline::from_config(&cfg, 16000, PipelineMode::Live)
        .err()
        .expect("refused at startup too")
        .to_string();
    assert!(e.contains("expects"), "{e}");
    // With pose off the pose models are not loaded and the pose style is not used, so the profile applies.
    cfg.pose.enabled = false;
    let (pipeline, applied) = Pipeline::from_config(&cfg, 16000, PipelineMode::Live).unwrap();
    assert!(!pipeline.has_pose());
    assert_eq!(applied.expect("applied").path, wide);
}
