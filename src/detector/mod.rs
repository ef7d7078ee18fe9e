//! The detector: observer bank, residuals, arming, isolation, alarms and friction estimation for
//! one vehicle, fed one sample at a time. No I/O, no allocation per sample; the server, the CLI
//! and a robot's own code use exactly this.
//!
//! ```no_run
//! use ugv_fdi::detector::{Detector, DetectorConfig};
//! use ugv_fdi::dynamics::{Sample, VehicleParams};
//!
//! let mut det = Detector::new(VehicleParams::default(), DetectorConfig::default()).unwrap();
//! let step = det.push(&Sample { t: 0.0, y: [0.0, 0.0, 0.0, 0.0], tau: [0.0; 4] }).unwrap();
//! for e in step.events.iter() { println!("{:?} {:?} at {}", e.transition, e.kind, e.t); }
//! ```

#![warn(missing_docs)]

pub mod bank;
mod config;
pub mod decision;
pub mod design;
pub mod discretize;
pub mod friction;
mod thresholds;
pub mod zoh;

pub use config::{DetectorConfig, FrictionMode, InvalidFriction};
pub use decision::{AlarmEvent, Events, Holds, Isolation, Transition};
pub use design::{Design, ObserverPoles, Polytope};
pub use thresholds::ThresholdModel;

use crate::alarm::AlarmKind;
use crate::dynamics::{InvalidParameter, Sample, VehicleParams, unwrap_angle};
use bank::ObserverBank;
use decision::{AlarmLogic, classify};
use friction::FrictionRls;
use nalgebra::Vector4;
use serde::{Deserialize, Serialize};
use zoh::Decay;

/// Where the detector is in its life cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DetectorState {
    /// Not armed: starting, after a gap, or (auto friction) still estimating.
    Initializing,
    /// Armed, and no alarm is active.
    Healthy,
    /// An actuator fault is raised on this actuator.
    Fault(u8),
    /// All four residuals are high: a fault that cannot be isolated is raised.
    Unisolated,
}

/// Why a sample was refused. A refused sample changes nothing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum SampleError {
    /// A NaN or an infinity.
    #[error("sample contains a NaN or infinite number")]
    NotFinite,
    /// The sample's time is not after the last accepted one.
    #[error("sample time is not after the previous sample's")]
    TimeNotIncreasing,
}

/// What one sample produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    /// Filtered residuals r_j (γ_j when `residual_filter` is 0); zero on the sample that
    /// (re)starts the bank.
    pub residuals: [f64; 4],
    /// `r_j > δ_j`.
    pub signature: [bool; 4],
    /// Whether alarms can be raised (the bank has settled since its last start).
    pub armed: bool,
    /// The alarm transitions this sample caused.
    pub events: Events,
}

#[derive(Debug, Clone, Copy)]
struct Previous {
    t: f64,
    y: Vector4<f64>,
    tau: Vector4<f64>,
}

/// The per-vehicle detector.
#[derive(Debug, Clone)]
pub struct Detector {
    params: VehicleParams,
    config: DetectorConfig,
    mode: FrictionMode,
    thresholds: [f64; 4],
    bank: ObserverBank,
    friction: FrictionRls,
    friction_armed: bool,
    /// β̄ follows β̂ through this first-order filter; the design follows it in steps.
    friction_target: f64,
    logic: AlarmLogic,
    prev: Option<Previous>,
    filtered: [Vector4<f64>; 4],
    residual_decay: Decay,
    adapt_decay: Decay,
    residuals: [f64; 4],
    warmup_since: f64,
    settled_since: Option<f64>,
    armed: bool,
    samples: u64,
}

impl Detector {
    /// Builds a detector with β̄ = `params.friction`.
    pub fn new(params: VehicleParams, config: DetectorConfig) -> Result<Self, InvalidParameter> {
        Self::with_friction(params, config, FrictionMode::Fixed(params.friction))
    }

    /// Builds a detector that knows friction as `mode` says; with [`FrictionMode::Auto`],
    /// `params.friction` is the starting guess.
    pub fn with_friction(
        mut params: VehicleParams,
        config: DetectorConfig,
        mode: FrictionMode,
    ) -> Result<Self, InvalidParameter> {
        if let FrictionMode::Fixed(b) = mode {
            params.friction = b;
        }
        params.validate()?;
        config.validate()?;
        let design = Design::new(params, params.friction, config.poles);
        let mut det = Self {
            params,
            config,
            mode,
            thresholds: [0.0; 4],
            bank: ObserverBank::new(design),
            friction: FrictionRls::new(config.friction_estimator, params.mass, params.inertia),
            friction_armed: mode != FrictionMode::Auto,
            friction_target: params.friction,
            logic: AlarmLogic::new(config.holds),
            prev: None,
            filtered: [Vector4::zeros(); 4],
            residual_decay: Decay::new(config.residual_filter),
            adapt_decay: Decay::new(config.friction_adapt_time),
            residuals: [0.0; 4],
            warmup_since: 0.0,
            settled_since: None,
            armed: false,
            samples: 0,
        };
        det.update_thresholds();
        Ok(det)
    }

