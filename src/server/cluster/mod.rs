//! The cluster (`serve --cluster`): ugv-fdi nodes that share one fleet through NATS JetStream
//! and PostgreSQL. Any node takes any vehicle's samples and publishes them to the samples
//! stream, one subject a vehicle, in partitions by a hash of its id; the vehicle's ack is the
//! stream's. Each partition is processed by the one node that holds its lease, whose actors
//! run the detectors, commit alarms idempotently (at their place in the stream) and publish
//! them to every node. ARCHITECTURE.md has the design and its failure modes.
//!
//! What lives where:
//! - stream `<c>_samples`, subjects `<c>.samples.<partition>.<vehicle>`: the samples, each
//!   message a frame's accepted samples (72-byte records) with the registration generation;
//! - KV `<c>_vehicles`: the registry (PostgreSQL keeps the rows; the bucket tells every node);
//! - KV `<c>_nodes` and `<c>_leases`: membership and partition leases, both expiring after the
//!   lease TTL unless renewed;
//! - KV `<c>_snapshots`: each vehicle's [`VehicleSnapshot`], and each partition's cursor;
//! - KV `<c>_statuses`: each vehicle's status as its owner last published it;
//! - subjects `<c>.alarms.<vehicle>`: committed alarm events, for every node's subscribers.

mod ingest;
mod leases;
pub mod names;
mod partition;
mod recent;
mod registry;

pub use ingest::PublishError;
pub use names::Names;

use super::actor::VehicleSnapshot;
use super::alarm_log::Hub;
use super::registry::Fleet;
use super::store::Store;
use crate::alarm::Entry;
use async_nats::jetstream::{self, kv, stream};
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::registry::Registry;
use std::collections::{BTreeSet, HashMap};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering::Relaxed};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

/// The header naming the node that published an alarm event (its own are not relayed back).
const NODE_HEADER: &str = "Ugv-Node";
/// The header carrying the registration generation a frame was accepted under.
const GENERATION_HEADER: &str = "Ugv-Generation";

/// How a node joins its cluster.
#[derive(Debug, Clone)]
pub struct ClusterConfig {
    /// The NATS server, `nats://HOST:PORT`.
    pub url: String,
    /// Names the stream, the buckets and the subjects: clusters on one NATS stay apart.
    /// `None`: the name this database's first node chose ([`Store::cluster_name`]).
    pub name: Option<String>,
    /// This node's name: unique in the cluster.
    pub node_id: String,
    /// Partitions of the fleet (every node must agree).
    pub partitions: u32,
    /// A lease not renewed for this long expires, and another node takes the partition.
    pub lease_ttl: Duration,
    /// How often an owner writes its vehicles' snapshots.
    pub snapshot_every: Duration,
    /// How often an owner publishes its vehicles' statuses (the other nodes' staleness bound).
    pub status_every: Duration,
    /// How long the stream keeps samples: how long a partition may go unprocessed (NATS or
    /// PostgreSQL down) and how long a vehicle may be silent and still resume exactly.
    pub retention: Duration,
}

impl ClusterConfig {
    /// The defaults, for a cluster at `url` and a node named `node_id`.
    pub fn new(url: &str, node_id: &str) -> Self {
        Self {
            url: url.to_string(),
            name: None,
            node_id: node_id.to_string(),
            partitions: 64,
            lease_ttl: Duration::from_secs(6),
            snapshot_every: Duration::from_secs(5),
            status_every: Duration::from_secs(1),
            retention: Duration::from_secs(3600),
        }
    }
}

