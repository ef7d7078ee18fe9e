//! Exact zero-order-hold discretisation of the observer bank for irregular sample intervals.
//!
//! ```text
//! z⁺ = Φ(Δt) z + Γ(Δt) u,   Φ = e^{NΔt},   Γ = ∫₀^Δt e^{Ns} ds
//! [Φ Γ; 0 I] = exp([N I; 0 0] Δt)                     (augmented form, the reference)
//! ```
//!
//! N is block diagonal by design ([`Design`]), so Φ and Γ are assembled from closed-form 2×2 and
//! scalar exponentials ([`super::zoh`]): exact and stable for every Δt, with no series to
//! truncate. The last Δt is cached, which makes regularly sampled streams free.

use super::design::Design;
use super::zoh;
use nalgebra::{Matrix2, Matrix6, Matrix6x4, SMatrix};

/// (pos, vel) index pairs of the two 2×2 blocks, and the two scalar states.
const BLOCKS: [(usize, usize); 2] = [(0, 3), (1, 4)];
const SCALARS: [usize; 2] = [2, 5];

/// Φ and Γ of one Δt, kept in the block form of N: the two (position, velocity) pairs share one
/// 2×2 block, θ and the sixth state have one scalar each.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BlockZoh {
    /// (Φ, Γ) of each (position, velocity) block.
    pub pos: (Matrix2<f64>, Matrix2<f64>),
    /// (Φ, Γ) of the heading state.
    pub heading: (f64, f64),
    /// (Φ, Γ) of the sixth (yaw-rate) state.
    pub yaw_rate: (f64, f64),
}

impl BlockZoh {
    /// Φ(Δt), Γ(Δt) of a matrix with the bank's block structure.
    pub fn new(n: &Matrix6<f64>, dt: f64) -> Self {
        let (p, v) = BLOCKS[0];
        let m = Matrix2::new(n[(p, p)], n[(p, v)], n[(v, p)], n[(v, v)]);
        Self {
            pos: zoh::block2(&m, dt),
            heading: zoh::scalar(n[(SCALARS[0], SCALARS[0])], dt),
            yaw_rate: zoh::scalar(n[(SCALARS[1], SCALARS[1])], dt),
        }
    }

    /// `Z⁺ = Φ Z + Γ U` using only the non-zero entries (10 of each 36).
    pub fn apply(&self, z: &mut Matrix6x4<f64>, u: &Matrix6x4<f64>) {
        let (phi, gam) = &self.pos;
        let (p00, p01, p10, p11) = (phi[(0, 0)], phi[(0, 1)], phi[(1, 0)], phi[(1, 1)]);
        let (g00, g01, g10, g11) = (gam[(0, 0)], gam[(0, 1)], gam[(1, 0)], gam[(1, 1)]);
        let (fh, gh) = self.heading;
        let (fr, gr) = self.yaw_rate;
        // Column-major: observer j's state is z[6j..6j + 6]. Fixed-size chunks let the
        // compiler drop every bounds check.
        for (zc, uc) in z
            .as_mut_slice()
            .chunks_exact_mut(6)
            .zip(u.as_slice().chunks_exact(6))
        {
            let zc: &mut [f64; 6] = zc.try_into().expect("6 rows");
            let uc: &[f64; 6] = uc.try_into().expect("6 rows");
            for (p, v) in BLOCKS {
                let (zp, zv) = (zc[p], zc[v]);
                zc[p] = p00 * zp + p01 * zv + g00 * uc[p] + g01 * uc[v];
                zc[v] = p10 * zp + p11 * zv + g10 * uc[p] + g11 * uc[v];
            }
            zc[SCALARS[0]] = fh * zc[SCALARS[0]] + gh * uc[SCALARS[0]];
            zc[SCALARS[1]] = fr * zc[SCALARS[1]] + gr * uc[SCALARS[1]];
        }
    }

    /// The full 6×6 (Φ, Γ).
    pub fn matrices(&self) -> (Matrix6<f64>, Matrix6<f64>) {
        let mut phi = Matrix6::zeros();
        let mut gamma = Matrix6::zeros();
        for (p, v) in BLOCKS {
            for (r, rr) in [(0, p), (1, v)] {
                for (c, cc) in [(0, p), (1, v)] {
                    phi[(rr, cc)] = self.pos.0[(r, c)];
                    gamma[(rr, cc)] = self.pos.1[(r, c)];
                }
            }
        }
        for (s, (f, g)) in SCALARS.into_iter().zip([self.heading, self.yaw_rate]) {
            phi[(s, s)] = f;
            gamma[(s, s)] = g;
        }
        (phi, gamma)
    }
}

/// Φ and Γ of one design, cached for the last Δt.
#[derive(Debug, Clone)]
pub struct Discretizer {
    n: Matrix6<f64>,
    cached_dt: f64,
    zoh: BlockZoh,
}

impl Discretizer {
    /// A cache for the design's N.
    pub fn new(design: &Design) -> Self {
        Self {
            n: design.n,
            cached_dt: f64::NAN,
            zoh: BlockZoh::new(&design.n, 0.0),
        }
    }

    /// (Φ(Δt), Γ(Δt)) for the design's N, in block form.
    pub fn get(&mut self, dt: f64) -> &BlockZoh {
        if !zoh::same_interval(dt, self.cached_dt) {
            self.zoh = BlockZoh::new(&self.n, dt);
            self.cached_dt = dt;
        }
        &self.zoh
    }
}

/// Φ and Γ of a matrix with the bank's block structure, in closed form, as full matrices.
pub fn block_diagonal(n: &Matrix6<f64>, dt: f64) -> (Matrix6<f64>, Matrix6<f64>) {
    BlockZoh::new(n, dt).matrices()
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
    fn block_apply_equals_matrix_products() {
        let d = Design::new(VehicleParams::default(), 1.2, ObserverPoles::default());
        let b = BlockZoh::new(&d.n, 0.013);
        let (phi, gamma) = b.matrices();
        let z0 = Matrix6x4::from_fn(|r, c| (r * 4 + c) as f64 * 0.1 - 1.0);
        let u = Matrix6x4::from_fn(|r, c| ((r + 2 * c) % 5) as f64 - 2.0);
        let mut z = z0;
        b.apply(&mut z, &u);
        assert!((z - (phi * z0 + gamma * u)).amax() < 1e-14);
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
