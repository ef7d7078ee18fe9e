//! Thresholds δ_j, derived from the sensor noise and the friction uncertainty, and scheduled on
//! the motion the vehicle actually makes.
//!
//! With the exact-cancellation design, the output error of observer j in a fault-free run is
//!
//! ```text
//! e_j = y - C x̂_j ≈ n_pos  (sensor noise, high-passed by the observer, then low-passed by the
//!                            residual filter)
//!                 + position response of ė = N e + P_j ΔA x  (friction mismatch, ΔA = A(β) - Ā(β̄))
//! ```
//!
//! The mismatch drives only the velocity rows, with the input
//! `u(t) = -Δβ (v(t)/m + P_j[4..5, 6] θ̇(t)/I)`, `‖P_j[4..5, 6]‖ = c = 1/(√2 m R h)`, so
//! `‖u(t)‖ ≤ Δβ a(t)` with the *mismatch rate* `a = ‖v‖/m + c |θ̇|/I` (1/s). Each position
//! coordinate answers through `G(s) = 1/((s + λ1)(s + λ2))` (λ = -p > 0, the block
//! `[[-l1, 1], [-l2, -β̄/m]]`), then through the residual filter `1/(τ_r s + 1)`. Both impulse
//! responses are non-negative (real poles), so the bias obeys `‖e(t)‖ ≤ Δβ ∫ g(t-s) a(s) ds`.
//!
//! **The static threshold** (the paper's single δ_th) bounds `a` by the configured envelope:
//! `a ≤ a_max = max_speed/m + c max_yaw_rate/I`, and `∫g = 1/(λ1 λ2)`:
//!
//! ```text
//! δ_static = n_σ σ' + margin · Δβ a_max / (λ1 λ2)
//! σ' = σ · √(α / (2 - α)),  α = 1 - e^{-Δt/τ_r}  (white noise through the residual filter)
//! ```
//!
//! **The scheduled threshold** bounds the bias by the motion actually seen. Since `g ≥ 0`, the
//! tightest bound that any function of the motion can give is the motion itself filtered
//! through the observer's own position dynamics, `B(t) = (g ∗ a)(t)`:
//!
//! ```text
//! ‖e(t)‖ ≤ Δβ B(t),   B = a → [[-l1, 1], [-l2, -β̄/m]] (velocity row in, position out)
//!                          → residual filter
//! δ(t) = n_σ σ' + margin · Δβ · H(t),   H(t) = max(B(t), H(t⁻) e^{-Δt/T})
//! ```
//!
//! `B` is computed exactly as the residual is: the position block advanced with the same Φ, Γ
//! the bank uses for the interval (the mismatch rate held over it at the larger of its two
//! end values, which bounds it when it is monotone within the interval), then the same
//! first-order filter. Every weight
//! of both steps is non-negative, so the discrete bias obeys the bound sample by sample.
//!
//! It is causal and safe: at every instant the threshold is at least `margin` times the
//! largest bias the motion seen can have caused, so the bias cannot reach it, however the
//! vehicle accelerates; the threshold crosses any level before the bias does. `H` holds the
//! peak and decays with time constant `T = envelope_decay`, so that the threshold falls more
//! slowly than the bias can after the vehicle slows down. `a(t)` uses the measured yaw rate
//! and the speed of the observer whose residual is smallest (its velocity follows the
//! commanded torques at once; `‖v̂‖ ≤ ‖z_v‖ + c|θ̇|` avoids a sine and cosine). At rest the
//! mismatch term vanishes and the threshold is the noise term alone; in steady motion at the
//! envelope's bound, `B` tends to `a_max/(λ1 λ2)` and δ to the static threshold.
//!
//! A peak-hold of `a` itself (`E(t) = max(a, E e^{-Δt/T})`, bias ≤ `Δβ E K`,
//! `K = 1/((λ1 - 1/T)(λ2 - 1/T))`) is also a bound, but never a tighter one (`K E ≥ B`), and a
//! brief yaw-rate pulse (a fault's own first half-second) would hold it up for seconds.
//!
//! **Between samples.** When the robot controls faster than it streams, the bank does not see
//! the torques inside an interval. For commands that move by `Δτ` over an interval (estimated
//! from consecutive samples, `Δτ_k = τ_k - τ_{k-1}`), linearly within it, the error the bank
//! makes over the interval is, with `Γ₁` the first-order-hold matrix of `discretize`,
//!
//! ```text
//! point torques (τ_{k-1} held):   ∫ e^{N(Δt-s)} G Δτ s/Δt ds = Γ₁ G Δτ ≈ (Δt/2) G Δτ
//! interval means (τ̄ held):        ∫ e^{N(Δt-s)} G Δτ (s/Δt - ½) ds = (Γ₁ - Γ/2) G Δτ
//!                                                               ≈ -(N Δt²/12) G Δτ
//! ```
//!
//! Divided by `Γ ≈ Δt`, each is a disturbance held over the interval on the velocity rows, of
//! norm `D = κ ‖G Δτ‖` with `κ = ½` (point) or `κ = ‖N‖Δt/6` (interval mean, twice the
//! first-order value). `‖G Δτ‖ ≤ ‖(B_v Δτ)_xy‖ + c |(B_v Δτ)_θ|`. It enters exactly like the
//! mismatch: `B_d = g ∗ D`, held the same way, and
//!
//! ```text
//! δ(t) = n_σ σ' + margin · (Δβ H_a(t) + H_d(t))
//! ```
//!
//! Both grow with Δt (D ∝ Δt for point torques, ∝ Δt² for interval means, since Δτ ∝ Δt).
//! Samples at the control rate carry no such error (the command is constant over the
//! interval): the term scales with the share of the interval that lies past the first
//! control period, `1 - T_c/Δt`, and is zero for intervals under 1.5 `T_c`, which hold one
//! command however their stamps jitter.
//!
//! `Δβ` depends on what the detector knows of friction: `friction_uncertainty · β̄` with a
//! fixed β̄, `friction_prior_uncertainty · β̄` while `auto` runs on its prior, and
//! `max(auto_friction_uncertainty, 3 σ_β̂/β̄) · β̄` once it has converged.
//!
//! `calibrate` replaces these with thresholds measured on fault-free data.

