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
//! for e in step.events(0.0).iter() { println!("{:?} {:?} at {}", e.transition, e.kind, e.t); }
//! ```

#![warn(missing_docs)]

pub mod bank;
mod config;
pub mod decision;
pub mod design;
pub mod discretize;
pub mod fault_fit;
pub mod friction;
mod gates;
#[cfg(feature = "snapshot")]
pub mod snapshot;
mod step;
pub mod thresholds;
#[cfg(target_arch = "x86_64")]
mod wide;
pub mod zoh;

pub use config::{DetectorConfig, FrictionMode, InvalidFriction};
pub use decision::{AlarmEvent, Events, Holds, Isolation, Transition};
pub use design::{Design, ObserverPoles, Polytope};
pub use fault_fit::Magnitude;
pub use friction::Excitation;
pub use gates::{Implausible, POSITION_BOUND, SampleLimits};
pub use step::Step;
pub use thresholds::ThresholdModel;

use crate::alarm::AlarmKind;
use crate::dynamics::{Sample, TorqueMeaning, VehicleParams, unwrap_angle, unwrap_angle_from};
use crate::parameters::InvalidParameter;
use bank::ObserverBank;
use decision::{AlarmLogic, classify_mask};
use friction::{Commanded, Fits, FrictionRls};
use nalgebra::{Vector3, Vector4};
use serde::{Deserialize, Serialize};
use thresholds::{MismatchBound, MotionRate, Schedule, inter_sample_factor};
use zoh::{Decay, Decays};

/// How often the fault fit is reviewed while an actuator alarm is active, s.
const REVIEW_EVERY: f64 = 1.0;
/// A fault's size, N·m, from which its alarm is held and compensated; a held fault found
/// smaller twice in a row has gone. Below it, a friction error of the prior's size can pass
/// for a torque.
const SIGNIFICANT_TORQUE: f64 = 0.05;

/// Whether a new fit `m` of a fault's size is worth an `updated` event after `old`: the first
/// one, a move of 3 % (or 0.01 N·m), or a standard error halved.
fn resizes(old: Option<Magnitude>, m: Magnitude) -> bool {
    old.is_none_or(|o| {
        (m.torque - o.torque).abs() >= (0.03 * o.torque.abs()).max(0.01) || m.std < 0.5 * o.std
    })
}

/// A forward clock jump longer than this, s, is counted as a clock reset rather than a gap
/// (both restart the bank).
pub const CLOCK_JUMP: f64 = 3600.0;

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
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum SampleError {
    /// A NaN or an infinity.
    #[error("sample contains a NaN or infinite number")]
    NotFinite,
    /// The sample's time is not after the last accepted one (and not so far back that it is a
    /// clock reset).
    #[error("sample time is not after the previous sample's")]
    TimeNotIncreasing,
    /// Finite, but not believable.
    #[error("implausible sample: {0}")]
    Implausible(#[from] Implausible),
}

/// Why the bank started afresh (unarmed) on a sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Restart {
    /// The first sample.
    Start,
    /// More than `gap_limit` since the previous accepted sample.
    Gap,
    /// The clock went back by more than `gap_limit`, or forward by more than [`CLOCK_JUMP`].
    ClockReset,
    /// The state became non-finite (`detector_reset`): the bank never stays poisoned.
    Healed,
}

/// Where β̄ comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "server", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum FrictionSource {
    /// Configured exactly (`{"fixed": β}`).
    Fixed,
    /// On the told β̄ (or, with `auto`, the vehicle's friction) as a prior, with its
    /// uncertainty, while the estimate has not converged (slow or straight motion).
    Prior,
    /// On its converged estimate.
    Estimated,
    /// The estimate converged far outside the prior's band (four times its uncertainty): the
    /// detector stays on the prior and says so, rather than follow a fit that a fault or a
    /// wrong model may have pulled there.
    Disputed,
}

impl FrictionSource {
    /// On what was told (or the prior), not on an estimate.
    pub fn is_prior(self) -> bool {
        matches!(self, FrictionSource::Prior | FrictionSource::Disputed)
    }
}

/// What the detector knows of friction now.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "server", derive(utoipa::ToSchema))]
pub struct FrictionStatus {
    /// Where β̄ comes from.
    pub source: FrictionSource,
    /// β̄, the friction the observers use.
    pub nominal: f64,
    /// The relative friction error the thresholds tolerate.
    pub uncertainty: f64,
    /// β̂ (≥ 0), when the data supports it.
    pub estimate: Option<f64>,
    /// Its standard error.
    pub std_error: Option<f64>,
    /// Whether the motion so far supports an estimate.
    pub excitation: Excitation,
}

#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
struct Previous {
    t: f64,
    y: Vector4<f64>,
    tau: Vector4<f64>,
}

/// The per-vehicle detector.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Detector {
    params: VehicleParams,
    config: DetectorConfig,
    mode: FrictionMode,
    source: FrictionSource,
    /// The β̄ told (or, with `auto`, the vehicle's friction), which the estimate refines.
    prior: f64,
    thresholds: [f64; 4],
    schedule: Schedule,
    bound: MismatchBound,
    /// The bias bound of what the bank cannot see between samples (see [`thresholds`]).
    inter: MismatchBound,
    /// `B_v τ` of the previous interval, for the torques' change.
    last_accel: Option<Vector3<f64>>,
    /// After β̄ moves, the thresholds fall no faster than the observers' old bias decays.
    floor: f64,
    floor_decay: Decay,
    bank: ObserverBank,
    friction: FrictionRls,
    /// β̄ follows β̂ through this first-order filter; the design follows it in steps.
    friction_target: f64,
    logic: AlarmLogic,
    /// The held faults' torques, added to the bank's input (told and auto), N·m: the other
    /// observers then see only what else goes wrong.
    compensation: Vector4<f64>,
    /// Vehicle time of the next review of the fault fit, s.
    next_review: f64,
    /// Per actuator: reviews in a row that found its held fault gone.
    gone: [u8; 4],
    /// Vehicle time the fault fit last started afresh, s.
    fit_since: f64,
    /// Per actuator: the size its active alarm last reported (at the raise, or an update).
    sizes: [Option<Magnitude>; 4],
    /// The actuators whose reported size this sample's review changed (bit j - 1): of one
    /// sample only, so a snapshot leaves it out.
    #[serde(skip)]
    resized: u8,
    prev: Option<Previous>,
    /// The filtered output errors, component by component across the observers.
    filtered: [[f64; 4]; 4],
    adapt_decay: Decay,
    residuals: [f64; 4],
    warmup_since: f64,
    /// The pattern the bank has settled on while unarmed, and since when.
    settled_since: Option<(Isolation, f64)>,
    armed: bool,
    samples: u64,
    resets: u64,
    /// The mismatch rate at the configured envelope's bound (`max_speed`, `max_yaw_rate`).
    max_rate: f64,
    motion: MotionRate,
    /// The residual filter's gain the noise term was computed for.
    noise_alpha: f64,
    /// ‖N‖ of the position block (the inter-sample term's scale).
    block_norm: f64,
    /// `1 / threshold_model.control_rate`, s.
    control_period: f64,
    /// The processor runs the AVX2 build of the per-sample path (`detector::wide`): a fact of
    /// the machine, not of the state, so a snapshot leaves it out and a restore asks again.
    #[cfg(target_arch = "x86_64")]
    #[serde(skip, default = "wide::available")]
    wide: bool,
    /// The whole turns the last sample's yaw was unwrapped by: the next one's guess
    /// (`dynamics::unwrap_angle_from`). Only a guess, so a snapshot leaves it out.
    #[serde(skip)]
    turns: f64,
}

