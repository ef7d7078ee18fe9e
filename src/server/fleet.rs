//! The fleet: the registry of vehicles, each reached through a [`VehicleHandle`] to its actor
//! (Alice Ryhl's "Actors with Tokio"). The registry's lock is held only to look up, insert or
//! remove a handle, never while a sample is processed; a connection resolves its handle once.

use super::actor::{
    self, Batch, Message, RecentPoints, Reconfiguration, Shared, Source, VehicleSnapshot,
};
use super::alarm_log::{CommitError, Inbox};
use super::metrics::Metrics;
use super::recorder::TracePoint;
use super::store::VehicleRow;
use crate::alarm::AlarmKind;
use crate::detector::{Detector, FrictionStatus};
use crate::dynamics::Sample;
use crate::parameters::InvalidParameter;
use crate::wire::{Ack, VehicleConfig};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::sync::{Arc, Mutex, RwLock};
use std::time::Duration;
use tokio::sync::{mpsc, oneshot};
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

/// What the operator sees of a vehicle's life.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum VehicleState {
    /// Not armed yet: just registered, after a gap, or still estimating friction.
    Initializing,
    /// Armed, nothing raised.
    Healthy,
    /// An actuator fault is raised.
    Fault,
    /// A fault that cannot be isolated is raised.
    Unisolated,
    /// No samples for the stale interval.
    Stale,
    /// Its stored configuration cannot build a detector: samples are refused until an operator
    /// registers it again.
    OutOfService,
}

impl VehicleState {
    /// Every state, most urgent first: the order of `sort=severity` and of the summary.
    pub const ALL: [VehicleState; 6] = [
        VehicleState::Fault,
        VehicleState::Unisolated,
        VehicleState::Stale,
        VehicleState::OutOfService,
        VehicleState::Initializing,
        VehicleState::Healthy,
    ];
    /// Their wire spellings, in the same order.
    pub const NAMES: [&'static str; 6] = [
        "fault",
        "unisolated",
        "stale",
        "out_of_service",
        "initializing",
        "healthy",
    ];

    /// 0 for the most urgent: the state's place in [`VehicleState::ALL`].
    pub fn severity(self) -> u8 {
        match self {
            VehicleState::Fault => 0,
            VehicleState::Unisolated => 1,
            VehicleState::Stale => 2,
            VehicleState::OutOfService => 3,
            VehicleState::Initializing => 4,
            VehicleState::Healthy => 5,
        }
    }

    /// The wire spelling.
    pub fn as_str(self) -> &'static str {
        Self::NAMES[self.severity() as usize]
    }
}

impl std::str::FromStr for VehicleState {
    type Err = crate::alarm::UnknownName;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|v| v.as_str() == s)
            .ok_or_else(|| crate::alarm::UnknownName {
                what: "state",
                got: s.to_string(),
                expected: &Self::NAMES,
            })
    }
}

