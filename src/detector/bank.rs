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
use nalgebra::{Matrix6x4, Vector4, Vector6};

#[derive(Debug, Clone)]
pub struct ObserverBank {
    design: Design,
    disc: Discretizer,
    z: Matrix6x4<f64>,
}

impl ObserverBank {
    pub fn new(design: Design) -> Self {
        let disc = Discretizer::new(&design);
        Self {
            design,
            disc,
            z: Matrix6x4::zeros(),
        }
    }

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
    /// values, and the varying matrices evaluated at (θ, θ̇) = (y₃, y₄).
    pub fn propagate(&mut self, dt: f64, tau: &Vector4<f64>, y: &Vector4<f64>) {
        let d = &self.design;
        let (theta, theta_dot) = (y[2], y[3]);
        let b_tau = d.params.input_matrix(theta) * tau;
        let mut u = Matrix6x4::zeros();
        for j in 0..4 {
            let hc = d.h_column(j, theta);
            let [v0, v1] = d.varying_entries(j, theta, theta_dot);
            let k_y = Vector6::new(
                d.l1 * y[0],
                d.l1 * y[1],
                -d.poles.heading * y[2] + y[3],
                d.l2 * y[0] + v0 * y[3],
                d.l2 * y[1] + v1 * y[3],
                -d.poles.yaw_rate * y[3],
            );
            let col = b_tau + hc * b_tau[5] + k_y - d.n * hc * y[3];
            u.set_column(j, &col);
        }
        let (phi, gamma) = self.disc.get(dt);
        self.z = phi * self.z + gamma * u;
    }

    /// x̂_j = z_j - H_j y.
    pub fn estimate(&self, j: usize, y: &Vector4<f64>) -> Vector6<f64> {
        self.z.column(j) - self.design.h_column(j, y[2]) * y[3]
    }

    /// The four output errors `y - C x̂_j` (eq. 11; γ_j is the norm of each).
    pub fn output_errors(&self, y: &Vector4<f64>) -> [Vector4<f64>; 4] {
        std::array::from_fn(|j| {
            let x = self.estimate(j, y);
            y - Vector4::new(x[0], x[1], x[2], x[5])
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
