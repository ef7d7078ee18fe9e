//! Friction estimation (paper section 3.2, eq. 17, and the least-squares estimator we ship).
//!
//! The model's rows give, with `u = B_v(θ) τ` the acceleration the torques alone would cause:
//!
//! ```text
//! ẍ = -(β/m) ẋ + u_x,   ÿ = -(β/m) ẏ + u_y,   θ̈ = -(β/I) θ̇ + u_θ,   u_θ = h(τ1 - τ2 - τ3 + τ4)
//! ```
//!
//! [`FrictionRls`] filters both sides of each row with the same `F(s) = 1/(T s + 1)²`, so no
//! signal is ever differenced raw, and fits β by exponentially weighted least squares:
//!
//! ```text
//! F u_x - s²F x = β · (sF x)/m        (and the same for y)
//! F u_θ - sF θ̇  = β · (F θ̇)/I
//! ```
//!
//! The translational rows use the measured positions through the state-variable filter rather
//! than the observers' velocity estimates, which are built with β̄ and would pull β̂ towards β̄.
//! Weighting is exponential in time (forgetting time T_f), so irregular sampling is handled.
//!
//! [`Eq17`] is the paper's estimator, corrected in sign and gated against small yaw rate:
//! `β̂ = I/θ̇ · [h(τ1 - τ2 - τ3 + τ4) - θ̈]`, kept for comparison.

use super::fault_fit::{self, FaultFit};
use super::zoh;
use crate::parameters::{Parameter, Range, Ranged};
use nalgebra::{Matrix2, Vector2, Vector3, Vector4};
use serde::{Deserialize, Serialize};

/// Settings of the least-squares friction estimator.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "server", derive(utoipa::ToSchema))]
#[serde(default, deny_unknown_fields)]
pub struct FrictionConfig {
    /// T of the filter F(s) = 1/(T s + 1)², s.
    pub filter_time: f64,
    /// Forgetting time constant of the weighted least squares, s.
    pub forgetting_time: f64,
    /// Converged once the estimate's standard error is below this fraction of the estimate
    /// (of 1.0 for estimates below 1.0: the noise floor is absolute).
    pub convergence: f64,
    /// Least time of learning before the estimate may count as converged, s.
    pub min_time: f64,
    /// Clean time that must follow a row before it enters the fit, s.
    pub commit_delay: f64,
}

impl Default for FrictionConfig {
    fn default() -> Self {
        Self {
            filter_time: 0.5,
            forgetting_time: 30.0,
            convergence: 0.02,
            min_time: 5.0,
            commit_delay: 1.0,
        }
    }
}

impl FrictionConfig {
    /// The time constants of the estimator's two first-order decays, s: the forgetting's and
    /// the filters' (the order [`FrictionRls::update`] takes their decays in).
    pub fn time_constants(&self) -> [f64; 2] {
        [self.forgetting_time, self.filter_time]
    }
}

impl Ranged for FrictionConfig {
    const PARAMETERS: &'static [Parameter<Self>] = &[
        Parameter {
            name: "filter_time",
            value: |f| Some(f.filter_time),
            range: Range::closed(0.01, 100.0, "0.01 to 100 s"),
        },
        Parameter {
            name: "forgetting_time",
            value: |f| Some(f.forgetting_time),
            range: Range::closed(0.1, 1e6, "0.1 to 1,000,000 s"),
        },
        Parameter {
            name: "convergence",
            value: |f| Some(f.convergence),
            range: Range::closed(1e-4, 1.0, "0.0001 to 1"),
        },
        Parameter {
            name: "min_time",
            value: |f| Some(f.min_time),
            range: Range::closed(0.0, 86400.0, "0 to 86,400 s"),
        },
        Parameter {
            name: "commit_delay",
            value: |f| Some(f.commit_delay),
            range: Range::closed(0.0, 3600.0, "0 to 3600 s"),
        },
    ];
}

/// Relative standard error up to which the data supports an estimate.
pub const SUPPORTED_ERROR: f64 = 0.25;

/// How much the motion so far tells about β.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "server", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum Excitation {
    /// Nothing has been learned yet.
    None,
    /// An estimate exists, but its standard error is too large for it to mean anything (slow
    /// or straight motion): it is reported as such and not used.
    Insufficient,
    /// The estimate is supported by the data.
    Sufficient,
}

