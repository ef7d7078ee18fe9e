//! Silences: while one matches an alarm, the alarm is detected, stored, streamed and shown as
//! ever, and carries `silenced_by`, but no webhook or Alertmanager hears of it. If the
//! silence ends (on time, or early by `DELETE`) while the alarm is still active, the sinks are
//! told then. Held in memory for the sinks and the API, kept in the store, reloaded once a
//! second (so that the nodes of a cluster, sharing the table, agree within a second).

use super::access::AuditEntry;
use super::clock;
use super::service::Services;
use super::store::{Store, StoreError};
use crate::alarm::{Alarm, KindName, SilencedBy};
use std::sync::{Arc, RwLock};
use std::time::Duration;
use tokio_util::sync::CancellationToken;

/// Which vehicles a silence covers: one id, or (`site-a-*`) every id that starts with a
/// prefix, or (`*`) every vehicle.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct VehiclePattern(String);

impl VehiclePattern {
    /// The pattern of a text: an id, optionally ending in `*`.
    pub fn parse(text: &str) -> Option<Self> {
        let stem = text.strip_suffix('*').unwrap_or(text);
        let ok = stem.len() <= 64
            && stem
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b"_.-".contains(&b))
            && (!stem.is_empty() || text == "*");
        ok.then(|| VehiclePattern(text.to_string()))
    }

    /// Whether it covers vehicle `id`.
    pub fn covers(&self, id: &str) -> bool {
        match self.0.strip_suffix('*') {
            Some(prefix) => id.starts_with(prefix),
            None => self.0 == id,
        }
    }

    /// Whether every vehicle it covers starts with `prefix` (a scoped token's reach).
    pub fn within(&self, prefix: &str) -> bool {
        self.0
            .strip_suffix('*')
            .unwrap_or(&self.0)
            .starts_with(prefix)
    }

    /// As written.
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

/// A silence as stored.
#[derive(Debug, Clone, PartialEq)]
pub struct SilenceRow {
    /// Its id (0 before it is inserted).
    pub id: i64,
    /// The vehicles it covers.
    pub vehicles: VehiclePattern,
    /// One kind of alarm, or every kind.
    pub kind: Option<KindName>,
    /// One actuator (of actuator faults), or every one.
    pub actuator: Option<u8>,
    /// From when, ms since the epoch.
    pub starts_ms: i64,
    /// Until when, as made.
    pub ends_ms: i64,
    /// Why.
    pub comment: String,
    /// Who made it (a token's name).
    pub created_by: String,
    /// When it was made.
    pub created_ms: i64,
    /// When it was ended early (`DELETE`).
    pub ended_ms: Option<i64>,
}

impl SilenceRow {
    /// When it stops: at its end, or earlier if ended.
    pub fn until_ms(&self) -> i64 {
        self.ended_ms.map_or(self.ends_ms, |e| e.min(self.ends_ms))
    }

    /// Whether it is in force at `now_ms`.
    pub fn in_force(&self, now_ms: i64) -> bool {
        self.starts_ms <= now_ms && now_ms < self.until_ms()
    }

    /// Whether it covers `alarm` (at any time).
    pub fn covers(&self, alarm: &Alarm) -> bool {
        self.vehicles.covers(&alarm.vehicle)
            && self.kind.is_none_or(|k| alarm.kind.name() == k)
            && self
                .actuator
                .is_none_or(|j| alarm.kind.actuator() == Some(j))
    }
}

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
        let mut tick = tokio::time::interval(RELOAD_EVERY);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        loop {
            tokio::select! {
                _ = tick.tick() => {}
                _ = cancel.cancelled() => break,
            }
            if let Err(e) = self.reload().await {
                tracing::warn!("silences: reloading: {e}");
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::alarm::AlarmKind;

    fn row(vehicles: &str, kind: Option<KindName>, actuator: Option<u8>) -> SilenceRow {
        SilenceRow {
            id: 1,
            vehicles: VehiclePattern::parse(vehicles).unwrap(),
            kind,
            actuator,
            starts_ms: 100,
            ends_ms: 200,
            comment: "bench".into(),
            created_by: "alice".into(),
            created_ms: 50,
            ended_ms: None,
        }
    }

    fn alarm(vehicle: &str, kind: AlarmKind) -> Alarm {
        serde_json::from_value(serde_json::json!({
            "id": 1, "seq": 1, "vehicle": vehicle, "kind": kind.name(),
            "actuator": kind.actuator(), "status": "ACTIVE_UNACK", "raised_t": null,
            "raised_at": "2026-12-25T00:00:00.000Z", "cleared_t": null, "cleared_at": null,
            "acked_at": null, "acked_by": null, "comment": null, "residuals": null,
            "thresholds": null,
        }))
        .unwrap()
    }

    #[test]
    fn a_pattern_is_an_id_a_prefix_or_everything() {
        let one = VehiclePattern::parse("robot1").unwrap();
        assert!(one.covers("robot1") && !one.covers("robot10"));
        let site = VehiclePattern::parse("site-a-*").unwrap();
        assert!(site.covers("site-a-7") && !site.covers("site-b-7"));
        assert!(site.within("site-a-") && site.within("site-") && !site.within("site-a-7"));
        assert!(VehiclePattern::parse("*").unwrap().covers("anything"));
        for bad in ["", "a b", "a*b", "**", &"x".repeat(65)] {
            assert_eq!(VehiclePattern::parse(bad), None, "{bad:?}");
        }
    }

    #[test]
    fn a_silence_covers_its_vehicles_kind_and_actuator_while_in_force() {
        let wheel2 = row("ugv*", Some(KindName::ActuatorFault), Some(2));
        assert!(wheel2.covers(&alarm("ugv1", AlarmKind::Actuator(2))));
        assert!(!wheel2.covers(&alarm("ugv1", AlarmKind::Actuator(3))));
        assert!(!wheel2.covers(&alarm("ugv1", AlarmKind::Stale)));
        assert!(!wheel2.covers(&alarm("bot1", AlarmKind::Actuator(2))));
        let any = row("ugv1", None, None);
        assert!(any.covers(&alarm("ugv1", AlarmKind::Stale)));
        assert!(!any.in_force(99) && any.in_force(100) && any.in_force(199) && !any.in_force(200));
        let ended = SilenceRow {
            ended_ms: Some(150),
            ..any
        };
        assert_eq!(ended.until_ms(), 150);
        assert!(!ended.in_force(150));
    }
}
