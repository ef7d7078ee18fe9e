//! One partition on the node that holds its lease: its vehicles become actors (restored from
//! their snapshots), the partition's subjects are consumed from its cursor on, and every few
//! seconds the vehicles' snapshots and then the cursor are written. When the partition leaves
//! (released to a joining node, or at shutdown), the actors commit what they raised, are
//! snapshotted a last time and become mirrors again.
//!
//! Why a restore is exact: each vehicle's snapshot says which stream message its detector took
//! in last (`applied`), and the partition's cursor is written only after every snapshot it
//! covers; a new owner consumes from the cursor on and each actor skips what it had applied.
//! What the replay raises again is committed at its stream position, which the store has seen
//! ([`crate::server::store::Change::Sequenced`]).

use super::names::{fnv1a, key, partition_key};
use super::{Cluster, GENERATION_HEADER, NodeContext, decode_snapshot, encode_snapshot};
use crate::detector::Detector;
use crate::server::registry::{Fleet, VehicleHandle};
use crate::server::vehicle::{ActorSeed, ConfigProblem, Registration};
use crate::wire;
use async_nats::jetstream::consumer::{DeliverPolicy, pull};
use futures_util::StreamExt;
use std::collections::HashMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering::Relaxed};
use tokio::task::JoinHandle;
use tokio_util::sync::CancellationToken;

/// A running partition.
pub(super) struct Worker {
    stop: CancellationToken,
    /// Whether to write the last snapshots when stopping: not when the lease was lost, since
    /// another node may already be writing its own.
    write_back: Arc<AtomicBool>,
    done: JoinHandle<()>,
}

impl Worker {
    /// Stops the partition and waits until its vehicles are mirrors again.
    pub(super) async fn stop(self, write_back: bool) {
        self.write_back.store(write_back, Relaxed);
        self.stop.cancel();
        let _ = self.done.await;
    }
}

/// What a partition remembers between snapshots.
#[derive(Default)]
struct Written {
    /// Each vehicle's `applied` in its last snapshot written.
    snapshots: HashMap<String, u64>,
    /// A hash of each vehicle's last status published.
    statuses: HashMap<String, u64>,
    /// The cursor last written.
    cursor: u64,
}

impl Cluster {
    /// Takes partition `p` over.
    pub(super) fn start_partition(self: &Arc<Self>, ctx: &NodeContext, p: u32) -> Worker {
        let stop = ctx.cancel.child_token();
        let write_back = Arc::new(AtomicBool::new(true));
        let done = tokio::spawn(self.clone().run_partition(
            ctx.clone(),
            p,
            stop.clone(),
            write_back.clone(),
        ));
        Worker {
            stop,
            write_back,
            done,
        }
    }