impl Detector {
    /// Builds a detector with β̄ = `params.friction`.
    pub fn new(params: VehicleParams, config: DetectorConfig) -> Result<Self, InvalidParameter> {
        Self::with_friction(params, config, FrictionMode::Fixed(params.friction))
    }

    /// Builds a detector that knows friction as `mode` says; with [`FrictionMode::Auto`],
    /// `params.friction` is the starting guess and the prior.
    pub fn with_friction(
        mut params: VehicleParams,
        config: DetectorConfig,
        mode: FrictionMode,
    ) -> Result<Self, InvalidParameter> {
        params.friction = mode.initial(params.friction);
        params.validate()?;
        config.validate()?;
        let design = Design::new(params, params.friction, config.poles);
        let m = &config.threshold_model;
        let cap = m.max_mismatch_rate(&params);
        let mut det = Self {
            params,
            config,
            mode,
            source: match mode {
                FrictionMode::Fixed(_) => FrictionSource::Fixed,
                FrictionMode::Told(_) | FrictionMode::Auto => FrictionSource::Prior,
            },
            prior: params.friction,
            thresholds: [0.0; 4],
            schedule: Schedule {
                noise: 0.0,
                slope: 0.0,
                margin: 0.0,
            },
            bound: MismatchBound::default(),
            inter: MismatchBound::default(),
            last_accel: None,
            floor: 0.0,
            floor_decay: Decay::new(2.0 * config.poles.slowest_time_constant()),
            bank: ObserverBank::new(design, Self::filters(&config)),
            friction: FrictionRls::new(
                config.friction_estimator,
                params.mass,
                params.inertia,
                params.h(),
            ),
            friction_target: params.friction,
            logic: AlarmLogic::new(config.holds),
            compensation: Vector4::zeros(),
            next_review: f64::NEG_INFINITY,
            gone: [0; 4],
            fit_since: f64::NEG_INFINITY,
            sizes: [None; 4],
            resized: 0,
            prev: None,
            filtered: [[0.0; 4]; 4],
            adapt_decay: Decay::new(config.friction_adapt_time),
            residuals: [0.0; 4],
            warmup_since: 0.0,
            settled_since: None,
            armed: false,
            samples: 0,
            resets: 0,
            max_rate: cap,
            motion: MotionRate::new(&params),
            noise_alpha: f64::NAN,
            block_norm: 0.0,
            control_period: 1.0 / config.threshold_model.control_rate,
            #[cfg(target_arch = "x86_64")]
            wide: wide::available(),
            turns: 0.0,
        };
        det.block_norm = det.bank.design().position_block().norm();
        det.update_schedule();
        det.refresh_thresholds();
        Ok(det)
    }

    /// The detector's four first-order filters besides the bank, whose decays each interval
    /// gives ([`ObserverBank::decayed`]), in the lanes of [`filter`].
    fn filters(config: &DetectorConfig) -> Decays {
        let [forgetting, friction] = config.friction_estimator.time_constants();
        Decays::new([
            config.residual_filter,
            config.threshold_model.envelope_decay,
            forgetting,
            friction,
        ])
    }

    /// The relative friction error the thresholds tolerate now.
    fn uncertainty(&self) -> f64 {
        let m = &self.config.threshold_model;
        let beta_bar = self.bank.design().beta_bar.max(1e-3);
        let prior = self.prior_uncertainty();
        match self.source {
            FrictionSource::Fixed | FrictionSource::Prior | FrictionSource::Disputed => prior,
            // Three standard errors of the estimate, but never below the configured tolerance,
            // and never above the prior's.
            FrictionSource::Estimated => match self.friction.std_error() {
                Some(se) => m
                    .auto_friction_uncertainty
                    .max(3.0 * se / beta_bar)
                    .min(prior),
                None => prior,
            },
        }
    }

    /// The relative friction error of what was told: a fixed or told β̄'s tolerance, or the
    /// prior's of `auto`.
    fn prior_uncertainty(&self) -> f64 {
        let m = &self.config.threshold_model;
        match self.mode {
            FrictionMode::Fixed(_) | FrictionMode::Told(_) => m.friction_uncertainty,
            FrictionMode::Auto => m.friction_prior_uncertainty,
        }
    }

    /// The parts of the scheduled threshold that change with the design or with what is known
    /// of friction (see [`thresholds`]).
    fn update_schedule(&mut self) {
        let m = &self.config.threshold_model;
        let dbeta = self.uncertainty() * self.bank.design().beta_bar.max(1e-3);
        let noise = if self.noise_alpha.is_nan() {
            m.noise_term(self.config.residual_filter)
        } else {
            m.noise_term_at(self.noise_alpha)
        };
        self.schedule = Schedule {
            noise,
            slope: m.margin * dbeta,
            margin: m.margin,
        };
    }

    /// δ from the held bias bound and the floor.
    fn refresh_thresholds(&mut self) {
        self.thresholds = self.thresholds_at(self.threshold_at(self.bound.value()));
    }

    /// The scheduled δ for the mismatch bound's held value `h_a`.
    #[inline(always)]
    fn threshold_at(&self, h_a: f64) -> f64 {
        self.schedule.at(h_a, self.inter.value(), self.floor)
    }

    /// The four thresholds: the configured ones, or the scheduled `delta` for every observer.
    #[inline(always)]
    fn thresholds_at(&self, delta: f64) -> [f64; 4] {
        self.config.thresholds.unwrap_or([delta; 4])
    }