use super::design::Design;
use super::zoh::Decay;
use crate::dynamics::{NoiseModel, VehicleParams};
use crate::parameters::{Parameter, Range, Ranged};
use serde::{Deserialize, Serialize};

/// What the default thresholds are derived from.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "server", derive(utoipa::ToSchema))]
#[serde(default, deny_unknown_fields)]
pub struct ThresholdModel {
    /// The sensor noise.
    pub noise: NoiseModel,
    /// |β - β̄| / β̄ the detector must tolerate with a fixed β̄.
    pub friction_uncertainty: f64,
    /// The same once the auto-friction estimator has converged.
    pub auto_friction_uncertainty: f64,
    /// The same while `auto` runs on the configured β̄ as a prior (its estimate has not
    /// converged by `max_warmup`).
    pub friction_prior_uncertainty: f64,
    /// The operating envelope's bound: largest speed, m/s. The thresholds follow the motion
    /// seen, up to this.
    pub max_speed: f64,
    /// The operating envelope's bound: largest yaw rate, rad/s.
    pub max_yaw_rate: f64,
    /// Time constant T with which the held bias bound decays after the vehicle slows, s.
    pub envelope_decay: f64,
    /// Nominal sample rate, Hz (for the static thresholds' noise term; the scheduled ones use
    /// the actual interval).
    pub sample_rate: f64,
    /// The rate the vehicle's wheel controllers run at, Hz: samples at this rate carry no
    /// inter-sample error.
    pub control_rate: f64,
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
            friction_prior_uncertainty: 0.5,
            max_speed: 1.0,
            max_yaw_rate: 1.0,
            envelope_decay: 2.0,
            sample_rate: 100.0,
            control_rate: 100.0,
            n_sigma: 5.0,
            margin: 1.5,
        }
    }
}

