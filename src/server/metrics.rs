//! Counters and the per-sample processing-time histogram, rendered as Prometheus text.

use std::fmt::Write;
use std::sync::atomic::{AtomicU64, Ordering::Relaxed};

/// Upper bounds of the histogram buckets, ns.
const BUCKETS_NS: [u64; 12] = [
    250, 500, 1_000, 2_000, 5_000, 10_000, 20_000, 50_000, 100_000, 500_000, 1_000_000, 10_000_000,
];

/// The server's counters.
#[derive(Debug, Default)]
pub struct Metrics {
    /// Samples a detector accepted.
    pub samples_accepted: AtomicU64,
    /// Samples refused (bad values, time not increasing, unparseable).
    pub samples_rejected: AtomicU64,
    /// Alarms raised and committed.
    pub alarms_raised: AtomicU64,
    /// Alarms cleared and committed.
    pub alarms_cleared: AtomicU64,
    /// Alarm changes that could not be committed.
    pub alarm_changes_failed: AtomicU64,
    /// Alarm subscribers that fell behind and were re-synced.
    pub subscribers_lagged: AtomicU64,
    /// Detectors whose state became non-finite and restarted.
    pub detector_resets: AtomicU64,
    /// Vehicle clocks that jumped back (or far forward): their banks restarted.
    pub clock_resets: AtomicU64,
    buckets: [AtomicU64; BUCKETS_NS.len()],
    count: AtomicU64,
    sum_ns: AtomicU64,
}

/// Levels read at render time.
#[derive(Debug, Clone, Copy, Default)]
pub struct Gauges {
    /// Registered vehicles.
    pub vehicles: usize,
    /// Open vehicle streams.
    pub ingest_connections: usize,
    /// Open alarm subscriptions.
    pub subscriber_connections: usize,
}

impl Metrics {
    /// Counts one sample's processing time.
    pub fn observe_sample_ns(&self, ns: u64) {
        if let Some(i) = BUCKETS_NS.iter().position(|b| ns <= *b) {
            self.buckets[i].fetch_add(1, Relaxed);
        }
        self.count.fetch_add(1, Relaxed);
        self.sum_ns.fetch_add(ns, Relaxed);
    }

    /// Prometheus text exposition.
    pub fn render(&self, g: Gauges) -> String {
        let mut s = String::new();
        let counters = [
            (
                "ugv_fdi_samples_accepted_total",
                "Samples accepted by a detector.",
                &self.samples_accepted,
            ),
            (
                "ugv_fdi_samples_rejected_total",
                "Samples rejected (bad values, time not increasing).",
                &self.samples_rejected,
            ),
            (
                "ugv_fdi_alarms_raised_total",
                "Alarms raised and committed.",
                &self.alarms_raised,
            ),
            (
                "ugv_fdi_alarms_cleared_total",
                "Alarms cleared and committed.",
                &self.alarms_cleared,
            ),
            (
                "ugv_fdi_alarm_changes_failed_total",
                "Alarm changes that could not be committed.",
                &self.alarm_changes_failed,
            ),
            (
                "ugv_fdi_detector_resets_total",
                "Detectors whose state became non-finite and restarted unarmed.",
                &self.detector_resets,
            ),
            (
                "ugv_fdi_clock_resets_total",
                "Vehicle clocks that jumped back by more than the gap limit (or forward by more than an hour).",
                &self.clock_resets,
            ),
            (
                "ugv_fdi_subscribers_lagged_total",
                "Alarm subscribers that fell behind and were re-synced.",
                &self.subscribers_lagged,
            ),
        ];
        for (name, help, v) in counters {
            let _ = writeln!(
                s,
                "# HELP {name} {help}\n# TYPE {name} counter\n{name} {}",
                v.load(Relaxed)
            );
        }
        let _ = writeln!(
            s,
            "# HELP ugv_fdi_open_connections Open WebSocket connections.\n# TYPE ugv_fdi_open_connections gauge\n\
             ugv_fdi_open_connections{{kind=\"ingest\"}} {}\nugv_fdi_open_connections{{kind=\"alarms\"}} {}",
            g.ingest_connections, g.subscriber_connections
        );
        let _ = writeln!(
            s,
            "# HELP ugv_fdi_vehicles Registered vehicles.\n# TYPE ugv_fdi_vehicles gauge\nugv_fdi_vehicles {}",
            g.vehicles
        );
        let name = "ugv_fdi_sample_processing_seconds";
        let _ = writeln!(
            s,
            "# HELP {name} Time to process one sample in its vehicle's detector.\n# TYPE {name} histogram"
        );
        let mut cumulative = 0;
        for (b, n) in BUCKETS_NS.iter().zip(&self.buckets) {
            cumulative += n.load(Relaxed);
            let _ = writeln!(
                s,
                "{name}_bucket{{le=\"{}\"}} {cumulative}",
                *b as f64 * 1e-9
            );
        }
        let count = self.count.load(Relaxed);
        let _ = writeln!(s, "{name}_bucket{{le=\"+Inf\"}} {count}");
        let _ = writeln!(s, "{name}_sum {}", self.sum_ns.load(Relaxed) as f64 * 1e-9);
        let _ = writeln!(s, "{name}_count {count}");
        s
    }
}
