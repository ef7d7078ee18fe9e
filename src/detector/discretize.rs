//! Exact discretisation of the observer bank for irregular sample intervals, with the input
//! linear between samples (first-order hold: y, θ and θ̇ interpolate between the two samples
//! that bound an interval, and so does `u = G τ + L y`):
//!
//! ```text
//! u(s) = u₀ + (u₁ - u₀) s/Δt
//! z⁺ = Φ z + Γ u₀ + Γ₁ (u₁ - u₀)
//! Φ = e^{NΔt},  Γ = ∫₀^Δt e^{N(Δt-s)} ds = N⁻¹(Φ - I),
//! Γ₁ = (1/Δt) ∫₀^Δt e^{N(Δt-s)} s ds = N⁻¹(Γ - Δt I)/Δt
//! [Φ Γ Γ₁Δt; 0 I I; 0 0 I] = exp([N I 0; 0 0 I; 0 0 0] Δt)   (augmented form, the reference)
//! ```
//!
//! N is block diagonal by design ([`Design`]), so Φ and Γ are assembled from closed-form 2×2 and
//! scalar exponentials ([`super::zoh`]): exact and stable for every Δt, with no series to
//! truncate. `Γ - Δt I ≈ N Δt²/2` loses about `2ε/(‖N‖ Δt)` of relative precision to
//! cancellation: 10⁻¹⁴ at 100 Hz. The last Δt is cached, which makes regularly sampled streams
//! free.

use super::design::Design;
use super::zoh::{self, Decays, Exponential2};
use nalgebra::{Matrix2, Matrix6, Matrix6x4, SMatrix};

/// (pos, vel) index pairs of the two 2×2 blocks, and the two scalar states.
const BLOCKS: [(usize, usize); 2] = [(0, 3), (1, 4)];
const SCALARS: [usize; 2] = [2, 5];

/// Φ and Γ of one Δt, kept in the block form of N: the two (position, velocity) pairs share one
/// 2×2 block, θ and the sixth state have one scalar each.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BlockZoh {
    /// (Φ, Γ) of each (position, velocity) block.
    pub pos: (Matrix2<f64>, Matrix2<f64>),
    /// Γ₁ of each (position, velocity) block.
    pub pos_ramp: Matrix2<f64>,
    /// Γ - Γ₁ of each (position, velocity) block: `z⁺ = Φ z + (Γ - Γ₁) u₀ + Γ₁ u₁`.
    pub pos_start: Matrix2<f64>,
    /// (Φ, Γ, Γ₁) of the heading state.
    pub heading: (f64, f64, f64),
    /// (Φ, Γ, Γ₁) of the sixth (yaw-rate) state.
    pub yaw_rate: (f64, f64, f64),
}

/// The (position, velocity) block N shares between both pairs.
fn position_block(n: &Matrix6<f64>) -> Matrix2<f64> {
    let (p, v) = BLOCKS[0];
    Matrix2::new(n[(p, p)], n[(p, v)], n[(v, p)], n[(v, v)])
}

impl BlockZoh {
    /// Φ(Δt), Γ(Δt) of a matrix with the bank's block structure.
    pub fn new(n: &Matrix6<f64>, dt: f64) -> Self {
        let scalars = SCALARS.map(|k| n[(k, k)]);
        Self::with_exponential(scalars, &Exponential2::new(&position_block(n)), dt)
    }

    /// [`Self::new`] from N's two scalar blocks and the position block's eigenstructure.
    // Inlined into both builds of `Detector::push` (`detector::wide`).
    #[inline(always)]
    fn with_exponential(scalars: [f64; 2], block: &Exponential2, dt: f64) -> Self {
        let (h, [heading, yaw_rate]) = block.hold_with_scalars(dt, scalars);
        Self {
            pos: (h.phi, h.gamma),
            pos_ramp: h.ramp,
            pos_start: h.gamma - h.ramp,
            heading,
            yaw_rate,
        }
    }

    /// `Z⁺ = Φ Z + Γ U₀ + Γ₁ (U₁ - U₀)` using only the non-zero entries.
    pub fn apply(&self, z: &mut Matrix6x4<f64>, u0: &Matrix6x4<f64>, u1: &Matrix6x4<f64>) {
        let (phi, gam) = &self.pos;
        let r = &self.pos_ramp;
        let (p00, p01, p10, p11) = (phi[(0, 0)], phi[(0, 1)], phi[(1, 0)], phi[(1, 1)]);
        let (g00, g01, g10, g11) = (gam[(0, 0)], gam[(0, 1)], gam[(1, 0)], gam[(1, 1)]);
        let (r00, r01, r10, r11) = (r[(0, 0)], r[(0, 1)], r[(1, 0)], r[(1, 1)]);
        let (fh, gh, rh) = self.heading;
        let (fr, gr, rr) = self.yaw_rate;
        // Column-major: observer j's state is z[6j..6j + 6]. Fixed-size chunks let the
        // compiler drop every bounds check.
        for ((zc, a), b) in z
            .as_mut_slice()
            .chunks_exact_mut(6)
            .zip(u0.as_slice().chunks_exact(6))
            .zip(u1.as_slice().chunks_exact(6))
        {
            let zc: &mut [f64; 6] = zc.try_into().expect("6 rows");
            let a: &[f64; 6] = a.try_into().expect("6 rows");
            let b: &[f64; 6] = b.try_into().expect("6 rows");
            for (p, v) in BLOCKS {
                let (zp, zv) = (zc[p], zc[v]);
                let (dp, dv) = (b[p] - a[p], b[v] - a[v]);
                zc[p] = p00 * zp + p01 * zv + g00 * a[p] + g01 * a[v] + r00 * dp + r01 * dv;
                zc[v] = p10 * zp + p11 * zv + g10 * a[p] + g11 * a[v] + r10 * dp + r11 * dv;
            }
            let (h, y) = (SCALARS[0], SCALARS[1]);
            zc[h] = fh * zc[h] + gh * a[h] + rh * (b[h] - a[h]);
            zc[y] = fr * zc[y] + gr * a[y] + rr * (b[y] - a[y]);
        }
    }

