//! Rate, jitter and dropout statistics of one telemetry source.

/// Running statistics of the intervals between a source's samples.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct StreamStats {
    pub samples: u64,
    /// Mean rate \[Hz] over the intervals seen.
    pub rate_hz: f64,
    /// Standard deviation of the interval \[ms].
    pub jitter_ms: f64,
    /// Intervals longer than 1.5 times the mean: samples that went missing.
    pub dropouts: u64,
    #[serde(skip)]
    sum_s: f64,
    #[serde(skip)]
    sum_sq_s2: f64,
    #[serde(skip)]
    intervals: u64,
}

impl StreamStats {
    pub fn record_interval(&mut self, interval_s: f64) {
        self.samples += 1;
        if interval_s <= 0.0 {
            return;
        }
        if self.intervals >= 4 && interval_s > 1.5 * self.sum_s / self.intervals as f64 {
            self.dropouts += 1;
        }
        self.intervals += 1;
        self.sum_s += interval_s;
        self.sum_sq_s2 += interval_s * interval_s;
        let mean = self.sum_s / self.intervals as f64;
        self.rate_hz = 1.0 / mean;
        self.jitter_ms = 1000.0
            * (self.sum_sq_s2 / self.intervals as f64 - mean * mean)
                .max(0.0)
                .sqrt();
    }

    /// Counts the first sample of a source (no interval yet).
    pub fn record_first(&mut self) {
        self.samples += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steady_fifty_hertz_has_no_jitter_and_a_gap_counts_as_a_dropout() {
        let mut stats = StreamStats::default();
        stats.record_first();
        for _ in 0..20 {
            stats.record_interval(0.02);
        }
        assert!((stats.rate_hz - 50.0).abs() < 1e-9);
        assert!(stats.jitter_ms < 1e-6);
        stats.record_interval(0.06);
        assert_eq!(stats.dropouts, 1);
        assert_eq!(stats.samples, 22);
    }
}
