//! The frame scheduler: plays worker frames out at a fixed rate, at their capture time plus a playout delay.
//!
//! Never blocks: `push` takes frames from the worker (any order is tolerated, duplicates ignored) into a bounded
//! queue and `tick(now)` emits at most one output frame when the next slot is due. Output tick `k` is due at
//! `T0 + k / fps` where `T0` is the first frame's audio capture time plus the playout delay. Its stream time is
//! mapped to model frames (25 fps) and interpolated: weights linearly, head rotation by slerp. When the display
//! rate equals the model rate the slots land exactly on model frames and frames pass through unchanged.
//!
//! Policies (counted in [`SchedulerCounters`]):
//! - a slot whose frame has not arrived holds the last face (`held`); after `hold_ms` without new frames the face
//!   decays toward neutral with time constant `decay_ms` (`decayed`);
//! - a frame that arrives after its slot passed is discarded (`late`);
//! - a full queue drops its oldest frame (`dropped`);
//! - if the caller falls behind by more than one slot, the scheduler jumps to the current slot (`skipped`)
//!   rather than bursting, so latency cannot grow.

use crate::frame::{AnimationFrame, FaceState, OutputFrame};
use crate::latency::LatencyHistogram;
use std::collections::VecDeque;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SchedulerSettings {
    pub fps: f64,
    pub model_fps: f64,
    pub playout_delay: f64,
    pub hold: f64,
    pub decay: f64,
    pub queue_frames: usize,
}

impl SchedulerSettings {
    /// Settings from the config; an automatic playout delay is the pipeline's algorithmic latency plus the
    /// configured margin.
    pub fn from_config(c: &crate::config::SchedulerConfig, algorithmic_latency: f64) -> Self {
        let delay = match c.playout_delay_ms {
            Some(ms) => ms / 1000.0,
            None => algorithmic_latency + c.playout_margin_ms / 1000.0,
        };
        Self {
            fps: c.fps,
            model_fps: crate::frame::FPS,
            playout_delay: delay,
            hold: c.hold_ms / 1000.0,
            decay: c.decay_ms / 1000.0,
            queue_frames: c.queue_frames,
        }
    }
}

/// The scheduler's running policy counts (see the module doc). Not a report: a live run reports them through
/// [`crate::live::LiveReport`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SchedulerCounters {
    pub received: u64,
    pub emitted: u64,
    pub held: u64,
    pub decayed: u64,
    pub late: u64,
    pub dropped: u64,
    pub skipped: u64,
    pub resyncs: u64,
}

/// A frame whose implied timeline differs from the current one by more than this (seconds) restarts the timeline.
const RESYNC_THRESHOLD: f64 = 0.25;

pub struct FrameScheduler {
    s: SchedulerSettings,
    queue: VecDeque<AnimationFrame>,
    t0: Option<f64>,
    next_tick: u64,
    last_face: FaceState,
    last_real_time: f64,
    /// Highest model frame index already passed (frames at or below it are late).
    passed: Option<u64>,
    pub counters: SchedulerCounters,
    /// Emission time minus capture time of the audio the shown frame represents (what a viewer perceives).
    pub display_latency: LatencyHistogram,
    /// Capture -> frame-ready latency per received frame: worker ready time minus capture time of the audio the
    /// frame represents (includes the lookahead and the chunking).
    pub ready_latency: LatencyHistogram,
    /// Worker ready time minus capture time of the newest sample the frame depends on (processing only).
    pub compute_latency: LatencyHistogram,
    /// Emission time minus due time, per emitted frame.
    pub jitter: LatencyHistogram,
}

impl FrameScheduler {
    pub fn new(s: SchedulerSettings) -> Self {
        Self {
            queue: VecDeque::with_capacity(s.queue_frames.max(4)),
            s,
            t0: None,
            next_tick: 0,
            last_face: FaceState::NEUTRAL,
            last_real_time: 0.0,
            passed: None,
            counters: SchedulerCounters::default(),
            display_latency: LatencyHistogram::new(),
            ready_latency: LatencyHistogram::new(),
            compute_latency: LatencyHistogram::new(),
            jitter: LatencyHistogram::new(),
        }
    }

    pub fn settings(&self) -> &SchedulerSettings {
        &self.s
    }

