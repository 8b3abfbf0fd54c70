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
        intervals: None,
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

#[test]
fn absurd_or_non_finite_profile_values_are_refused_with_the_tensor_name() {
    let dir = tempfile::tempdir().unwrap();
    for (bad, shown) in [(1e38f32, "1e38"), (f32::NAN, "NaN"), (-101.0, "-101")] {
        let path = dir.path().join("bad.profile");
        let mut v = vec![0.5; 16];
        v[3] = bad;
        write_profile(&path, v, None, None);
        let e = Profile::read(&path).unwrap_err().to_string();
        assert!(
            e.contains("`identity`") && e.contains(shown) && e.contains("index 3"),
            "{e}"
        );
        assert!(e.contains("±100"), "{e}");
    }
    // At the bound it is accepted.
    let ok = dir.path().join("ok.profile");
    write_profile(&ok, vec![-100.0; 16], None, None);
    assert!(Profile::read(&ok).is_ok());
}

#[test]
fn a_pose_style_with_nan_is_never_written() {
    use adamesh::profile::PoseStyle;
    use adamesh::safe_io::AtomicFile;
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("me.profile");
    let pose = PoseStyle {
        embedding: vec![0.1; 4],
        index: 0,
        clusters: vec![1, 2],
        vectors: vec![0.0, 1.0, f32::NAN, 0.5],
    };
    let write = |pose: &PoseStyle| {
        Profile::write_combined(
            AtomicFile::create(&out).unwrap(),
            &out,
            "me",
            None,
            pose,
            2,
            serde_json::Map::new(),
        )
    };
    let e = write(&pose).unwrap_err().to_string();
    assert!(
        e.contains("not written") && e.contains("`pose_style_vectors`") && e.contains("NaN"),
        "{e}"
    );
    let left: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
    assert!(left.is_empty(), "a file was left: {left:?}");
    let mut fine = pose.clone();
    fine.vectors[2] = 0.25;
    write(&fine).unwrap();
    let back = Profile::read(&out).unwrap().pose_style().unwrap().unwrap();
    assert_eq!(back, fine);
}

#[test]
fn profile_show_truncates_long_meta_on_a_character_boundary() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("p.profile");
    let mut meta = serde_json::Map::new();
    // As JSON the value is `"` then two-byte characters: byte 100 falls inside one.
    meta.insert("note".into(), "é".repeat(150).into());
    let mut c = Container::new(meta);
    c.insert("identity", Tensor::f32(vec![2], vec![0.0, 0.0]));
    c.write(&path).unwrap();
    let text = Profile::read(&path).unwrap().describe();
    let line = text.lines().find(|l| l.contains("meta note")).unwrap();
    assert!(line.ends_with('…'), "{line}");
    assert_eq!(
        line.trim_start_matches("  meta note: ").chars().count(),
        101,
        "{line}"
    );
}

/// `adamesh profile create -o TARGET` where TARGET is not a regular file: refused at once, TARGET untouched.
#[cfg(unix)]
#[test]
fn profile_create_refuses_devices_and_symlinks_as_output() {
    use std::os::unix::fs::FileTypeExt;
    let dir = tempfile::tempdir().unwrap();
    let victim = dir.path().join("victim");
    std::fs::write(&victim, b"keep").unwrap();
    let link = dir.path().join("me.profile");
    std::os::unix::fs::symlink(&victim, &link).unwrap();
    let profiles = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/profiles");
    for target in [Path::new("/dev/null"), link.as_path()] {
        let run = std::process::Command::new(env!("CARGO_BIN_EXE_adamesh"))
            .args(["profile", "create", "--audio"])
            .arg(profiles.join("example.ref.wav"))
            .arg("--track")
            .arg(profiles.join("example.ref.csv"))
            .arg("-o")
            .arg(target)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&run.stderr);
        assert!(!run.status.success(), "{err}");
        assert!(err.contains("refusing to replace"), "{err}");
    }
    assert!(std::fs::symlink_metadata("/dev/null")
        .unwrap()
        .file_type()
        .is_char_device());
    assert_eq!(std::fs::read(&victim).unwrap(), b"keep");
    assert!(std::fs::symlink_metadata(&link)
        .unwrap()
        .file_type()
        .is_symlink());
    let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
    assert_eq!(names.len(), 2, "temporary files left: {names:?}");
}
