//! The streaming window every stage buffers its input in: input units (16 kHz samples, feature frames, mel
//! frames) of `width` values each, and output frames that each need a window of left context, the new frames
//! and lookahead. Output frame `n` starts at input unit `n * hop`; frames `first..=last` need input units
//! `[(first - context) * hop, (last + lookahead) * hop + receptive_field)`. Units no later window needs are
//! dropped as frames complete, so the buffer stays bounded on endless streams.

/// Window geometry, in output frames of the stage.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Window {
    /// Left context: earlier output frames whose input every window includes.
    pub context: usize,
    /// Output frames per model call.
    pub step: usize,
    /// Right context: later output frames whose input every window includes.
    pub lookahead: usize,
}

/// Output frames `first .. first + count` and the buffered input units their window covers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Span {
    pub first: u64,
    pub count: usize,
    /// The first output frame of the window (context included).
    pub window_first: u64,
    /// Buffer-relative input units `[from, to)` of the window.
    pub from: usize,
    pub to: usize,
    /// Absolute input unit (exclusive) where the window ends.
    pub end: u64,
}

impl Span {
    /// Output frames of the window before `first` (the context actually available).
    pub fn offset(&self) -> usize {
        (self.first - self.window_first) as usize
    }
}

/// The buffered input of a streaming stage with its emit / trim / finish bookkeeping.
pub struct StreamWindow {
    win: Window,
    /// Input units per output frame, and the input units one output frame depends on.
    hop: u64,
    receptive_field: u64,
    width: usize,
    /// Input values from unit `start` on, `width` per unit.
    buf: Vec<f32>,
    start: u64,
    /// Input units received (padding included).
    received: u64,
    /// Next output frame to emit.
    next_frame: u64,
    finished: bool,
}

impl StreamWindow {
    /// A window over units of `width` values; `capacity` units are reserved up front. A zero step is taken
    /// as 1.
    pub fn new(
        win: Window,
        hop: usize,
        receptive_field: usize,
        width: usize,
        capacity: usize,
    ) -> Self {
        Self {
            win: Window {
                step: win.step.max(1),
                ..win
            },
            hop: hop as u64,
            receptive_field: receptive_field as u64,
            width,
            buf: Vec::with_capacity(capacity * width),
            start: 0,
            received: 0,
            next_frame: 0,
            finished: false,
        }
    }

    pub fn window(&self) -> Window {
        self.win
    }

    /// Values per input unit.
    pub fn width(&self) -> usize {
        self.width
    }

    /// The first buffered input unit (absolute).
    pub fn start(&self) -> u64 {
        self.start
    }

    /// Input units received so far.
    pub fn received(&self) -> u64 {
        self.received
    }

    /// The next output frame to emit.
    pub fn next_frame(&self) -> u64 {
        self.next_frame
    }

    pub fn is_finished(&self) -> bool {
        self.finished
    }

    /// Marks the end of the stream (no more input until [`StreamWindow::reset`]).
    pub fn set_finished(&mut self) {
        self.finished = true;
    }

    /// Input units (absolute, exclusive end) needed to emit output frames up to `last` inclusive.
    pub fn needed_end(&self, last: u64) -> u64 {
        (last + self.win.lookahead as u64) * self.hop + self.receptive_field
    }

    /// Appends whole input units (`values.len()` must be a multiple of the width).
    pub fn push(&mut self, values: &[f32]) {
        self.buf.extend_from_slice(values);
        self.received += (values.len() / self.width.max(1)) as u64;
    }

    /// Lets `fill` append whole input units to the buffer (e.g. a mel stream writing its new frames).
    pub fn push_with(&mut self, fill: impl FnOnce(&mut Vec<f32>)) {
        let before = self.buf.len();
        fill(&mut self.buf);
        self.received += ((self.buf.len() - before) / self.width.max(1)) as u64;
    }

    /// Appends `value` until `end` input units were received; returns the units added.
    pub fn pad_to(&mut self, end: u64, value: f32) -> u64 {
        if end <= self.received {
            return 0;
        }
        let n = end - self.received;
        self.buf
            .resize(self.buf.len() + n as usize * self.width, value);
        self.received = end;
        n
    }

    /// The window of output frames `first .. first + count`.
    pub fn span(&self, first: u64, count: usize) -> Span {
        let last = first + count as u64 - 1;
        let window_first = first.saturating_sub(self.win.context as u64);
        let end = self.needed_end(last);
        Span {
            first,
            count,
            window_first,
            from: (window_first * self.hop - self.start) as usize,
            to: (end - self.start) as usize,
            end,
        }
    }

