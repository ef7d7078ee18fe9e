//! One vehicle's actor, for the vehicle's whole life: it owns the detector, and every change to
//! the vehicle (samples, a new configuration, its deletion, going stale) is handled here, in
//! the order it arrived.
//!
//! A frame that finds the actor idle (its mailbox empty, its state not taken) is processed in
//! the stream's own task, under the lock the actor takes for every message
//! ([`Shared::try_process`]): the same order, without the two task wake-ups and the channel
//! hop of a message and its reply, a tenth of the server's instructions a frame.
//!
//! Back-pressure: the vehicle's bounded mailbox is the only thing a vehicle waits on. Alarm
//! changes go to a per-vehicle outbox that drains into the alarm log whenever the log has
//! room, so a stalled database delays the alarms (in order) but not the acks; only a vehicle
//! whose outbox has grown past [`OUTBOX_LIMIT`] stops taking samples until it drains.

use super::alarm_log::{CommitError, Request};
use super::metrics::Metrics;
use super::recorder::{Recorder, TracePoint};
use super::saver;
use super::store::{Assessment, AtText, Change, FrictionPoint, SavedDetector, StreamPosition};
use super::vehicle::{ActorContext, VehicleStatus};
use crate::alarm::AlarmKind;
use crate::detector::{AlarmEvent, Detector, Restart, Step, Transition};
use crate::dynamics::Sample;
use crate::wire::{Ack, Rejection, VehicleConfig};
use std::collections::VecDeque;
use std::sync::{Arc, Mutex};
use tokio::sync::{mpsc, oneshot};
use tokio::time::Instant;

use super::deadline;
use super::poll_on_wake::PollOnWake;
use super::vehicle::{ConfigProblem, Refused, ServiceState, VehicleState};

/// Alarm changes a vehicle may have waiting for the alarm log before it stops taking samples.
pub const OUTBOX_LIMIT: usize = 1024;

/// What an actor is asked to do. Every vehicle's mailbox holds its messages in blocks of 32
/// (tokio's), often two at a time, so a message is one pointer and its tag: 16 bytes. A frame's
/// batch costs an allocation of its own, where a 40-byte message cost every vehicle 768 bytes
/// of mailbox.
#[derive(Debug)]
pub(super) enum Message {
    Samples(Box<Batch>),
    Snapshot {
        reply: oneshot::Sender<Option<VehicleSnapshot>>,
    },
    /// Commit every change made, snapshot, and end.
    Release {
        reply: oneshot::Sender<Option<VehicleSnapshot>>,
    },
    Reconfigure(Box<Reconfiguration>),
    Delete {
        reply: oneshot::Sender<Result<(), CommitError>>,
    },
    /// The flight recorder's points after a vehicle time.
    Recent(Box<RecentPoints>),
    /// A frame processed in the stream's task left changes in the empty outbox.
    Outbox,
    /// Whether the vehicle is expected to work: a retired one raises no stale alarm (and
    /// clears one it has), and one back in service starts its detector afresh from its
    /// registration, friction baseline and all.
    Service(ServiceState),
}

/// A frame's samples, and who waits for them.
#[derive(Debug)]
pub(super) struct Batch {
    pub(super) samples: Vec<Sample>,
    pub(super) from: Source,
}

/// A new configuration and the detector it builds.
#[derive(Debug)]
pub(super) struct Reconfiguration {
    pub(super) config: VehicleConfig,
    pub(super) detector: Detector,
    pub(super) reply: oneshot::Sender<()>,
}

/// The flight recorder's points after vehicle time `since`.
#[derive(Debug)]
pub(super) struct RecentPoints {
    pub(super) since: f64,
    pub(super) reply: oneshot::Sender<Vec<TracePoint>>,
}

/// Where a batch of samples comes from.
#[derive(Debug)]
pub(super) enum Source {
    /// The vehicle, waiting for its ack.
    Vehicle {
        /// Items of the frame that did not parse as samples: refused, and counted here.
        unparsed: u32,
        reply: oneshot::Sender<Result<Ack, Refused>>,
    },
    /// The cluster's stream message `seq`: nobody waits (the stream acked the vehicle
    /// already), and a message at or before the last one applied is skipped.
    Stream { seq: u64 },
}

