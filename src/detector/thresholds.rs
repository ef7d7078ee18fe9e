//! Default thresholds δ_j, derived from the sensor noise and the friction uncertainty.
//!
//! With the exact-cancellation design, the output error of observer j in a fault-free run is
//!
//! ```text
//! e_j = y - C x̂_j ≈ n_pos  (sensor noise, high-passed by the observer, then low-passed by the
//!                            residual filter)
//!                 + position response of ė = N e + P_j ΔA x  (friction mismatch, ΔA = A(β) - Ā(β̄))
//! ```
//!
//! The mismatch drives only the velocity rows, with magnitude at most
//! `a = Δβ (v_max/m + ‖P_j[4..5, 6]‖ θ̇_max / I)`, `‖P_j[4..5, 6]‖ = 1/(√2 m R h)`, and the DC gain
//! of a position block `[[-l1, 1], [-l2, -β̄/m]]` from that row to the position is `1/(p1 p2)`.
//! The θ̇ component of e_j decays to zero (the sixth observer state has no input). So
//!
//! ```text
//! δ = n_σ · √(σ_x'² + σ_y'² + σ_θ'²) + margin · a / (p1 p2)
//! σ' = σ · √(α / (2 - α)),  α = 1 - e^{-Δt/τ_r}  (white noise through the residual filter)
//! ```
//!
//! `calibrate` replaces these with thresholds measured on fault-free data.

use super::design::Design;
use crate::dynamics::{InvalidParameter, NoiseModel};
use serde::{Deserialize, Serialize};

/// What the default thresholds are derived from.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ThresholdModel {
    /// The sensor noise.
    pub noise: NoiseModel,
    /// |β - β̄| / β̄ the detector must tolerate with a fixed β̄.
    pub friction_uncertainty: f64,
    /// The same once the auto-friction estimator has converged.
    pub auto_friction_uncertainty: f64,
    /// The operating envelope: largest speed, m/s.
    pub max_speed: f64,
    /// The operating envelope: largest yaw rate, rad/s.
    pub max_yaw_rate: f64,
    /// Nominal sample rate, Hz (for the noise reduction of the residual filter).
    pub sample_rate: f64,
    /// Multiples of the filtered noise's standard deviation.
    pub n_sigma: f64,
    /// Safety factor on the friction-mismatch bias.
    pub margin: f64,
}

impl Default for ThresholdModel {
    fn default() -> Self {
        Self {
            noise: NoiseModel::default(),
            friction_uncertainty: 0.1,
            auto_friction_uncertainty: 0.01,
            max_speed: 1.0,
            max_yaw_rate: 1.0,
            sample_rate: 100.0,
            n_sigma: 5.0,
            margin: 1.5,
        }
    }
}

impl ThresholdModel {
    /// Checks every value against its meaningful range.
    pub fn validate(&self) -> Result<(), InvalidParameter> {
        let n = &self.noise;
        for (name, v) in [
            ("noise.x", n.x),
            ("noise.y", n.y),
            ("noise.theta", n.theta),
            ("noise.theta_dot", n.theta_dot),
            (
                "threshold_model.friction_uncertainty",
                self.friction_uncertainty,
            ),
            (
                "threshold_model.auto_friction_uncertainty",
                self.auto_friction_uncertainty,
            ),
            ("threshold_model.max_speed", self.max_speed),
            ("threshold_model.max_yaw_rate", self.max_yaw_rate),
            ("threshold_model.n_sigma", self.n_sigma),
            ("threshold_model.margin", self.margin),
        ] {
            InvalidParameter::non_negative(name, v)?;
        }
        InvalidParameter::positive("threshold_model.sample_rate", self.sample_rate)
    }

    /// δ_j for a design (the same for all four observers, which are symmetric), tolerating a
    /// relative friction error `friction_uncertainty`.
    pub fn thresholds(
        &self,
        design: &Design,
        residual_filter: f64,
        friction_uncertainty: f64,
    ) -> [f64; 4] {
        let dt = 1.0 / self.sample_rate;
        let alpha = super::zoh::Decay::new(residual_filter).gain(dt);
        let k = (alpha / (2.0 - alpha)).sqrt();
        let n = &self.noise;
        let noise = self.n_sigma * k * (n.x * n.x + n.y * n.y + n.theta * n.theta).sqrt();
        let p = &design.params;
        let dbeta = friction_uncertainty * design.beta_bar;
        let col = 1.0 / (std::f64::consts::SQRT_2 * p.mass * p.wheel_radius * p.h());
        let accel = dbeta * (self.max_speed / p.mass + col * self.max_yaw_rate / p.inertia);
        let [p1, p2] = design.poles.position;
        let delta = noise + self.margin * accel / (p1 * p2);
        // A floor keeps a noise-free, friction-exact configuration from alarming on rounding.
        [delta.max(1e-4); 4]
    }
}