/// Why the node could not join its cluster.
#[derive(Debug, thiserror::Error)]
pub enum ClusterError {
    /// The names do not suit NATS.
    #[error(transparent)]
    Name(#[from] names::InvalidClusterName),
    /// The node id is not a KV key.
    #[error("a node id is 1 to 64 characters of A-Z, a-z, 0-9, '_', '-'; got {0:?}")]
    NodeId(String),
    /// Partitions out of range.
    #[error("partitions must be 1 to 4096, got {0}")]
    Partitions(u32),
    /// NATS refused or could not be reached.
    #[error("NATS at {url}: {reason}")]
    Nats {
        /// Where.
        url: String,
        /// What failed.
        reason: String,
    },
}

/// The cluster's counters and levels, on `/metrics` labelled with the node.
#[derive(Debug, Default)]
pub struct ClusterMetrics {
    /// Partitions whose lease this node holds.
    pub partitions_owned: Gauge,
    /// Partitions this node should hold among the live nodes.
    pub partitions_preferred: Gauge,
    /// Messages of owned partitions not yet delivered to this node.
    pub consumer_lag: Gauge,
    /// Partitions taken over (a lease acquired).
    pub handoffs: Counter,
    /// Partitions given up: released to a joining node, or lost with the lease.
    pub releases: Counter,
    /// Vehicles restored from a snapshot on a takeover.
    pub restored: Counter,
    /// Vehicles started from cold on a takeover: no snapshot of their registration.
    pub cold_starts: Counter,
    /// Snapshots written.
    pub snapshots_written: Counter,
    /// Frames published to the samples stream.
    pub frames_published: Counter,
    /// Publishes refused because another node had appended to the vehicle's subject.
    pub publish_conflicts: Counter,
    /// Whether every lease this node should hold was renewed or taken at the last round.
    pub leases_held: AtomicBool,
}

impl ClusterMetrics {
    /// Registers every series (the registry adds the full stop to each help).
    fn register(&self, r: &mut Registry) {
        let gauges = [
            (
                "cluster_partitions_owned",
                "Partitions whose lease this node holds",
                &self.partitions_owned,
            ),
            (
                "cluster_partitions_preferred",
                "Partitions this node should hold among the live nodes",
                &self.partitions_preferred,
            ),
            (
                "cluster_consumer_lag",
                "Messages of owned partitions not yet delivered to this node",
                &self.consumer_lag,
            ),
        ];
        for (name, help, g) in gauges {
            r.register(name, help, g.clone());
        }
        let counters = [
            (
                "cluster_handoffs",
                "Partitions taken over by this node",
                &self.handoffs,
            ),
            (
                "cluster_releases",
                "Partitions this node gave up or lost",
                &self.releases,
            ),
            (
                "cluster_vehicles_restored",
                "Vehicles restored from a snapshot on a takeover",
                &self.restored,
            ),
            (
                "cluster_cold_starts",
                "Vehicles started without a snapshot on a takeover",
                &self.cold_starts,
            ),
            (
                "cluster_snapshots_written",
                "Vehicle snapshots written",
                &self.snapshots_written,
            ),
            (
                "cluster_frames_published",
                "Frames published to the samples stream",
                &self.frames_published,
            ),
            (
                "cluster_publish_conflicts",
                "Publishes retried because another node appended to the vehicle's subject first",
                &self.publish_conflicts,
            ),
        ];
        for (name, help, c) in counters {
            r.register(name, help, c.clone());
        }
    }
}

/// A connected node of the cluster.
pub struct Cluster {
    /// How it was joined.
    pub config: ClusterConfig,
    names: Names,
    client: async_nats::Client,
    js: jetstream::Context,
    samples: stream::Stream,
    leases: kv::Store,
    nodes: kv::Store,
    snapshots: kv::Store,
    statuses: kv::Store,
    vehicles: kv::Store,
    /// The ingest's place in each vehicle's subject ([`ingest`]).
    cursors: Mutex<HashMap<String, Arc<tokio::sync::Mutex<Option<ingest::Cursor>>>>>,
    /// Partitions processed here. Held while vehicles move between mirror and actor, so
    /// that the registry and the partitions agree on where each vehicle's actor runs.
    owned: tokio::sync::Mutex<BTreeSet<u32>>,
    /// Each partition's messages not yet delivered here (0 where not owned).
    lags: Vec<AtomicU64>,
    /// Counters.
    pub metrics: ClusterMetrics,
    /// Cancelled when the node leaves: the leases are handed over.
    leaving: CancellationToken,
    lease_task: Mutex<Option<tokio::task::JoinHandle<()>>>,
}

/// What the node's cluster tasks share with the rest of the server.
#[derive(Clone)]
pub struct NodeContext {
    /// The vehicles: actors of owned partitions, mirrors of the rest.
    pub fleet: Arc<Fleet>,
    /// Vehicles and alarms.
    pub store: Store,
    /// Where alarm events from other nodes are published for this node's subscribers.
    pub hub: Hub,
    /// Every task.
    pub tasks: TaskTracker,
    /// Cancelled at shutdown.
    pub cancel: CancellationToken,
}

/// How long one relayed alarm event may wait for the NATS client to take it.
const RELAY_TIMEOUT: Duration = Duration::from_secs(2);

fn nats<E: std::fmt::Display>(url: &str) -> impl Fn(E) -> ClusterError + '_ {
    move |e| ClusterError::Nats {
        url: url.to_string(),
        reason: e.to_string(),
    }
}

