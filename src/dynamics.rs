//! Vehicle model of a four-mecanum-wheel UGV with viscous wheel friction (paper eq. 1-7).
//!
//! State `x = [x, y, θ, ẋ, ẏ, θ̇]` in the world frame, input `τ ∈ R⁴` (wheel torques, wheels
//! numbered 1..4 as in the paper), additive actuator fault `w ∈ R⁴`, output `y = C x`:
//!
//! ```text
//! ẋ = A(β) x + B(θ) (τ + w)                         (1)
//! A: rows 1-3 = [0 | I₃];  A[4,4] = A[5,5] = -β/m;  A[6,6] = -β/I      (3)
//! B rows 4-6 = [ρ2  ρ1  ρ2  ρ1; ρ1 -ρ2  ρ1 -ρ2; h -h -h h]            (4)
//! ρ1 = (cos θ + sin θ)/(2mR),  ρ2 = (cos θ - sin θ)/(2mR)               (5)
//! h = (a + b)/(2 I R)                                                   (6)
//! y = [x, y, θ, θ̇]                                                      (7)
//! ```
//!
//! The extracted paper prints B with five rows; it is 6×4 with rows 1-3 zero (method notes).
//!
//! Also here: what a vehicle measures ([`Sample`]), how noisy it is ([`NoiseModel`]), and the
//! angle conventions (yaw arrives wrapped, the observers need it continuous).

#![warn(missing_docs)]

use crate::parameters::{InvalidParameter, Parameter, Range, Ranged};
use nalgebra::{Matrix3x4, Matrix4x6, Matrix6, Matrix6x4, Vector4, Vector6};
use serde::{Deserialize, Serialize};
use std::f64::consts::{PI, TAU};

/// One measurement: vehicle time (s), `y = [x, y, θ, θ̇]` (m, m, rad, rad/s) and the commanded
/// wheel torques (N·m).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "server", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct Sample {
    /// Vehicle time, s.
    pub t: f64,
    /// `[x, y, θ, θ̇]`: the output y = C x of eq. 7.
    #[cfg_attr(feature = "server", schema(min_items = 4, max_items = 4))]
    pub y: [f64; 4],
    /// Commanded wheel torques τ1..τ4, N·m.
    #[cfg_attr(feature = "server", schema(min_items = 4, max_items = 4))]
    pub tau: [f64; 4],
}

impl Sample {
    /// Every number is finite.
    pub fn is_finite(&self) -> bool {
        self.t.is_finite()
            && self.y.iter().all(|v| v.is_finite())
            && self.tau.iter().all(|v| v.is_finite())
    }
}

/// What a sample's torques are, when the robot controls faster than it streams.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "server", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
#[cfg_attr(feature = "tools", derive(clap::ValueEnum))]
pub enum TorqueMeaning {
    /// The command issued at the sample's time, held until the next sample (a robot that
    /// streams at its control rate).
    #[default]
    Point,
    /// The mean of the commands applied over the interval the sample closes, since the
    /// previous sample (a robot that controls at 100 Hz and streams at 10-50 Hz).
    IntervalMean,
}

/// Standard deviations of the sensor noise on y = [x, y, θ, θ̇].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "server", derive(utoipa::ToSchema))]
#[serde(default, deny_unknown_fields)]
pub struct NoiseModel {
    /// m
    pub x: f64,
    /// m
    pub y: f64,
    /// rad
    pub theta: f64,
    /// rad/s
    pub theta_dot: f64,
}

impl Default for NoiseModel {
    fn default() -> Self {
        Self {
            x: 0.005,
            y: 0.005,
            theta: 0.002,
            theta_dot: 0.005,
        }
    }
}

