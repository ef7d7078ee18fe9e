//! Design of the four LPV unknown-input observers (paper eq. 8-16 and Appendix A, as corrected
//! in the method notes).
//!
//! Observer j treats the fault on actuator j as an unknown input. With `b_j` the j-th column of
//! B(θ):
//!
//! ```text
//! H_j = -b_j (C b_j)⁺,  (C b_j)⁺ = (C b_j)ᵀ / ‖C b_j‖²       (Appendix A, step 1)
//! P_j = I₆ + H_j C                                          (step 2)
//! G_j = P_j B                                               (step 3)
//! Ã_j = Ṗ_j + P_j Ā(β̄)                                      (step 4)
//! N_j = Ã_j - K_j C                                         (step 5)
//! L_j = K_j - N_j H_j                                       (step 6)
//! ż_j = N_j z_j + G_j τ + L_j y,  x̂_j = z_j - H_j y          (11)
//! ```
//!
//! Every θ- and θ̇-dependent entry of Ã_j sits in column 6, which multiplies the measured θ̇, so
//! K_j cancels it exactly and N_j is the same constant Hurwitz matrix for every j, θ, θ̇:
//! `(x, ẋ)` and `(y, ẏ)` each `[[-l1, 1], [-l2, -β̄/m]]` with the chosen position poles, θ and the
//! sixth state one pole each. The paper's polytope (vertices from θ̇_max and β_max, weights μ) is
//! kept in [`Polytope`] to verify this gain.

use crate::dynamics::{VehicleParams, YAW_SIGN, output_matrix};
use crate::parameters::{InvalidParameter, Parameter, Range, Ranged};
use nalgebra::{Matrix2, Matrix6, Matrix6x4, Vector6};
use serde::{Deserialize, Serialize};

/// Observer poles (all real and negative, rad/s).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "server", derive(utoipa::ToSchema))]
#[serde(default, deny_unknown_fields)]
pub struct ObserverPoles {
    /// The two poles of each (position, velocity) pair.
    pub position: [f64; 2],
    /// The pole of the heading estimate.
    pub heading: f64,
    /// The pole of the sixth observer state (the yaw-rate channel).
    pub yaw_rate: f64,
}

impl Default for ObserverPoles {
    fn default() -> Self {
        Self {
            position: [-2.0, -2.5],
            heading: -4.0,
            yaw_rate: -8.0,
        }
    }
}

/// Where an observer pole may be: stable, and at least as fast as 1 rad/s, so that the
/// thresholds' envelope (which must decay slower than the slowest position pole, see
/// `thresholds`) has room above 1 s.
pub const POLE: Range = Range::closed(-100.0, -1.0, "−100 to −1 rad/s");

impl Ranged for ObserverPoles {
    const PARAMETERS: &'static [Parameter<Self>] = &[
        Parameter {
            name: "position[0]",
            value: |p| Some(p.position[0]),
            range: POLE,
        },
        Parameter {
            name: "position[1]",
            value: |p| Some(p.position[1]),
            range: POLE,
        },
        Parameter {
            name: "heading",
            value: |p| Some(p.heading),
            range: POLE,
        },
        Parameter {
            name: "yaw_rate",
            value: |p| Some(p.yaw_rate),
            range: POLE,
        },
    ];
}

impl ObserverPoles {
    /// Every pole must be in [`POLE`].
    pub fn validate(&self) -> Result<(), InvalidParameter> {
        self.check_ranges("poles")
    }

    /// The slowest pole's time constant, s.
    pub fn slowest_time_constant(&self) -> f64 {
        let slowest = [
            self.position[0],
            self.position[1],
            self.heading,
            self.yaw_rate,
        ]
        .into_iter()
        .fold(f64::NEG_INFINITY, f64::max);
        -1.0 / slowest
    }
}

/// The matrices of observer j at one operating point (θ, θ̇).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ObserverMatrices {
    /// H_j, step 1.
    pub h: Matrix6x4<f64>,
    /// P_j = I + H_j C, step 2.
    pub p: Matrix6<f64>,
    /// Ṗ_j = Ḣ_j C.
    pub p_dot: Matrix6<f64>,
    /// G_j = P_j B, step 3.
    pub g: Matrix6x4<f64>,
    /// Ã_j = Ṗ_j + P_j Ā(β̄), step 4.
    pub a_tilde: Matrix6<f64>,
    /// K_j, the exact-cancellation gain.
    pub k: Matrix6x4<f64>,
    /// N_j = Ã_j - K_j C, step 5.
    pub n: Matrix6<f64>,
    /// L_j = K_j - N_j H_j, step 6.
    pub l: Matrix6x4<f64>,
}

