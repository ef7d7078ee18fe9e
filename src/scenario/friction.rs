//! Fig. 1 (friction estimation) and Figs. 6-8 (observer 1's residual when friction is ignored,
//! known, or wrong).

use super::plot::{Figure, Panel, Series, Style, Table};
use super::{Context, FRICTIONS, ScenarioError, circle_run, detector, mean_max, samples, trace};
use crate::detector::friction::Eq17;
use crate::detector::{DetectorConfig, FrictionMode};
use crate::sim::evaluate;
use serde_json::{Value, json};

/// The first time after which `estimate` stays within `tol` (relative) of `truth` to the end.
fn settles_within(ts: &[f64], estimate: &[f64], truth: f64, tol: f64) -> Option<f64> {
    let mut since = None;
    for (&t, &e) in ts.iter().zip(estimate) {
        if e.is_finite() && (e - truth).abs() <= tol * truth {
            since.get_or_insert(t);
        } else {
            since = None;
        }
    }
    since
}

pub fn estimate(ctx: &Context) -> Result<Value, ScenarioError> {
    let mut times = Vec::new();
    let mut columns: Vec<(String, Vec<f64>)> = Vec::new();
    let mut eq17_panel = Panel::new("eq. 17 (the paper)", "time (s)", "β̂ (N·s/m)");
    let mut ls_panel = Panel::new(
        "least squares (ugv-fdi, auto mode)",
        "time (s)",
        "β̂ (N·s/m)",
    );
    let mut results = Vec::new();
    for (i, &beta) in FRICTIONS.iter().enumerate() {
        let mut det = detector(FrictionMode::Auto, DetectorConfig::default())?;
        let params = *det.params();
        let mut eq17 = Eq17::new(params.inertia);
        let (mut ts, mut e17, mut ls, mut log) = (vec![], vec![], vec![], vec![]);
        let mut prev_t: Option<f64> = None;
        let out = evaluate::run_with(
            circle_run(ctx, beta, i as u64),
            &mut det,
            |rec, step, det| {
                if step.is_none() {
                    return;
                }
                let s = &rec.sample;
                if let Some(p) = prev_t {
                    let u = params.accel_matrix(s.y[2]) * nalgebra::Vector4::from(s.tau);
                    eq17.update(s.t - p, s.y[3], u[2]);
                }
                prev_t = Some(s.t);
                ts.push(s.t);
                e17.push(eq17.estimate().unwrap_or(f64::NAN));
                ls.push(det.friction_estimate().unwrap_or(f64::NAN));
                log.push(*s);
            },
        );
        let truth = || {
            Series::new(if i == 0 { "true β" } else { "" }, Style::Dashed, 7)
                .with_points(vec![(0.0, beta), (ctx.duration, beta)])
        };
        let line = |v: &[f64]| {
            Series::new(format!("β̂ (β = {beta})"), Style::Line, i)
                .with_points(ts.iter().copied().zip(v.iter().copied()).collect())
        };
        // The true value first, so that an estimate on it stays visible.
        eq17_panel = eq17_panel.series(truth()).series(line(&e17));
        ls_panel = ls_panel.series(truth()).series(line(&ls));
        let last = |v: &[f64]| v.iter().rev().copied().find(|x| x.is_finite());
        let (f17, fls) = (last(&e17), last(&ls));
        let err = |f: Option<f64>| f.map(|f| 100.0 * (f - beta) / beta);
        let replay = ctx.log(&format!("beta-{beta}"), &log, &det)?;
        results.push(json!({
            "friction": beta,
            "eq17": { "final": f17, "error_pct": err(f17),
                      "within_5pct_from": settles_within(&ts, &e17, beta, 0.05) },
            "least_squares": { "final": fls, "error_pct": err(fls),
                      "within_5pct_from": settles_within(&ts, &ls, beta, 0.05),
                      "std_error": det.friction_std_error() },
            "auto_armed_at": out.armed_at,
            "replay": replay,
        }));
        if times.is_empty() {
            times = ts;
        }
        columns.push((format!("eq17_beta_{beta}"), e17));
        columns.push((format!("ls_beta_{beta}"), ls));
    }
    for p in [&mut eq17_panel, &mut ls_panel] {
        p.y_range = Some((0.0, 2.0));
    }
    let fig = Figure::new(
        "Fig. 1: friction coefficient estimation while tracking a circle",
        1,
    )
    .panel_size(900, 380)
    .panel(eq17_panel)
    .panel(ls_panel);
    ctx.figure("fig1-friction-estimate", &fig, &wide_table(&times, columns))?;
    Ok(json!({ "runs": results }))
}