impl Cluster {
    /// Connects, and creates the stream and the buckets where they do not exist yet.
    pub async fn connect(config: ClusterConfig) -> Result<Self, ClusterError> {
        let names = Names::new(config.name.as_deref().unwrap_or_default())?;
        let id_ok = !config.node_id.is_empty()
            && config.node_id.len() <= 64
            && config
                .node_id
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
        if !id_ok {
            return Err(ClusterError::NodeId(config.node_id.clone()));
        }
        if !(1..=4096).contains(&config.partitions) {
            return Err(ClusterError::Partitions(config.partitions));
        }
        let url = config.url.as_str();
        let client = async_nats::ConnectOptions::new()
            .name(format!("ugv-fdi {}", config.node_id))
            .connect(url)
            .await
            .map_err(nats(url))?;
        let js = jetstream::new(client.clone());
        let samples = js
            .get_or_create_stream(stream::Config {
                name: names.samples_stream(),
                subjects: vec![names.samples_subjects()],
                max_age: config.retention,
                storage: stream::StorageType::File,
                // The publishers check each subject's last sequence: duplicates need no window.
                duplicate_window: Duration::from_secs(1),
                ..Default::default()
            })
            .await
            .map_err(nats(url))?;
        let ttl = config.lease_ttl;
        let mut stores = Vec::new();
        for (what, max_age) in [
            ("leases", ttl),
            ("nodes", ttl),
            ("snapshots", Duration::ZERO),
            ("statuses", Duration::ZERO),
            ("vehicles", Duration::ZERO),
        ] {
            let bucket = names.bucket(what);
            // The bucket's stream as `create_key_value` makes it; that call first reads the
            // account's limits, whose answer from a 2.9 server this client cannot parse.
            js.get_or_create_stream(stream::Config {
                name: format!("KV_{bucket}"),
                subjects: vec![format!("$KV.{bucket}.>")],
                max_messages_per_subject: 1,
                max_bytes: -1,
                max_message_size: -1,
                max_age,
                storage: stream::StorageType::File,
                allow_rollup: true,
                deny_delete: true,
                allow_direct: true,
                discard: stream::DiscardPolicy::New,
                num_replicas: 1,
                ..Default::default()
            })
            .await
            .map_err(nats(url))?;
            stores.push(js.get_key_value(&bucket).await.map_err(nats(url))?);
        }
        let [leases, nodes, snapshots, statuses, vehicles]: [kv::Store; 5] =
            stores.try_into().map_err(|_| ClusterError::Nats {
                url: url.to_string(),
                reason: "buckets".into(),
            })?;
        Ok(Self {
            lags: (0..config.partitions).map(|_| AtomicU64::new(0)).collect(),
            config,
            names,
            client,
            js,
            samples,
            leases,
            nodes,
            snapshots,
            statuses,
            vehicles,
            cursors: Mutex::default(),
            owned: tokio::sync::Mutex::default(),
            metrics: ClusterMetrics::default(),
            leaving: CancellationToken::new(),
            lease_task: Mutex::default(),
        })
    }

    /// The names of this cluster's stream, buckets and subjects.
    pub fn names(&self) -> &Names {
        &self.names
    }

    /// The partition of a vehicle.
    pub fn partition_of(&self, id: &str) -> u32 {
        names::partition_of(id, self.config.partitions)
    }

    /// Starts the node's tasks: the registry and status watches, the alarm relay, and the
    /// leases (which start and stop the partitions). The registry is complete on return.
    pub async fn start(self: &Arc<Self>, ctx: NodeContext) -> Result<(), ClusterError> {
        let url = self.config.url.clone();
        self.sync_registry(&ctx).await.map_err(nats(&url))?;
        let registry = self.vehicles.watch_all().await.map_err(nats(&url))?;
        let statuses = self.statuses.watch_all().await.map_err(nats(&url))?;
        let alarms = self
            .client
            .subscribe(self.names.alarm_subjects())
            .await
            .map_err(nats(&url))?;
        let recent = self.subscribe_recent().await.map_err(nats(&url))?;
        // The whole registry before serving: a vehicle may connect at once. The watches,
        // opened before, bring whatever changes meanwhile (applying twice changes nothing).
        self.load_registry(&ctx.fleet).await.map_err(nats(&url))?;
        let tasks = ctx.tasks.clone();
        tasks.spawn(self.clone().follow_registry(ctx.clone(), registry));
        tasks.spawn(self.clone().follow_statuses(ctx.clone(), statuses));
        tasks.spawn(self.clone().relay_alarms(ctx.clone(), alarms));
        tasks.spawn(self.clone().answer_recent(ctx.clone(), recent));
        let leases = tasks.spawn(self.clone().hold_leases(ctx));
        *self.lease_task.lock().unwrap_or_else(|e| e.into_inner()) = Some(leases);
        Ok(())
    }

