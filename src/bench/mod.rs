//! `adamesh bench`: the latency measurement of `scripts/latency-bench.sh` on the user's own machine and
//! microphone (or a paced file), with a JSON report and PNG plots, and in the same run what the design buys
//! ([`design`]: streaming vs re-encoding, Pose GPT's key-value cache, int8 vs fp32 encoder).
//!
//! Files written to the output folder: `bench.json` (the live run's [`LiveReport`], one row per second, every
//! frame's latency, the design comparisons, the machine and its load), `latency_histogram.png`,
//! `latency_over_time.png`, `cpu_over_time.png`.

pub mod design;
pub mod expression_cost;
pub mod plots;

use crate::audio::MODEL_RATE;
use crate::config::Config;
use crate::error::Error;
use crate::live::intervals::{FrameSample, IntervalLog, IntervalRow};
use crate::live::{run_live, LiveOptions, LiveReport, LiveSource};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Duration;

/// Why a bench could not write its results.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error("plot: {0}")]
    Plot(String),
    #[error(transparent)]
    Write(#[from] crate::safe_io::SafeIoError),
    #[error("cannot create the output folder {path}")]
    Folder {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

/// Frames kept for the per-frame plot when the run's length is not known (30 minutes).
const DEFAULT_FRAMES_KEPT: usize = 30 * 60 * 25;

/// What to run.
#[derive(Debug, Clone)]
pub struct BenchOptions {
    /// Length of the live run (None: until the paced file ends).
    pub duration: Option<Duration>,
    /// Where the report and plots go.
    pub out_dir: PathBuf,
    /// Speech (a WAV file) for the design comparisons.
    pub design_speech: PathBuf,
    pub design: design::DesignOptions,
    /// Set to stop the live run early (Ctrl-C).
    pub stop: Arc<AtomicBool>,
}

/// The machine the bench ran on.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Machine {
    pub cpus: usize,
    pub cpu_model: Option<String>,
    /// /proc/loadavg before the live run and after the design comparisons.
    pub load_before: Option<String>,
    pub load_after: Option<String>,
}

fn loadavg() -> Option<String> {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .map(|s| s.trim().to_string())
}

fn cpu_model() -> Option<String> {
    let info = std::fs::read_to_string("/proc/cpuinfo").ok()?;
    info.lines()
        .find(|l| l.starts_with("model name"))
        .and_then(|l| l.split_once(':'))
        .map(|(_, v)| v.trim().to_string())
}

/// Everything a bench measured (`bench.json`).
#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    pub machine: Machine,
    pub live: LiveReport,
    /// One row per second of the live run.
    pub per_second: Vec<IntervalRow>,
    pub frames: Vec<FrameSample>,
    pub design: design::DesignReport,
    /// The files written, relative to the output folder.
    pub files: Vec<String>,
}

