//! Exact zero-order-hold discretisation of small linear blocks.
//!
//! For `ẋ = M x + u` with `u` held over `[0, Δt]`:
//!
//! ```text
//! x⁺ = Φ x + Γ u,   Φ = e^{M Δt},   Γ = ∫₀^Δt e^{M s} ds = M⁻¹ (Φ - I)
//! ```
//!
//! The observer and filter matrices of this crate are block diagonal with 2×2 and 1×1 blocks, so
//! the exponential has a closed form (no series, no allocation) and is exact for every Δt. The
//! general augmented-matrix exponential lives in `detector::discretize` as the reference the
//! closed form is tested against.

use crate::exponential;
use nalgebra::Matrix2;

/// Whether a cached discretisation for `cached` serves `dt`. Sample times like k·0.01 give
/// intervals that differ in the last bits, which would defeat an exact-key cache; a relative
/// difference of 1e-9 changes Φ by far less than the sensors can see.
pub fn same_interval(dt: f64, cached: f64) -> bool {
    (dt - cached).abs() <= 1e-9 * cached.abs()
}

/// Whether a clock whose stamps are near `t` can tell the intervals `dt` and `other` apart.
/// A stamp in an f64 is rounded to a relative 2⁻⁵³, so the interval between two of them is
/// known to 2ε|t|, and two intervals differ by up to twice that for the rounding alone: 1.6 µs
/// at Unix time (1.8·10⁹ s). A regular 100 Hz stream stamped there has intervals one rounding
/// apart one sample in twelve; discretising each exactly would only follow the rounding.
pub fn indistinguishable(dt: f64, other: f64, t: f64) -> bool {
    (dt - other).abs() <= 4.0 * f64::EPSILON * t.abs()
}

/// The decay factor `e^{-Δt/τ}` of a first-order filter or a forgetting factor, cached for the
/// last Δt (τ = 0 gives 0: no memory).
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
pub struct Decay {
    tau: f64,
    dt: f64,
    factor: f64,
}

impl Decay {
    /// A filter or forgetting factor of time constant `tau` s.
    pub fn new(tau: f64) -> Self {
        Self {
            tau,
            dt: f64::NAN,
            factor: 0.0,
        }
    }

    /// `e^{-Δt/τ}`.
    // Inlined into both builds of `Detector::push` (`detector::wide`), the exponential not:
    // inlined at each of the decays, it crowded the registers of the per-sample path.
    #[inline(always)]
    pub fn factor(&mut self, dt: f64) -> f64 {
        if !same_interval(dt, self.dt) {
            self.refresh(dt);
        }
        self.factor
    }

    #[inline(never)]
    fn refresh(&mut self, dt: f64) {
        self.dt = dt;
        self.factor = if self.tau > 0.0 {
            exponential::exp(-dt / self.tau)
        } else {
            0.0
        };
    }

    /// `1 - e^{-Δt/τ}`: the gain of `x += gain · (input - x)`.
    #[inline(always)]
    pub fn gain(&mut self, dt: f64) -> f64 {
        1.0 - self.factor(dt)
    }
}

/// `e^{-Δt/τ} - 1` of four first-order filters over one interval, one a lane, so that an
/// interval's decays are one vector exponential ([`exponential::exp_m1_lanes`]) where
/// [`Decay`] takes one each. A filter decays by `1 + e` and its gain is `-e`; τ = 0 is a filter
/// with no memory (`e = -1`).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Decays {
    /// `-1/τ` of each filter.
    rates: [f64; 4],
}

impl Decays {
    /// Four filters of time constants `tau`, s.
    pub fn new(tau: [f64; 4]) -> Self {
        Self {
            rates: tau.map(|t| if t > 0.0 { -1.0 / t } else { f64::NEG_INFINITY }),
        }
    }

