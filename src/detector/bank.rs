//! The bank of four unknown-input observers, advanced sample by sample.
//!
//! The four states are stored as the columns of one 6×4 matrix Z, so that one product with the
//! shared Φ(Δt) advances them all. Column j of the input U is `u_j = G_j τ + L_j y` (eq. 11),
//! evaluated without forming G_j or L_j:
//!
//! ```text
//! G_j τ = P_j B τ = Bτ + H_j[:,4] (Bτ)₆           (P_j - I = H_j C)
//! L_j y = K_j y - N H_j y = K_j y - N H_j[:,4] θ̇
//! ```
//!
//! Over an interval the input is taken linear between its values at the two samples that
//! bound it (a first-order hold, see [`super::discretize`]): `Z⁺ = Φ Z + Γ U₀ + Γ₁ (U₁ - U₀)`.
//! Each sample's `L_j y` and `H_j[:,4]` are computed once (one sine and cosine) and serve as
//! the end of one interval and the start of the next; `G_j τ` is evaluated at both ends with
//! the interval's torques.
//!
//! The four observers are lanes: every state row is stored as `[f64; 4]` across them, so each
//! row's update is one loop over the observers that the compiler turns into vector
//! arithmetic.

use super::design::Design;
use super::discretize::{BlockZoh, Discretizer};
use super::zoh::Decays;
use nalgebra::{Vector3, Vector4, Vector6};

/// One value per observer.
type Lanes = [f64; 4];

/// What the bank keeps of one sample: the part of U that does not depend on the torques,
/// and what `G_j τ` needs there.
///
/// With `H_j[:,4] = [0, 0, 0, -a_j, -b_j, -1]`, where `(a_j, b_j)` are b_j's velocity rows over
/// `σ_j h` (`Design::h_column_rho`), and their θ-derivatives `(-b_j, a_j)` (dρ1/dθ = ρ2,
/// dρ2/dθ = -ρ1; `Design::varying_entries_rho`), `L_j y` is K y - N H_j[:,4] θ̇ (N's columns
/// 4-6 meet rows 1, 2 and 4-6 only) plus Ã_j's varying entries times θ̇ in rows 4-5; in row 6,
/// -p θ̇ + p θ̇ = 0. Written out, with c = β̄/I - β̄/m:
///
/// ```text
/// (L_j y)₁,₂ = l1 (x, y) + θ̇ (a_j, b_j)
/// (L_j y)₃   = -p_θ θ + θ̇                      (the same for every observer)
/// (L_j y)₄,₅ = l2 (x, y) + c θ̇ (a_j, b_j) + θ̇² (b_j, -a_j)
/// ```
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
struct Endpoint {
    y: Vector4<f64>,
    /// `(L_j y)₁,₂` across the observers.
    position: [Lanes; 2],
    /// `(L_j y)₄,₅` across the observers.
    velocity: [Lanes; 2],
    /// `(L_j y)₃`.
    heading: f64,
    /// `(a_j, b_j)` across the observers.
    ab: [Lanes; 2],
    /// (ρ1, ρ2) of eq. 5 at this sample's θ.
    rho: (f64, f64),
}

/// The torques as B_v sees them: `B_v τ = [ρ2 S₁₃ + ρ1 S₂₄, ρ1 S₁₃ - ρ2 S₂₄, h D]` with
/// `S₁₃ = τ1 + τ3`, `S₂₄ = τ2 + τ4` and `D = τ1 - τ2 - τ3 + τ4` (eq. 4), shared by both ends of
/// an interval.
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
struct TorqueSums {
    s13: f64,
    s24: f64,
    yaw: f64,
}

impl TorqueSums {
    fn new(tau: &Vector4<f64>, h: f64) -> Self {
        Self {
            s13: tau[0] + tau[2],
            s24: tau[1] + tau[3],
            yaw: h * (tau[0] - tau[1] - tau[2] + tau[3]),
        }
    }