    /// The full 6×6 (Φ, Γ, Γ₁).
    pub fn matrices(&self) -> (Matrix6<f64>, Matrix6<f64>, Matrix6<f64>) {
        let mut phi = Matrix6::zeros();
        let mut gamma = Matrix6::zeros();
        let mut ramp = Matrix6::zeros();
        for (p, v) in BLOCKS {
            for (r, rr) in [(0, p), (1, v)] {
                for (c, cc) in [(0, p), (1, v)] {
                    phi[(rr, cc)] = self.pos.0[(r, c)];
                    gamma[(rr, cc)] = self.pos.1[(r, c)];
                    ramp[(rr, cc)] = self.pos_ramp[(r, c)];
                }
            }
        }
        for (s, (f, g, l)) in SCALARS.into_iter().zip([self.heading, self.yaw_rate]) {
            phi[(s, s)] = f;
            gamma[(s, s)] = g;
            ramp[(s, s)] = l;
        }
        (phi, gamma, ramp)
    }
}

/// Φ and Γ of one design, and the decays of four first-order filters beside the bank, cached
/// for the last Δt: everything that depends on the interval alone, computed once for it (the
/// bank's four modes in one vector exponential, the filters' four in another).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Discretizer {
    /// N's heading and yaw-rate entries.
    scalars: [f64; 2],
    block: Exponential2,
    filters: Decays,
    cached_dt: f64,
    /// `zoh` and `decayed` are not yet `cached_dt`'s ([`Self::discretised`]). A snapshot is
    /// taken between samples, when they are.
    #[serde(skip)]
    stale: bool,
    zoh: BlockZoh,
    decayed: [f64; 4],
}

impl Discretizer {
    /// A cache for the design's N and the four `filters`.
    pub fn new(design: &Design, filters: Decays) -> Self {
        let scalars = design.scalar_poles();
        let block = Exponential2::new(&design.position_block());
        Self {
            scalars,
            block,
            filters,
            cached_dt: f64::NAN,
            stale: false,
            zoh: BlockZoh::with_exponential(scalars, &block, 0.0),
            decayed: [-1.0; 4],
        }
    }

    /// The same filters, for another design.
    pub fn redesigned(&self, design: &Design) -> Self {
        Self::new(design, self.filters)
    }

    /// The interval to step over for a measured `dt` that ends at the stamp `t`, whose Φ, Γ
    /// and filters' decays [`Self::discretised`] then gives. It is the cached one where the
    /// clock cannot tell them apart ([`zoh::indistinguishable`]) and the cache would not serve
    /// `dt` ([`zoh::same_interval`]), so that a regular stream stamped far from zero is
    /// regular to everything that caches on Δt. Where the cache serves `dt` already, the
    /// measured interval is kept: the detector's sums of Δt (learning time, the friction
    /// fit's blocks) stay the stamps' own.
    // One test of the cache a sample, where the interval and the lookup were two; the new
    // interval's exponentials wait for the bank's step, where they were computed before.
    #[inline(always)]
    pub fn interval(&mut self, dt: f64, t: f64) -> f64 {
        if zoh::same_interval(dt, self.cached_dt) {
            return dt;
        }
        if zoh::indistinguishable(dt, self.cached_dt, t) {
            return self.cached_dt;
        }
        self.cached_dt = dt;
        self.stale = true;
        dt
    }

    /// Φ, Γ and the filters' decays of the last [`Self::interval`], computed now if that
    /// interval was new: where the bank steps, later in the sample than the interval is known.
    #[inline(always)]
    pub fn discretised(&mut self) -> &BlockZoh {
        if self.stale {
            let dt = self.cached_dt;
            self.zoh = BlockZoh::with_exponential(self.scalars, &self.block, dt);
            self.decayed = self.filters.over(dt);
            self.stale = false;
        }
        &self.zoh
    }

    /// Φ and Γ of the last [`Self::discretised`].
    #[inline(always)]
    pub fn current(&self) -> &BlockZoh {
        debug_assert!(!self.stale, "an interval not yet discretised");
        &self.zoh
    }