// A noise this large would make every threshold infinite: a detector unable to alarm.
impl Ranged for NoiseModel {
    const PARAMETERS: &'static [Parameter<Self>] = &[
        Parameter {
            name: "x",
            value: |n| Some(n.x),
            range: Range::closed(0.0, 10.0, "0 to 10 m"),
        },
        Parameter {
            name: "y",
            value: |n| Some(n.y),
            range: Range::closed(0.0, 10.0, "0 to 10 m"),
        },
        Parameter {
            name: "theta",
            value: |n| Some(n.theta),
            range: Range::closed(0.0, PI, "0 to π rad"),
        },
        Parameter {
            name: "theta_dot",
            value: |n| Some(n.theta_dot),
            range: Range::closed(0.0, 100.0, "0 to 100 rad/s"),
        },
    ];
}

impl NoiseModel {
    /// `[σ_x, σ_y, σ_θ, σ_θ̇]`.
    pub fn sigma(&self) -> [f64; 4] {
        [self.x, self.y, self.theta, self.theta_dot]
    }
}

/// Physical parameters of one vehicle. Defaults are the paper's Table 3.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VehicleParams {
    /// m, kg
    pub mass: f64,
    /// I, yaw moment of inertia, kg·m²
    pub inertia: f64,
    /// R, m
    pub wheel_radius: f64,
    /// a, half the track width (2a = vehicle width), m
    pub half_width: f64,
    /// b, half the wheelbase (2b = vehicle length), m
    pub half_length: f64,
    /// β, viscous friction coefficient (N·s/m translational, N·m·s/rad in yaw)
    pub friction: f64,
}

impl Default for VehicleParams {
    fn default() -> Self {
        Self {
            mass: 6.0,
            inertia: 0.0945,
            wheel_radius: 0.05,
            half_width: 0.11,
            half_length: 0.18,
            friction: 1.2,
        }
    }
}

impl VehicleParams {
    /// m.
    pub const MASS: Range = Range::closed(0.1, 1e4, "0.1 to 10,000 kg");
    /// I.
    pub const INERTIA: Range = Range::closed(1e-4, 1e5, "0.0001 to 100,000 kg·m²");
    /// R.
    pub const WHEEL_RADIUS: Range = Range::closed(0.005, 2.0, "0.005 to 2 m");
    /// a and b.
    pub const HALF_SIZE: Range = Range::closed(0.01, 10.0, "0.01 to 10 m");
    /// β.
    pub const FRICTION: Range = Range::closed(0.0, 100.0, "0 to 100 N·m·s/rad");
}

impl Ranged for VehicleParams {
    const PARAMETERS: &'static [Parameter<Self>] = &[
        Parameter {
            name: "mass",
            value: |p| Some(p.mass),
            range: Self::MASS,
        },
        Parameter {
            name: "inertia",
            value: |p| Some(p.inertia),
            range: Self::INERTIA,
        },
        Parameter {
            name: "wheel_radius",
            value: |p| Some(p.wheel_radius),
            range: Self::WHEEL_RADIUS,
        },
        Parameter {
            name: "half_width",
            value: |p| Some(p.half_width),
            range: Self::HALF_SIZE,
        },
        Parameter {
            name: "half_length",
            value: |p| Some(p.half_length),
            range: Self::HALF_SIZE,
        },
        Parameter {
            name: "friction",
            value: |p| Some(p.friction),
            range: Self::FRICTION,
        },
    ];
}

/// Signs of the yaw row of B: `B[6, j] = YAW_SIGN[j] · h`.
pub const YAW_SIGN: [f64; 4] = [1.0, -1.0, -1.0, 1.0];

impl VehicleParams {
    /// Checks that every parameter is within the range of a wheeled ground vehicle: from a
    /// desk robot to a 10-tonne platform. Outside it the observers' design stops being
    /// finite (a wheel radius of 1e-320 m, a friction of 1e308) long before it stops being
    /// positive.
    pub fn validate(&self) -> Result<(), InvalidParameter> {
        self.check_ranges("")
    }

    /// h = (a + b) / (2 I R), eq. 6.
    pub fn h(&self) -> f64 {
        (self.half_width + self.half_length) / (2.0 * self.inertia * self.wheel_radius)
    }

    /// (ρ1, ρ2) of eq. 5.
    pub fn rho(&self, theta: f64) -> (f64, f64) {
        self.rho_sin_cos(crate::trig::sin_cos(theta))
    }