/// Six channels (x, y, θ̇, u_x, u_y, u_θ) through `F(s) = 1/(T s + 1)²`, as states
/// `[F q, sF q]`, discretised exactly with the input held over each interval.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct StateVariableFilter {
    t: f64,
    /// 1/T², for the per-sample path.
    inv_t2: f64,
    /// `[[0, 1], [-1/T², -2/T]]` is `λ I + N` with the double pole λ = -1/T and `N² = 0`.
    pole: f64,
    nilpotent: Matrix2<f64>,
    cached_dt: f64,
    phi: Matrix2<f64>,
    gamma_b: Vector2<f64>,
    /// `[F q, sF q]` of each channel.
    w: [Channels; 2],
    /// The measured channels at the end of the last interval (the commanded ones are held
    /// over it, so their end is `w`'s input).
    current: [f64; 4],
}

/// One value per channel, as two groups of four lanes: the measured `[x, y, θ̇, ρ1]` and the
/// commanded `[u_x, u_y, u_θ, ρ2]`, so that the filter's step is vector arithmetic. Channel c
/// (x, y, θ̇, u_x, u_y, u_θ) is lane `c % 3` of group `c / 3`; the fourth lanes carry the
/// columns of `B_v(θ)` for the fault fit ([`super::fault_fit`]).
type Channels = [[f64; 4]; 2];

/// (group, lane) of channel c (x, y, θ̇, u_x, u_y, u_θ).
const fn lane(c: usize) -> (usize, usize) {
    (c / 3, c % 3)
}

impl StateVariableFilter {
    fn new(t: f64) -> Self {
        let m = Matrix2::new(0.0, 1.0, -1.0 / (t * t), -2.0 / t);
        let pole = 0.5 * (m[(0, 0)] + m[(1, 1)]);
        Self {
            t,
            inv_t2: 1.0 / (t * t),
            pole,
            nilpotent: m - Matrix2::identity() * pole,
            cached_dt: f64::NAN,
            phi: Matrix2::identity(),
            gamma_b: Vector2::zeros(),
            w: [[[0.0; 4]; 2]; 2],
            current: [0.0; 4],
        }
    }

    fn reset(&mut self, q: &Channels) {
        self.w = [*q, [[0.0; 4]; 2]];
        self.current = q[0];
    }

    /// Advances over `dt` with `held` as the input over the interval; `current` is the
    /// measured channels' value at the end of it, and `decayed` is `e^{-Δt/T} - 1`.
    // Inlined into both builds of `Detector::push` (`detector::wide`).
    #[inline(always)]
    fn step(&mut self, dt: f64, decayed: f64, held: &Channels, current: &[f64; 4]) {
        if !zoh::same_interval(dt, self.cached_dt) {
            let (phi, gamma, _) = zoh::repeated_m1(self.pole, &self.nilpotent, dt, decayed);
            self.phi = phi;
            self.gamma_b = gamma.column(1) / (self.t * self.t);
            self.cached_dt = dt;
        }
        let (p, g) = (&self.phi, &self.gamma_b);
        let (p00, p01, p10, p11) = (p[(0, 0)], p[(0, 1)], p[(1, 0)], p[(1, 1)]);
        let [w0, w1] = &mut self.w;
        // Both groups as one run of eight channels, which the compiler vectorises better than
        // group by group. Not fused (`mul_add`): then it does not vectorise it at all.
        let (w0, w1, held) = (
            w0.as_flattened_mut(),
            w1.as_flattened_mut(),
            held.as_flattened(),
        );
        for j in 0..8 {
            let (v, r) = (w0[j], w1[j]);
            w0[j] = p00 * v + p01 * r + g[0] * held[j];
            w1[j] = p10 * v + p11 * r + g[1] * held[j];
        }
        self.current = *current;
    }

    fn value(&self, c: usize) -> f64 {
        let (g, j) = lane(c);
        self.w[0][g][j]
    }

    fn rate(&self, c: usize) -> f64 {
        let (g, j) = lane(c);
        self.w[1][g][j]
    }

    /// s²F q = (q - F q - 2T sF q)/T² at the end of the interval. It takes the input's value
    /// there, not the held one: with the held value a ramp would read an acceleration of
    /// -q̇Δt/(2T²), a bias of the order of the friction term itself. For a measured channel.
    fn accel(&self, c: usize) -> f64 {
        let [w0, w1] = &self.w;
        (-2.0 * self.t).mul_add(w1[0][c], self.current[c] - w0[0][c]) * self.inv_t2
    }
}

/// Which fits take a sample's rows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Fits {
    /// The friction fit (healthy data only).
    pub friction: bool,
    /// The fault fit (while an alarm or a fault pattern needs a size).
    pub faults: bool,
}