    async fn run_partition(
        self: Arc<Self>,
        ctx: NodeContext,
        p: u32,
        stop: CancellationToken,
        write_back: Arc<AtomicBool>,
    ) {
        let fleet = &ctx.fleet;
        let cursor = self.take_over(fleet, p).await;
        let mut written = Written {
            cursor,
            ..Written::default()
        };
        let mut delivered = cursor;
        let mut snapshot_tick = tokio::time::interval(self.config.snapshot_every);
        let mut status_tick = tokio::time::interval(self.config.status_every);
        'consume: while !stop.is_cancelled() {
            let deliver_policy = match delivered {
                0 => DeliverPolicy::All,
                d => DeliverPolicy::ByStartSequence {
                    start_sequence: d + 1,
                },
            };
            let config = pull::OrderedConfig {
                filter_subject: self.names.partition_subjects(p),
                deliver_policy,
                ..Default::default()
            };
            let consumer = self.samples.create_consumer(config).await;
            let messages = match consumer {
                Ok(c) => c.messages().await.map_err(|e| e.to_string()),
                Err(e) => Err(e.to_string()),
            };
            let mut messages = match messages {
                Ok(m) => m,
                Err(e) => {
                    tracing::warn!("cluster: partition {p}: no consumer ({e}); retrying");
                    tokio::select! {
                        _ = stop.cancelled() => break,
                        _ = tokio::time::sleep(std::time::Duration::from_secs(1)) => continue,
                    }
                }
            };
            loop {
                tokio::select! {
                    biased;
                    _ = stop.cancelled() => break 'consume,
                    _ = snapshot_tick.tick() => self.write_snapshots(fleet, p, delivered, &mut written).await,
                    _ = status_tick.tick() => self.publish_statuses(fleet, p, &mut written).await,
                    m = messages.next() => match m {
                        Some(Ok(m)) => {
                            if let Some(seq) = self.route(fleet, p, m).await {
                                delivered = seq;
                            }
                        }
                        Some(Err(e)) => {
                            tracing::warn!("cluster: partition {p}: consuming failed ({e}); resuming after {delivered}");
                            continue 'consume;
                        }
                        None => continue 'consume,
                    },
                }
            }
        }
        self.set_lag(p, 0);
        let write_back = write_back.load(Relaxed);
        self.give_up(fleet, p, delivered, write_back, &mut written)
            .await;
    }

    /// Makes the partition's vehicles actors here; returns the partition's cursor.
    async fn take_over(&self, fleet: &Fleet, p: u32) -> u64 {
        let mut owned = self.owned.lock().await;
        owned.insert(p);
        let cursor = match self.snapshots.get(partition_key(p)).await {
            Ok(Some(b)) => b
                .as_ref()
                .try_into()
                .map(u64::from_le_bytes)
                .unwrap_or_default(),
            Ok(None) => 0,
            Err(e) => {
                // Without the cursor the whole retained stream is replayed: slower, still
                // exact (every actor skips what it applied; the store what it committed).
                tracing::warn!("cluster: partition {p}: its cursor could not be read ({e})");
                0
            }
        };
        for h in self.vehicles_of(fleet, p) {
            if !h.is_local() {
                self.adopt(fleet, &h).await;
            }
        }
        drop(owned);
        self.metrics.handoffs.inc();
        tracing::info!(
            "cluster: node {} took partition {p} (cursor {cursor})",
            self.config.node_id
        );
        cursor
    }

    /// Starts a vehicle's actor here, from its snapshot when there is one of its registration.
    async fn adopt(&self, fleet: &Fleet, h: &VehicleHandle) {
        let (status, had_samples) = h.with_status(|s| {
            (
                (s.config.clone(), s.created_at.clone()),
                s.samples_processed > 0 || s.last_t.is_some(),
            )
        });
        let ((config, created_at), id) = (status, h.id.clone());
        let snapshot = match self.snapshots.get(key(&id)).await {
            Ok(b) => b.and_then(|b| decode_snapshot(&b)),
            Err(e) => {
                tracing::warn!("cluster: the snapshot of {id:?} could not be read ({e})");
                None
            }
        };
        let restored = snapshot
            .filter(|s| s.generation == h.generation)
            .and_then(|s| match Detector::restore(&s.detector) {
                Ok(d) => Some((d, s)),
                Err(e) => {
                    tracing::error!("cluster: the snapshot of {id:?} does not restore: {e}");
                    None
                }
            });
        let (detector, seed) = match restored {
            Some((d, s)) => {
                self.metrics.restored.inc();
                let seed = ActorSeed {
                    applied: s.applied,
                    samples_processed: s.samples_processed,
                    samples_rejected: s.samples_rejected,
                };
                (Ok(d), seed)
            }
            None => {
                if had_samples {
                    self.metrics.cold_starts.inc();
                    tracing::warn!(
                        "cluster: vehicle {id:?} has no snapshot of its registration: its detector starts from cold"
                    );
                }
                let d = config.detector().map_err(ConfigProblem::from);
                (d, ActorSeed::default())
            }
        };
        let reg = Registration {
            id,
            config,
            token_hash: h.token_hash.clone(),
            created_at,
            generation: h.generation,
        };
        fleet.spawn(reg, detector, seed);
    }

    fn vehicles_of(&self, fleet: &Fleet, p: u32) -> Vec<Arc<VehicleHandle>> {
        fleet.filtered(|id| self.partition_of(id) == p)
    }

    /// Hands one stream message to its vehicle's actor; returns its stream sequence.
    async fn route(&self, fleet: &Fleet, p: u32, m: async_nats::jetstream::Message) -> Option<u64> {
        let (seq, pending) = m.info().map(|i| (i.stream_sequence, i.pending)).ok()?;
        self.set_lag(p, pending);
        let id = self.names.vehicle_of_subject(&m.subject)?;
        let generation = m
            .headers
            .as_ref()
            .and_then(|h| h.get(GENERATION_HEADER))
            .and_then(|g| g.as_str().parse::<u64>().ok())
            .unwrap_or(0);
        let mut h = fleet.get(&id);
        if h.as_ref().is_none_or(|h| h.generation < generation) {
            // The registry's word has not reached this node yet: ask it.
            if let Ok(Some(e)) = self.vehicles.entry(key(&id)).await {
                self.apply_entry(fleet, e).await;
            }
            h = fleet.get(&id);
        }
        // Deleted, or sent under an earlier registration: nobody's samples any more.
        let h = h.filter(|h| h.generation == generation)?;
        if !h.is_local() {
            let _owned = self.owned.lock().await;
            self.adopt(fleet, &h).await;
        }
        let h = fleet.get(&id)?;
        let samples = match wire::parse_binary(&m.payload) {
            Ok(parsed) => parsed.samples,
            Err(e) => {
                tracing::error!("cluster: message {seq} of {id:?} is not samples: {e}");
                return Some(seq);
            }
        };
        if h.feed(samples, seq).await.is_err() {
            tracing::warn!("cluster: vehicle {id:?} ended before message {seq}");
        }
        Some(seq)
    }

    /// Writes each vehicle's snapshot that changed, then the cursor they cover.
    async fn write_snapshots(&self, fleet: &Fleet, p: u32, delivered: u64, w: &mut Written) {
        if delivered == w.cursor {
            return;
        }
        // The cursor moves only past what every vehicle's snapshot covers.
        let mut complete = true;
        for h in self.vehicles_of(fleet, p) {
            if !h.is_local() {
                continue;
            }
            complete &= match h.snapshot().await {
                Ok(Some(s)) => self.write_snapshot(&h.id, &s, w).await,
                // Out of service: it takes no samples, so it has nothing to cover.
                Ok(None) => true,
                Err(_) => false,
            };
        }
        if !complete {
            return;
        }
        match self
            .snapshots
            .put(partition_key(p), delivered.to_le_bytes().to_vec().into())
            .await
        {
            Ok(_) => w.cursor = delivered,
            Err(e) => tracing::warn!("cluster: partition {p}: writing its cursor failed ({e})"),
        }
    }

    /// Writes a vehicle's snapshot unless the one written last covers the same message;
    /// whether the bucket holds it.
    async fn write_snapshot(&self, id: &str, s: &super::VehicleSnapshot, w: &mut Written) -> bool {
        if w.snapshots.get(id) == Some(&s.applied) {
            return true;
        }
        let Some(bytes) = encode_snapshot(s) else {
            return false;
        };
        match self.snapshots.put(key(id), bytes.into()).await {
            Ok(_) => {
                self.metrics.snapshots_written.inc();
                w.snapshots.insert(id.to_string(), s.applied);
                true
            }
            Err(e) => {
                tracing::warn!("cluster: writing the snapshot of {id:?} failed ({e})");
                false
            }
        }
    }

    /// Publishes each local vehicle's status that changed, for the other nodes' mirrors.
    async fn publish_statuses(&self, fleet: &Fleet, p: u32, w: &mut Written) {
        for h in self.vehicles_of(fleet, p) {
            if !h.is_local() {
                continue;
            }
            self.publish_status(&h, w).await;
        }
    }

    async fn publish_status(&self, h: &VehicleHandle, w: &mut Written) {
        let Ok(json) = h.with_status(serde_json::to_vec) else {
            return;
        };
        let hash = fnv1a(&json);
        if w.statuses.get(&h.id) == Some(&hash) {
            return;
        }
        match self.statuses.put(key(&h.id), json.into()).await {
            Ok(_) => {
                w.statuses.insert(h.id.clone(), hash);
            }
            Err(e) => tracing::warn!("cluster: publishing the status of {:?} failed ({e})", h.id),
        }
    }

    /// The partition leaves this node: each actor commits what it raised and ends, its last
    /// snapshot and status are written (with `write_back`), and it becomes a mirror.
    async fn give_up(
        &self,
        fleet: &Fleet,
        p: u32,
        delivered: u64,
        write_back: bool,
        w: &mut Written,
    ) {
        let mut owned = self.owned.lock().await;
        owned.remove(&p);
        let mut complete = true;
        for h in self.vehicles_of(fleet, p) {
            if !h.is_local() {
                continue;
            }
            let snapshot = h.release().await;
            if write_back {
                complete &= match &snapshot {
                    Ok(Some(s)) => self.write_snapshot(&h.id, s, w).await,
                    Ok(None) => true,
                    Err(_) => false,
                };
                self.publish_status(&h, w).await;
            }
            let (config, created_at, status) =
                h.with_status(|s| (s.config.clone(), s.created_at.clone(), s.clone()));
            let reg = Registration {
                id: h.id.clone(),
                config,
                token_hash: h.token_hash.clone(),
                created_at,
                generation: h.generation,
            };
            fleet.mirror(&reg, status);
        }
        if write_back && complete && delivered != w.cursor {
            let bytes = delivered.to_le_bytes().to_vec();
            if let Err(e) = self.snapshots.put(partition_key(p), bytes.into()).await {
                tracing::warn!("cluster: partition {p}: writing its cursor failed ({e})");
            }
        }
        drop(owned);
        self.metrics.releases.inc();
        tracing::info!(
            "cluster: node {} left partition {p} (cursor {delivered})",
            self.config.node_id
        );
    }
}
