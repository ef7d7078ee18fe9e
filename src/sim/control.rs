//! Tracking controller (paper Appendix A): computed torque through the right pseudo-inverse of
//! the input matrix, with PID on x, y and θ.
//!
//! ```text
//! ε = q_d - q,   ξ = q̈_d + K_P ε + K_I ∫ε + K_D ε̇            (K diagonal; the paper's stray h
//!                                                               in row 3 is a typo)
//! τ = B_v(θ)⁺ (ξ + diag(β̄/m, β̄/m, β̄/I) q̇),   B_v⁺ = B_vᵀ (B_v B_vᵀ)⁻¹
//! ```
//!
//! B_v is rows 4-6 of B(θ). The paper factors B_v⁺ into a rotation and a constant matrix; the
//! pseudo-inverse is the same thing without the factoring. With β̄ = β the closed loop is
//! `ε⃛ + K_D ε̈ + K_P ε̇ + K_I ε = 0` on each axis.

use crate::dynamics::{VehicleParams, unwrap_angle};
use crate::sim::trajectory::Reference;
use nalgebra::{Vector3, Vector4, Vector6};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Gains {
    pub kp: [f64; 3],
    pub ki: [f64; 3],
    pub kd: [f64; 3],
}

impl Default for Gains {
    /// The paper's Table 3 (K_D,3 = 4.18; the extracted text reads "418").
    fn default() -> Self {
        Self {
            kp: [6.2, 8.4, 25.0],
            ki: [0.4, 0.6, 0.2],
            kd: [8.0, 7.0, 4.18],
        }
    }
}

#[derive(Debug, Clone)]
pub struct Controller {
    params: VehicleParams,
    gains: Gains,
    integral: Vector3<f64>,
}

impl Controller {
    /// `params.friction` is the controller's own β̄.
    pub fn new(params: VehicleParams, gains: Gains) -> Self {
        Self {
            params,
            gains,
            integral: Vector3::zeros(),
        }
    }

    /// Torques for the state `x` against the reference `r`; `dt` is the time since the previous
    /// call (for the integral term).
    pub fn torque(&mut self, x: &Vector6<f64>, r: &Reference, dt: f64) -> Vector4<f64> {
        let q = Vector3::new(x[0], x[1], x[2]);
        let q_dot = Vector3::new(x[3], x[4], x[5]);
        let mut e = r.pos - q;
        e.z = unwrap_angle(r.pos.z, q.z) - q.z;
        self.integral += e * dt;
        let e_dot = r.vel - q_dot;
        let g = &self.gains;
        let xi = r.acc
            + Vector3::from(g.kp).component_mul(&e)
            + Vector3::from(g.ki).component_mul(&self.integral)
            + Vector3::from(g.kd).component_mul(&e_dot);
        let p = &self.params;
        let comp = Vector3::new(
            p.friction / p.mass * q_dot.x,
            p.friction / p.mass * q_dot.y,
            p.friction / p.inertia * q_dot.z,
        );
        let bv = p.accel_matrix(x[2]);
        let gram = bv * bv.transpose();
        // B_v B_vᵀ = diag(2/(2mR)², 2/(2mR)², 4h²) for every θ: always invertible.
        let inv = gram
            .try_inverse()
            .unwrap_or_else(nalgebra::Matrix3::identity);
        bv.transpose() * (inv * (xi + comp))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::trajectory::{Heading, Path, Trajectory};

    #[test]
    fn computed_torque_produces_the_desired_acceleration() {
        let p = VehicleParams::default();
        let mut c = Controller::new(p, Gains::default());
        let x = Vector6::new(0.1, -0.2, 0.7, 0.3, 0.4, -0.2);
        let r = Reference {
            pos: Vector3::new(0.1, -0.2, 0.7),
            vel: Vector3::new(0.3, 0.4, -0.2),
            acc: Vector3::new(0.5, -1.0, 2.0),
        };
        let tau = c.torque(&x, &r, 0.01);
        let xdot = p.derivative(&x, &tau);
        assert!((xdot.fixed_rows::<3>(3) - r.acc).amax() < 1e-10);
    }

    #[test]
    fn tracks_a_circle() {
        let p = VehicleParams::default();
        let tr = Trajectory::new(
            Path::Circle {
                radius: 2.0,
                speed: 1.0,
            },
            Heading::AlongPath,
        );
        let mut c = Controller::new(p, Gains::default());
        let r0 = tr.reference(0.0);
        let mut x = Vector6::new(r0.pos.x, r0.pos.y, r0.pos.z, r0.vel.x, r0.vel.y, r0.vel.z);
        let dt = 0.01;
        for k in 0..3000 {
            let r = tr.reference(k as f64 * dt);
            let tau = c.torque(&x, &r, dt);
            x = p.rk4_step(&x, &tau, dt);
        }
        let r = tr.reference(30.0);
        assert!((x[0] - r.pos.x).abs() < 0.01 && (x[1] - r.pos.y).abs() < 0.01);
    }
}
