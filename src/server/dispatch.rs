//! The one place that decides whether this node or the cluster handles a thing (as qdrant's
//! `Dispatcher` does): every sample source (the vehicle WebSocket, `POST …/samples`, the ROS 2
//! subscriber) submits through [`Dispatch::submit`], and every registration, deletion and
//! read that differs between the two goes through a method here. No handler names the cluster.
//!
//! The local branch is inline and the cluster's is boxed: the cluster's futures (JetStream
//! publishes and KV reads, kilobytes of state) would otherwise be room in every vehicle
//! stream's task, used or not.

use super::access::AuditEntry;
use super::alarm_log::Hub;
use super::clock;
use super::cluster::{Cluster, ClusterError, NodeContext, PublishError};
use super::metrics::{Gauges, Metrics};
use super::recorder::TracePoint;
use super::registry::{Fleet, VehicleHandle};
use super::saver;
use super::store::{SavedDetector, Store, StoreError, VehicleRow};
use super::vehicle::{ActorSeed, DeleteError, Refused, Registration};
use crate::alarm::Entry;
use crate::detector::Detector;
use crate::dynamics::Sample;
use crate::wire::{self, Ack, Parsed, VehicleConfig, VehicleId};
use serde::Serialize;
use std::collections::HashMap;
use std::sync::Arc;
use tokio::sync::broadcast;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

/// What a client hears when the server is going: a 503's detail, a 1001 close's reason.
pub const SHUTTING_DOWN: &str = "server shutting down";

/// Where things are handled.
pub enum Route {
    /// This node alone: each vehicle's actor is here.
    Local,
    /// A node of a cluster: samples go through the cluster's stream to the owner's actor.
    Cluster(Arc<Cluster>),
}