    /// The four filters' `e^{-Δt/τ} - 1` over an interval of `dt` > 0.
    // Inlined into both builds of `Detector::push` (`detector::wide`).
    #[inline(always)]
    pub fn over(&self, dt: f64) -> [f64; 4] {
        exponential::exp_m1_lanes(self.rates.map(|r| r * dt))
    }
}

/// `(e^{mΔt}, ∫₀^Δt e^{ms} ds)` for a scalar `m`: one `exp_m1`, which keeps Γ accurate for
/// small |m Δt|.
pub fn scalar(m: f64, dt: f64) -> (f64, f64) {
    if m == 0.0 {
        return (1.0, dt);
    }
    let e = exponential::exp_m1(m * dt);
    (1.0 + e, e * (1.0 / m))
}

/// `(Φ, Γ, Γ₁)` of a scalar `m` over `dt` ([`scalar`], and Γ₁ as [`Hold2::ramp`]).
pub fn scalar_hold(m: f64, dt: f64) -> (f64, f64, f64) {
    let (f, g) = scalar(m, dt);
    (f, g, scalar_ramp(m, g, dt))
}

/// Γ₁ of a scalar `m` with its Γ.
#[inline(always)]
fn scalar_ramp(m: f64, gamma: f64, dt: f64) -> f64 {
    if m == 0.0 {
        dt / 2.0
    } else {
        (gamma - dt) * ramp_scale(1.0 / m, 1.0 / dt)
    }
}

/// `1/(λΔt)` from `1/λ` and `1/Δt`, which Γ₁'s `(Γ - Δt)/(λΔt)` takes: Γ and Γ₁ of every mode
/// are products of constants and the one quotient `1/Δt`, so that on a jittered stream, where
/// they are recomputed on every sample, no division waits on the exponentials.
#[inline(always)]
fn ramp_scale(inv_lambda: f64, inv_dt: f64) -> f64 {
    inv_lambda * inv_dt
}

/// Φ, Γ and Γ₁ of a 2×2 block over one interval (see `detector::discretize` for Γ₁, the
/// first-order hold's ramp term).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Hold2 {
    /// `e^{MΔt}`
    pub phi: Matrix2<f64>,
    /// `∫₀^Δt e^{Ms} ds`
    pub gamma: Matrix2<f64>,
    /// `M⁻¹ (Γ - Δt I) / Δt`
    pub ramp: Matrix2<f64>,
}

impl Hold2 {
    /// An empty interval's: Φ = I, nothing of the input.
    fn nothing() -> Self {
        Self {
            phi: Matrix2::identity(),
            gamma: Matrix2::zeros(),
            ramp: Matrix2::zeros(),
        }
    }
}

/// The exponential of one 2×2 matrix for any Δt, from its eigenstructure found once. Distinct
/// real eigenvalues (the observers' position blocks: their poles) take two `exp_m1` an interval
/// and no inverse; a repeated one takes one; anything else falls back to [`block2`] (the
/// friction filter's double pole takes its closed form, [`repeated_m1`], directly). The same
/// numbers as [`block2`] to rounding: this is the closed form of the same exponential, not an
/// approximation, and it is what a stream with jittered stamps pays for every sample.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Exponential2 {
    modes: Modes,
}

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
enum Modes {
    /// `M = λ₁ P₁ + λ₂ P₂` with the spectral projectors `P₁ + P₂ = I`: `e^{MΔt} = I + Σ (e^{λᵢΔt} - 1) Pᵢ`.
    Distinct {
        lambda: [f64; 2],
        /// `1/λ`.
        inverse: [f64; 2],
        projector: [Matrix2<f64>; 2],
    },
    /// `M = λ I + N` with `N² = 0`: `e^{MΔt} = e^{λΔt} (I + Δt N)`.
    Repeated {
        lambda: f64,
        nilpotent: Matrix2<f64>,
    },
    /// Complex eigenvalues, a singular matrix, or eigenvalues too close for the projectors to be
    /// accurate.
    General {
        m: Matrix2<f64>,
        inverse: Option<Matrix2<f64>>,
    },
}