/// A floor that keeps a noise-free, friction-exact configuration from alarming on rounding.
const FLOOR: f64 = 1e-4;

/// Below this a decaying bound is zero. A value that decays geometrically would otherwise
/// reach the subnormal range (a parked vehicle, an interval that fed the inter-sample bound
/// once), where every operation on it takes a hundred times longer.
pub(super) const NEGLIGIBLE: f64 = 1e-100;

/// `x`, or 0 when it is negligible.
pub(super) fn flush(x: f64) -> f64 {
    if x.abs() < NEGLIGIBLE { 0.0 } else { x }
}

/// `a.max(b)` for a `b` that is never NaN: one comparison, where `max` also tests `a` for
/// NaN (and gives `b` then, as this does).
#[inline(always)]
pub(super) fn at_least(a: f64, b: f64) -> f64 {
    if a > b { a } else { b }
}

/// `a.min(b)` for a `b` that is never NaN, in one comparison (a NaN `a` gives `b`, as with
/// `min`).
#[inline(always)]
pub(super) fn at_most(a: f64, b: f64) -> f64 {
    if a < b { a } else { b }
}

/// `c = ‖P_j[4..5, 6]‖ = 1/(√2 m R h)`: how strongly the yaw rate's friction reaches the
/// velocity rows of every observer.
pub fn yaw_coupling(p: &VehicleParams) -> f64 {
    1.0 / (std::f64::consts::SQRT_2 * p.mass * p.wheel_radius * p.h())
}

/// The mismatch rate `a = ‖v‖/m + c |θ̇|/I` (1/s): the friction-mismatch acceleration per unit
/// of friction error at this motion.
pub fn mismatch_rate(p: &VehicleParams, speed: f64, yaw_rate: f64) -> f64 {
    MotionRate::new(p).of(speed, yaw_rate)
}

/// [`mismatch_rate`] with its constants computed once, for the per-sample path.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MotionRate {
    /// 1/m
    inv_mass: f64,
    /// c
    coupling: f64,
    /// c/I
    coupling_over_inertia: f64,
}

impl MotionRate {
    /// The constants of a vehicle.
    pub fn new(p: &VehicleParams) -> Self {
        let c = yaw_coupling(p);
        Self {
            inv_mass: 1.0 / p.mass,
            coupling: c,
            coupling_over_inertia: c / p.inertia,
        }
    }

    /// `a` for a speed and a yaw rate.
    pub fn of(&self, speed: f64, yaw_rate: f64) -> f64 {
        speed * self.inv_mass + self.coupling_over_inertia * yaw_rate.abs()
    }

    /// `c`.
    pub fn coupling(&self) -> f64 {
        self.coupling
    }

    /// `a` for observer j's `‖z_v‖` and the measured yaw rate: `‖v̂‖ ≤ ‖z_v‖ + c |θ̇|`.
    pub fn of_observer(&self, z_speed: f64, yaw_rate: f64) -> f64 {
        self.of_speed(z_speed, self.of_yaw_rate(yaw_rate))
    }

    /// [`Self::of_observer`] with its yaw-rate part [`Self::of_yaw_rate`] given.
    #[inline(always)]
    pub fn of_speed(&self, z_speed: f64, of_yaw_rate: f64) -> f64 {
        z_speed.mul_add(self.inv_mass, of_yaw_rate)
    }

