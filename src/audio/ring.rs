//! The lock-free single-producer single-consumer capture ring between the audio callback and the worker.
//!
//! The producer side ([`CaptureProducer`]) runs inside the audio callback: it converts and downmixes into a
//! fixed stack buffer, pushes into a preallocated ring and stamps the block's arrival time into a second small
//! ring of time marks. It never allocates, locks, logs or blocks.
//!
//! Overflow policy: the worker keeps the ring short. When more than `max_backlog` samples wait, the worker
//! drops the oldest audio (counted in `dropped_backlog`) so latency cannot grow without bound. If the worker
//! stalls entirely and the ring fills, the callback cannot remove old samples from a SPSC ring, so it drops
//! the incoming ones and counts them in `dropped_full`. Both counters are published.

use ringbuf::traits::{Consumer, Observer, Producer, Split};
use ringbuf::{HeapCons, HeapProd, HeapRb};
use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

/// Counters shared by both sides (relaxed atomics; read by the stats printer).
#[derive(Debug, Default)]
pub struct CaptureCounters {
    pub callbacks: AtomicU64,
    pub samples_in: AtomicU64,
    pub dropped_full: AtomicU64,
    pub dropped_backlog: AtomicU64,
    pub non_finite: AtomicU64,
    /// Samples beyond full scale, clamped to [-1, 1] (a float device or stream can deliver any value; huge ones
    /// would overflow the resampler's FFT).
    pub clipped: AtomicU64,
    pub marks_dropped: AtomicU64,
    /// Overruns the device reported (cpal's `Xrun` errors; the stream went on after them).
    pub xruns: AtomicU64,
    /// The clock time (f64 bits) of the first block; [`NO_TIME`] before it.
    pub first_block_time: AtomicU64,
}

/// `first_block_time` before the first block.
pub const NO_TIME: u64 = u64::MAX;

impl CaptureCounters {
    /// The clock time of the first block (seconds), once one came.
    pub fn first_block(&self) -> Option<f64> {
        let bits = self.first_block_time.load(Ordering::Relaxed);
        (bits != NO_TIME).then(|| f64::from_bits(bits))
    }
}

/// A time mark: the callback that delivered stream positions `start..end` ran when the clock read `time`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimeMark {
    pub start: u64,
    pub end: u64,
    pub time: f64,
}

/// Creates the ring pair: capacity in mono samples, and how many time marks can wait.
pub fn capture_ring(capacity: usize, marks: usize) -> (CaptureProducer, CaptureConsumer) {
    let (prod, cons) = HeapRb::<f32>::new(capacity.max(1)).split();
    let (mprod, mcons) = HeapRb::<TimeMark>::new(marks.max(2)).split();
    let counters = Arc::new(CaptureCounters {
        first_block_time: AtomicU64::new(NO_TIME),
        ..Default::default()
    });
    (
        CaptureProducer {
            prod,
            marks: mprod,
            counters: counters.clone(),
            written: 0,
        },
        CaptureConsumer {
            cons,
            marks: mcons,
            counters,
            read: 0,
            known: VecDeque::with_capacity(64),
            capacity,
        },
    )
}

/// The callback side.
pub struct CaptureProducer {
    prod: HeapProd<f32>,
    marks: HeapProd<TimeMark>,
    counters: Arc<CaptureCounters>,
    /// Mono samples offered so far (pushed or dropped), i.e. the stream position.
    written: u64,
}

const SCRATCH: usize = 256;

