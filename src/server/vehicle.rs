//! A vehicle as the rest of the server sees it: its state and status, its registration,
//! why it may refuse samples, and what its actor needs. Kept apart from the registry
//! ([`super::registry`]) and the actor ([`super::actor`]), which both use them.

use super::alarm_log::{CommitError, Inbox};
use super::metrics::Metrics;
pub use super::records::ServiceState;
use super::store::VehicleRow;
use crate::alarm::AlarmKind;
use crate::detector::{Detector, FrictionStatus};
use crate::parameters::InvalidParameter;
use crate::wire::VehicleConfig;
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use std::time::Duration;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

/// What the operator sees of a vehicle's life.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum VehicleState {
    /// Not armed yet: just registered, after a gap, or still estimating friction.
    Initializing,
    /// Armed, nothing raised.
    Healthy,
    /// An actuator fault is raised.
    Fault,
    /// A fault that cannot be isolated is raised.
    Unisolated,
    /// No samples for the stale interval.
    Stale,
    /// Its stored configuration cannot build a detector: samples are refused until an operator
    /// registers it again.
    OutOfService,
}

impl VehicleState {
    /// Every state, most urgent first: the order of `sort=severity` and of the summary.
    pub const ALL: [VehicleState; 6] = [
        VehicleState::Fault,
        VehicleState::Unisolated,
        VehicleState::Stale,
        VehicleState::OutOfService,
        VehicleState::Initializing,
        VehicleState::Healthy,
    ];
    /// Their wire spellings, in the same order.
    pub const NAMES: [&'static str; 6] = [
        "fault",
        "unisolated",
        "stale",
        "out_of_service",
        "initializing",
        "healthy",
    ];

    /// 0 for the most urgent: the state's place in [`VehicleState::ALL`].
    pub fn severity(self) -> u8 {
        match self {
            VehicleState::Fault => 0,
            VehicleState::Unisolated => 1,
            VehicleState::Stale => 2,
            VehicleState::OutOfService => 3,
            VehicleState::Initializing => 4,
            VehicleState::Healthy => 5,
        }
    }

    /// The wire spelling.
    pub fn as_str(self) -> &'static str {
        Self::NAMES[self.severity() as usize]
    }
}

impl std::str::FromStr for VehicleState {
    type Err = crate::alarm::UnknownName;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|v| v.as_str() == s)
            .ok_or_else(|| crate::alarm::UnknownName {
                what: "state",
                got: s.to_string(),
                expected: &Self::NAMES,
            })
    }
}

/// Live status, written by the vehicle's actor and copied by readers (in a cluster, read back
/// from what the owner published).
#[derive(Debug, Clone, Serialize, Deserialize, utoipa::ToSchema)]
pub struct VehicleStatus {
    /// The vehicle's id.
    pub id: String,
    /// Where it is in its life.
    pub state: VehicleState,
    /// Server time it entered that state (RFC 3339): since registration, or the last change.
    #[serde(
        serialize_with = "super::clock::serialize_rfc3339",
        deserialize_with = "super::clock::deserialize_rfc3339"
    )]
    #[schema(value_type = Option<String>, format = DateTime)]
    pub state_since: Option<std::time::SystemTime>,
    /// Why it is out of service.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub problem: Option<String>,
    /// The actuator of an active actuator fault.
    pub isolated_actuator: Option<u8>,
    /// r_j of the last sample.
    pub residuals: [f64; 4],
    /// δ_j in use.
    pub thresholds: [f64; 4],
    /// β̂ (≥ 0), when the data supports one.
    pub friction_estimate: Option<f64>,
    /// β̄.
    pub friction_nominal: f64,
    /// What the detector knows of friction: where β̄ comes from (fixed, estimating, prior,
    /// estimated), the uncertainty its thresholds tolerate, and whether the motion supports
    /// an estimate.
    pub friction: Option<FrictionStatus>,
    /// Times the detector's state became non-finite and the bank restarted (`detector_reset`).
    pub detector_resets: u64,
    /// Vehicle time of the latest sample processed.
    pub last_t: Option<f64>,
    /// Server time of the latest batch (RFC 3339).
    #[serde(
        serialize_with = "super::clock::serialize_rfc3339",
        deserialize_with = "super::clock::deserialize_rfc3339"
    )]
    #[schema(value_type = Option<String>, format = DateTime)]
    pub last_seen_at: Option<std::time::SystemTime>,
    /// Samples accepted since the vehicle was (re)registered.
    pub samples_processed: u64,
    /// Samples refused since the vehicle was (re)registered.
    pub samples_rejected: u64,
    /// `[x, y, θ]` of the latest sample.
    pub position: Option<[f64; 3]>,
    /// The registration.
    pub config: VehicleConfig,
    /// Server time of the first registration.
    pub created_at: String,
    /// In a cluster, the node whose actor processes the vehicle.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub processed_by: Option<String>,
    /// What arrived on its ROS 2 topics, for a vehicle registered with `ros2` on a server
    /// that takes them (`serve --zenoh`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ros2: Option<TopicCounts>,
    /// Whether it is expected to work: in service, in maintenance (its alarms silenced) or
    /// retired (no stale alarm).
    #[serde(default)]
    pub service: ServiceState,
}

