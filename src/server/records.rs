//! What operators make, as it is stored: named tokens, audit entries, silences and service
//! states, with their vocabulary (roles, outcomes, vehicle patterns, service states). A leaf:
//! the store reads and writes these, and the modules that act on them ([`super::access`],
//! [`super::silences`], [`super::service`]) hold them.

use crate::alarm::{Alarm, KindName};
use serde::{Deserialize, Serialize};

/// What a token may do; each role may do everything the ones before it may.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    PartialOrd,
    Ord,
    Hash,
    Serialize,
    Deserialize,
    utoipa::ToSchema,
)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// Every GET and the read-only streams (alarms, fleet, Foxglove).
    Viewer,
    /// A viewer who also acknowledges alarms (and, to come, notes, assignees, silences and
    /// service states).
    Operator,
    /// An operator who also registers, reconfigures and deletes vehicles, and manages tokens
    /// and reads the audit.
    Admin,
}

impl Role {
    /// Every role, least first.
    pub const ALL: [Role; 3] = [Role::Viewer, Role::Operator, Role::Admin];

    /// Its name on the wire and in the store.
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Viewer => "viewer",
            Role::Operator => "operator",
            Role::Admin => "admin",
        }
    }

    /// The role of a name.
    pub fn parse(name: &str) -> Option<Role> {
        Role::ALL.into_iter().find(|r| r.as_str() == name)
    }
}

impl std::fmt::Display for Role {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A token as stored: everything but its secret, whose SHA-256 it keeps.
#[derive(Debug, Clone, PartialEq)]
pub struct TokenRow {
    /// Its id (0 before it is inserted).
    pub id: i64,
    /// Its name, unique among live tokens.
    pub name: String,
    /// Its role.
    pub role: Role,
    /// The vehicle id prefix it is limited to.
    pub vehicles: Option<String>,
    /// SHA-256 of the secret, hex.
    pub secret_hash: String,
    /// When it was made, ms since the epoch.
    pub created_ms: i64,
    /// When it stops working, if ever.
    pub expires_ms: Option<i64>,
    /// When it was revoked.
    pub revoked_ms: Option<i64>,
    /// When it last authenticated a request (to the second; written at most once a second).
    pub last_used_ms: Option<i64>,
}

/// How an audited action ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Outcome {
    /// Done.
    Ok,
    /// Refused for the caller's role (403).
    Denied,
    /// Refused without a valid token (401): one row a token and a minute.
    Unauthenticated,
    /// Refused for another reason (the detail says which status and why).
    Failed,
}

impl Outcome {
    /// Its name in the store.
    pub fn as_str(self) -> &'static str {
        match self {
            Outcome::Ok => "ok",
            Outcome::Denied => "denied",
            Outcome::Unauthenticated => "unauthenticated",
            Outcome::Failed => "failed",
        }
    }

    /// The outcome of a name.
    pub fn parse(name: &str) -> Option<Outcome> {
        [
            Outcome::Ok,
            Outcome::Denied,
            Outcome::Unauthenticated,
            Outcome::Failed,
        ]
        .into_iter()
        .find(|o| o.as_str() == name)
    }
}

/// One row of the audit trail.
#[derive(Debug, Clone, PartialEq)]
pub struct AuditEntry {
    /// Its id (0 before it is written).
    pub id: i64,
    /// When, ms since the epoch.
    pub at_ms: i64,
    /// The token's name, [`BOOTSTRAP`], or `anonymous` (no valid token).
    pub actor: String,
    /// The actor's role; none without a valid token.
    pub role: Option<Role>,
    /// The operation (its OpenAPI operation id, such as `ack_alarm`).
    pub action: String,
    /// What it acted on, as the path names it: `vehicles/robot7`, `alarms/12`, `tokens/3`.
    pub target: String,
    /// What was asked or why it failed, as JSON text.
    pub detail: Option<String>,
    /// How it ended.
    pub outcome: Outcome,
}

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

/// A vehicle's service state as set.
#[derive(Debug, Clone, PartialEq)]
pub struct ServiceRow {
    /// The vehicle's id.
    pub vehicle: String,
    /// Its state.
    pub state: ServiceState,
    /// Why.
    pub comment: Option<String>,
    /// Who set it.
    pub set_by: String,
    /// Since when, ms since the epoch.
    pub since_ms: i64,
}

/// Whether a vehicle is expected to work (`PUT /vehicles/{id}/service`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum ServiceState {
    /// Working: watched, alarmed and notified.
    #[default]
    InService,
    /// Being worked on: watched and alarmed, but its alarms are silenced.
    Maintenance,
    /// Out of use: not expected to stream, so it raises no stale alarm.
    Retired,
}

impl ServiceState {
    /// Every state.
    pub const ALL: [ServiceState; 3] = [
        ServiceState::InService,
        ServiceState::Maintenance,
        ServiceState::Retired,
    ];

    /// Its name on the wire and in the store.
    pub fn as_str(self) -> &'static str {
        match self {
            ServiceState::InService => "in_service",
            ServiceState::Maintenance => "maintenance",
            ServiceState::Retired => "retired",
        }
    }

    /// The state of a name.
    pub fn parse(name: &str) -> Option<Self> {
        ServiceState::ALL.into_iter().find(|s| s.as_str() == name)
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
