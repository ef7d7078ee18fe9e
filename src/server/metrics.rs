//! The server's counters, levels and histograms, registered once with a `prometheus-client`
//! registry, which writes `/metrics` (OpenMetrics text). Only the shared-observation
//! histogram ([`Histogram`]) is our own.

use super::histogram::{Exposed, Histogram, SAMPLE_BUCKETS_NS};
use super::store::{PoolStatus, Store};
use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::registry::Registry;
use std::sync::Arc;

/// The prefix of every series.
const PREFIX: &str = "ugv_fdi";

/// What one kind of notification sink did.
#[derive(Debug, Default)]
pub struct SinkCounters {
    /// Deliveries the receiver accepted (2xx).
    pub sent: Counter,
    /// Attempts that failed (no answer in time, or not 2xx); they are retried.
    pub failed: Counter,
    /// Notifications given up: a full queue behind a dead receiver, or one the receiver
    /// refused for good (4xx).
    pub dropped: Counter,
}

#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
struct SinkLabel {
    sink: &'static str,
}

#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
struct KindLabel {
    kind: &'static str,
}

/// A vehicle's ROS 2 messages by what became of them.
#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct TopicLabel {
    /// The vehicle's id.
    pub vehicle: String,
    /// received, paired, unpaired, dropped or decode_error.
    pub outcome: &'static str,
}

/// What [`TopicLabel::outcome`] can be, in the order of [`super::vehicle::TopicCounts`].
pub const TOPIC_OUTCOMES: [&str; 5] = ["received", "paired", "unpaired", "dropped", "decode_error"];

#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
struct BackendLabel {
    backend: &'static str,
}

/// The levels read when `/metrics` is asked for.
#[derive(Debug, Default)]
struct Levels {
    vehicles: Gauge,
    open_connections: Family<KindLabel, Gauge>,
    max_connections: Gauge,
    pool_connections: Family<BackendLabel, Gauge>,
    pool_idle: Family<BackendLabel, Gauge>,
    pool_max: Family<BackendLabel, Gauge>,
}

/// The server's metrics: handles to update, and the registry that holds them.
#[derive(Debug)]
pub struct Metrics {
    /// Alertmanager notifications.
    pub alertmanager: SinkCounters,
    /// Webhook deliveries.
    pub webhooks: SinkCounters,
    /// Samples a detector accepted.
    pub samples_accepted: Counter,
    /// Samples refused (bad values, time not increasing, unparseable).
    pub samples_rejected: Counter,
    /// Alarms raised and committed.
    pub alarms_raised: Counter,
    /// Alarms cleared and committed.
    pub alarms_cleared: Counter,
    /// Alarm changes that could not be committed.
    pub alarm_changes_failed: Counter,
    /// Alarm subscribers that fell behind and were re-synced.
    pub subscribers_lagged: Counter,
    /// Detectors whose state became non-finite and restarted.
    pub detector_resets: Counter,
    /// Vehicle clocks that jumped back (or far forward): their banks restarted.
    pub clock_resets: Counter,
    /// Client connections open (TCP, WebSockets included).
    pub connections_open: Gauge,
    /// Connections closed at accept: over `--max-connections`, or the process short of
    /// descriptors.
    pub connections_refused: Counter,
    /// Connections closed because a request's headers did not arrive in time (or the
    /// connection sat idle between requests for as long).
    pub connections_timed_out: Counter,
    /// Messages on bound vehicles' ROS 2 topics (`serve --zenoh`), by vehicle and outcome.
    pub topic_messages: Family<TopicLabel, Counter>,
    sample_time: Arc<Histogram>,
    levels: Levels,
    registry: Registry,
}

impl Default for Metrics {
    fn default() -> Self {
        let sinks: [Family<SinkLabel, Counter>; 3] = Default::default();
        let of = |sink| {
            let handle =
                |f: &Family<SinkLabel, Counter>| f.get_or_create(&SinkLabel { sink }).clone();
            SinkCounters {
                sent: handle(&sinks[0]),
                failed: handle(&sinks[1]),
                dropped: handle(&sinks[2]),
            }
        };
        let mut m = Self {
            alertmanager: of("alertmanager"),
            webhooks: of("webhook"),
            samples_accepted: Counter::default(),
            samples_rejected: Counter::default(),
            alarms_raised: Counter::default(),
            alarms_cleared: Counter::default(),
            alarm_changes_failed: Counter::default(),
            subscribers_lagged: Counter::default(),
            detector_resets: Counter::default(),
            clock_resets: Counter::default(),
            connections_open: Gauge::default(),
            connections_refused: Counter::default(),
            connections_timed_out: Counter::default(),
            topic_messages: Family::default(),
            sample_time: Arc::new(Histogram::new(&SAMPLE_BUCKETS_NS)),
            levels: Levels::default(),
            registry: Registry::with_prefix(PREFIX),
        };
        m.register(sinks);
        m
    }
}