    /// The part of [`Self::of_observer`] that does not depend on the observer: `c |θ̇|` of the
    /// speed bound, and the yaw row's own rate. Added last, after the observer's speed, whose
    /// square root is on the sample's longest chain of dependent operations.
    #[inline(always)]
    pub fn of_yaw_rate(&self, yaw_rate: f64) -> f64 {
        let w = yaw_rate.abs();
        (self.coupling * w).mul_add(self.inv_mass, self.coupling_over_inertia * w)
    }
}

/// Relative friction errors up to 10 (1000 %).
const UNCERTAINTY: Range = Range::closed(0.0, 10.0, "0 to 10");
/// Sample and control rates.
const RATE: Range = Range::closed(0.1, 1e4, "0.1 to 10,000 Hz");

impl Ranged for ThresholdModel {
    const PARAMETERS: &'static [Parameter<Self>] = &[
        Parameter {
            name: "friction_uncertainty",
            value: |m| Some(m.friction_uncertainty),
            range: UNCERTAINTY,
        },
        Parameter {
            name: "auto_friction_uncertainty",
            value: |m| Some(m.auto_friction_uncertainty),
            range: UNCERTAINTY,
        },
        Parameter {
            name: "friction_prior_uncertainty",
            value: |m| Some(m.friction_prior_uncertainty),
            range: UNCERTAINTY,
        },
        Parameter {
            name: "max_speed",
            value: |m| Some(m.max_speed),
            range: Range::closed(0.0, 100.0, "0 to 100 m/s"),
        },
        Parameter {
            name: "max_yaw_rate",
            value: |m| Some(m.max_yaw_rate),
            range: Range::closed(0.0, 100.0, "0 to 100 rad/s"),
        },
        // Above the fastest admissible slowest pole's time constant (1 s, see `POLE`) and the
        // longest residual filter (1 s): the bound of the scheduled thresholds needs both.
        Parameter {
            name: "envelope_decay",
            value: |m| Some(m.envelope_decay),
            range: Range::above(1.0, 1000.0, "more than 1 s, up to 1000 s"),
        },
        Parameter {
            name: "sample_rate",
            value: |m| Some(m.sample_rate),
            range: RATE,
        },
        Parameter {
            name: "control_rate",
            value: |m| Some(m.control_rate),
            range: RATE,
        },
        Parameter {
            name: "n_sigma",
            value: |m| Some(m.n_sigma),
            range: Range::closed(0.0, 100.0, "0 to 100"),
        },
        Parameter {
            name: "margin",
            value: |m| Some(m.margin),
            range: Range::closed(0.0, 100.0, "0 to 100"),
        },
    ];
}

impl ThresholdModel {
    /// `n_σ σ'` at the nominal sample rate: the filtered sensor noise the threshold must
    /// clear.
    pub fn noise_term(&self, residual_filter: f64) -> f64 {
        let alpha = Decay::new(residual_filter).gain(1.0 / self.sample_rate);
        self.noise_term_at(alpha)
    }

    /// `n_σ σ'` for the residual filter's gain `alpha` of the actual interval: the fewer
    /// samples the filter averages, the more noise it passes.
    pub fn noise_term_at(&self, alpha: f64) -> f64 {
        let k = (alpha / (2.0 - alpha)).sqrt();
        let n = &self.noise;
        self.n_sigma * k * (n.x * n.x + n.y * n.y + n.theta * n.theta).sqrt()
    }

    /// `a_max`: the mismatch rate at the envelope's bound.
    pub fn max_mismatch_rate(&self, p: &VehicleParams) -> f64 {
        mismatch_rate(p, self.max_speed, self.max_yaw_rate)
    }

    /// The static thresholds (the same for all four observers, which are symmetric),
    /// tolerating a relative friction error `friction_uncertainty` anywhere in the envelope.
    pub fn thresholds(
        &self,
        design: &Design,
        residual_filter: f64,
        friction_uncertainty: f64,
    ) -> [f64; 4] {
        let dbeta = friction_uncertainty * design.beta_bar;
        let [p1, p2] = design.poles.position;
        let bias = dbeta * self.max_mismatch_rate(&design.params) / (p1 * p2);
        [(self.noise_term(residual_filter) + self.margin * bias).max(FLOOR); 4]
    }
}