/// What the torques command over an interval: `u` = B_v(θ) τ, and B_v's entries (ρ1, ρ2)
/// (eq. 5), which the fault fit's columns are made of.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Commanded {
    /// B_v(θ) τ.
    pub u: Vector3<f64>,
    /// (ρ1, ρ2) of θ.
    pub rho: (f64, f64),
}

/// Exponentially weighted least-squares estimate of β from all three rows of the model.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct FrictionRls {
    cfg: FrictionConfig,
    /// 1/m and 1/I, for the per-sample path.
    inv_mass: f64,
    inv_inertia: f64,
    filter: StateVariableFilter,
    since_reset: f64,
    learned_for: f64,
    /// Rows enter the fit only after `commit_delay` s of clean data have followed them: a fault
    /// biases the regression from its onset, but the residuals take a while to show it. Rows
    /// pass through two pending blocks of that length, and a suspicious sample discards both.
    committed: Sums,
    older: Sums,
    newer: Sums,
    block_age: f64,
    /// The estimate before the last commit: convergence also asks that it has stopped moving.
    previous_estimate: Option<f64>,
    /// h = (a + b)/(2 I R), the yaw row's gain.
    yaw_gain: f64,
    /// The fault torques' fit over the same rows, learning from every row.
    faults: FaultFit,
    fault_decay: zoh::Decay,
    /// Time since the fault fit started afresh, s: its rows wait out the filters' response to
    /// the fault's onset (3 T, after which the step response is within 20 % of its end and
    /// what it still misses is 2.5 % of a second's rows), which would bias the torque low.
    fault_age: f64,
}

/// Exponentially weighted sums of one regression.
#[derive(Debug, Clone, Copy, Default, serde::Serialize, serde::Deserialize)]
struct Sums {
    pp: f64,
    py: f64,
    yy: f64,
    n: f64,
    time: f64,
}

impl Sums {
    fn decay(&mut self, lambda: f64) {
        self.pp *= lambda;
        self.py *= lambda;
        self.yy *= lambda;
        self.n *= lambda;
    }

    fn add(&mut self, other: &Sums) {
        self.pp += other.pp;
        self.py += other.py;
        self.yy += other.yy;
        self.n += other.n;
        self.time += other.time;
    }
}

impl FrictionRls {
    /// An estimator with nothing learned, for a vehicle of this mass and inertia.
    pub fn new(cfg: FrictionConfig, mass: f64, inertia: f64, yaw_gain: f64) -> Self {
        Self {
            cfg,
            inv_mass: 1.0 / mass,
            inv_inertia: 1.0 / inertia,
            filter: StateVariableFilter::new(cfg.filter_time),
            since_reset: 0.0,
            learned_for: 0.0,
            committed: Sums::default(),
            older: Sums::default(),
            newer: Sums::default(),
            block_age: 0.0,
            previous_estimate: None,
            yaw_gain,
            faults: FaultFit::default(),
            fault_decay: zoh::Decay::new(fault_fit::WINDOW),
            fault_age: 0.0,
        }
    }

    fn inputs(y: &Vector4<f64>, c: &Commanded) -> Channels {
        let (r1, r2) = c.rho;
        [Self::measured(y, r1), [c.u[0], c.u[1], c.u[2], r2]]
    }

    /// The measured channels of `y`: x, y and θ̇ (and ρ1, which rides in the fourth lane).
    fn measured(y: &Vector4<f64>, r1: f64) -> [f64; 4] {
        [y[0], y[1], y[3], r1]
    }

    /// Restarts the filters from one measurement and its command (after a start or a gap);
    /// what has been learned so far is kept.
    pub fn reset(&mut self, y: &Vector4<f64>, c: &Commanded) {
        self.filter.reset(&Self::inputs(y, c));
        self.since_reset = 0.0;
        self.restart_faults();
    }

    /// The fault torques' fit (see [`super::fault_fit`]).
    pub fn faults(&self) -> &FaultFit {
        &self.faults
    }

    /// Starts the fault fit afresh: a new fault pattern.
    pub fn restart_faults(&mut self) {
        self.faults.restart();
        self.fault_age = 0.0;
    }