/// Levels read at render time.
#[derive(Debug, Clone, Copy)]
pub struct Gauges {
    /// Registered vehicles.
    pub vehicles: usize,
    /// Open vehicle streams.
    pub ingest_connections: usize,
    /// Open alarm subscriptions.
    pub subscriber_connections: usize,
    /// The database's connection pool.
    pub pool: PoolStatus,
    /// The connection limit in force.
    pub max_connections: usize,
}

/// Each counter's name (without `ugv_fdi_` and `_total`) and help, in the order of
/// [`Metrics::register`].
const COUNTERS: [(&str, &str); 10] = [
    ("samples_accepted", "Samples accepted by a detector."),
    (
        "samples_rejected",
        "Samples rejected (bad values, time not increasing).",
    ),
    ("alarms_raised", "Alarms raised and committed."),
    ("alarms_cleared", "Alarms cleared and committed."),
    (
        "alarm_changes_failed",
        "Alarm changes that could not be committed.",
    ),
    (
        "detector_resets",
        "Detectors whose state became non-finite and restarted unarmed.",
    ),
    (
        "clock_resets",
        "Vehicle clocks that jumped back by more than the gap limit (or forward by more than an hour).",
    ),
    (
        "connections_refused",
        "Connections closed at accept (over --max-connections, or short of descriptors).",
    ),
    (
        "connections_timed_out",
        "Connections closed because request headers did not arrive within --header-timeout.",
    ),
    (
        "subscribers_lagged",
        "Alarm subscribers that fell behind and were re-synced.",
    ),
];

/// The notification counters, each a family by `sink`.
const SINKS: [(&str, &str); 3] = [
    ("notifications_sent", "Notifications the receiver accepted."),
    (
        "notifications_failed",
        "Notification attempts that failed (retried).",
    ),
    (
        "notifications_dropped",
        "Notifications given up (a full queue behind a dead receiver, or refused for good).",
    ),
];

/// The levels set at each scrape: open WebSockets by kind, the limit, the vehicles.
const LEVELS: [(&str, &str); 3] = [
    ("open_connections", "Open WebSocket connections."),
    (
        "max_connections",
        "The connection limit (--max-connections).",
    ),
    ("vehicles", "Registered vehicles."),
];

const CONNECTIONS: (&str, &str) = (
    "connections",
    "Open client connections (TCP, WebSockets included).",
);

const SAMPLE_TIME: (&str, &str) = (
    "sample_processing_seconds",
    "Time to process one sample in its vehicle's actor (detector, flight recorder, alarm changes); a frame's time is shared among its samples.",
);

const TOPIC_MESSAGES: (&str, &str) = (
    "ros2_messages",
    "Messages on vehicles' ROS 2 topics, by vehicle and outcome (received, paired, unpaired, dropped, decode_error).",
);

/// The database pool's levels, each a family by `backend`.
const POOL: [(&str, &str); 3] = [
    (
        "db_pool_connections",
        "Connections the database pool holds.",
    ),
    ("db_pool_idle", "Idle connections in the database pool."),
    ("db_pool_max", "The database pool's limit (--db-pool)."),
];

/// The registry appends a full stop to every help text; ours are sentences already.
fn help(text: &str) -> &str {
    text.strip_suffix('.').unwrap_or(text)
}

impl Metrics {
    fn register(&mut self, sinks: [Family<SinkLabel, Counter>; 3]) {
        let r = &mut self.registry;
        let counters = [
            &self.samples_accepted,
            &self.samples_rejected,
            &self.alarms_raised,
            &self.alarms_cleared,
            &self.alarm_changes_failed,
            &self.detector_resets,
            &self.clock_resets,
            &self.connections_refused,
            &self.connections_timed_out,
            &self.subscribers_lagged,
        ];
        for ((name, text), c) in COUNTERS.into_iter().zip(counters) {
            r.register(name, help(text), c.clone());
        }
        for ((name, text), family) in SINKS.into_iter().zip(sinks) {
            r.register(name, help(text), family);
        }
        let l = &self.levels;
        let [open, max, vehicles] = LEVELS;
        r.register(open.0, help(open.1), l.open_connections.clone());
        let (name, text) = CONNECTIONS;
        r.register(name, help(text), self.connections_open.clone());
        r.register(max.0, help(max.1), l.max_connections.clone());
        r.register(vehicles.0, help(vehicles.1), l.vehicles.clone());
        let (name, text) = SAMPLE_TIME;
        r.register(name, help(text), Exposed(self.sample_time.clone()));
        let (name, text) = TOPIC_MESSAGES;
        r.register(name, help(text), self.topic_messages.clone());
        let pool = [&l.pool_connections, &l.pool_idle, &l.pool_max];
        for ((name, text), family) in POOL.into_iter().zip(pool) {
            r.register(name, help(text), family.clone());
        }
    }