/// A vehicle's watch as bytes: its detector and where it stands in the cluster's stream, what
/// a node that takes its partition over restores ([`Detector::restore`]).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct VehicleSnapshot {
    /// The registration the detector was built for.
    pub generation: u64,
    /// The stream sequence of the last message the detector has taken in.
    pub applied: u64,
    /// Samples accepted since the vehicle was (re)registered.
    pub samples_processed: u64,
    /// Samples refused since the vehicle was (re)registered.
    pub samples_rejected: u64,
    /// [`Detector::snapshot`].
    pub detector: Vec<u8>,
}

/// The actor's state, which its task and, for a frame that finds the actor idle, the
/// vehicle's stream take in turn. A tokio lock: the actor holds it across the awaits of a
/// release or a delete.
pub(super) struct Shared(tokio::sync::Mutex<Actor>);

impl std::fmt::Debug for Shared {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Shared(..)")
    }
}

impl Shared {
    pub(super) fn new(actor: Actor) -> Arc<Self> {
        Arc::new(Self(tokio::sync::Mutex::new(actor)))
    }

    /// A frame processed in the caller's task, when the actor is idle: nothing in its mailbox
    /// `tx` (the frame would pass it), its state not taken, not ended, and room in its outbox.
    /// `None`: send it as a message.
    pub(super) fn try_process(
        &self,
        tx: &mpsc::Sender<Message>,
        samples: &[Sample],
        unparsed: usize,
    ) -> Option<Result<Ack, Refused>> {
        if tx.capacity() < tx.max_capacity() {
            return None;
        }
        let mut a = self.0.try_lock().ok()?;
        if a.ended || a.outbox.len() >= OUTBOX_LIMIT {
            return None;
        }
        let had_changes = !a.outbox.is_empty();
        let answer = a.process(samples, unparsed, None);
        if !had_changes && !a.outbox.is_empty() {
            // The actor waits for messages, not for its outbox. A full mailbox needs no
            // word: the actor comes round to the outbox after its messages.
            let _ = tx.try_send(Message::Outbox);
        }
        Some(answer)
    }
}

pub(super) struct Actor {
    /// Set under the lock when the actor has ended (released, deleted, shut down): a frame
    /// then goes to the mailbox, which refuses it, instead of being processed here.
    ended: bool,
    id: String,
    generation: u64,
    /// The stream sequence of the last message taken in (0: none, or not in a cluster).
    applied: u64,
    /// The detector, or why the configuration cannot build one (out of service).
    detector: Result<Detector, ConfigProblem>,
    status: Arc<Mutex<VehicleStatus>>,
    ctx: ActorContext,
    outbox: VecDeque<Change>,
    recorder: Recorder,
    last_seen: Instant,
    stale: bool,
    /// The registration's digest ([`saver::digest`]), which its saved detectors carry.
    digest: String,
    /// When the detector was last handed to the saver.
    saved_at: Instant,
    /// When its friction was last recorded; none before the first samples.
    friction_at: Option<Instant>,
}

/// The changes one step of `det` stands for, in order: its events (a raise keeps the
/// recorder's trace, and carries its fault's size so far and the isolation's confidence), then
/// the sizes its review revised.
fn changes_of(
    vehicle: &str,
    det: &Detector,
    step: &Step,
    t: f64,
    recorder: &mut Recorder,
    mut out: impl FnMut(Change),
) {
    for e in step.events(t).iter() {
        out(change_for(vehicle, det, &e, recorder));
    }
    if step.resized() {
        for (kind, magnitude) in det.resized() {
            out(Change::Resize {
                vehicle: vehicle.to_string(),
                kind,
                magnitude,
            });
        }
    }
}

fn change_for(vehicle: &str, det: &Detector, e: &AlarmEvent, recorder: &mut Recorder) -> Change {
    match e.transition {
        Transition::Raised => Change::Raise {
            vehicle: vehicle.to_string(),
            kind: e.kind,
            t: Some(e.t),
            residuals: Some(e.residuals),
            thresholds: Some(e.thresholds),
            assessment: Assessment {
                magnitude: e.kind.actuator().and_then(|j| det.alarm_size(j)),
                confidence: e.confidence(),
            },
            trace: Some(Box::new(recorder.raised(e.kind, e.t))),
        },
        Transition::Cleared => Change::Clear {
            vehicle: vehicle.to_string(),
            kind: e.kind,
            t: Some(e.t),
        },
    }
}