/// The bank's design for one vehicle, nominal friction β̄ and set of poles.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Design {
    /// The vehicle (its friction is β̄).
    pub params: VehicleParams,
    /// The nominal friction β̄ of Ā(β̄), eq. 9.
    pub beta_bar: f64,
    /// The poles N is placed at.
    pub poles: ObserverPoles,
    /// Output-injection gains of the position blocks: `l1 = -(p1 + p2) - β̄/m`,
    /// `l2 = p1 p2 - l1 β̄/m`, so that `[[-l1, 1], [-l2, -β̄/m]]` has eigenvalues p1, p2.
    pub l1: f64,
    /// See `l1`.
    pub l2: f64,
    /// h, 1/h, β̄/m and β̄/I, and `1/(2 m R)` of (ρ1, ρ2), precomputed for the per-sample path.
    h: f64,
    inv_h: f64,
    rho_scale: f64,
    beta_over_mass: f64,
    beta_over_inertia: f64,
}

impl Design {
    /// The design for a vehicle, β̄ and poles.
    pub fn new(params: VehicleParams, beta_bar: f64, poles: ObserverPoles) -> Self {
        let d = beta_bar / params.mass;
        let [p1, p2] = poles.position;
        let l1 = -(p1 + p2) - d;
        let l2 = p1 * p2 - l1 * d;
        Self {
            params,
            beta_bar,
            poles,
            l1,
            l2,
            h: params.h(),
            inv_h: 1.0 / params.h(),
            rho_scale: 1.0 / (2.0 * params.mass * params.wheel_radius),
            beta_over_mass: d,
            beta_over_inertia: beta_bar / params.inertia,
        }
    }

    /// The constant N shared by all four observers: the position block on each (position,
    /// velocity) pair, the heading and yaw-rate poles on the diagonal. Built when asked, from
    /// the gains: every detector keeps a design, and the 6×6 matrix is mostly zeros.
    pub fn n(&self) -> Matrix6<f64> {
        let b = self.position_block();
        let mut n = Matrix6::zeros();
        for (pos, vel) in [(0, 3), (1, 4)] {
            n[(pos, pos)] = b[(0, 0)];
            n[(pos, vel)] = b[(0, 1)];
            n[(vel, pos)] = b[(1, 0)];
            n[(vel, vel)] = b[(1, 1)];
        }
        n[(2, 2)] = self.poles.heading;
        n[(5, 5)] = self.poles.yaw_rate;
        n
    }

    /// Ā(β̄), eq. 9.
    pub fn a_bar(&self) -> Matrix6<f64> {
        self.params.system_matrix(self.beta_bar)
    }

    /// The (position, velocity) block of N.
    pub fn position_block(&self) -> Matrix2<f64> {
        Matrix2::new(-self.l1, 1.0, -self.l2, -self.beta_over_mass)
    }

    /// The heading and yaw-rate poles: N's two scalar blocks.
    pub fn scalar_poles(&self) -> [f64; 2] {
        [self.poles.heading, self.poles.yaw_rate]
    }

    /// `H_j[:, 4] = -b_j / (σ_j h)`: the only non-zero column of H_j, since `C b_j = σ_j h e₄`.
    pub fn h_column(&self, j: usize, theta: f64) -> Vector6<f64> {
        let (r1, r2) = self.params.rho(theta);
        self.h_column_rho(j, r1, r2)
    }

    /// [`Self::h_column`] from (ρ1, ρ2) of eq. 5.
    pub fn h_column_rho(&self, j: usize, r1: f64, r2: f64) -> Vector6<f64> {
        let [b4, b5] = velocity_rows(j, r1, r2);
        let inv_sh = YAW_SIGN[j] * self.inv_h;
        Vector6::new(0.0, 0.0, 0.0, -b4 * inv_sh, -b5 * inv_sh, -1.0)
    }

    /// Ã_j[4..5, 6] (0-based rows 3 and 4): the only entries of Ã_j that vary with θ and θ̇.
    ///
    /// `Ã_j[r, 6] = Ṗ_j[r, 6] - P_j[r, 6] β̄ / I`, with `P_j[r, 6] = H_j[r, 4]` and
    /// `Ṗ_j[r, 6] = -ḃ_j[r] / (σ_j h)`, `ḃ_j = ∂b_j/∂θ · θ̇`. For j = 1 this is
    /// `ρ1 θ̇/h + ρ2 β̄/(hI)` and `-ρ2 θ̇/h + ρ1 β̄/(hI)` (the paper's step 4 has the sign of ρ̇1
    /// wrong).
    pub fn varying_entries(&self, j: usize, theta: f64, theta_dot: f64) -> [f64; 2] {
        let (r1, r2) = self.params.rho(theta);
        self.varying_entries_rho(j, r1, r2, theta_dot)
    }

