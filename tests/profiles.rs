//! Profiles in the runtime: binding to the base model, merged models, mid-stream switches with a cross-fade,
//! and hostile profile files. Fixture models (random weights; the fixture expression has `identity` [16]).

mod common;

use adamesh::container::{Container, Tensor};
use adamesh::frame::OutputFrame;
use adamesh::pipeline::{offline, Pipeline, StreamingStage, PROFILE_FADE_FRAMES};
use adamesh::profile::Profile;
use common::*;
use std::path::Path;

fn write_profile(
    path: &Path,
    identity: Vec<f32>,
    embed_model: Option<&Path>,
    base_sha: Option<&str>,
) {
    let mut meta = serde_json::Map::new();
    meta.insert("name".into(), "test-person".into());
    if let Some(s) = base_sha {
        meta.insert("base_model_sha256".into(), s.into());
    }
    let mut c = Container::new(meta);
    c.insert("identity", Tensor::f32(vec![identity.len()], identity));
    if let Some(m) = embed_model {
        c.insert("expression_model", Tensor::u8(std::fs::read(m).unwrap()));
    }
    c.write(path).unwrap();
}

fn frames_with(profile: Option<&Path>, mono: &[f32], rate: u32) -> Vec<OutputFrame> {
    let cfg = fixture_config();
    let mut p = Pipeline::new(load_models(), rate, &cfg.stream).unwrap();
    if let Some(path) = profile {
        p.apply_profile_file(path, 1).unwrap();
    }
    let mut out = Vec::new();
    offline::render_mono(
        &mut p,
        mono,
        4000,
        |f| {
            out.push(*f);
            Ok(())
        },
        |_, _| {},
    )
    .unwrap();
    out
}

fn max_diff(a: &[OutputFrame], b: &[OutputFrame]) -> f32 {
    a.iter()
        .zip(b)
        .flat_map(|(x, y)| {
            x.face
                .weights
                .iter()
                .zip(&y.face.weights)
                .map(|(p, q)| (p - q).abs())
        })
        .fold(0.0, f32::max)
}

#[test]
fn profile_conditioning_and_merged_model_reach_the_frames() {
    let dir = tempfile::tempdir().unwrap();
    let (mono, rate) = demo_mono();
    let mono = &mono[..rate as usize * 2];
    let base = frames_with(None, mono, rate);
    // Zero offsets and the base model embedded as the "merged" model: the base frames exactly.
    let same = dir.path().join("same.profile");
    write_profile(
        &same,
        vec![0.0; 16],
        Some(&fixture_models().join("fixture_expression.onnx")),
        None,
    );
    assert_eq!(frames_with(Some(&same), mono, rate), base);
    // An identity offset changes the face.
    let other = dir.path().join("other.profile");
    write_profile(&other, vec![2.0; 16], None, None);
    let moved = frames_with(Some(&other), mono, rate);
    assert_eq!(moved.len(), base.len());
    assert!(max_diff(&moved, &base) > 1e-3);
}

#[test]
fn switching_profiles_mid_stream_cross_fades_without_losing_frames() {
    let dir = tempfile::tempdir().unwrap();
    let (mono, rate) = demo_mono();
    let mono = &mono[..rate as usize * 3];
    let other = dir.path().join("other.profile");
    write_profile(&other, vec![2.0; 16], None, None);
    let a = frames_with(None, mono, rate);
    let b = frames_with(Some(&other), mono, rate);

    let cfg = fixture_config();
    let mut p = Pipeline::new(load_models(), rate, &cfg.stream).unwrap();
    let sender = p.profile_sender();
    let profile = Profile::read(&other).unwrap();
    let mut switch = Some(adamesh::pipeline::ProfileSwitch {
        expression: profile.expression_for(&p.expression_base(), 1).unwrap(),
        pose_style: None,
    });
    let hop = rate as usize / 25;
    let mut got = Vec::new();
    let mut switched_at = None;
    let mut buf = Vec::new();
    for (i, chunk) in mono.chunks(hop).enumerate() {
        if i == 30 {
            assert!(sender.try_send(switch.take().unwrap()).is_ok());
            switched_at = Some(got.len());
        }
        p.step(chunk, &mut buf).unwrap();
        got.extend(buf.drain(..).map(|f| offline::to_output(&f)));
    }
    p.finish(&mut buf).unwrap();
    got.extend(buf.drain(..).map(|f| offline::to_output(&f)));
    assert_eq!(got.len(), a.len(), "no frame lost or added by the switch");
    for (i, f) in got.iter().enumerate() {
        assert_eq!(f.index, i as u64);
    }
    let s = switched_at.unwrap();
    let n = PROFILE_FADE_FRAMES as usize;
    for i in 0..got.len() {
        let (x, y) = (&a[i].face.weights, &b[i].face.weights);
        let w = &got[i].face.weights;
        let alpha = if i < s {
            0.0
        } else if i >= s + n {
            1.0
        } else {
            (i - s + 1) as f32 / (n + 1) as f32
        };
        for k in 0..w.len() {
            let want = alpha * y[k] + (1.0 - alpha) * x[k];
            assert!(
                (w[k] - want).abs() < 1e-5,
                "frame {i} weight {k}: {} vs {want}",
                w[k]
            );
        }
    }
}