impl Actor {
    pub(super) fn new(
        id: String,
        generation: u64,
        detector: Result<Detector, ConfigProblem>,
        applied: u64,
        status: Arc<Mutex<VehicleStatus>>,
        ctx: ActorContext,
    ) -> Self {
        let digest = saver::digest(&status.lock().unwrap_or_else(|e| e.into_inner()).config);
        Self {
            ended: false,
            id,
            generation,
            applied,
            detector,
            status,
            ctx,
            outbox: VecDeque::new(),
            recorder: Recorder::default(),
            last_seen: Instant::now(),
            stale: false,
            digest,
            saved_at: Instant::now(),
            friction_at: None,
        }
    }

    fn status(&self) -> std::sync::MutexGuard<'_, VehicleStatus> {
        self.status.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The actor's life, over its state shared with the stream ([`Shared::try_process`]). Not an
    /// `async fn`: one of those keeps its arguments twice in its state.
    #[allow(clippy::manual_async_fn)]
    pub(super) fn run(
        shared: Arc<Shared>,
        mut rx: mpsc::Receiver<Message>,
    ) -> impl Future<Output = ()> + Send {
        async move {
            // Made once, not once a message: before, every frame made a cancellation future,
            // cloned the alarm log's sender and put a timer in the wheel. The stale timer is
            // moved on only when it fires before `last_seen + stale_after`.
            let (cancel, alarms, stale_after, last_seen) = {
                let a = shared.0.lock().await;
                let c = &a.ctx;
                (
                    c.cancel.clone(),
                    c.alarms.clone(),
                    c.stale_after,
                    a.last_seen,
                )
            };
            let cancelled = cancel.cancelled_owned();
            tokio::pin!(cancelled);
            let mut cancelled = PollOnWake::new(cancelled);
            let stale_timer = tokio::time::sleep_until(last_seen + stale_after);
            tokio::pin!(stale_timer);
            loop {
                let (watching, waiting, taking) = {
                    let a = shared.0.lock().await;
                    let waiting = a.outbox.len();
                    (
                        !a.stale
                            && a.detector.is_ok()
                            && a.status().service != ServiceState::Retired,
                        waiting > 0,
                        waiting < OUTBOX_LIMIT,
                    )
                };
                tokio::select! {
                    biased;
                    () = &mut cancelled => break,
                    permit = alarms.reserve(), if waiting => {
                        let mut a = shared.0.lock().await;
                        match permit {
                            Ok(p) => {
                                if let Some(c) = a.outbox.pop_front() {
                                    p.send(Request::change(c));
                                }
                            }
                            // The alarm log is gone: only at the very end of a shutdown.
                            Err(_) => a.outbox.clear(),
                        }
                    },
                    msg = rx.recv(), if taking => match msg {
                        Some(m) => {
                            let mut a = shared.0.lock().await;
                            if a.handle(m).await.is_break() {
                                a.ended = true;
                                return;
                            }
                        }
                        None => break,
                    },
                    () = &mut stale_timer, if watching => {
                        let mut a = shared.0.lock().await;
                        let stale_at = a.last_seen + stale_after;
                        if deadline::passed_or_rearm(stale_timer.as_mut(), stale_at) {
                            a.go_stale();
                        }
                    }
                }
            }
            // Shutdown (or the last handle dropped): no more frames in the stream's task;
            // finish what is queued, then hand every pending change to the alarm log, which
            // commits them before it ends, and the detector to the saver.
            let mut a = shared.0.lock().await;
            a.ended = true;
            rx.close();
            while let Some(m) = rx.recv().await {
                if a.handle(m).await.is_break() {
                    return;
                }
            }
            Box::pin(a.flush()).await;
            if let (Some(saver), Some(saved)) = (a.ctx.saver.clone(), a.saved()) {
                saver.hand(saved).await;
            }
        }
    }

    /// Hands every pending change to the alarm log, waiting for room.
    async fn flush(&mut self) {
        while let Some(c) = self.outbox.pop_front() {
            if self.ctx.alarms.send(Request::change(c)).await.is_err() {
                return;
            }
        }
    }

