//! What each detector leaves in the database besides alarms:
//! - on a single node, its snapshot ([`crate::detector::Detector::snapshot`]), handed over by
//!   its actor every few seconds and once more as it ends at shutdown, so that
//!   [`Server::open`](super::Server::open) restores it (a cluster keeps its snapshots in NATS,
//!   `cluster::partition`);
//! - its friction, once a minute of streaming, for the friction history, which the saver
//!   expires after the retention period.
//!
//! The saver writes the latest snapshot of each vehicle and the friction points in one
//! transaction each a second. It is not the alarm log: a slow write never holds back an alarm,
//! and a full queue drops what is offered (the next one follows) rather than stall an actor.

use super::store::{FrictionPoint, SavedDetector, Store};
use crate::wire::VehicleConfig;
use sha2::{Digest, Sha256};
use std::collections::HashMap;
use std::time::Duration;
use tokio::sync::mpsc;

/// How many snapshots may wait for the saver.
const QUEUE: usize = 4096;

/// How often the saver writes what it was handed.
const WRITE_EVERY: Duration = Duration::from_secs(1);

/// How often the saver expires the friction history.
const EXPIRE_EVERY: Duration = Duration::from_secs(3600);

/// What the saver does, and how often.
#[derive(Debug, Clone, Copy)]
pub struct Schedule {
    /// How often each actor hands its snapshot over while it takes samples; none in a
    /// cluster.
    pub snapshot_every: Option<Duration>,
    /// How often each actor records its friction while it takes samples.
    pub friction_every: Duration,
    /// How long the friction history is kept.
    pub friction_retention: Duration,
}

/// One thing handed to the saver.
#[derive(Debug)]
enum Saved {
    Detector(SavedDetector),
    Friction(FrictionPoint),
}

/// Where actors hand their snapshots and friction points, and how often.
#[derive(Debug, Clone)]
pub struct Saver {
    tx: mpsc::Sender<Saved>,
    /// What to hand over, and how often.
    pub schedule: Schedule,
}

impl Saver {
    /// A saver writing to `store` on `schedule`, and the task that writes: it ends once every
    /// [`Saver`] is dropped and the last are written.
    pub fn new(
        store: Store,
        schedule: Schedule,
    ) -> (Self, impl Future<Output = ()> + Send + 'static) {
        let (tx, rx) = mpsc::channel(QUEUE);
        (
            Self { tx, schedule },
            run(store, rx, schedule.friction_retention),
        )
    }

    /// Hands a periodic snapshot over, unless the queue is full.
    pub fn offer(&self, saved: SavedDetector) {
        let _ = self.tx.try_send(Saved::Detector(saved));
    }

    /// Hands the last snapshot of an actor over, waiting for room.
    pub async fn hand(&self, saved: SavedDetector) {
        let _ = self.tx.send(Saved::Detector(saved)).await;
    }

    /// Hands a friction point over, unless the queue is full.
    pub fn record(&self, point: FrictionPoint) {
        let _ = self.tx.try_send(Saved::Friction(point));
    }
}

/// SHA-256 of a registration's configuration, hex: a snapshot is restored only into the
/// registration it was taken under.
pub fn digest(config: &VehicleConfig) -> String {
    let text = serde_json::to_vec(config).unwrap_or_default();
    hex::encode(Sha256::digest(&text))
}

/// Milliseconds since the Unix epoch, now.
pub fn now_ms() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as i64)
}

async fn run(store: Store, mut rx: mpsc::Receiver<Saved>, retention: Duration) {
    let mut latest: HashMap<String, SavedDetector> = HashMap::new();
    let mut points: Vec<FrictionPoint> = Vec::new();
    let mut tick = tokio::time::interval(WRITE_EVERY);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    // The first tick is at once: the history is expired at start, then once an hour.
    let mut expiry = tokio::time::interval(EXPIRE_EVERY);
    expiry.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tokio::select! {
            saved = rx.recv() => match saved {
                Some(Saved::Detector(s)) => {
                    latest.insert(s.vehicle.clone(), s);
                }
                Some(Saved::Friction(p)) => points.push(p),
                None => break,
            },
            _ = tick.tick() => write(&store, &mut latest, &mut points).await,
            _ = expiry.tick() => expire(&store, retention).await,
        }
    }
    write(&store, &mut latest, &mut points).await;
}

async fn write(
    store: &Store,
    latest: &mut HashMap<String, SavedDetector>,
    points: &mut Vec<FrictionPoint>,
) {
    if !latest.is_empty() {
        let batch: Vec<SavedDetector> = latest.drain().map(|(_, s)| s).collect();
        if let Err(e) = store.save_detectors(&batch).await {
            // The next snapshots replace these; a restart meanwhile restores older ones.
            tracing::warn!("{} detector snapshot(s) not saved: {e}", batch.len());
        }
    }
    if !points.is_empty() {
        if let Err(e) = store.add_friction(points).await {
            tracing::warn!("{} friction point(s) not saved: {e}", points.len());
        }
        points.clear();
    }
}

async fn expire(store: &Store, retention: Duration) {
    let before = now_ms().saturating_sub(retention.as_millis().min(i64::MAX as u128) as i64);
    match store.expire_friction(before).await {
        Ok(0) => {}
        Ok(n) => tracing::info!("{n} friction point(s) past the retention deleted"),
        Err(e) => tracing::warn!("the friction history could not be expired: {e}"),
    }
}
