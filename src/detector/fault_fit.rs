//! The size of each fault: least squares of the model's rows on the four fault torques.
//!
//! With the friction fit's filtered rows ([`super::friction`]), `F u - s²F q = β φ` holds for
//! the torques the wheels really gave. An additive fault `w` (ẋ = A x + B (τ + w), eq. 1) makes
//! the commanded torques short of that by `B_v(θ) w`, so each row r reads
//!
//! ```text
//! y_r = F u_r - s²F q_r = β φ_r - Σ_k w_k g_kr,     g_k = F[B_v(θ) e_k]
//! ```
//!
//! with the columns of `B_v` (eq. 4): `g_1 = F(ρ2, ρ1, h)`, `g_2 = F(ρ1, -ρ2, -h)`,
//! `g_3 = F(ρ2, ρ1, -h)`, `g_4 = F(ρ1, -ρ2, h)`. [`FaultFit`] keeps the exponentially weighted
//! sums of the outer products of `[φ, -g_1, ..., -g_4, y]`, so that the torques of any set
//! of actuators are fitted jointly, with β held at β̄, by a small solve. It starts afresh at
//! each new fault pattern: the faults are constant from there on.

pub use crate::alarm::Magnitude;
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

/// Forgetting time of the fault fit, s: long enough to average the sensor noise, short
/// enough that a change of the fault is followed.
pub const WINDOW: f64 = 20.0;

/// The error the model's rows leave in a fitted torque besides their scatter and β's, N·m:
/// their filters' correlation and the plant's unmodelled dynamics. On the study's straight
/// lines and figure-eights, where β's error passes on little, the fits are off by up to
/// 0.003 N·m (`onset magnitude`), far more than the rows' scatter says.
const RESOLUTION: f64 = 0.005;

/// Index of the target in the regression vector `[φ, -g_1, -g_2, -g_3, -g_4, y]`.
const Y: usize = 5;
/// Packed upper triangle of a 6×6 symmetric matrix.
const fn at(i: usize, j: usize) -> usize {
    let (i, j) = if i <= j { (i, j) } else { (j, i) };
    i * 6 - i * (i + 1) / 2 + j
}

/// The weighted sums of one fit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FaultFit {
    sums: [f64; 21],
    /// Weighted count of rows.
    n: f64,
}

impl Default for FaultFit {
    fn default() -> Self {
        Self {
            sums: [0.0; 21],
            n: 0.0,
        }
    }
}

impl FaultFit {
    /// Forgets everything (a new fault pattern).
    pub fn restart(&mut self) {
        *self = Self::default();
    }

    /// Adds one sample's three rows `(y_r, φ_r)` with the filtered `(Fρ1, Fρ2)` and the yaw
    /// gain `h`, after decaying the sums by `lambda`.
    #[inline(always)]
    pub fn add(&mut self, lambda: f64, rows: &[(f64, f64); 3], rho: (f64, f64), h: f64) {
        let (r1, r2) = rho;
        let g = [[r2, r1, r2, r1], [r1, -r2, r1, -r2], [h, -h, -h, h]];
        for s in &mut self.sums {
            *s *= lambda;
        }
        self.n = self.n * lambda + 3.0;
        for (r, &(y, phi)) in rows.iter().enumerate() {
            let v = [phi, -g[r][0], -g[r][1], -g[r][2], -g[r][3], y];
            for i in 0..6 {
                for j in i..6 {
                    let k = at(i, j);
                    self.sums[k] = v[i].mul_add(v[j], self.sums[k]);
                }
            }
        }
    }

