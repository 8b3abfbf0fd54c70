//! `adamesh profile create --audio --track -o` with the Rust adaptation (src/adapt/) on the shipped models: the
//! profile holds the toolkit's tensors and meta plus `adaptation.made_by`, the runtime renders with it, `profile
//! show` says who made it, the toolkit takes it (tests/interop/toolkit_profile_check.py: its own merge predicts
//! what the embedded ONNX predicts), and bad references are refused with a message naming the problem, writing
//! nothing.

mod common;
#[path = "interop/run.rs"]
mod interop;

use common::{bundled_models_dir, write_wav};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn example(name: &str) -> PathBuf {
    bundled_models_dir().join("profiles").join(name)
}

fn create(audio: &Path, track: &Path, out: &Path, extra: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_adamesh"))
        .arg("--models")
        .arg(bundled_models_dir())
        .args(["profile", "create", "--audio"])
        .arg(audio)
        .arg("--track")
        .arg(track)
        .args(extra)
        .arg("-o")
        .arg(out)
        .output()
        .unwrap()
}

fn spec() -> hound::WavSpec {
    hound::WavSpec {
        channels: 1,
        sample_rate: 16000,
        bits_per_sample: 16,
        sample_format: hound::SampleFormat::Int,
    }
}

fn example_audio() -> Vec<f32> {
    adamesh::audio::wav::read_wav(&example("example.ref.wav"))
        .unwrap()
        .to_mono()
}

/// The example CSV's header and its first `frames` rows (`edit` may change each row's cells).
fn csv_rows(frames: usize, edit: impl Fn(usize, &mut Vec<String>)) -> String {
    let text = std::fs::read_to_string(example("example.ref.csv")).unwrap();
    let mut lines = text.lines();
    let mut out = String::from(lines.next().unwrap());
    out.push('\n');
    for (i, l) in lines.take(frames).enumerate() {
        let mut cells: Vec<String> = l.split(',').map(str::to_string).collect();
        edit(i, &mut cells);
        out.push_str(&cells.join(","));
        out.push('\n');
    }
    out
}

#[test]
fn creates_an_adapted_profile_the_runtime_uses() {
    let work = tempfile::tempdir().unwrap();
    let out = work.path().join("me.profile");
    let run = create(
        &example("example.ref.wav"),
        &example("example.ref.csv"),
        &out,
        &["--steps", "2"],
    );
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{err}");
    assert!(err.contains("adapted here (MoLoRA, 2 steps"), "{err}");
    let p = adamesh::profile::Profile::read(&out).unwrap();
    let c = &p.container;
    for t in [
        "identity",
        "style",
        "style_sequence",
        "expression_model",
        "pose_style",
    ] {
        assert!(c.has(t), "no {t}");
    }
    assert!(c.has("decoder.0.ff1.l1.lora.A3") && c.has("head.lora.gate"));
    assert!(!c.has("audio.0.ff1.l1.lora.A0") && !c.has("down.lora.A0"));
    let a = c.meta.get("adaptation").unwrap();
    assert_eq!(a["steps"], 2);
    assert!(a["made_by"].as_str().unwrap().contains("Rust"));
    for k in [
        "base_weights_sha256",
        "base_model_sha256",
        "encoder_sha256",
        "expression_model_sha256",
    ] {
        assert!(c.meta_str(k).is_some_and(|s| s.len() == 64), "{k}");
    }
    let show = Command::new(env!("CARGO_BIN_EXE_adamesh"))
        .args(["profile", "show"])
        .arg(&out)
        .output()
        .unwrap();
    let show = String::from_utf8_lossy(&show.stdout);
    assert!(show.contains("expression made by: adamesh"), "{show}");
    // The toolkit takes it: same base weights, its own merge of the MoLoRA tensors predicts what the embedded
    // merged ONNX predicts.
    let models = bundled_models_dir();
    let tk = interop::run(
        "toolkit_profile_check.py",
        &[out.as_os_str(), models.as_os_str()],
    );
    assert!(tk["lora_tensors"].as_u64().unwrap() > 100, "{tk}");
    assert!(tk["made_by"].as_str().unwrap().contains("Rust"), "{tk}");
    assert!(tk["max_abs_diff"].as_f64().unwrap() < 1e-4, "{tk}");
    // The runtime binds it (its merged expression model loads) and renders with it.
    let speech = work.path().join("s.wav");
    write_wav(&speech, spec(), &example_audio()[..32000]);
    let o = work.path().join("o.jsonl");
    let r = Command::new(env!("CARGO_BIN_EXE_adamesh"))
        .arg("--models")
        .arg(bundled_models_dir())
        .arg("--profile")
        .arg(&out)
        .arg("render")
        .arg(&speech)
        .arg("-o")
        .arg(&o)
        .output()
        .unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    assert!(std::fs::read_to_string(&o).unwrap().lines().count() > 40);
}