/// A `t` column and one column per run; runs of equal length share the time grid.
fn wide_table(times: &[f64], columns: Vec<(String, Vec<f64>)>) -> Table {
    let mut table =
        Table::new(std::iter::once("t".to_string()).chain(columns.iter().map(|c| c.0.clone())));
    for (k, &t) in times.iter().enumerate() {
        let mut row = vec![t];
        row.extend(
            columns
                .iter()
                .map(|c| c.1.get(k).copied().unwrap_or(f64::NAN)),
        );
        table.push(row);
    }
    table
}

/// Residuals are averaged from here on, past the observers' transient, s.
const SETTLED_FROM: f64 = 10.0;

/// Observer 1's residual on the fault-free circle for each true friction, with the detector's
/// β̄ given by `nominal(β)`. Every run uses the same thresholds, those of the Table 3 design
/// (β̄ = 1.2, 10 % tolerance), so that only the observers differ.
fn residual_study(
    ctx: &Context,
    stem: &str,
    title: &str,
    nominal: fn(f64) -> f64,
) -> Result<Value, ScenarioError> {
    let reference = detector(FrictionMode::Fixed(1.2), DetectorConfig::default())?;
    let shared = reference.static_thresholds();
    let config = DetectorConfig {
        thresholds: Some(shared),
        ..DetectorConfig::default()
    };
    let mut panel = Panel::new("", "time (s)", "residual r1 (m)");
    let mut times = Vec::new();
    let mut columns = Vec::new();
    let mut results = Vec::new();
    for (i, &beta) in FRICTIONS.iter().enumerate() {
        let beta_bar = nominal(beta);
        let mut det = detector(FrictionMode::Fixed(beta_bar), config)?;
        let (points, out) = trace(circle_run(ctx, beta, i as u64), &mut det);
        let (mean, max) = mean_max(&points, SETTLED_FROM, |p| p.residuals[0]);
        let ts: Vec<f64> = points.iter().map(|p| p.sample.t).collect();
        let r1: Vec<f64> = points.iter().map(|p| p.residuals[0]).collect();
        panel = panel.series(
            Series::new(format!("β = {beta}, β̄ = {beta_bar}"), Style::Line, i)
                .with_points(ts.iter().copied().zip(r1.iter().copied()).collect()),
        );
        let replay = ctx.log(&format!("beta-{beta}"), &samples(&points), &det)?;
        results.push(json!({
            "friction": beta,
            "friction_nominal": beta_bar,
            "mismatch": beta_bar - beta,
            "residual_mean": mean,
            "residual_max": max,
            "averaged_from": SETTLED_FROM,
            "armed_at": out.armed_at,
            "alarms_raised": out.raised().count(),
            "replay": replay,
        }));
        if times.is_empty() {
            times = ts;
        }
        columns.push((format!("r1_beta_{beta}"), r1));
    }
    panel = panel.series(
        Series::new("threshold δ1", Style::Dashed, 7)
            .with_points(vec![(0.0, shared[0]), (ctx.duration, shared[0])]),
    );
    columns.push(("delta1".to_string(), vec![shared[0]; times.len()]));
    let fig = Figure::new(title, 1).panel_size(900, 420).panel(panel);
    ctx.figure(stem, &fig, &wide_table(&times, columns))?;
    Ok(json!({ "threshold": shared[0], "runs": results }))
}

pub fn ignored(ctx: &Context) -> Result<Value, ScenarioError> {
    residual_study(
        ctx,
        "fig6-residual-friction-free",
        "Fig. 6: residual of observer 1, friction ignored in the design (β̄ = 0)",
        |_| 0.0,
    )
}

pub fn known(ctx: &Context) -> Result<Value, ScenarioError> {
    residual_study(
        ctx,
        "fig7-residual-friction-known",
        "Fig. 7: residual of observer 1, friction known (β̄ = β)",
        |beta| beta,
    )
}

pub fn mismatched(ctx: &Context) -> Result<Value, ScenarioError> {
    residual_study(
        ctx,
        "fig8-residual-friction-mismatch",
        "Fig. 8: residual of observer 1, friction considered but inaccurate (β̄ = 1.2)",
        |_| 1.2,
    )
}
