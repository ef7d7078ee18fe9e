//! Figs. 9-11: the five-UGV triangle formation with two faulty vehicles.

use super::circle::flags_figure;
use super::plot::{Figure, Panel, Series, Style, Table};
use super::{Context, FAULT_ONSET, Point, ScenarioError, raised, require_onset, samples, trace};
use crate::detector::{Detector, DetectorConfig};
use crate::dynamics::VehicleParams;
use crate::sim::formation::paper_swarm;
use serde_json::{Value, json};

/// The formation is marked at multiples of this, s.
const SNAPSHOT_EVERY: f64 = 20.0;

/// The formation every [`SNAPSHOT_EVERY`] s: each vehicle's position then, and their outline.
fn formation_outlines(mut paths: Panel, traces: &[(String, Vec<Point>)], duration: f64) -> Panel {
    let mut at = 0.0;
    while at <= duration + 1e-9 {
        let positions: Vec<(f64, f64)> = traces
            .iter()
            .filter_map(|(_, pts)| {
                pts.iter()
                    .min_by(|a, b| (a.sample.t - at).abs().total_cmp(&(b.sample.t - at).abs()))
                    .map(|p| (p.truth[0], p.truth[1]))
            })
            .collect();
        let mut outline = convex_hull(&positions);
        outline.extend(outline.first().copied());
        let label = if at == 0.0 {
            format!("formation every {SNAPSHOT_EVERY} s")
        } else {
            String::new()
        };
        paths = paths
            .series(Series::new(label, Style::Line, 7).with_points(outline))
            .series(Series::new("", Style::Points, 7).with_points(positions));
        at += SNAPSHOT_EVERY;
    }
    paths
}

pub fn run(ctx: &Context) -> Result<Value, ScenarioError> {
    require_onset(ctx)?;
    let members = paper_swarm(ctx.duration, ctx.seed);
    let mut paths = Panel::new("formation", "x (m)", "y (m)").equal_aspect();
    let mut deviation = Panel::new(
        "distance from formation slot",
        "time (s)",
        "|p - p_ref| (m)",
    );
    let mut table = Table::new(["t", "vehicle", "x_ref", "y_ref", "x", "y", "deviation"]);
    let mut vehicles = Vec::new();
    let mut traces: Vec<(String, Vec<Point>)> = Vec::new();
    for (i, m) in members.into_iter().enumerate() {
        // What `simulate` registers for each vehicle: its true friction as β̄.
        let params = VehicleParams {
            friction: m.sim.plant.friction,
            ..VehicleParams::default()
        };
        let injected: Vec<Value> = m
            .sim
            .faults
            .iter()
            .map(|f| json!({ "actuator": f.actuator, "onset": f.onset }))
            .collect();
        let mut det = Detector::new(params, DetectorConfig::default())?;
        let (points, out) = trace(m.sim, &mut det);
        let mut path = Series::new(m.name.to_uppercase(), Style::Line, i);
        let mut slot = Series::new("", Style::Dashed, 7);
        let mut dev = Series::new(m.name.to_uppercase(), Style::Line, i);
        let (mut max_dev_before, mut final_dev) = (0.0f64, None);
        for p in &points {
            let d = p.deviation();
            if p.sample.t < FAULT_ONSET {
                max_dev_before = max_dev_before.max(d);
            }
            final_dev = Some(d);
            path.push(p.truth[0], p.truth[1]);
            slot.push(p.reference.x, p.reference.y);
            dev.push(p.sample.t, d);
            table.push(vec![
                p.sample.t,
                (i + 1) as f64,
                p.reference.x,
                p.reference.y,
                p.truth[0],
                p.truth[1],
                d,
            ]);
        }
        if i == 0 {
            slot.label = "formation slots".into();
        }
        paths = paths.series(slot).series(path);
        deviation = deviation.series(dev);
        let replay = ctx.log(&m.name, &samples(&points), &det)?;
        vehicles.push(json!({
            "vehicle": m.name,
            "injected_faults": injected,
            "alarms_raised": raised(&out),
            "armed_at": out.armed_at,
            "max_deviation_before_onset_m": max_dev_before,
            "final_deviation_m": final_dev,
            "replay": replay,
        }));
        traces.push((m.name, points));
    }
    paths = formation_outlines(paths, &traces, ctx.duration);
    let fig = Figure::new(
        "Fig. 9: five UGVs in a triangle formation; UGV2 and UGV5 have actuator faults from 50 s",
        2,
    )
    .panel_size(820, 640)
    .panel(paths)
    .panel(deviation);
    ctx.figure("fig9-formation", &fig, &table)?;
    for (fig_no, name) in [(10, "ugv2"), (11, "ugv5")] {
        let (_, points) = traces
            .iter()
            .find(|(n, _)| n == name)
            .expect("the paper swarm has five vehicles");
        let (fig, table) = flags_figure(
            &format!(
                "Fig. {fig_no}: fault isolation of {} (1 = fault, 0 = normal)",
                name.to_uppercase()
            ),
            points,
        );
        ctx.figure(&format!("fig{fig_no}-{name}-fault-flags"), &fig, &table)?;
    }
    Ok(json!({ "fault_onset": FAULT_ONSET, "vehicles": vehicles }))
}

/// The convex hull, counter-clockwise (Andrew's monotone chain): a formation's outline.
fn convex_hull(points: &[(f64, f64)]) -> Vec<(f64, f64)> {
    let mut p = points.to_vec();
    p.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
    p.dedup();
    if p.len() < 3 {
        return p;
    }
    let cross = |o: (f64, f64), a: (f64, f64), b: (f64, f64)| {
        (a.0 - o.0) * (b.1 - o.1) - (a.1 - o.1) * (b.0 - o.0)
    };
    let mut hull: Vec<(f64, f64)> = Vec::with_capacity(2 * p.len());
    for pass in [p.clone(), p.into_iter().rev().collect()] {
        let start = hull.len();
        for q in pass {
            while hull.len() >= start + 2
                && cross(hull[hull.len() - 2], hull[hull.len() - 1], q) <= 0.0
            {
                hull.pop();
            }
            hull.push(q);
        }
        hull.pop();
    }
    hull
}

#[cfg(test)]
mod tests {
    use super::convex_hull;

    #[test]
    fn hull_of_a_triangle_formation_drops_the_inner_point() {
        let pts = [
            (0.0, 0.0),
            (-1.0, -0.5),
            (-1.0, 0.5),
            (-2.0, 0.0),
            (-2.0, -1.0),
            (-2.0, 1.0),
        ];
        let h = convex_hull(&pts);
        assert_eq!(h.len(), 3, "{h:?}");
        for corner in [(0.0, 0.0), (-2.0, -1.0), (-2.0, 1.0)] {
            assert!(h.contains(&corner));
        }
    }
}