    /// (ρ1, ρ2) of eq. 5 from (sin θ, cos θ).
    pub fn rho_sin_cos(&self, (s, c): (f64, f64)) -> (f64, f64) {
        let k = 2.0 * self.mass * self.wheel_radius;
        ((c + s) / k, (c - s) / k)
    }

    /// Rows 4-6 of B(θ): the map from wheel torques to world-frame accelerations [ẍ, ÿ, θ̈].
    pub fn accel_matrix(&self, theta: f64) -> Matrix3x4<f64> {
        let (r1, r2) = self.rho(theta);
        self.accel_matrix_rho(r1, r2)
    }

    /// [`Self::accel_matrix`] from (ρ1, ρ2), for callers that already have them.
    pub fn accel_matrix_rho(&self, r1: f64, r2: f64) -> Matrix3x4<f64> {
        let h = self.h();
        Matrix3x4::new(r2, r1, r2, r1, r1, -r2, r1, -r2, h, -h, -h, h)
    }

    /// B(θ), eq. 4 (6×4, rows 1-3 zero).
    pub fn input_matrix(&self, theta: f64) -> Matrix6x4<f64> {
        let mut b = Matrix6x4::zeros();
        b.fixed_view_mut::<3, 4>(3, 0)
            .copy_from(&self.accel_matrix(theta));
        b
    }

    /// ∂B/∂θ: with dρ1/dθ = ρ2 and dρ2/dθ = -ρ1, so that Ḃ = ∂B/∂θ · θ̇.
    pub fn input_matrix_dtheta(&self, theta: f64) -> Matrix6x4<f64> {
        let (r1, r2) = self.rho(theta);
        let (d1, d2) = (r2, -r1);
        let mut b = Matrix6x4::zeros();
        b.fixed_view_mut::<2, 4>(3, 0)
            .copy_from(&nalgebra::Matrix2x4::new(d2, d1, d2, d1, d1, -d2, d1, -d2));
        b
    }

    /// A(β), eq. 3, for a given friction coefficient.
    pub fn system_matrix(&self, beta: f64) -> Matrix6<f64> {
        let mut a = Matrix6::zeros();
        a[(0, 3)] = 1.0;
        a[(1, 4)] = 1.0;
        a[(2, 5)] = 1.0;
        a[(3, 3)] = -beta / self.mass;
        a[(4, 4)] = -beta / self.mass;
        a[(5, 5)] = -beta / self.inertia;
        a
    }

    /// ẋ = A(β) x + B(θ) τ_actual, eq. 1, where τ_actual already includes any fault.
    pub fn derivative(&self, x: &Vector6<f64>, torque: &Vector4<f64>) -> Vector6<f64> {
        let acc = self.accel_matrix(x[2]) * torque;
        let f = self.friction;
        Vector6::new(
            x[3],
            x[4],
            x[5],
            acc[0] - f / self.mass * x[3],
            acc[1] - f / self.mass * x[4],
            acc[2] - f / self.inertia * x[5],
        )
    }

    /// One classical Runge-Kutta 4 step of length `dt` with the torque held constant.
    pub fn rk4_step(&self, x: &Vector6<f64>, torque: &Vector4<f64>, dt: f64) -> Vector6<f64> {
        let k1 = self.derivative(x, torque);
        let k2 = self.derivative(&(x + k1 * (dt / 2.0)), torque);
        let k3 = self.derivative(&(x + k2 * (dt / 2.0)), torque);
        let k4 = self.derivative(&(x + k3 * dt), torque);
        x + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (dt / 6.0)
    }
}

/// C of eq. 7: the measured outputs are x, y, θ and θ̇.
pub fn output_matrix() -> Matrix4x6<f64> {
    let mut c = Matrix4x6::zeros();
    c[(0, 0)] = 1.0;
    c[(1, 1)] = 1.0;
    c[(2, 2)] = 1.0;
    c[(3, 5)] = 1.0;
    c
}

/// C x without a matrix product.
pub fn measure(x: &Vector6<f64>) -> Vector4<f64> {
    Vector4::new(x[0], x[1], x[2], x[5])
}

