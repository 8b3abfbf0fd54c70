//! Per-stage step timings: where a pipeline step's time goes (resample, encoder front-end, encoder context,
//! expression, pose mel, Pose GPT, VQ decode, and ONNX Runtime's own overhead around the sessions' runs).
//!
//! The stages add their elapsed time to a per-thread accumulator ([`add`], [`timed`]); the caller of a step
//! (the live worker, `adamesh bench`) [`take`]s the accumulated [`StepTimes`] after each step and records them.
//! A thread-local `Cell` of plain arrays: no allocation, no lock, no plumbing through the stages' signatures,
//! and threads never see each other's times. Callers that never `take` only pay a clock read per stage.

use std::cell::Cell;
use std::time::Instant;

/// A timed part of a pipeline step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// Source rate -> 16 kHz.
    Resample = 0,
    /// The split encoder's conv front-end (new samples only).
    EncoderFrontend = 1,
    /// The split encoder's context graph, or the whole-window encoder when the split graphs are absent.
    EncoderContext = 2,
    /// The expression model (both models during a profile cross-fade).
    Expression = 3,
    /// The pose stage's log-mel.
    PoseMel = 4,
    /// One Pose GPT step (one token).
    PoseGpt = 5,
    /// The causal VQ decoder (one token's frames).
    VqDecode = 6,
    /// ONNX Runtime overhead outside `Session::run`: building input tensors, copying outputs out. Also counted
    /// inside the stage that called the model.
    OrtOverhead = 7,
}

/// Number of [`Stage`]s.
pub const STAGES: usize = 8;

impl Stage {
    pub const ALL: [Stage; STAGES] = [
        Stage::Resample,
        Stage::EncoderFrontend,
        Stage::EncoderContext,
        Stage::Expression,
        Stage::PoseMel,
        Stage::PoseGpt,
        Stage::VqDecode,
        Stage::OrtOverhead,
    ];

    /// The name used in reports (`stages.<name>` in `--report` JSON).
    pub fn name(self) -> &'static str {
        match self {
            Stage::Resample => "resample",
            Stage::EncoderFrontend => "encoder_frontend",
            Stage::EncoderContext => "encoder_context",
            Stage::Expression => "expression",
            Stage::PoseMel => "pose_mel",
            Stage::PoseGpt => "pose_gpt",
            Stage::VqDecode => "vq_decode",
            Stage::OrtOverhead => "ort_overhead",
        }
    }
}

/// Time spent per stage since the last [`take`] on this thread: nanoseconds and how many times it ran.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StepTimes {
    pub ns: [u64; STAGES],
    pub runs: [u32; STAGES],
}

impl StepTimes {
    /// Seconds spent in `stage`, or None when it did not run.
    pub fn seconds(&self, stage: Stage) -> Option<f64> {
        let i = stage as usize;
        (self.runs[i] > 0).then(|| self.ns[i] as f64 * 1e-9)
    }
}

thread_local! {
    static ACC: Cell<StepTimes> = const { Cell::new(StepTimes { ns: [0; STAGES], runs: [0; STAGES] }) };
}

/// Adds `ns` nanoseconds of `stage` to this thread's accumulator.
pub fn add(stage: Stage, ns: u64) {
    ACC.with(|a| {
        let mut t = a.get();
        let i = stage as usize;
        t.ns[i] = t.ns[i].saturating_add(ns);
        t.runs[i] = t.runs[i].saturating_add(1);
        a.set(t);
    });
}

/// Adds the time since `since` to `stage`.
pub fn add_since(stage: Stage, since: Instant) {
    add(stage, since.elapsed().as_nanos() as u64);
}

/// Runs `f`, adding its elapsed time to `stage`.
pub fn timed<R>(stage: Stage, f: impl FnOnce() -> R) -> R {
    let t0 = Instant::now();
    let r = f();
    add_since(stage, t0);
    r
}

/// This thread's times since the last call (and resets them).
pub fn take() -> StepTimes {
    ACC.with(|a| a.replace(StepTimes::default()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accumulates_per_thread_and_take_resets() {
        let _ = take();
        add(Stage::Expression, 1_000);
        add(Stage::Expression, 2_000);
        let v = timed(Stage::Resample, || 7);
        assert_eq!(v, 7);
        std::thread::spawn(|| add(Stage::Expression, 5_000_000))
            .join()
            .expect("joins");
        let t = take();
        assert_eq!(t.ns[Stage::Expression as usize], 3_000);
        assert_eq!(t.runs[Stage::Expression as usize], 2);
        assert_eq!(t.runs[Stage::Resample as usize], 1);
        assert_eq!(t.seconds(Stage::PoseGpt), None);
        assert!((t.seconds(Stage::Expression).expect("ran") - 3e-6).abs() < 1e-12);
        assert_eq!(take(), StepTimes::default());
    }

    #[test]
    fn names_are_unique() {
        let mut names: Vec<_> = Stage::ALL.iter().map(|s| s.name()).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), STAGES);
        for (i, s) in Stage::ALL.iter().enumerate() {
            assert_eq!(*s as usize, i);
        }
    }
}
