//! The server's counters and latency histograms, rendered in the Prometheus text exposition format
//! (version 0.0.4) for `GET /metrics`.
//!
//! Everything is a relaxed atomic: sessions update them from their own threads without locks; a scrape
//! reads each value once (a scrape may see one counter a frame ahead of another, as Prometheus allows).

use std::fmt::Write;
use std::sync::atomic::{AtomicU64, Ordering::Relaxed};

/// Upper bounds of the latency histograms' buckets, seconds.
pub const LATENCY_BUCKETS: [f64; 14] = [
    0.01, 0.02, 0.03, 0.05, 0.075, 0.1, 0.125, 0.15, 0.2, 0.3, 0.5, 1.0, 2.0, 5.0,
];

/// A cumulative histogram of seconds with [`LATENCY_BUCKETS`].
#[derive(Debug, Default)]
pub struct Histogram {
    buckets: [AtomicU64; LATENCY_BUCKETS.len()],
    count: AtomicU64,
    /// Sum in nanoseconds (an integer, so it can be an atomic).
    sum_ns: AtomicU64,
}

impl Histogram {
    pub fn observe(&self, seconds: f64) {
        let s = if seconds.is_finite() {
            seconds.max(0.0)
        } else {
            0.0
        };
        if let Some(i) = LATENCY_BUCKETS.iter().position(|&b| s <= b) {
            self.buckets[i].fetch_add(1, Relaxed);
        }
        self.count.fetch_add(1, Relaxed);
        self.sum_ns.fetch_add((s * 1e9) as u64, Relaxed);
    }

    pub fn count(&self) -> u64 {
        self.count.load(Relaxed)
    }

    fn render(&self, out: &mut String, name: &str, help: &str) {
        let _ = writeln!(out, "# HELP {name} {help}");
        let _ = writeln!(out, "# TYPE {name} histogram");
        let mut cumulative = 0;
        for (b, n) in LATENCY_BUCKETS.iter().zip(&self.buckets) {
            cumulative += n.load(Relaxed);
            let _ = writeln!(out, "{name}_bucket{{le=\"{b}\"}} {cumulative}");
        }
        let count = self.count.load(Relaxed);
        let _ = writeln!(out, "{name}_bucket{{le=\"+Inf\"}} {count}");
        let sum = self.sum_ns.load(Relaxed) as f64 / 1e9;
        let _ = writeln!(out, "{name}_sum {sum}");
        let _ = writeln!(out, "{name}_count {count}");
    }
}

/// Why a session or connection was refused (`adamesh_serve_refusals_total{reason}`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    Capacity,
    Draining,
    Unauthorized,
    /// More connections open than the server keeps threads for.
    Connections,
}

impl Refusal {
    const ALL: [Refusal; 4] = [
        Refusal::Capacity,
        Refusal::Draining,
        Refusal::Unauthorized,
        Refusal::Connections,
    ];

    fn label(self) -> &'static str {
        match self {
            Refusal::Capacity => "capacity",
            Refusal::Draining => "draining",
            Refusal::Unauthorized => "unauthorized",
            Refusal::Connections => "connections",
        }
    }
}

/// Labels of `adamesh_serve_session_errors_total{reason}` ([`super::protocol::ProtocolError::reason`]).
const ERROR_REASONS: [&str; 10] = [
    "bad_json",
    "order",
    "unsupported",
    "unknown_profile",
    "too_big",
    "partial_sample",
    "idle",
    "too_long",
    "shutdown",
    "internal",
];

#[derive(Debug, Default)]
pub struct Metrics {
    /// Sessions streaming now (admitted, not yet ended).
    pub sessions_active: AtomicU64,
    pub sessions_started: AtomicU64,
    /// Sessions that ended with `done`.
    pub sessions_completed: AtomicU64,
    pub frames_sent: AtomicU64,
    /// Frames dropped because their client's queue was full.
    pub frames_dropped: AtomicU64,
    pub audio_samples: AtomicU64,
    refusals: [AtomicU64; 4],
    errors: [AtomicU64; ERROR_REASONS.len()],
    /// From the arrival of the end of a frame's own audio to its departure.
    pub latency: Histogram,
    /// From the arrival of the newest audio a frame depends on to its departure (compute and queueing).
    pub compute_latency: Histogram,
    /// Nanoseconds the sessions' inference threads spent in pipeline steps.
    pub inference_ns: AtomicU64,
}

impl Metrics {
    pub fn refused(&self, r: Refusal) {
        if let Some(i) = Refusal::ALL.iter().position(|&x| x == r) {
            self.refusals[i].fetch_add(1, Relaxed);
        }
    }

    pub fn refusals(&self, r: Refusal) -> u64 {
        Refusal::ALL
            .iter()
            .position(|&x| x == r)
            .map_or(0, |i| self.refusals[i].load(Relaxed))
    }

    /// Counts a session that ended with `reason` ([`super::protocol::ProtocolError::reason`]).
    pub fn session_error(&self, reason: &str) {
        if let Some(i) = ERROR_REASONS.iter().position(|&x| x == reason) {
            self.errors[i].fetch_add(1, Relaxed);
        }
    }