/// Eigenvalues closer than this fraction of their mean magnitude use [`block2`]: the
/// projectors' rounding grows as `|λ| / |λ₁ - λ₂|` ulps.
const DISTINCT: f64 = 1e-3;
/// `q² = s² - det M` below this many ulps of `s²` is a repeated eigenvalue (the friction
/// filter's `1/(Ts + 1)²` gives `q² = 0` up to rounding).
const REPEATED: f64 = 64.0 * f64::EPSILON;

impl Exponential2 {
    /// The eigenstructure of `m`.
    pub fn new(m: &Matrix2<f64>) -> Self {
        let s = 0.5 * (m[(0, 0)] + m[(1, 1)]);
        let q2 = s * s - m.determinant();
        let general = || Modes::General {
            m: *m,
            inverse: m.try_inverse(),
        };
        let modes = if s != 0.0 && q2.abs() <= REPEATED * s * s {
            Modes::Repeated {
                lambda: s,
                nilpotent: m - Matrix2::identity() * s,
            }
        } else if q2 > 0.0 {
            let q = q2.sqrt();
            let lambda = [s + q, s - q];
            if lambda[0] != 0.0 && lambda[1] != 0.0 && 2.0 * q > DISTINCT * s.abs().max(q) {
                let i = Matrix2::identity();
                let d = lambda[0] - lambda[1];
                Modes::Distinct {
                    lambda,
                    inverse: lambda.map(|l| 1.0 / l),
                    projector: [(m - i * lambda[1]) / d, (i * lambda[0] - m) / d],
                }
            } else {
                general()
            }
        } else {
            general()
        };
        Self { modes }
    }

    /// Φ, Γ and Γ₁ over an interval of `dt` (an empty interval changes nothing).
    pub fn hold(&self, dt: f64) -> Hold2 {
        let i = Matrix2::identity();
        if dt <= 0.0 {
            return Hold2::nothing();
        }
        match &self.modes {
            Modes::Distinct {
                lambda,
                inverse,
                projector,
            } => {
                let e = lambda.map(|l| exponential::exp_m1(l * dt));
                let inv_dt = 1.0 / dt;
                let g = [0, 1].map(|k| e[k] * inverse[k]);
                let r = [0, 1].map(|k| (g[k] - dt) * ramp_scale(inverse[k], inv_dt));
                distinct(projector, e, g, r)
            }
            Modes::Repeated { lambda, nilpotent } => {
                let (l, (phi, gamma, [g0, g1])) = (*lambda, repeated(*lambda, nilpotent, dt));
                // M⁻¹ = I/λ - N/λ².
                let r0 = (g0 - dt) / l;
                let r1 = g1 / l - r0 / l;
                Hold2 {
                    phi,
                    gamma,
                    ramp: (i * r0 + nilpotent * r1) / dt,
                }
            }
            Modes::General { m, inverse } => {
                let (phi, gamma) = block2(m, dt);
                let ramp = match inverse {
                    Some(inv) => inv * (gamma - i * dt) / dt,
                    None => i * (dt / 2.0),
                };
                Hold2 { phi, gamma, ramp }
            }
        }
    }