/// A frame of samples, as it arrived.
#[derive(Debug, Clone, Copy)]
pub enum Frame<'a> {
    /// JSON: a sample, an array of them, or NDJSON.
    Text(&'a [u8]),
    /// 72-byte records.
    Binary(&'a [u8]),
    /// Samples a source decoded itself (the ROS 2 subscriber, from Odometry and JointState).
    Samples(&'a [Sample]),
}

/// Why a frame got no ack.
#[derive(Debug, thiserror::Error)]
pub enum FrameFailure {
    /// It is not a frame of samples (1007, 400).
    #[error(transparent)]
    Invalid(#[from] wire::FrameError),
    /// The vehicle takes no samples (1008; 404 or 409).
    #[error(transparent)]
    Refused(#[from] Refused),
    /// The cluster's stream did not take it (1011, 503: resume at `hello.last_t`).
    #[error("{0}")]
    Unavailable(String),
    /// The server is going (1001, 503: reconnect, to another node in a cluster).
    #[error("{SHUTTING_DOWN}")]
    ShuttingDown,
}

impl From<PublishError> for FrameFailure {
    fn from(e: PublishError) -> Self {
        match e {
            PublishError::Refused(r) => FrameFailure::Refused(r),
            PublishError::Nats(why) => FrameFailure::Unavailable(why),
        }
    }
}

/// Why a registration, deletion or read did not happen.
#[derive(Debug, thiserror::Error)]
pub enum DispatchError {
    /// No vehicle of this id.
    #[error("no vehicle {0:?}")]
    NotFound(String),
    /// The vehicle takes nothing now.
    #[error(transparent)]
    Refused(#[from] Refused),
    /// The database failed.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The cluster's registry or stream did not answer.
    #[error("the cluster is unavailable: {0}")]
    Unavailable(String),
    /// The vehicle is deleted, but its active alarms were not cleared.
    #[error("the vehicle was deleted, but clearing its alarms failed: {0}")]
    NotCleared(String),
    /// The configuration did not encode (never, for a parsed one).
    #[error("encoding the configuration: {0}")]
    Encode(#[from] serde_json::Error),
}

impl From<PublishError> for DispatchError {
    fn from(e: PublishError) -> Self {
        match e {
            PublishError::Refused(r) => DispatchError::Refused(r),
            PublishError::Nats(why) => DispatchError::Unavailable(why),
        }
    }
}

/// A new device token: shown to the operator once, its hash kept.
#[derive(Debug, Clone)]
pub struct DeviceToken {
    /// The token.
    pub token: String,
    /// Its SHA-256, hex.
    pub hash: String,
}

/// A registration's outcome.
#[derive(Debug)]
pub struct Enrolled {
    /// The vehicle.
    pub vehicle: Arc<VehicleHandle>,
    /// The device token when the vehicle is new; `None` when it was reconfigured.
    pub token: Option<String>,
}

/// A cluster node's leases, as its last lease round left them (every third of the TTL).
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct ClusterHealth {
    /// The node's id.
    pub node: String,
    /// The cluster's name: its stream is `<name>_samples`, its buckets `<name>_leases`, ….
    pub name: String,
    /// It holds the lease of every partition it should among the live nodes. False for a
    /// round or two after a node joins or leaves, while leases move; the node takes samples
    /// either way.
    pub leases_held: bool,
    /// Partitions whose lease it holds.
    pub partitions_owned: u64,
    /// Partitions it should hold.
    pub partitions_preferred: u64,
}

impl Route {
    /// Registers the route's own series (a cluster node's), once, before the server starts.
    pub fn register_metrics(&self, metrics: &mut Metrics) {
        if let Route::Cluster(c) = self {
            c.register_metrics(metrics.registry_mut());
        }
    }
}

/// What the node's background work shares, for [`Dispatch::start`].
pub struct Startup {
    /// Where alarm events from other nodes go for this node's subscribers.
    pub hub: Hub,
    /// The events this node's alarm log committed, for the cluster to relay.
    pub committed: broadcast::Receiver<Arc<Entry>>,
    /// Every task.
    pub tasks: TaskTracker,
}

/// The one holder of the choice between this node and the cluster.
pub struct Dispatch {
    fleet: Arc<Fleet>,
    store: Store,
    metrics: Arc<Metrics>,
    cancel: CancellationToken,
    /// Serialises registrations, so that two PUTs of one id cannot both create it.
    registry: tokio::sync::Mutex<()>,
    route: Route,
}

impl Dispatch {
    /// A dispatch over this node's fleet and store, by `route`.
    pub fn new(
        fleet: Arc<Fleet>,
        store: Store,
        metrics: Arc<Metrics>,
        cancel: CancellationToken,
        route: Route,
    ) -> Self {
        Self {
            fleet,
            store,
            metrics,
            cancel,
            registry: tokio::sync::Mutex::new(()),
            route,
        }
    }

    /// The vehicles this node knows: its actors, and in a cluster the others' mirrors.
    pub fn fleet(&self) -> &Arc<Fleet> {
        &self.fleet
    }

    /// Brings the vehicles: on a single node from the store (each with its saved detector);
    /// in a cluster from the registry bucket, and starts the node's cluster tasks.
    pub async fn start(&self, s: Startup) -> Result<(), StartError> {
        match &self.route {
            Route::Local => Ok(restore(&self.store, &self.fleet).await?),
            Route::Cluster(c) => {
                s.tasks.spawn(c.clone().relay_committed(s.committed));
                let ctx = NodeContext {
                    fleet: self.fleet.clone(),
                    store: self.store.clone(),
                    hub: s.hub,
                    tasks: s.tasks,
                    cancel: self.cancel.clone(),
                };
                Ok(c.start(ctx).await?)
            }
        }
    }

    /// Hands this node's partitions over while its actors still run (a cluster's node); a
    /// single node has nothing to hand over.
    pub async fn leave(&self) {
        if let Route::Cluster(c) = &self.route {
            c.leave().await;
        }
    }

    /// A frame from any sample source, through this node's actor or the cluster's stream,
    /// answered once its samples are processed (or, in a cluster, in the stream).
    pub async fn submit(&self, v: &VehicleHandle, frame: Frame<'_>) -> Result<Ack, FrameFailure> {
        let parsed = parse(frame)?;
        let answered = match &self.route {
            Route::Local => process(v, parsed).await.map_err(FrameFailure::from),
            Route::Cluster(c) => Box::pin(self.publish(c, v, parsed)).await,
        };
        answered.map_err(|f| self.during(f))
    }

    async fn publish(
        &self,
        c: &Cluster,
        v: &VehicleHandle,
        p: Parsed,
    ) -> Result<Ack, FrameFailure> {
        // The registration now, not the one the connection began with: a new configuration
        // (a new generation) takes this stream's next frame; a deletion ends the stream.
        let current = self
            .fleet
            .get(&v.id)
            .filter(|h| h.token_hash == v.token_hash)
            .ok_or_else(|| Refused::Gone(v.id.clone()))?;
        let ack = c.publish(&current, &p.samples).await?;
        let refused = (ack.rejected_count + p.rejected.len()) as u64;
        self.metrics.samples_rejected.inc_by(refused);
        Ok(p.finish(ack))
    }

    /// At shutdown the fleet lets go of every vehicle, so a frame in flight finds its vehicle
    /// gone as a deleted one is. The vehicle must hear that the server is going, or it stops
    /// streaming a vehicle that still exists.
    fn during(&self, f: FrameFailure) -> FrameFailure {
        match f {
            FrameFailure::Refused(Refused::Gone(_)) if self.cancel.is_cancelled() => {
                FrameFailure::ShuttingDown
            }
            f => f,
        }
    }

    /// Where the vehicle resumes: its last sample processed here, or in a cluster the last in
    /// the stream, through whichever node it came.
    pub async fn resume_point(&self, v: &VehicleHandle) -> Result<Option<f64>, FrameFailure> {
        match &self.route {
            Route::Local => Ok(v.status().last_t),
            Route::Cluster(c) => Ok(Box::pin(c.resume_point(v)).await?),
        }
    }

    /// Registers a vehicle (with `fresh` as its device token) or reconfigures it, in the
    /// store and then where its actor runs.
    pub async fn register(
        &self,
        id: &VehicleId,
        config: VehicleConfig,
        detector: Detector,
        fresh: DeviceToken,
        audit: Option<&AuditEntry>,
    ) -> Result<Enrolled, DispatchError> {
        let text = serde_json::to_string(&config)?;
        let now = clock::now_rfc3339();
        let _guard = self.registry.lock().await;
        let held = self.fleet.get(id);
        let row = VehicleRow {
            id: id.to_string(),
            config: text,
            token_hash: held.as_ref().map_or(fresh.hash, |v| v.token_hash.clone()),
            created_at: held
                .as_ref()
                .map_or_else(|| now.clone(), |v| v.status().created_at),
        };
        match &held {
            Some(_) => {
                self.store
                    .update_vehicle(id, &row.config, &now, audit)
                    .await?;
            }
            None => self.store.insert_vehicle(&row, audit).await?,
        }
        let token = held.is_none().then_some(fresh.token);
        let vehicle = match (&self.route, held) {
            // Every node hears of it from the registry bucket; the owner starts the detector.
            (Route::Cluster(c), _) => c.register(&self.fleet, &row).await?,
            (Route::Local, Some(v)) => {
                v.reconfigure(config, detector).await?;
                self.fleet.touch();
                v
            }
            (Route::Local, None) => {
                let reg = Registration {
                    id: row.id,
                    config,
                    token_hash: row.token_hash,
                    created_at: row.created_at,
                    generation: 0,
                };
                self.fleet.spawn(reg, Ok(detector), ActorSeed::default())
            }
        };
        Ok(Enrolled { vehicle, token })
    }

    /// Deletes a vehicle: its active alarms are cleared (by its actor, once everything
    /// queued before is done), its history stays.
    pub async fn unregister(
        &self,
        id: &str,
        audit: Option<&AuditEntry>,
    ) -> Result<(), DispatchError> {
        let _guard = self.registry.lock().await;
        if self.fleet.get(id).is_none() {
            return Err(DispatchError::NotFound(id.to_string()));
        }
        self.store.delete_vehicle(id, audit).await?;
        let v = match &self.route {
            // The owner clears its active alarms, here at once or when the registry tells it.
            Route::Cluster(c) => return Ok(c.unregister(&self.fleet, id).await?),
            Route::Local => self.fleet.remove(id),
        };
        let v = v.ok_or_else(|| DispatchError::NotFound(id.to_string()))?;
        match v.delete().await {
            Ok(()) | Err(DeleteError::Gone) => Ok(()),
            Err(DeleteError::Commit(e)) => Err(DispatchError::NotCleared(e.to_string())),
        }
    }

    /// The flight recorder's points after vehicle time `since`: from the actor here, or from
    /// the node that owns the vehicle.
    pub async fn recent(&self, v: &VehicleHandle, since: f64) -> Result<Vec<TracePoint>, Refused> {
        match &self.route {
            Route::Local => v.recent(since).await,
            Route::Cluster(c) => Box::pin(c.recent(v, since)).await,
        }
    }

    /// This node's place in its cluster; `None` on a single node.
    pub fn health(&self) -> Option<ClusterHealth> {
        let Route::Cluster(c) = &self.route else {
            return None;
        };
        let (leases_held, partitions_owned, partitions_preferred) = c.health();
        Some(ClusterHealth {
            node: c.config.node_id.clone(),
            name: c.names().cluster.clone(),
            leases_held,
            partitions_owned,
            partitions_preferred,
        })
    }

    /// `/metrics`: the server's series, and a cluster node's own.
    pub fn render_metrics(&self, gauges: Gauges) -> String {
        self.metrics.render(gauges)
    }
}

/// Why the vehicles could not be brought.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    /// The store could not be read.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The cluster could not be joined.
    #[error(transparent)]
    Cluster(#[from] ClusterError),
}

fn parse(frame: Frame<'_>) -> Result<Parsed, wire::FrameError> {
    match frame {
        Frame::Text(t) => wire::parse_json(t),
        Frame::Binary(b) => wire::parse_binary(b),
        Frame::Samples(s) => Ok(Parsed {
            samples: s.to_vec(),
            index: (0..s.len()).collect(),
            rejected: Vec::new(),
        }),
    }
}

/// One frame through this node's ingest path without its socket: decoded, and processed in
/// order by the vehicle's actor (its detector). What the stream does for each frame before it
/// acks, and what `benches/ingest.rs` measures.
pub async fn frame(v: &VehicleHandle, frame: Frame<'_>) -> Result<Ack, FrameFailure> {
    Ok(process(v, parse(frame)?).await?)
}

/// Not an `async fn`, which would keep `p` twice in every vehicle stream's task.
#[allow(clippy::manual_async_fn)]
fn process(v: &VehicleHandle, mut p: Parsed) -> impl Future<Output = Result<Ack, Refused>> + '_ {
    let samples = std::mem::take(&mut p.samples);
    let unparsed = p.rejected.len();
    async move {
        let ack = v.process(samples, unparsed).await?;
        Ok(p.finish(ack))
    }
}

/// Starts an actor for every registered vehicle, each with the detector it was saved with
/// when that was under its current registration and restores; else afresh (initializing
/// again). A configuration that no longer builds a detector keeps the vehicle out of
/// service, visibly.
async fn restore(store: &Store, fleet: &Fleet) -> Result<(), StoreError> {
    let mut saved: HashMap<String, SavedDetector> = store
        .saved_detectors()
        .await?
        .into_iter()
        .map(|s| (s.vehicle.clone(), s))
        .collect();
    let mut restored = 0;
    for row in store.vehicles().await? {
        let (reg, built) = Registration::of_row(row, 0);
        let snapshot = saved
            .remove(&reg.id)
            .filter(|s| built.is_ok() && s.digest == saver::digest(&reg.config));
        let (detector, seed) = match snapshot.map(|s| (Detector::restore(&s.state), s)) {
            Some((Ok(d), s)) => {
                restored += 1;
                let seed = ActorSeed {
                    applied: 0,
                    samples_processed: s.samples_processed as u64,
                    samples_rejected: s.samples_rejected as u64,
                };
                (Ok(d), seed)
            }
            Some((Err(e), _)) => {
                tracing::warn!(
                    "vehicle {}: its saved detector does not restore ({e}): it starts afresh",
                    reg.id
                );
                (built, ActorSeed::default())
            }
            None => (built, ActorSeed::default()),
        };
        fleet.spawn(reg, detector, seed);
    }
    if restored > 0 {
        tracing::info!("{restored} vehicle(s) restored from their saved detectors");
    }
    Ok(())
}
