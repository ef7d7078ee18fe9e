//! The alarm domain, defined once: what an alarm is about ([`AlarmKind`]), where it is in its
//! life ([`AlarmStatus`], the four ThingsBoard states) and what happened to it
//! ([`EventKind`]). Each has one wire spelling (serde) and one database spelling
//! (`as_str` / `FromStr`), shared by the detector, the store, the alarm log, the API and its
//! description, the clients and the simulator's judge.

#![warn(missing_docs)]

use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// A name that is not one of a closed set.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{what} must be one of {}; got {got:?}", expected.join(", "))]
pub struct UnknownName {
    /// What was being named ("kind", "status", ...).
    pub what: &'static str,
    /// What was given.
    pub got: String,
    /// The valid names.
    pub expected: &'static [&'static str],
}

/// The OpenAPI schema of a type spelled as one of its `NAMES`.
macro_rules! names_schema {
    ($ty:ident) => {
        #[cfg(feature = "server")]
        impl utoipa::PartialSchema for $ty {
            fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
                utoipa::openapi::ObjectBuilder::new()
                    .schema_type(utoipa::openapi::Type::String)
                    .enum_values(Some(Self::NAMES.iter().copied()))
                    .into()
            }
        }

        #[cfg(feature = "server")]
        impl utoipa::ToSchema for $ty {}
    };
}

/// Implements `as_str`, `Display`, `FromStr` and `ALL` for a field-less enum from one table of
/// (variant, name), so that the wire, the database and the API description spell it alike.
macro_rules! named {
    ($ty:ident, $what:literal, [$(($v:ident, $name:literal)),+ $(,)?]) => {
        impl $ty {
            /// Every value, in declaration order.
            pub const ALL: &'static [$ty] = &[$($ty::$v),+];
            /// Every name, in declaration order.
            pub const NAMES: &'static [&'static str] = &[$($name),+];

            /// The wire and database spelling.
            pub fn as_str(self) -> &'static str {
                match self {
                    $($ty::$v => $name),+
                }
            }
        }

        impl fmt::Display for $ty {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(self.as_str())
            }
        }

        impl FromStr for $ty {
            type Err = UnknownName;
            fn from_str(s: &str) -> Result<Self, UnknownName> {
                match s {
                    $($name => Ok($ty::$v),)+
                    _ => Err(UnknownName { what: $what, got: s.to_string(), expected: Self::NAMES }),
                }
            }
        }

        impl Serialize for $ty {
            fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                s.serialize_str(self.as_str())
            }
        }

        names_schema!($ty);

        impl<'de> Deserialize<'de> for $ty {
            fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
                let s = <std::borrow::Cow<'de, str>>::deserialize(d)?;
                s.parse().map_err(serde::de::Error::custom)
            }
        }
    };
}

/// The kind's name without the actuator: the `kind` field of the wire form and the `kind=`
/// filter of the history.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum KindName {
    /// A fault isolated to one actuator.
    ActuatorFault,
    /// All four residuals high: a fault that the bank cannot isolate.
    UnisolatedFault,
    /// The vehicle stopped sending samples.
    Stale,
}

named!(
    KindName,
    "kind",
    [
        (ActuatorFault, "actuator_fault"),
        (UnisolatedFault, "unisolated_fault"),
        (Stale, "stale"),
    ]
);

/// What an alarm is about. On the wire and in the database it is two fields, `kind`
/// ([`KindName`]) and `actuator` (1..4, or null).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum AlarmKind {
    /// A fault isolated to this actuator (1..4, as numbered in the paper).
    Actuator(u8),
    /// All four residuals high: several faults, or a model mismatch.
    Unisolated,
    /// The vehicle has sent nothing for the stale interval.
    Stale,
}

/// `{kind, actuator}`, as the wire and the database spell an [`AlarmKind`].
#[cfg(feature = "server")]
impl utoipa::PartialSchema for AlarmKind {
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
        use utoipa::openapi::{ObjectBuilder, Type, schema::SchemaType};
        ObjectBuilder::new()
            .property("kind", <KindName as utoipa::PartialSchema>::schema())
            .required("kind")
            .property(
                "actuator",
                ObjectBuilder::new()
                    .schema_type(SchemaType::from_iter([Type::Integer, Type::Null]))
                    .minimum(Some(1))
                    .maximum(Some(4))
                    .description(Some("1..4 for actuator_fault, null for the other kinds")),
            )
            .required("actuator")
            .into()
    }
}

#[cfg(feature = "server")]
impl utoipa::ToSchema for AlarmKind {}