    /// Advances the bias bounds over the interval of `dt` the bank has just stepped over, with
    /// the residual filter's gain `alpha` and the accelerations its torques command, and sets
    /// δ. The mismatch rate is that of the observer `best`, the one that agrees best with the
    /// data (`rates` holds each observer's, capped at the configured envelope's bound).
    ///
    /// `best` is known only once the residuals' square roots are compared, at the end of the
    /// sample's longest chain of dependent operations. So the bound is advanced for all four
    /// rates, which do not wait for it, and `best` only picks one: the same numbers as
    /// advancing the bound with the best rate alone, and a tenth off the time of a sample
    /// (`cargo bench --bench detector`), which waits on that chain more than on its
    /// instruction count.
    #[inline(always)]
    fn update_thresholds(
        &mut self,
        dt: f64,
        alpha: f64,
        hold: f64,
        best: usize,
        rates: [f64; 4],
        accel: &Vector3<f64>,
    ) {
        if alpha != self.noise_alpha {
            // The noise the residual filter passes depends on the interval, not on a
            // nominal rate: fewer samples per filter time constant, more noise.
            self.noise_alpha = alpha;
            self.schedule.noise = self.config.threshold_model.noise_term_at(alpha);
        }
        let kappa =
            inter_sample_factor(self.config.torque, dt, self.control_period, self.block_norm);
        // The torques' change since the previous interval, as the velocity rows feel it.
        let change = match self.last_accel.replace(*accel) {
            Some(prev) if kappa > 0.0 => {
                let d = accel - prev;
                (d[0] * d[0] + d[1] * d[1]).sqrt() + self.motion.coupling() * d[2].abs()
            }
            _ => 0.0,
        };
        let zoh = self.bank.discretization();
        if kappa > 0.0 || self.inter.value() > 0.0 {
            self.inter.update(&zoh.pos, alpha, hold, kappa * change);
        }
        let bounds = self.bound.advanced(&zoh.pos, alpha, hold, rates);
        if self.floor > 0.0 {
            self.floor = thresholds::flush(self.floor * self.floor_decay.factor(dt));
        }
        let held = bounds.held();
        let mut deltas = [0.0; 4];
        for (d, h) in deltas.iter_mut().zip(held) {
            *d = self.threshold_at(h);
        }
        self.bound = bounds.pick(best);
        self.thresholds = self.thresholds_at(deltas[best]);
    }