    /// h of eq. 6, for the bank's per-sample path.
    pub(super) fn yaw_gain(&self) -> f64 {
        self.h
    }

    /// (ρ1, ρ2) of eq. 5 from (sin θ, cos θ), for the bank's per-sample path: the same as
    /// [`VehicleParams::rho_sin_cos`] to rounding, with a product for its quotient, which would
    /// wait on the sine and cosine at the head of the sample's longest chain.
    #[inline(always)]
    pub(super) fn rho_sin_cos(&self, (s, c): (f64, f64)) -> (f64, f64) {
        ((c + s) * self.rho_scale, (c - s) * self.rho_scale)
    }

    /// `(1/h, β̄/I)`, for the bank's per-sample path.
    pub(super) fn inverse_h_and_yaw_friction(&self) -> (f64, f64) {
        (self.inv_h, self.beta_over_inertia)
    }

    /// β̄/m (N's velocity entries are -β̄/m), for the bank's per-sample path.
    pub(super) fn beta_over_mass(&self) -> f64 {
        self.beta_over_mass
    }

    /// [`Self::varying_entries`] from (ρ1, ρ2).
    pub fn varying_entries_rho(&self, j: usize, r1: f64, r2: f64, theta_dot: f64) -> [f64; 2] {
        let b = velocity_rows(j, r1, r2);
        // dρ1/dθ = ρ2, dρ2/dθ = -ρ1.
        let db = velocity_rows(j, r2, -r1);
        let inv_sh = YAW_SIGN[j] * self.inv_h;
        let k = self.beta_over_inertia;
        [
            (-db[0] * theta_dot + b[0] * k) * inv_sh,
            (-db[1] * theta_dot + b[1] * k) * inv_sh,
        ]
    }

    /// All matrices of observer j at (θ, θ̇), computed from their definitions.
    pub fn observer(&self, j: usize, theta: f64, theta_dot: f64) -> ObserverMatrices {
        let c = output_matrix();
        let b = self.params.input_matrix(theta);
        let bj = b.column(j).into_owned();
        let cb = c * bj;
        let pinv = cb.transpose() / cb.norm_squared();
        let h = -bj * pinv;
        let p = Matrix6::identity() + h * c;
        let dbj = self.params.input_matrix_dtheta(theta).column(j) * theta_dot;
        let h_dot = -dbj * pinv;
        let p_dot = h_dot * c;
        let g = p * b;
        let a_tilde = p_dot + p * self.a_bar();
        let k = self.gain(&a_tilde);
        let n = a_tilde - k * c;
        let l = k - n * h;
        ObserverMatrices {
            h,
            p,
            p_dot,
            g,
            a_tilde,
            k,
            n,
            l,
        }
    }

    /// The exact-cancellation gain K for a given Ã: `K C = Ã - N`.
    ///
    /// C picks columns 1, 2, 3 and 6 of a 6×6 matrix, so `K[:, i]` is column `c_i` of `Ã - N`;
    /// columns 4 and 5 of Ã and N agree by construction (`[1, -β̄/m]` entries).
    pub fn gain(&self, a_tilde: &Matrix6<f64>) -> Matrix6x4<f64> {
        let diff = a_tilde - self.n();
        let mut k = Matrix6x4::zeros();
        for (i, col) in [0usize, 1, 2, 5].into_iter().enumerate() {
            k.set_column(i, &diff.column(col));
        }
        k
    }
}

/// Rows 4 and 5 of column j of B (eq. 4) for given (ρ1, ρ2).
fn velocity_rows(j: usize, r1: f64, r2: f64) -> [f64; 2] {
    match j {
        0 | 2 => [r2, r1],
        _ => [r1, -r2],
    }
}

/// The paper's polytope for observer j (Appendix A, step 5): Ã_j is a convex combination of four
/// vertices spanned by the bounds on `s1 = Ã_j[4,6]` and `s2 = Ã_j[5,6]` that follow from
/// θ̇_max and β_max.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Polytope {
    /// θ̇_max of Assumption 2, rad/s.
    pub theta_dot_max: f64,
    /// β_max of Assumption 3.
    pub beta_max: f64,
    /// `s_max = (θ̇_max/h + β_max/(hI)) · 2/(2mR)`; `s_min = -s_max` for both s1 and s2.
    pub s_max: f64,
}

impl Polytope {
    /// The polytope for a vehicle and the two bounds.
    pub fn new(params: &VehicleParams, theta_dot_max: f64, beta_max: f64) -> Self {
        let h = params.h();
        let s_max = (theta_dot_max / h + beta_max / (h * params.inertia)) * 2.0
            / (2.0 * params.mass * params.wheel_radius);
        Self {
            theta_dot_max,
            beta_max,
            s_max,
        }
    }

