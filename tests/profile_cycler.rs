//! The live run owns the profile cycler thread: when `run_live` returns, no profile load is still in flight
//! (one that outlived the run was torn down with ONNX Runtime at exit and logged an exception after the output
//! was written).

mod common;

use adamesh::audio::{DecodeReport, DecodedAudio};
use adamesh::container::{Container, Tensor};
use adamesh::live::{run_live, LiveOptions, LiveSource};
use common::*;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Duration;

/// Names of this process's threads (Linux: /proc/self/task/*/comm, at most 15 bytes each).
fn thread_names() -> Vec<String> {
    std::fs::read_dir("/proc/self/task")
        .unwrap()
        .filter_map(|t| std::fs::read_to_string(t.ok()?.path().join("comm")).ok())
        .map(|n| n.trim().to_string())
        .collect()
}

#[test]
fn run_live_joins_the_profile_cycler_before_returning() {
    let dir = tempfile::tempdir().unwrap();
    // A profile with an embedded expression model: every switch loads an ONNX Runtime session.
    let merged = dir.path().join("merged.profile");
    let mut meta = serde_json::Map::new();
    meta.insert("name".into(), "merged".into());
    let mut c = Container::new(meta);
    c.insert("identity", Tensor::f32(vec![16], vec![0.5; 16]));
    let model = std::fs::read(fixture_models().join("fixture_expression.onnx")).unwrap();
    c.insert("expression_model", Tensor::u8(model));
    c.write(&merged).unwrap();
    let (mono, rate) = demo_mono();
    let audio = DecodedAudio {
        sample_rate: rate,
        channels: 1,
        samples: mono[..rate as usize * 3 / 2].to_vec(),
        report: DecodeReport::default(),
    };
    // Switches back to back, so a load is in flight whenever the run ends.
    let opts = LiveOptions {
        duration: Some(Duration::from_secs(10)),
        stop: Arc::new(AtomicBool::new(false)),
        stats: false,
        profile_cycle: vec![merged],
        profile_period: Some(Duration::from_millis(1)),
        intervals: None,
    };
    let cycler = "adamesh-profile"; // "adamesh-profiles" cut to the kernel's 15 bytes
    run_live(
        &fixture_config(),
        LiveSource::PacedAudio(audio),
        vec![],
        &opts,
    )
    .unwrap();
    let names = thread_names();
    assert!(
        !names.iter().any(|n| n == cycler),
        "the profile cycler outlived the run: {names:?}"
    );
}