    /// The thresholds of the paper's single-δ design: the worst case over the configured
    /// envelope (`max_speed`, `max_yaw_rate`), for the current β̄ and friction knowledge.
    pub fn static_thresholds(&self) -> [f64; 4] {
        self.config.thresholds.unwrap_or_else(|| {
            self.config.threshold_model.thresholds(
                self.bank.design(),
                self.config.residual_filter,
                self.uncertainty(),
            )
        })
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

    /// The thresholds δ_j of the last sample.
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

    /// The least-squares estimate β̂ (≥ 0), once the data supports one.
    pub fn friction_estimate(&self) -> Option<f64> {
        match self.friction.excitation() {
            Excitation::Sufficient => self.friction.estimate(),
            Excitation::None | Excitation::Insufficient => None,
        }
    }

    /// The standard error of β̂.
    pub fn friction_std_error(&self) -> Option<f64> {
        self.friction.std_error()
    }

    /// Whether β̂ has converged.
    pub fn friction_converged(&self) -> bool {
        self.friction.converged()
    }

    /// What the detector knows of friction now, and where it comes from.
    pub fn friction_status(&self) -> FrictionStatus {
        FrictionStatus {
            source: self.source,
            nominal: self.friction_nominal(),
            uncertainty: self.uncertainty(),
            estimate: self.friction_estimate(),
            std_error: self.friction.std_error(),
            excitation: self.friction.excitation(),
        }
    }

    /// Whether alarms can be raised.
    pub fn is_armed(&self) -> bool {
        self.armed
    }

    /// Samples accepted since the detector was built.
    pub fn samples(&self) -> u64 {
        self.samples
    }

    /// Times the bank restarted because its state became non-finite.
    pub fn resets(&self) -> u64 {
        self.resets
    }

    /// The last accepted measurement `[x, y, θ, θ̇]` (θ unwrapped).
    pub fn last_output(&self) -> Option<[f64; 4]> {
        self.prev.map(|p| p.y.into())
    }

    /// Vehicle time of the last accepted sample.
    pub fn last_time(&self) -> Option<f64> {
        self.prev.map(|p| p.t)
    }

    /// The size of the fault on `actuator` (1..4): its torque fitted, with β = β̄, over the
    /// rows since the fault fit last started afresh (the bank's last restart or its last
    /// raise), jointly with the other actuators alarmed now. `None` until the rows can tell.
    pub fn fault_magnitude(&self, actuator: u8) -> Option<Magnitude> {
        if !(1..=4).contains(&actuator) {
            return None;
        }
        let (set, n) = self.alarmed_set(Some(actuator));
        self.sizes_of(&set[..n])?[usize::from(actuator - 1)]
    }

    /// The alarm raised now, if any.
    pub fn active_alarm(&self) -> Option<AlarmKind> {
        self.logic.active().or_else(|| self.held_alarm())
    }

    /// The first actuator alarm held by its fault's size, if any.
    fn held_alarm(&self) -> Option<AlarmKind> {
        let held = self.logic.held();
        (held != 0).then(|| AlarmKind::Actuator(held.trailing_zeros() as u8 + 1))
    }

    /// Where the detector is in its life cycle.
    pub fn state(&self) -> DetectorState {
        match self.active_alarm() {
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

    /// What the bank does with this sample: refuse it, restart on it, or step to it.
    #[inline(always)]
    fn admit(&self, s: &Sample) -> Result<Admit, SampleError> {
        let last = self.prev.map(|p| (p.t, [p.y[0], p.y[1]]));
        Ok(match (admit(&self.config, last, s)?, self.prev) {
            (None, Some(p)) => Admit::Step(p, s.t - p.t),
            (Some(why), _) => Admit::Restart(why),
            (None, None) => Admit::Restart(Restart::Start),
        })
    }

    /// Feeds one sample. A refused sample leaves the detector exactly as it was.
    pub fn push(&mut self, s: &Sample) -> Result<Step, SampleError> {
        self.resized = 0;
        #[cfg(target_arch = "x86_64")]
        if self.wide {
            return wide::push(self, s);
        }
        self.push_baseline(s)
    }

    /// [`Self::push_lanes`] for the target's baseline. Not inlined: inside [`Self::push`] its
    /// stack frame and saved registers were paid by the AVX2 build's calls too.
    #[inline(never)]
    fn push_baseline(&mut self, s: &Sample) -> Result<Step, SampleError> {
        self.push_lanes(s)
    }

    /// [`Self::push`], built once for the target's baseline and, on x86-64, once with AVX2
    /// (`detector::wide`): everything the sample touches is inlined here, so that both builds
    /// are whole.
    #[inline(always)]
    fn push_lanes(&mut self, s: &Sample) -> Result<Step, SampleError> {
        let admit = self.admit(s)?;
        let tau = Vector4::from(s.tau);
        self.samples += 1;
        // y is built whole, with θ unwrapped, not written a lane at a time: a vector read back
        // after one of its lanes was stored waits for the store to reach the cache (a
        // failed store-to-load forwarding), at the head of the sample's chain.
        let [x, y_pos, theta, w] = s.y;
        let (prev, dt) = match admit {
            Admit::Restart(why) => {
                let theta = match (self.prev, why) {
                    (Some(p), Restart::Gap) => unwrap_angle(theta, p.y[2]),
                    _ => theta,
                };
                self.restart(s.t, &Vector4::new(x, y_pos, theta, w), &tau);
                return Ok(self.step(0, Events::none(), Some(why)));
            }
            Admit::Step(p, dt) => (p, self.bank.interval(dt, s.t)),
        };
        let (theta, turns) = unwrap_angle_from(theta, prev.y[2], self.turns);
        self.turns = turns;
        let y = Vector4::new(x, y_pos, theta, w);

        // Inputs held over the interval at their mid-point values: τ was constant over it, and
        // the mid-point of y and θ is second-order accurate for the rest.
        let mid = (prev.y + y) * 0.5;
        // The torques over the interval: the previous sample's command held, or the mean this
        // sample reports for the interval it closes.
        let tau_interval = match self.config.torque {
            TorqueMeaning::Point => prev.tau,
            TorqueMeaning::IntervalMean => tau,
        };
        let u = if self.logic.held() == 0 {
            self.bank.propagate(&tau_interval, &y)
        } else {
            // The bank is given the held faults; the friction and fault fits, what was
            // commanded.
            self.bank.propagate(&(tau_interval + self.compensation), &y)
                - self.bank.accel_mean(&self.compensation)
        };
        self.prev = Some(Previous { t: s.t, y, tau });

        let decayed = self.bank.decayed();
        let alpha = -decayed[filter::RESIDUAL];
        let squares = self.bank.filter_residuals(&y, &mut self.filtered, alpha);
        self.residuals = squares.map(f64::sqrt);
        // The squares, not their roots, are tested and compared: the roots are what the sample
        // reports, and what its alarms compare with the thresholds, but the square root's
        // latency is not on the way to the checks and the best observer.
        if !squares.iter().all(|r| r.is_finite()) {
            // Whatever got through the gates, the bank never stays poisoned.
            self.resets += 1;
            self.friction = FrictionRls::new(
                self.config.friction_estimator,
                self.params.mass,
                self.params.inertia,
                self.params.h(),
            );
            self.restart(s.t, &y, &tau);
            return Ok(self.step(0, Events::none(), Some(Restart::Healed)));
        }

        // The motion envelope: the speed of the observer that agrees best with the data, and
        // the measured yaw rate.
        let r = &squares;
        // The first of the least (the residuals are finite here).
        let least = r[0].min(r[1]).min(r[2].min(r[3]));
        let best = (0..4)
            .fold(0u32, |m, j| m | u32::from(r[j] == least) << j)
            .trailing_zeros() as usize;
        let mut rates = self.bank.velocity_norms();
        let yaw = self.motion.of_yaw_rate(y[3]);
        for v in &mut rates {
            // A NaN rate (a velocity that overflowed, which the residuals show a sample
            // later) gets the cap.
            *v = thresholds::at_most(self.motion.of_speed(*v, yaw), self.max_rate);
        }
        self.update_thresholds(dt, alpha, 1.0 + decayed[filter::ENVELOPE], best, rates, &u);
        // Bit j: γ_j > δ_j.
        let high = (0..4).fold(0u8, |m, j| {
            m | u8::from(self.residuals[j] > self.thresholds[j]) << j
        });

        let healthy = self.logic.quiet() && (!self.armed || high == 0);
        let learn = if self.mode.adapts() {
            // One residual low and three high is a fault on that wheel, not friction on all
            // four: the fit never learns from it, armed or not (else it absorbs the fault).
            let on_prior = self.source.is_prior();
            self.logic.quiet()
                && (high == 0
                    || (!self.armed && !self.is_fault_pattern(high))
                    || (on_prior && high == 0xf))
        } else {
            healthy
        };
        let friction = [decayed[filter::FORGETTING], decayed[filter::FRICTION]];
        let command = Commanded {
            u,
            rho: self.bank.rho_mean(),
        };
        // The fault fit serves an alarm or a pending fault pattern: it starts afresh at a
        // pattern's first sample when nothing is alarmed, so rows before then are never used.
        let sizing = !self.logic.quiet() || self.logic.candidate_since().is_some();
        let fits = Fits {
            friction: learn,
            faults: sizing,
        };
        self.friction.update(dt, friction, &mid, &y, &command, fits);

        let events = if self.armed {
            self.decide(s.t, dt, high, healthy)
        } else {
            self.try_arm(s.t, high);
            Events::none()
        };
        Ok(self.step(high, events, None))
    }

    /// An armed sample's alarms at vehicle time `t`: the alarm logic on the signature `high`,
    /// the fault fit's restarts, the sizes and the once-a-second review, and β̄ following
    /// β̂ on `healthy` samples. Inlined into both builds of `Detector::push`.
    #[inline(always)]
    fn decide(&mut self, t: f64, dt: f64, high: u8, healthy: bool) -> Events {
        let quiet = self.logic.quiet();
        let mut events = self
            .logic
            .update(t, classify_mask(high), self.residuals, self.thresholds);
        let revised = self.logic.take_revised();
        // The torques are constant from a new fault pattern on: from its first sample when
        // nothing is alarmed (so that the size comes as soon as the filters allow), else from
        // its raise; and from a held fault's own pattern coming back.
        let onset = quiet
            && self
                .logic
                .candidate_since()
                .is_some_and(|t0| t0 > self.fit_since);
        if onset || revised.is_some() || (!quiet && events.raises_a_fault()) {
            self.restart_fault_fit(t);
        }
        if let Some(j) = revised {
            // Its compensation no longer matches: the bank sees the wheel as it is until
            // the fit has sized it again.
            self.compensation[usize::from(j - 1)] = 0.0;
        }
        if !events.is_empty() {
            self.note_sizes(&events);
        } else if t >= self.next_review {
            self.review(t, high, &mut events);
        }
        if self.mode.adapts() && healthy {
            self.adapt_friction(dt);
        }
        events
    }

    /// Once a second: sizes the alarmed actuators' faults jointly and reports the sizes that
    /// changed ([`Self::resized`]). Told and auto also hold the bank's actuator alarm once its
    /// fault's size is clear, and compensate it, so that a second fault is isolated among the
    /// other three and raised beside it; they follow the held ones' sizes, and clear one whose
    /// fault two reviews in a row found gone, once the bank agrees (its signature `high` is
    /// healthy).
    #[inline(never)]
    fn review(&mut self, t: f64, high: u8, events: &mut Events) {
        self.next_review = t + REVIEW_EVERY;
        let active = match self.logic.active() {
            Some(AlarmKind::Actuator(j)) => Some(j),
            _ => None,
        };
        let (set, n) = self.alarmed_set(active);
        if n == 0 {
            return;
        }
        let Some(sizes) = self.sizes_of(&set[..n]) else {
            return;
        };
        if self.mode.adapts() {
            self.hold_or_release(&set[..n], &sizes, high, events);
        }
        for &j in &set[..n] {
            let i = usize::from(j - 1);
            if let Some(m) = sizes[i]
                && self.logic.is_alarmed(j)
                && resizes(self.sizes[i], m)
            {
                self.sizes[i] = Some(m);
                self.resized |= 1 << i;
            }
        }
    }

    /// The second-fault logic of [`Self::review`] over the alarmed `set` and their `sizes`.
    fn hold_or_release(
        &mut self,
        set: &[u8],
        sizes: &[Option<Magnitude>; 4],
        high: u8,
        events: &mut Events,
    ) {
        let held = self.logic.held();
        for &j in set {
            let (i, Some(m)) = (usize::from(j - 1), sizes[usize::from(j - 1)]) else {
                continue;
            };
            if held >> i & 1 == 0 {
                if m.torque.abs() >= SIGNIFICANT_TORQUE.max(3.0 * m.std) {
                    self.logic.hold(j);
                    self.compensation[i] = m.torque;
                    self.gone[i] = 0;
                }
            } else {
                // The compensation follows the fit, and stops as the fault fades, so that the
                // bank has settled on the truth by the time the alarm clears.
                let gone = m.torque.abs() < SIGNIFICANT_TORQUE;
                self.compensation[i] = if gone { 0.0 } else { m.torque };
                self.gone[i] = if gone { self.gone[i] + 1 } else { 0 };
                if self.gone[i] >= 2 && high == 0 && events.is_empty() {
                    self.logic.release(j, events);
                    self.compensation[i] = 0.0;
                    self.gone[i] = 0;
                    self.sizes[i] = None;
                }
            }
        }
    }

    /// The sizes an alarm's raise or clear reports: an actuator alarm raised carries its
    /// size so far (or none yet), one cleared no longer has one.
    #[inline(never)]
    fn note_sizes(&mut self, events: &Events) {
        for e in events.iter() {
            if let AlarmKind::Actuator(j @ 1..=4) = e.kind {
                self.sizes[usize::from(j - 1)] = match e.transition {
                    Transition::Raised => self.fault_magnitude(j),
                    Transition::Cleared => None,
                };
            }
        }
    }

    /// The fault fit of `set` at β̄, β̄'s error taken as half the friction error the
    /// thresholds tolerate (a bound of two standard errors).
    fn sizes_of(&self, set: &[u8]) -> Option<[Option<Magnitude>; 4]> {
        let beta = self.friction_nominal();
        let beta_std = 0.5 * self.uncertainty() * beta;
        self.friction.faults().magnitudes(beta, beta_std, set)
    }

    fn restart_fault_fit(&mut self, t: f64) {
        self.friction.restart_faults();
        self.fit_since = t;
    }

    /// The size each active actuator alarm last reported: at its raise ([`Self::fault_magnitude`]
    /// then), then as [`Self::review`] found it changed, at most once a second.
    pub fn alarm_size(&self, actuator: u8) -> Option<Magnitude> {
        let i = usize::from(actuator.checked_sub(1)?);
        self.sizes.get(i).copied().flatten()
    }

    /// The actuator alarms whose size this sample changed (an `updated` event each), and the
    /// new sizes.
    pub fn resized(&self) -> impl Iterator<Item = (AlarmKind, Magnitude)> + '_ {
        (1..=4u8).filter_map(|j| {
            let i = usize::from(j - 1);
            (self.resized >> i & 1 == 1)
                .then(|| self.sizes[i].map(|m| (AlarmKind::Actuator(j), m)))
                .flatten()
        })
    }

    /// The held actuators and the bank's alarmed one (`active`), up to three, and how many.
    fn alarmed_set(&self, active: Option<u8>) -> ([u8; 3], usize) {
        let held = self.logic.held();
        let (mut set, mut n) = ([0u8; 3], 0);
        for j in 1..=4u8 {
            if (held >> (j - 1) & 1 == 1 || active == Some(j)) && n < 3 {
                set[n] = j;
                n += 1;
            }
        }
        (set, n)
    }

    /// Whether the signature `high` is a fault's: Table 2's one residual at or below its
    /// threshold, with the other three clearly above theirs (`settle_fraction · r > δ`). A
    /// friction error near the thresholds' tolerance can leave one low by chance, but not
    /// the other three that far up.
    #[inline(always)]
    fn is_fault_pattern(&self, high: u8) -> bool {
        high.count_ones() == 3
            && (0..4).all(|j| {
                high >> j & 1 == 0
                    || self.config.settle_fraction * self.residuals[j] > self.thresholds[j]
            })
    }

    /// The step of this sample, whose signature's bit j is `r_j > δ_j`.
    #[inline(always)]
    fn step(&self, signature: u8, events: Events, restart: Option<Restart>) -> Step {
        Step::new(
            self.residuals,
            self.thresholds,
            signature,
            self.armed,
            &events,
            restart,
            self.resized != 0,
        )
    }

    fn restart(&mut self, t: f64, y: &Vector4<f64>, tau: &Vector4<f64>) {
        self.bank.reset(y);
        let rate = self.motion.of_observer(0.0, y[3]);
        let block = self.bank.design().position_block();
        self.bound.reset(rate.min(self.max_rate), &block);
        self.last_accel = None;
        self.refresh_thresholds();
        let command = Commanded {
            u: self.params.accel_matrix(y[2]) * tau,
            rho: self.params.rho(y[2]),
        };
        self.friction.reset(y, &command);
        self.filtered = [[0.0; 4]; 4];
        self.residuals = [0.0; 4];
        self.logic.interrupt();
        self.fit_since = t;
        self.armed = false;
        self.warmup_since = t;
        self.settled_since = None;
        self.prev = Some(Previous {
            t,
            y: *y,
            tau: *tau,
        });
    }

    /// Arms once the bank has settled: on a pattern that has held for `settle_time` after the
    /// observers' start-up transient, either every residual low (healthy) or one low and three
    /// high. The second is a fault present from the start: the observer decoupled from the
    /// faulted wheel settles while the fault drives the other three, so a bank that cannot
    /// settle to healthy is evidence, not a reason to wait. It arms regardless at `max_warmup`.
    fn try_arm(&mut self, t: f64, high: u8) {
        let since = t - self.warmup_since;
        if self.mode == FrictionMode::Auto && self.source.is_prior() && self.friction.converged() {
            // `auto` unarmed on a prior the data disagrees with: move to the estimate, and
            // settle again on it. A told β̄ is left only from armed, healthy data: a bank that
            // cannot settle on it may have a wrong model, which the fit would only hide.
            self.leave_prior();
            self.settled_since = None;
        }
        let low =
            (0..4).all(|j| self.residuals[j] < self.config.settle_fraction * self.thresholds[j]);
        // A fault's pattern needs half the settle time: it is a fault's own evidence rather
        // than the absence of one. `auto` arms on its prior like any other β̄; a prior too far
        // from the truth for its tolerance does not settle, and arms once the estimate has
        // replaced it.
        let pattern = match classify_mask(high) {
            _ if low => Some((Isolation::Healthy, self.config.settle_time)),
            Isolation::Actuator(j) if self.is_fault_pattern(high) => {
                Some((Isolation::Actuator(j), 0.5 * self.config.settle_time))
            }
            _ => None,
        };
        self.settled_since = match (pattern, self.settled_since) {
            (Some((p, _)), Some((q, s0))) if p == q => Some((q, s0)),
            (Some((p, _)), _) => Some((p, t)),
            (None, _) => None,
        };
        let min_warmup = 5.0 * self.config.poles.slowest_time_constant();
        let hold = pattern.map_or(f64::INFINITY, |(_, hold)| hold);
        let settled = self
            .settled_since
            .filter(|(_, s0)| since >= min_warmup && t - s0 >= hold);
        if settled.is_some() || since >= self.config.max_warmup {
            self.armed = true;
        }
        if let Some((Isolation::Actuator(j), s0)) = settled {
            // The pattern has held since s0: the raise hold counts from then.
            self.logic.expect(AlarmKind::Actuator(j), s0, t);
        }
    }

    /// β̄ follows β̂ (auto friction, armed and healthy): on every such sample, so inlined into
    /// both builds of `Detector::push` (`detector::wide`), where a call would have every
    /// vector register the sample holds saved and restored around it.
    #[inline(always)]
    fn adapt_friction(&mut self, dt: f64) {
        match self.source {
            FrictionSource::Prior | FrictionSource::Disputed => return self.leave_prior(),
            // `Fixed` never adapts (`FrictionMode::adapts`).
            FrictionSource::Fixed => return,
            FrictionSource::Estimated => {}
        }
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

    /// Once the estimate has converged while watching on the prior, moves to it. The observers'
    /// bias from the prior decays through their own dynamics, so the thresholds come down no
    /// faster than that (the floor).
    #[inline(never)]
    fn leave_prior(&mut self) {
        if self.friction.converged()
            && let Some(b) = self.friction.estimate()
        {
            let band = 4.0 * self.prior_uncertainty() * self.prior;
            if (b - self.prior).abs() > band {
                self.source = FrictionSource::Disputed;
                return;
            }
            self.source = FrictionSource::Estimated;
            self.floor = self.thresholds[0];
            self.set_nominal_friction(b);
        }
    }

    #[inline(never)]
    fn set_nominal_friction(&mut self, beta_bar: f64) {
        self.params.friction = beta_bar;
        self.friction_target = beta_bar;
        self.bank
            .set_design(Design::new(self.params, beta_bar, self.config.poles));
        self.block_norm = self.bank.design().position_block().norm();
        self.update_schedule();
    }
}

/// Whether a detector with `config` takes `s` after `last` (the time and position of the last
/// sample it took), and whether the sample restarts its bank (`Some`) or steps it (`None`):
/// every check of [`Detector::push`], without the bank. The cluster's ingest answers a vehicle
/// with it, before the detector on another node sees the sample, and must answer the same.
#[inline(always)]
pub fn admit(
    config: &DetectorConfig,
    last: Option<(f64, [f64; 2])>,
    s: &Sample,
) -> Result<Option<Restart>, SampleError> {
    if !config.limits.admits(s) {
        refusal(config, s)?;
    }
    let Some((t, position)) = last else {
        return Ok(Some(Restart::Start));
    };
    let dt = s.t - t;
    let gap = config.gap_limit;
    if dt <= 0.0 {
        // A small step back is a reordered sample; a large one, a clock that was reset.
        return if -dt > gap {
            Ok(Some(Restart::ClockReset))
        } else {
            Err(SampleError::TimeNotIncreasing)
        };
    }
    if dt > CLOCK_JUMP {
        return Ok(Some(Restart::ClockReset));
    }
    if dt > gap {
        // After a gap (including a run of refused samples) the previous position says
        // nothing about this one: it may have been the glitch.
        return Ok(Some(Restart::Gap));
    }
    let max_speed = config.threshold_model.max_speed;
    config
        .limits
        .check_jump(position, [s.y[0], s.y[1]], dt, max_speed)?;
    Ok(None)
}

/// Why [`admit`] refuses a sample that [`SampleLimits::admits`] does not take (`Ok` if it is
/// not refused after all).
#[cold]
#[inline(never)]
fn refusal(config: &DetectorConfig, s: &Sample) -> Result<(), SampleError> {
    if !s.is_finite() {
        return Err(SampleError::NotFinite);
    }
    Ok(config.limits.check(s)?)
}

/// The lanes of [`Detector::filters`].
mod filter {
    /// The residual filter (`residual_filter`).
    pub const RESIDUAL: usize = 0;
    /// The mismatch bound's held peak (`threshold_model.envelope_decay`).
    pub const ENVELOPE: usize = 1;
    /// The friction fit's forgetting (`friction_estimator.forgetting_time`).
    pub const FORGETTING: usize = 2;
    /// The friction estimator's state-variable filters (`friction_estimator.filter_time`).
    pub const FRICTION: usize = 3;
}

/// What [`Detector::admit`] decided.
enum Admit {
    Restart(Restart),
    Step(Previous, f64),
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

    fn at(t: f64) -> Sample {
        Sample {
            t,
            y: [0.0; 4],
            tau: [0.0; 4],
        }
    }

    #[test]
    fn clocks_that_jump_restart_and_small_steps_back_are_refused() {
        let mut d = Detector::new(VehicleParams::default(), DetectorConfig::default()).unwrap();
        assert_eq!(d.push(&at(100.0)).unwrap().restart(), Some(Restart::Start));
        assert_eq!(d.push(&at(100.01)).unwrap().restart(), None);
        assert_eq!(d.push(&at(99.5)), Err(SampleError::TimeNotIncreasing));
        // Back by more than gap_limit: the robot's clock restarted.
        assert_eq!(
            d.push(&at(0.0)).unwrap().restart(),
            Some(Restart::ClockReset)
        );
        assert_eq!(d.push(&at(2.0)).unwrap().restart(), Some(Restart::Gap));
        assert_eq!(
            d.push(&at(2.0 + 2.0 * CLOCK_JUMP)).unwrap().restart(),
            Some(Restart::ClockReset)
        );
    }

    #[test]
    fn a_jump_is_refused_within_the_gap_limit_and_restarts_after_it() {
        let mut d = Detector::new(VehicleParams::default(), DetectorConfig::default()).unwrap();
        d.push(&at(0.0)).unwrap();
        let mut far = at(0.01);
        far.y[0] = 50.0;
        assert!(matches!(
            d.push(&far),
            Err(SampleError::Implausible(Implausible::Jump { .. }))
        ));
        assert_eq!(d.last_time(), Some(0.0));
        // Still there after the gap limit: the reference was the glitch, or the vehicle was
        // moved. Start over from here.
        far.t = 1.5;
        assert_eq!(d.push(&far).unwrap().restart(), Some(Restart::Gap));
    }

    #[test]
    fn the_clock_origin_changes_nothing_seen() {
        // The same drive stamped from zero and from the Unix epoch: the same alarms, raised
        // and cleared within two samples of each other (a residual at its threshold may cross
        // it a sample apart), and residuals within 1e-5, a third of a percent of a
        // threshold: the stamps' rounding at Unix time, 0.24 µs, is all that differs.
        use crate::dynamics::ActuatorFault;
        use crate::sim::{SimConfig, Simulator, trajectory::Trajectory};
        let mut cfg = SimConfig::new(Trajectory::turning_circle(2.0, 1.0));
        cfg.duration = 80.0;
        cfg.faults.push(ActuatorFault::bias(2, 50.0, 0.5));
        let samples: Vec<Sample> = Simulator::new(cfg).map(|r| r.sample).collect();
        let origin = 1_767_225_600.0;
        let build = || Detector::new(VehicleParams::default(), DetectorConfig::default()).unwrap();
        let (mut zero, mut unix) = (build(), build());
        let (mut seen_zero, mut seen_unix) = (Vec::new(), Vec::new());
        for s in &samples {
            let shifted = Sample {
                t: s.t + origin,
                ..*s
            };
            let (a, b) = (zero.push(s).unwrap(), unix.push(&shifted).unwrap());
            for (ra, rb) in a.residuals.iter().zip(&b.residuals) {
                assert!((ra - rb).abs() <= 1e-5, "t = {}: {ra} {rb}", s.t);
            }
            seen_zero.extend(a.events(s.t).iter().map(|e| (e.transition, e.kind, e.t)));
            seen_unix.extend(
                b.events(shifted.t)
                    .iter()
                    .map(|e| (e.transition, e.kind, e.t - origin)),
            );
        }
        assert!(!seen_zero.is_empty(), "the fault was raised");
        assert_eq!(
            seen_zero.len(),
            seen_unix.len(),
            "{seen_zero:?} {seen_unix:?}"
        );
        for (a, b) in seen_zero.iter().zip(&seen_unix) {
            assert_eq!((a.0, a.1), (b.0, b.1));
            assert!((a.2 - b.2).abs() < 0.025, "{a:?} {b:?}");
        }
    }

    #[test]
    fn a_poisoned_state_heals() {
        // Limits wide open (beyond what validation admits), so that a torque of 1e300
        // reaches the bank and overflows it.
        let mut d = Detector::new(VehicleParams::default(), DetectorConfig::default()).unwrap();
        d.config.limits.max_torque = f64::MAX;
        for k in 0..100 {
            d.push(&at(k as f64 * 0.01)).unwrap();
        }
        let mut s = at(1.0);
        s.tau = [1e300; 4];
        d.push(&s).unwrap();
        let step = d.push(&at(1.01)).unwrap();
        assert_eq!(step.restart(), Some(Restart::Healed));
        assert_eq!(d.resets(), 1);
        assert!(!step.armed());
        for k in 2..400 {
            let step = d.push(&at(1.0 + k as f64 * 0.01)).unwrap();
            assert!(step.residuals.iter().all(|r| r.is_finite()));
        }
        assert!(d.is_armed(), "re-armed after healing");
    }
}

#[cfg(test)]
mod onset_tests {
    use super::*;
    use crate::dynamics::ActuatorFault;
    use crate::sim::evaluate::{self, Verdict};
    use crate::sim::{SimConfig, trajectory::Heading, trajectory::Path, trajectory::Trajectory};

    fn line(speed: f64, beta: f64, seed: u64) -> SimConfig {
        let path = Path::Line {
            speed,
            direction: 0.4,
        };
        let mut sim = SimConfig::new(Trajectory::new(path, Heading::Fixed(0.2)));
        sim.plant.friction = beta;
        sim.seed = seed;
        sim
    }

    fn circle(beta: f64, seed: u64) -> SimConfig {
        let path = Path::Circle {
            radius: 2.0,
            speed: 1.0,
        };
        let mut sim = SimConfig::new(Trajectory::new(path, Heading::AlongPath));
        sim.plant.friction = beta;
        sim.seed = seed;
        sim
    }

    fn run(
        mut sim: SimConfig,
        mode: FrictionMode,
        duration: f64,
        fault: Option<(u8, f64, f64)>,
    ) -> Verdict {
        sim.duration = duration;
        if let Some((j, onset, m)) = fault {
            sim.faults.push(ActuatorFault::bias(j, onset, m));
        }
        let mut det =
            Detector::with_friction(VehicleParams::default(), DetectorConfig::default(), mode)
                .unwrap();
        let out = evaluate::run(sim, &mut det);
        out.verdict(fault.map(|(j, onset, _)| (j, onset)), 2.5)
    }

    /// A wheel faulted from 0.5 s is isolated by 3 s into the run, with friction told 10 %
    /// off and with `auto`; the same drives without the fault raise nothing.
    #[test]
    fn a_fault_present_from_the_start_is_isolated_by_three_seconds() {
        let cases = [
            (line(0.4, 0.6, 1), 2u8, 0.4),
            (line(0.8, 1.9, 2), 4, -0.3),
            (circle(1.5, 3), 1, 0.5),
            (circle(0.8, 4), 3, -0.35),
        ];
        for (k, (sim, j, m)) in cases.into_iter().enumerate() {
            let beta = sim.plant.friction;
            let off = if k % 2 == 0 { 1.1 } else { 0.9 };
            for mode in [FrictionMode::Told(beta * off), FrictionMode::Auto] {
                let v = run(sim.clone(), mode, 12.0, Some((j, 0.5, m)));
                assert!(
                    matches!(v, Verdict::Isolated { delay } if delay <= 2.5),
                    "case {k} {mode:?}: {v:?}"
                );
                assert_eq!(
                    run(sim.clone(), mode, 12.0, None),
                    Verdict::Quiet,
                    "case {k} {mode:?}"
                );
            }
        }
    }

    /// `auto` on a slow straight line never estimates friction, and still isolates a fault
    /// wherever it comes, instead of waiting for `max_warmup` or absorbing it into β̂.
    #[test]
    fn auto_on_a_slow_line_isolates_a_fault_at_any_time() {
        for (k, onset) in [5.5, 12.0, 23.5].into_iter().enumerate() {
            let sim = line(0.3, 0.58 + k as f64, 10 + k as u64);
            let v = run(
                sim,
                FrictionMode::Auto,
                onset + 6.0,
                Some((1 + k as u8, onset, 0.3)),
            );
            assert!(
                matches!(v, Verdict::Isolated { delay } if delay <= 2.0),
                "{onset}: {v:?}"
            );
        }
    }

    /// `auto` arms on its prior as soon as the bank settles, without waiting for the estimate:
    /// by 5 s on slow lines (which tell little of β) and on a circle within the prior's
    /// tolerance. A circle at three times the prior's friction does not settle on it, and arms
    /// once the estimate has replaced it. None raises anything in 60 fault-free seconds.
    #[test]
    fn auto_arms_on_its_prior_without_waiting_for_the_estimate() {
        for (sim, what, by) in [
            (line(0.2, 1.5, 31), "slow line", 5.0),
            (line(0.3, 0.4, 32), "slow line, β 0.4", 5.0),
            (circle(1.6, 33), "circle, β 1.6", 5.0),
            (circle(3.0, 34), "circle, β 3", 16.0),
        ] {
            let mut sim = sim;
            sim.duration = 60.0;
            let mut det = Detector::with_friction(
                VehicleParams::default(),
                DetectorConfig::default(),
                FrictionMode::Auto,
            )
            .unwrap();
            let out = evaluate::run(sim, &mut det);
            assert!(
                out.armed_at.is_some_and(|t| t <= by),
                "{what}: armed {:?}",
                out.armed_at
            );
            assert_eq!(out.raised().count(), 0, "{what}: {:?}", out.events);
        }
    }

    /// A second wheel faults 12 s after the first, which is still faulted: the first alarm
    /// stays active to the end and the second is raised beside it within 2 s; once the first
    /// fault goes, its alarm clears and the second's stays.
    #[test]
    fn a_second_fault_is_named_beside_the_first_and_each_clears_when_it_goes() {
        for (k, (a, b)) in [(1u8, 3u8), (2, 4), (4, 1)].into_iter().enumerate() {
            let beta = 0.9 + 0.3 * k as f64;
            let mut sim = circle(beta, 30 + k as u64);
            sim.duration = 50.0;
            sim.faults.push(ActuatorFault::bias(a, 8.0, 0.4));
            sim.faults.push(ActuatorFault::bias(b, 20.0, -0.35));
            // The first fault ends at 35 s: the same wheel's opposite bias from then on.
            sim.faults.push(ActuatorFault::bias(a, 35.0, -0.4));
            for mode in [FrictionMode::Told(beta * 1.1), FrictionMode::Auto] {
                let mut det = Detector::with_friction(
                    VehicleParams::default(),
                    DetectorConfig::default(),
                    mode,
                )
                .unwrap();
                let out = evaluate::run(sim.clone(), &mut det);
                let at = |tr: Transition, kind: AlarmKind| {
                    out.events
                        .iter()
                        .find(|e| e.transition == tr && e.kind == kind)
                        .map(|e| e.t)
                };
                let (ka, kb) = (AlarmKind::Actuator(a), AlarmKind::Actuator(b));
                let story: Vec<_> = out
                    .events
                    .iter()
                    .map(|e| (e.transition, e.kind, e.t))
                    .collect();
                let raised_a = at(Transition::Raised, ka).expect("first raised");
                let raised_b = at(Transition::Raised, kb).expect("second raised");
                let cleared_a = at(Transition::Cleared, ka).unwrap_or_else(|| {
                    panic!(
                        "first not cleared: {mode:?} {story:?} {:?}",
                        det.fault_magnitude(a)
                    )
                });
                assert!((8.0..10.0).contains(&raised_a), "{mode:?} {story:?}");
                assert!((20.0..22.0).contains(&raised_b), "{mode:?} {story:?}");
                assert!(cleared_a > 35.0 && cleared_a < 42.0, "{mode:?} {story:?}");
                assert!(at(Transition::Cleared, kb).is_none(), "{mode:?} {story:?}");
                assert_eq!(det.active_alarm(), Some(kb), "{mode:?} {story:?}");
            }
        }
    }

    /// The fault's size from the fault fit, a few seconds after its raise: within 20 % (or
    /// 0.05 N·m) of the torque injected, sign included.
    #[test]
    fn a_raised_fault_carries_its_size() {
        for (k, (j, m)) in [(1u8, 0.35), (2, -0.3), (3, 0.5), (4, -0.45)]
            .into_iter()
            .enumerate()
        {
            let mut sim = circle(1.2, 20 + k as u64);
            sim.duration = 20.0;
            sim.faults.push(ActuatorFault::bias(j, 10.0, m));
            let mut det = Detector::with_friction(
                VehicleParams::default(),
                DetectorConfig::default(),
                FrictionMode::Told(1.2),
            )
            .unwrap();
            // (time, size) of the raise and of every update.
            let mut reports: Vec<(f64, Option<Magnitude>)> = vec![];
            evaluate::run_with(sim, &mut det, |rec, step, det| {
                let Some(step) = step else { return };
                let t = rec.sample.t;
                for e in step.events(t).iter() {
                    if e.transition == Transition::Raised && e.kind == AlarmKind::Actuator(j) {
                        reports.push((t, det.alarm_size(j)));
                    }
                }
                if step.resized() {
                    let sizes: Vec<_> = det.resized().collect();
                    assert!(!sizes.is_empty(), "t = {t}");
                    for (kind, size) in sizes {
                        assert_eq!(kind, AlarmKind::Actuator(j), "t = {t}");
                        reports.push((t, Some(size)));
                    }
                }
            });
            assert_eq!(det.active_alarm(), Some(AlarmKind::Actuator(j)));
            let got = det.alarm_size(j).expect("a size once the rows tell");
            assert_eq!(reports.last().unwrap().1, Some(got));
            assert!(
                (got.torque - m).abs() <= (0.2 * m.abs()).max(0.05),
                "actuator {j}: {got:?} against {m}"
            );
            // Within three of its standard errors, which stay small.
            assert!(
                (got.torque - m).abs() <= 3.0 * got.std,
                "{got:?} against {m}"
            );
            assert!(got.std > 0.0 && got.std < 0.05, "{got:?}");
            // The raise first, within 2 s of the onset; then updates at most once a second.
            let (raised, _) = reports[0];
            assert!((10.0..12.0).contains(&raised), "{reports:?}");
            assert!(reports.len() >= 2, "{reports:?}");
            for w in reports.windows(2) {
                assert!(w[1].0 - w[0].0 >= 0.99, "{reports:?}");
            }
        }
    }
}