impl CaptureProducer {
    /// Pushes one interleaved callback buffer, converting each sample with `to_f32`.
    /// `now` is the clock reading at the callback (seconds). Real-time safe.
    #[inline]
    pub fn push_interleaved<T: Copy>(
        &mut self,
        data: &[T],
        channels: usize,
        now: f64,
        to_f32: impl Fn(T) -> f32,
    ) {
        let channels = channels.max(1);
        let start = self.written;
        let scale = 1.0 / channels as f32;
        let mut scratch = [0.0f32; SCRATCH];
        let mut n = 0;
        let mut non_finite = 0u64;
        let mut clipped = 0u64;
        for frame in data.chunks_exact(channels) {
            let mut acc = 0.0f32;
            for &s in frame {
                acc += to_f32(s);
            }
            let mut v = acc * scale;
            if !v.is_finite() {
                v = 0.0;
                non_finite += 1;
            } else if v.abs() > 1.0 {
                v = v.clamp(-1.0, 1.0);
                clipped += 1;
            }
            scratch[n] = v;
            n += 1;
            if n == SCRATCH {
                self.push_mono(&scratch[..n]);
                n = 0;
            }
        }
        if n > 0 {
            self.push_mono(&scratch[..n]);
        }
        if self.counters.callbacks.fetch_add(1, Ordering::Relaxed) == 0 {
            self.counters
                .first_block_time
                .store(now.to_bits(), Ordering::Relaxed);
        }
        if non_finite > 0 {
            self.counters
                .non_finite
                .fetch_add(non_finite, Ordering::Relaxed);
        }
        if clipped > 0 {
            self.counters.clipped.fetch_add(clipped, Ordering::Relaxed);
        }
        let mark = TimeMark {
            start,
            end: self.written,
            time: now,
        };
        if self.marks.try_push(mark).is_err() {
            self.counters.marks_dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    #[inline]
    fn push_mono(&mut self, samples: &[f32]) {
        let pushed = self.prod.push_slice(samples);
        let dropped = samples.len() - pushed;
        if dropped > 0 {
            self.counters
                .dropped_full
                .fetch_add(dropped as u64, Ordering::Relaxed);
        }
        self.written += samples.len() as u64;
        self.counters
            .samples_in
            .fetch_add(samples.len() as u64, Ordering::Relaxed);
    }

    pub fn counters(&self) -> &Arc<CaptureCounters> {
        &self.counters
    }
}

/// The worker side.
pub struct CaptureConsumer {
    cons: HeapCons<f32>,
    marks: HeapCons<TimeMark>,
    counters: Arc<CaptureCounters>,
    /// Stream position of the next sample `pop` returns.
    read: u64,
    known: VecDeque<TimeMark>,
    capacity: usize,
}

impl CaptureConsumer {
    /// Pops up to `out.len()` samples; returns how many, and the stream position of the first.
    pub fn pop(&mut self, out: &mut [f32]) -> (usize, u64) {
        self.collect_marks();
        let start = self.read;
        let n = self.cons.pop_slice(out);
        self.read += n as u64;
        (n, start)
    }

    /// Samples waiting in the ring.
    pub fn backlog(&self) -> usize {
        self.cons.occupied_len()
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Drops every sample waiting (audio captured before the worker was ready); returns how many. Not counted as
    /// dropped: the run starts after them.
    pub fn discard_waiting(&mut self) -> usize {
        let skipped = self.cons.skip(self.cons.occupied_len());
        self.read += skipped as u64;
        skipped
    }

    /// Drops the oldest samples so that at most `max_backlog` wait; returns how many were dropped.
    pub fn enforce_backlog(&mut self, max_backlog: usize) -> usize {
        let waiting = self.cons.occupied_len();
        if waiting <= max_backlog {
            return 0;
        }
        let drop = waiting - max_backlog;
        let skipped = self.cons.skip(drop);
        self.read += skipped as u64;
        self.counters
            .dropped_backlog
            .fetch_add(skipped as u64, Ordering::Relaxed);
        skipped
    }

    fn collect_marks(&mut self) {
        while let Some(m) = self.marks.try_pop() {
            if self.known.len() == self.known.capacity() {
                self.known.pop_front();
            }
            self.known.push_back(m);
        }
    }

    /// Capture time (seconds) of the sample at stream position `pos` at `rate` Hz: the arrival time of the
    /// callback that delivered it, minus the time of the samples after it in that block (the newest sample of a
    /// block was captured when the callback ran). Extrapolates from the newest mark for positions not yet seen.
    pub fn capture_time(&mut self, pos: u64, rate: u32) -> Option<f64> {
        self.collect_marks();
        let rate = rate.max(1) as f64;
        let mark = self
            .known
            .iter()
            .find(|m| pos < m.end)
            .or_else(|| self.known.back())?;
        Some(mark.time - (mark.end as f64 - 1.0 - pos as f64) / rate)
    }

    /// When the callback that delivered stream position `pos` ran (seconds); None if its mark is not known.
    pub fn callback_time(&mut self, pos: u64) -> Option<f64> {
        self.collect_marks();
        self.known
            .iter()
            .find(|m| m.start <= pos && pos < m.end)
            .map(|m| m.time)
    }

    /// Appends the time marks that came since the last call (one per callback) to `out`, for a caller that
    /// times the callbacks themselves (the start probe) rather than looking samples up: marks taken here are
    /// not known to [`Self::capture_time`] and [`Self::callback_time`].
    pub fn take_marks(&mut self, out: &mut Vec<TimeMark>) {
        out.extend(self.known.drain(..));
        while let Some(m) = self.marks.try_pop() {
            out.push(m);
        }
    }

    /// Forgets marks that only cover positions before `pos`.
    pub fn forget_before(&mut self, pos: u64) {
        while self.known.len() >= 2 && self.known[0].end <= pos {
            self.known.pop_front();
        }
    }

    pub fn counters(&self) -> &Arc<CaptureCounters> {
        &self.counters
    }

    /// Stream position of the next sample to pop.
    pub fn position(&self) -> u64 {
        self.read
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn samples_flow_in_order_with_downmix() {
        let (mut p, mut c) = capture_ring(1024, 16);
        let stereo: Vec<i16> = (0..600).map(|i| (i / 2) as i16).collect();
        // sample i of the mono stream = i / 1024 (exact in f32, inside full scale)
        p.push_interleaved(&stereo, 2, 1.0, |s| s as f32 / 1024.0);
        let mut out = vec![0.0; 1024];
        let (n, start) = c.pop(&mut out);
        assert_eq!((n, start), (300, 0));
        assert!(out[..n]
            .iter()
            .enumerate()
            .all(|(i, &v)| v == i as f32 / 1024.0));
        assert_eq!(c.capture_time(299, 100), Some(1.0));
        assert!((c.capture_time(199, 100).unwrap() - 0.0).abs() < 1e-12);
    }

    #[test]
    fn take_marks_returns_every_callback_once_in_order() {
        let (mut p, mut c) = capture_ring(1024, 16);
        p.push_interleaved(&[0.0f32; 64], 1, 1.0, |s| s);
        // pop() collects the first mark into what capture_time knows; take_marks hands it out all the same.
        let mut out = vec![0.0; 16];
        c.pop(&mut out);
        p.push_interleaved(&[0.0f32; 32], 1, 1.5, |s| s);
        let mut marks = Vec::new();
        c.take_marks(&mut marks);
        assert_eq!(
            marks,
            vec![
                TimeMark {
                    start: 0,
                    end: 64,
                    time: 1.0
                },
                TimeMark {
                    start: 64,
                    end: 96,
                    time: 1.5
                }
            ]
        );
        c.take_marks(&mut marks);
        assert_eq!(marks.len(), 2, "taken twice");
        p.push_interleaved(&[0.0f32; 8], 1, 2.0, |s| s);
        c.take_marks(&mut marks);
        assert_eq!(
            marks.last(),
            Some(&TimeMark {
                start: 96,
                end: 104,
                time: 2.0
            })
        );
    }

    #[test]
    fn full_ring_counts_dropped_newest_and_backlog_drops_oldest() {
        let (mut p, mut c) = capture_ring(100, 16);
        let data: Vec<f32> = (0..150).map(|i| i as f32 / 256.0).collect();
        p.push_interleaved(&data, 1, 0.0, |s| s);
        assert_eq!(p.counters().dropped_full.load(Ordering::Relaxed), 50);
        assert_eq!(c.enforce_backlog(40), 60);
        let mut out = vec![0.0; 100];
        let (n, start) = c.pop(&mut out);
        assert_eq!(n, 40);
        assert_eq!(start, 60);
        assert_eq!(out[0], 60.0 / 256.0);
        assert_eq!(c.counters().dropped_backlog.load(Ordering::Relaxed), 60);
    }

    #[test]
    fn nan_in_callback_is_silenced_and_counted() {
        let (mut p, mut c) = capture_ring(16, 4);
        p.push_interleaved(&[0.5f32, f32::NAN, 0.25], 1, 0.0, |s| s);
        let mut out = [9.0; 3];
        c.pop(&mut out);
        assert_eq!(out, [0.5, 0.0, 0.25]);
        assert_eq!(c.counters().non_finite.load(Ordering::Relaxed), 1);
    }

    #[test]
    fn out_of_range_samples_are_clamped_and_counted() {
        let (mut p, mut c) = capture_ring(16, 4);
        p.push_interleaved(&[1e30f32, -3.0, 0.25, f32::MAX], 1, 0.0, |s| s);
        let mut out = [9.0; 4];
        c.pop(&mut out);
        assert_eq!(out, [1.0, -1.0, 0.25, 1.0]);
        assert_eq!(c.counters().clipped.load(Ordering::Relaxed), 3);
        // A stereo frame whose sum overflows to +inf counts as non-finite, not clipped.
        p.push_interleaved(&[f32::MAX, f32::MAX], 2, 0.0, |s| s);
        let mut one = [9.0; 1];
        c.pop(&mut one);
        assert_eq!(one, [0.0]);
        assert_eq!(c.counters().non_finite.load(Ordering::Relaxed), 1);
    }

    #[test]
    fn capture_time_picks_delivering_block() {
        let (mut p, mut c) = capture_ring(1000, 16);
        p.push_interleaved(&[0.0f32; 100], 1, 0.10, |s| s);
        p.push_interleaved(&[0.0f32; 100], 1, 0.20, |s| s);
        assert_eq!(c.capture_time(99, 1000), Some(0.10));
        assert!((c.capture_time(50, 1000).unwrap() - 0.051).abs() < 1e-9);
        assert_eq!(c.capture_time(199, 1000), Some(0.20));
        // Not seen yet: extrapolated forward from the newest mark.
        assert!((c.capture_time(209, 1000).unwrap() - 0.21).abs() < 1e-9);
        c.forget_before(150);
        assert_eq!(c.capture_time(199, 1000), Some(0.20));
    }

    #[test]
    fn first_block_time_and_discarding_what_waits() {
        let (mut p, mut c) = capture_ring(1000, 16);
        assert_eq!(c.counters().first_block(), None);
        p.push_interleaved(&[0.0f32; 100], 1, 0.25, |s| s);
        p.push_interleaved(&[0.0f32; 100], 1, 0.5, |s| s);
        assert_eq!(c.counters().first_block(), Some(0.25));
        assert_eq!(c.discard_waiting(), 200);
        assert_eq!((c.position(), c.backlog()), (200, 0));
        assert_eq!(c.counters().dropped_backlog.load(Ordering::Relaxed), 0);
    }

    #[test]
    fn callback_time_is_the_delivering_blocks_and_none_past_the_marks() {
        let (mut p, mut c) = capture_ring(1000, 16);
        p.push_interleaved(&[0.0f32; 100], 1, 0.10, |s| s);
        p.push_interleaved(&[0.0f32; 100], 1, 0.20, |s| s);
        assert_eq!(c.callback_time(0), Some(0.10));
        assert_eq!(c.callback_time(99), Some(0.10));
        assert_eq!(c.callback_time(100), Some(0.20));
        assert_eq!(c.callback_time(200), None);
    }

    #[test]
    fn producer_does_not_allocate() {
        let (mut p, _c) = capture_ring(4096, 64);
        let data = vec![0.1f32; 2048];
        assert_no_alloc::assert_no_alloc(|| {
            p.push_interleaved(&data, 2, 0.5, |s| s);
        });
    }
}