/// Live status, written by the vehicle's actor and copied by readers (in a cluster, read back
/// from what the owner published).
#[derive(Debug, Clone, Serialize, Deserialize, utoipa::ToSchema)]
pub struct VehicleStatus {
    /// The vehicle's id.
    pub id: String,
    /// Where it is in its life.
    pub state: VehicleState,
    /// Server time it entered that state (RFC 3339): since registration, or the last change.
    #[serde(
        serialize_with = "super::clock::serialize_rfc3339",
        deserialize_with = "super::clock::deserialize_rfc3339"
    )]
    #[schema(value_type = Option<String>, format = DateTime)]
    pub state_since: Option<std::time::SystemTime>,
    /// Why it is out of service.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub problem: Option<String>,
    /// The actuator of an active actuator fault.
    pub isolated_actuator: Option<u8>,
    /// r_j of the last sample.
    pub residuals: [f64; 4],
    /// δ_j in use.
    pub thresholds: [f64; 4],
    /// β̂ (≥ 0), when the data supports one.
    pub friction_estimate: Option<f64>,
    /// β̄.
    pub friction_nominal: f64,
    /// What the detector knows of friction: where β̄ comes from (fixed, estimating, prior,
    /// estimated), the uncertainty its thresholds tolerate, and whether the motion supports
    /// an estimate.
    pub friction: Option<FrictionStatus>,
    /// Times the detector's state became non-finite and the bank restarted (`detector_reset`).
    pub detector_resets: u64,
    /// Vehicle time of the latest sample processed.
    pub last_t: Option<f64>,
    /// Server time of the latest batch (RFC 3339).
    #[serde(
        serialize_with = "super::clock::serialize_rfc3339",
        deserialize_with = "super::clock::deserialize_rfc3339"
    )]
    #[schema(value_type = Option<String>, format = DateTime)]
    pub last_seen_at: Option<std::time::SystemTime>,
    /// Samples accepted since the vehicle was (re)registered.
    pub samples_processed: u64,
    /// Samples refused since the vehicle was (re)registered.
    pub samples_rejected: u64,
    /// `[x, y, θ]` of the latest sample.
    pub position: Option<[f64; 3]>,
    /// The registration.
    pub config: VehicleConfig,
    /// Server time of the first registration.
    pub created_at: String,
    /// In a cluster, the node whose actor processes the vehicle.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub processed_by: Option<String>,
}

impl VehicleStatus {
    pub(super) fn new(
        id: &str,
        config: VehicleConfig,
        created_at: String,
        det: Result<&Detector, &ConfigProblem>,
    ) -> Self {
        let (state, problem) = match det {
            Ok(_) => (VehicleState::Initializing, None),
            Err(why) => (VehicleState::OutOfService, Some(why.to_string())),
        };
        let mut s = Self {
            id: id.to_string(),
            state,
            state_since: Some(std::time::SystemTime::now()),
            problem,
            isolated_actuator: None,
            residuals: [0.0; 4],
            thresholds: [0.0; 4],
            friction_estimate: None,
            friction_nominal: 0.0,
            friction: None,
            detector_resets: 0,
            last_t: None,
            last_seen_at: None,
            samples_processed: 0,
            samples_rejected: 0,
            position: None,
            config,
            created_at,
            processed_by: None,
        };
        if let Ok(d) = det {
            s.observe(d, false);
        }
        s
    }

    /// Copies what the detector shows now.
    pub(super) fn observe(&mut self, det: &Detector, stale: bool) {
        self.residuals = det.residuals();
        self.thresholds = det.thresholds();
        self.friction_estimate = det.friction_estimate();
        self.friction_nominal = det.friction_nominal();
        self.friction = Some(det.friction_status());
        self.detector_resets = det.resets();
        self.last_t = det.last_time();
        self.position = det.last_output().map(|y| [y[0], y[1], y[2]]);
        self.isolated_actuator = det.active_alarm().and_then(AlarmKind::actuator);
        self.set_state(if stale {
            VehicleState::Stale
        } else {
            match det.active_alarm() {
                Some(AlarmKind::Actuator(_)) => VehicleState::Fault,
                Some(_) => VehicleState::Unisolated,
                None if det.is_armed() => VehicleState::Healthy,
                None => VehicleState::Initializing,
            }
        });
    }

    /// Moves to `state`; `state_since` is when it last changed.
    pub(super) fn set_state(&mut self, state: VehicleState) {
        if state != self.state {
            self.state = state;
            self.state_since = Some(std::time::SystemTime::now());
        }
    }
}

/// Why a stored vehicle cannot be put back in service after a restart.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigProblem {
    /// The stored registration is not valid JSON of a registration.
    #[error("the stored configuration does not parse: {0}")]
    Unparseable(String),
    /// It parses, but a parameter is out of range.
    #[error("the stored configuration is invalid: {0}")]
    Invalid(#[from] InvalidParameter),
}

