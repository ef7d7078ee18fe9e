//! The bank of four unknown-input observers, advanced sample by sample.
//!
//! The four states are stored as the columns of one 6×4 matrix Z, so that one product with the
//! shared Φ(Δt) advances them all: `Z⁺ = Φ Z + Γ U`, where column j of U is
//! `u_j = G_j τ + L_j y` (eq. 11) evaluated without forming G_j or L_j:
//!
//! ```text
//! G_j τ = P_j B τ = Bτ + H_j[:,4] (Bτ)₆           (P_j - I = H_j C)
//! L_j y = K_j y - N H_j y = K_j y - N H_j[:,4] θ̇
//! ```

use super::design::Design;
use super::discretize::Discretizer;
use nalgebra::{Matrix6x4, Vector3, Vector4, Vector6};

/// The four observers' states and the design and discretisation they share.
#[derive(Debug, Clone)]
pub struct ObserverBank {
    design: Design,
    disc: Discretizer,
    z: Matrix6x4<f64>,
}

impl ObserverBank {
    /// A bank at rest (call [`Self::reset`] with the first measurement).
    pub fn new(design: Design) -> Self {
        let disc = Discretizer::new(&design);
        Self {
            design,
            disc,
            z: Matrix6x4::zeros(),
        }
    }

    /// The design in use.
    pub fn design(&self) -> &Design {
        &self.design
    }

    /// Replaces the design (a new β̄); the observer states carry over.
    pub fn set_design(&mut self, design: Design) {
        self.disc = Discretizer::new(&design);
        self.design = design;
    }

    /// Starts every observer at `x̂ = [x, y, θ, 0, 0, θ̇]` from one measurement.
    pub fn reset(&mut self, y: &Vector4<f64>) {
        let x0 = Vector6::new(y[0], y[1], y[2], 0.0, 0.0, y[3]);
        for j in 0..4 {
            let z = x0 + self.design.h_column(j, y[2]) * y[3];
            self.z.set_column(j, &z);
        }
    }

    /// Advances all four observers over an interval of length `dt` with τ and y held at the given
    /// values, and the varying matrices evaluated at (θ, θ̇) = (y₃, y₄). Returns B_v(θ) τ, the
    /// accelerations the torques alone command (the friction estimator's input).
    pub fn propagate(&mut self, dt: f64, tau: &Vector4<f64>, y: &Vector4<f64>) -> Vector3<f64> {
        let d = &self.design;
        let w = y[3];
        let (r1, r2) = d.params.rho(y[2]);
        let u_acc = d.params.accel_matrix_rho(r1, r2) * tau;
        let (bx, by, bth) = (u_acc[0], u_acc[1], u_acc[2]);
        // The part of K_j y that is the same for every j (rows 1-5; row 6 is below).
        let kc = [
            d.l1 * y[0],
            d.l1 * y[1],
            -d.poles.heading * y[2] + y[3],
            d.l2 * y[0],
            d.l2 * y[1],
        ];
        // β̄/m: N's velocity entries are -β̄/m.
        let dm = -d.n[(3, 3)];
        let mut u = Matrix6x4::zeros();
        for (j, col) in u.as_mut_slice().chunks_exact_mut(6).enumerate() {
            // H_j[:,4] = [0, 0, 0, h3, h4, -1]. Written out, `G_j τ + L_j y` is:
            //   rows 1-3: K y - N H_j[:,4] θ̇ (N's columns 4-6 meet rows 1, 2 and 4-6 only);
            //   rows 4-5: Bτ + H_j (Bτ)₆ + K y + (β̄/m H_j + Ã_j's varying entries) θ̇;
            //   row 6:    (Bτ)₆ - (Bτ)₆ + (-p θ̇ + p θ̇) = 0: the sixth state has no input.
            let hc = d.h_column_rho(j, r1, r2);
            let (h3, h4) = (hc[3], hc[4]);
            let [v0, v1] = d.varying_entries_rho(j, r1, r2, w);
            col[0] = kc[0] - h3 * w;
            col[1] = kc[1] - h4 * w;
            col[2] = kc[2];
            col[3] = bx + h3 * bth + kc[3] + (dm * h3 + v0) * w;
            col[4] = by + h4 * bth + kc[4] + (dm * h4 + v1) * w;
            col[5] = 0.0;
        }
        self.disc.get(dt).apply(&mut self.z, &u);
        u_acc
    }

    /// Φ(Δt), Γ(Δt) in block form (cached: free for the Δt just propagated).
    pub fn discretization(&mut self, dt: f64) -> &super::discretize::BlockZoh {
        self.disc.get(dt)
    }

    /// `‖z_j[4..5]‖`: observer j's velocity estimate up to its H_j y part, whose norm is at
    /// most `c |θ̇|` (see `thresholds::yaw_coupling`).
    pub fn velocity_norm(&self, j: usize) -> f64 {
        let (vx, vy) = (self.z[(3, j)], self.z[(4, j)]);
        (vx * vx + vy * vy).sqrt()
    }

    /// x̂_j = z_j - H_j y.
    pub fn estimate(&self, j: usize, y: &Vector4<f64>) -> Vector6<f64> {
        self.z.column(j) - self.design.h_column(j, y[2]) * y[3]
    }

    /// The four output errors `y - C x̂_j` (eq. 11; γ_j is the norm of each).
    pub fn output_errors(&self, y: &Vector4<f64>) -> [Vector4<f64>; 4] {
        // C H_j y = [0, 0, 0, -θ̇] for every j, so C x̂_j = C z_j + [0, 0, 0, θ̇].
        std::array::from_fn(|j| {
            let z = self.z.column(j);
            Vector4::new(y[0] - z[0], y[1] - z[1], y[2] - z[2], -z[5])
        })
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
        let mut bank = ObserverBank::new(d.clone());
        bank.z = Matrix6x4::zeros();
        let dt = 0.02;
        bank.propagate(dt, &tau, &y);
        let (_, gamma) = super::super::discretize::block_diagonal(&d.n, dt);
        for j in 0..4 {
            let m = d.observer(j, y[2], y[3]);
            let want = gamma * (m.g * tau + m.l * y);
            assert!(
                (bank.z.column(j) - want).amax() < 1e-12,
                "observer {}",
                j + 1
            );
        }
    }
}