    /// Accepts a frame from the worker. Never blocks.
    pub fn push(&mut self, f: AnimationFrame) {
        self.counters.received += 1;
        self.ready_latency.record(f.ready_time - f.audio_time);
        self.compute_latency.record(f.ready_time - f.capture_time);
        if self.t0.is_none() {
            // Tick 0 shows the stream time of frame f.index's start.
            let t0 = f.audio_time + self.s.playout_delay - f.index as f64 / self.s.model_fps;
            self.t0 = Some(t0);
            self.last_real_time = t0;
        }
        // A source restart (reopened device) moves the timeline: follow it instead of counting everything late.
        if let Some(t0) = self.t0 {
            let implied = f.audio_time + self.s.playout_delay - f.index as f64 / self.s.model_fps;
            if (implied - t0).abs() > RESYNC_THRESHOLD {
                self.t0 = Some(implied);
                self.next_tick = (f.index as f64 * self.s.fps / self.s.model_fps).ceil() as u64;
                self.passed = f.index.checked_sub(1);
                self.counters.resyncs += 1;
            }
        }
        if self.passed.is_some_and(|p| f.index <= p) {
            self.counters.late += 1;
            return;
        }
        // Keep the queue ordered by index; ignore duplicates.
        let pos = self.queue.iter().position(|q| q.index >= f.index);
        match pos {
            Some(i) if self.queue[i].index == f.index => return,
            Some(i) => self.queue.insert(i, f),
            None => self.queue.push_back(f),
        }
        if self.queue.len() > self.s.queue_frames {
            self.queue.pop_front();
            self.counters.dropped += 1;
        }
    }

    /// Due time of the next output slot, once the first frame has arrived.
    pub fn next_due(&self) -> Option<f64> {
        self.t0.map(|t0| t0 + self.next_tick as f64 / self.s.fps)
    }

    /// Emits the next output frame if its slot is due at `now`.
    pub fn tick(&mut self, now: f64) -> Option<OutputFrame> {
        let t0 = self.t0?;
        let period = 1.0 / self.s.fps;
        let mut due = t0 + self.next_tick as f64 * period;
        if now < due {
            return None;
        }
        // Fell behind by more than a slot: jump to the current slot.
        if now - due >= period {
            let behind = ((now - due) / period).floor() as u64;
            self.next_tick += behind;
            self.counters.skipped += behind;
            due = t0 + self.next_tick as f64 * period;
        }
        let k = self.next_tick;
        self.next_tick += 1;
        let x = k as f64 * self.s.model_fps / self.s.fps;
        let i = x.floor() as u64;
        let frac = (x - i as f64) as f32;
        let exact = frac < 1e-6;
        let j = if exact { i } else { i + 1 };

        // Frames entirely before i are no longer needed.
        while self.queue.front().is_some_and(|f| f.index < i) {
            self.queue.pop_front();
        }
        self.passed = Some(
            self.passed
                .map_or(i.saturating_sub(1), |p| p.max(i.saturating_sub(1))),
        );
        let a = self.queue.iter().find(|f| f.index == i).copied();
        let b = if exact {
            a
        } else {
            self.queue.iter().find(|f| f.index == j).copied()
        };

        let (face, latency) = match (a, b) {
            (Some(a), Some(b)) => {
                let face = if exact {
                    a.face
                } else {
                    a.face.interpolate(&b.face, frac)
                };
                (face, Some(now - a.audio_time))
            }
            _ => {
                self.counters.held += 1;
                let since = now - self.last_real_time;
                let face = if since > self.s.hold {
                    self.counters.decayed += 1;
                    let g = (-(period) / self.s.decay).exp() as f32;
                    decay_toward_neutral(&self.last_face, g)
                } else {
                    self.last_face
                };
                (face, None)
            }
        };
        if latency.is_some() {
            self.last_real_time = now;
        }
        self.last_face = face;
        if let Some(l) = latency {
            self.display_latency.record(l);
        }
        self.jitter.record(now - due);
        self.counters.emitted += 1;
        Some(OutputFrame {
            index: k,
            time: k as f64 / self.s.fps,
            face,
            latency,
        })
    }

    pub fn queued(&self) -> usize {
        self.queue.len()
    }
}