/// Why a vehicle did not take samples.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Refused {
    /// The vehicle was deleted (or the server is shutting down).
    #[error("vehicle {0:?} is gone")]
    Gone(String),
    /// Its configuration cannot build a detector.
    #[error("vehicle {id:?} is out of service: {reason}")]
    OutOfService {
        /// The vehicle.
        id: String,
        /// Why.
        reason: ConfigProblem,
    },
}

/// Who a vehicle is, as registered.
#[derive(Debug, Clone)]
pub struct Registration {
    /// The vehicle's id.
    pub id: String,
    /// What it was registered with.
    pub config: VehicleConfig,
    /// SHA-256 of its device token, hex.
    pub token_hash: String,
    /// Server time of the first registration.
    pub created_at: String,
    /// Which registration of the id this is: the cluster registry's revision of it (0 on a
    /// single node). Samples sent under an earlier one belong to a detector that is gone.
    pub generation: u64,
}

impl Registration {
    /// The registration a stored row describes, and the detector its configuration builds
    /// (or why it cannot: the vehicle is then out of service, and says so in the log).
    pub fn of_row(row: VehicleRow, generation: u64) -> (Self, Result<Detector, ConfigProblem>) {
        let (config, detector) = match serde_json::from_str::<VehicleConfig>(&row.config) {
            Ok(cfg) => {
                let det = cfg.detector().map_err(ConfigProblem::from);
                (cfg, det)
            }
            Err(e) => (
                VehicleConfig::default(),
                Err(ConfigProblem::Unparseable(e.to_string())),
            ),
        };
        if let Err(why) = &detector {
            tracing::error!("vehicle {} is out of service: {why}", row.id);
        }
        let reg = Registration {
            id: row.id,
            config,
            token_hash: row.token_hash,
            created_at: row.created_at,
            generation,
        };
        (reg, detector)
    }
}

/// Where a restored actor starts: what the vehicle's snapshot carried besides its detector.
#[derive(Debug, Clone, Copy, Default)]
pub struct ActorSeed {
    /// The stream sequence of the last message the detector has taken in.
    pub applied: u64,
    /// Samples accepted since the vehicle was (re)registered.
    pub samples_processed: u64,
    /// Samples refused since the vehicle was (re)registered.
    pub samples_rejected: u64,
}

/// Where a batch went: answered in the caller's task, or sent to the actor.
enum Path {
    Answered(Result<Ack, Refused>),
    Sent(
        Result<(), mpsc::error::TrySendError<Message>>,
        oneshot::Receiver<Result<Ack, Refused>>,
    ),
}

/// A registered vehicle: who it is, and the mailbox of its actor. In a cluster, a vehicle
/// processed on another node has a mirror here: its status as the owner last published it,
/// and a mailbox that is closed.
#[derive(Debug)]
pub struct VehicleHandle {
    /// The vehicle's id.
    pub id: String,
    /// SHA-256 of its device token, hex.
    pub token_hash: String,
    /// See [`Registration::generation`].
    pub generation: u64,
    tx: mpsc::Sender<Message>,
    /// The actor's state, for a frame that finds it idle; none for a mirror.
    actor: Option<Arc<Shared>>,
    status: Arc<Mutex<VehicleStatus>>,
    /// Cancelled when a newer stream of this vehicle takes over.
    stream: Mutex<CancellationToken>,
}

impl VehicleHandle {
    /// Makes the caller the vehicle's one live stream: the previous one, if any, is told to
    /// close. The token is cancelled when a newer stream claims the vehicle in turn, and with
    /// `parent` (the server's shutdown): one token for the stream to wait on.
    pub fn claim_stream(&self, parent: &CancellationToken) -> CancellationToken {
        let claim = parent.child_token();
        let previous = std::mem::replace(
            &mut *self.stream.lock().unwrap_or_else(|e| e.into_inner()),
            claim.clone(),
        );
        previous.cancel();
        claim
    }

