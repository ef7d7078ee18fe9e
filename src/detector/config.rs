//! What the detector is told, apart from the vehicle: how friction is known
//! ([`FrictionMode`]) and every setting of the bank, the thresholds, the alarms and the
//! friction estimator ([`DetectorConfig`]), each validated against its meaningful range.

use super::decision::Holds;
use super::design::ObserverPoles;
use super::friction::FrictionConfig;
use super::gates::SampleLimits;
use super::thresholds::ThresholdModel;
use crate::dynamics::{InvalidParameter, TorqueMeaning};
use serde::{Deserialize, Serialize};

/// How the detector knows the friction coefficient.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FrictionMode {
    /// β̄ is fixed at this value.
    Fixed(f64),
    /// Start unarmed, estimate β, arm once the estimate has converged, then keep adapting β̄
    /// slowly while healthy.
    Auto,
}

/// A friction that is neither a non-negative number nor `auto`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("friction must be a non-negative number or \"auto\", got {0:?}")]
pub struct InvalidFriction(pub String);

impl Serialize for FrictionMode {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            FrictionMode::Fixed(b) => s.serialize_f64(*b),
            FrictionMode::Auto => s.serialize_str("auto"),
        }
    }
}

impl<'de> Deserialize<'de> for FrictionMode {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Raw {
            Number(f64),
            Word(String),
        }
        match Raw::deserialize(d)? {
            Raw::Number(b) => Ok(FrictionMode::Fixed(b)),
            Raw::Word(w) => w.parse().map_err(serde::de::Error::custom),
        }
    }
}

impl std::str::FromStr for FrictionMode {
    type Err = InvalidFriction;
    fn from_str(s: &str) -> Result<Self, InvalidFriction> {
        if s.eq_ignore_ascii_case("auto") {
            return Ok(FrictionMode::Auto);
        }
        s.parse::<f64>()
            .ok()
            .filter(|b| b.is_finite() && *b >= 0.0)
            .map(FrictionMode::Fixed)
            .ok_or_else(|| InvalidFriction(s.to_string()))
    }
}

/// Everything about the detector that is not the vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DetectorConfig {
    /// The observer poles.
    pub poles: ObserverPoles,
    /// Thresholds δ_j; `None` derives them from `threshold_model` (see [`ThresholdModel`]).
    pub thresholds: Option<[f64; 4]>,
    /// What the default thresholds are derived from.
    pub threshold_model: ThresholdModel,
    /// Hold times of the alarm state machine.
    pub holds: Holds,
    /// Time constant of the first-order filter on each output error before its norm is taken,
    /// s (0 gives the paper's raw γ_j).
    pub residual_filter: f64,
    /// A longer interval between samples re-initialises the bank, s.
    pub gap_limit: f64,
    /// Residuals must stay below `settle_fraction · δ` for `settle_time` s before the bank
    /// arms.
    pub settle_time: f64,
    /// See `settle_time`.
    pub settle_fraction: f64,
    /// The bank arms regardless after this long (so that a fault present from the start is
    /// still reported), s.
    pub max_warmup: f64,
    /// Settings of the least-squares friction estimator.
    pub friction_estimator: FrictionConfig,
    /// Time constant with which β̄ follows β̂ in auto mode while healthy, s.
    pub friction_adapt_time: f64,
    /// Physical bounds a sample must meet before it reaches the bank.
    pub limits: SampleLimits,
    /// What a sample's torques are: the command at its time (`point`), or the mean of the
    /// commands over the interval it closes (`interval_mean`, for robots that control faster
    /// than they stream).
    pub torque: TorqueMeaning,
}

impl Default for DetectorConfig {
    fn default() -> Self {
        Self {
            poles: ObserverPoles::default(),
            thresholds: None,
            threshold_model: ThresholdModel::default(),
            holds: Holds::default(),
            residual_filter: 0.1,
            gap_limit: 1.0,
            settle_time: 1.0,
            settle_fraction: 0.8,
            max_warmup: 30.0,
            friction_estimator: FrictionConfig::default(),
            friction_adapt_time: 20.0,
            limits: SampleLimits::default(),
            torque: TorqueMeaning::Point,
        }
    }
}

/// The names of the four thresholds, as a configuration spells them.
const THRESHOLD_NAMES: [&str; 4] = [
    "thresholds[0]",
    "thresholds[1]",
    "thresholds[2]",
    "thresholds[3]",
];

impl DetectorConfig {
    /// Checks every setting against its meaningful range.
    pub fn validate(&self) -> Result<(), InvalidParameter> {
        self.poles.validate()?;
        self.threshold_model.validate()?;
        if let Some(th) = self.thresholds {
            for (name, d) in THRESHOLD_NAMES.into_iter().zip(th) {
                InvalidParameter::positive(name, d)?;
            }
        }
        for (name, v) in [
            ("residual_filter", self.residual_filter),
            ("holds.raise_hold", self.holds.raise_hold),
            ("holds.clear_hold", self.holds.clear_hold),
            ("holds.grace", self.holds.grace),
            ("settle_time", self.settle_time),
            ("max_warmup", self.max_warmup),
        ] {
            InvalidParameter::non_negative(name, v)?;
        }
        let f = &self.friction_estimator;
        for (name, v) in [
            ("gap_limit", self.gap_limit),
            ("settle_fraction", self.settle_fraction),
            ("friction_adapt_time", self.friction_adapt_time),
            ("friction_estimator.filter_time", f.filter_time),
            ("friction_estimator.forgetting_time", f.forgetting_time),
            ("friction_estimator.convergence", f.convergence),
            ("limits.speed_margin", self.limits.speed_margin),
            ("limits.max_yaw_rate", self.limits.max_yaw_rate),
            ("limits.max_torque", self.limits.max_torque),
        ] {
            InvalidParameter::positive(name, v)?;
        }
        InvalidParameter::non_negative("limits.position_slack", self.limits.position_slack)?;
        // The scheduled thresholds' bound needs the envelope to decay slower than the slowest
        // position pole and the residual filter (see `thresholds`).
        let decay = self.threshold_model.envelope_decay;
        let slowest = -self.poles.position[0].max(self.poles.position[1]);
        InvalidParameter::check(
            "threshold_model.envelope_decay",
            decay,
            decay * slowest > 1.0 && decay > self.residual_filter,
            "longer than the slowest position pole's time constant and the residual filter",
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn friction_mode_parses() {
        assert_eq!("auto".parse::<FrictionMode>(), Ok(FrictionMode::Auto));
        assert_eq!("0.7".parse::<FrictionMode>(), Ok(FrictionMode::Fixed(0.7)));
        assert!("-1".parse::<FrictionMode>().is_err());
        let m: FrictionMode = serde_json::from_str("\"auto\"").unwrap();
        assert_eq!(m, FrictionMode::Auto);
        let m: FrictionMode = serde_json::from_str("1.5").unwrap();
        assert_eq!(m, FrictionMode::Fixed(1.5));
    }

    #[test]
    fn invalid_settings_name_their_field() {
        let mut c = DetectorConfig::default();
        c.holds.clear_hold = f64::NAN;
        assert_eq!(c.validate().unwrap_err().name, "holds.clear_hold");
        let c = DetectorConfig {
            thresholds: Some([0.1, 0.1, -0.1, 0.1]),
            ..DetectorConfig::default()
        };
        assert_eq!(c.validate().unwrap_err().name, "thresholds[2]");
    }
}
