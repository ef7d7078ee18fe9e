//! Figs. 2-5: one vehicle tracking the circle, without and with an actuator fault.

use super::plot::{Figure, Panel, Series, Style, Table};
use super::{
    Context, FAULT_MAGNITUDE, FAULT_ONSET, Point, ScenarioError, circle_run, detector, mean_max,
    paper_fault, raised, require_onset, samples, trace,
};
use crate::alarm::AlarmKind;
use crate::detector::{DetectorConfig, FrictionMode};
use crate::sim::evaluate::Verdict;
use serde_json::{Value, json};

/// Table 3's friction, known to the detector.
const BETA: f64 = 1.2;

/// The trajectory against its reference (Figs. 2 and 4); with a fault, before and after it.
fn trajectory_figure(title: &str, points: &[Point], split: Option<f64>) -> (Figure, Table) {
    let mut reference = Series::new("reference", Style::Dashed, 7);
    let mut before = Series::new(
        if split.is_some() {
            "UGV before the fault"
        } else {
            "UGV"
        },
        Style::Line,
        0,
    );
    let mut after = Series::new("UGV after the fault", Style::Line, 1);
    let mut table = Table::new(["t", "x_ref", "y_ref", "x", "y"]);
    for p in points {
        let (x, y) = (p.truth[0], p.truth[1]);
        reference.push(p.reference.x, p.reference.y);
        match split {
            Some(onset) if p.sample.t >= onset => after.push(x, y),
            _ => before.push(x, y),
        }
        table.push(vec![p.sample.t, p.reference.x, p.reference.y, x, y]);
    }
    // Join the two halves so the trace is continuous.
    if let (Some(&last), false) = (before.points.last(), after.points.is_empty()) {
        after.points.insert(0, last);
    }
    let mut panel = Panel::new("", "x (m)", "y (m)")
        .series(before)
        .equal_aspect();
    if split.is_some() {
        panel = panel.series(after);
    }
    // On top: where the vehicle tracks perfectly, the dashes lie on its trace.
    panel = panel.series(reference);
    let fig = Figure::new(title, 1).panel_size(900, 700).panel(panel);
    (fig, table)
}

const STATES: [(&str, &str); 6] = [
    ("x", "x (m)"),
    ("y", "y (m)"),
    ("theta", "θ (rad)"),
    ("x_dot", "ẋ (m/s)"),
    ("y_dot", "ẏ (m/s)"),
    ("theta_dot", "θ̇ (rad/s)"),
];

/// Observer 1's six state estimates against the true states (Fig. 3).
fn estimates_figure(points: &[Point]) -> (Figure, Table) {
    let mut columns = vec!["t".to_string()];
    for (name, _) in STATES {
        columns.push(name.to_string());
        columns.push(format!("{name}_hat"));
    }
    let mut table = Table::new(columns);
    let mut fig = Figure::new(
        "Fig. 3: state estimates of observer 1 (designed for actuator 1), circle, no fault",
        2,
    )
    .panel_size(720, 300);
    let mut truth: Vec<Series> = STATES
        .iter()
        .map(|_| Series::new("true", Style::Line, 0))
        .collect();
    let mut est: Vec<Series> = STATES
        .iter()
        .map(|_| Series::new("observer 1", Style::Dashed, 1))
        .collect();
    for p in points {
        let t = p.sample.t;
        let mut row = vec![t];
        for k in 0..6 {
            let e = p.estimate.map_or(f64::NAN, |e| e[k]);
            truth[k].push(t, p.truth[k]);
            est[k].push(t, e);
            row.extend([p.truth[k], e]);
        }
        table.push(row);
    }
    for ((k, tr), es) in truth.into_iter().enumerate().zip(est) {
        let (_, label) = STATES[k];
        // The truth on top: the θ̇ estimate carries the sensor noise and would hide it.
        fig = fig.panel(Panel::new(label, "time (s)", label).series(es).series(tr));
    }
    (fig, table)
}

/// Position tracking error and observer 1's estimation errors after the first 5 s.
fn tracking_summary(points: &[Point]) -> Value {
    let (rms, max) = {
        let err: Vec<f64> = points.iter().map(Point::deviation).collect();
        let rms = (err.iter().map(|e| e * e).sum::<f64>() / err.len().max(1) as f64).sqrt();
        (rms, err.iter().copied().fold(0.0, f64::max))
    };
    let estimation: Vec<Value> = (0..6)
        .map(|k| {
            let (mean, max) = mean_max(points, 5.0, |p| {
                p.estimate.map_or(0.0, |e| (e[k] - p.truth[k]).abs())
            });
            json!({ "state": STATES[k].0, "mean_abs_error": mean, "max_abs_error": max })
        })
        .collect();
    json!({
        "tracking_rms_error_m": rms,
        "tracking_max_error_m": max,
        "observer1_estimation_after_5s": estimation,
    })
}

pub fn healthy(ctx: &Context) -> Result<Value, ScenarioError> {
    let mut det = detector(FrictionMode::Fixed(BETA), DetectorConfig::default())?;
    let (points, out) = trace(circle_run(ctx, BETA, 0), &mut det);
    let (fig, table) = trajectory_figure("Fig. 2: circle tracking, no fault", &points, None);
    ctx.figure("fig2-trajectory", &fig, &table)?;
    let (fig, table) = estimates_figure(&points);
    ctx.figure("fig3-estimates", &fig, &table)?;
    let replay = ctx.log("circle", &samples(&points), &det)?;
    Ok(json!({
        "friction": BETA,
        "friction_nominal": BETA,
        "armed_at": out.armed_at,
        "tracking": tracking_summary(&points),
        "alarms_raised": raised(&out),
        "max_residuals_while_armed": out.max_healthy_residuals,
        "thresholds": det.thresholds(),
        "replay": replay,
    }))
}