    /// `B_v(θ) τ` for the (ρ1, ρ2) of θ.
    fn accel(&self, (r1, r2): (f64, f64)) -> Vector3<f64> {
        Vector3::new(
            r2 * self.s13 + r1 * self.s24,
            r1 * self.s13 - r2 * self.s24,
            self.yaw,
        )
    }
}

impl Endpoint {
    fn new(d: &Design, y: &Vector4<f64>) -> Self {
        let mut e = Self {
            y: *y,
            position: [[0.0; 4]; 2],
            velocity: [[0.0; 4]; 2],
            heading: 0.0,
            ab: [[0.0; 4]; 2],
            rho: (0.0, 0.0),
        };
        e.set(d, y, crate::trig::sin_cos(y[2]));
        e
    }

    /// This endpoint for the measurement `y`, in place, with (sin θ, cos θ) given.
    // Inlined into both builds of `Detector::push` (`detector::wide`).
    #[inline(always)]
    fn set(&mut self, d: &Design, y: &Vector4<f64>, sin_cos: (f64, f64)) {
        let w = y[3];
        let (r1, r2) = d.rho_sin_cos(sin_cos);
        let (inv_h, k) = d.inverse_h_and_yaw_friction();
        // b_j's velocity rows across the observers, and the sign of B's yaw row.
        let rows = [[r2, r1, r2, r1], [r1, -r2, r1, -r2]];
        let sign = crate::dynamics::YAW_SIGN;
        for (ab, row) in self.ab.iter_mut().zip(rows) {
            for j in 0..4 {
                ab[j] = row[j] * (sign[j] * inv_h);
            }
        }
        for ((l, ab), p) in self.position.iter_mut().zip(&self.ab).zip([y[0], y[1]]) {
            for j in 0..4 {
                l[j] = ab[j].mul_add(w, d.l1 * p);
            }
        }
        let along = (k - d.beta_over_mass()) * w;
        let across = w * w;
        let [a, b] = &self.ab;
        self.velocity = [
            std::array::from_fn(|j| d.l2.mul_add(y[0], along.mul_add(a[j], across * b[j]))),
            std::array::from_fn(|j| d.l2.mul_add(y[1], along.mul_add(b[j], -(across * a[j])))),
        ];
        self.heading = -d.poles.heading * y[2] + w;
        self.y = *y;
        self.rho = (r1, r2);
    }

    /// Rows 4-5 of U across the observers for the torques' accelerations `bt = B_v τ`:
    /// `(L_j y)₄,₅` plus `G_j τ`, which adds `(Bτ)₄₅ + H_j[4..5, 4] (Bτ)₆` (its row 6,
    /// `(Bτ)₆ - (Bτ)₆`, is zero; rows 1-3 have none): `(L_j y)₄,₅ + (Bτ)₄₅ - (Bτ)₆ (a_j, b_j)`.
    // Inlined into both builds of `Detector::push` (`detector::wide`).
    #[inline(always)]
    fn velocity_input(&self, bt: &Vector3<f64>) -> [Lanes; 2] {
        let [a, b] = &self.ab;
        let [l4, l5] = &self.velocity;
        let yaw = -bt[2];
        [
            std::array::from_fn(|j| l4[j] + yaw.mul_add(a[j], bt[0])),
            std::array::from_fn(|j| l5[j] + yaw.mul_add(b[j], bt[1])),
        ]
    }
}

/// The four observers' states and the design and discretisation they share.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct ObserverBank {
    design: Design,
    disc: Discretizer,
    /// `z[row][j]`: the six states of the four observers, row by row. The sixth, z₆ = x̂₆ -
    /// H_j[6, 4] θ̇ = x̂₆ - θ̇, is the yaw-rate estimate's error, and it is zero: [`Self::reset`]
    /// starts it at θ̇ - θ̇, nothing drives it (N's yaw-rate block is diagonal and u_j has no
    /// sixth row), so it is neither advanced nor filtered.
    z: [Lanes; 6],
    /// The last two samples' endpoints, written in place: `ends[last]` is the latest.
    ends: [Endpoint; 2],
    last: usize,
}