    /// The filters' `e^{-Δt/τ} - 1` over the last [`Self::discretised`] interval
    /// ([`Decays::over`]).
    #[inline(always)]
    pub fn decayed(&self) -> [f64; 4] {
        debug_assert!(!self.stale, "an interval not yet discretised");
        self.decayed
    }
}

/// Φ, Γ and Γ₁ of a matrix with the bank's block structure, in closed form, as full matrices.
pub fn block_diagonal(n: &Matrix6<f64>, dt: f64) -> (Matrix6<f64>, Matrix6<f64>, Matrix6<f64>) {
    BlockZoh::new(n, dt).matrices()
}

/// The general augmented-matrix exponential, for any 6×6 N (the reference implementation):
/// Φ, Γ and Γ₁ of the first-order hold.
pub fn augmented(n: &Matrix6<f64>, dt: f64) -> (Matrix6<f64>, Matrix6<f64>, Matrix6<f64>) {
    let mut aug = SMatrix::<f64, 18, 18>::zeros();
    aug.fixed_view_mut::<6, 6>(0, 0).copy_from(n);
    aug.fixed_view_mut::<6, 6>(0, 6)
        .copy_from(&Matrix6::identity());
    aug.fixed_view_mut::<6, 6>(6, 12)
        .copy_from(&Matrix6::identity());
    let e = (aug * dt).exp();
    (
        e.fixed_view::<6, 6>(0, 0).into_owned(),
        e.fixed_view::<6, 6>(0, 6).into_owned(),
        e.fixed_view::<6, 6>(0, 12).into_owned() / dt,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::detector::design::ObserverPoles;
    use crate::dynamics::VehicleParams;

    #[test]
    fn intervals_the_clock_cannot_tell_apart_are_one() {
        let d = Design::new(VehicleParams::default(), 1.2, ObserverPoles::default());
        let mut disc = Discretizer::new(&d, Decays::new([0.1; 4]));
        // 100 Hz stamps since the Unix epoch: their differences take two values.
        let origin = 1_767_225_600.0;
        let stamps: Vec<f64> = (0..200).map(|k| origin + k as f64 * 0.01).collect();
        let raw: Vec<f64> = stamps.windows(2).map(|w| w[1] - w[0]).collect();
        assert!(raw.iter().any(|dt| *dt != raw[0]), "the rounding shows");
        let first = disc.interval(raw[0], stamps[1]);
        for (dt, t) in raw.iter().zip(&stamps[1..]) {
            assert_eq!(disc.interval(*dt, *t).to_bits(), first.to_bits());
        }
        // An interval the clock resolves is its own, at Unix time and near zero.
        let longer = first + 1e-5;
        assert_eq!(disc.interval(longer, origin), longer);
        assert_eq!(disc.interval(first + 1e-12, 1.0), first + 1e-12);
    }

    #[test]
    fn closed_form_equals_augmented_exponential() {
        for beta in [0.0, 1.2, 3.0] {
            let d = Design::new(VehicleParams::default(), beta, ObserverPoles::default());
            for dt in [0.001, 0.01, 0.0123, 0.05, 0.1, 0.5, 3.0] {
                let (p, g, r) = block_diagonal(&d.n(), dt);
                let (pr, gr, rr) = augmented(&d.n(), dt);
                assert!((p - pr).amax() < 1e-10, "Φ at Δt={dt}");
                assert!((g - gr).amax() < 1e-10, "Γ at Δt={dt}");
                assert!((r - rr).amax() < 1e-10, "Γ₁ at Δt={dt}");
            }
        }
    }

    #[test]
    fn block_apply_equals_matrix_products() {
        let d = Design::new(VehicleParams::default(), 1.2, ObserverPoles::default());
        let b = BlockZoh::new(&d.n(), 0.013);
        let (phi, gamma, ramp) = b.matrices();
        let z0 = Matrix6x4::from_fn(|r, c| (r * 4 + c) as f64 * 0.1 - 1.0);
        let u0 = Matrix6x4::from_fn(|r, c| ((r + 2 * c) % 5) as f64 - 2.0);
        let u1 = Matrix6x4::from_fn(|r, c| ((3 * r + c) % 7) as f64 - 3.0);
        let mut z = z0;
        b.apply(&mut z, &u0, &u1);
        assert!((z - (phi * z0 + gamma * u0 + ramp * (u1 - u0))).amax() < 1e-14);
    }

    #[test]
    fn stable_at_half_a_second() {
        // Forward Euler with these poles diverges at Δt = 0.5 s (|1 - 8·0.5| = 3 > 1); ZOH does not.
        let d = Design::new(VehicleParams::default(), 1.2, ObserverPoles::default());
        let (p, _, _) = block_diagonal(&d.n(), 0.5);
        let rho = p
            .complex_eigenvalues()
            .iter()
            .map(|e| e.norm())
            .fold(0.0, f64::max);
        assert!(rho < 1.0 && rho > 0.0, "spectral radius {rho}");
    }
}