    /// Registers the store's pool: its levels, read at each scrape, and its wait for a
    /// connection, labelled with the backend.
    pub fn watch_store(&mut self, store: &Store) {
        let backend = store.pool_status().backend.as_str();
        self.registry
            .sub_registry_with_label(("backend".into(), backend.into()))
            .register(
                "db_acquire_wait_seconds",
                help("Time a query waited for a connection from the database pool."),
                Exposed(store.acquire_wait()),
            );
    }

    /// Where a part of the server (a cluster node) registers series of its own.
    pub fn registry_mut(&mut self) -> &mut Registry {
        &mut self.registry
    }

    /// Counts the processing time of a frame's `n` samples: two clock readings a frame
    /// instead of two a sample, and three shared counters touched instead of thirty.
    pub fn observe_samples_ns(&self, total_ns: u64, n: u64) {
        self.sample_time.observe_shared_ns(total_ns, n);
    }

    /// The OpenMetrics text of every series, with the levels `g` as they are now.
    pub fn render(&self, g: Gauges) -> String {
        let l = &self.levels;
        let level = |n: usize| i64::try_from(n).unwrap_or(i64::MAX);
        l.vehicles.set(level(g.vehicles));
        l.max_connections.set(level(g.max_connections));
        for (kind, n) in [
            ("ingest", g.ingest_connections),
            ("alarms", g.subscriber_connections),
        ] {
            l.open_connections
                .get_or_create(&KindLabel { kind })
                .set(level(n));
        }
        let p = g.pool;
        let backend = BackendLabel {
            backend: p.backend.as_str(),
        };
        for (family, n) in [
            (&l.pool_connections, p.size),
            (&l.pool_idle, p.idle),
            (&l.pool_max, p.max),
        ] {
            family
                .get_or_create(&backend)
                .set(i64::try_from(n).unwrap_or(i64::MAX));
        }
        let mut text = String::new();
        // Writing to a String does not fail.
        let _ = prometheus_client::encoding::text::encode(&mut text, &self.registry);
        text
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::server::store::Backend;

    fn gauges() -> Gauges {
        Gauges {
            vehicles: 7,
            ingest_connections: 2,
            subscriber_connections: 1,
            pool: PoolStatus {
                backend: Backend::Sqlite,
                size: 3,
                idle: 2,
                max: 8,
            },
            max_connections: 100,
        }
    }

    fn value(text: &str, series: &str) -> f64 {
        text.lines()
            .find_map(|l| l.strip_prefix(series)?.strip_prefix(' '))
            .unwrap_or_else(|| panic!("{series} missing in\n{text}"))
            .parse()
            .unwrap()
    }

    #[test]
    fn every_handle_shows_in_the_text_under_its_series() {
        let m = Metrics::default();
        m.samples_accepted.inc_by(3);
        m.webhooks.dropped.inc();
        m.connections_open.inc();
        let text = m.render(gauges());
        assert!(text.ends_with("# EOF\n"));
        assert_eq!(value(&text, "ugv_fdi_samples_accepted_total"), 3.0);
        assert_eq!(
            value(
                &text,
                "ugv_fdi_notifications_dropped_total{sink=\"webhook\"}"
            ),
            1.0
        );
        assert_eq!(
            value(
                &text,
                "ugv_fdi_notifications_dropped_total{sink=\"alertmanager\"}"
            ),
            0.0
        );
        assert_eq!(value(&text, "ugv_fdi_connections"), 1.0);
        assert_eq!(
            value(&text, "ugv_fdi_open_connections{kind=\"ingest\"}"),
            2.0
        );
        assert_eq!(value(&text, "ugv_fdi_vehicles"), 7.0);
        assert_eq!(
            value(&text, "ugv_fdi_db_pool_idle{backend=\"sqlite\"}"),
            2.0
        );
        assert!(
            text.contains("# HELP ugv_fdi_vehicles Registered vehicles.\n"),
            "one full stop"
        );
    }

    #[test]
    fn a_shared_observation_counts_each_sample_at_the_mean() {
        let m = Metrics::default();
        // Three samples in 3 µs: each 1 µs, in the bucket of 1 µs and every one above.
        m.observe_samples_ns(3_000, 3);
        // One of 20 ms: beyond the last bound, counted in +Inf only.
        m.observe_samples_ns(20_000_000, 1);
        let text = m.render(gauges());
        let bucket = |le: &str| {
            let series = format!("ugv_fdi_sample_processing_seconds_bucket{{le=\"{le}\"}}");
            value(&text, &series)
        };
        assert_eq!(bucket("5.000000000000001e-7"), 0.0);
        assert_eq!(bucket("0.0000010000000000000002"), 3.0);
        assert_eq!(bucket("0.01"), 3.0);
        assert_eq!(bucket("+Inf"), 4.0);
        assert_eq!(value(&text, "ugv_fdi_sample_processing_seconds_count"), 4.0);
        let sum = value(&text, "ugv_fdi_sample_processing_seconds_sum");
        assert!((sum - 0.020003).abs() < 1e-12, "{sum}");
    }
}
