//! Counters, levels and histograms (per-sample processing time, database connection waits),
//! rendered as Prometheus text.

use super::histogram::{Histogram, SAMPLE_BUCKETS_NS};
use super::store::PoolStatus;
use std::fmt::Write;
use std::sync::atomic::{AtomicU64, Ordering::Relaxed};

/// What one kind of notification sink did.
#[derive(Debug, Default)]
pub struct SinkCounters {
    /// Deliveries the receiver accepted (2xx).
    pub sent: AtomicU64,
    /// Attempts that failed (no answer in time, or not 2xx); they are retried.
    pub failed: AtomicU64,
    /// Notifications given up: a full queue behind a dead receiver, or one the receiver
    /// refused for good (4xx).
    pub dropped: AtomicU64,
}

/// The server's counters.
#[derive(Debug)]
pub struct Metrics {
    /// Alertmanager notifications.
    pub alertmanager: SinkCounters,
    /// Webhook deliveries.
    pub webhooks: SinkCounters,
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
    /// Client connections open (TCP, WebSockets included).
    pub connections_open: AtomicU64,
    /// Connections closed at accept: over `--max-connections`, or the process short of
    /// descriptors.
    pub connections_refused: AtomicU64,
    /// Connections closed because a request's headers did not arrive in time (or the
    /// connection sat idle between requests for as long).
    pub connections_timed_out: AtomicU64,
    sample_time: Histogram,
}

impl Default for Metrics {
    fn default() -> Self {
        let zero = || AtomicU64::new(0);
        Self {
            alertmanager: SinkCounters::default(),
            webhooks: SinkCounters::default(),
            samples_accepted: zero(),
            samples_rejected: zero(),
            alarms_raised: zero(),
            alarms_cleared: zero(),
            alarm_changes_failed: zero(),
            subscribers_lagged: zero(),
            detector_resets: zero(),
            clock_resets: zero(),
            connections_open: zero(),
            connections_refused: zero(),
            connections_timed_out: zero(),
            sample_time: Histogram::new(&SAMPLE_BUCKETS_NS),
        }
    }
}

/// Levels read at render time.
#[derive(Debug, Clone, Copy)]
pub struct Gauges<'a> {
    /// Registered vehicles.
    pub vehicles: usize,
    /// Open vehicle streams.
    pub ingest_connections: usize,
    /// Open alarm subscriptions.
    pub subscriber_connections: usize,
    /// The database's connection pool.
    pub pool: PoolStatus<'a>,
    /// The connection limit in force.
    pub max_connections: usize,
}

/// One metric of one series in Prometheus text: its help, its type and its value.
pub fn write_metric(
    s: &mut String,
    name: &str,
    kind: &str,
    help: &str,
    labels: &str,
    value: impl std::fmt::Display,
) {
    let labels = if labels.is_empty() {
        String::new()
    } else {
        format!("{{{labels}}}")
    };
    let _ = writeln!(
        s,
        "# HELP {name} {help}\n# TYPE {name} {kind}\n{name}{labels} {value}"
    );
}

impl Metrics {
    /// Counts the processing time of a frame's `n` samples: two clock readings a frame
    /// instead of two a sample, and three shared counters touched instead of thirty.
    pub fn observe_samples_ns(&self, total_ns: u64, n: u64) {
        self.sample_time.observe_shared_ns(total_ns, n);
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
                "ugv_fdi_connections_refused_total",
                "Connections closed at accept (over --max-connections, or short of descriptors).",
                &self.connections_refused,
            ),
            (
                "ugv_fdi_connections_timed_out_total",
                "Connections closed because request headers did not arrive within --header-timeout.",
                &self.connections_timed_out,
            ),
            (
                "ugv_fdi_subscribers_lagged_total",
                "Alarm subscribers that fell behind and were re-synced.",
                &self.subscribers_lagged,
            ),
        ];
        for (name, help, v) in counters {
            write_metric(&mut s, name, "counter", help, "", v.load(Relaxed));
        }
        for (name, help, pick) in [
            (
                "ugv_fdi_notifications_sent_total",
                "Notifications the receiver accepted.",
                (|c: &SinkCounters| &c.sent) as fn(&SinkCounters) -> &AtomicU64,
            ),
            (
                "ugv_fdi_notifications_failed_total",
                "Notification attempts that failed (retried).",
                |c| &c.failed,
            ),
            (
                "ugv_fdi_notifications_dropped_total",
                "Notifications given up (a full queue behind a dead receiver, or refused for good).",
                |c| &c.dropped,
            ),
        ] {
            let _ = writeln!(
                s,
                "# HELP {name} {help}\n# TYPE {name} counter\n\
                 {name}{{sink=\"alertmanager\"}} {}\n{name}{{sink=\"webhook\"}} {}",
                pick(&self.alertmanager).load(Relaxed),
                pick(&self.webhooks).load(Relaxed)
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
            "# HELP ugv_fdi_connections Open client connections (TCP, WebSockets included).\n\
             # TYPE ugv_fdi_connections gauge\nugv_fdi_connections {}\n\
             # HELP ugv_fdi_max_connections The connection limit (--max-connections).\n\
             # TYPE ugv_fdi_max_connections gauge\nugv_fdi_max_connections {}",
            self.connections_open.load(Relaxed),
            g.max_connections
        );
        let _ = writeln!(
            s,
            "# HELP ugv_fdi_vehicles Registered vehicles.\n# TYPE ugv_fdi_vehicles gauge\nugv_fdi_vehicles {}",
            g.vehicles
        );
        self.sample_time.render(
            &mut s,
            "ugv_fdi_sample_processing_seconds",
            "Time to process one sample in its vehicle's actor (detector, flight recorder, alarm changes); a frame's time is shared among its samples.",
            "",
        );
        let p = g.pool;
        let labels = format!("backend=\"{}\"", p.backend);
        for (name, help, v) in [
            (
                "ugv_fdi_db_pool_connections",
                "Connections the database pool holds.",
                p.size,
            ),
            (
                "ugv_fdi_db_pool_idle",
                "Idle connections in the database pool.",
                p.idle,
            ),
            (
                "ugv_fdi_db_pool_max",
                "The database pool's limit (--db-pool).",
                p.max,
            ),
        ] {
            let _ = writeln!(
                s,
                "# HELP {name} {help}\n# TYPE {name} gauge\n{name}{{{labels}}} {v}"
            );
        }
        p.acquire_wait.render(
            &mut s,
            "ugv_fdi_db_acquire_wait_seconds",
            "Time a query waited for a connection from the database pool.",
            &labels,
        );
        s
    }
}