impl ObserverBank {
    /// A bank at rest (call [`Self::reset`] with the first measurement), whose intervals also
    /// give the decays of the four `filters` ([`Self::decayed`]).
    pub fn new(design: Design, filters: Decays) -> Self {
        let disc = Discretizer::new(&design, filters);
        let end = Endpoint::new(&design, &Vector4::zeros());
        Self {
            design,
            disc,
            z: [[0.0; 4]; 6],
            ends: [end; 2],
            last: 0,
        }
    }

    /// The design in use.
    pub fn design(&self) -> &Design {
        &self.design
    }

    /// Replaces the design (a new β̄); the observer states carry over.
    pub fn set_design(&mut self, design: Design) {
        self.disc = self.disc.redesigned(&design);
        let y = self.ends[self.last].y;
        self.ends[self.last].set(&design, &y, crate::trig::sin_cos(y[2]));
        self.design = design;
    }

    /// Starts every observer at `x̂ = [x, y, θ, 0, 0, θ̇]` from one measurement.
    pub fn reset(&mut self, y: &Vector4<f64>) {
        let x0 = Vector6::new(y[0], y[1], y[2], 0.0, 0.0, y[3]);
        for j in 0..4 {
            let z = x0 + self.design.h_column(j, y[2]) * y[3];
            for (row, v) in self.z.iter_mut().zip(z.iter()) {
                row[j] = *v;
            }
        }
        self.ends[self.last].set(&self.design, y, crate::trig::sin_cos(y[2]));
    }

    /// The mean (ρ1, ρ2) of the two ends of the interval last stepped over.
    pub fn rho_mean(&self) -> (f64, f64) {
        let [(a1, a2), (b1, b2)] = [self.ends[0].rho, self.ends[1].rho];
        ((a1 + b1) * 0.5, (a2 + b2) * 0.5)
    }

    /// The mean of `B_v(θ) v` at the two ends of the interval last stepped over: what the
    /// torques `v` command there (as [`Self::propagate`] returns for its torques).
    pub fn accel_mean(&self, v: &Vector4<f64>) -> Vector3<f64> {
        let sums = TorqueSums::new(v, self.design.yaw_gain());
        (sums.accel(self.ends[0].rho) + sums.accel(self.ends[1].rho)) * 0.5
    }

    /// Observer j's state z_j.
    pub fn state(&self, j: usize) -> Vector6<f64> {
        Vector6::from_fn(|r, _| self.z[r][j])
    }