/// How an actuator fault evolves after its onset.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "profile", rename_all = "snake_case")]
pub enum FaultProfile {
    /// A constant additive torque, N·m.
    Bias {
        /// N·m
        magnitude: f64,
    },
    /// An additive torque growing at `rate` N·m/s from the onset, saturating at `limit` N·m.
    Ramp {
        /// N·m/s
        rate: f64,
        /// N·m (of either sign)
        limit: f64,
    },
    /// The wheel delivers only `(1 - fraction)` of the commanded torque.
    LossOfEffectiveness {
        /// 0..1
        fraction: f64,
    },
    /// The wheel delivers no torque at all.
    StuckAtZero,
}

/// An additive fault on one actuator: `w_j(t)` of eq. 1.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ActuatorFault {
    /// 1..4, as numbered in the paper.
    pub actuator: u8,
    /// Onset time, s.
    pub onset: f64,
    /// How it evolves after the onset.
    #[serde(flatten)]
    pub profile: FaultProfile,
}

impl ActuatorFault {
    /// A constant bias of `magnitude` N·m on `actuator` from `onset` s.
    pub fn bias(actuator: u8, onset: f64, magnitude: f64) -> Self {
        Self {
            actuator,
            onset,
            profile: FaultProfile::Bias { magnitude },
        }
    }

    /// The fault torque w (4-vector) at time `t` for the commanded torques `tau`.
    pub fn torque(&self, t: f64, tau: &Vector4<f64>) -> Vector4<f64> {
        let mut w = Vector4::zeros();
        if t < self.onset || !(1..=4).contains(&self.actuator) {
            return w;
        }
        let j = usize::from(self.actuator - 1);
        w[j] = match self.profile {
            FaultProfile::Bias { magnitude } => magnitude,
            FaultProfile::Ramp { rate, limit } => {
                let v = rate * (t - self.onset);
                if limit >= 0.0 {
                    v.min(limit)
                } else {
                    v.max(limit)
                }
            }
            FaultProfile::LossOfEffectiveness { fraction } => -fraction * tau[j],
            FaultProfile::StuckAtZero => -tau[j],
        };
        w
    }
}

/// The representative of `angle` closest to `reference` (yaw arrives wrapped; the observers
/// need it continuous).
pub fn unwrap_angle(angle: f64, reference: f64) -> f64 {
    angle - TAU * turns_between(angle, reference)
}

/// The whole turns [`unwrap_angle`] takes off `angle`.
#[inline(always)]
fn turns_between(angle: f64, reference: f64) -> f64 {
    ((angle - reference + PI) * (1.0 / TAU)).floor()
}

/// [`unwrap_angle`] with a guess of its whole turns (the previous sample's), and the turns it
/// took. The same number; but when the guess is right, on every sample but the one after a
/// wrap, the result does not wait for the floor that checks it: the check only decides a
/// branch. The detector's chain of dependent operations starts here.
#[inline(always)]
pub fn unwrap_angle_from(angle: f64, reference: f64, turns: f64) -> (f64, f64) {
    let k = turns_between(angle, reference);
    if k == turns {
        (angle - TAU * turns, turns)
    } else {
        unwrap_by(angle, k)
    }
}

/// `angle` less `turns` whole turns: out of line, so that [`unwrap_angle_from`] branches
/// rather than selects.
#[cold]
#[inline(never)]
fn unwrap_by(angle: f64, turns: f64) -> (f64, f64) {
    (angle - TAU * turns, turns)
}

