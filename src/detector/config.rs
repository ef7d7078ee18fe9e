//! What the detector is told, apart from the vehicle: how friction is known
//! ([`FrictionMode`]) and every setting of the bank, the thresholds, the alarms and the
//! friction estimator ([`DetectorConfig`]), each validated against its meaningful range.

use super::decision::Holds;
use super::design::ObserverPoles;
use super::friction::FrictionConfig;
use super::gates::SampleLimits;
use super::thresholds::ThresholdModel;
use crate::dynamics::{TorqueMeaning, VehicleParams};
use crate::parameters::{InvalidParameter, Parameter, Range, Ranged};
use serde::{Deserialize, Serialize};

/// How the detector knows the friction coefficient.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FrictionMode {
    /// β̄ is this value, exactly and for good (`{"fixed": β}`, `--friction fixed:β`): the
    /// paper's design, for its figures and the sweep.
    Fixed(f64),
    /// β̄ is about this value (a number): armed at once on it, with thresholds for
    /// `threshold_model.friction_uncertainty`, and refined online as `auto` is.
    Told(f64),
    /// β is not known: armed at once on the vehicle's `friction` as a prior, with thresholds for
    /// `threshold_model.friction_prior_uncertainty`, tightening as the estimate converges.
    Auto,
}

impl FrictionMode {
    /// The β̄ the detector starts from, for a vehicle whose parameters say `params_friction`.
    pub fn initial(self, params_friction: f64) -> f64 {
        match self {
            FrictionMode::Fixed(b) | FrictionMode::Told(b) => b,
            FrictionMode::Auto => params_friction,
        }
    }

    /// Whether β̄ is refined online (told and auto).
    pub fn adapts(self) -> bool {
        !matches!(self, FrictionMode::Fixed(_))
    }
}

/// A friction that is neither a number in range, `fixed:` one, nor `auto`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("friction must be 0 to 100 N·m·s/rad (about), fixed:β (exactly) or \"auto\", got {0:?}")]
pub struct InvalidFriction(pub String);

/// Text formats (JSON) spell it a number (told), `{"fixed": β}` or `"auto"`; binary ones (a
/// detector's snapshot), which cannot tell a number from a word by looking, a tag and a number.
impl Serialize for FrictionMode {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap;
        if !s.is_human_readable() {
            let tagged = match self {
                FrictionMode::Fixed(b) => (0u8, *b),
                FrictionMode::Told(b) => (1, *b),
                FrictionMode::Auto => (2, 0.0),
            };
            return tagged.serialize(s);
        }
        match self {
            FrictionMode::Told(b) => s.serialize_f64(*b),
            FrictionMode::Fixed(b) => {
                let mut m = s.serialize_map(Some(1))?;
                m.serialize_entry("fixed", b)?;
                m.end()
            }
            FrictionMode::Auto => s.serialize_str("auto"),
        }
    }
}

impl<'de> Deserialize<'de> for FrictionMode {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        use serde::de::Error;
        if !d.is_human_readable() {
            return match <(u8, f64)>::deserialize(d)? {
                (0, b) => Ok(FrictionMode::Fixed(b)),
                (1, b) => Ok(FrictionMode::Told(b)),
                (2, _) => Ok(FrictionMode::Auto),
                (tag, _) => Err(D::Error::custom(format!("friction mode tag {tag}"))),
            };
        }
        #[derive(Deserialize)]
        #[serde(deny_unknown_fields)]
        struct Exact {
            fixed: f64,
        }
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Raw {
            Number(f64),
            Word(String),
            Fixed(Exact),
        }
        match Raw::deserialize(d).map_err(|_| {
            D::Error::custom("friction must be a number (about), {\"fixed\": number} or \"auto\"")
        })? {
            Raw::Number(b) => Ok(FrictionMode::Told(b)),
            Raw::Fixed(Exact { fixed }) => Ok(FrictionMode::Fixed(fixed)),
            Raw::Word(w) => w.parse().map_err(D::Error::custom),
        }
    }
}

/// A number in the range of [`VehicleParams::FRICTION`] (about β), `{"fixed": β}`, or
/// `"auto"`.
#[cfg(feature = "server")]
impl utoipa::PartialSchema for FrictionMode {
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
        use utoipa::openapi::{ObjectBuilder, OneOfBuilder, Type};
        let r = VehicleParams::FRICTION;
        let number = |what: &str| {
            ObjectBuilder::new()
                .schema_type(Type::Number)
                .minimum(Some(r.lo))
                .maximum(Some(r.hi))
                .description(Some(format!("{what}. Range: {}.", r.expected)))
        };
        OneOfBuilder::new()
            .item(number("about β̄: armed at once on it, refined online"))
            .item(
                ObjectBuilder::new()
                    .property("fixed", number("β̄, exactly and for good"))
                    .required("fixed")
                    .additional_properties(Some(
                        utoipa::openapi::schema::AdditionalProperties::FreeForm(false),
                    )),
            )
            .item(
                ObjectBuilder::new()
                    .schema_type(Type::String)
                    .enum_values(Some(["auto"]))
                    .description(Some(
                        "estimate β, armed at once on the vehicle's friction as a prior",
                    )),
            )
            .into()
    }
}