/// Per-actuator 0/1 fault flags (Figs. 5, 10, 11); the unisolated flag only if it ever rose.
pub(super) fn flags_figure(title: &str, points: &[Point]) -> (Figure, Table) {
    let mut table = Table::new([
        "t",
        "fault_1",
        "fault_2",
        "fault_3",
        "fault_4",
        "unisolated",
    ]);
    // Each panel is one actuator's flag: the caption says which, no legend needed.
    let mut series: Vec<Series> = (0..5)
        .map(|j| Series::new("", Style::Step, if j == 0 { 7 } else { j - 1 }))
        .collect();
    for p in points {
        let t = p.sample.t;
        let f: [f64; 5] = std::array::from_fn(|j| p.flag(j as u8));
        for (s, v) in series.iter_mut().zip(f) {
            s.push(t, v);
        }
        table.push(vec![t, f[1], f[2], f[3], f[4], f[0]]);
    }
    let unisolated = series.remove(0);
    let mut fig = Figure::new(title, 1).panel_size(900, 170);
    for (j, s) in series.into_iter().enumerate() {
        fig = fig.panel(
            Panel::new(
                format!("actuator {}", j + 1),
                "time (s)",
                "fault flag (0/1)",
            )
            .series(s)
            .y_range(-0.1, 1.15),
        );
    }
    if unisolated.points.iter().any(|p| p.1 > 0.0) {
        fig = fig.panel(
            Panel::new("unisolated", "time (s)", "fault flag (0/1)")
                .series(unisolated)
                .y_range(-0.1, 1.15),
        );
    }
    (fig, table)
}

/// The four residuals against their thresholds, with the fault onset marked.
fn residuals_figure(title: &str, points: &[Point], onset: f64) -> (Figure, Table) {
    let mut table = Table::new(["t", "r1", "r2", "r3", "r4", "d1", "d2", "d3", "d4"]);
    let mut fig = Figure::new(title, 2).panel_size(760, 300);
    let mut r: Vec<Series> = (0..4)
        .map(|j| Series::new(format!("r{} (observer {})", j + 1, j + 1), Style::Line, j))
        .collect();
    let mut d: Vec<Series> = (0..4)
        .map(|j| Series::new(format!("δ{}", j + 1), Style::Dashed, 7))
        .collect();
    for p in points {
        let t = p.sample.t;
        for j in 0..4 {
            r[j].push(t, p.residuals[j]);
            d[j].push(t, p.thresholds[j]);
        }
        let mut row = vec![t];
        row.extend(p.residuals);
        row.extend(p.thresholds);
        table.push(row);
    }
    for (j, (r, d)) in r.into_iter().zip(d).enumerate() {
        let top = r.points.iter().map(|p| p.1).fold(0.0, f64::max);
        let marker = Series::new("fault onset", Style::Dashed, 4)
            .with_points(vec![(onset, 0.0), (onset, top)]);
        fig = fig.panel(
            Panel::new(format!("observer {}", j + 1), "time (s)", "residual (m)")
                .series(r)
                .series(d)
                .series(marker),
        );
    }
    (fig, table)
}

pub fn faulty(ctx: &Context) -> Result<Value, ScenarioError> {
    require_onset(ctx)?;
    const ACTUATOR: u8 = 3;
    let mut det = detector(FrictionMode::Fixed(BETA), DetectorConfig::default())?;
    let mut cfg = circle_run(ctx, BETA, 0);
    cfg.faults.push(paper_fault(ACTUATOR));
    let (points, out) = trace(cfg, &mut det);

    let (fig, table) = trajectory_figure(
        "Fig. 4: circle tracking, actuator 3 fails at 50 s",
        &points,
        Some(FAULT_ONSET),
    );
    ctx.figure("fig4-trajectory", &fig, &table)?;
    let (fig, table) = flags_figure(
        "Fig. 5: fault isolation on the circle (1 = fault, 0 = normal); actuator 3 fails at 50 s",
        &points,
    );
    ctx.figure("fig5-fault-flags", &fig, &table)?;
    let (fig, table) = residuals_figure(
        "Residuals and thresholds, actuator 3 fails at 50 s",
        &points,
        FAULT_ONSET,
    );
    ctx.figure("residuals", &fig, &table)?;

    let first_after = out.raised().find(|e| e.t >= FAULT_ONSET);
    let isolated = match first_after.map(|e| e.kind) {
        Some(AlarmKind::Actuator(j)) => Some(j),
        _ => None,
    };
    let verdict = match out.verdict(Some((ACTUATOR, FAULT_ONSET)), 2.0) {
        Verdict::Isolated { .. } => "isolated",
        Verdict::FalseAlarm { .. } => "false_alarm",
        Verdict::Missed => "missed",
        Verdict::Quiet => "quiet",
    };
    let replay = ctx.log("circle-fault", &samples(&points), &det)?;
    Ok(json!({
        "fault": { "actuator": ACTUATOR, "onset": FAULT_ONSET, "magnitude_nm": FAULT_MAGNITUDE, "profile": "bias" },
        "friction": BETA,
        "armed_at": out.armed_at,
        "detection_time": first_after.map(|e| e.t),
        "detection_delay": first_after.map(|e| e.t - FAULT_ONSET),
        "isolated_actuator": isolated,
        "alarms_before_onset": out.raised().filter(|e| e.t < FAULT_ONSET).count(),
        "verdict_within_2s": verdict,
        "alarms_raised": raised(&out),
        "max_residuals_before_onset": out.max_healthy_residuals,
        "thresholds": det.thresholds(),
        "tracking": tracking_summary(&points),
        "replay": replay,
    }))
}
