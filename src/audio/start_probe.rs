//! How fast a capture device starts, and how it runs once started: the time from opening the stream to its
//! first callback, then the callbacks of a listening window (frames per callback, gaps between callbacks,
//! xruns). `adamesh devices --probe` prints it per host; `scripts/capture-start-bench.sh` repeats it.
//!
//! The callbacks are timed by their own clock readings (the ring's time marks), not by this thread's polling.

use super::capture::{Capture, CaptureRequest};
use super::host::{AudioHost, HostKind};
use super::ring::TimeMark;
use crate::clock::{Clock, MonotonicClock};
use crate::error::AudioError;
use std::time::Duration;

/// What [`probe_start`] measured.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct StartProbe {
    pub host: &'static str,
    pub device_id: String,
    pub sample_rate: u32,
    pub channels: u16,
    /// Frames per callback as the backend set it up (None where it cannot tell).
    pub period_frames: Option<u32>,
    /// From the start of the open (host connection, device lookup, stream set-up, `play`) to the stream
    /// playing, milliseconds.
    pub open_ms: f64,
    /// From the start of the open to the first callback, milliseconds; None when none came in the timeout.
    pub first_callback_ms: Option<f64>,
    /// Callbacks counted from the first one to the end of the listening window.
    pub callbacks: u64,
    /// Mean mono frames per callback over the window.
    pub frames_per_callback: Option<f64>,
    /// Median and largest time between consecutive callbacks, milliseconds.
    pub interval_p50_ms: Option<f64>,
    pub interval_max_ms: Option<f64>,
    /// Overruns the backend reported in the window.
    pub xruns: u64,
}

impl StartProbe {
    /// One line for `adamesh devices --probe`.
    pub fn summary(&self) -> String {
        let ms = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.1}"));
        format!(
            "{} {}: {} Hz {} ch, {} frames per callback; open {:.1} ms, first callback {} ms after the open; \
             then {} callbacks of {} frames, every {} ms (max gap {} ms), {} xruns",
            self.host,
            self.device_id,
            self.sample_rate,
            self.channels,
            self.period_frames
                .map_or("?".to_string(), |p| p.to_string()),
            self.open_ms,
            ms(self.first_callback_ms),
            self.callbacks,
            self.frames_per_callback
                .map_or("-".to_string(), |f| format!("{f:.1}")),
            ms(self.interval_p50_ms),
            ms(self.interval_max_ms),
            self.xruns
        )
    }
}

/// Opens `device` (or the default input) on `host` as the live runner would (`block_ms` blocks), waits up to
/// `timeout` for the first callback, then listens for `listen` and closes the stream.
pub fn probe_start(
    host: HostKind,
    device: Option<&str>,
    request: CaptureRequest,
    block_ms: u32,
    listen: Duration,
    timeout: Duration,
) -> Result<StartProbe, AudioError> {
    let clock = MonotonicClock::new();
    let t0 = clock.now();
    let choice = match host {
        HostKind::Alsa => AudioHost::Alsa,
        HostKind::PulseAudio => AudioHost::PulseAudio,
    };
    let mut cap = Capture::open_with_blocks(choice, device, request, 2.0, block_ms, clock)?;
    let open_ms = (clock.now() - t0) * 1e3;
    let counters = cap.consumer.counters().clone();
    let mut marks: Vec<TimeMark> = Vec::with_capacity(4096);
    let mut first_end = None;
    loop {
        std::thread::sleep(Duration::from_millis(2));
        cap.consumer.take_marks(&mut marks);
        cap.consumer.discard_waiting();
        let now = clock.now() - t0;
        match (counters.first_block(), first_end) {
            (Some(first), None) => first_end = Some(first - t0 + listen.as_secs_f64()),
            (None, None) if now > timeout.as_secs_f64() => break,
            (_, Some(end)) if now >= end => break,
            _ => {}
        }
    }
    let xruns = counters.xruns.load(std::sync::atomic::Ordering::Relaxed);
    let first_callback_ms = counters.first_block().map(|t| (t - t0) * 1e3);
    let (host_kind, device_id, sample_rate, channels, period_frames) = (
        cap.host,
        cap.device_id.clone(),
        cap.sample_rate,
        cap.channels,
        cap.period_frames,
    );
    drop(cap);
    let stats = CallbackStats::of(&marks);
    Ok(StartProbe {
        host: host_kind.name(),
        device_id,
        sample_rate,
        channels,
        period_frames,
        open_ms,
        first_callback_ms,
        callbacks: marks.len() as u64,
        frames_per_callback: stats.frames_per_callback,
        interval_p50_ms: stats.interval_p50_ms,
        interval_max_ms: stats.interval_max_ms,
        xruns,
    })
}

/// Frames per callback and the gaps between callbacks, from their time marks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CallbackStats {
    pub frames_per_callback: Option<f64>,
    pub interval_p50_ms: Option<f64>,
    pub interval_max_ms: Option<f64>,
}

impl CallbackStats {
    pub fn of(marks: &[TimeMark]) -> CallbackStats {
        let frames: u64 = marks.iter().map(|m| m.end - m.start).sum();
        let mut gaps: Vec<f64> = marks
            .windows(2)
            .map(|w| (w[1].time - w[0].time) * 1e3)
            .collect();
        gaps.sort_by(f64::total_cmp);
        CallbackStats {
            frames_per_callback: (!marks.is_empty()).then(|| frames as f64 / marks.len() as f64),
            interval_p50_ms: gaps.get(gaps.len() / 2).copied(),
            interval_max_ms: gaps.last().copied(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mark(start: u64, end: u64, time: f64) -> TimeMark {
        TimeMark { start, end, time }
    }

    #[test]
    fn callback_stats_from_marks() {
        let none = CallbackStats::of(&[]);
        assert_eq!(none.frames_per_callback, None);
        assert_eq!(none.interval_p50_ms, None);
        let one = CallbackStats::of(&[mark(0, 64, 0.5)]);
        assert_eq!(one.frames_per_callback, Some(64.0));
        assert_eq!(one.interval_max_ms, None);
        // Three 4 ms gaps and one 20 ms gap: median 4, max 20; 64 + 64 + 64 + 64 + 128 frames over 5 callbacks.
        let m = [
            mark(0, 64, 1.000),
            mark(64, 128, 1.004),
            mark(128, 192, 1.008),
            mark(192, 256, 1.012),
            mark(256, 384, 1.032),
        ];
        let s = CallbackStats::of(&m);
        assert_eq!(s.frames_per_callback, Some(384.0 / 5.0));
        assert!((s.interval_p50_ms.unwrap() - 4.0).abs() < 1e-9, "{s:?}");
        assert!((s.interval_max_ms.unwrap() - 20.0).abs() < 1e-9, "{s:?}");
    }

    #[test]
    fn summary_names_host_device_and_times() {
        let p = StartProbe {
            host: "alsa",
            device_id: "wavmic".into(),
            sample_rate: 16000,
            channels: 1,
            period_frames: Some(64),
            open_ms: 12.0,
            first_callback_ms: Some(1987.5),
            callbacks: 250,
            frames_per_callback: Some(64.0),
            interval_p50_ms: Some(4.0),
            interval_max_ms: Some(9.5),
            xruns: 0,
        };
        let s = p.summary();
        for want in [
            "alsa wavmic",
            "64 frames per callback",
            "open 12.0 ms",
            "first callback 1987.5 ms",
            "0 xruns",
        ] {
            assert!(s.contains(want), "{want:?} not in {s}");
        }
        let silent = StartProbe {
            first_callback_ms: None,
            ..p
        };
        assert!(silent.summary().contains("first callback - ms"));
    }
}