fn decay_toward_neutral(face: &FaceState, keep: f32) -> FaceState {
    let mut out = *face;
    for w in out.weights.iter_mut() {
        *w *= keep;
    }
    let q = glam::Quat::IDENTITY.slerp(face.head.to_quat(), keep);
    out.head = crate::frame::HeadPose::from_quat(q);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arkit::idx::JAW_OPEN;

    fn settings(fps: f64) -> SchedulerSettings {
        SchedulerSettings {
            fps,
            model_fps: 25.0,
            playout_delay: 0.1,
            hold: 0.2,
            decay: 0.3,
            queue_frames: 16,
        }
    }

    fn frame(i: u64, jaw: f32) -> AnimationFrame {
        let mut face = FaceState::NEUTRAL;
        face.weights[JAW_OPEN] = jaw;
        face.head.yaw = jaw * 10.0;
        AnimationFrame {
            index: i,
            audio_time: 1.0 + i as f64 * 0.04,
            capture_time: 1.0 + i as f64 * 0.04 + 0.08,
            ready_time: 1.0 + i as f64 * 0.04 + 0.09,
            face,
        }
    }

    #[test]
    fn plays_frames_at_capture_plus_delay_exactly() {
        let mut s = FrameScheduler::new(settings(25.0));
        assert!(s.tick(5.0).is_none(), "nothing before the first frame");
        for i in 0..10 {
            s.push(frame(i, i as f32 / 10.0));
        }
        assert_eq!(s.next_due(), Some(1.1));
        assert!(s.tick(1.0999).is_none());
        for i in 0..10u64 {
            let now = 1.1 + i as f64 * 0.04 + 0.0005;
            let o = s.tick(now).expect("due");
            assert_eq!(o.index, i);
            assert_eq!(
                o.face,
                frame(i, i as f32 / 10.0).face,
                "passes through unchanged"
            );
            let lat = o.latency.unwrap();
            assert!((lat - 0.1005).abs() < 1e-9, "{lat}");
            assert!(s.tick(now).is_none(), "one frame per slot");
        }
        assert_eq!(s.counters.held, 0);
        assert_eq!(s.counters.emitted, 10);
        assert!(s.jitter.max() < 0.001);
    }

    #[test]
    fn interpolates_at_other_rates() {
        let mut s = FrameScheduler::new(settings(50.0));
        for i in 0..4 {
            s.push(frame(i, i as f32 / 10.0));
        }
        let o0 = s.tick(1.1).unwrap();
        let o1 = s.tick(1.12).unwrap();
        assert!((o0.face.weights[JAW_OPEN] - 0.0).abs() < 1e-6);
        assert!((o1.face.weights[JAW_OPEN] - 0.05).abs() < 1e-6);
        assert!((o1.face.head.yaw - 0.5).abs() < 1e-3);
    }

    #[test]
    fn holds_then_decays_and_counts_late() {
        let mut s = FrameScheduler::new(settings(25.0));
        s.push(frame(0, 0.8));
        let o = s.tick(1.1).unwrap();
        assert_eq!(o.face.weights[JAW_OPEN], 0.8);
        // Frames 1.. are missing: hold, then decay after 200 ms.
        let mut t = 1.1;
        let mut last = 0.8;
        for _ in 0..12 {
            t += 0.04;
            let o = s.tick(t).unwrap();
            assert!(o.latency.is_none());
            assert!(o.face.weights[JAW_OPEN] <= last + 1e-6);
            last = o.face.weights[JAW_OPEN];
        }
        assert!(last < 0.6, "decayed toward neutral: {last}");
        assert_eq!(s.counters.held, 12);
        assert!(s.counters.decayed > 0);
        // Frame 3 arrives after its slot: late, discarded.
        s.push(frame(3, 0.5));
        assert_eq!(s.counters.late, 1);
        assert_eq!(s.queued(), 0);
    }

    #[test]
    fn skips_when_caller_falls_behind_and_bounds_queue() {
        let mut s = FrameScheduler::new(settings(25.0));
        for i in 0..40 {
            s.push(frame(i, 0.1));
        }
        assert_eq!(s.counters.dropped, 40 - 16);
        // The caller was stalled for 1 s: one frame comes out, for the current slot.
        let o = s.tick(1.1 + 1.0 + 0.001).unwrap();
        assert_eq!(o.index, 25);
        assert_eq!(s.counters.skipped, 25);
        assert!(s.tick(1.1 + 1.0 + 0.002).is_none());
    }

    #[test]
    fn duplicate_and_out_of_order_frames() {
        let mut s = FrameScheduler::new(settings(25.0));
        s.push(frame(1, 0.2));
        s.push(frame(0, 0.1));
        s.push(frame(1, 0.9));
        assert_eq!(s.queued(), 2);
        let o = s.tick(1.1).unwrap();
        // t0 came from frame 1 (first pushed): slot 0 shows frame 0.
        assert_eq!(o.face.weights[JAW_OPEN], 0.1);
    }
}