    /// Thresholds from the configuration, or derived for the current β̄ (see [`ThresholdModel`]);
    /// in auto mode with the tolerance of a converged estimate.
    fn update_thresholds(&mut self) {
        let m = &self.config.threshold_model;
        let beta_bar = self.bank.design().beta_bar.max(1e-3);
        let uncertainty = match (self.mode, self.friction.std_error()) {
            // Three standard errors of the estimate, but never below the configured tolerance.
            (FrictionMode::Auto, Some(se)) if self.friction_armed => {
                m.auto_friction_uncertainty.max(3.0 * se / beta_bar)
            }
            _ => m.friction_uncertainty,
        };
        self.thresholds = self.config.thresholds.unwrap_or_else(|| {
            m.thresholds(self.bank.design(), self.config.residual_filter, uncertainty)
        });
    }

    /// The vehicle's parameters, with the friction the observers use now.
    pub fn params(&self) -> &VehicleParams {
        &self.params
    }

    /// The configuration it was built with.
    pub fn config(&self) -> &DetectorConfig {
        &self.config
    }

    /// How friction is known.
    pub fn friction_mode(&self) -> FrictionMode {
        self.mode
    }

    /// The thresholds δ_j in use.
    pub fn thresholds(&self) -> [f64; 4] {
        self.thresholds
    }

    /// The residuals r_j of the last sample.
    pub fn residuals(&self) -> [f64; 4] {
        self.residuals
    }

    /// The β̄ the observers currently use.
    pub fn friction_nominal(&self) -> f64 {
        self.bank.design().beta_bar
    }

    /// The least-squares estimate β̂, once there has been excitation.
    pub fn friction_estimate(&self) -> Option<f64> {
        self.friction.estimate()
    }

    /// The standard error of β̂.
    pub fn friction_std_error(&self) -> Option<f64> {
        self.friction.std_error()
    }

    /// Whether β̂ has converged.
    pub fn friction_converged(&self) -> bool {
        self.friction.converged()
    }

    /// Whether alarms can be raised.
    pub fn is_armed(&self) -> bool {
        self.armed
    }

    /// Samples accepted since the detector was built.
    pub fn samples(&self) -> u64 {
        self.samples
    }

    /// The last accepted measurement `[x, y, θ, θ̇]` (θ unwrapped).
    pub fn last_output(&self) -> Option<[f64; 4]> {
        self.prev.map(|p| p.y.into())
    }

    /// Vehicle time of the last accepted sample.
    pub fn last_time(&self) -> Option<f64> {
        self.prev.map(|p| p.t)
    }

    /// The alarm raised now, if any.
    pub fn active_alarm(&self) -> Option<AlarmKind> {
        self.logic.active()
    }

    /// Where the detector is in its life cycle.
    pub fn state(&self) -> DetectorState {
        match self.logic.active() {
            Some(AlarmKind::Actuator(j)) => DetectorState::Fault(j),
            Some(AlarmKind::Unisolated | AlarmKind::Stale) => DetectorState::Unisolated,
            None if self.armed => DetectorState::Healthy,
            None => DetectorState::Initializing,
        }
    }

    /// The state estimate of observer j (0-based) for the last sample.
    pub fn estimate(&self, j: usize) -> Option<nalgebra::Vector6<f64>> {
        self.prev.map(|p| self.bank.estimate(j, &p.y))
    }

