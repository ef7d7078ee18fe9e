//! Plausibility gates: what a sample must satisfy before it may touch the bank. A finite but
//! absurd value (x = 1e200, a torque of a meganewton-metre, a jump of a kilometre in 10 ms)
//! would otherwise poison the observers' state for good.

use crate::dynamics::Sample;
use crate::parameters::{Parameter, Range, Ranged};
use serde::{Deserialize, Serialize};

/// Positions beyond this, m, are not on this planet's roads.
pub const POSITION_BOUND: f64 = 1e7;

/// Physical bounds of a sample.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "server", derive(utoipa::ToSchema))]
#[serde(default, deny_unknown_fields)]
pub struct SampleLimits {
    /// A sample may be this many times `threshold_model.max_speed` (at least 1 m/s) away from
    /// the previous one per second of interval...
    pub speed_margin: f64,
    /// ...plus this, m (sensor noise and timestamp jitter).
    pub position_slack: f64,
    /// Largest plausible yaw rate, rad/s.
    pub max_yaw_rate: f64,
    /// Largest plausible commanded torque, N·m.
    pub max_torque: f64,
}

impl Default for SampleLimits {
    fn default() -> Self {
        Self {
            speed_margin: 5.0,
            position_slack: 0.5,
            max_yaw_rate: 20.0,
            max_torque: 50.0,
        }
    }
}

impl Ranged for SampleLimits {
    const PARAMETERS: &'static [Parameter<Self>] = &[
        Parameter {
            name: "speed_margin",
            value: |l| Some(l.speed_margin),
            range: Range::closed(0.1, 1000.0, "0.1 to 1000"),
        },
        Parameter {
            name: "position_slack",
            value: |l| Some(l.position_slack),
            range: Range::closed(0.0, 1e4, "0 to 10,000 m"),
        },
        Parameter {
            name: "max_yaw_rate",
            value: |l| Some(l.max_yaw_rate),
            range: Range::closed(0.1, 1000.0, "0.1 to 1000 rad/s"),
        },
        Parameter {
            name: "max_torque",
            value: |l| Some(l.max_torque),
            range: Range::closed(0.1, 1e5, "0.1 to 100,000 N·m"),
        },
    ];
}

/// Why a finite sample is not believable.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum Implausible {
    /// A position coordinate beyond [`POSITION_BOUND`].
    #[error("position {0} m is beyond ±{POSITION_BOUND} m")]
    Position(f64),
    /// Farther from the previous sample than the vehicle can travel in the interval.
    #[error("position jumped {distance:.3} m in {dt} s (at most {limit:.3} m is plausible)")]
    Jump {
        /// m
        distance: f64,
        /// s
        dt: f64,
        /// m
        limit: f64,
    },
    /// A yaw rate beyond `limits.max_yaw_rate`.
    #[error("yaw rate {0} rad/s is beyond the limit")]
    YawRate(f64),
    /// A torque beyond `limits.max_torque`.
    #[error("torque {value} N·m on actuator {actuator} is beyond the limit")]
    Torque {
        /// 1..4
        actuator: usize,
        /// N·m
        value: f64,
    },
}

impl SampleLimits {
    /// Whether `s` is finite and meets every bound of [`Self::check`]: one test for the common
    /// case, which says nothing of what failed. Every comparison is of floating-point numbers
    /// (a NaN or an infinity fails `|x| ≤ bound`, and `|x| ≤ f64::MAX` is finiteness), so
    /// that the test stays in the vector registers the sample is loaded into.
    #[inline(always)]
    pub fn admits(&self, s: &Sample) -> bool {
        let (y, tau) = (s.y.map(f64::abs), s.tau.map(f64::abs));
        // θ only needs to be finite.
        let bound = [POSITION_BOUND, POSITION_BOUND, f64::MAX, self.max_yaw_rate];
        let mut within = s.t.abs() <= f64::MAX;
        for k in 0..4 {
            within &= (y[k] <= bound[k]) & (tau[k] <= self.max_torque);
        }
        within
    }

    /// The bounds any sample must meet on its own, and which one a finite sample fails first
    /// ([`Self::admits`] is the test for the common case).
    pub fn check(&self, s: &Sample) -> Result<(), Implausible> {
        for v in [s.y[0], s.y[1]] {
            if v.abs() > POSITION_BOUND {
                return Err(Implausible::Position(v));
            }
        }
        if s.y[3].abs() > self.max_yaw_rate {
            return Err(Implausible::YawRate(s.y[3]));
        }
        if let Some(j) = s.tau.iter().position(|t| t.abs() > self.max_torque) {
            return Err(Implausible::Torque {
                actuator: j + 1,
                value: s.tau[j],
            });
        }
        Ok(())
    }

    /// The move from the previous position (x, y) over `dt`, for a vehicle of this top speed.
    pub fn check_jump(
        &self,
        from: [f64; 2],
        to: [f64; 2],
        dt: f64,
        max_speed: f64,
    ) -> Result<(), Implausible> {
        // The coordinates are within POSITION_BOUND: the squares cannot overflow. Squared, so
        // that the common case takes no square root.
        let (dx, dy) = (to[0] - from[0], to[1] - from[1]);
        let limit = self.speed_margin * max_speed.max(1.0) * dt + self.position_slack;
        let d2 = dx * dx + dy * dy;
        if d2 > limit * limit {
            return Err(Implausible::Jump {
                distance: d2.sqrt(),
                dt,
                limit,
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn absurd_values_are_refused_and_plausible_ones_pass() {
        let l = SampleLimits::default();
        let ok = Sample {
            t: 0.0,
            y: [3.0, -2.0, 0.5, 1.0],
            tau: [0.5, -0.2, 0.1, 0.0],
        };
        assert_eq!(l.check(&ok), Ok(()));
        let mut s = ok;
        s.y[0] = 1e200;
        assert!(matches!(l.check(&s), Err(Implausible::Position(_))));
        let mut s = ok;
        s.tau[2] = -1e6;
        assert_eq!(
            l.check(&s),
            Err(Implausible::Torque {
                actuator: 3,
                value: -1e6
            })
        );
        assert!(l.check_jump([0.0, 0.0], [0.03, 0.0], 0.01, 3.0).is_ok());
        assert!(l.check_jump([0.0, 0.0], [5.0, 0.0], 0.01, 3.0).is_err());
        // A second of dead reckoning at 4 m/s with the envelope set at 1 m/s still passes.
        assert!(l.check_jump([0.0, 0.0], [4.0, 0.0], 1.0, 1.0).is_ok());
    }
}