/// What a vehicle's ROS 2 subscriber received and made of it, since it was bound.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct TopicCounts {
    /// Messages received on its Odometry and JointState topics.
    pub received: u64,
    /// Odometry paired with a JointState: samples.
    pub paired: u64,
    /// Odometry without a JointState of its stamp or within half a period before it.
    pub unpaired: u64,
    /// Messages dropped: duplicates, older than what was already decided, or more than the
    /// subscriber could queue.
    pub dropped: u64,
    /// Messages that were not their topic's type, did not decode, or lacked a joint.
    pub decode_errors: u64,
    /// The key layout its data arrives in (`rmw_zenoh` or `bridge`), once any has.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub layout: Option<String>,
    /// The latest message refused, and why.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub last_error: Option<String>,
}

impl VehicleStatus {
    pub(super) fn new(
        id: &str,
        config: VehicleConfig,
        created_at: String,
        det: Result<&Detector, &ConfigProblem>,
    ) -> Self {
        let (state, problem) = match det {
            Ok(_) => (VehicleState::Initializing, None),
            Err(why) => (VehicleState::OutOfService, Some(why.to_string())),
        };
        let mut s = Self {
            id: id.to_string(),
            state,
            state_since: Some(std::time::SystemTime::now()),
            problem,
            isolated_actuator: None,
            residuals: [0.0; 4],
            thresholds: [0.0; 4],
            friction_estimate: None,
            friction_nominal: 0.0,
            friction: None,
            detector_resets: 0,
            last_t: None,
            last_seen_at: None,
            samples_processed: 0,
            samples_rejected: 0,
            position: None,
            config,
            created_at,
            processed_by: None,
            ros2: None,
            service: ServiceState::default(),
        };
        if let Ok(d) = det {
            s.observe(d, false);
        }
        s
    }

    /// Copies what the detector shows now.
    pub(super) fn observe(&mut self, det: &Detector, stale: bool) {
        self.residuals = det.residuals();
        self.thresholds = det.thresholds();
        self.friction_estimate = det.friction_estimate();
        self.friction_nominal = det.friction_nominal();
        self.friction = Some(det.friction_status());
        self.detector_resets = det.resets();
        self.last_t = det.last_time();
        self.position = det.last_output().map(|y| [y[0], y[1], y[2]]);
        self.isolated_actuator = det.active_alarm().and_then(AlarmKind::actuator);
        self.set_state(if stale {
            VehicleState::Stale
        } else {
            match det.active_alarm() {
                Some(AlarmKind::Actuator(_)) => VehicleState::Fault,
                Some(_) => VehicleState::Unisolated,
                None if det.is_armed() => VehicleState::Healthy,
                None => VehicleState::Initializing,
            }
        });
    }

    /// Moves to `state`; `state_since` is when it last changed.
    pub(super) fn set_state(&mut self, state: VehicleState) {
        if state != self.state {
            self.state = state;
            self.state_since = Some(std::time::SystemTime::now());
        }
    }
}

