//! The registry across nodes. PostgreSQL keeps the vehicles; the registry bucket tells every
//! node of each registration, change and deletion, as it happens. A vehicle is an actor on
//! the node that owns its partition and a mirror everywhere else, showing the status its owner
//! last published to the statuses bucket.

use super::names::{id_of_key, key};
use super::{Cluster, NodeContext, PublishError};
use crate::server::registry::{Fleet, VehicleHandle};
use crate::server::store::VehicleRow;
use crate::server::vehicle::{ActorSeed, Registration, VehicleStatus};
use async_nats::jetstream::kv;
use futures_util::StreamExt;
use std::sync::Arc;

impl Cluster {
    /// Copies the stored vehicles into the registry bucket where it lacks them: a first start,
    /// or registrations written while NATS was unreachable.
    pub(super) async fn sync_registry(&self, ctx: &NodeContext) -> Result<(), String> {
        let rows = ctx.store.vehicles().await.map_err(|e| e.to_string())?;
        for row in rows {
            let body = serde_json::to_vec(&row).map_err(|e| e.to_string())?;
            match self.vehicles.create(key(&row.id), body.into()).await {
                Ok(_) => {}
                Err(e) if e.kind() == kv::CreateErrorKind::AlreadyExists => {}
                Err(e) => return Err(e.to_string()),
            }
        }
        Ok(())
    }

    /// Applies every registration and status the buckets hold now.
    pub(super) async fn load_registry(&self, fleet: &Fleet) -> Result<(), String> {
        for k in super::keys_of(&self.vehicles).await? {
            if let Some(e) = self.vehicles.entry(&k).await.map_err(|e| e.to_string())? {
                self.apply_entry(fleet, e).await;
            }
            let status = self.statuses.get(&k).await.map_err(|e| e.to_string())?;
            if let (Some(h), Some(b)) = (fleet.get(&id_of_key(&k)), status)
                && let Ok(status) = serde_json::from_slice::<VehicleStatus>(&b)
            {
                h.mirror_status(status);
            }
        }
        Ok(())
    }

    /// Publishes a registration PostgreSQL already holds, and applies it on this node at once:
    /// the vehicle may connect here as soon as it has its answer.
    pub async fn register(
        &self,
        fleet: &Fleet,
        row: &VehicleRow,
    ) -> Result<Arc<VehicleHandle>, PublishError> {
        let body = serde_json::to_vec(row).map_err(|e| PublishError::Nats(e.to_string()))?;
        let generation = self
            .vehicles
            .put(key(&row.id), body.into())
            .await
            .map_err(|e| PublishError::Nats(e.to_string()))?;
        Ok(self
            .apply_registration(fleet, row.clone(), generation)
            .await)
    }

    /// Publishes a deletion PostgreSQL already holds, and applies it on this node.
    pub async fn unregister(&self, fleet: &Fleet, id: &str) -> Result<(), PublishError> {
        self.vehicles
            .delete(key(id))
            .await
            .map_err(|e| PublishError::Nats(e.to_string()))?;
        self.apply_removal(fleet, id).await;
        Ok(())
    }

    pub(super) async fn follow_registry(self: Arc<Self>, ctx: NodeContext, mut watch: kv::Watch) {
        loop {
            let entry = tokio::select! {
                _ = ctx.cancel.cancelled() => break,
                e = watch.next() => e,
            };
            match entry {
                Some(Ok(e)) => self.apply_entry(&ctx.fleet, e).await,
                Some(Err(e)) => tracing::warn!("cluster: the registry watch failed: {e}"),
                None => break,
            }
        }
    }

    /// Applies one registry entry: the bucket's newest word on a vehicle.
    pub(super) async fn apply_entry(&self, fleet: &Fleet, e: kv::Entry) {
        let id = id_of_key(&e.key);
        match e.operation {
            kv::Operation::Put => match serde_json::from_slice::<VehicleRow>(&e.value) {
                Ok(row) => {
                    self.apply_registration(fleet, row, e.revision).await;
                }
                Err(err) => tracing::error!("cluster: registry entry {id:?} does not parse: {err}"),
            },
            kv::Operation::Delete | kv::Operation::Purge => self.apply_removal(fleet, &id).await,
        }
    }

    /// A registration at `generation`: a new vehicle, or a new configuration (a fresh
    /// detector, as on a single node). An older generation than the one held changes nothing.
    async fn apply_registration(
        &self,
        fleet: &Fleet,
        row: VehicleRow,
        generation: u64,
    ) -> Arc<VehicleHandle> {
        let owned = self.owned.lock().await;
        let held = fleet.get(&row.id);
        if let Some(h) = &held
            && h.generation >= generation
        {
            return h.clone();
        }
        let (reg, detector) = Registration::of_row(row, generation);
        if let Some(old) = held
            && old.is_local()
        {
            // The old detector's changes are committed before the new one starts.
            let _ = old.release().await;
        }
        if owned.contains(&self.partition_of(&reg.id)) {
            fleet.spawn(reg, detector, ActorSeed::default())
        } else {
            let status = VehicleStatus::new(
                &reg.id,
                reg.config.clone(),
                reg.created_at.clone(),
                detector.as_ref(),
            );
            fleet.mirror(&reg, status)
        }
    }

    /// A deleted vehicle: its owner clears its active alarms, after everything it had queued.
    async fn apply_removal(&self, fleet: &Fleet, id: &str) {
        let _owned = self.owned.lock().await;
        self.forget_cursor(id);
        let Some(h) = fleet.remove(id) else {
            return;
        };
        if h.is_local() {
            if let Err(e) = h.delete().await {
                tracing::error!(
                    "cluster: vehicle {id:?} deleted, but clearing its alarms failed: {e}"
                );
            }
            let _ = self.snapshots.delete(key(id)).await;
            let _ = self.statuses.delete(key(id)).await;
        }
    }

    /// The statuses other nodes' actors publish, onto this node's mirrors.
    pub(super) async fn follow_statuses(self: Arc<Self>, ctx: NodeContext, mut watch: kv::Watch) {
        loop {
            let entry = tokio::select! {
                _ = ctx.cancel.cancelled() => break,
                e = watch.next() => e,
            };
            let e = match entry {
                Some(Ok(e)) => e,
                Some(Err(e)) => {
                    tracing::warn!("cluster: the status watch failed: {e}");
                    continue;
                }
                None => break,
            };
            if e.operation != kv::Operation::Put {
                continue;
            }
            let Some(h) = ctx.fleet.get(&id_of_key(&e.key)) else {
                continue;
            };
            if h.is_local() {
                continue;
            }
            match serde_json::from_slice::<VehicleStatus>(&e.value) {
                Ok(status) => h.mirror_status(status),
                Err(err) => tracing::warn!("cluster: status of {:?} does not parse: {err}", h.id),
            }
        }
    }
}