/// The scheduled threshold's parts that change only with the design, the friction
/// knowledge or the interval: `δ(t) = noise + slope · H_a(t) + margin · H_d(t)`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Schedule {
    /// `n_σ σ'`.
    pub noise: f64,
    /// `margin · Δβ`.
    pub slope: f64,
    /// `margin`, on the inter-sample bound.
    pub margin: f64,
}

impl Schedule {
    /// δ for the held mismatch bound `h_a` and inter-sample bound `h_d`, and at least `least`
    /// (besides the floor every threshold has).
    // `h_a` comes last: it is known only at the end of the sample's longest chain of dependent
    // operations (`Detector::update_thresholds`), the rest before it.
    #[inline(always)]
    pub fn at(&self, h_a: f64, h_d: f64, least: f64) -> f64 {
        // The floors are never NaN.
        let floor = at_least(least, FLOOR);
        at_least(
            self.slope
                .mul_add(h_a, self.margin.mul_add(h_d, self.noise)),
            floor,
        )
    }
}

/// `κ` of the inter-sample term (see the module doc): the disturbance per unit of `‖G Δτ‖`
/// over an interval of `dt`, for samples with `torque` and a controller period `control`.
pub fn inter_sample_factor(
    torque: crate::dynamics::TorqueMeaning,
    dt: f64,
    control: f64,
    n_norm: f64,
) -> f64 {
    // One command per interval, with jittered stamps: nothing unseen. Compared before
    // dividing, since at the control rate, the common case, there is nothing to do.
    if dt < 1.5 * control {
        return 0.0;
    }
    let past = 1.0 - control / dt;
    past * match torque {
        crate::dynamics::TorqueMeaning::Point => 0.5,
        crate::dynamics::TorqueMeaning::IntervalMean => n_norm * dt / 6.0,
    }
}

/// A [`MismatchBound`] advanced over one interval with four candidate rates, one a lane.
#[derive(Debug, Clone, Copy)]
pub struct BoundCandidates {
    state: [[f64; 4]; 2],
    filtered: [f64; 4],
    held: [f64; 4],
    rate: [f64; 4],
}

impl BoundCandidates {
    /// H of each candidate.
    pub fn held(&self) -> [f64; 4] {
        self.held
    }

    /// The bound advanced with candidate `j`'s rate, its negligible values zero.
    // The flush is here, on what is kept, and not on [`Self::held`]: a value below
    // `NEGLIGIBLE` changes no threshold, and the thresholds wait on every operation before them.
    #[inline(always)]
    pub fn pick(&self, j: usize) -> MismatchBound {
        MismatchBound {
            state: [flush(self.state[0][j]), flush(self.state[1][j])],
            filtered: flush(self.filtered[j]),
            last_rate: self.rate[j],
            held: flush(self.held[j]),
        }
    }
}

/// `H(t)`: the bias bound per unit of friction error, `B = g ∗ a`, held at its peak and
/// decaying with time constant T (`envelope_decay`: the held peak decays by `hold` over an
/// interval, `e^{-Δt/T}`).
#[derive(Debug, Clone, Copy, Default, serde::Serialize, serde::Deserialize)]
pub struct MismatchBound {
    /// (position, velocity) of the bound's position block.
    state: [f64; 2],
    /// B, after the residual filter.
    filtered: f64,
    /// The mismatch rate at the previous sample.
    last_rate: f64,
    held: f64,
}

