//! Loop timing statistics: HDR histograms of wake-up lateness, tick compute time and state
//! age (microseconds), allocated once at start-up.

use hdrhistogram::Histogram;
use ipc_types::Percentiles;

/// The loop's timing: HDR histograms (µs), allocated once, and counters.
pub struct LoopStats {
    /// Lateness of each wake-up against its deadline.
    pub wake_latency: Histogram<u64>,
    /// Tick compute, from after the state read to the target sent.
    pub compute: Histogram<u64>,
    /// Age of the state each tick used.
    pub state_age: Histogram<u64>,
    /// The compute split by stage (`ipc_types::STAGES`).
    pub stages: [Histogram<u64>; 7],
    /// Ticks run.
    pub ticks: u64,
    /// Deadlines missed: ticked late (the loop catches up) or skipped.
    pub overruns: u64,
    /// Deadlines skipped, not ticked: the loop was behind by more than the stale limit (it
    /// was stopped), and the latent did not flow them.
    pub skipped: u64,
    /// Robot states received of a wrong version or with non-finite values (never followed:
    /// the controller raises `BAD_STATE` and sends no target on them).
    pub malformed_states: u64,
}

impl Default for LoopStats {
    fn default() -> Self {
        Self::new()
    }
}

fn us(ns: u64) -> u64 {
    // Values above the top are clamped into it rather than lost.
    (ns / 1000).clamp(1, ipc_types::HISTOGRAM_MAX_US)
}

impl LoopStats {
    /// Empty histograms.
    pub fn new() -> Self {
        Self {
            wake_latency: ipc_types::latency_histogram(),
            compute: ipc_types::latency_histogram(),
            state_age: ipc_types::latency_histogram(),
            stages: std::array::from_fn(|_| ipc_types::latency_histogram()),
            ticks: 0,
            overruns: 0,
            skipped: 0,
            malformed_states: 0,
        }
    }

    /// Records one tick (nanosecond inputs).
    pub fn record(&mut self, wake_late_ns: u64, compute_ns: u64, state_age_ns: u64) {
        self.wake_latency.saturating_record(us(wake_late_ns));
        self.compute.saturating_record(us(compute_ns));
        self.state_age.saturating_record(us(state_age_ns));
        self.ticks += 1;
    }

    /// Records the stages of one tick (ns each, in `ipc_types::STAGES` order). Sub-microsecond
    /// stages count as 1 µs, the histograms' floor.
    pub fn record_stages(&mut self, stage_ns: &[u64; 7]) {
        for (h, ns) in self.stages.iter_mut().zip(stage_ns) {
            h.saturating_record(us(*ns));
        }
    }

    /// The percentiles of every histogram, as telemetry carries them.
    pub fn snapshot(&self, t: &mut ipc_types::Telemetry) {
        t.ticks = self.ticks;
        t.overruns = self.overruns;
        t.wake_latency = Percentiles::of(&self.wake_latency);
        t.compute = Percentiles::of(&self.compute);
        t.state_age = Percentiles::of(&self.state_age);
        for (p, h) in t.stages.iter_mut().zip(&self.stages) {
            *p = Percentiles::of(h);
        }
    }

    /// A percentile table, as printed on shutdown, with the deadlines skipped among the
    /// overruns (the telemetry carries only the overruns).
    pub fn table(&self) -> String {
        let mut t = ipc_types::Telemetry::default();
        self.snapshot(&mut t);
        format!(
            "{}, of them skipped {} (stalls beyond the stale limit; the rest were ticked late)\n",
            ipc_types::jitter_table(&t),
            self.skipped
        )
    }

    /// Writes the histograms in HdrHistogram's interval-log format.
    pub fn write_hdr_log(&self, path: &std::path::Path) -> anyhow::Result<()> {
        use hdrhistogram::serialization::V2Serializer;
        use hdrhistogram::serialization::interval_log::{IntervalLogWriterBuilder, Tag};
        let mut file = std::fs::File::create(path)?;
        let mut ser = V2Serializer::new();
        let mut w = IntervalLogWriterBuilder::new().with_max_value_divisor(1.0).begin_log_with(&mut file, &mut ser)?;
        let stage_tags = [
            "stage_state_read_us",
            "stage_encode_us",
            "stage_feedback_us",
            "stage_decode_us",
            "stage_ik_us",
            "stage_publish_us",
            "stage_tick_record_us",
        ];
        let main =
            [("wake_latency_us", &self.wake_latency), ("compute_us", &self.compute), ("state_age_us", &self.state_age)];
        for (tag, h) in main.into_iter().chain(stage_tags.into_iter().zip(&self.stages)) {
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
        let p = Percentiles::of(&s.wake_latency);
        assert_eq!(p.count, 1000);
        assert!((p.p50 - 500.0).abs() <= 1.0 && (p.p99 - 990.0).abs() <= 1.0 && p.max >= 999.0);
        s.record_stages(&[500, 20_000, 3_000, 25_000, 8_000, 2_000, 1_500]);
        let table = s.table();
        assert!(table.contains("wake latency") && table.contains("  decode"), "{table}");
        assert!(
            table.ends_with(
                "overruns 0, of them skipped 0 (stalls beyond the stale limit; the rest were ticked late)\n"
            ),
            "{table}"
        );
        let mut t = ipc_types::Telemetry::default();
        s.snapshot(&mut t);
        assert_eq!((t.stages[0].max, t.stages[3].p50, t.ticks), (1.0, 25.0, 1000));
        let dir = std::env::temp_dir().join(format!("isochron-hdr-{}", std::process::id()));
        s.write_hdr_log(&dir).unwrap();
        assert!(std::fs::metadata(&dir).unwrap().len() > 100);
        std::fs::remove_file(dir).ok();
    }
}