    /// The actor's answer to a batch. `unparsed` counts the items of the frame that were not
    /// samples at all, so that the vehicle counts them too.
    ///
    /// An idle actor's batch is processed at once, in the caller's task
    /// ([`Shared::try_process`]); otherwise it is sent to the actor, and the answer awaited. A
    /// mailbox with room takes the batch at once; only a full one is waited on, boxed: the
    /// wait (a semaphore's queue entry) would otherwise be room in every vehicle stream's task.
    #[allow(clippy::manual_async_fn)]
    pub fn process(
        &self,
        samples: Vec<Sample>,
        unparsed: usize,
    ) -> impl Future<Output = Result<Ack, Refused>> + Send + '_ {
        let inline = self
            .actor
            .as_ref()
            .and_then(|a| a.try_process(&self.tx, &samples, unparsed));
        let path = match inline {
            Some(answer) => Path::Answered(answer),
            None => {
                let (reply, rx) = oneshot::channel();
                let unparsed = u32::try_from(unparsed).unwrap_or(u32::MAX);
                let batch = Message::Samples(Box::new(Batch {
                    samples,
                    from: Source::Vehicle { unparsed, reply },
                }));
                Path::Sent(self.tx.try_send(batch), rx)
            }
        };
        async move {
            let (queued, rx) = match path {
                Path::Answered(answer) => return answer,
                Path::Sent(queued, rx) => (queued, rx),
            };
            let gone = || Refused::Gone(self.id.clone());
            match queued {
                Ok(()) => {}
                Err(mpsc::error::TrySendError::Full(batch)) => {
                    Box::pin(self.tx.send(batch)).await.map_err(|_| gone())?
                }
                Err(mpsc::error::TrySendError::Closed(_)) => return Err(gone()),
            }
            rx.await.map_err(|_| gone())?
        }
    }

    /// Queues the samples of the cluster's stream message `seq` for the actor, without
    /// waiting for it: what the message caused is committed at its place in the stream, and
    /// a message at or before the last one the detector took in is skipped.
    pub async fn feed(&self, samples: Vec<Sample>, seq: u64) -> Result<(), Refused> {
        let msg = Message::Samples(Box::new(Batch {
            samples,
            from: Source::Stream { seq },
        }));
        self.tx
            .send(msg)
            .await
            .map_err(|_| Refused::Gone(self.id.clone()))
    }

    /// The actor's state as bytes, after everything queued before.
    pub async fn snapshot(&self) -> Result<Option<VehicleSnapshot>, Refused> {
        self.ask(|reply| Message::Snapshot { reply }).await
    }

    /// Ends the actor after everything queued before, once every alarm change it made is
    /// committed: its partition moves to another node, which carries on from the snapshot.
    pub async fn release(&self) -> Result<Option<VehicleSnapshot>, Refused> {
        self.ask(|reply| Message::Release { reply }).await
    }

    /// Sends the actor a message and waits for its answer, after everything queued before.
    async fn ask<T>(
        &self,
        message: impl FnOnce(oneshot::Sender<T>) -> Message,
    ) -> Result<T, Refused> {
        let (reply, rx) = oneshot::channel();
        let gone = || Refused::Gone(self.id.clone());
        self.tx.send(message(reply)).await.map_err(|_| gone())?;
        rx.await.map_err(|_| gone())
    }

    /// Whether the vehicle's actor runs here (not a mirror, not ended).
    pub fn is_local(&self) -> bool {
        !self.tx.is_closed()
    }

    /// Replaces a mirror's status with the owner's newest.
    pub fn mirror_status(&self, status: VehicleStatus) {
        *self.status.lock().unwrap_or_else(|e| e.into_inner()) = status;
    }

    /// Replaces the vehicle's configuration and detector, in order with its samples.
    pub async fn reconfigure(
        &self,
        config: VehicleConfig,
        detector: Detector,
    ) -> Result<(), Refused> {
        self.ask(|reply| {
            Message::Reconfigure(Box::new(Reconfiguration {
                config,
                detector,
                reply,
            }))
        })
        .await
    }

    /// The flight recorder's points after vehicle time `since`, in order with the samples.
    pub async fn recent(&self, since: f64) -> Result<Vec<TracePoint>, Refused> {
        self.ask(|reply| Message::Recent(Box::new(RecentPoints { since, reply })))
            .await
    }

    /// Ends the actor after everything queued before: it clears the vehicle's active alarms
    /// and answers once that is committed.
    pub async fn delete(&self) -> Result<(), DeleteError> {
        let (reply, rx) = oneshot::channel();
        self.tx
            .send(Message::Delete { reply })
            .await
            .map_err(|_| DeleteError::Gone)?;
        rx.await
            .map_err(|_| DeleteError::Gone)?
            .map_err(DeleteError::Commit)
    }

    /// A copy of the live status.
    pub fn status(&self) -> VehicleStatus {
        self.with_status(VehicleStatus::clone)
    }

    /// `f` of the live status, read under its lock: for a reader that needs a few fields, not
    /// a copy of the registration.
    pub fn with_status<T>(&self, f: impl FnOnce(&VehicleStatus) -> T) -> T {
        f(&self.status.lock().unwrap_or_else(|e| e.into_inner()))
    }
}