    /// Advances the filters over `dt` with `y` = [x, y, θ, θ̇] and the command `c` held over
    /// the interval (`y_end` is the measurement at its end), and, once the
    /// filters have settled, adds the three rows to the fits `fits` names. `decayed` is `e^{-Δt/τ} - 1` of
    /// [`FrictionConfig::time_constants`] over the interval ([`zoh::Decays::over`]).
    // Inlined into both builds of `Detector::push` (`detector::wide`).
    #[inline(always)]
    pub fn update(
        &mut self,
        dt: f64,
        decayed: [f64; 2],
        y: &Vector4<f64>,
        y_end: &Vector4<f64>,
        c: &Commanded,
        fits: Fits,
    ) {
        let Fits {
            friction: learn,
            faults: sizing,
        } = fits;
        let [forgetting, filter] = decayed;
        self.filter.step(
            dt,
            filter,
            &Self::inputs(y, c),
            &Self::measured(y_end, c.rho.0),
        );
        self.since_reset += dt;
        // The filters start from rest while the vehicle may be moving: their transient
        // (t/T)·e^{-t/T} is below 1e-3 of the initial error after 10 T.
        let settled = self.since_reset >= 10.0 * self.cfg.filter_time;
        let f = &self.filter;
        let rows = [
            (f.value(3) - f.accel(0), f.rate(0) * self.inv_mass),
            (f.value(4) - f.accel(1), f.rate(1) * self.inv_mass),
            (f.value(5) - f.rate(2), f.value(2) * self.inv_inertia),
        ];
        self.fault_age += dt;
        if sizing && settled && self.fault_age >= 3.0 * self.cfg.filter_time {
            let lambda = self.fault_decay.factor(dt);
            let rho_f = (f.w[0][0][3], f.w[0][1][3]);
            self.faults.add(lambda, &rows, rho_f, self.yaw_gain);
        }
        if !learn {
            self.older = Sums::default();
            self.newer = Sums::default();
            self.block_age = 0.0;
            return;
        }
        if !settled {
            return;
        }
        let lambda = 1.0 + forgetting;
        for s in [&mut self.committed, &mut self.older, &mut self.newer] {
            s.decay(lambda);
        }
        for (yv, phi) in rows {
            let n = &mut self.newer;
            n.pp = phi.mul_add(phi, n.pp);
            n.py = phi.mul_add(yv, n.py);
            n.yy = yv.mul_add(yv, n.yy);
            n.n += 1.0;
        }
        self.newer.time += dt;
        self.block_age += dt;
        if self.block_age >= self.cfg.commit_delay {
            self.previous_estimate = self.solution();
            let older = std::mem::replace(&mut self.older, self.newer);
            self.committed.add(&older);
            self.learned_for += older.time;
            self.newer = Sums::default();
            self.block_age = 0.0;
        }
    }

    /// The unconstrained least-squares solution.
    fn solution(&self) -> Option<f64> {
        let c = &self.committed;
        (c.pp > 1e-9).then(|| c.py / c.pp)
    }

    /// β̂, once any excitation has been seen: the least-squares estimate within the physical
    /// range (for one parameter, the unconstrained one clamped to it).
    pub fn estimate(&self) -> Option<f64> {
        let r = crate::dynamics::VehicleParams::FRICTION;
        self.solution().map(|b| b.clamp(r.lo, r.hi))
    }

    /// The standard error of the unconstrained estimate.
    pub fn std_error(&self) -> Option<f64> {
        let beta = self.solution()?;
        let c = &self.committed;
        let rss = (c.yy - beta * c.py).max(0.0);
        let var = rss / (c.n - 1.0).max(1.0);
        // The fit's residuals are dominated by the sensor noise that enters s²F x directly
        // (white, sample to sample), so no correlation correction is applied.
        Some((var / c.pp).sqrt())
    }

    /// Whether the data can support the estimate: its standard error is within
    /// [`SUPPORTED_ERROR`] of it (of 1 for estimates below 1: the noise floor is absolute).
    pub fn excitation(&self) -> Excitation {
        match (self.solution(), self.std_error()) {
            (Some(b), Some(se)) if se <= SUPPORTED_ERROR * b.abs().max(1.0) && b > -2.0 * se => {
                Excitation::Sufficient
            }
            (Some(_), _) => Excitation::Insufficient,
            _ => Excitation::None,
        }
    }

    /// The estimate has learned long enough, its standard error is within the convergence
    /// tolerance, and it has stopped moving.
    pub fn converged(&self) -> bool {
        match (self.solution(), self.std_error(), self.previous_estimate) {
            (Some(b), Some(se), Some(prev)) => {
                let tol = self.cfg.convergence * b.max(1.0);
                self.learned_for >= self.cfg.min_time
                    && b > 0.0
                    && se <= tol
                    && (b - prev).abs() <= 0.25 * tol
            }
            _ => false,
        }
    }
}

