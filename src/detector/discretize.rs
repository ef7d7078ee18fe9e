//! Exact zero-order-hold discretisation of the observer bank for irregular sample intervals.
//!
//! ```text
//! z⁺ = Φ(Δt) z + Γ(Δt) u,   Φ = e^{NΔt},   Γ = ∫₀^Δt e^{Ns} ds
//! [Φ Γ; 0 I] = exp([N I; 0 0] Δt)                     (augmented form, the reference)
//! ```
//!
//! N is block diagonal by design ([`Design`]), so Φ and Γ are assembled from closed-form 2×2 and
//! scalar exponentials ([`crate::zoh`]): exact and stable for every Δt, with no series to
//! truncate. The last Δt is cached, which makes regularly sampled streams free.

use super::design::Design;
use crate::zoh;
use nalgebra::{Matrix6, SMatrix};

/// (pos, vel) index pairs of the two 2×2 blocks, and the two scalar states.
const BLOCKS: [(usize, usize); 2] = [(0, 3), (1, 4)];
const SCALARS: [usize; 2] = [2, 5];

#[derive(Debug, Clone)]
pub struct Discretizer {
    n: Matrix6<f64>,
    cached_dt: f64,
    phi: Matrix6<f64>,
    gamma: Matrix6<f64>,
}

impl Discretizer {
    pub fn new(design: &Design) -> Self {
        Self {
            n: design.n,
            cached_dt: f64::NAN,
            phi: Matrix6::identity(),
            gamma: Matrix6::zeros(),
        }
    }

    /// (Φ(Δt), Γ(Δt)) for the design's N.
    pub fn get(&mut self, dt: f64) -> (&Matrix6<f64>, &Matrix6<f64>) {
        if dt != self.cached_dt {
            let (phi, gamma) = block_diagonal(&self.n, dt);
            self.phi = phi;
            self.gamma = gamma;
            self.cached_dt = dt;
        }
        (&self.phi, &self.gamma)
    }
}

/// Φ and Γ of a matrix with the bank's block structure, in closed form.
pub fn block_diagonal(n: &Matrix6<f64>, dt: f64) -> (Matrix6<f64>, Matrix6<f64>) {
    let mut phi = Matrix6::zeros();
    let mut gamma = Matrix6::zeros();
    for (p, v) in BLOCKS {
        let m = nalgebra::Matrix2::new(n[(p, p)], n[(p, v)], n[(v, p)], n[(v, v)]);
        let (bp, bg) = zoh::block2(&m, dt);
        for (r, rr) in [(0, p), (1, v)] {
            for (c, cc) in [(0, p), (1, v)] {
                phi[(rr, cc)] = bp[(r, c)];
                gamma[(rr, cc)] = bg[(r, c)];
            }
        }
    }
    for s in SCALARS {
        let (p, g) = zoh::scalar(n[(s, s)], dt);
        phi[(s, s)] = p;
        gamma[(s, s)] = g;
    }
    (phi, gamma)
}

/// The general augmented-matrix exponential, for any 6×6 N (the reference implementation).
pub fn augmented(n: &Matrix6<f64>, dt: f64) -> (Matrix6<f64>, Matrix6<f64>) {
    let mut aug = SMatrix::<f64, 12, 12>::zeros();
    aug.fixed_view_mut::<6, 6>(0, 0).copy_from(n);
    aug.fixed_view_mut::<6, 6>(0, 6)
        .copy_from(&Matrix6::identity());
    let e = (aug * dt).exp();
    (
        e.fixed_view::<6, 6>(0, 0).into_owned(),
        e.fixed_view::<6, 6>(0, 6).into_owned(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::detector::design::ObserverPoles;
    use crate::dynamics::VehicleParams;

    #[test]
    fn closed_form_equals_augmented_exponential() {
        for beta in [0.0, 1.2, 3.0] {
            let d = Design::new(VehicleParams::default(), beta, ObserverPoles::default());
            for dt in [0.001, 0.01, 0.0123, 0.5, 3.0] {
                let (p, g) = block_diagonal(&d.n, dt);
                let (pr, gr) = augmented(&d.n, dt);
                assert!((p - pr).amax() < 1e-10, "Φ at Δt={dt}");
                assert!((g - gr).amax() < 1e-10, "Γ at Δt={dt}");
            }
        }
    }

    #[test]
    fn stable_at_half_a_second() {
        // Forward Euler with these poles diverges at Δt = 0.5 s (|1 - 8·0.5| = 3 > 1); ZOH does not.
        let d = Design::new(VehicleParams::default(), 1.2, ObserverPoles::default());
        let (p, _) = block_diagonal(&d.n, 0.5);
        let rho = p
            .complex_eigenvalues()
            .iter()
            .map(|e| e.norm())
            .fold(0.0, f64::max);
        assert!(rho < 1.0 && rho > 0.0, "spectral radius {rho}");
    }
}