    /// [`Self::flush`], then waits until the last change is committed: the log commits in
    /// order, so everything before it is too.
    async fn flush_committed(&mut self) {
        let Some(last) = self.outbox.pop_back() else {
            return;
        };
        self.flush().await;
        let (req, done) = Request::with_reply(last);
        if self.ctx.alarms.send(req).await.is_ok() {
            let _ = done.await;
        }
    }

    /// The detector as the saver keeps it, if it has one.
    fn saved(&self) -> Option<SavedDetector> {
        let s = self.snapshot()?;
        Some(SavedDetector {
            vehicle: self.id.clone(),
            digest: self.digest.clone(),
            saved_at_ms: saver::now_ms(),
            samples_processed: s.samples_processed as i64,
            samples_rejected: s.samples_rejected as i64,
            state: s.detector,
        })
    }

    /// Hands the detector to the saver, and records its friction, each if its interval has
    /// passed since the last time.
    fn offer_to_saver(&mut self, now: Instant) {
        let Some(saver) = &self.ctx.saver else {
            return;
        };
        let schedule = saver.schedule;
        if let Some(every) = schedule.snapshot_every
            && now.saturating_duration_since(self.saved_at) >= every
        {
            self.saved_at = now;
            if let Some(saved) = self.saved() {
                saver.offer(saved);
            }
        }
        let due = self
            .friction_at
            .is_none_or(|at| now.saturating_duration_since(at) >= schedule.friction_every);
        if let (true, Ok(det)) = (due, &self.detector) {
            self.friction_at = Some(now);
            let f = det.friction_status();
            saver.record(FrictionPoint {
                vehicle: self.id.clone(),
                at: AtText(saver::now_ms()),
                t: det.last_time(),
                estimate: f.estimate,
                std_error: f.std_error,
                nominal: f.nominal,
                source: f.source,
                excitation: f.excitation,
            });
        }
    }

    fn snapshot(&self) -> Option<VehicleSnapshot> {
        let det = self.detector.as_ref().ok()?;
        let detector = match det.snapshot() {
            Ok(bytes) => bytes,
            Err(e) => {
                tracing::error!("vehicle {}: its detector does not snapshot: {e}", self.id);
                return None;
            }
        };
        let s = self.status();
        Some(VehicleSnapshot {
            generation: self.generation,
            applied: self.applied,
            samples_processed: s.samples_processed,
            samples_rejected: s.samples_rejected,
            detector,
        })
    }

    async fn handle(&mut self, m: Message) -> std::ops::ControlFlow<()> {
        match m {
            Message::Samples(batch) => match batch.from {
                Source::Vehicle { unparsed, reply } => {
                    let _ = reply.send(self.process(&batch.samples, unparsed as usize, None));
                }
                Source::Stream { seq } if seq <= self.applied => {}
                Source::Stream { seq } => {
                    let _ = self.process(&batch.samples, 0, Some(seq));
                }
            },
            Message::Snapshot { reply } => {
                let _ = reply.send(self.snapshot());
            }
            // The rare ends are boxed: inline, their futures would be room in every
            // vehicle's task for its whole life.
            Message::Release { reply } => {
                Box::pin(self.flush_committed()).await;
                let _ = reply.send(self.snapshot());
                return std::ops::ControlFlow::Break(());
            }
            Message::Reconfigure(change) => {
                let Reconfiguration {
                    config,
                    detector,
                    reply,
                } = *change;
                self.replace_detector(config, detector);
                let _ = reply.send(());
            }
            Message::Service(state) => self.serve_as(state),
            Message::Recent(ask) => {
                let _ = ask.reply.send(self.recorder.since(ask.since));
            }
            // The loop comes round and drains the outbox.
            Message::Outbox => {}
            Message::Delete { reply } => {
                let _ = reply.send(Box::pin(self.delete()).await);
                return std::ops::ControlFlow::Break(());
            }
        }
        std::ops::ControlFlow::Continue(())
    }

    /// Hands the pending changes over, then clears the vehicle's alarms and waits for the
    /// commit.
    async fn delete(&mut self) -> Result<(), CommitError> {
        self.flush().await;
        let (req, done) = Request::with_reply(Change::ClearAll {
            vehicle: self.id.clone(),
        });
        match self.ctx.alarms.send(req).await {
            Ok(()) => done
                .await
                .unwrap_or(Err(CommitError::Unavailable))
                .map(|_| ()),
            Err(_) => Err(CommitError::Unavailable),
        }
    }

