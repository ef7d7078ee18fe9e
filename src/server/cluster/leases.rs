//! Who processes which partition. Every node renews its key in the nodes bucket each round
//! (a third of the lease TTL); the bucket forgets a key after one TTL, so the live nodes are
//! its keys. Each partition belongs to the live node that rendezvous hashing prefers. A node
//! takes a partition it prefers by creating its lease key (which fails while another holds
//! it), renews it with the revision it holds (which fails once anyone else wrote it), and
//! releases one another node now prefers by deleting the key, after its last snapshots.
//!
//! The double-owner bound: a node that cannot renew stops processing the partition once a TTL
//! has passed since its last renewal, by its own clock; the bucket forgets the lease after the
//! same TTL since that renewal, by the server's, and only then can another node create it. So
//! two nodes process one partition together for at most one TTL (plus the clocks' drift), and
//! only when the old owner is cut off from NATS but still writes to PostgreSQL. That is safe:
//! both replay the same messages through the same detector state, and the store commits each
//! change once, at its stream position.

use super::names::{partition_key, preferred_owner};
use super::partition::Worker;
use super::{Cluster, NodeContext};
use async_nats::jetstream::kv;
use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::atomic::Ordering::Relaxed;
use tokio::time::Instant;

/// A lease this node holds.
struct Held {
    revision: u64,
    renewed: Instant,
    worker: Worker,
}

impl Cluster {
    /// The live nodes, this one included.
    async fn members(&self) -> Result<Vec<String>, String> {
        let mut nodes = super::keys_of(&self.nodes).await?;
        if !nodes.contains(&self.config.node_id) {
            nodes.push(self.config.node_id.clone());
        }
        nodes.sort();
        Ok(nodes)
    }

    pub(super) async fn hold_leases(self: Arc<Self>, ctx: NodeContext) {
        let round = self.config.lease_ttl / 3;
        let mut held: BTreeMap<u32, Held> = BTreeMap::new();
        let mut first = true;
        loop {
            if !first {
                tokio::select! {
                    _ = self.leaving.cancelled() => break,
                    _ = ctx.cancel.cancelled() => break,
                    _ = tokio::time::sleep(round) => {}
                }
            }
            first = false;
            self.lease_round(&ctx, &mut held).await;
        }
        // Shutdown: hand every partition over now rather than after a TTL.
        for (p, h) in std::mem::take(&mut held) {
            h.worker.stop(true).await;
            let _ = self
                .leases
                .delete_expect_revision(partition_key(p), Some(h.revision))
                .await;
        }
        let _ = self.nodes.delete(&self.config.node_id).await;
        self.metrics.partitions_owned.set(0);
    }

    async fn lease_round(self: &Arc<Self>, ctx: &NodeContext, held: &mut BTreeMap<u32, Held>) {
        let node = self.config.node_id.as_str();
        let ttl = self.config.lease_ttl;
        let round = ttl / 3;
        let alive = self.nodes.put(node, "up".into()).await;
        let members = match (alive, self.members().await) {
            (Ok(_), Ok(m)) => Some(m),
            (Err(e), _) => {
                tracing::warn!("cluster: node {node}: heartbeat failed ({e})");
                None
            }
            (_, Err(e)) => {
                tracing::warn!("cluster: node {node}: reading the members failed ({e})");
                None
            }
        };
        let mut all_held = members.is_some();
        let wants = |p: u32| match &members {
            Some(m) => preferred_owner(p, m) == Some(node),
            // Cut off from NATS: keep what is held until its TTL runs out.
            None => held.contains_key(&p),
        };
        let wanted: Vec<bool> = (0..self.config.partitions).map(wants).collect();
        // Renewals first: a slow release must not let another lease lapse.
        for (&p, h) in held.iter_mut().filter(|(p, _)| wanted[**p as usize]) {
            match self
                .leases
                .update(partition_key(p), node.to_string().into(), h.revision)
                .await
            {
                Ok(r) => {
                    h.revision = r;
                    h.renewed = Instant::now();
                }
                Err(e) if e.kind() == kv::UpdateErrorKind::WrongLastRevision => {
                    tracing::warn!("cluster: node {node} lost partition {p}'s lease");
                    h.renewed = Instant::now() - ttl;
                }
                Err(e) => tracing::warn!("cluster: renewing partition {p}'s lease failed ({e})"),
            }
        }
        let mut leaving = Vec::new();
        for (p, h) in std::mem::take(held) {
            // Lost, or about to expire before the next round: stop processing first.
            if h.renewed.elapsed() + round >= ttl {
                tracing::warn!("cluster: node {node} stops partition {p}: its lease is not held");
                h.worker.stop(false).await;
                all_held = false;
            } else if wanted[p as usize] {
                held.insert(p, h);
            } else {
                leaving.push((p, h));
            }
        }
        for (p, h) in leaving {
            // Another node prefers it now: last snapshots, then the key goes.
            h.worker.stop(true).await;
            if let Err(e) = self
                .leases
                .delete_expect_revision(partition_key(p), Some(h.revision))
                .await
            {
                tracing::warn!("cluster: releasing partition {p}'s lease failed ({e}); it expires");
            }
        }
        for p in 0..self.config.partitions {
            if !wanted[p as usize] || held.contains_key(&p) {
                continue;
            }
            match self
                .leases
                .create(partition_key(p), node.to_string().into())
                .await
            {
                Ok(revision) => {
                    let worker = self.start_partition(ctx, p);
                    let renewed = Instant::now();
                    held.insert(
                        p,
                        Held {
                            revision,
                            renewed,
                            worker,
                        },
                    );
                }
                // Its old owner still holds it: released soon, or expired within a TTL.
                Err(_) => all_held = false,
            }
        }
        let preferred = wanted.iter().filter(|w| **w).count() as u64;
        let m = &self.metrics;
        m.partitions_owned.set(held.len() as i64);
        m.partitions_preferred
            .set(i64::try_from(preferred).unwrap_or(i64::MAX));
        m.leases_held.store(all_held, Relaxed);
    }
}