/// Runs `profile create` on a bad reference: it fails with a message containing every part of `want`, and no
/// file appears in the output folder.
fn refused(audio: &[f32], track: &str, want: &[&str]) {
    let work = tempfile::tempdir().unwrap();
    let wav = work.path().join("ref.wav");
    write_wav(&wav, spec(), audio);
    let csv = work.path().join("ref.csv");
    std::fs::write(&csv, track).unwrap();
    let outdir = work.path().join("out");
    std::fs::create_dir(&outdir).unwrap();
    let run = create(&wav, &csv, &outdir.join("me.profile"), &["--steps", "1"]);
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success(), "{err}");
    for w in want {
        assert!(err.contains(w), "expected {w:?} in: {err}");
    }
    assert_eq!(std::fs::read_dir(&outdir).unwrap().count(), 0, "{err}");
}

#[test]
fn bad_references_are_refused_naming_the_problem() {
    let audio = example_audio();
    // Under 3 s.
    refused(
        &audio[..16000 * 2],
        &csv_rows(50, |_, _| ()),
        &["2.00 s long", "at least 3 s"],
    );
    // Audio and track of different lengths: by how much.
    refused(
        &audio,
        &csv_rows(200, |_, _| ()),
        &["audio is 10.00 s", "2.00 s longer"],
    );
    // Silence only.
    refused(
        &vec![0.0; 160_000],
        &csv_rows(250, |_, _| ()),
        &["silence only"],
    );
    // A track without the face columns.
    let no_face = csv_rows(250, |_, _| ()).replacen("JawOpen", "Jaw_Open", 1);
    refused(&audio, &no_face, &["lacks", "JawOpen"]);
    // NaN and out-of-range weights.
    refused(
        &audio,
        &csv_rows(250, |i, c| {
            if i == 7 {
                c[20] = "NaN".into()
            }
        }),
        &["MouthClose"],
    );
    refused(
        &audio,
        &csv_rows(250, |i, c| {
            if i == 9 {
                c[20] = "7.5".into()
            }
        }),
        &["7.5"],
    );
}

#[test]
fn a_small_length_mismatch_is_trimmed() {
    // 10 s of audio, 9.6 s of track: trimmed (warned), adapted.
    let work = tempfile::tempdir().unwrap();
    let csv = work.path().join("ref.csv");
    std::fs::write(&csv, csv_rows(240, |_, _| ())).unwrap();
    let out = work.path().join("me.profile");
    let run = create(&example("example.ref.wav"), &csv, &out, &["--steps", "1"]);
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{err}");
    assert!(err.contains("trimmed to 9.60 s"), "{err}");
    let p = adamesh::profile::Profile::read(&out).unwrap();
    assert_eq!(p.container.f32("style_sequence").unwrap().0, [240, 52]);
}

#[test]
fn ctrl_c_during_the_adaptation_writes_nothing() {
    let work = tempfile::tempdir().unwrap();
    let outdir = work.path().join("out");
    std::fs::create_dir(&outdir).unwrap();
    let child = Command::new(env!("CARGO_BIN_EXE_adamesh"))
        .arg("--models")
        .arg(bundled_models_dir())
        .args(["profile", "create", "--audio"])
        .arg(example("example.ref.wav"))
        .arg("--track")
        .arg(example("example.ref.csv"))
        .arg("-o")
        .arg(outdir.join("me.profile"))
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_millis(1500));
    // SAFETY: kill(2) on our own child's pid.
    assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGINT) }, 0);
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(err.contains("interrupted"), "{err}");
    assert_eq!(std::fs::read_dir(&outdir).unwrap().count(), 0, "{err}");
}

#[test]
fn a_track_at_another_frame_rate_is_resampled() {
    // The example's 250 frames written as a 50 fps JSONL (each frame twice): resampled to the same 250 frames.
    let text = std::fs::read_to_string(example("example.ref.csv")).unwrap();
    let mut j = format!(
        "{{\"format\":\"adamesh-animation\",\"version\":1,\"fps\":50.0,\"blendshape_names\":[{}],\
         \"head_units\":\"degrees\"}}\n",
        adamesh::arkit::NAMES
            .iter()
            .map(|n| format!("\"{n}\""))
            .collect::<Vec<_>>()
            .join(",")
    );
    let mut k = 0;
    for l in text.lines().skip(1) {
        let cells: Vec<&str> = l.split(',').collect();
        let w = cells[2..54].join(",");
        for _ in 0..2 {
            j.push_str(&format!(
                "{{\"frame\":{k},\"time\":{},\"blendshapes\":[{w}]}}\n",
                k as f64 / 50.0
            ));
            k += 1;
        }
    }
    let work = tempfile::tempdir().unwrap();
    let track = work.path().join("ref.jsonl");
    std::fs::write(&track, j).unwrap();
    let out = work.path().join("me.profile");
    let run = create(&example("example.ref.wav"), &track, &out, &["--steps", "1"]);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let p = adamesh::profile::Profile::read(&out).unwrap();
    assert_eq!(p.container.f32("style_sequence").unwrap().0[1], 52);
    let frames = p.container.f32("style_sequence").unwrap().0[0];
    assert!((249..=250).contains(&frames), "{frames}");
}