#[cfg(feature = "server")]
impl utoipa::ToSchema for FrictionMode {}

impl std::str::FromStr for FrictionMode {
    type Err = InvalidFriction;
    fn from_str(s: &str) -> Result<Self, InvalidFriction> {
        if s.eq_ignore_ascii_case("auto") {
            return Ok(FrictionMode::Auto);
        }
        let (fixed, number) = match s.strip_prefix("fixed:") {
            Some(rest) => (true, rest),
            None => (false, s),
        };
        number
            .parse::<f64>()
            .ok()
            .filter(|b| VehicleParams::FRICTION.contains(*b))
            .map(|b| {
                if fixed {
                    FrictionMode::Fixed(b)
                } else {
                    FrictionMode::Told(b)
                }
            })
            .ok_or_else(|| InvalidFriction(s.to_string()))
    }
}

/// Everything about the detector that is not the vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "server", derive(utoipa::ToSchema))]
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
    /// The bank arms regardless after this long, s. It arms sooner on a settled pattern: every
    /// residual low (healthy), or one low and three high (a fault present from the start).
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

/// A threshold δ_j, in the residual's units.
const THRESHOLD: Range = Range::closed(1e-6, 100.0, "1e-6 to 100");
/// A time constant or a duration of the arming logic, s.
const DURATION: Range = Range::closed(0.0, 3600.0, "0 to 3600 s");

impl Ranged for DetectorConfig {
    const PARAMETERS: &'static [Parameter<Self>] = &[
        Parameter {
            name: "thresholds[0]",
            value: |c| c.thresholds.map(|t| t[0]),
            range: THRESHOLD,
        },
        Parameter {
            name: "thresholds[1]",
            value: |c| c.thresholds.map(|t| t[1]),
            range: THRESHOLD,
        },
        Parameter {
            name: "thresholds[2]",
            value: |c| c.thresholds.map(|t| t[2]),
            range: THRESHOLD,
        },
        Parameter {
            name: "thresholds[3]",
            value: |c| c.thresholds.map(|t| t[3]),
            range: THRESHOLD,
        },
        Parameter {
            name: "residual_filter",
            value: |c| Some(c.residual_filter),
            range: Range::closed(0.0, 1.0, "0 to 1 s"),
        },
        Parameter {
            name: "gap_limit",
            value: |c| Some(c.gap_limit),
            range: Range::closed(1e-3, 3600.0, "0.001 to 3600 s"),
        },
        Parameter {
            name: "settle_time",
            value: |c| Some(c.settle_time),
            range: DURATION,
        },
        Parameter {
            name: "settle_fraction",
            value: |c| Some(c.settle_fraction),
            range: Range::closed(0.01, 1.0, "0.01 to 1"),
        },
        Parameter {
            name: "max_warmup",
            value: |c| Some(c.max_warmup),
            range: Range::closed(0.0, 86400.0, "0 to 86,400 s"),
        },
        Parameter {
            name: "friction_adapt_time",
            value: |c| Some(c.friction_adapt_time),
            range: Range::closed(0.1, 1e6, "0.1 to 1,000,000 s"),
        },
    ];
}