/// Why a delete did not complete.
#[derive(Debug, thiserror::Error)]
pub enum DeleteError {
    /// The actor had already ended.
    #[error("the vehicle's actor had ended")]
    Gone,
    /// Clearing its alarms failed.
    #[error(transparent)]
    Commit(CommitError),
}

/// What every actor needs from the server.
#[derive(Debug, Clone)]
pub struct ActorContext {
    /// The alarm log's inbox.
    pub alarms: Inbox,
    /// Counters.
    pub metrics: Arc<Metrics>,
    /// Where actors are tracked, so that shutdown waits for them.
    pub tasks: TaskTracker,
    /// Cancelled at shutdown.
    pub cancel: CancellationToken,
    /// A vehicle silent for this long is stale.
    pub stale_after: Duration,
    /// Capacity of each vehicle's mailbox.
    pub queue: usize,
    /// In a cluster, this node's id.
    pub node: Option<String>,
    /// On a single node, where each actor's detector is saved across restarts.
    pub saver: Option<super::saver::Saver>,
}

#[derive(Default)]
struct Registry {
    by_id: HashMap<String, Arc<VehicleHandle>>,
    /// Device token hash → vehicle id.
    by_token: HashMap<String, String>,
}

/// The registry of vehicles.
pub struct Fleet {
    registry: RwLock<Registry>,
    ctx: ActorContext,
}

impl Fleet {
    /// An empty fleet whose actors use `ctx`.
    pub fn new(ctx: ActorContext) -> Self {
        Self {
            registry: RwLock::default(),
            ctx,
        }
    }

