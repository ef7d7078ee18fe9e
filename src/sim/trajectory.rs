//! Reference trajectories for the tracking controller: circle, line and figure-eight, each with a
//! fixed heading or the heading along the path, and an optional fixed formation offset.

use nalgebra::{Vector2, Vector3};
use serde::{Deserialize, Serialize};
use std::f64::consts::FRAC_PI_2;

/// The path of the vehicle's reference point in the world frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "path", rename_all = "kebab-case")]
pub enum Path {
    /// Counter-clockwise circle about the origin, starting at (radius, 0).
    Circle { radius: f64, speed: f64 },
    /// Straight line from the origin at `direction` (rad).
    Line { speed: f64, direction: f64 },
    /// Lemniscate of Gerono `x = A sin ωt, y = (A/2) sin 2ωt`; `speed` is the largest speed
    /// (reached at the crossing).
    FigureEight { size: f64, speed: f64 },
    /// At rest at the origin until `start` s, then along `direction` (rad) at `accel` m/s²
    /// until `top_speed`, then at that speed.
    Accelerate {
        start: f64,
        accel: f64,
        top_speed: f64,
        direction: f64,
    },
}

/// How the reference heading is chosen.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Heading {
    /// θ_d is this constant (rad).
    Fixed(f64),
    /// θ_d is the direction of travel.
    AlongPath,
    /// θ_d holds `from` until `start` s, then the yaw rate ramps up linearly over `ramp` s to
    /// `rate` rad/s and stays there (a robot that turns while it drives).
    SpinUp {
        from: f64,
        start: f64,
        ramp: f64,
        rate: f64,
    },
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Trajectory {
    pub path: Path,
    pub heading: Heading,
    /// Added to the path's position (a member's place in a formation), m.
    #[serde(default)]
    pub offset: [f64; 2],
}

/// Desired pose [x, y, θ] and its first two derivatives.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reference {
    pub pos: Vector3<f64>,
    pub vel: Vector3<f64>,
    pub acc: Vector3<f64>,
}

impl Path {
    /// Position, velocity, acceleration and jerk of the path at `t`.
    fn kinematics(&self, t: f64) -> [Vector2<f64>; 4] {
        match *self {
            Path::Circle { radius: r, speed } => {
                let w = speed / r;
                let (s, c) = (w * t).sin_cos();
                [
                    Vector2::new(r * c, r * s),
                    Vector2::new(-s, c) * (r * w),
                    Vector2::new(-c, -s) * (r * w * w),
                    Vector2::new(s, -c) * (r * w * w * w),
                ]
            }
            Path::Line { speed, direction } => {
                let d = Vector2::new(direction.cos(), direction.sin());
                [
                    d * (speed * t),
                    d * speed,
                    Vector2::zeros(),
                    Vector2::zeros(),
                ]
            }
            Path::Accelerate {
                start,
                accel,
                top_speed,
                direction,
            } => {
                let d = Vector2::new(direction.cos(), direction.sin());
                let t = (t - start).max(0.0);
                let t1 = top_speed / accel;
                let (s, v, a) = if t < t1 {
                    (0.5 * accel * t * t, accel * t, accel)
                } else {
                    (0.5 * accel * t1 * t1 + top_speed * (t - t1), top_speed, 0.0)
                };
                [d * s, d * v, d * a, Vector2::zeros()]
            }
            Path::FigureEight { size: a, speed } => {
                let w = speed / (a * std::f64::consts::SQRT_2);
                let (s1, c1) = (w * t).sin_cos();
                let (s2, c2) = (2.0 * w * t).sin_cos();
                [
                    Vector2::new(a * s1, 0.5 * a * s2),
                    Vector2::new(a * w * c1, a * w * c2),
                    Vector2::new(-a * w * w * s1, -2.0 * a * w * w * s2),
                    Vector2::new(-a * w.powi(3) * c1, -4.0 * a * w.powi(3) * c2),
                ]
            }
        }
    }
}

