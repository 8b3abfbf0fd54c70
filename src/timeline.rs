//! The stream timeline: which capture time a source-rate sample position stands for, following the audio clock
//! through gaps.
//!
//! A live source delivers contiguous sample positions, but not always contiguous time: a paced stdin writer or
//! a network peer that pauses, a device that stalls, or a ring that was full and refused blocks all make the next
//! samples arrive later than their position implies. Counting time from samples since the start would then show
//! every later frame late, for the rest of the run. The timeline compares each block's capture time (from the
//! capture ring's time marks) with the time its position implies:
//!
//! - earlier than implied: the estimate of the stream's zero was too late (callbacks can be late, never early);
//!   it moves back to the earliest-looking estimate, as a plain origin estimate would;
//! - later than implied by more than [`GAP_THRESHOLD`] for at least [`GAP_CONFIRM`] of audio in a row: time has
//!   passed without samples (a gap). The stream's zero moves forward by the smallest excess seen over that span
//!   (bursty delivery has some blocks on time, so jitter never confirms), and the frame index moves forward by
//!   the same amount in whole frames, so that frames after the gap are due when their audio was captured. The
//!   frames of the gap never come: the scheduler holds the face, then eases it to neutral.
//!
//! The frame index only grows: a later catch-up burst (a writer that sends what it held back) moves the zero
//! back but never renumbers frames already sent.

use crate::frame::FPS;

/// Lateness (seconds) beyond which a block counts towards a gap: one output frame.
pub const GAP_THRESHOLD: f64 = 1.0 / FPS;
/// How long (seconds, of audio and of wall time both) blocks must arrive late in a row before the timeline
/// moves. Wall time counts too: a catch-up burst delivers much audio in an instant, late at first and on time by
/// its end, and must not count as a gap.
pub const GAP_CONFIRM: f64 = 0.1;

/// Maps stream positions of one source to capture times and frame numbers.
#[derive(Debug, Clone, PartialEq)]
pub struct Timeline {
    rate: u32,
    /// Estimated capture time of sample position 0 (after every gap so far).
    zero: Option<f64>,
    /// Frames added to the index by gaps so far.
    frame_shift: u64,
    /// Seconds of zero moved forward by gaps, of which `frame_shift` frames have been renumbered.
    shifted: f64,
    /// While blocks come late: the first late position, its capture time, and the smallest excess seen since.
    late_run: Option<(u64, f64, f64)>,
    gaps: u64,
}

/// What one observed block did to the timeline.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Observed {
    /// On time (or the first block).
    OnTime,
    /// Late, not yet confirmed as a gap.
    Late,
    /// A gap was confirmed: the timeline moved forward by `seconds` (`frames` whole frames renumbered).
    Gap { seconds: f64, frames: u64 },
}

impl Timeline {
    pub fn new(rate: u32) -> Self {
        Self {
            rate: rate.max(1),
            zero: None,
            frame_shift: 0,
            shifted: 0.0,
            late_run: None,
            gaps: 0,
        }
    }

    /// Takes the capture time `t` of the block ending at (and including) position `end`.
    pub fn observe(&mut self, end: u64, t: f64) -> Observed {
        if !t.is_finite() {
            return Observed::OnTime;
        }
        let implied_zero = t - end as f64 / self.rate as f64;
        let Some(zero) = self.zero else {
            self.zero = Some(implied_zero);
            return Observed::OnTime;
        };
        let excess = implied_zero - zero;
        if excess <= GAP_THRESHOLD {
            if excess < 0.0 {
                self.zero = Some(implied_zero);
            }
            self.late_run = None;
            return Observed::OnTime;
        }
        let (first, first_t, smallest) = match self.late_run {
            Some((first, first_t, smallest)) => (first, first_t, smallest.min(excess)),
            None => (end, t, excess),
        };
        self.late_run = Some((first, first_t, smallest));
        let audio = end.saturating_sub(first) as f64 / self.rate as f64;
        if audio < GAP_CONFIRM || t - first_t < GAP_CONFIRM {
            return Observed::Late;
        }
        self.late_run = None;
        self.zero = Some(zero + smallest);
        self.shifted += smallest;
        let target = (self.shifted * FPS).round().max(0.0) as u64;
        let frames = target.saturating_sub(self.frame_shift);
        self.frame_shift = self.frame_shift.max(target);
        self.gaps += 1;
        Observed::Gap {
            seconds: smallest,
            frames,
        }
    }

    /// Capture time of stream position 0 as now estimated (None before the first block).
    pub fn zero(&self) -> Option<f64> {
        self.zero
    }

    /// Frames added to the frame index by gaps so far.
    pub fn frame_shift(&self) -> u64 {
        self.frame_shift
    }

    /// Capture time of the audio that output frame `frame` (numbered from position 0, before gaps) shows.
    pub fn frame_time(&self, frame: u64) -> f64 {
        self.zero.unwrap_or_default() + frame as f64 / FPS
    }