    /// Leaves the cluster: every partition is handed over (last snapshots written, leases
    /// deleted) while the actors still run, so that the others take over at once.
    pub async fn leave(&self) {
        self.leaving.cancel();
        let task = self
            .lease_task
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .take();
        if let Some(t) = task {
            let _ = t.await;
        }
    }

    /// Publishes the alarm events this node committed, for the other nodes' subscribers
    /// (this node's hub already has them). It runs beside the alarm log, never in its way:
    /// fallen behind, it skips ahead, and the other nodes' feeds fill the gap from the store.
    /// It ends when the alarm log does, so the last clears of a shutdown go out too.
    pub async fn relay_committed(
        self: Arc<Self>,
        mut rx: tokio::sync::broadcast::Receiver<Arc<Entry>>,
    ) {
        use tokio::sync::broadcast::error::RecvError;
        loop {
            let e = match rx.recv().await {
                Ok(e) => e,
                Err(RecvError::Lagged(n)) => {
                    tracing::warn!("cluster: {n} committed alarm event(s) not relayed (behind)");
                    continue;
                }
                Err(RecvError::Closed) => break,
            };
            let Ok(body) = serde_json::to_vec(&*e) else {
                continue;
            };
            let mut headers = async_nats::HeaderMap::new();
            headers.insert(NODE_HEADER, self.config.node_id.as_str());
            let subject = self.names.alarm_subject(&e.alarm.vehicle);
            let sent = self
                .client
                .publish_with_headers(subject, headers, body.into());
            match tokio::time::timeout(RELAY_TIMEOUT, sent).await {
                Ok(Ok(())) => {}
                Ok(Err(err)) => {
                    tracing::warn!("cluster: publishing alarm event {} failed: {err}", e.seq)
                }
                Err(_) => tracing::warn!("cluster: publishing alarm event {} timed out", e.seq),
            }
        }
    }

    /// Alarm events committed by other nodes, onto this node's hub. The feeds order them by
    /// seq and fill any gap from the store, so arrival order does not matter.
    async fn relay_alarms(self: Arc<Self>, ctx: NodeContext, mut sub: async_nats::Subscriber) {
        use futures_util::StreamExt;
        loop {
            let msg = tokio::select! {
                _ = ctx.cancel.cancelled() => break,
                m = sub.next() => match m { Some(m) => m, None => break },
            };
            let own = msg
                .headers
                .as_ref()
                .and_then(|h| h.get(NODE_HEADER))
                .is_some_and(|n| n.as_str() == self.config.node_id);
            if own {
                continue;
            }
            match serde_json::from_slice::<Entry>(&msg.payload) {
                Ok(e) => {
                    let _ = ctx.hub.send(Arc::new(e));
                }
                Err(e) => tracing::warn!("cluster: an alarm event that does not parse: {e}"),
            }
        }
    }

    /// Whether this node holds every lease it should (for `/healthz`), and how many.
    pub fn health(&self) -> (bool, u64, u64) {
        let m = &self.metrics;
        let count = |g: &Gauge| u64::try_from(g.get()).unwrap_or(0);
        (
            m.leases_held.load(Relaxed),
            count(&m.partitions_owned),
            count(&m.partitions_preferred),
        )
    }

    /// Registers the node's series, labelled `node`, once at start.
    pub fn register_metrics(&self, registry: &mut Registry) {
        let node = ("node".into(), self.config.node_id.clone().into());
        self.metrics
            .register(registry.sub_registry_with_label(node));
    }

    /// A partition's messages not yet delivered here; the gauge moves by the change, so
    /// that it stays the sum over the partitions.
    fn set_lag(&self, p: u32, pending: u64) {
        let old = self.lags[p as usize].swap(pending, Relaxed);
        let change =
            i64::try_from(pending).unwrap_or(i64::MAX) - i64::try_from(old).unwrap_or(i64::MAX);
        self.metrics.consumer_lag.inc_by(change);
    }
}

/// Every key a bucket holds now.
async fn keys_of(kv: &kv::Store) -> Result<Vec<String>, String> {
    use futures_util::TryStreamExt;
    let keys = kv.keys().await.map_err(|e| e.to_string())?;
    keys.try_collect().await.map_err(|e| e.to_string())
}

/// A vehicle's snapshot as stored in the snapshots bucket.
fn encode_snapshot(s: &VehicleSnapshot) -> Option<Vec<u8>> {
    postcard::to_allocvec(s).ok()
}

fn decode_snapshot(bytes: &[u8]) -> Option<VehicleSnapshot> {
    postcard::from_bytes(bytes).ok()
}
