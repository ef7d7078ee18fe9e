//! The fleet: the registry of vehicles, each reached through a [`VehicleHandle`] to its actor
//! (Alice Ryhl's "Actors with Tokio"). The registry's lock is held only to look up, insert or
//! remove a handle, never while a sample is processed; a connection resolves its handle once.

use super::actor::{
    self, Batch, Message, RecentPoints, Reconfiguration, Shared, Source, VehicleSnapshot,
};
use super::recorder::TracePoint;
use super::vehicle::{
    ActorContext, ActorSeed, ConfigProblem, DeleteError, Refused, Registration, ServiceState,
    TopicCounts, VehicleStatus,
};
use crate::detector::Detector;
use crate::dynamics::Sample;
use crate::wire::{Ack, VehicleConfig};
use std::collections::HashMap;
use std::sync::{Arc, Mutex, RwLock};
use tokio::sync::{mpsc, oneshot, watch};
use tokio_util::sync::CancellationToken;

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

    /// Tells the actor whether the vehicle is expected to work, in order with its samples.
    pub async fn serve_as(&self, state: ServiceState) -> Result<(), Refused> {
        self.tx
            .send(Message::Service(state))
            .await
            .map_err(|_| Refused::Gone(self.id.clone()))
    }

    /// Shows what its ROS 2 subscriber counted (`None`: unbound).
    pub fn set_topic_counts(&self, counts: Option<TopicCounts>) {
        self.status.lock().unwrap_or_else(|e| e.into_inner()).ros2 = counts;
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
    /// Bumped whenever a handle is added, replaced or removed, or a vehicle reconfigured:
    /// what a watcher of the fleet's membership (the ROS 2 bridge) waits on.
    changes: watch::Sender<u64>,
}

impl Fleet {
    /// An empty fleet whose actors use `ctx`.
    pub fn new(ctx: ActorContext) -> Self {
        Self {
            registry: RwLock::default(),
            ctx,
            changes: watch::Sender::new(0),
        }
    }

    /// Changes to the fleet's handles or registrations, as a counter to wait on.
    pub fn changes(&self) -> watch::Receiver<u64> {
        self.changes.subscribe()
    }

    /// Tells the watchers that a vehicle changed in place (a new configuration).
    pub fn touch(&self) {
        self.changes.send_modify(|n| *n += 1);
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
        drop(r);
        self.touch();
        handle
    }

    /// Unregisters a vehicle (its actor ends once told to, or when the last handle is gone).
    pub fn remove(&self, id: &str) -> Option<Arc<VehicleHandle>> {
        let mut r = self.write();
        let old = r.by_id.remove(id)?;
        r.by_token.remove(&old.token_hash);
        drop(r);
        self.touch();
        Some(old)
    }

    /// Drops every handle the registry holds.
    pub fn clear(&self) {
        *self.write() = Registry::default();
        self.touch();
    }
}