    /// Gaps confirmed so far.
    pub fn gaps(&self) -> u64 {
        self.gaps
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const RATE: u32 = 16_000;
    const BLOCK: u64 = 160;

    /// Feeds `blocks` 10 ms blocks starting at `pos`, block k captured at `t0 + k * 10 ms + jitter(k)`.
    fn feed(
        tl: &mut Timeline,
        pos: &mut u64,
        t0: f64,
        blocks: u64,
        jitter: impl Fn(u64) -> f64,
    ) -> Vec<Observed> {
        (0..blocks)
            .map(|k| {
                *pos += BLOCK;
                tl.observe(*pos - 1, t0 + (k + 1) as f64 * 0.01 + jitter(k))
            })
            .collect()
    }

    #[test]
    fn steady_audio_never_moves() {
        let mut tl = Timeline::new(RATE);
        let mut pos = 0;
        let seen = feed(&mut tl, &mut pos, 5.0, 1000, |_| 0.0);
        assert!(seen.iter().all(|o| *o == Observed::OnTime));
        assert_eq!(tl.frame_shift(), 0);
        assert!((tl.zero().unwrap() - 5.0).abs() < 1e-3);
    }

    #[test]
    fn bursty_delivery_is_not_a_gap() {
        // Every fourth block on time, the others up to 60 ms late (a server delivering in bursts).
        let mut tl = Timeline::new(RATE);
        let mut pos = 0;
        let seen = feed(&mut tl, &mut pos, 1.0, 2000, |k| {
            if k % 4 == 0 {
                0.0
            } else {
                0.02 * (k % 4) as f64
            }
        });
        assert!(seen.iter().all(|o| !matches!(o, Observed::Gap { .. })));
        assert_eq!(tl.gaps(), 0);
    }

    #[test]
    fn a_pause_moves_the_timeline_by_its_length_once() {
        for pause in [0.1, 0.5, 3.0] {
            let mut tl = Timeline::new(RATE);
            let mut pos = 0;
            feed(&mut tl, &mut pos, 2.0, 100, |_| 0.0);
            // After 1 s of audio the writer pauses, then goes on at pace (the samples are late by `pause`).
            let seen = feed(&mut tl, &mut pos, 3.0 + pause, 300, |_| 0.0);
            let gaps: Vec<_> = seen
                .iter()
                .filter_map(|o| match o {
                    Observed::Gap { seconds, frames } => Some((*seconds, *frames)),
                    _ => None,
                })
                .collect();
            assert_eq!(gaps.len(), 1, "pause {pause}: {gaps:?}");
            assert!((gaps[0].0 - pause).abs() < 1e-6, "pause {pause}: {gaps:?}");
            assert_eq!(gaps[0].1, (pause * FPS).round() as u64);
            // Frames after the gap stand for their real capture time.
            let frame = pos / (RATE as u64 / 25);
            assert!((tl.frame_time(frame) - (3.0 + pause + 3.0)).abs() < 1e-3);
            let confirmed_after = seen
                .iter()
                .position(|o| matches!(o, Observed::Gap { .. }))
                .unwrap();
            assert!(
                confirmed_after <= 11,
                "confirmed after {confirmed_after} blocks"
            );
        }
    }

    #[test]
    fn a_catch_up_burst_never_renumbers_backwards() {
        let mut tl = Timeline::new(RATE);
        let mut pos = 0;
        feed(&mut tl, &mut pos, 0.0, 100, |_| 0.0);
        feed(&mut tl, &mut pos, 1.5, 50, |_| 0.0);
        let shift = tl.frame_shift();
        assert!(shift > 0);
        // The writer now sends everything it held back at once: blocks look early.
        feed(&mut tl, &mut pos, 1.0, 100, |_| 0.0);
        assert_eq!(tl.frame_shift(), shift);
    }

    #[test]
    fn a_catch_up_burst_after_a_stall_is_not_a_gap() {
        // The server stops for 1 s, then delivers the second it held back within 5 ms, then goes on at pace.
        let mut tl = Timeline::new(RATE);
        let mut pos = 0;
        feed(&mut tl, &mut pos, 0.0, 100, |_| 0.0);
        let seen = feed(&mut tl, &mut pos, 1.0, 100, |k| 1.0 - k as f64 * 0.01 + k as f64 * 0.00005);
        let seen2 = feed(&mut tl, &mut pos, 2.0, 100, |_| 0.0);
        assert!(seen.iter().chain(&seen2).all(|o| !matches!(o, Observed::Gap { .. })));
        assert_eq!(tl.frame_shift(), 0);
    }

    #[test]
    fn non_finite_times_are_ignored() {
        let mut tl = Timeline::new(RATE);
        assert_eq!(tl.observe(159, f64::NAN), Observed::OnTime);
        assert_eq!(tl.zero(), None);
    }
}