impl Trajectory {
    pub fn new(path: Path, heading: Heading) -> Self {
        Self {
            path,
            heading,
            offset: [0.0, 0.0],
        }
    }

    /// A circle of `radius` at `speed` with the heading along the path: the turning run the
    /// examples, the load generator and the tests use.
    pub fn turning_circle(radius: f64, speed: f64) -> Self {
        Self::new(Path::Circle { radius, speed }, Heading::AlongPath)
    }

    pub fn with_offset(mut self, offset: [f64; 2]) -> Self {
        self.offset = offset;
        self
    }

    pub fn reference(&self, t: f64) -> Reference {
        let [p, v, a, j] = self.path.kinematics(t);
        let (th, thd, thdd) = match (self.heading, self.path) {
            (Heading::Fixed(h), _) => (h, 0.0, 0.0),
            (
                Heading::SpinUp {
                    from,
                    start,
                    ramp,
                    rate,
                },
                _,
            ) => {
                let s = (t - start).max(0.0);
                let k = rate / ramp.max(1e-9);
                if s < ramp {
                    (from + 0.5 * k * s * s, k * s, if s > 0.0 { k } else { 0.0 })
                } else {
                    (from + 0.5 * rate * ramp + rate * (s - ramp), rate, 0.0)
                }
            }
            (Heading::AlongPath, Path::Circle { radius, speed }) => {
                let w = speed / radius;
                (w * t + FRAC_PI_2, w, 0.0)
            }
            (Heading::AlongPath, _) => {
                // θ = atan2(ẏ, ẋ): θ̇ = c/v², θ̈ = (ċ v² - c (v²)')/v⁴ with c = ẋÿ - ẏẍ.
                let v2 = v.norm_squared().max(1e-12);
                let c = v.x * a.y - v.y * a.x;
                let c_dot = v.x * j.y - v.y * j.x;
                let v2_dot = 2.0 * v.dot(&a);
                (
                    v.y.atan2(v.x),
                    c / v2,
                    (c_dot * v2 - c * v2_dot) / (v2 * v2),
                )
            }
        };
        Reference {
            pos: Vector3::new(p.x + self.offset[0], p.y + self.offset[1], th),
            vel: Vector3::new(v.x, v.y, thd),
            acc: Vector3::new(a.x, a.y, thdd),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check_derivatives(tr: Trajectory) {
        let eps = 1e-5;
        for t in [0.3, 2.0, 7.7] {
            let (a, b, r) = (
                tr.reference(t - eps),
                tr.reference(t + eps),
                tr.reference(t),
            );
            let mut dpos = (b.pos - a.pos) / (2.0 * eps);
            // θ may wrap between the two evaluations.
            dpos.z = crate::dynamics::unwrap_angle(b.pos.z, a.pos.z) - a.pos.z;
            dpos.z /= 2.0 * eps;
            assert!((dpos - r.vel).amax() < 1e-6, "{tr:?} vel at {t}");
            assert!(
                ((b.vel - a.vel) / (2.0 * eps) - r.acc).amax() < 1e-5,
                "{tr:?} acc at {t}"
            );
        }
    }

    #[test]
    fn derivatives_are_consistent() {
        let paths = [
            Path::Circle {
                radius: 2.0,
                speed: 1.0,
            },
            Path::Line {
                speed: 0.8,
                direction: 0.4,
            },
            Path::FigureEight {
                size: 2.0,
                speed: 1.0,
            },
        ];
        for p in paths {
            for h in [Heading::Fixed(0.3), Heading::AlongPath] {
                check_derivatives(Trajectory::new(p, h).with_offset([1.0, -2.0]));
            }
        }
    }

    #[test]
    fn figure_eight_peak_speed() {
        let tr = Trajectory::new(
            Path::FigureEight {
                size: 2.0,
                speed: 1.0,
            },
            Heading::Fixed(0.0),
        );
        let v = tr.reference(0.0).vel;
        assert!((v.xy().norm() - 1.0).abs() < 1e-12);
    }
}
