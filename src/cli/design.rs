//! `design`: the observer matrices at one operating point, and the polytope check.

use super::{CliError, read_json};
use crate::detector::design::max_real_eigenvalue;
use crate::detector::{Design, ObserverPoles, Polytope};
use crate::dynamics::VehicleParams;
use clap::Args;
use nalgebra::{Dim, Matrix, RawStorage};
use serde_json::{Value, json};
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct DesignArgs {
    /// JSON file with vehicle parameters (missing fields take the paper's values).
    #[arg(long)]
    pub params: Option<PathBuf>,
    /// Nominal friction β̄ (defaults to params.friction).
    #[arg(long)]
    pub friction: Option<f64>,
    /// Yaw angle θ, rad.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub theta: f64,
    /// Yaw rate θ̇, rad/s.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub theta_dot: f64,
    /// θ̇_max of the polytope (Assumption 2).
    #[arg(long, default_value_t = 3.0)]
    pub theta_dot_max: f64,
    /// β_max of the polytope (Assumption 3).
    #[arg(long, default_value_t = 2.0)]
    pub beta_max: f64,
    /// JSON file with observer poles `{"position": [p1, p2], "heading": p, "yaw_rate": p}`.
    #[arg(long)]
    pub poles: Option<PathBuf>,
}

/// A matrix as a list of rows.
fn rows<R: Dim, C: Dim, S: RawStorage<f64, R, C>>(m: &Matrix<f64, R, C, S>) -> Value {
    let v: Vec<Vec<f64>> = (0..m.nrows())
        .map(|r| (0..m.ncols()).map(|c| m[(r, c)]).collect())
        .collect();
    json!(v)
}

pub fn design(a: &DesignArgs) -> Result<(), CliError> {
    let mut params: VehicleParams = match &a.params {
        Some(p) => read_json(p)?,
        None => VehicleParams::default(),
    };
    if let Some(b) = a.friction {
        params.friction = b;
    }
    params.validate()?;
    let poles: ObserverPoles = match &a.poles {
        Some(p) => read_json(p)?,
        None => ObserverPoles::default(),
    };
    poles.validate()?;
    if !(a.theta.is_finite() && a.theta_dot.is_finite()) {
        return Err(CliError::Usage(
            "--theta and --theta-dot must be finite".into(),
        ));
    }
    let d = Design::new(params, params.friction, poles);
    let observers: Vec<Value> = (0..4)
        .map(|j| {
            let m = d.observer(j, a.theta, a.theta_dot);
            json!({
                "actuator": j + 1,
                "H": rows(&m.h), "P": rows(&m.p), "P_dot": rows(&m.p_dot), "G": rows(&m.g),
                "Atilde": rows(&m.a_tilde), "K": rows(&m.k), "N": rows(&m.n), "L": rows(&m.l),
            })
        })
        .collect();
    let poly = Polytope::new(&params, a.theta_dot_max, a.beta_max);
    let vertices: Vec<Value> = poly
        .vertices()
        .iter()
        .zip(poly.vertex_stability(&d))
        .map(|((s1, s2), (n, re))| json!({"s1": s1, "s2": s2, "N": rows(&n), "max_real_eigenvalue": re, "hurwitz": re < 0.0}))
        .collect();
    let stable = poly.vertex_stability(&d).iter().all(|(_, re)| *re < 0.0);
    let out = json!({
        "params": params,
        "h": params.h(),
        "beta_bar": d.beta_bar,
        "poles": poles,
        "theta": a.theta,
        "theta_dot": a.theta_dot,
        "B": rows(&params.input_matrix(a.theta)),
        "Abar": rows(&d.a_bar()),
        "N": rows(&d.n()),
        "N_max_real_eigenvalue": max_real_eigenvalue(&d.n()),
        "observers": observers,
        "polytope": {
            "theta_dot_max": a.theta_dot_max, "beta_max": a.beta_max, "s_max": poly.s_max,
            "vertices": vertices, "all_hurwitz": stable,
        },
    });
    println!(
        "{}",
        serde_json::to_string_pretty(&out).map_err(std::io::Error::from)?
    );
    if stable {
        eprintln!(
            "N is Hurwitz at every vertex of the polytope (max Re λ = {:.3})",
            max_real_eigenvalue(&d.n())
        );
        Ok(())
    } else {
        Err(CliError::NotHurwitz)
    }
}
