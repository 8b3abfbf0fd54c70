//! Latency histogram: fixed 0.1 ms buckets up to 5 s, preallocated, no allocation when recording.

/// Bucket width in seconds.
const BUCKET: f64 = 1e-4;
/// Number of buckets (5 s); larger values land in the last bucket and are counted as overflow.
const BUCKETS: usize = 50_000;

#[derive(Debug, Clone)]
pub struct LatencyHistogram {
    counts: Vec<u32>,
    total: u64,
    sum: f64,
    max: f64,
    overflow: u64,
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        Self::new()
    }
}

impl LatencyHistogram {
    pub fn new() -> Self {
        Self {
            counts: vec![0; BUCKETS],
            total: 0,
            sum: 0.0,
            max: 0.0,
            overflow: 0,
        }
    }

    /// Records one latency in seconds. Negative or non-finite values count as 0 and overflow respectively.
    pub fn record(&mut self, seconds: f64) {
        let s = if seconds.is_nan() {
            f64::INFINITY
        } else {
            seconds.max(0.0)
        };
        let b = (s / BUCKET) as usize;
        if b >= BUCKETS {
            self.overflow += 1;
            self.counts[BUCKETS - 1] = self.counts[BUCKETS - 1].saturating_add(1);
        } else {
            self.counts[b] = self.counts[b].saturating_add(1);
        }
        self.total += 1;
        if s.is_finite() {
            self.sum += s;
            self.max = self.max.max(s);
        }
    }

    pub fn count(&self) -> u64 {
        self.total
    }

    pub fn max(&self) -> f64 {
        self.max
    }

    pub fn overflow(&self) -> u64 {
        self.overflow
    }

    pub fn mean(&self) -> Option<f64> {
        (self.total > 0).then(|| self.sum / self.total as f64)
    }

    /// The `q`-quantile (0..=1) in seconds, at the upper edge of its bucket; None when empty.
    pub fn quantile(&self, q: f64) -> Option<f64> {
        if self.total == 0 {
            return None;
        }
        let rank = ((q.clamp(0.0, 1.0) * self.total as f64).ceil() as u64).max(1);
        let mut seen = 0u64;
        for (i, &c) in self.counts.iter().enumerate() {
            seen += c as u64;
            if seen >= rank {
                return Some((i + 1) as f64 * BUCKET);
            }
        }
        Some(BUCKETS as f64 * BUCKET)
    }

    pub fn clear(&mut self) {
        self.counts.iter_mut().for_each(|c| *c = 0);
        self.total = 0;
        self.sum = 0.0;
        self.max = 0.0;
        self.overflow = 0;
    }

    pub fn merge(&mut self, other: &LatencyHistogram) {
        for (a, b) in self.counts.iter_mut().zip(other.counts.iter()) {
            *a = a.saturating_add(*b);
        }
        self.total += other.total;
        self.sum += other.sum;
        self.max = self.max.max(other.max);
        self.overflow += other.overflow;
    }

    /// One line: count, p50, p99, max in milliseconds.
    pub fn summary_ms(&self) -> String {
        match (self.quantile(0.5), self.quantile(0.99)) {
            (Some(p50), Some(p99)) => format!(
                "n={} p50={:.1}ms p99={:.1}ms max={:.1}ms",
                self.total,
                p50 * 1e3,
                p99 * 1e3,
                self.max * 1e3
            ),
            _ => "n=0".to_string(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_of_uniform_values() {
        let mut h = LatencyHistogram::new();
        for i in 1..=100 {
            h.record(i as f64 * 1e-3);
        }
        let p50 = h.quantile(0.5).unwrap();
        let p99 = h.quantile(0.99).unwrap();
        assert!((p50 - 0.050).abs() < 2e-4, "{p50}");
        assert!((p99 - 0.099).abs() < 2e-4, "{p99}");
        assert!((h.max() - 0.1).abs() < 1e-12);
        assert_eq!(h.count(), 100);
    }

    #[test]
    fn empty_and_overflow() {
        let mut h = LatencyHistogram::new();
        assert!(h.quantile(0.5).is_none());
        h.record(100.0);
        h.record(f64::NAN);
        h.record(-1.0);
        assert_eq!(h.overflow(), 2);
        assert_eq!(h.count(), 3);
        assert_eq!(h.quantile(0.0).unwrap(), BUCKET);
    }

    #[test]
    fn merge_adds_counts() {
        let mut a = LatencyHistogram::new();
        let mut b = LatencyHistogram::new();
        a.record(0.01);
        b.record(0.02);
        a.merge(&b);
        assert_eq!(a.count(), 2);
        assert!((a.max() - 0.02).abs() < 1e-12);
    }
}