impl MismatchBound {
    /// Advances over an interval with the bank's position-block discretisation `(Φ, Γ)`, the
    /// residual filter's gain `alpha`, the held peak's decay `hold` and the mismatch rate
    /// `rate` at the interval's end.
    // Inlined into both builds of `Detector::push` (`detector::wide`).
    #[inline(always)]
    pub fn update(
        &mut self,
        pos: &(nalgebra::Matrix2<f64>, nalgebra::Matrix2<f64>),
        alpha: f64,
        hold: f64,
        rate: f64,
    ) -> f64 {
        *self = self.advanced(pos, alpha, hold, [rate; 4]).pick(0);
        self.held
    }

    /// [`Self::update`] for four candidate rates at once, one a lane, without changing
    /// `self`; `hold` is the held peak's decay over the interval.
    #[inline(always)]
    pub fn advanced(
        &self,
        (phi, gamma): &(nalgebra::Matrix2<f64>, nalgebra::Matrix2<f64>),
        alpha: f64,
        hold: f64,
        rate: [f64; 4],
    ) -> BoundCandidates {
        let [p, v] = self.state;
        // B filtered, `f + α (B - f)`, as the part the rate does not reach, `(1 - α) f + α (Φ
        // x)₁`, plus `α Γ₁₂ a`: the rates are known last of the sample's numbers, and each
        // then takes two operations to the threshold, not five.
        let (free_position, free_velocity) = (
            phi[(0, 1)].mul_add(v, phi[(0, 0)] * p),
            phi[(1, 1)].mul_add(v, phi[(1, 0)] * p),
        );
        let free = (1.0 - alpha).mul_add(self.filtered, alpha * free_position);
        let reach = alpha * gamma[(0, 1)];
        let mut c = BoundCandidates {
            state: [[0.0; 4]; 2],
            filtered: [0.0; 4],
            held: [0.0; 4],
            rate,
        };
        for (j, a) in rate.iter().enumerate() {
            // The rate at the previous sample is never NaN: the motion's are capped with
            // `min`, the inter-sample one comes from finite torques.
            let input = at_least(*a, self.last_rate);
            c.state[0][j] = gamma[(0, 1)].mul_add(input, free_position);
            c.state[1][j] = gamma[(1, 1)].mul_add(input, free_velocity);
            let filtered = reach.mul_add(input, free);
            c.filtered[j] = filtered;
            // H is never NaN: it starts at 0 and is the larger of a number and itself.
            c.held[j] = at_least(filtered, self.held * hold);
        }
        c
    }

    /// Starts over with the bias of steady motion at `rate` through the position `block`
    /// (after a restart nothing is known of the motion before; its transient is the settling
    /// the arming waits for).
    pub fn reset(&mut self, rate: f64, block: &nalgebra::Matrix2<f64>) {
        let steady = block
            .try_inverse()
            .map(|inv| -(inv * nalgebra::Vector2::new(0.0, rate)))
            .unwrap_or_default();
        let b = steady[0];
        self.state = [b, steady[1]];
        self.filtered = b;
        self.last_rate = rate;
        self.held = self.held.max(b);
    }