/// A `kind` and `actuator` pair that does not name an [`AlarmKind`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum InvalidKind {
    /// The name is unknown.
    #[error(transparent)]
    Name(#[from] UnknownName),
    /// `actuator_fault` needs an actuator 1..4, and the others take none.
    #[error(
        "kind {kind} with actuator {actuator:?}: actuator_fault takes an actuator 1..4, other kinds none"
    )]
    Actuator {
        /// The kind given.
        kind: KindName,
        /// The actuator given.
        actuator: Option<i64>,
    },
}

impl AlarmKind {
    /// The kind's name, without the actuator.
    pub fn name(self) -> KindName {
        match self {
            AlarmKind::Actuator(_) => KindName::ActuatorFault,
            AlarmKind::Unisolated => KindName::UnisolatedFault,
            AlarmKind::Stale => KindName::Stale,
        }
    }

    /// The actuator (1..4) of an actuator fault.
    pub fn actuator(self) -> Option<u8> {
        match self {
            AlarmKind::Actuator(j) => Some(j),
            _ => None,
        }
    }

    /// Whether the alarm says something about the wheels (every kind but `stale`).
    pub fn is_fault(self) -> bool {
        self != AlarmKind::Stale
    }

    /// The kind stored as (name, actuator).
    pub fn from_parts(kind: KindName, actuator: Option<i64>) -> Result<Self, InvalidKind> {
        match (kind, actuator) {
            (KindName::ActuatorFault, Some(j @ 1..=4)) => Ok(AlarmKind::Actuator(j as u8)),
            (KindName::UnisolatedFault, None) => Ok(AlarmKind::Unisolated),
            (KindName::Stale, None) => Ok(AlarmKind::Stale),
            (kind, actuator) => Err(InvalidKind::Actuator { kind, actuator }),
        }
    }
}

impl fmt::Display for AlarmKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.actuator() {
            Some(j) => write!(f, "{} {j}", self.name()),
            None => write!(f, "{}", self.name()),
        }
    }
}

/// The wire form of an [`AlarmKind`]: two fields, so that it flattens into an alarm.
#[derive(Serialize, Deserialize)]
struct KindFields {
    kind: KindName,
    actuator: Option<i64>,
}

impl Serialize for AlarmKind {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        KindFields {
            kind: self.name(),
            actuator: self.actuator().map(i64::from),
        }
        .serialize(s)
    }
}

impl<'de> Deserialize<'de> for AlarmKind {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let f = KindFields::deserialize(d)?;
        AlarmKind::from_parts(f.kind, f.actuator).map_err(serde::de::Error::custom)
    }
}

/// Where an alarm is in its life: active or cleared, acknowledged or not (ThingsBoard's four
/// states).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum AlarmStatus {
    /// Raised and not yet acknowledged.
    ActiveUnack,
    /// Raised and acknowledged by an operator.
    ActiveAck,
    /// Cleared before anyone acknowledged it.
    ClearedUnack,
    /// Cleared and acknowledged.
    ClearedAck,
}

named!(
    AlarmStatus,
    "status",
    [
        (ActiveUnack, "ACTIVE_UNACK"),
        (ActiveAck, "ACTIVE_ACK"),
        (ClearedUnack, "CLEARED_UNACK"),
        (ClearedAck, "CLEARED_ACK"),
    ]
);

impl AlarmStatus {
    /// Active (raised and not cleared).
    pub fn is_active(self) -> bool {
        matches!(self, AlarmStatus::ActiveUnack | AlarmStatus::ActiveAck)
    }

    /// Acknowledged by an operator.
    pub fn is_acked(self) -> bool {
        matches!(self, AlarmStatus::ActiveAck | AlarmStatus::ClearedAck)
    }

    /// The status after the alarm clears.
    pub fn cleared(self) -> Self {
        if self.is_acked() {
            AlarmStatus::ClearedAck
        } else {
            AlarmStatus::ClearedUnack
        }
    }

    /// The status after an acknowledgement.
    pub fn acked(self) -> Self {
        if self.is_active() {
            AlarmStatus::ActiveAck
        } else {
            AlarmStatus::ClearedAck
        }
    }
}

/// The `status=` filter of the history: one status, or every active or every cleared alarm.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StatusFilter {
    /// Exactly this status.
    Is(AlarmStatus),
    /// `ACTIVE`: ACTIVE_UNACK or ACTIVE_ACK.
    Active,
    /// `CLEARED`: CLEARED_UNACK or CLEARED_ACK.
    Cleared,
}