/// The paper's eq. 17 (corrected sign), with first-order filters of time constant 0.1 s
/// on θ̇ and on the torque term, the derivative taken through the same filter, evaluated only
/// while |θ̇| exceeds `min_yaw_rate`, and the result smoothed with a 1 s time constant.
#[derive(Debug, Clone)]
pub struct Eq17 {
    inertia: f64,
    filter: zoh::Decay,
    output: zoh::Decay,
    min_yaw_rate: f64,
    rate_f: f64,
    u_f: f64,
    estimate: Option<f64>,
}

impl Eq17 {
    /// An estimator for a vehicle of this yaw inertia.
    pub fn new(inertia: f64) -> Self {
        Self {
            inertia,
            filter: zoh::Decay::new(0.1),
            output: zoh::Decay::new(1.0),
            min_yaw_rate: 0.1,
            rate_f: 0.0,
            u_f: 0.0,
            estimate: None,
        }
    }

    /// `u_theta` = h(τ1 - τ2 - τ3 + τ4).
    pub fn update(&mut self, dt: f64, theta_dot: f64, u_theta: f64) {
        let a = self.filter.gain(dt);
        let prev = self.rate_f;
        self.rate_f += a * (theta_dot - self.rate_f);
        self.u_f += a * (u_theta - self.u_f);
        let accel = (self.rate_f - prev) / dt;
        if self.rate_f.abs() < self.min_yaw_rate {
            return;
        }
        let raw = self.inertia / self.rate_f * (self.u_f - accel);
        let b = self.output.gain(dt);
        self.estimate = Some(match self.estimate {
            Some(e) => e + b * (raw - e),
            None => raw,
        });
    }

    /// β̂, once the vehicle has turned fast enough.
    pub fn estimate(&self) -> Option<f64> {
        self.estimate
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A command of the yaw row alone.
    fn yaw_only(u_theta: f64) -> Commanded {
        Commanded {
            u: Vector3::new(0.0, 0.0, u_theta),
            rho: (0.0, 0.0),
        }
    }

    /// Exact yaw-only motion under a sinusoidal torque term: θ̈ = -(β/I) θ̇ + u_θ.
    #[test]
    fn rls_recovers_friction_from_yaw_row() {
        let (m, i, beta) = (6.0, 0.0945, 0.8);
        let mut rls = FrictionRls::new(FrictionConfig::default(), m, i, 30.0);
        let mut eq17 = Eq17::new(i);
        let dt = 0.01;
        let mut rate: f64 = 0.5;
        let mut t = 0.0;
        let u_of = |t: f64| 6.0 + 4.0 * (0.7 * t).sin();
        rls.reset(&Vector4::new(0.0, 0.0, 0.0, rate), &yaw_only(u_of(0.0)));
        let [forgetting, filter] = FrictionConfig::default().time_constants();
        let decayed = zoh::Decays::new([forgetting, filter, 0.0, 0.0]).over(dt);
        for _ in 0..3000 {
            let u = u_of(t);
            // Exact solution of the linear ODE over one step with u held.
            let k = -beta / i;
            let next = rate * (k * dt).exp() + u * (k * dt).exp_m1() / k;
            rls.update(
                dt,
                [decayed[0], decayed[1]],
                &Vector4::new(0.0, 0.0, 0.0, 0.5 * (rate + next)),
                &Vector4::new(0.0, 0.0, 0.0, next),
                &yaw_only(u),
                Fits {
                    friction: true,
                    faults: true,
                },
            );
            eq17.update(dt, next, u);
            rate = next;
            t += dt;
        }
        let b = rls.estimate().unwrap();
        assert!((b - beta).abs() < 0.01 * beta, "{b}");
        assert!(rls.converged());
        let e = eq17.estimate().unwrap();
        assert!((e - beta).abs() < 0.1 * beta, "eq17 {e}");
    }

    #[test]
    fn no_excitation_no_estimate() {
        let mut rls = FrictionRls::new(FrictionConfig::default(), 6.0, 0.0945, 30.0);
        rls.reset(&Vector4::zeros(), &yaw_only(0.0));
        let [forgetting, filter] = FrictionConfig::default().time_constants();
        let decayed = zoh::Decays::new([forgetting, filter, 0.0, 0.0]).over(0.01);
        for _ in 0..1000 {
            rls.update(
                0.01,
                [decayed[0], decayed[1]],
                &Vector4::zeros(),
                &Vector4::zeros(),
                &yaw_only(0.0),
                Fits {
                    friction: true,
                    faults: true,
                },
            );
        }
        assert!(rls.estimate().is_none());
        assert!(!rls.converged());
    }
}