    /// The four vertex values `(s1, s2)` in the paper's order Ã_1..Ã_4:
    /// (max, max), (max, min), (min, max), (min, min).
    pub fn vertices(&self) -> [(f64, f64); 4] {
        let (hi, lo) = (self.s_max, -self.s_max);
        [(hi, hi), (hi, lo), (lo, hi), (lo, lo)]
    }

    /// The weights `μ = [g1 g3, g1 g4, g2 g3, g2 g4]` of a point `(s1, s2)` inside the box.
    pub fn weights(&self, s1: f64, s2: f64) -> [f64; 4] {
        let span = 2.0 * self.s_max;
        let g1 = (s1 + self.s_max) / span;
        let g2 = (self.s_max - s1) / span;
        let g3 = (s2 + self.s_max) / span;
        let g4 = (self.s_max - s2) / span;
        [g1 * g3, g1 * g4, g2 * g3, g2 * g4]
    }

    /// Ã at a vertex: the constant part of Ã with column 6 rows 4-5 set to `(s1, s2)`.
    pub fn vertex_matrix(design: &Design, s1: f64, s2: f64) -> Matrix6<f64> {
        let mut a = design.a_bar();
        a[(3, 5)] = s1;
        a[(4, 5)] = s2;
        a[(5, 5)] = 0.0;
        a
    }

    /// The closed-loop N at each vertex with its own cancellation gain, and its eigenvalues'
    /// largest real part. The detector is verified when every value is negative.
    pub fn vertex_stability(&self, design: &Design) -> [(Matrix6<f64>, f64); 4] {
        let c = output_matrix();
        self.vertices().map(|(s1, s2)| {
            let a = Self::vertex_matrix(design, s1, s2);
            let n = a - design.gain(&a) * c;
            (n, max_real_eigenvalue(&n))
        })
    }
}

/// The largest real part of the eigenvalues of a 6×6 matrix.
pub fn max_real_eigenvalue(m: &Matrix6<f64>) -> f64 {
    m.complex_eigenvalues()
        .iter()
        .map(|e| e.re)
        .fold(f64::NEG_INFINITY, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn n_has_the_chosen_poles() {
        let d = Design::new(VehicleParams::default(), 1.2, ObserverPoles::default());
        let mut ev: Vec<f64> = d.n().complex_eigenvalues().iter().map(|e| e.re).collect();
        ev.sort_by(f64::total_cmp);
        let want = [-8.0, -4.0, -2.5, -2.5, -2.0, -2.0];
        for (a, b) in ev.iter().zip(want) {
            assert!((a - b).abs() < 1e-6, "{ev:?}");
        }
    }

    #[test]
    fn cancellation_makes_n_constant() {
        let d = Design::new(VehicleParams::default(), 0.9, ObserverPoles::default());
        for j in 0..4 {
            for (th, thd) in [(0.0, 0.0), (1.1, -2.0), (-2.9, 2.9)] {
                let m = d.observer(j, th, thd);
                assert!((m.n - d.n()).amax() < 1e-12);
                // Eq. 15: P_j b_j = 0 and G_j = P_j B.
                let b = d.params.input_matrix(th);
                assert!((m.p * b.column(j)).amax() < 1e-12);
                let v = d.varying_entries(j, th, thd);
                assert!((m.a_tilde[(3, 5)] - v[0]).abs() < 1e-12);
                assert!((m.a_tilde[(4, 5)] - v[1]).abs() < 1e-12);
                assert!((m.h.column(3) - d.h_column(j, th)).amax() < 1e-12);
            }
        }
    }

    #[test]
    fn polytope_contains_the_operating_points_and_is_stable() {
        let params = VehicleParams::default();
        let d = Design::new(params, 1.2, ObserverPoles::default());
        let poly = Polytope::new(&params, 3.0, 2.0);
        for (_, re) in poly.vertex_stability(&d) {
            assert!(re < -1.9, "vertex not Hurwitz: {re}");
        }
        for j in 0..4 {
            for (th, thd) in [(0.3, 2.9), (-1.7, -3.0), (2.5, 0.0)] {
                let m = d.observer(j, th, thd);
                let (s1, s2) = (m.a_tilde[(3, 5)], m.a_tilde[(4, 5)]);
                let mu = poly.weights(s1, s2);
                assert!(mu.iter().all(|&w| (0.0..=1.0).contains(&w)));
                assert!((mu.iter().sum::<f64>() - 1.0).abs() < 1e-12);
                let mut mix = Matrix6::zeros();
                for (w, (v1, v2)) in mu.iter().zip(poly.vertices()) {
                    mix += Polytope::vertex_matrix(&d, v1, v2) * *w;
                }
                assert!((mix - m.a_tilde).amax() < 1e-12);
            }
        }
    }
}