impl StatusFilter {
    /// Every name the filter takes.
    pub const NAMES: &'static [&'static str] = &[
        "ACTIVE_UNACK",
        "ACTIVE_ACK",
        "CLEARED_UNACK",
        "CLEARED_ACK",
        "ACTIVE",
        "CLEARED",
    ];
}

names_schema!(StatusFilter);

impl FromStr for StatusFilter {
    type Err = UnknownName;
    fn from_str(s: &str) -> Result<Self, UnknownName> {
        match s {
            "ACTIVE" => Ok(StatusFilter::Active),
            "CLEARED" => Ok(StatusFilter::Cleared),
            other => other
                .parse()
                .map(StatusFilter::Is)
                .map_err(|_| UnknownName {
                    what: "status",
                    got: s.to_string(),
                    expected: Self::NAMES,
                }),
        }
    }
}

/// What happened to an alarm: one entry of the alarm event log.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum EventKind {
    /// A new alarm.
    Raised,
    /// An active alarm raised again (its residuals refreshed).
    Updated,
    /// The condition went away.
    Cleared,
    /// An operator acknowledged it.
    Acked,
    /// An operator wrote a note on it (the entry's `remark`).
    Noted,
    /// An operator assigned it to someone, or to no one (the alarm's `assignee`).
    Assigned,
}

named!(
    EventKind,
    "event",
    [
        (Raised, "raised"),
        (Updated, "updated"),
        (Cleared, "cleared"),
        (Acked, "acked"),
        (Noted, "noted"),
        (Assigned, "assigned"),
    ]
);

/// The size of a fault: the additive torque on its actuator and its standard error, N·m,
/// signed as in the model ẋ = A x + B (τ + w) (eq. 1), so that a wheel that gives less than
/// it is commanded has a torque of the command's opposite sign.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "server", derive(utoipa::ToSchema))]
pub struct Magnitude {
    /// The additive fault torque w on the actuator, N·m.
    pub torque: f64,
    /// Its standard error, N·m.
    pub std: f64,
}

/// As an operator reads it: `−0.35 ± 0.03 N·m`.
impl fmt::Display for Magnitude {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let sign = if self.torque < 0.0 { "\u{2212}" } else { "+" };
        write!(f, "{sign}{:.2} ± {:.2} N·m", self.torque.abs(), self.std)
    }
}

/// One alarm as stored and as served: at most one is active per vehicle and kind.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "server", derive(utoipa::ToSchema))]
pub struct Alarm {
    /// Its id, for acknowledgement and paging.
    pub id: i64,
    /// The seq of its latest event.
    pub seq: i64,
    /// The vehicle's id.
    pub vehicle: String,
    /// What it is about (`kind` and `actuator` on the wire).
    #[serde(flatten)]
    pub kind: AlarmKind,
    /// Active or cleared, acknowledged or not.
    pub status: AlarmStatus,
    /// Vehicle time of the raise, s (none for an alarm the server raised on its own clock).
    pub raised_t: Option<f64>,
    /// Server time of the raise (RFC 3339 UTC).
    pub raised_at: String,
    /// Vehicle time of the clear, s.
    pub cleared_t: Option<f64>,
    /// Server time of the clear.
    pub cleared_at: Option<String>,
    /// Server time of the first acknowledgement.
    pub acked_at: Option<String>,
    /// Who acknowledged it.
    pub acked_by: Option<String>,
    /// The operator's comment.
    pub comment: Option<String>,
    /// The residuals r_j at the raise (or the latest update).
    pub residuals: Option<[f64; 4]>,
    /// The thresholds δ_j at the raise (or the latest update).
    pub thresholds: Option<[f64; 4]>,
    /// The fault's size (actuator faults), as last estimated while the alarm was active;
    /// null until the data can tell.
    #[serde(default)]
    pub magnitude: Option<Magnitude>,
    /// How sure the isolation is (actuator faults), in [0, 1]: among alarms at confidence c,
    /// at least a fraction c named the faulted wheel in the study it is calibrated on.
    #[serde(default)]
    pub confidence: Option<f64>,
    /// Who is on it (`PUT /alarms/{id}/assignee`).
    #[serde(default)]
    pub assignee: Option<String>,
    /// The silence that holds its notifications now, as the server serves it (not stored).
    #[serde(default)]
    pub silenced_by: Option<SilencedBy>,
}

