//! Surface acquisition and resizing as a small state machine ([`SurfaceState`]) over any [`PresentSurface`],
//! so that zero-sized windows and lost, outdated, timed-out or occluded surfaces are handled in one place and
//! tested without a window (the window implements [`PresentSurface`] for its wgpu surface).
//!
//! Per frame, [`SurfaceState::acquire`]:
//! - window of zero width or height (minimised): skip, configure nothing; the next non-zero size configures;
//! - size differs from the configured one, or the last frame was suboptimal: configure, then acquire;
//! - `Outdated`: configure and retry once in the same frame;
//! - `Lost`: recreate the surface, configure and retry once;
//! - `Timeout` / `Occluded`: skip this frame, try again on the next;
//! - `Validation`: skip; `Lost` or `Validation` [`MAX_FAILURES`] frames in a row is an error.

/// What acquiring the next frame gave (mirrors `wgpu::CurrentSurfaceTexture`).
#[derive(Debug)]
pub enum Acquire<F> {
    Ok(F),
    /// Usable, but the surface should be reconfigured before the next frame.
    Suboptimal(F),
    Timeout,
    Occluded,
    Outdated,
    Lost,
    Validation,
}

/// A presentable surface: configure it, recreate it, acquire a frame from it.
pub trait PresentSurface {
    type Frame;
    /// Configures for a non-zero `width` x `height`.
    fn configure(&mut self, width: u32, height: u32);
    /// Creates the surface anew after [`Acquire::Lost`] (it is configured again afterwards).
    fn recreate(&mut self) -> Result<(), SurfaceError>;
    fn acquire(&mut self) -> Acquire<Self::Frame>;
}

/// Why a frame was not drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Skip {
    ZeroSize,
    Timeout,
    Occluded,
    Outdated,
    Lost,
    Validation,
}

/// The outcome of [`SurfaceState::acquire`].
#[derive(Debug)]
pub enum Next<F> {
    Draw(F),
    Skip(Skip),
}

/// A surface that cannot be used any more.
#[derive(Debug, thiserror::Error)]
pub enum SurfaceError {
    #[error("cannot recreate the lost surface: {0}")]
    Recreate(String),
    #[error("the surface failed {count} frames in a row (last: {last:?})")]
    Persistent { count: u32, last: Skip },
}

/// Consecutive `Lost` / `Validation` frames before [`SurfaceState::acquire`] gives up.
pub const MAX_FAILURES: u32 = 30;

/// What the state machine did so far.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SurfaceCounters {
    pub configures: u64,
    pub recreations: u64,
    pub skipped: u64,
    pub zero_size: u64,
}

/// Tracks the configured size and whether the surface needs configuring.
#[derive(Debug, Clone, Default)]
pub struct SurfaceState {
    configured: Option<(u32, u32)>,
    stale: bool,
    failures: u32,
    pub counters: SurfaceCounters,
}

impl SurfaceState {
    pub fn new() -> Self {
        Self::default()
    }

    /// The size the surface is configured for (None before the first non-zero size).
    pub fn configured(&self) -> Option<(u32, u32)> {
        self.configured
    }

    fn configure<S: PresentSurface>(&mut self, s: &mut S, width: u32, height: u32) {
        s.configure(width, height);
        self.configured = Some((width, height));
        self.stale = false;
        self.counters.configures += 1;
    }

    /// A resize to `width` x `height`: configures at once for a new non-zero size; a zero size configures
    /// nothing (drawing resumes, configured for the new size, when a non-zero size comes back).
    pub fn resize<S: PresentSurface>(&mut self, s: &mut S, width: u32, height: u32) {
        if width > 0 && height > 0 && self.configured != Some((width, height)) {
            self.configure(s, width, height);
        }
    }

    fn skip<F>(&mut self, why: Skip) -> Next<F> {
        self.counters.skipped += 1;
        if why == Skip::ZeroSize {
            self.counters.zero_size += 1;
        }
        Next::Skip(why)
    }

    fn failed(&mut self, why: Skip) -> Result<(), SurfaceError> {
        self.failures += 1;
        if self.failures >= MAX_FAILURES {
            return Err(SurfaceError::Persistent {
                count: self.failures,
                last: why,
            });
        }
        Ok(())
    }