    fn process(
        &mut self,
        samples: &[Sample],
        unparsed: usize,
        origin: Option<u64>,
    ) -> Result<Ack, Refused> {
        let det = match &mut self.detector {
            Ok(d) => d,
            Err(reason) => {
                return Err(Refused::OutOfService {
                    id: self.id.clone(),
                    reason: reason.clone(),
                });
            }
        };
        let metrics = &self.ctx.metrics;
        let mut ack = Ack::default();
        let mut events = 0u32;
        let start = std::time::Instant::now();
        for (index, s) in samples.iter().enumerate() {
            match det.push(s) {
                Ok(step) => {
                    ack.accepted += 1;
                    if let Some(r) = step.restart() {
                        note_restart(metrics, &self.id, r, s.t);
                    }
                    if self.recorder.due(s.t) {
                        let point = TracePoint {
                            t: s.t,
                            residuals: step.residuals.map(|r| r as f32),
                            thresholds: det.thresholds().map(|d| d as f32),
                            pose: [s.y[0] as f32, s.y[1] as f32, s.y[2] as f32],
                        };
                        record(&mut self.recorder, &mut self.outbox, &self.id, point);
                    }
                    let (id, outbox) = (&self.id, &mut self.outbox);
                    changes_of(id, det, &step, s.t, &mut self.recorder, |change| {
                        // From the cluster's stream, a detector's change is committed once
                        // at its place, however many owners replay it.
                        outbox.push_back(match origin {
                            Some(seq) => {
                                let index = events;
                                events += 1;
                                Change::Sequenced {
                                    vehicle: id.clone(),
                                    origin: StreamPosition { seq, index },
                                    change: Box::new(change),
                                }
                            }
                            None => change,
                        });
                    });
                }
                Err(e) => ack.rejected.push(Rejection::of(index, s, e)),
            }
        }
        // One clock reading for the frame's timing and for when it was seen.
        let end = std::time::Instant::now();
        let spent = end.saturating_duration_since(start).as_nanos() as u64;
        metrics.observe_samples_ns(spent, samples.len() as u64);
        metrics.samples_accepted.inc_by(ack.accepted as u64);
        ack.rejected_count = ack.rejected.len();
        let refused = (ack.rejected_count + unparsed) as u64;
        metrics.samples_rejected.inc_by(refused);
        ack.last_t = det.last_time();
        if let Some(seq) = origin {
            self.applied = seq;
        }
        self.last_seen = Instant::from_std(end);
        let recovered = self.stale && ack.accepted > 0;
        if recovered {
            self.stale = false;
            self.outbox.push_back(Change::Clear {
                vehicle: self.id.clone(),
                kind: AlarmKind::Stale,
                t: det.last_time(),
            });
        }
        let mut s = self.status.lock().unwrap_or_else(|e| e.into_inner());
        s.samples_processed += ack.accepted as u64;
        s.samples_rejected += refused;
        s.last_seen_at = Some(std::time::SystemTime::now());
        s.observe(det, self.stale);
        drop(s);
        self.offer_to_saver(Instant::from_std(end));
        Ok(ack)
    }

    /// A new configuration's detector, from its first sample on.
    fn replace_detector(&mut self, config: VehicleConfig, detector: Detector) {
        let (created_at, service) = {
            let s = self.status();
            (s.created_at.clone(), s.service)
        };
        let mut fresh = VehicleStatus::new(&self.id, config, created_at, Ok(&detector));
        fresh.service = service;
        if self.stale {
            fresh.set_state(VehicleState::Stale);
        }
        *self.status() = fresh;
        self.detector = Ok(detector);
    }

    fn serve_as(&mut self, state: ServiceState) {
        let was = std::mem::replace(&mut self.status().service, state);
        if was == state {
            return;
        }
        if state == ServiceState::Retired && self.stale {
            self.stale = false;
            let t = self.status().last_t;
            self.outbox.push_back(Change::Clear {
                vehicle: self.id.clone(),
                kind: AlarmKind::Stale,
                t,
            });
            if let Ok(det) = &self.detector {
                self.status().observe(det, false);
            }
        }
        if state == ServiceState::InService {
            let config = self.status().config.clone();
            match config.detector() {
                Ok(d) => self.replace_detector(config, d),
                Err(e) => tracing::warn!("{}: back in service, no detector: {e}", self.id),
            }
        }
    }

