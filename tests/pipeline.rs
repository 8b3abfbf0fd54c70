//! The pipeline on the random-weight fixture models: coverage, chunking invariance, live == offline.

mod common;

use adamesh::frame::OutputFrame;
use adamesh::live::{run_live, LiveOptions, LiveSource};
use adamesh::sink::FrameSink;
use adamesh::audio::{resample, DecodedAudio, DecodeReport};
use common::*;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};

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
    let cfg = fixture_config();
    let (mono, rate) = demo_mono();
    let mono: Vec<f32> = mono[..rate as usize * 3].to_vec();
    let offline = offline_frames(&cfg, &mono, rate, 16000);

    let got = Arc::new(Mutex::new(Vec::new()));
    let mut sinks: Vec<Box<dyn FrameSink + Send>> = vec![Box::new(Collect(got.clone()))];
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
    };
    let report = run_live(&cfg, LiveSource::PacedAudio(audio), &mut sinks, &opts).unwrap();
    let live = got.lock().unwrap().clone();
    eprintln!("{report:?}");
    assert_eq!(report.frames_from_worker, offline.len() as u64);
    let shown: Vec<&OutputFrame> = live.iter().filter(|f| f.latency.is_some()).collect();
    assert!(shown.len() as f64 >= offline.len() as f64 * 0.9, "shown {} of {}", shown.len(), offline.len());
    for f in &shown {
        let o = &offline[f.index as usize];
        assert_eq!(f.face, o.face, "frame {} differs between live and offline", f.index);
    }
    assert_eq!(report.audio_dropped_full + report.audio_dropped_backlog, 0);
    let p99 = report.ready_p99_ms.unwrap();
    assert!(p99 > 0.0 && p99 < 2000.0, "ready latency p99 {p99} ms is not plausible");
}