/// θ wrapped to (-π, π].
pub fn wrap_angle(a: f64) -> f64 {
    let w = a.rem_euclid(TAU);
    if w > PI { w - TAU } else { w }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unwrap_follows_the_reference() {
        assert!((unwrap_angle(-3.1, 3.1) - (TAU - 3.1)).abs() < 1e-12);
        assert!((unwrap_angle(0.2, 12.7) - (0.2 + 2.0 * TAU)).abs() < 1e-12);
        assert_eq!(unwrap_angle(0.5, 0.4), 0.5);
        assert!((wrap_angle(3.0 * PI / 2.0) + PI / 2.0).abs() < 1e-12);
    }

    #[test]
    fn a_guess_of_the_turns_changes_nothing_but_the_path() {
        // Right, wrong and far-off guesses give unwrap_angle's bits and the turns it took.
        for i in 0..10_000 {
            // A grid of wrapped angles against references over eight turns either way, and
            // the points where the turns change.
            let angle = (i % 100) as f64 / 100.0 * TAU - PI;
            let reference = (i / 100) as f64 * 0.987 - 50.0 + if i % 7 == 0 { PI } else { 0.0 };
            let want = unwrap_angle(angle, reference);
            let turns = turns_between(angle, reference);
            for guess in [turns, turns - 1.0, turns + 1.0, 0.0, f64::NAN] {
                let (got, took) = unwrap_angle_from(angle, reference, guess);
                assert_eq!(got.to_bits(), want.to_bits(), "{angle} {reference} {guess}");
                assert_eq!(took, turns);
                assert!((got - reference).abs() <= PI + 1e-12);
            }
        }
    }

    #[test]
    fn invalid_parameters_name_the_field() {
        let p = VehicleParams {
            wheel_radius: 0.0,
            ..Default::default()
        };
        assert_eq!(p.validate().unwrap_err().name, "wheel_radius");
    }

    #[test]
    fn h_matches_independent_vectors() {
        let p = VehicleParams::default();
        assert!((p.h() - 30.687830687830687).abs() < 1e-12);
    }

    #[test]
    fn dtheta_is_the_derivative_of_b() {
        let p = VehicleParams::default();
        let th = 0.83;
        let eps = 1e-6;
        let fd = (p.input_matrix(th + eps) - p.input_matrix(th - eps)) / (2.0 * eps);
        assert!((fd - p.input_matrix_dtheta(th)).amax() < 1e-8);
    }

    #[test]
    fn free_decay_matches_exponential() {
        // With no torque the velocity decays as exp(-β t / m): an analytic check of A and RK4.
        let p = VehicleParams::default();
        let mut x = Vector6::new(0.0, 0.0, 0.0, 1.0, -0.5, 0.3);
        for _ in 0..1000 {
            x = p.rk4_step(&x, &Vector4::zeros(), 0.001);
        }
        let k = (-p.friction / p.mass).exp();
        assert!((x[3] - k).abs() < 1e-10);
        assert!((x[4] + 0.5 * k).abs() < 1e-10);
        assert!((x[5] - 0.3 * (-p.friction / p.inertia).exp()).abs() < 1e-9);
        assert!((x[0] - p.mass / p.friction * (1.0 - k)).abs() < 1e-10);
    }

    #[test]
    fn fault_profiles() {
        let tau = Vector4::new(0.1, 0.2, 0.3, 0.4);
        let bias = ActuatorFault::bias(3, 1.0, 0.25);
        assert_eq!(bias.torque(0.5, &tau), Vector4::zeros());
        assert_eq!(bias.torque(1.0, &tau)[2], 0.25);
        let ramp = ActuatorFault {
            actuator: 1,
            onset: 1.0,
            profile: FaultProfile::Ramp {
                rate: 0.1,
                limit: 0.3,
            },
        };
        assert!((ramp.torque(2.0, &tau)[0] - 0.1).abs() < 1e-12);
        assert!((ramp.torque(10.0, &tau)[0] - 0.3).abs() < 1e-12);
        let loe = ActuatorFault {
            actuator: 2,
            onset: 0.0,
            profile: FaultProfile::LossOfEffectiveness { fraction: 0.5 },
        };
        assert!((loe.torque(1.0, &tau)[1] + 0.1).abs() < 1e-12);
        let stuck = ActuatorFault {
            actuator: 4,
            onset: 0.0,
            profile: FaultProfile::StuckAtZero,
        };
        assert!((stuck.torque(1.0, &tau)[3] + 0.4).abs() < 1e-12);
    }
}