    /// Advances all four observers over the last [`Self::interval`], from the previous sample
    /// to the measurement `y`, with the torques `tau` over it and the input linear between
    /// the two samples. Returns the mean of `B_v(θ) τ` at the two ends: the accelerations the
    /// torques alone command (the friction estimator's input).
    // Inlined into both builds of `Detector::push` (`detector::wide`).
    #[inline(always)]
    pub fn propagate(&mut self, tau: &Vector4<f64>, y: &Vector4<f64>) -> Vector3<f64> {
        let (start, next) = (self.last, 1 - self.last);
        self.ends[next].set(&self.design, y, crate::trig::sin_cos(y[2]));
        self.last = next;
        let [e0, e1] = [&self.ends[start], &self.ends[next]];
        let sums = TorqueSums::new(tau, self.design.yaw_gain());
        let (b0, b1) = (sums.accel(e0.rho), sums.accel(e1.rho));
        let [a3, a4] = e0.velocity_input(&b0);
        let [c3, c4] = e1.velocity_input(&b1);
        let f = self.disc.discretised();
        // `BlockZoh::apply` written out for this input, as Φ z + (Γ - Γ₁) u₀ + Γ₁ u₁, row by
        // row across the observers; row 6 has no input. Fused, the inputs' four terms first
        // and the state's two last: z is the chain carried from sample to sample, and it then
        // waits for two operations a sample, not six.
        let (phi, _) = &f.pos;
        let (s, r) = (&f.pos_start, &f.pos_ramp);
        let (p00, p01, p10, p11) = (phi[(0, 0)], phi[(0, 1)], phi[(1, 0)], phi[(1, 1)]);
        let (s00, s01, s10, s11) = (s[(0, 0)], s[(0, 1)], s[(1, 0)], s[(1, 1)]);
        let (r00, r01, r10, r11) = (r[(0, 0)], r[(0, 1)], r[(1, 0)], r[(1, 1)]);
        let (fh, gh, rh) = f.heading;
        // The heading row's input is the same for every observer.
        let heading = (gh - rh) * e0.heading + rh * e1.heading;
        let z = &mut self.z;
        for ((p, v), (av, cv)) in [(0, 3), (1, 4)].into_iter().zip([(a3, c3), (a4, c4)]) {
            let (ap, cp) = (e0.position[p], e1.position[p]);
            for j in 0..4 {
                let (zp, zv) = (z[p][j], z[v][j]);
                let input = |s0: f64, s1: f64, r0: f64, r1: f64| {
                    r1.mul_add(cv[j], r0.mul_add(cp[j], s1.mul_add(av[j], s0 * ap[j])))
                };
                let (up, uv) = (input(s00, s01, r00, r01), input(s10, s11, r10, r11));
                z[p][j] = p00.mul_add(zp, p01.mul_add(zv, up));
                z[v][j] = p10.mul_add(zp, p11.mul_add(zv, uv));
            }
        }
        for v in &mut z[2] {
            *v = fh.mul_add(*v, heading);
        }
        // z₆ stays zero (see the struct).
        (b0 + b1) * 0.5
    }

    /// The interval to step over for a measured `dt` that ends at the stamp `t`, discretised
    /// for the next [`Self::propagate`] ([`Discretizer::interval`]).
    // Inlined into both builds of `Detector::push` (`detector::wide`).
    #[inline(always)]
    pub fn interval(&mut self, dt: f64, t: f64) -> f64 {
        self.disc.interval(dt, t)
    }

    /// Φ, Γ and Γ₁ in block form of the interval [`Self::propagate`] stepped over last.
    // Inlined into both builds of `Detector::push` (`detector::wide`).
    #[inline(always)]
    pub fn discretization(&self) -> &BlockZoh {
        self.disc.current()
    }

    /// The filters' `e^{-Δt/τ} - 1` over the interval [`Self::propagate`] stepped over last.
    // Inlined into both builds of `Detector::push` (`detector::wide`).
    #[inline(always)]
    pub fn decayed(&self) -> [f64; 4] {
        self.disc.decayed()
    }

    /// `‖z_j[4..5]‖` of every observer j: its velocity estimate up to its H_j y part, whose
    /// norm is at most `c |θ̇|` (see `thresholds::yaw_coupling`).
    // Inlined into both builds of `Detector::push` (`detector::wide`).
    #[inline(always)]
    pub fn velocity_norms(&self) -> Lanes {
        let z = &self.z;
        std::array::from_fn(|j| (z[3][j] * z[3][j] + z[4][j] * z[4][j]).sqrt())
    }

    /// x̂_j = z_j - H_j y.
    pub fn estimate(&self, j: usize, y: &Vector4<f64>) -> Vector6<f64> {
        self.state(j) - self.design.h_column(j, y[2]) * y[3]
    }

    /// The four output errors `y - C x̂_j` (eq. 11; γ_j is the norm of each).
    pub fn output_errors(&self, y: &Vector4<f64>) -> [Vector4<f64>; 4] {
        // C H_j y = [0, 0, 0, -θ̇] for every j, so C x̂_j = C z_j + [0, 0, 0, θ̇].
        let z = &self.z;
        std::array::from_fn(|j| {
            Vector4::new(y[0] - z[0][j], y[1] - z[1][j], y[2] - z[2][j], -z[5][j])
        })
    }

