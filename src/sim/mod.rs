//! The simulated fleet: closed-loop vehicles (plant by RK4, the paper's tracking controller,
//! injected actuator faults, sensor noise, sampling jitter, dropped samples; deterministic for
//! a seed), their reference paths and formations, and the one verdict on what a detector made
//! of a run. No I/O: the tests, the scenarios and the fleet clients build on it.

pub mod acceptance;
pub mod control;
pub mod evaluate;
pub mod formation;
pub mod trajectory;

use crate::dynamics::{
    ActuatorFault, NoiseModel, Sample, TorqueMeaning, VehicleParams, measure, wrap_angle,
};
use control::{Controller, Gains};
use nalgebra::{Vector4, Vector6};
use std::f64::consts::TAU;
use trajectory::{Reference, Trajectory};

/// A small, seedable generator (SplitMix64) with normal variates by Box-Muller: fully
/// deterministic across platforms and crate versions.
#[derive(Debug, Clone)]
pub struct Rng {
    state: u64,
    spare: Option<f64>,
}

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self {
            state: seed ^ 0x9E37_79B9_7F4A_7C15,
            spare: None,
        }
    }

    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Standard normal.
    pub fn normal(&mut self) -> f64 {
        if let Some(s) = self.spare.take() {
            return s;
        }
        let u1 = 1.0 - self.uniform();
        let u2 = self.uniform();
        let r = (-2.0 * u1.ln()).sqrt();
        let (s, c) = (TAU * u2).sin_cos();
        self.spare = Some(r * s);
        r * c
    }
}

/// Everything that defines one simulated run.
#[derive(Debug, Clone)]
pub struct SimConfig {
    /// The true vehicle, including the true friction.
    pub plant: VehicleParams,
    /// The friction the vehicle's own controller assumes (defaults to the true one).
    pub controller_friction: Option<f64>,
    pub gains: Gains,
    pub trajectory: Trajectory,
    pub faults: Vec<ActuatorFault>,
    /// Nominal sample rate: how often the vehicle reports, Hz.
    pub rate: f64,
    /// How often the controller runs, Hz (a whole multiple of `rate`; `None`: at `rate`).
    pub control_rate: Option<f64>,
    /// What the samples' torques are (`None`: the interval mean when the controller runs
    /// faster than the vehicle reports, else the point command).
    pub torque: Option<TorqueMeaning>,
    /// Standard deviations of the noise on the state `[x, y, θ, ẋ, ẏ, θ̇]` the controller
    /// acts on (zero: it sees the true state). A real controller reacts to its sensors, so its
    /// commands jitter from one control period to the next.
    pub control_noise: [f64; 6],
    pub duration: f64,
    pub noise: NoiseModel,
    /// Each interval is `(1 + jitter·U(-1, 1)) / rate`.
    pub jitter: f64,
    /// Probability that a sample is lost on the way (the controller still ran).
    pub drop: f64,
    pub seed: u64,
    /// Longest RK4 step, s.
    pub max_substep: f64,
    /// Vehicle time of the first sample.
    pub start_time: f64,
}

/// The control rate a simulated vehicle aims for, Hz.
pub const CONTROL_RATE: f64 = 100.0;

impl SimConfig {
    /// Streams at `rate` Hz from a controller at the whole multiple of it nearest to
    /// [`CONTROL_RATE`] (at `rate` itself above that): below it, the samples carry
    /// interval-mean torques.
    pub fn stream_at(&mut self, rate: f64) {
        self.rate = rate;
        let n = (CONTROL_RATE / rate).round().max(1.0);
        self.control_rate = Some(rate * n);
    }

    /// Control periods per sample.
    pub fn decimation(&self) -> usize {
        self.control_rate
            .map_or(1, |c| (c / self.rate).round().max(1.0) as usize)
    }

    /// What the samples' torques are.
    pub fn torque_meaning(&self) -> TorqueMeaning {
        self.torque.unwrap_or(if self.decimation() > 1 {
            TorqueMeaning::IntervalMean
        } else {
            TorqueMeaning::Point
        })
    }

    /// The reference path over the run, `[x, y]` at `points` evenly spaced times (for a map).
    pub fn reference_path(&self, points: usize) -> Vec<[f64; 2]> {
        let n = points.max(2) - 1;
        (0..=n)
            .map(|k| {
                let r = self
                    .trajectory
                    .reference(self.duration * k as f64 / n as f64);
                [r.pos.x, r.pos.y]
            })
            .collect()
    }

    pub fn new(trajectory: Trajectory) -> Self {
        Self {
            plant: VehicleParams::default(),
            controller_friction: None,
            gains: Gains::default(),
            trajectory,
            faults: Vec::new(),
            rate: 100.0,
            control_rate: None,
            torque: None,
            control_noise: [0.0; 6],
            duration: 60.0,
            noise: NoiseModel::default(),
            jitter: 0.0,
            drop: 0.0,
            seed: 1,
            max_substep: 0.002,
            start_time: 0.0,
        }
    }
}

/// One simulated instant.
#[derive(Debug, Clone, Copy)]
pub struct Record {
    /// What the vehicle reports: noisy y (θ wrapped to (-π, π]) and the commanded torques.
    pub sample: Sample,
    pub truth: Vector6<f64>,
    pub reference: Reference,
    /// The fault torque w at this instant.
    pub fault: Vector4<f64>,
    /// Lost on the way: a detector must not see it.
    pub dropped: bool,
}

