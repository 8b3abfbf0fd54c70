//! Live mode (paced file source through the capture ring, worker thread, scheduler) gives the same frames as
//! the offline renderer for the same audio. Alone in its test binary so other tests do not steal its CPU.

mod common;

use adamesh::audio::{DecodeReport, DecodedAudio};
use adamesh::frame::OutputFrame;
use adamesh::live::{run_live, LiveOptions, LiveSource};
use adamesh::sink::FrameSink;
use common::*;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};

struct Collect(Arc<Mutex<Vec<OutputFrame>>>);

impl FrameSink for Collect {
    fn write(&mut self, f: &OutputFrame) -> Result<(), adamesh::error::SinkError> {
        self.0.lock().unwrap().push(*f);
        Ok(())
    }
    fn finish(&mut self) -> Result<(), adamesh::error::SinkError> {
        Ok(())
    }
}

#[test]
fn live_paced_playback_equals_offline_render() {
    let mut cfg = fixture_config();
    // A generous playout margin: this test is about equality, latency is measured by the benchmarks.
    cfg.scheduler.playout_margin_ms = 300.0;
    let (mono, rate) = demo_mono();
    let mono: Vec<f32> = mono[..rate as usize * 3].to_vec();
    let offline = offline_frames(&cfg, &mono, rate, 16000);

    let got = Arc::new(Mutex::new(Vec::new()));
    let sinks: Vec<Box<dyn FrameSink + Send>> = vec![Box::new(Collect(got.clone()))];
    let audio = DecodedAudio {
        sample_rate: rate,
        channels: 1,
        samples: mono.clone(),
        report: DecodeReport::default(),
    };
    let opts = LiveOptions {
        duration: Some(std::time::Duration::from_secs(10)),
        stop: Arc::new(AtomicBool::new(false)),
        stats: false,
        profile_cycle: Vec::new(),
        profile_period: None,
        intervals: None,
    };
    let report = run_live(&cfg, LiveSource::PacedAudio(audio), sinks, &opts).unwrap();
    let live = got.lock().unwrap().clone();
    eprintln!("{report:?}");
    assert_eq!(report.frames_from_worker, offline.len() as u64);
    let shown: Vec<&OutputFrame> = live.iter().filter(|f| f.latency.is_some()).collect();
    assert!(
        shown.len() as f64 >= offline.len() as f64 * 0.9,
        "shown {} of {}",
        shown.len(),
        offline.len()
    );
    for f in &shown {
        let o = &offline[f.index as usize];
        assert_eq!(
            f.face, o.face,
            "frame {} differs between live and offline",
            f.index
        );
    }
    assert_eq!(report.audio_dropped_full + report.audio_dropped_backlog, 0);
    let p99 = report.ready_p99_ms.unwrap();
    assert!(
        p99 > 0.0 && p99 < 2000.0,
        "ready latency p99 {p99} ms is not plausible"
    );
}