    fn read(&self) -> std::sync::RwLockReadGuard<'_, Registry> {
        self.registry.read().unwrap_or_else(|e| e.into_inner())
    }

    fn write(&self) -> std::sync::RwLockWriteGuard<'_, Registry> {
        self.registry.write().unwrap_or_else(|e| e.into_inner())
    }

    /// The vehicle of this id.
    pub fn get(&self, id: &str) -> Option<Arc<VehicleHandle>> {
        self.read().by_id.get(id).cloned()
    }

    /// The id of the vehicle whose device token has this hash.
    pub fn owner_of(&self, token_hash: &str) -> Option<String> {
        self.read().by_token.get(token_hash).cloned()
    }

    /// Registered vehicles.
    pub fn len(&self) -> usize {
        self.read().by_id.len()
    }

    /// No vehicle is registered.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The vehicles whose id `keep` takes, in no order: a cluster partition's, every second.
    pub fn filtered(&self, keep: impl Fn(&str) -> bool) -> Vec<Arc<VehicleHandle>> {
        let r = self.read();
        r.by_id.values().filter(|h| keep(&h.id)).cloned().collect()
    }

    /// Every vehicle, by id.
    pub fn all(&self) -> Vec<Arc<VehicleHandle>> {
        let mut v: Vec<_> = self.read().by_id.values().cloned().collect();
        v.sort_by(|a, b| a.id.cmp(&b.id));
        v
    }

    /// Starts the actor of a vehicle and registers its handle. `detector` is the detector its
    /// configuration built, or why it could not: the vehicle is then out of service, visibly.
    /// `seed`: where a detector restored from a snapshot left off.
    pub fn spawn(
        &self,
        reg: Registration,
        detector: Result<Detector, ConfigProblem>,
        seed: ActorSeed,
    ) -> Arc<VehicleHandle> {
        let mut status = VehicleStatus::new(&reg.id, reg.config, reg.created_at, detector.as_ref());
        status.samples_processed = seed.samples_processed;
        status.samples_rejected = seed.samples_rejected;
        status.processed_by = self.ctx.node.clone();
        let status = Arc::new(Mutex::new(status));
        let (tx, rx) = mpsc::channel(self.ctx.queue);
        let actor = Shared::new(actor::Actor::new(
            reg.id.clone(),
            reg.generation,
            detector,
            seed.applied,
            status.clone(),
            self.ctx.clone(),
        ));
        self.ctx.tasks.spawn(actor::Actor::run(actor.clone(), rx));
        self.insert(VehicleHandle {
            id: reg.id,
            token_hash: reg.token_hash,
            generation: reg.generation,
            tx,
            actor: Some(actor),
            status,
            stream: Mutex::new(CancellationToken::new()),
        })
    }

    /// Registers a vehicle whose actor runs on another node, showing `status`.
    pub fn mirror(&self, reg: &Registration, status: VehicleStatus) -> Arc<VehicleHandle> {
        let (tx, _) = mpsc::channel(1);
        self.insert(VehicleHandle {
            id: reg.id.clone(),
            token_hash: reg.token_hash.clone(),
            generation: reg.generation,
            tx,
            actor: None,
            status: Arc::new(Mutex::new(status)),
            stream: Mutex::new(CancellationToken::new()),
        })
    }

    fn insert(&self, handle: VehicleHandle) -> Arc<VehicleHandle> {
        let handle = Arc::new(handle);
        let mut r = self.write();
        if let Some(old) = r.by_id.insert(handle.id.clone(), handle.clone()) {
            r.by_token.remove(&old.token_hash);
        }
        r.by_token
            .insert(handle.token_hash.clone(), handle.id.clone());
        handle
    }

    /// Unregisters a vehicle (its actor ends once told to, or when the last handle is gone).
    pub fn remove(&self, id: &str) -> Option<Arc<VehicleHandle>> {
        let mut r = self.write();
        let old = r.by_id.remove(id)?;
        r.by_token.remove(&old.token_hash);
        Some(old)
    }

    /// Drops every handle the registry holds.
    pub fn clear(&self) {
        *self.write() = Registry::default();
    }
}

#[cfg(test)]
mod tests {
    use super::VehicleState;

    #[test]
    fn state_names_are_the_wire_spellings_in_severity_order() {
        for (i, s) in VehicleState::ALL.into_iter().enumerate() {
            assert_eq!(s.severity() as usize, i);
            let wire = serde_json::to_value(s).unwrap();
            assert_eq!(wire, s.as_str());
            assert_eq!(s.as_str().parse::<VehicleState>(), Ok(s));
        }
        let e = "broken".parse::<VehicleState>().unwrap_err();
        assert!(e.to_string().contains("out_of_service"), "{e}");
    }
}