    /// Filters the output errors at `y` through `filtered += α (e - filtered)`, component by
    /// component across the observers (`filtered[c][j]`), and returns the four norms' squares
    /// r_j².
    // Inlined into both builds of `Detector::push` (`detector::wide`).
    #[inline(always)]
    pub fn filter_residuals(
        &self,
        y: &Vector4<f64>,
        filtered: &mut [Lanes; 4],
        alpha: f64,
    ) -> Lanes {
        let z = &self.z;
        // C H_j y = [0, 0, 0, -θ̇]: the errors are y - z for x, y, θ and -z₆ = 0 for θ̇, whose
        // filtered value stays zero.
        let rows = [(0, y[0]), (1, y[1]), (2, y[2])];
        let mut norm2 = [0.0; 4];
        // `f += α (e - f)` as `(1 - α) f + α e`: from z, which the sample's chain of dependent
        // operations has just reached, three operations instead of four.
        let keep = 1.0 - alpha;
        for (f, (r, v)) in filtered.iter_mut().zip(rows) {
            for j in 0..4 {
                f[j] = keep.mul_add(f[j], (v - z[r][j]) * alpha);
                norm2[j] = f[j].mul_add(f[j], norm2[j]);
            }
        }
        norm2
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::detector::design::ObserverPoles;
    use crate::dynamics::VehicleParams;

    #[test]
    fn input_matches_full_matrices() {
        // u_j computed without G_j and L_j equals G_j τ + L_j y from their definitions.
        let d = Design::new(VehicleParams::default(), 1.3, ObserverPoles::default());
        let tau = Vector4::new(0.3, -0.2, 0.15, 0.4);
        let y = Vector4::new(1.5, -0.7, 0.9, 0.6);
        let mut bank = ObserverBank::new(d.clone(), Decays::new([0.1; 4]));
        // Both ends at the same measurement: the input is constant over the interval.
        bank.reset(&y);
        bank.z = [[0.0; 4]; 6];
        let dt = 0.02;
        bank.interval(dt, 0.0);
        bank.propagate(&tau, &y);
        let (_, gamma, _) = super::super::discretize::block_diagonal(&d.n(), dt);
        for j in 0..4 {
            let m = d.observer(j, y[2], y[3]);
            let want = gamma * (m.g * tau + m.l * y);
            assert!((bank.state(j) - want).amax() < 1e-12, "observer {}", j + 1);
        }
    }

    #[test]
    fn the_input_is_linear_between_its_two_ends() {
        // Two different samples: the bank's step equals Φ z + Γ u₀ + Γ₁ (u₁ - u₀) with u at
        // each end from the full matrices.
        let d = Design::new(VehicleParams::default(), 0.9, ObserverPoles::default());
        let tau = Vector4::new(0.3, -0.2, 0.15, 0.4);
        let (y0, y1) = (
            Vector4::new(1.5, -0.7, 0.9, 0.6),
            Vector4::new(1.58, -0.66, 0.96, 0.64),
        );
        let mut bank = ObserverBank::new(d.clone(), Decays::new([0.1; 4]));
        bank.reset(&y0);
        let z0 = bank.clone();
        let dt = 0.1;
        bank.interval(dt, 0.0);
        bank.propagate(&tau, &y1);
        let (phi, gamma, ramp) = super::super::discretize::block_diagonal(&d.n(), dt);
        for j in 0..4 {
            let u = |y: &Vector4<f64>| {
                let m = d.observer(j, y[2], y[3]);
                m.g * tau + m.l * y
            };
            let (u0, u1) = (u(&y0), u(&y1));
            let want = phi * z0.state(j) + gamma * u0 + ramp * (u1 - u0);
            assert!((bank.state(j) - want).amax() < 1e-12, "observer {}", j + 1);
        }
    }
}
