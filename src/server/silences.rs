//! Silences: while one matches an alarm, the alarm is detected, stored, streamed and shown as
//! ever, and carries `silenced_by`, but no webhook or Alertmanager hears of it. If the
//! silence ends (on time, or early by `DELETE`) while the alarm is still active, the sinks are
//! told then. Held in memory for the sinks and the API, kept in the store, reloaded once a
//! second (so that the nodes of a cluster, sharing the table, agree within a second).

use super::access::AuditEntry;
use super::clock;
pub use super::records::{SilenceRow, VehiclePattern};
use super::service::Services;
use super::store::{Store, StoreError};
use crate::alarm::{Alarm, SilencedBy};
use std::sync::{Arc, RwLock};
use std::time::Duration;
use tokio_util::sync::CancellationToken;

/// The silences not yet over, as the sinks and the API read them.
#[derive(Debug)]
pub struct Silences {
    store: Store,
    /// Vehicles in maintenance are silenced too.
    services: Arc<Services>,
    rows: RwLock<Arc<[SilenceRow]>>,
}

/// How often the silences are read again.
pub const RELOAD_EVERY: Duration = Duration::from_secs(1);

impl Silences {
    /// The silences of the store not yet over; vehicles in maintenance as `services` has
    /// them.
    pub async fn load(store: Store, services: Arc<Services>) -> Result<Arc<Self>, StoreError> {
        let s = Arc::new(Silences {
            store,
            services,
            rows: RwLock::new(Arc::from(Vec::new())),
        });
        s.reload().await?;
        Ok(s)
    }

    fn rows(&self) -> Arc<[SilenceRow]> {
        self.rows.read().unwrap_or_else(|e| e.into_inner()).clone()
    }

    async fn reload(&self) -> Result<(), StoreError> {
        let rows = self.store.silences(clock::now_unix_millis()).await?;
        *self.rows.write().unwrap_or_else(|e| e.into_inner()) = rows.into();
        Ok(())
    }

    /// What holds `alarm`'s notifications at `now_ms`: its vehicle's maintenance, or the
    /// silence in force that covers it (the one that ends last).
    pub fn silencing(&self, alarm: &Alarm, now_ms: i64) -> Option<SilencedBy> {
        if let Some(m) = self.services.maintenance(&alarm.vehicle) {
            return Some(SilencedBy {
                silence: None,
                by: m.set_by,
                ends_at: None,
                maintenance: true,
            });
        }
        self.rows()
            .iter()
            .filter(|s| s.in_force(now_ms) && s.covers(alarm))
            .max_by_key(|s| s.until_ms())
            .map(|s| SilencedBy {
                silence: Some(s.id),
                by: s.created_by.clone(),
                ends_at: Some(clock::format_unix_millis(s.until_ms())),
                maintenance: false,
            })
    }

    /// Marks `alarm` with the silence that holds it now, if one does.
    pub fn mark(&self, alarm: &mut Alarm, now_ms: i64) {
        alarm.silenced_by = self.silencing(alarm, now_ms);
    }

    /// Every silence not yet over (in force, or to come), by id.
    pub fn current(&self, now_ms: i64) -> Vec<SilenceRow> {
        let mut rows: Vec<SilenceRow> = self
            .rows()
            .iter()
            .filter(|s| s.until_ms() > now_ms)
            .cloned()
            .collect();
        rows.sort_by_key(|s| s.id);
        rows
    }

    /// A new silence, stored with its audit entry; in force here at once.
    pub async fn create(
        &self,
        row: SilenceRow,
        audit: &AuditEntry,
    ) -> Result<SilenceRow, StoreError> {
        let id = self.store.insert_silence(&row, audit).await?;
        self.reload().await?;
        Ok(SilenceRow { id, ..row })
    }

    /// Ends a silence now, with its audit entry; false when it was over already.
    pub async fn end(&self, id: i64, audit: &AuditEntry) -> Result<bool, StoreError> {
        let ended = self.store.end_silence(id, audit.at_ms, audit).await?;
        self.reload().await?;
        Ok(ended)
    }

    /// Reads the table again once a second until `cancel`.
    pub async fn run(self: Arc<Self>, cancel: CancellationToken) {
        super::deadline::every(RELOAD_EVERY, &cancel, || async {
            if let Err(e) = self.reload().await {
                tracing::warn!("silences: reloading: {e}");
            }
        })
        .await;
    }
}