/// Why a stored vehicle cannot be put back in service after a restart.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigProblem {
    /// The stored registration is not valid JSON of a registration.
    #[error("the stored configuration does not parse: {0}")]
    Unparseable(String),
    /// It parses, but a parameter is out of range.
    #[error("the stored configuration is invalid: {0}")]
    Invalid(#[from] InvalidParameter),
}

/// Why a vehicle did not take samples.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Refused {
    /// The vehicle was deleted (or the server is shutting down).
    #[error("vehicle {0:?} is gone")]
    Gone(String),
    /// Its configuration cannot build a detector.
    #[error("vehicle {id:?} is out of service: {reason}")]
    OutOfService {
        /// The vehicle.
        id: String,
        /// Why.
        reason: ConfigProblem,
    },
}

/// Who a vehicle is, as registered.
#[derive(Debug, Clone)]
pub struct Registration {
    /// The vehicle's id.
    pub id: String,
    /// What it was registered with.
    pub config: VehicleConfig,
    /// SHA-256 of its device token, hex.
    pub token_hash: String,
    /// Server time of the first registration.
    pub created_at: String,
    /// Which registration of the id this is: the cluster registry's revision of it (0 on a
    /// single node). Samples sent under an earlier one belong to a detector that is gone.
    pub generation: u64,
}

impl Registration {
    /// The registration a stored row describes, and the detector its configuration builds
    /// (or why it cannot: the vehicle is then out of service, and says so in the log).
    pub fn of_row(row: VehicleRow, generation: u64) -> (Self, Result<Detector, ConfigProblem>) {
        let (config, detector) = match serde_json::from_str::<VehicleConfig>(&row.config) {
            Ok(cfg) => {
                let det = cfg.detector().map_err(ConfigProblem::from);
                (cfg, det)
            }
            Err(e) => (
                VehicleConfig::default(),
                Err(ConfigProblem::Unparseable(e.to_string())),
            ),
        };
        if let Err(why) = &detector {
            tracing::error!("vehicle {} is out of service: {why}", row.id);
        }
        let reg = Registration {
            id: row.id,
            config,
            token_hash: row.token_hash,
            created_at: row.created_at,
            generation,
        };
        (reg, detector)
    }
}

/// Where a restored actor starts: what the vehicle's snapshot carried besides its detector.
#[derive(Debug, Clone, Copy, Default)]
pub struct ActorSeed {
    /// The stream sequence of the last message the detector has taken in.
    pub applied: u64,
    /// Samples accepted since the vehicle was (re)registered.
    pub samples_processed: u64,
    /// Samples refused since the vehicle was (re)registered.
    pub samples_rejected: u64,
}

/// Why a delete did not complete.
#[derive(Debug, thiserror::Error)]
pub enum DeleteError {
    /// The actor had already ended.
    #[error("the vehicle's actor had ended")]
    Gone,
    /// Clearing its alarms failed.
    #[error(transparent)]
    Commit(CommitError),
}

/// What every actor needs from the server.
#[derive(Debug, Clone)]
pub struct ActorContext {
    /// The alarm log's inbox.
    pub alarms: Inbox,
    /// Counters.
    pub metrics: Arc<Metrics>,
    /// Where actors are tracked, so that shutdown waits for them.
    pub tasks: TaskTracker,
    /// Cancelled at shutdown.
    pub cancel: CancellationToken,
    /// A vehicle silent for this long is stale.
    pub stale_after: Duration,
    /// Capacity of each vehicle's mailbox.
    pub queue: usize,
    /// In a cluster, this node's id.
    pub node: Option<String>,
    /// On a single node, where each actor's detector is saved across restarts.
    pub saver: Option<super::saver::Saver>,
}

#[cfg(test)]
mod tests {
    use super::VehicleState;

    #[test]
    fn state_names_are_the_wire_spellings_in_severity_order() {
        for (i, s) in VehicleState::ALL.into_iter().enumerate() {
            assert_eq!(s.severity() as usize, i);
            let wire = serde_json::to_value(s).unwrap();
            assert_eq!(wire, s.as_str());
            assert_eq!(s.as_str().parse::<VehicleState>(), Ok(s));
        }
        let e = "broken".parse::<VehicleState>().unwrap_err();
        assert!(e.to_string().contains("out_of_service"), "{e}");
    }
}
