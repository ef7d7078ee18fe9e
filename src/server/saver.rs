//! A single node's detectors kept across restarts: each actor hands its detector's snapshot
//! ([`crate::detector::Detector::snapshot`]) to the saver every few seconds and once more as it
//! ends at shutdown; the saver writes the latest of each vehicle in one transaction a second,
//! and [`Server::open`](super::Server::open) restores them. A cluster keeps its snapshots in
//! NATS instead (`cluster::partition`).
//!
//! The saver is not the alarm log: a slow snapshot write never holds back an alarm, and a
//! full queue drops a periodic snapshot (the next one follows) rather than stall an actor.

use super::store::{SavedDetector, Store};
use crate::wire::VehicleConfig;
use sha2::{Digest, Sha256};
use std::collections::HashMap;
use std::time::Duration;
use tokio::sync::mpsc;

/// How many snapshots may wait for the saver.
const QUEUE: usize = 4096;

/// How often the saver writes what it was handed.
const WRITE_EVERY: Duration = Duration::from_secs(1);

/// Where actors hand their snapshots, and how often.
#[derive(Debug, Clone)]
pub struct Saver {
    tx: mpsc::Sender<SavedDetector>,
    /// How often each actor hands one over while it takes samples.
    pub every: Duration,
}

impl Saver {
    /// A saver writing to `store`, handed a snapshot by each actor `every` so often, and the
    /// task that writes them: it ends once every [`Saver`] is dropped and the last are written.
    pub fn new(
        store: Store,
        every: Duration,
    ) -> (Self, impl Future<Output = ()> + Send + 'static) {
        let (tx, rx) = mpsc::channel(QUEUE);
        (Self { tx, every }, run(store, rx))
    }

    /// Hands a periodic snapshot over, unless the queue is full.
    pub fn offer(&self, saved: SavedDetector) {
        let _ = self.tx.try_send(saved);
    }

    /// Hands the last snapshot of an actor over, waiting for room.
    pub async fn hand(&self, saved: SavedDetector) {
        let _ = self.tx.send(saved).await;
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

async fn run(store: Store, mut rx: mpsc::Receiver<SavedDetector>) {
    let mut latest: HashMap<String, SavedDetector> = HashMap::new();
    let mut tick = tokio::time::interval(WRITE_EVERY);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tokio::select! {
            saved = rx.recv() => match saved {
                Some(s) => {
                    latest.insert(s.vehicle.clone(), s);
                }
                None => break,
            },
            _ = tick.tick() => write(&store, &mut latest).await,
        }
    }
    write(&store, &mut latest).await;
}

async fn write(store: &Store, latest: &mut HashMap<String, SavedDetector>) {
    if latest.is_empty() {
        return;
    }
    let batch: Vec<SavedDetector> = latest.drain().map(|(_, s)| s).collect();
    if let Err(e) = store.save_detectors(&batch).await {
        // The next snapshots replace these; a restart meanwhile restores older ones.
        tracing::warn!("{} detector snapshot(s) not saved: {e}", batch.len());
    }
}