    /// The next frame to draw into for a window of `width` x `height`, or why there is none this time.
    pub fn acquire<S: PresentSurface>(
        &mut self,
        s: &mut S,
        width: u32,
        height: u32,
    ) -> Result<Next<S::Frame>, SurfaceError> {
        if width == 0 || height == 0 {
            return Ok(self.skip(Skip::ZeroSize));
        }
        if self.stale || self.configured != Some((width, height)) {
            self.configure(s, width, height);
        }
        for retry in [false, true] {
            match s.acquire() {
                Acquire::Ok(f) => {
                    self.failures = 0;
                    return Ok(Next::Draw(f));
                }
                Acquire::Suboptimal(f) => {
                    self.failures = 0;
                    self.stale = true;
                    return Ok(Next::Draw(f));
                }
                Acquire::Timeout => return Ok(self.skip(Skip::Timeout)),
                Acquire::Occluded => return Ok(self.skip(Skip::Occluded)),
                Acquire::Outdated => {
                    self.configure(s, width, height);
                    if retry {
                        return Ok(self.skip(Skip::Outdated));
                    }
                }
                Acquire::Lost => {
                    self.failed(Skip::Lost)?;
                    s.recreate()?;
                    self.counters.recreations += 1;
                    self.configure(s, width, height);
                    if retry {
                        return Ok(self.skip(Skip::Lost));
                    }
                }
                Acquire::Validation => {
                    self.failed(Skip::Validation)?;
                    return Ok(self.skip(Skip::Validation));
                }
            }
        }
        Ok(self.skip(Skip::Outdated))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::VecDeque;

    /// A scripted surface: each acquire pops the next outcome (Ok when the script is empty).
    #[derive(Default)]
    struct Mock {
        script: VecDeque<Acquire<u32>>,
        configured: Vec<(u32, u32)>,
        recreated: u32,
        acquired: u32,
        fail_recreate: bool,
    }

    impl Mock {
        fn with(script: Vec<Acquire<u32>>) -> Self {
            Mock {
                script: script.into(),
                ..Default::default()
            }
        }
    }

    impl PresentSurface for Mock {
        type Frame = u32;
        fn configure(&mut self, width: u32, height: u32) {
            assert!(width > 0 && height > 0, "configured for a zero size");
            self.configured.push((width, height));
        }
        fn recreate(&mut self) -> Result<(), SurfaceError> {
            if self.fail_recreate {
                return Err(SurfaceError::Recreate("gone".into()));
            }
            self.recreated += 1;
            Ok(())
        }
        fn acquire(&mut self) -> Acquire<u32> {
            self.acquired += 1;
            self.script
                .pop_front()
                .unwrap_or(Acquire::Ok(self.acquired))
        }
    }

    fn drawn(n: Result<Next<u32>, SurfaceError>) -> bool {
        matches!(n, Ok(Next::Draw(_)))
    }

    fn skipped(n: Result<Next<u32>, SurfaceError>) -> Option<Skip> {
        match n {
            Ok(Next::Skip(s)) => Some(s),
            _ => None,
        }
    }

    #[test]
    fn configures_once_then_draws() {
        let (mut s, mut m) = (SurfaceState::new(), Mock::default());
        for _ in 0..3 {
            assert!(drawn(s.acquire(&mut m, 640, 480)));
        }
        assert_eq!(m.configured, vec![(640, 480)]);
        assert_eq!(s.counters.configures, 1);
    }

    #[test]
    fn zero_size_skips_without_configuring_and_resumes_on_a_real_size() {
        let (mut s, mut m) = (SurfaceState::new(), Mock::default());
        assert!(drawn(s.acquire(&mut m, 640, 480)));
        s.resize(&mut m, 0, 0);
        for (w, h) in [(0, 0), (0, 480), (640, 0)] {
            assert_eq!(skipped(s.acquire(&mut m, w, h)), Some(Skip::ZeroSize));
        }
        assert_eq!(m.acquired, 1, "nothing acquired while zero-sized");
        assert_eq!(m.configured, vec![(640, 480)]);
        s.resize(&mut m, 320, 200);
        assert!(drawn(s.acquire(&mut m, 320, 200)));
        assert_eq!(m.configured, vec![(640, 480), (320, 200)]);
        assert_eq!(s.counters.zero_size, 3);
        assert_eq!(s.counters.skipped, 3);
        // Back to the size it had before being minimised: configured already, nothing to do.
        s.resize(&mut m, 0, 0);
        assert_eq!(skipped(s.acquire(&mut m, 0, 0)), Some(Skip::ZeroSize));
        assert!(drawn(s.acquire(&mut m, 320, 200)));
        assert_eq!(m.configured.len(), 2);
    }

    #[test]
    fn starting_at_zero_size_configures_on_the_first_real_size() {
        let (mut s, mut m) = (SurfaceState::new(), Mock::default());
        assert_eq!(skipped(s.acquire(&mut m, 0, 0)), Some(Skip::ZeroSize));
        assert_eq!(s.configured(), None);
        assert!(drawn(s.acquire(&mut m, 10, 10)));
        assert_eq!(m.configured, vec![(10, 10)]);
    }

    #[test]
    fn a_size_change_reconfigures_before_acquiring() {
        let (mut s, mut m) = (SurfaceState::new(), Mock::default());
        assert!(drawn(s.acquire(&mut m, 640, 480)));
        // The window grew without a resize event reaching us first.
        assert!(drawn(s.acquire(&mut m, 800, 600)));
        s.resize(&mut m, 800, 600);
        assert_eq!(m.configured, vec![(640, 480), (800, 600)]);
    }

    #[test]
    fn suboptimal_draws_then_reconfigures_before_the_next_frame() {
        let (mut s, mut m) = (
            SurfaceState::new(),
            Mock::with(vec![Acquire::Suboptimal(7)]),
        );
        assert!(matches!(s.acquire(&mut m, 64, 64), Ok(Next::Draw(7))));
        assert_eq!(m.configured.len(), 1);
        assert!(drawn(s.acquire(&mut m, 64, 64)));
        assert_eq!(m.configured.len(), 2);
        assert!(drawn(s.acquire(&mut m, 64, 64)));
        assert_eq!(m.configured.len(), 2);
    }

    #[test]
    fn outdated_reconfigures_and_retries_in_the_same_frame() {
        let (mut s, mut m) = (SurfaceState::new(), Mock::with(vec![Acquire::Outdated]));
        assert!(drawn(s.acquire(&mut m, 64, 64)));
        assert_eq!(m.configured.len(), 2);
        assert_eq!(m.acquired, 2);
        // Outdated twice: skip this frame (configured again), draw the next.
        let mut m = Mock::with(vec![Acquire::Outdated, Acquire::Outdated]);
        let mut s = SurfaceState::new();
        assert_eq!(skipped(s.acquire(&mut m, 64, 64)), Some(Skip::Outdated));
        assert_eq!(m.configured.len(), 3);
        assert!(drawn(s.acquire(&mut m, 64, 64)));
        assert_eq!(m.configured.len(), 3);
    }

    #[test]
    fn lost_recreates_the_surface_and_retries() {
        let (mut s, mut m) = (SurfaceState::new(), Mock::with(vec![Acquire::Lost]));
        assert!(drawn(s.acquire(&mut m, 64, 64)));
        assert_eq!(m.recreated, 1);
        assert_eq!(s.counters.recreations, 1);
        assert_eq!(m.configured.len(), 2, "configured again after recreating");
    }

    #[test]
    fn a_surface_that_stays_lost_is_an_error() {
        let script = (0..2 * MAX_FAILURES).map(|_| Acquire::Lost).collect();
        let (mut s, mut m) = (SurfaceState::new(), Mock::with(script));
        let mut frames = 0;
        let err = loop {
            match s.acquire(&mut m, 64, 64) {
                Ok(Next::Skip(Skip::Lost)) => frames += 1,
                Ok(other) => panic!("unexpected {other:?}"),
                Err(e) => break e,
            }
        };
        assert!(matches!(
            err,
            SurfaceError::Persistent {
                count: MAX_FAILURES,
                last: Skip::Lost
            }
        ));
        assert!(frames > 0 && frames < MAX_FAILURES);
        // A recreate that fails is an error at once.
        let mut m = Mock::with(vec![Acquire::Lost]);
        m.fail_recreate = true;
        assert!(matches!(
            SurfaceState::new().acquire(&mut m, 64, 64),
            Err(SurfaceError::Recreate(_))
        ));
    }

    #[test]
    fn timeout_and_occluded_skip_without_reconfiguring_and_never_give_up() {
        let mut script: Vec<Acquire<u32>> = Vec::new();
        for _ in 0..MAX_FAILURES * 2 {
            script.push(Acquire::Timeout);
            script.push(Acquire::Occluded);
        }
        let n = script.len();
        let (mut s, mut m) = (SurfaceState::new(), Mock::with(script));
        for i in 0..n {
            let want = if i % 2 == 0 {
                Skip::Timeout
            } else {
                Skip::Occluded
            };
            assert_eq!(skipped(s.acquire(&mut m, 64, 64)), Some(want));
        }
        assert!(drawn(s.acquire(&mut m, 64, 64)));
        assert_eq!(m.configured.len(), 1);
        assert_eq!(s.counters.skipped, n as u64);
    }

    #[test]
    fn validation_errors_skip_and_reset_after_a_good_frame() {
        let mut script = Vec::new();
        for _ in 0..MAX_FAILURES - 1 {
            script.push(Acquire::Validation);
        }
        script.push(Acquire::Ok(1));
        for _ in 0..MAX_FAILURES - 1 {
            script.push(Acquire::Validation);
        }
        let (mut s, mut m) = (SurfaceState::new(), Mock::with(script));
        for _ in 0..MAX_FAILURES - 1 {
            assert_eq!(skipped(s.acquire(&mut m, 8, 8)), Some(Skip::Validation));
        }
        assert!(drawn(s.acquire(&mut m, 8, 8)));
        for _ in 0..MAX_FAILURES - 1 {
            assert_eq!(skipped(s.acquire(&mut m, 8, 8)), Some(Skip::Validation));
        }
        m.script.push_back(Acquire::Validation);
        assert!(s.acquire(&mut m, 8, 8).is_err());
    }
}