    /// The next full step, when its input is complete.
    pub fn next_full(&self) -> Option<Span> {
        let last = self.next_frame + self.win.step as u64 - 1;
        (self.needed_end(last) <= self.received).then(|| self.span(self.next_frame, self.win.step))
    }

    /// The next window towards `total` output frames: a full step, or the shorter rest (end of stream, after
    /// padding to `needed_end(total - 1)`).
    pub fn next_until(&self, total: u64) -> Option<Span> {
        (self.next_frame < total).then(|| {
            let count = ((total - self.next_frame) as usize).min(self.win.step);
            self.span(self.next_frame, count)
        })
    }

    /// The input values of a span's window.
    pub fn values(&self, span: &Span) -> &[f32] {
        &self.buf[span.from * self.width..span.to * self.width]
    }

    /// The input values of absolute input units `[a, b)` (both inside the buffer).
    pub fn units(&self, a: u64, b: u64) -> &[f32] {
        let (a, b) = ((a - self.start) as usize, (b - self.start) as usize);
        &self.buf[a * self.width..b * self.width]
    }

    /// After a span's frames were emitted: moves on and drops the input units no later window needs. Returns
    /// the units dropped (from the front), for side buffers kept in step.
    pub fn complete(&mut self, span: &Span) -> usize {
        self.next_frame = span.first + span.count as u64;
        let keep_from = self.next_frame.saturating_sub(self.win.context as u64) * self.hop;
        if keep_from <= self.start {
            return 0;
        }
        let units = self.buf.len() / self.width.max(1);
        let n = ((keep_from - self.start) as usize).min(units);
        self.buf.drain(..n * self.width);
        self.start += n as u64;
        n
    }

    /// Back to the state of a new window (capacity kept).
    pub fn reset(&mut self) {
        self.buf.clear();
        self.start = 0;
        self.received = 0;
        self.next_frame = 0;
        self.finished = false;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn win(context: usize, step: usize, lookahead: usize) -> Window {
        Window {
            context,
            step,
            lookahead,
        }
    }

    #[test]
    fn spans_cover_context_and_lookahead_and_trim_the_past() {
        // Expression-like: 2 units per frame, one frame needs its 2 units.
        let mut w = StreamWindow::new(win(3, 2, 1), 2, 2, 1, 0);
        w.push(&[0.0, 1.0, 2.0, 3.0, 4.0]);
        assert_eq!(w.next_full(), None, "frames 0..2 + lookahead need 6 units");
        w.push(&[5.0]);
        let s = w.next_full().unwrap();
        assert_eq!((s.first, s.count, s.window_first, s.end), (0, 2, 0, 6));
        assert_eq!(w.values(&s), &[0.0, 1.0, 2.0, 3.0, 4.0, 5.0]);
        assert_eq!(w.complete(&s), 0, "the context keeps frame 0's units");
        w.push(&[6.0, 7.0, 8.0, 9.0]);
        let s = w.next_full().unwrap();
        assert_eq!((s.first, s.window_first, s.offset()), (2, 0, 2));
        assert_eq!(w.values(&s).len(), 10);
        assert_eq!(w.complete(&s), 2, "frame 0's units go once frame 4 is next");
        w.push(&[10.0, 11.0, 12.0, 13.0]);
        let s = w.next_full().unwrap();
        assert_eq!((s.first, s.window_first, s.offset()), (4, 1, 3));
        assert_eq!(w.values(&s)[0], 2.0);
        assert_eq!(w.complete(&s), 4);
        // End of stream: pad to the lookahead of the last frame, then the shorter rest.
        assert_eq!(w.pad_to(w.needed_end(6), 0.0), 2);
        let s = w.next_until(7).unwrap();
        assert_eq!((s.first, s.count), (6, 1));
        assert_eq!(w.values(&s).last(), Some(&0.0));
        w.complete(&s);
        assert_eq!(w.next_until(7), None);
        w.reset();
        assert_eq!((w.received(), w.next_frame()), (0, 0));
    }

    #[test]
    fn rows_wider_than_one_value_stay_whole() {
        let mut w = StreamWindow::new(win(0, 1, 0), 1, 1, 3, 4);
        w.push(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        assert_eq!(w.received(), 2);
        let s = w.next_full().unwrap();
        assert_eq!(w.values(&s), &[1.0, 2.0, 3.0]);
        assert_eq!(w.complete(&s), 1);
        let s = w.next_full().unwrap();
        assert_eq!(w.values(&s), &[4.0, 5.0, 6.0]);
    }
}