    /// [`Self::hold`], and [`scalar_hold`] of the two scalars `m`, over the same interval: with
    /// distinct eigenvalues (the observers' blocks) the four modes' exponentials are one vector
    /// operation, and so is each of their quotients. The same numbers as the separate calls.
    // Inlined into both builds of `Detector::push` (`detector::wide`).
    #[inline(always)]
    pub fn hold_with_scalars(&self, dt: f64, m: [f64; 2]) -> (Hold2, [(f64, f64, f64); 2]) {
        let Modes::Distinct {
            lambda,
            inverse,
            projector,
        } = &self.modes
        else {
            return (self.hold(dt), m.map(|m| scalar_hold(m, dt)));
        };
        if dt <= 0.0 {
            return (self.hold(dt), m.map(|m| scalar_hold(m, dt)));
        }
        let l = [lambda[0], lambda[1], m[0], m[1]];
        let inv = [inverse[0], inverse[1], 1.0 / m[0], 1.0 / m[1]];
        let e = exponential::exp_m1_lanes(std::array::from_fn(|k| l[k] * dt));
        let inv_dt = 1.0 / dt;
        let g: [f64; 4] = std::array::from_fn(|k| e[k] * inv[k]);
        let r: [f64; 4] = std::array::from_fn(|k| (g[k] - dt) * ramp_scale(inv[k], inv_dt));
        let h = distinct(projector, [e[0], e[1]], [g[0], g[1]], [r[0], r[1]]);
        let scalars = std::array::from_fn(|k| {
            if m[k] == 0.0 {
                (1.0, dt, dt / 2.0)
            } else {
                (1.0 + e[2 + k], g[2 + k], r[2 + k])
            }
        });
        (h, scalars)
    }
}

/// Φ, Γ and Γ₁ of distinct modes from their spectral projectors and, for each mode,
/// `e = e^{λΔt} - 1`, `g = e/λ` and `r = (g - Δt)/(λΔt)`: `Φ = I + Σ e Pᵢ`, `Γ = Σ g Pᵢ`,
/// `Γ₁ = Σ r Pᵢ`.
#[inline(always)]
fn distinct(projector: &[Matrix2<f64>; 2], e: [f64; 2], g: [f64; 2], r: [f64; 2]) -> Hold2 {
    let mut h = Hold2::nothing();
    for (k, p) in projector.iter().enumerate() {
        h.phi += p * e[k];
        h.gamma += p * g[k];
        h.ramp += p * r[k];
    }
    h
}

/// Φ and Γ of `λ I + N` (`N² = 0`) over `dt > 0`, and Γ's coefficients: `Γ = g₀ I + g₁ N` with
/// `g₀ = ∫ e^{λs}`, `g₁ = ∫ s e^{λs}`.
#[inline(always)]
fn repeated(l: f64, n: &Matrix2<f64>, dt: f64) -> (Matrix2<f64>, Matrix2<f64>, [f64; 2]) {
    repeated_m1(l, n, dt, exponential::exp_m1(l * dt))
}

/// Φ and Γ of `λ I + N` (`N² = 0`) over `dt > 0`, and Γ's coefficients, with
/// `e = e^{λΔt} - 1` given (for a double pole at `λ = -1/τ`, what [`Decays::over`] gives for
/// τ).
#[inline(always)]
pub fn repeated_m1(
    l: f64,
    n: &Matrix2<f64>,
    dt: f64,
    e: f64,
) -> (Matrix2<f64>, Matrix2<f64>, [f64; 2]) {
    let i = Matrix2::identity();
    let g0 = e / l;
    let g1 = (dt * (1.0 + e) - g0) / l;
    ((i + n * dt) * (1.0 + e), i * g0 + n * g1, [g0, g1])
}

/// `(e^{MΔt}, ∫₀^Δt e^{Ms} ds)` for a 2×2 matrix with real eigenvalues (distinct or repeated).
///
/// With `s = tr M / 2` and `q² = s² - det M ≥ 0`:
/// `e^{Mt} = e^{st} [cosh(qt) I + sinh(qt)/q (M - sI)]`.
/// Complex eigenvalues (`q² < 0`) use `cos` and `sin` in the same formula.
pub fn block2(m: &Matrix2<f64>, dt: f64) -> (Matrix2<f64>, Matrix2<f64>) {
    let s = 0.5 * (m[(0, 0)] + m[(1, 1)]);
    let det = m.determinant();
    let q2 = s * s - det;
    let (c, sh) = if q2 >= 0.0 {
        let q = q2.sqrt();
        (q * dt).cosh_sinhc(dt)
    } else {
        let q = (-q2).sqrt();
        (q * dt).cos_sinc(dt)
    };
    let e = exponential::exp(s * dt);
    let shifted = m - Matrix2::identity() * s;
    let phi = (Matrix2::identity() * c + shifted * sh) * e;
    let gamma = match m.try_inverse() {
        Some(inv) => inv * (phi - Matrix2::identity()),
        // A singular block only arises for integrators; the series is exact enough there.
        None => Matrix2::identity() * dt + m * (dt * dt / 2.0),
    };
    (phi, gamma)
}

