//! Service states (`PUT /vehicles/{id}/service`): whether each vehicle is expected to work.
//! Kept in the store, held in memory, and read again once a second on every node; each
//! round tells every local actor whose state differs ([`VehicleHandle::serve_as`]), so that a
//! vehicle adopted by another node, or restored at a restart, learns its state too.
//!
//! In maintenance a vehicle's alarms are silenced ([`Services::maintenance`], read by the
//! silences); retired it raises no stale alarm; back in service its detector starts afresh.

use super::access::AuditEntry;
pub use super::records::ServiceRow;
use super::registry::Fleet;
use super::store::{Store, StoreError};
use super::vehicle::ServiceState;
use std::collections::HashMap;
use std::sync::{Arc, RwLock};
use std::time::Duration;
use tokio_util::sync::CancellationToken;

/// Every vehicle's service state that was set, by vehicle.
#[derive(Debug)]
pub struct Services {
    store: Store,
    rows: RwLock<HashMap<String, ServiceRow>>,
}

/// How often the states are read again and the actors told.
pub const RELOAD_EVERY: Duration = Duration::from_secs(1);

impl Services {
    /// The states of the store.
    pub async fn load(store: Store) -> Result<Arc<Self>, StoreError> {
        let s = Arc::new(Services {
            store,
            rows: RwLock::new(HashMap::new()),
        });
        s.reload().await?;
        Ok(s)
    }

    async fn reload(&self) -> Result<(), StoreError> {
        let rows = self.store.services().await?;
        let rows = rows.into_iter().map(|r| (r.vehicle.clone(), r)).collect();
        *self.rows.write().unwrap_or_else(|e| e.into_inner()) = rows;
        Ok(())
    }

    /// A vehicle's state as set (none: in service, never set).
    pub fn of(&self, vehicle: &str) -> Option<ServiceRow> {
        let rows = self.rows.read().unwrap_or_else(|e| e.into_inner());
        rows.get(vehicle).cloned()
    }

    /// Who put `vehicle` in maintenance, if it is in maintenance.
    pub fn maintenance(&self, vehicle: &str) -> Option<ServiceRow> {
        self.of(vehicle)
            .filter(|r| r.state == ServiceState::Maintenance)
    }

    /// Sets a vehicle's state, with its audit entry; false when there is no such vehicle.
    /// The local actor hears of it at once, the others within a second.
    pub async fn set(
        &self,
        fleet: &Fleet,
        row: ServiceRow,
        audit: &AuditEntry,
    ) -> Result<bool, StoreError> {
        if !self.store.set_service(&row, audit).await? {
            return Ok(false);
        }
        self.reload().await?;
        self.tell(fleet).await;
        Ok(true)
    }

    /// Tells every local actor whose state differs from the one set.
    async fn tell(&self, fleet: &Fleet) {
        for h in fleet.all() {
            if !h.is_local() {
                continue;
            }
            let want = self.of(&h.id).map_or(ServiceState::InService, |r| r.state);
            if h.with_status(|s| s.service) != want {
                // Gone: a deletion or a hand-over under way; the next round sees.
                let _ = h.serve_as(want).await;
            }
        }
    }

    /// Reads the states again and tells the actors, once a second until `cancel`.
    pub async fn run(self: Arc<Self>, fleet: Arc<Fleet>, cancel: CancellationToken) {
        super::deadline::every(RELOAD_EVERY, &cancel, || async {
            match self.reload().await {
                Ok(()) => self.tell(&fleet).await,
                Err(e) => tracing::warn!("service states: reloading: {e}"),
            }
        })
        .await;
    }
}
