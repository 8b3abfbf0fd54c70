//! The HUD's statistics come from the real live pipeline: `run_live_with_stats` (paced file source, worker,
//! scheduler, fixture models) publishes `LiveReport` snapshots about 4 times a second while another thread reads them, and
//! the last snapshot agrees with the run's report. Needs the ONNX Runtime library (see README). Alone in its test
//! binary so other tests do not steal its CPU.

mod common;

use adamesh::audio::{DecodeReport, DecodedAudio};
use adamesh::live::{run_live_with_stats, LiveOptions, LiveReport, LiveSource, LiveStatsCell};
use common::*;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

#[test]
fn live_loop_publishes_stats_for_the_hud() {
    let mut cfg = fixture_config();
    cfg.scheduler.playout_margin_ms = 200.0;
    let (mono, rate) = demo_mono();
    let audio = DecodedAudio {
        sample_rate: rate,
        channels: 1,
        samples: mono[..rate as usize * 3].to_vec(),
        report: DecodeReport::default(),
    };
    let cell = LiveStatsCell::new();
    let done = Arc::new(AtomicBool::new(false));
    let reader = {
        let (cell, done) = (cell.clone(), done.clone());
        std::thread::spawn(move || {
            let mut seen: Vec<LiveReport> = Vec::new();
            while !done.load(Ordering::Relaxed) {
                if let Some(s) = cell.latest() {
                    if seen.last() != Some(&s) {
                        seen.push(s);
                    }
                }
                std::thread::sleep(Duration::from_millis(20));
            }
            seen
        })
    };
    let opts = LiveOptions {
        duration: Some(Duration::from_secs(10)),
        stop: Arc::new(AtomicBool::new(false)),
        stats: false,
        profile_cycle: Vec::new(),
        profile_period: None,
        intervals: None,
    };
    let report = run_live_with_stats(
        &cfg,
        LiveSource::PacedAudio(audio),
        Vec::new(),
        &opts,
        Some(cell.clone()),
    )
    .unwrap_or_else(|e| panic!("live run (needs the ONNX Runtime library): {e}"));
    done.store(true, Ordering::Relaxed);
    let seen = reader.join().expect("reader");
    eprintln!("{report:?}");
    eprintln!("{} snapshots read, last {:?}", seen.len(), seen.last());
    let published = cell.version();
    let max = (report.wall_seconds / 0.25).ceil() as u64 + 1;
    assert!(
        published >= 8 && published <= max,
        "about 4 a second over {:.1} s: {published}",
        report.wall_seconds
    );
    assert!(
        seen.len() >= 4,
        "the reader saw the numbers move: {}",
        seen.len()
    );
    for w in seen.windows(2) {
        assert!(w[1].frames_shown >= w[0].frames_shown && w[1].late >= w[0].late);
        assert!(w[1].latency_samples >= w[0].latency_samples);
    }
    let last = cell.latest().expect("a snapshot");
    assert!(last.frames_shown > 0 && last.frames_shown <= report.frames_shown);
    assert!(last.late <= report.late && last.held <= report.held);
    assert!(
        last.frames_shown >= report.frames_shown.saturating_sub(15),
        "last snapshot within ~0.25 s of the end"
    );
    match (last.display_p50_ms, report.display_p50_ms) {
        (Some(a), Some(b)) => assert!((a - b).abs() < 50.0, "p50 {a} vs report {b}"),
        (a, b) => panic!("shown latency: snapshot {a:?}, report {b:?}"),
    }
}