    /// Feeds one sample. A refused sample leaves the detector exactly as it was.
    pub fn push(&mut self, s: &Sample) -> Result<Step, SampleError> {
        if !s.is_finite() {
            return Err(SampleError::NotFinite);
        }
        if let Some(p) = self.prev
            && s.t <= p.t
        {
            return Err(SampleError::TimeNotIncreasing);
        }
        let mut y = Vector4::from(s.y);
        let tau = Vector4::from(s.tau);
        self.samples += 1;

        let Some(prev) = self.prev.filter(|p| s.t - p.t <= self.config.gap_limit) else {
            if let Some(p) = self.prev {
                y[2] = unwrap_angle(y[2], p.y[2]);
            }
            self.restart(s.t, &y, &tau);
            return Ok(self.step([false; 4], Events::default()));
        };
        y[2] = unwrap_angle(y[2], prev.y[2]);
        let dt = s.t - prev.t;

        // Inputs held over the interval at their mid-point values: τ was constant over it, and
        // the mid-point of y and θ is second-order accurate for the rest.
        let mid = (prev.y + y) * 0.5;
        let u = self.bank.propagate(dt, &prev.tau, &mid);
        self.prev = Some(Previous { t: s.t, y, tau });

        let errors = self.bank.output_errors(&y);
        let alpha = self.residual_decay.gain(dt);
        for (f, e) in self.filtered.iter_mut().zip(errors) {
            *f += (e - *f) * alpha;
        }
        self.residuals = std::array::from_fn(|j| self.filtered[j].norm());
        let signature = std::array::from_fn(|j| self.residuals[j] > self.thresholds[j]);

        let healthy = self.logic.active().is_none() && (!self.armed || !signature.contains(&true));
        self.friction.update(dt, &mid, &y, &u, healthy);

        let mut events = Events::default();
        if self.armed {
            events = self
                .logic
                .update(s.t, classify(signature), self.residuals, self.thresholds);
            if self.mode == FrictionMode::Auto && healthy {
                self.adapt_friction(dt);
            }
        } else {
            self.try_arm(s.t);
        }
        Ok(self.step(signature, events))
    }

    fn step(&self, signature: [bool; 4], events: Events) -> Step {
        Step {
            residuals: self.residuals,
            signature,
            armed: self.armed,
            events,
        }
    }

    fn restart(&mut self, t: f64, y: &Vector4<f64>, tau: &Vector4<f64>) {
        self.bank.reset(y);
        let u = self.params.accel_matrix(y[2]) * tau;
        self.friction.reset(y, &u);
        self.filtered = [Vector4::zeros(); 4];
        self.residuals = [0.0; 4];
        self.logic.interrupt();
        self.armed = false;
        self.warmup_since = t;
        self.settled_since = None;
        self.prev = Some(Previous {
            t,
            y: *y,
            tau: *tau,
        });
    }

    fn try_arm(&mut self, t: f64) {
        if !self.friction_armed {
            if !self.friction.converged() {
                return;
            }
            self.friction_armed = true;
            if let Some(b) = self.friction.estimate() {
                self.set_nominal_friction(b);
            }
            self.settled_since = None;
        }
        let settled =
            (0..4).all(|j| self.residuals[j] < self.config.settle_fraction * self.thresholds[j]);
        self.settled_since = if settled {
            self.settled_since.or(Some(t))
        } else {
            None
        };
        let min_warmup = 5.0 * self.config.poles.slowest_time_constant();
        let since = t - self.warmup_since;
        let settled_long = self
            .settled_since
            .is_some_and(|s0| t - s0 >= self.config.settle_time);
        if (since >= min_warmup && settled_long) || since >= self.config.max_warmup {
            self.armed = true;
        }
    }

    fn adapt_friction(&mut self, dt: f64) {
        let Some(b) = self.friction.estimate().filter(|b| *b >= 0.0) else {
            return;
        };
        let a = self.adapt_decay.gain(dt);
        self.friction_target += a * (b - self.friction_target);
        // Redesigning is cheap, but there is no reason to do it for changes far below what the
        // thresholds can see.
        let current = self.bank.design().beta_bar;
        if (self.friction_target - current).abs() > 1e-3 * current.max(0.05) {
            self.set_nominal_friction(self.friction_target);
        }
    }

    fn set_nominal_friction(&mut self, beta_bar: f64) {
        self.params.friction = beta_bar;
        self.friction_target = beta_bar;
        self.bank
            .set_design(Design::new(self.params, beta_bar, self.config.poles));
        self.update_thresholds();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refused_samples_change_nothing() {
        let mut d = Detector::new(VehicleParams::default(), DetectorConfig::default()).unwrap();
        let s = |t| Sample {
            t,
            y: [0.0; 4],
            tau: [0.0; 4],
        };
        d.push(&s(0.0)).unwrap();
        d.push(&s(0.01)).unwrap();
        assert_eq!(d.push(&s(0.01)), Err(SampleError::TimeNotIncreasing));
        assert_eq!(d.push(&s(0.005)), Err(SampleError::TimeNotIncreasing));
        let mut bad = s(0.02);
        bad.y[1] = f64::NAN;
        assert_eq!(d.push(&bad), Err(SampleError::NotFinite));
        assert_eq!(d.samples(), 2);
        assert_eq!(d.last_time(), Some(0.01));
    }
}