/// Streams records of a run; the vehicle starts on its reference with the reference velocity.
#[derive(Debug, Clone)]
pub struct Simulator {
    cfg: SimConfig,
    controller: Controller,
    rng: Rng,
    x: Vector6<f64>,
    t: f64,
    steps: u64,
    last_control: f64,
    /// The mean command over the interval the next sample closes.
    interval_mean: Option<Vector4<f64>>,
}

impl Simulator {
    pub fn new(cfg: SimConfig) -> Self {
        let mut ctrl_params = cfg.plant;
        if let Some(b) = cfg.controller_friction {
            ctrl_params.friction = b;
        }
        let r = cfg.trajectory.reference(0.0);
        let x = Vector6::new(r.pos.x, r.pos.y, r.pos.z, r.vel.x, r.vel.y, r.vel.z);
        Self {
            controller: Controller::new(ctrl_params, cfg.gains),
            rng: Rng::new(cfg.seed),
            x,
            t: 0.0,
            steps: 0,
            last_control: 0.0,
            interval_mean: None,
            cfg,
        }
    }

    pub fn config(&self) -> &SimConfig {
        &self.cfg
    }

    /// The controller's command for the state it sees at `t`.
    fn command(&mut self, t: f64, reference: &Reference) -> Vector4<f64> {
        let mut seen = self.x;
        if self.cfg.control_noise.iter().any(|s| *s > 0.0) {
            for (v, s) in seen.iter_mut().zip(self.cfg.control_noise) {
                *v += s * self.rng.normal();
            }
        }
        let tau = self
            .controller
            .torque(&seen, reference, t - self.last_control);
        self.last_control = t;
        tau
    }

    fn fault_torque(&self, t: f64, tau: &Vector4<f64>) -> Vector4<f64> {
        self.cfg
            .faults
            .iter()
            .fold(Vector4::zeros(), |w, f| w + f.torque(t, tau))
    }
}

impl Iterator for Simulator {
    type Item = Record;

    fn next(&mut self) -> Option<Record> {
        if self.t > self.cfg.duration + 1e-9 {
            return None;
        }
        let t = self.t;
        let reference = self.cfg.trajectory.reference(t);
        let tau = self.command(t, &reference);
        let n = self.cfg.noise.sigma();
        let mut y = measure(&self.x);
        for (v, s) in y.iter_mut().zip(n) {
            *v += s * self.rng.normal();
        }
        y[2] = wrap_angle(y[2]);
        let dropped = self.cfg.drop > 0.0 && self.rng.uniform() < self.cfg.drop;
        let reported = match self.cfg.torque_meaning() {
            TorqueMeaning::Point => tau,
            // The first sample closes no interval: it reports its own command.
            TorqueMeaning::IntervalMean => self.interval_mean.unwrap_or(tau),
        };
        let record = Record {
            sample: Sample {
                t: self.cfg.start_time + t,
                y: y.into(),
                tau: reported.into(),
            },
            truth: self.x,
            reference,
            fault: self.fault_torque(t, &tau),
            dropped,
        };

        // Up to the next sample: the controller runs `n` times, each command held over its
        // control period.
        let n = self.cfg.decimation();
        let period = 1.0 / self.cfg.control_rate.unwrap_or(self.cfg.rate);
        let (mut tc, mut command, mut sum) = (t, tau, Vector4::zeros());
        for i in 0..n {
            if i > 0 {
                let r = self.cfg.trajectory.reference(tc);
                command = self.command(tc, &r);
            }
            let jitter = self.cfg.jitter * (2.0 * self.rng.uniform() - 1.0);
            let interval = period * (1.0 + jitter);
            let steps = (interval / self.cfg.max_substep).ceil().max(1.0) as usize;
            let h = interval / steps as f64;
            for k in 0..steps {
                let ts = tc + k as f64 * h;
                let actual = command + self.fault_torque(ts, &command);
                self.x = self.cfg.plant.rk4_step(&self.x, &actual, h);
            }
            sum += command * interval;
            tc += interval;
        }
        self.interval_mean = Some(sum / (tc - t));
        self.steps += 1;
        // Regular sampling keeps an exact clock (k / rate) instead of accumulating rounding.
        self.t = if self.cfg.jitter == 0.0 {
            self.steps as f64 * period * n as f64
        } else {
            tc
        };
        Some(record)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use trajectory::{Heading, Path};

    #[test]
    fn same_seed_same_run() {
        let mut cfg = SimConfig::new(Trajectory::new(
            Path::Circle {
                radius: 2.0,
                speed: 1.0,
            },
            Heading::AlongPath,
        ));
        cfg.duration = 2.0;
        cfg.jitter = 0.2;
        cfg.drop = 0.05;
        let a: Vec<_> = Simulator::new(cfg.clone()).map(|r| r.sample).collect();
        let b: Vec<_> = Simulator::new(cfg.clone()).map(|r| r.sample).collect();
        assert_eq!(a, b);
        cfg.seed = 2;
        let c: Vec<_> = Simulator::new(cfg).map(|r| r.sample).collect();
        assert_ne!(a, c);
    }

    #[test]
    fn normal_has_unit_variance() {
        let mut r = Rng::new(7);
        let n = 200_000;
        let (mut s, mut s2) = (0.0, 0.0);
        for _ in 0..n {
            let v = r.normal();
            s += v;
            s2 += v * v;
        }
        let mean = s / n as f64;
        assert!(mean.abs() < 0.01);
        assert!((s2 / n as f64 - 1.0).abs() < 0.02);
    }
}