impl DetectorConfig {
    /// Checks every setting against its range.
    pub fn validate(&self) -> Result<(), InvalidParameter> {
        self.check_ranges("")?;
        self.poles.validate()?;
        let m = &self.threshold_model;
        m.check_ranges("threshold_model")?;
        m.noise.check_ranges("threshold_model.noise")?;
        self.holds.check_ranges("holds")?;
        self.friction_estimator.check_ranges("friction_estimator")?;
        self.limits.check_ranges("limits")?;
        // Implied by the ranges (see `POLE` and `envelope_decay`), and what the scheduled
        // thresholds' bound needs: an envelope that decays slower than the slowest position
        // pole and the residual filter.
        let decay = m.envelope_decay;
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
        assert_eq!("0.7".parse::<FrictionMode>(), Ok(FrictionMode::Told(0.7)));
        assert_eq!(
            "fixed:0.7".parse::<FrictionMode>(),
            Ok(FrictionMode::Fixed(0.7))
        );
        assert!("-1".parse::<FrictionMode>().is_err());
        assert!("fixed:".parse::<FrictionMode>().is_err());
        let m: FrictionMode = serde_json::from_str("\"auto\"").unwrap();
        assert_eq!(m, FrictionMode::Auto);
        let m: FrictionMode = serde_json::from_str("1.5").unwrap();
        assert_eq!(m, FrictionMode::Told(1.5));
        let m: FrictionMode = serde_json::from_str(r#"{"fixed": 1.5}"#).unwrap();
        assert_eq!(m, FrictionMode::Fixed(1.5));
        for m in [
            FrictionMode::Told(1.5),
            FrictionMode::Fixed(0.25),
            FrictionMode::Auto,
        ] {
            let text = serde_json::to_string(&m).unwrap();
            assert_eq!(
                serde_json::from_str::<FrictionMode>(&text).unwrap(),
                m,
                "{text}"
            );
        }
        assert!(serde_json::from_str::<FrictionMode>(r#"{"fixed": 1.5, "x": 1}"#).is_err());
    }

    /// Every range of a vehicle and its detector, with the names a request spells.
    fn every_range() -> Vec<(String, Range)> {
        fn of<T: Ranged>(prefix: &str, out: &mut Vec<(String, Range)>) {
            for p in T::PARAMETERS {
                let name = if prefix.is_empty() {
                    p.name.to_string()
                } else {
                    format!("{prefix}.{}", p.name)
                };
                out.push((name, p.range));
            }
        }
        let mut out = Vec::new();
        of::<DetectorConfig>("detector", &mut out);
        of::<ObserverPoles>("detector.poles", &mut out);
        of::<ThresholdModel>("detector.threshold_model", &mut out);
        of::<crate::dynamics::NoiseModel>("detector.threshold_model.noise", &mut out);
        of::<Holds>("detector.holds", &mut out);
        of::<FrictionConfig>("detector.friction_estimator", &mut out);
        of::<SampleLimits>("detector.limits", &mut out);
        of::<VehicleParams>("params", &mut out);
        out
    }

    /// Sets `path` (`a.b[2]`) in a JSON object.
    fn set(v: &mut serde_json::Value, path: &str, x: f64) {
        let (field, rest) = path.split_once('.').unwrap_or((path, ""));
        let (key, index) = match field.split_once('[') {
            Some((k, i)) => (k, Some(i.trim_end_matches(']').parse::<usize>().unwrap())),
            None => (field, None),
        };
        let slot = &mut v[key];
        if rest.is_empty() {
            match index {
                Some(i) => {
                    if slot.is_null() {
                        *slot = serde_json::json!([1.0, 1.0, 1.0, 1.0]);
                    }
                    slot[i] = x.into();
                }
                None => *slot = x.into(),
            }
        } else {
            set(slot, rest, x);
        }
    }

    /// The ends of each range, and log-uniform values between them.
    fn draw(r: &Range, rng: &mut crate::sim::Rng) -> f64 {
        let lo = if r.lo_open { r.lo.next_up() } else { r.lo };
        match rng.next_u64() % 4 {
            0 => lo,
            1 => r.hi,
            _ if lo > 0.0 => lo * (r.hi / lo).powf(rng.uniform()),
            _ if r.hi < 0.0 => r.hi * (lo / r.hi).powf(rng.uniform()),
            _ => lo + (r.hi - lo) * rng.uniform(),
        }
    }

    #[test]
    fn every_configuration_within_the_ranges_builds_a_detector_that_can_alarm() {
        use crate::sim::trajectory::Trajectory;
        use crate::sim::{Rng, SimConfig, Simulator};
        let mut sim = SimConfig::new(Trajectory::turning_circle(2.0, 1.0));
        sim.duration = 3.0;
        let samples: Vec<_> = Simulator::new(sim).map(|r| r.sample).collect();
        let ranges = every_range();
        let mut rng = Rng::new(11);
        for trial in 0..300 {
            let mut v = serde_json::json!({
                "detector": DetectorConfig::default(),
                "params": VehicleParams::default(),
            });
            for (name, r) in &ranges {
                set(&mut v, name, draw(r, &mut rng));
            }
            if rng.next_u64().is_multiple_of(2) {
                v["detector"]["thresholds"] = serde_json::Value::Null;
            }
            let mode = if trial % 3 == 0 {
                FrictionMode::Auto
            } else {
                FrictionMode::Fixed(draw(&VehicleParams::FRICTION, &mut rng))
            };
            let config: DetectorConfig = serde_json::from_value(v["detector"].clone()).unwrap();
            let params: VehicleParams = serde_json::from_value(v["params"].clone()).unwrap();
            let mut det = super::super::Detector::with_friction(params, config, mode)
                .unwrap_or_else(|e| panic!("trial {trial}: {e}\n{v:#}"));
            for s in &samples {
                let _ = det.push(s);
            }
            let (r, th) = (det.residuals(), det.thresholds());
            assert!(
                det.resets() == 0 && r.iter().chain(&th).all(|x| x.is_finite()),
                "trial {trial}: residuals {r:?}, thresholds {th:?}, resets {}\n{v:#}",
                det.resets()
            );
            assert!(
                th.iter().all(|d| *d > 0.0),
                "trial {trial}: thresholds {th:?}"
            );
        }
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