    /// The torques of `set` (1-based actuators, up to three: any four are dependent, since
    /// τ ∝ (1, 1, -1, -1) moves nothing) fitted jointly with β = `beta`, each with its
    /// standard error; `None` while the rows cannot tell them apart.
    ///
    /// The error has two parts: the rows' scatter, and β's own error `beta_std`, which the fit
    /// holds fixed and so passes on through `∂w/∂β = -G⁻¹ c` (`G` the set's normal matrix, `c`
    /// its columns' products with φ). On a circle the second dominates: φ and the fault's
    /// columns are alike there, and a friction error reads as a torque.
    pub fn magnitudes(
        &self,
        beta: f64,
        beta_std: f64,
        set: &[u8],
    ) -> Option<[Option<Magnitude>; 4]> {
        let m = set.len();
        if m == 0 || m > 3 || self.n < 30.0 {
            return None;
        }
        let s = |i: usize, j: usize| self.sums[at(i, j)];
        let idx: Vec<usize> = set.iter().map(|&a| usize::from(a)).collect();
        let mut g = Matrix3::<f64>::identity();
        let mut b = Vector3::<f64>::zeros();
        let mut c = Vector3::<f64>::zeros();
        for (p, &i) in idx.iter().enumerate() {
            for (q, &j) in idx.iter().enumerate() {
                g[(p, q)] = s(i, j);
            }
            b[p] = s(i, Y) - beta * s(0, i);
            c[p] = s(0, i);
        }
        let inv = g.try_inverse()?;
        let w = inv * b;
        let dw = inv * c;
        let mut rss = s(Y, Y) - 2.0 * beta * s(0, Y) + beta * beta * s(0, 0);
        for p in 0..m {
            rss -= w[p] * b[p];
        }
        let var = rss.max(0.0) / (self.n - m as f64).max(1.0);
        let mut out = [None; 4];
        for (p, &a) in set.iter().enumerate() {
            let scatter = (var * inv[(p, p)]).max(0.0);
            let std = (scatter + (beta_std * dw[p]).powi(2) + RESOLUTION * RESOLUTION).sqrt();
            out[usize::from(a - 1)] = Some(Magnitude { torque: w[p], std });
        }
        w.iter().take(m).all(|x| x.is_finite()).then_some(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_packed_index_covers_the_triangle_once() {
        let mut seen = [false; 21];
        for i in 0..6 {
            for j in i..6 {
                assert!(!seen[at(i, j)]);
                seen[at(i, j)] = true;
                assert_eq!(at(i, j), at(j, i));
            }
        }
        assert!(seen.iter().all(|s| *s));
    }

    /// Rows built exactly from the model with known β and faults on 2 and 3, the heading
    /// turning: the joint fit recovers both torques, signs included, and the single fit of the
    /// wrong actuator does not explain them.
    #[test]
    fn exact_rows_give_the_faults_back() {
        let (beta, h) = (1.3, 30.7);
        let w = [0.0, -0.35, 0.2, 0.0];
        let mut fit = FaultFit::default();
        for k in 0..2000 {
            let theta = 0.003 * k as f64;
            let (s, c) = theta.sin_cos();
            let (r1, r2) = ((c + s) / 0.6, (c - s) / 0.6);
            let phi = [
                0.2 * (0.01 * k as f64).sin(),
                0.1,
                0.5 * (0.02 * k as f64).cos(),
            ];
            let g = [[r2, r1, r2, r1], [r1, -r2, r1, -r2], [h, -h, -h, h]];
            let rows: [(f64, f64); 3] = std::array::from_fn(|r| {
                let fault: f64 = (0..4).map(|a| w[a] * g[r][a]).sum();
                (beta * phi[r] - fault, phi[r])
            });
            fit.add(0.999, &rows, (r1, r2), h);
        }
        let got = fit.magnitudes(beta, 0.0, &[2, 3]).unwrap();
        let (two, three) = (got[1].unwrap(), got[2].unwrap());
        assert!(got[0].is_none() && got[3].is_none());
        assert!((two.torque - w[1]).abs() < 1e-9, "{got:?}");
        assert!((three.torque - w[2]).abs() < 1e-9, "{got:?}");
        assert!((two.std - RESOLUTION).abs() < 1e-9);
        let wrong = fit.magnitudes(beta, 0.0, &[1]).unwrap()[0].unwrap();
        let scatter = (wrong.std.powi(2) - RESOLUTION * RESOLUTION).sqrt();
        assert!(scatter > 1e-4, "{wrong:?}");
        // A β off by `e` moves each torque by e ∂w/∂β, which the error then covers.
        let e = 0.05;
        let off = fit.magnitudes(beta + e, 0.0, &[2, 3]).unwrap()[1].unwrap();
        let told = fit.magnitudes(beta, e, &[2, 3]).unwrap()[1].unwrap();
        let moved = (off.torque - two.torque).abs();
        assert!(moved > 1e-5, "{off:?}");
        assert!(
            ((moved * moved + RESOLUTION * RESOLUTION).sqrt() - told.std).abs() < 1e-6 * told.std,
            "{off:?} {told:?}"
        );
    }
}