/// What an alarm shows of what holds its notifications: a silence (`POST /silences`), or its
/// vehicle's maintenance (`PUT /vehicles/{id}/service`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "server", derive(utoipa::ToSchema))]
pub struct SilencedBy {
    /// The silence's id; null for a vehicle in maintenance.
    pub silence: Option<i64>,
    /// Who made the silence, or put the vehicle in maintenance.
    pub by: String,
    /// When the silence ends (RFC 3339 UTC); null for maintenance, which lasts until the
    /// vehicle is back in service.
    pub ends_at: Option<String>,
    /// Whether it is the vehicle's maintenance.
    #[serde(default)]
    pub maintenance: bool,
}

/// What an operator did to make an event: who, when, and a note's text.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "server", derive(utoipa::ToSchema))]
pub struct Remark {
    /// Server time (RFC 3339 UTC).
    pub at: String,
    /// The operator (a token's name).
    pub by: String,
    /// A note's text; none for an assignment (the alarm's `assignee` says to whom).
    pub text: Option<String>,
}

/// One committed event of the alarm log: its place, what happened, and the alarm after it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Entry {
    /// Position in the event log: increasing, without gaps, in commit order.
    pub seq: i64,
    /// What happened.
    pub event: EventKind,
    /// The alarm after the event.
    pub alarm: Alarm,
    /// Who made a `noted` or `assigned` event, and a note's text.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub remark: Option<Remark>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn kinds_round_trip_through_the_wire_and_the_database() {
        for k in [
            AlarmKind::Actuator(1),
            AlarmKind::Actuator(4),
            AlarmKind::Unisolated,
            AlarmKind::Stale,
        ] {
            let v = serde_json::to_value(k).unwrap();
            assert_eq!(serde_json::from_value::<AlarmKind>(v).unwrap(), k);
            let back = AlarmKind::from_parts(
                k.name().as_str().parse().unwrap(),
                k.actuator().map(i64::from),
            );
            assert_eq!(back, Ok(k));
        }
        assert_eq!(
            serde_json::to_value(AlarmKind::Actuator(3)).unwrap(),
            json!({"kind": "actuator_fault", "actuator": 3})
        );
        assert!(AlarmKind::from_parts(KindName::ActuatorFault, Some(5)).is_err());
        assert!(AlarmKind::from_parts(KindName::Stale, Some(1)).is_err());
        assert!(
            serde_json::from_value::<AlarmKind>(json!({"kind": "fire", "actuator": null})).is_err()
        );
    }

    #[test]
    fn statuses_follow_the_life_of_an_alarm() {
        let s = AlarmStatus::ActiveUnack;
        assert_eq!(s.acked(), AlarmStatus::ActiveAck);
        assert_eq!(s.cleared(), AlarmStatus::ClearedUnack);
        assert_eq!(s.acked().cleared(), AlarmStatus::ClearedAck);
        assert_eq!(s.cleared().acked(), AlarmStatus::ClearedAck);
        assert_eq!("ACTIVE".parse(), Ok(StatusFilter::Active));
        assert_eq!(
            "CLEARED_ACK".parse(),
            Ok(StatusFilter::Is(AlarmStatus::ClearedAck))
        );
        let e = "active".parse::<StatusFilter>().unwrap_err();
        assert!(e.to_string().contains("ACTIVE_UNACK"), "{e}");
        assert_eq!(
            serde_json::to_value(EventKind::Acked).unwrap(),
            json!("acked")
        );
    }

    #[test]
    fn an_alarm_flattens_its_kind() {
        let a = Alarm {
            id: 1,
            seq: 2,
            vehicle: "ugv1".into(),
            kind: AlarmKind::Actuator(2),
            status: AlarmStatus::ActiveUnack,
            raised_t: Some(50.5),
            raised_at: "2026-12-13T08:00:00.000Z".into(),
            cleared_t: None,
            cleared_at: None,
            acked_at: None,
            acked_by: None,
            comment: None,
            residuals: Some([0.1; 4]),
            thresholds: None,
            magnitude: Some(Magnitude {
                torque: -0.35,
                std: 0.03,
            }),
            confidence: Some(0.9),
            assignee: None,
            silenced_by: None,
        };
        let v = serde_json::to_value(&a).unwrap();
        assert_eq!(v["kind"], "actuator_fault");
        assert_eq!(v["actuator"], 2);
        assert_eq!(v["status"], "ACTIVE_UNACK");
        assert_eq!(v["magnitude"], json!({"torque": -0.35, "std": 0.03}));
        assert_eq!(a.magnitude.unwrap().to_string(), "\u{2212}0.35 ± 0.03 N·m");
        assert_eq!(serde_json::from_value::<Alarm>(v).unwrap(), a);
    }
}
