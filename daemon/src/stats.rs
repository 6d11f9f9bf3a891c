//! Loop timing statistics: HDR histograms of wake-up lateness, tick compute time and state
//! age (microseconds), allocated once at start-up.

use hdrhistogram::Histogram;
use ipc_types::Percentiles;

/// Values above this (µs) are clamped into the top bucket rather than lost.
const MAX_US: u64 = 10_000_000;

pub struct LoopStats {
    pub wake_latency: Histogram<u64>,
    pub compute: Histogram<u64>,
    pub state_age: Histogram<u64>,
    pub ticks: u64,
    pub overruns: u64,
}

impl Default for LoopStats {
    fn default() -> Self {
        Self::new()
    }
}

fn histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, MAX_US, 3).expect("valid histogram bounds")
}

impl LoopStats {
    pub fn new() -> Self {
        Self { wake_latency: histogram(), compute: histogram(), state_age: histogram(), ticks: 0, overruns: 0 }
    }

    /// Records one tick (nanosecond inputs).
    pub fn record(&mut self, wake_late_ns: u64, compute_ns: u64, state_age_ns: u64) {
        let us = |ns: u64| (ns / 1000).clamp(1, MAX_US);
        self.wake_latency.saturating_record(us(wake_late_ns));
        self.compute.saturating_record(us(compute_ns));
        self.state_age.saturating_record(us(state_age_ns));
        self.ticks += 1;
    }

    pub fn percentiles(h: &Histogram<u64>) -> Percentiles {
        if h.is_empty() {
            return Percentiles::default();
        }
        Percentiles {
            count: h.len(),
            p50: h.value_at_quantile(0.5) as f64,
            p90: h.value_at_quantile(0.9) as f64,
            p99: h.value_at_quantile(0.99) as f64,
            p999: h.value_at_quantile(0.999) as f64,
            max: h.max() as f64,
        }
    }

    /// A percentile table, as printed on shutdown.
    pub fn table(&self) -> String {
        let p = Self::percentiles;
        ipc_types::jitter_table(
            &p(&self.wake_latency),
            &p(&self.compute),
            &p(&self.state_age),
            self.ticks,
            self.overruns,
        ) + "\n"
    }

    /// Writes the three histograms in HdrHistogram's interval-log format.
    pub fn write_hdr_log(&self, path: &std::path::Path) -> anyhow::Result<()> {
        use hdrhistogram::serialization::V2Serializer;
        use hdrhistogram::serialization::interval_log::{IntervalLogWriterBuilder, Tag};
        let mut file = std::fs::File::create(path)?;
        let mut ser = V2Serializer::new();
        let mut w = IntervalLogWriterBuilder::new().with_max_value_divisor(1.0).begin_log_with(&mut file, &mut ser)?;
        for (tag, h) in
            [("wake_latency_us", &self.wake_latency), ("compute_us", &self.compute), ("state_age_us", &self.state_age)]
        {
            w.write_histogram(h, std::time::Duration::ZERO, std::time::Duration::ZERO, Tag::new(tag))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_of_known_samples() {
        let mut s = LoopStats::new();
        for i in 1..=1000u64 {
            s.record(i * 1000, 10_000, 5_000);
        }
        let p = LoopStats::percentiles(&s.wake_latency);
        assert_eq!(p.count, 1000);
        assert!((p.p50 - 500.0).abs() <= 1.0 && (p.p99 - 990.0).abs() <= 1.0 && p.max >= 999.0);
        assert!(s.table().contains("wake latency"));
        let dir = std::env::temp_dir().join(format!("isochron-hdr-{}", std::process::id()));
        s.write_hdr_log(&dir).unwrap();
        assert!(std::fs::metadata(&dir).unwrap().len() > 100);
        std::fs::remove_file(dir).ok();
    }
}