#[test]
fn bad_profiles_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = fixture_config();
    let (mono, rate) = demo_mono();
    let _ = &mono;
    let mut p = Pipeline::new(load_models(), rate, &cfg.stream).unwrap();
    let err =
        |path: &Path, p: &mut Pipeline| p.apply_profile_file(path, 1).unwrap_err().to_string();

    let wide = dir.path().join("wide.profile");
    write_profile(&wide, vec![0.0; 128], None, None);
    let e = err(&wide, &mut p);
    assert!(e.contains("identity") && e.contains("expected 16"), "{e}");

    let stale = dir.path().join("stale.profile");
    write_profile(&stale, vec![0.0; 16], None, Some(&"ab".repeat(32)));
    let e = err(&stale, &mut p);
    assert!(e.contains("adapt it again"), "{e}");

    let junk = dir.path().join("junk.profile");
    let wav = dir.path().join("x.wav");
    std::fs::write(&wav, b"RIFF\0\0\0\0WAVEjunkjunkjunk").unwrap();
    write_profile(&junk, vec![0.0; 16], Some(&wav), None);
    let e = err(&junk, &mut p);
    assert!(e.contains("merged expression model"), "{e}");

    let corrupt = dir.path().join("corrupt.profile");
    write_profile(&corrupt, vec![0.5; 16], None, None);
    let mut bytes = std::fs::read(&corrupt).unwrap();
    let n = bytes.len();
    bytes[n - 3] ^= 0x40;
    std::fs::write(&corrupt, &bytes).unwrap();
    let e = err(&corrupt, &mut p);
    assert!(e.contains("checksum"), "{e}");

    let e = err(&dir.path().join("missing.profile"), &mut p);
    assert!(e.contains("missing.profile"), "{e}");

    let empty = dir.path().join("empty.profile");
    Container::new(serde_json::Map::new())
        .write(&empty)
        .unwrap();
    let e = err(&empty, &mut p);
    assert!(e.contains("neither"), "{e}");
    // After all the refusals the pipeline still runs with its previous (neutral) style.
    let mut out = Vec::new();
    p.step(&mono[..rate as usize], &mut out).unwrap();
    assert!(!out.is_empty());
}

struct Collect(std::sync::Arc<std::sync::Mutex<Vec<OutputFrame>>>);

impl adamesh::sink::FrameSink for Collect {
    fn write(&mut self, f: &OutputFrame) -> Result<(), adamesh::error::SinkError> {
        self.0.lock().unwrap().push(*f);
        Ok(())
    }
    fn finish(&mut self) -> Result<(), adamesh::error::SinkError> {
        Ok(())
    }
}

#[test]
fn live_profile_cycling_switches_without_losing_frames() {
    use adamesh::audio::{DecodeReport, DecodedAudio};
    use adamesh::live::{run_live, LiveOptions, LiveSource};
    let dir = tempfile::tempdir().unwrap();
    let other = dir.path().join("other.profile");
    write_profile(&other, vec![2.0; 16], None, None);
    let mut cfg = fixture_config();
    cfg.scheduler.playout_margin_ms = 300.0;
    let (mono, rate) = demo_mono();
    let mono: Vec<f32> = mono[..rate as usize * 3].to_vec();
    let offline = offline_frames(&cfg, &mono, rate, 16000);
    let got = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
    let opts = LiveOptions {
        duration: Some(std::time::Duration::from_secs(10)),
        stop: std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false)),
        stats: false,
        profile_cycle: vec![other],
        profile_period: Some(std::time::Duration::from_millis(700)),
    };
    let audio = DecodedAudio {
        sample_rate: rate,
        channels: 1,
        samples: mono,
        report: DecodeReport::default(),
    };
    let sinks: Vec<Box<dyn adamesh::sink::FrameSink + Send>> = vec![Box::new(Collect(got.clone()))];
    let report = run_live(&cfg, LiveSource::PacedAudio(audio), sinks, &opts).unwrap();
    assert_eq!(
        report.frames_from_worker,
        offline.len() as u64,
        "no frame lost by the switch"
    );
    let live = got.lock().unwrap().clone();
    let shown: Vec<&OutputFrame> = live.iter().filter(|f| f.latency.is_some()).collect();
    // Before the first switch (0.7 s = frame 17) the frames are the neutral ones; later they differ.
    assert!(shown
        .iter()
        .filter(|f| f.index < 10)
        .all(|f| f.face == offline[f.index as usize].face));
    assert!(shown
        .iter()
        .filter(|f| f.index > 40)
        .any(|f| f.face != offline[f.index as usize].face));
}