/// `(cosh x, sinh(x)/q)` given `x = q·dt`, stable when `q → 0` (then `sinh(x)/q → dt`); and
/// `(cos x, sin(x)/q)`. From the crate's own `exp_m1` and `sin_cos`, not the platform's, so that
/// the bits do not vary with the libm: `sinh x = (e^x - e^{-x})/2` from the two `expm1`s, which
/// keeps its relative precision for small x, and `cosh x = 1 + (expm1 x + expm1 -x)/2`.
trait HyperbolicPair {
    fn cosh_sinhc(self, dt: f64) -> (f64, f64);
    fn cos_sinc(self, dt: f64) -> (f64, f64);
}

impl HyperbolicPair for f64 {
    fn cosh_sinhc(self, dt: f64) -> (f64, f64) {
        let x = self;
        let (up, down) = (exponential::exp_m1(x), exponential::exp_m1(-x));
        let ratio = if x.abs() < 1e-4 {
            1.0 + x * x / 6.0
        } else {
            0.5 * (up - down) / x
        };
        (1.0 + 0.5 * (up + down), ratio * dt)
    }

    fn cos_sinc(self, dt: f64) -> (f64, f64) {
        let x = self;
        let (sin, cos) = crate::trig::sin_cos(x);
        let ratio = if x.abs() < 1e-4 {
            1.0 - x * x / 6.0
        } else {
            sin / x
        };
        (cos, ratio * dt)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix4;

    fn reference(m: &Matrix2<f64>, dt: f64) -> (Matrix2<f64>, Matrix2<f64>) {
        let mut aug = Matrix4::zeros();
        aug.fixed_view_mut::<2, 2>(0, 0).copy_from(m);
        aug.fixed_view_mut::<2, 2>(0, 2)
            .copy_from(&Matrix2::identity());
        let e = (aug * dt).exp();
        (
            e.fixed_view::<2, 2>(0, 0).into(),
            e.fixed_view::<2, 2>(0, 2).into(),
        )
    }

    #[test]
    fn block2_matches_augmented_exponential() {
        let cases = [
            Matrix2::new(-3.0, 1.0, -1.8, -0.2),  // distinct real poles
            Matrix2::new(-3.8, 1.0, -3.61, -0.2), // repeated pole at -2
            Matrix2::new(-1.0, 2.0, -2.0, -1.0),  // complex pair
            Matrix2::new(0.0, 1.0, -25.0, -10.0), // critically damped filter
        ];
        for m in cases {
            for dt in [1e-4, 0.01, 0.37, 2.0] {
                let (p, g) = block2(&m, dt);
                let (pr, gr) = reference(&m, dt);
                assert!((p - pr).amax() < 1e-11, "{m} {dt}: {p} vs {pr}");
                assert!((g - gr).amax() < 1e-11, "{m} {dt}: {g} vs {gr}");
            }
        }
    }

    /// Γ₁ from its definition, `(1/Δt) ∫₀^Δt e^{M(Δt-s)} s ds`, through the augmented
    /// exponential `exp([M I 0; 0 0 I; 0 0 0] Δt)`.
    fn reference_ramp(m: &Matrix2<f64>, dt: f64) -> Matrix2<f64> {
        let mut aug = nalgebra::Matrix6::zeros();
        aug.fixed_view_mut::<2, 2>(0, 0).copy_from(m);
        aug.fixed_view_mut::<2, 2>(0, 2)
            .copy_from(&Matrix2::identity());
        aug.fixed_view_mut::<2, 2>(2, 4)
            .copy_from(&Matrix2::identity());
        let e = (aug * dt).exp();
        e.fixed_view::<2, 2>(0, 4).into_owned() / dt
    }

    #[test]
    fn every_mode_matches_the_augmented_exponential() {
        let t = 0.5;
        let cases = [
            Matrix2::new(-3.0, 1.0, -1.8, -0.2), // distinct real poles
            Matrix2::new(-4.5, 1.0, -5.0, 0.0),  // the observers' poles -2, -2.5
            Matrix2::new(0.0, 1.0, -1.0 / (t * t), -2.0 / t), // repeated: 1/(Ts + 1)²
            Matrix2::new(-3.0, 1.0, -1.0, -1.0), // repeated pole at -2
            Matrix2::new(-2.0, 1.0, 1e-7, -2.0), // nearly repeated: the fallback
            Matrix2::new(-1.0, 2.0, -2.0, -1.0), // complex pair
        ];
        for m in cases {
            let e = Exponential2::new(&m);
            for dt in [1e-4, 0.01, 0.0123, 0.37, 2.0] {
                let h = e.hold(dt);
                let (p, g) = reference(&m, dt);
                let r = reference_ramp(&m, dt);
                assert!((h.phi - p).amax() < 1e-11, "{m} {dt}: {} vs {p}", h.phi);
                assert!((h.gamma - g).amax() < 1e-11, "{m} {dt}: {} vs {g}", h.gamma);
                assert!((h.ramp - r).amax() < 1e-9, "{m} {dt}: {} vs {r}", h.ramp);
            }
        }
        assert!(matches!(
            Exponential2::new(&cases[1]).modes,
            Modes::Distinct { .. }
        ));
        assert!(matches!(
            Exponential2::new(&cases[2]).modes,
            Modes::Repeated { .. }
        ));
        assert!(matches!(
            Exponential2::new(&cases[4]).modes,
            Modes::General { .. }
        ));
    }

    #[test]
    fn the_shared_forms_give_the_separate_ones_bits() {
        let bits = |m: Matrix2<f64>| m.map(f64::to_bits);
        let t = 0.5;
        let blocks = [
            Matrix2::new(-4.5, 1.0, -5.0, 0.0), // distinct: the observers' poles -2, -2.5
            Matrix2::new(0.0, 1.0, -1.0 / (t * t), -2.0 / t), // repeated
            Matrix2::new(-2.0, 1.0, 1e-7, -2.0), // the general form
        ];
        for m in blocks {
            let e = Exponential2::new(&m);
            for dt in [0.0, 1e-4, 0.0101, 0.1, 0.37, 2.0] {
                let h = e.hold(dt);
                for scalars in [[-4.0, -8.0], [0.0, -8.0], [-40.0, -0.5]] {
                    let (both, s) = e.hold_with_scalars(dt, scalars);
                    assert_eq!(bits(both.phi), bits(h.phi), "{m} {dt}");
                    assert_eq!(bits(both.gamma), bits(h.gamma), "{m} {dt}");
                    assert_eq!(bits(both.ramp), bits(h.ramp), "{m} {dt}");
                    for (k, m) in scalars.into_iter().enumerate() {
                        let (f, g, r) = scalar_hold(m, dt);
                        let want = [f, g, r].map(f64::to_bits);
                        assert_eq!([s[k].0, s[k].1, s[k].2].map(f64::to_bits), want, "{m} {dt}");
                    }
                }
            }
        }
    }

    #[test]
    fn scalar_matches_analytic() {
        let (p, g) = scalar(-5.0, 0.2);
        assert!((p - (-1.0f64).exp()).abs() < 1e-15);
        assert!((g - (1.0 - (-1.0f64).exp()) / 5.0).abs() < 1e-15);
        assert_eq!(scalar(0.0, 0.3), (1.0, 0.3));
    }
}
