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

use nalgebra::Matrix2;

/// Whether a cached discretisation for `cached` serves `dt`. Sample times like k·0.01 give
/// intervals that differ in the last bits, which would defeat an exact-key cache; a relative
/// difference of 1e-9 changes Φ by far less than the sensors can see.
pub fn same_interval(dt: f64, cached: f64) -> bool {
    (dt - cached).abs() <= 1e-9 * cached.abs()
}

/// The decay factor `e^{-Δt/τ}` of a first-order filter or a forgetting factor, cached for the
/// last Δt (τ = 0 gives 0: no memory).
#[derive(Debug, Clone, Copy)]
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
    pub fn factor(&mut self, dt: f64) -> f64 {
        if !same_interval(dt, self.dt) {
            self.dt = dt;
            self.factor = if self.tau > 0.0 {
                (-dt / self.tau).exp()
            } else {
                0.0
            };
        }
        self.factor
    }

    /// `1 - e^{-Δt/τ}`: the gain of `x += gain · (input - x)`.
    pub fn gain(&mut self, dt: f64) -> f64 {
        1.0 - self.factor(dt)
    }
}

/// `(e^{mΔt}, ∫₀^Δt e^{ms} ds)` for a scalar `m`.
pub fn scalar(m: f64, dt: f64) -> (f64, f64) {
    let phi = (m * dt).exp();
    // (e^{mΔt} - 1)/m, written with exp_m1 so that it stays accurate for small |m Δt|.
    let gamma = if m == 0.0 { dt } else { (m * dt).exp_m1() / m };
    (phi, gamma)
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
    let e = (s * dt).exp();
    let shifted = m - Matrix2::identity() * s;
    let phi = (Matrix2::identity() * c + shifted * sh) * e;
    let gamma = match m.try_inverse() {
        Some(inv) => inv * (phi - Matrix2::identity()),
        // A singular block only arises for integrators; the series is exact enough there.
        None => Matrix2::identity() * dt + m * (dt * dt / 2.0),
    };
    (phi, gamma)
}

/// `(cosh x, sinh(x)/q)` given `x = q·dt`, stable when `q → 0` (then `sinh(x)/q → dt`).
trait HyperbolicPair {
    fn cosh_sinhc(self, dt: f64) -> (f64, f64);
    fn cos_sinc(self, dt: f64) -> (f64, f64);
}

impl HyperbolicPair for f64 {
    fn cosh_sinhc(self, dt: f64) -> (f64, f64) {
        let x = self;
        let ratio = if x.abs() < 1e-4 {
            1.0 + x * x / 6.0
        } else {
            x.sinh() / x
        };
        (x.cosh(), ratio * dt)
    }

    fn cos_sinc(self, dt: f64) -> (f64, f64) {
        let x = self;
        let ratio = if x.abs() < 1e-4 {
            1.0 - x * x / 6.0
        } else {
            x.sin() / x
        };
        (x.cos(), ratio * dt)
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

    #[test]
    fn scalar_matches_analytic() {
        let (p, g) = scalar(-5.0, 0.2);
        assert!((p - (-1.0f64).exp()).abs() < 1e-15);
        assert!((g - (1.0 - (-1.0f64).exp()) / 5.0).abs() < 1e-15);
        assert_eq!(scalar(0.0, 0.3), (1.0, 0.3));
    }
}