    /// The text for `GET /metrics`; `capacity`, `draining` and `loaded_pipelines` are the server's state.
    pub fn render(&self, capacity: usize, draining: bool, loaded_pipelines: usize) -> String {
        let mut out = String::with_capacity(4096);
        let mut one = |name: &str, kind: &str, help: &str, v: u64| {
            let _ = writeln!(out, "# HELP {name} {help}");
            let _ = writeln!(out, "# TYPE {name} {kind}");
            let _ = writeln!(out, "{name} {v}");
        };
        one(
            "adamesh_serve_sessions",
            "gauge",
            "Sessions streaming now.",
            self.sessions_active.load(Relaxed),
        );
        one(
            "adamesh_serve_capacity",
            "gauge",
            "Sessions this server admits at once.",
            capacity as u64,
        );
        one(
            "adamesh_serve_draining",
            "gauge",
            "1 while the server drains (SIGTERM): running sessions finish, new ones are refused.",
            u64::from(draining),
        );
        one(
            "adamesh_serve_loaded_pipelines",
            "gauge",
            "Pipelines (model sets with their streaming state) loaded, busy or idle.",
            loaded_pipelines as u64,
        );
        one(
            "adamesh_serve_sessions_started_total",
            "counter",
            "Sessions admitted.",
            self.sessions_started.load(Relaxed),
        );
        one(
            "adamesh_serve_sessions_completed_total",
            "counter",
            "Sessions that ended with done.",
            self.sessions_completed.load(Relaxed),
        );
        one(
            "adamesh_serve_frames_sent_total",
            "counter",
            "Frames written to clients.",
            self.frames_sent.load(Relaxed),
        );
        one(
            "adamesh_serve_frames_dropped_total",
            "counter",
            "Frames dropped because their client did not read fast enough.",
            self.frames_dropped.load(Relaxed),
        );
        one(
            "adamesh_serve_audio_samples_total",
            "counter",
            "Audio samples received (per channel).",
            self.audio_samples.load(Relaxed),
        );
        let _ = writeln!(
            out,
            "# HELP adamesh_serve_inference_seconds_total Time sessions spent in pipeline steps."
        );
        let _ = writeln!(out, "# TYPE adamesh_serve_inference_seconds_total counter");
        let _ = writeln!(
            out,
            "adamesh_serve_inference_seconds_total {}",
            self.inference_ns.load(Relaxed) as f64 / 1e9
        );
        let _ = writeln!(
            out,
            "# HELP adamesh_serve_refusals_total Sessions or connections refused."
        );
        let _ = writeln!(out, "# TYPE adamesh_serve_refusals_total counter");
        for (r, n) in Refusal::ALL.iter().zip(&self.refusals) {
            let _ = writeln!(
                out,
                "adamesh_serve_refusals_total{{reason=\"{}\"}} {}",
                r.label(),
                n.load(Relaxed)
            );
        }
        let _ = writeln!(
            out,
            "# HELP adamesh_serve_session_errors_total Sessions ended by an error message."
        );
        let _ = writeln!(out, "# TYPE adamesh_serve_session_errors_total counter");
        for (r, n) in ERROR_REASONS.iter().zip(&self.errors) {
            let _ = writeln!(
                out,
                "adamesh_serve_session_errors_total{{reason=\"{r}\"}} {}",
                n.load(Relaxed)
            );
        }
        self.latency.render(
            &mut out,
            "adamesh_serve_frame_latency_seconds",
            "From the arrival of the end of a frame's own audio to the frame's departure.",
        );
        self.compute_latency.render(
            &mut out,
            "adamesh_serve_compute_latency_seconds",
            "From the arrival of the newest audio a frame depends on to the frame's departure.",
        );
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_is_cumulative_and_text_is_well_formed() {
        let m = Metrics::default();
        m.latency.observe(0.005);
        m.latency.observe(0.06);
        m.latency.observe(10.0);
        m.refused(Refusal::Capacity);
        m.session_error("bad_json");
        let t = m.render(8, false, 2);
        assert!(t.contains("adamesh_serve_frame_latency_seconds_bucket{le=\"0.01\"} 1\n"));
        assert!(t.contains("adamesh_serve_frame_latency_seconds_bucket{le=\"0.075\"} 2\n"));
        assert!(t.contains("adamesh_serve_frame_latency_seconds_bucket{le=\"5\"} 2\n"));
        assert!(t.contains("adamesh_serve_frame_latency_seconds_bucket{le=\"+Inf\"} 3\n"));
        assert!(t.contains("adamesh_serve_frame_latency_seconds_count 3\n"));
        assert!(t.contains("adamesh_serve_refusals_total{reason=\"capacity\"} 1\n"));
        assert!(t.contains("adamesh_serve_session_errors_total{reason=\"bad_json\"} 1\n"));
        assert!(t.contains("adamesh_serve_capacity 8\n"));
        for line in t.lines().filter(|l| !l.starts_with('#')) {
            let (_, v) = line.rsplit_once(' ').unwrap();
            assert!(v.parse::<f64>().is_ok(), "{line}");
        }
    }
}