    /// H now.
    pub fn value(&self) -> f64 {
        self.held
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::detector::design::ObserverPoles;

    /// The bound of the module doc against the exact bias: the error dynamics of observer 1
    /// driven by a mismatch input of norm a(t) that steps, ramps, turns and stops, sampled
    /// at 100 Hz and 10 Hz. The bias never exceeds B, and B follows it within the margin.
    #[test]
    fn the_bound_holds_the_bias_at_every_sample() {
        let d = Design::new(VehicleParams::default(), 1.2, ObserverPoles::default());
        let block = d.position_block();
        for dt in [0.01, 0.1] {
            let (phi, gamma) = crate::detector::zoh::block2(&block, dt);
            let alpha = Decay::new(0.1).gain(dt);
            let hold = Decay::new(2.0).factor(dt);
            let mut bound = MismatchBound::default();
            // The true bias: the same block, driven by a(t) held over each interval (exactly
            // what the bank integrates), then the residual filter.
            let (mut x, mut f) = ([0.0f64; 2], 0.0f64);
            let mut worst = 0.0f64;
            let a_of = |t: f64| match t {
                t if t < 5.0 => 3.0,
                t if t < 15.0 => 3.0 + (t - 5.0),
                t if t < 16.0 => 13.0 * (16.0 - t),
                t if t < 17.0 => 8.0,
                _ => 0.0,
            };
            let steps = (25.0 / dt) as usize;
            for k in 1..=steps {
                let t = k as f64 * dt;
                // The true input is monotone within each interval, so between its end values:
                // stress the bound with the larger.
                let a_true = a_of(t - dt).max(a_of(t));
                x = [
                    phi[(0, 0)] * x[0] + phi[(0, 1)] * x[1] + gamma[(0, 1)] * a_true,
                    phi[(1, 0)] * x[0] + phi[(1, 1)] * x[1] + gamma[(1, 1)] * a_true,
                ];
                f += (x[0] - f) * alpha;
                let h = bound.update(&(phi, gamma), alpha, hold, a_of(t));
                assert!(
                    f <= h + 1e-12,
                    "Δt = {dt}, t = {t}: bias {f} above the bound {h}"
                );
                worst = worst.max(f / h.max(1e-9));
            }
            assert!(worst > 0.9, "the bound is tight in steady motion ({worst})");
        }
    }

    #[test]
    fn the_inter_sample_term_vanishes_at_the_control_rate_and_grows_with_the_interval() {
        use crate::dynamics::TorqueMeaning::{IntervalMean, Point};
        assert_eq!(inter_sample_factor(Point, 0.01, 0.01, 8.0), 0.0);
        assert_eq!(inter_sample_factor(Point, 0.012, 0.01, 8.0), 0.0);
        assert_eq!(inter_sample_factor(Point, 0.1, 0.01, 8.0), 0.9 * 0.5);
        let mean = |dt| inter_sample_factor(IntervalMean, dt, 0.01, 8.0);
        assert!(mean(0.02) < mean(0.05) && mean(0.05) < mean(0.1));
        assert!(mean(0.1) < inter_sample_factor(Point, 0.1, 0.01, 8.0));
        // The first-order error of the interval mean, (Γ₁ - Γ/2)/Δt ≈ -NΔt/12, is within κ.
        let d = Design::new(VehicleParams::default(), 1.2, ObserverPoles::default());
        let dt = 0.1;
        let (_, gamma) = crate::detector::zoh::block2(&d.position_block(), dt);
        let ramp = d.position_block().try_inverse().unwrap()
            * (gamma - nalgebra::Matrix2::identity() * dt)
            / dt;
        let err = (ramp - gamma / 2.0).column(1).norm() / dt;
        let n_norm = d.position_block().norm();
        assert!(err <= n_norm * dt / 6.0, "{err}");
    }

    #[test]
    fn steady_motion_at_the_bound_gives_the_static_threshold() {
        let d = Design::new(VehicleParams::default(), 1.2, ObserverPoles::default());
        let m = ThresholdModel::default();
        let (phi, gamma) = crate::detector::zoh::block2(&d.position_block(), 0.01);
        let alpha = Decay::new(0.1).gain(0.01);
        let mut b = MismatchBound::default();
        let a = m.max_mismatch_rate(&d.params);
        let hold = Decay::new(m.envelope_decay).factor(0.01);
        for _ in 0..5000 {
            b.update(&(phi, gamma), alpha, hold, a);
        }
        let s = Schedule {
            noise: m.noise_term(0.1),
            slope: m.margin * m.friction_uncertainty * d.beta_bar,
            margin: m.margin,
        };
        let [p1, p2] = d.poles.position;
        assert!((b.value() - a / (p1 * p2)).abs() < 1e-9 * a);
        assert!(
            (s.at(b.value(), 0.0, 0.0) - m.thresholds(&d, 0.1, m.friction_uncertainty)[0]).abs()
                < 1e-9
        );
    }
}