impl BenchReport {
    /// What `adamesh bench` prints.
    pub fn summary(&self) -> String {
        let r = &self.live;
        let d = &self.design;
        let ms = |v: Option<f64>| v.map_or("-".into(), |x| format!("{x:.1} ms"));
        let mut s = format!(
            "machine: {} cpus ({}), load average before {} / after {}\n{}\n{}\n",
            self.machine.cpus,
            self.machine.cpu_model.as_deref().unwrap_or("?"),
            self.machine.load_before.as_deref().unwrap_or("?"),
            self.machine.load_after.as_deref().unwrap_or("?"),
            r.summary(),
            r.stages.summary(),
        );
        let floor = r.algorithmic_latency_ms;
        if let Some(p99) = r.ready_p99_ms {
            s.push_str(&format!(
                "capture->ready p99 {p99:.1} ms = {:.2} x the {floor:.0} ms algorithmic floor; compute p99 {}\n",
                p99 / floor.max(1e-9),
                ms(r.compute_p99_ms)
            ));
        }
        let st = &d.streaming;
        if let Some(sd) = st.streamed {
            s.push_str(&format!(
                "streaming: streamed encoder (stream graph) {:.2} ms per 40 ms hop (p99 {:.2}, {:.1}% of a core)\n",
                sd.p50_ms,
                sd.p99_ms,
                sd.share_at(0.04) * 100.0
            ));
        }
        if let Some(inc) = st.incremental {
            s.push_str(&format!(
                "streaming: incremental encoder {:.2} ms per 40 ms hop (p99 {:.2}, {:.1}% of a core)\n",
                inc.p50_ms,
                inc.p99_ms,
                inc.share_at(0.04) * 100.0
            ));
        }
        s.push_str(&format!(
            "  whole live window ({} samples) {:.2} ms (p99 {:.2}, {:.1}%); re-encoding the last {:.1} s every hop \
             {:.2} ms (p99 {:.2}, {:.1}%)\n",
            st.live_window_samples,
            st.live_window.p50_ms,
            st.live_window.p99_ms,
            st.live_window.share_at(0.04) * 100.0,
            st.reencode_seconds,
            st.reencode.p50_ms,
            st.reencode.p99_ms,
            st.reencode.share_at(0.04) * 100.0
        ));
        match &d.expression_step {
            Some(e) => s.push_str(&format!(
                "expression: step graph {:.2} ms per 40 ms hop (p99 {:.2}, {:.1}% of a core) vs window graph on {} \
                 frames {:.2} ms (p99 {:.2}, {:.1}%); frames differ by {:.1e} at most over {}\n",
                e.stepped.p50_ms,
                e.stepped.p99_ms,
                e.stepped.share_at(0.04) * 100.0,
                e.window_frames,
                e.windowed.p50_ms,
                e.windowed.p99_ms,
                e.windowed.share_at(0.04) * 100.0,
                e.max_abs_diff,
                e.frames_compared
            )),
            None => s.push_str("expression: no step graph in this models folder (window graph only)\n"),
        }
        match &d.pose_cache {
            Some(p) => s.push_str(&format!(
                "Pose GPT at full context ({} tokens): with the KV cache {:.2} ms per token ({:.1}% of a core), \
                 without {:.1} ms per token ({:.0}% of a core)\n",
                p.max_context,
                p.with_cache.p50_ms,
                p.with_cache_share * 100.0,
                p.without_cache_per_token_ms,
                p.without_cache_share * 100.0
            )),
            None => s.push_str("Pose GPT: not in this models folder\n"),
        }
        let i = &d.int8;
        match (i.fp32, i.int8) {
            (Some(a), Some(b)) => s.push_str(&format!(
                "int8 encoder: pipeline step {:.2} ms vs fp32 {:.2} ms (p99 {:.2} vs {:.2}); expression weights \
                 differ by {:.4} at most, {:.5} on average over {} frames ({})\n",
                b.p50_ms,
                a.p50_ms,
                b.p99_ms,
                a.p99_ms,
                i.weights_max_abs_diff.unwrap_or(f64::NAN),
                i.weights_mean_abs_diff.unwrap_or(f64::NAN),
                i.frames_compared,
                i.note
            )),
            _ => s.push_str(&format!("int8 encoder: {}\n", i.note)),
        }
        s.push_str(&format!("wrote {}", self.files.join(", ")));
        s
    }
}

/// 16 kHz mono speech for the design comparisons.
fn speech_16k(path: &Path) -> Result<Vec<f32>, Error> {
    let audio = crate::audio::wav::read_wav_limited(path, 600.0)?;
    let mono = audio.to_mono();
    Ok(crate::audio::resample::resample_all(
        &mono,
        audio.sample_rate,
        MODEL_RATE,
    )?)
}

/// Runs the live measurement on `source` (no sinks), then the design comparisons, and writes the report and
/// plots into `o.out_dir`.
pub fn run_bench(cfg: &Config, source: LiveSource, o: &BenchOptions) -> Result<BenchReport, Error> {
    std::fs::create_dir_all(&o.out_dir).map_err(|source| BenchError::Folder {
        path: o.out_dir.clone(),
        source,
    })?;
    let load_before = loadavg();
    let kept = o.duration.map_or(DEFAULT_FRAMES_KEPT, |d| {
        (d.as_secs_f64() * 25.0) as usize + 100
    });
    let log = IntervalLog::with_frames(Duration::from_secs(1), kept);
    let opts = LiveOptions {
        duration: o.duration,
        stop: o.stop.clone(),
        stats: false,
        profile_cycle: Vec::new(),
        profile_period: None,
        intervals: Some(log.clone()),
    };
    let live = run_live(cfg, source, Vec::new(), &opts)?;
    let speech = speech_16k(&o.design_speech)?;
    let design = design::measure(cfg, &speech, o.design)?;
    let frames = log.frames();
    let per_second = log.rows();
    let names = [
        "bench.json",
        "latency_histogram.png",
        "latency_over_time.png",
        "cpu_over_time.png",
    ];
    let at = |n: &str| o.out_dir.join(n);
    plots::latency_histogram(&at(names[1]), &frames, live.algorithmic_latency_ms)?;
    plots::latency_over_time(&at(names[2]), &frames)?;
    plots::cpu_over_time(&at(names[3]), &per_second)?;
    let report = BenchReport {
        machine: Machine {
            cpus: std::thread::available_parallelism().map_or(0, |n| n.get()),
            cpu_model: cpu_model(),
            load_before,
            load_after: loadavg(),
        },
        live,
        per_second,
        frames,
        design,
        files: names.iter().map(|n| n.to_string()).collect(),
    };
    let json = serde_json::to_vec_pretty(&report).map_err(|e| BenchError::Plot(e.to_string()))?;
    crate::safe_io::write_atomic(&at(names[0]), &json).map_err(BenchError::from)?;
    Ok(report)
}