    fn go_stale(&mut self) {
        self.stale = true;
        let t = self.status().last_t;
        self.status().set_state(VehicleState::Stale);
        self.outbox.push_back(Change::Raise {
            vehicle: self.id.clone(),
            kind: AlarmKind::Stale,
            t,
            residuals: None,
            thresholds: None,
            assessment: Assessment::default(),
            trace: None,
        });
    }
}
/// A restarted bank, counted and logged (rare: a state no longer finite, a clock jump).
#[cold]
fn note_restart(metrics: &Metrics, id: &str, restart: Restart, t: f64) {
    match restart {
        Restart::Healed => {
            metrics.detector_resets.inc();
            tracing::warn!(
                "vehicle {id}: detector_reset at t = {t}: its state was not finite; the bank restarted unarmed"
            );
        }
        Restart::ClockReset => {
            metrics.clock_resets.inc();
            tracing::info!("vehicle {id}: its clock jumped to t = {t}; the bank restarted unarmed");
        }
        _ => {}
    }
}

/// A point of the flight recorder; each alarm's trace it completes goes to the outbox.
fn record(recorder: &mut Recorder, outbox: &mut VecDeque<Change>, id: &str, point: TracePoint) {
    for done in recorder.push(point) {
        outbox.push_back(Change::Trace {
            vehicle: id.to_string(),
            kind: done.kind,
            trace: Box::new(done.trace),
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn actor() -> Actor {
        let (alarms, _log) = mpsc::channel(1);
        let ctx = ActorContext {
            alarms,
            metrics: Default::default(),
            tasks: Default::default(),
            cancel: Default::default(),
            stale_after: std::time::Duration::from_secs(1),
            queue: 4,
            node: None,
            saver: None,
        };
        let config = VehicleConfig::default();
        let det = config.detector().unwrap();
        let status = VehicleStatus::new("v", config, String::new(), Ok(&det));
        Actor::new("v".into(), 0, Ok(det), 0, Arc::new(Mutex::new(status)), ctx)
    }

    /// Every vehicle pays for its actor's task: it holds the shared state by its pointer,
    /// and no room for the rare ends (release, delete, shutdown), which are boxed.
    #[test]
    fn the_actor_task_holds_its_state_by_pointer() {
        let shared = Shared::new(actor());
        let (_tx, rx) = mpsc::channel(4);
        let task = Actor::run(shared, rx);
        let task_size = size_of_val(&task);
        assert!(task_size < 1024, "the actor's task is {task_size} bytes");
    }

    fn sample(t: f64) -> Sample {
        Sample {
            t,
            y: [0.0; 4],
            tau: [0.0; 4],
        }
    }

    /// An idle actor's frame is answered in the caller's task; with a message queued first,
    /// or the state taken, or the actor ended, it goes to the mailbox behind them.
    #[tokio::test]
    async fn a_frame_is_processed_in_place_only_when_the_actor_is_idle() {
        let shared = Shared::new(actor());
        let (tx, mut rx) = mpsc::channel(4);
        let ack = shared.try_process(&tx, &[sample(0.0), sample(0.01)], 0);
        let ack = ack.expect("processed in place").expect("accepted");
        assert_eq!((ack.accepted, ack.last_t), (2, Some(0.01)));
        assert!(
            rx.try_recv().is_err(),
            "no word to the actor without changes"
        );

        tx.try_send(Message::Outbox).unwrap();
        assert!(
            shared.try_process(&tx, &[sample(0.02)], 0).is_none(),
            "after the queued"
        );
        rx.try_recv().unwrap();

        let taken = shared.0.try_lock().unwrap();
        assert!(
            shared.try_process(&tx, &[sample(0.02)], 0).is_none(),
            "while taken"
        );
        drop(taken);

        shared.0.try_lock().unwrap().ended = true;
        assert!(
            shared.try_process(&tx, &[sample(0.02)], 0).is_none(),
            "once ended"
        );
    }

    #[test]
    fn a_mailbox_slot_is_sixteen_bytes() {
        assert!(size_of::<Message>() <= 16, "{}", size_of::<Message>());
    }
}
