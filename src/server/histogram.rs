//! A histogram of durations whose observations may be shared: a frame's processing time is
//! counted once for its n samples, each at the mean, which a library histogram (one
//! observation a call) cannot do without n calls.

use prometheus_client::encoding::{EncodeMetric, MetricEncoder, NoLabelSet};
use prometheus_client::metrics::MetricType;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering::Relaxed};

/// Bucket bounds of the per-sample processing time, ns.
pub const SAMPLE_BUCKETS_NS: [u64; 12] = [
    250, 500, 1_000, 2_000, 5_000, 10_000, 20_000, 50_000, 100_000, 500_000, 1_000_000, 10_000_000,
];

/// Bucket bounds of the wait for a database connection, ns.
pub const ACQUIRE_BUCKETS_NS: [u64; 12] = [
    10_000,
    50_000,
    100_000,
    500_000,
    1_000_000,
    5_000_000,
    10_000_000,
    50_000_000,
    100_000_000,
    500_000_000,
    1_000_000_000,
    10_000_000_000,
];

/// A histogram of durations with fixed bucket bounds, in nanoseconds.
#[derive(Debug)]
pub struct Histogram {
    bounds: &'static [u64],
    buckets: Vec<AtomicU64>,
    count: AtomicU64,
    sum_ns: AtomicU64,
}

impl Histogram {
    /// An empty histogram over `bounds` (increasing, ns).
    pub fn new(bounds: &'static [u64]) -> Self {
        Self {
            bounds,
            buckets: bounds.iter().map(|_| AtomicU64::new(0)).collect(),
            count: AtomicU64::new(0),
            sum_ns: AtomicU64::new(0),
        }
    }

    /// Counts one duration.
    pub fn observe_ns(&self, ns: u64) {
        self.observe_shared_ns(ns, 1);
    }

    /// Counts `n` events that took `total_ns` together, each at their mean.
    pub fn observe_shared_ns(&self, total_ns: u64, n: u64) {
        if n == 0 {
            return;
        }
        let each = total_ns / n;
        if let Some(i) = self.bounds.iter().position(|b| each <= *b) {
            self.buckets[i].fetch_add(n, Relaxed);
        }
        self.count.fetch_add(n, Relaxed);
        self.sum_ns.fetch_add(total_ns, Relaxed);
    }
}

/// A histogram as the registry holds it: the same counts its observers update.
#[derive(Debug, Clone)]
pub struct Exposed(pub Arc<Histogram>);

impl EncodeMetric for Exposed {
    /// In seconds. The bounds are computed as they always were (`ns as f64 * 1e-9`), so
    /// that each bucket's `le` is the same number.
    fn encode(&self, mut encoder: MetricEncoder) -> Result<(), std::fmt::Error> {
        let h = &self.0;
        let mut buckets: Vec<(f64, u64)> = h
            .bounds
            .iter()
            .zip(&h.buckets)
            .map(|(b, n)| (*b as f64 * 1e-9, n.load(Relaxed)))
            .collect();
        let count = h.count.load(Relaxed);
        let bounded: u64 = buckets.iter().map(|(_, n)| n).sum();
        buckets.push((f64::MAX, count.saturating_sub(bounded)));
        let sum = h.sum_ns.load(Relaxed) as f64 * 1e-9;
        encoder.encode_histogram::<NoLabelSet>(sum, count, &buckets, None)
    }

    fn metric_type(&self) -> MetricType {
        MetricType::Histogram
    }
}
