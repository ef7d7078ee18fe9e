//! The friction-mismatch study the paper summarises in section 5 ("quantified by simulating the
//! system for many cases"): Monte Carlo over the true friction, the trajectory, the faulty
//! actuator (or none), the fault magnitude and the noise seed. Each simulated run goes through
//! eleven detectors at once: β̄ = 0 (friction ignored, the prior work), β̄ = r·β for each ratio r,
//! and `auto`. The fixed detectors share one set of thresholds, the default model's for the true
//! β with its 10 % tolerance, so that they differ only in the β̄ of their observers.

use super::plot::{Figure, Panel, Series, Style, Table};
use super::{Context, ScenarioError};
use crate::detector::{Detector, DetectorConfig, FrictionMode};
use crate::dynamics::{ActuatorFault, VehicleParams};
use crate::parameters::InvalidParameter;
use crate::sim::SimConfig;
use crate::sim::evaluate::{self, Outcome, Verdict};
use crate::sim::trajectory::{Heading, Path, Trajectory};
use rayon::prelude::*;
use serde_json::{Value, json};
use std::time::Instant;

/// β̄/β of the fixed-friction detectors.
const RATIOS: [f64; 9] = [0.25, 0.5, 0.75, 0.9, 1.0, 1.1, 1.25, 1.5, 2.0];
const FRICTIONS: [f64; 3] = [0.6, 1.2, 1.8];
const MAGNITUDES: [f64; 2] = [0.2, 0.5];
/// No fault, or a bias on one actuator.
const FAULTS: [Option<u8>; 5] = [None, Some(1), Some(2), Some(3), Some(4)];
const DEFAULT_REPLICATES: usize = 12;
/// A fault counts as isolated only this soon after its onset, s.
const WITHIN: f64 = 2.0;

fn trajectories() -> [(&'static str, Trajectory); 3] {
    [
        (
            "circle r=2 m, heading along path",
            Trajectory::turning_circle(2.0, 1.0),
        ),
        (
            "figure-eight 2 m, heading fixed",
            Trajectory::new(
                Path::FigureEight {
                    size: 2.0,
                    speed: 1.0,
                },
                Heading::Fixed(0.3),
            ),
        ),
        (
            "line, heading along path",
            Trajectory::new(
                Path::Line {
                    speed: 1.0,
                    direction: 0.5,
                },
                Heading::AlongPath,
            ),
        ),
    ]
}

#[derive(Debug, Clone, Copy)]
struct Case {
    index: usize,
    friction: f64,
    trajectory: usize,
    fault: Option<u8>,
    magnitude: f64,
    replicate: usize,
    seed: u64,
}

/// Which detector: β̄ = 0, β̄ = r·β, or auto.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Kind {
    FrictionFree,
    Fixed(f64),
    Auto,
}

impl Kind {
    fn all() -> Vec<Kind> {
        let mut v = vec![Kind::FrictionFree];
        v.extend(RATIOS.map(Kind::Fixed));
        v.push(Kind::Auto);
        v
    }

    fn name(self) -> &'static str {
        match self {
            Kind::FrictionFree => "friction-free",
            Kind::Fixed(_) => "fixed",
            Kind::Auto => "auto",
        }
    }

    /// β̄/β; NaN for auto, whose β̄ is its own estimate.
    fn ratio(self) -> f64 {
        match self {
            Kind::FrictionFree => 0.0,
            Kind::Fixed(r) => r,
            Kind::Auto => f64::NAN,
        }
    }
}

/// What one detector made of one run.
#[derive(Debug, Clone, Copy)]
struct Verdicts {
    correct: bool,
    isolated: bool,
    false_alarm: bool,
    detected: bool,
    delay: Option<f64>,
    armed_at: Option<f64>,
    friction_error: Option<f64>,
}

/// `friction_error` only for auto: every detector estimates β, only auto uses the estimate.
fn judge(out: &Outcome, kind: Kind, case: &Case, onset: f64) -> Verdicts {
    let fault = case.fault.map(|j| (j, onset));
    let verdict = out.verdict(fault, WITHIN);
    let delay = match verdict {
        Verdict::Isolated { delay } => Some(delay),
        _ => None,
    };
    let before = if fault.is_some() {
        onset
    } else {
        f64::INFINITY
    };
    Verdicts {
        correct: verdict.is_correct(),
        isolated: delay.is_some(),
        false_alarm: out.raised().any(|e| e.t < before),
        detected: fault.is_some() && out.raised().any(|e| e.t >= onset && e.t <= onset + WITHIN),
        delay,
        armed_at: out.armed_at,
        friction_error: out
            .friction_estimate
            .filter(|_| kind == Kind::Auto)
            .map(|b| (b - case.friction).abs() / case.friction),
    }
}

fn detectors(case: &Case) -> Result<Vec<Detector>, InvalidParameter> {
    let params = VehicleParams::default();
    let known = Detector::with_friction(
        params,
        DetectorConfig::default(),
        FrictionMode::Fixed(case.friction),
    )?;
    let shared = DetectorConfig {
        thresholds: Some(known.static_thresholds()),
        ..DetectorConfig::default()
    };
    Kind::all()
        .into_iter()
        .map(|k| match k {
            Kind::FrictionFree => Detector::with_friction(params, shared, FrictionMode::Fixed(0.0)),
            Kind::Fixed(r) => {
                Detector::with_friction(params, shared, FrictionMode::Fixed(r * case.friction))
            }
            Kind::Auto => {
                Detector::with_friction(params, DetectorConfig::default(), FrictionMode::Auto)
            }
        })
        .collect()
}

fn sim_config(case: &Case, duration: f64, onset: f64) -> SimConfig {
    let mut cfg = SimConfig::new(trajectories()[case.trajectory].1);
    cfg.plant.friction = case.friction;
    cfg.duration = duration;
    cfg.seed = case.seed;
    if let Some(j) = case.fault {
        cfg.faults
            .push(ActuatorFault::bias(j, onset, case.magnitude));
    }
    cfg
}

fn cases(replicates: usize, seed: u64) -> Vec<Case> {
    let mut out = Vec::new();
    for replicate in 0..replicates {
        for &friction in &FRICTIONS {
            for trajectory in 0..trajectories().len() {
                for &fault in &FAULTS {
                    for &magnitude in &MAGNITUDES {
                        let index = out.len();
                        out.push(Case {
                            index,
                            friction,
                            trajectory,
                            fault,
                            magnitude,
                            replicate,
                            seed: seed.wrapping_mul(1_000_003).wrapping_add(index as u64),
                        });
                    }
                }
            }
        }
    }
    out
}

#[derive(Debug, Clone, serde::Serialize)]
struct ByMagnitude {
    magnitude: f64,
    isolation_rate: f64,
}

/// Figures of merit of one detector over a set of runs.
#[derive(Debug, Clone, serde::Serialize)]
struct Merit {
    detector: &'static str,
    ratio: Option<f64>,
    runs: usize,
    faulted: usize,
    accuracy: f64,
    isolation_rate: f64,
    isolation_rate_by_magnitude: Vec<ByMagnitude>,
    detection_rate: f64,
    false_alarm_rate: f64,
    mean_delay: Option<f64>,
    p90_delay: Option<f64>,
    mean_friction_error_pct: Option<f64>,
}

fn merit(kind: Kind, rows: &[(&Case, Verdicts)]) -> Merit {
    let frac = |n: usize, d: usize| {
        if d == 0 {
            f64::NAN
        } else {
            n as f64 / d as f64
        }
    };
    let faulted: Vec<_> = rows.iter().filter(|(c, _)| c.fault.is_some()).collect();
    let mut delays: Vec<f64> = rows.iter().filter_map(|(_, v)| v.delay).collect();
    delays.sort_by(f64::total_cmp);
    let by_magnitude = MAGNITUDES
        .iter()
        .map(|&m| {
            let of: Vec<_> = faulted.iter().filter(|(c, _)| c.magnitude == m).collect();
            ByMagnitude {
                magnitude: m,
                isolation_rate: frac(of.iter().filter(|(_, v)| v.isolated).count(), of.len()),
            }
        })
        .collect();
    let errors: Vec<f64> = rows.iter().filter_map(|(_, v)| v.friction_error).collect();
    Merit {
        detector: kind.name(),
        ratio: Some(kind.ratio()).filter(|r| r.is_finite()),
        runs: rows.len(),
        faulted: faulted.len(),
        accuracy: frac(rows.iter().filter(|(_, v)| v.correct).count(), rows.len()),
        isolation_rate: frac(
            faulted.iter().filter(|(_, v)| v.isolated).count(),
            faulted.len(),
        ),
        isolation_rate_by_magnitude: by_magnitude,
        detection_rate: frac(
            faulted.iter().filter(|(_, v)| v.detected).count(),
            faulted.len(),
        ),
        false_alarm_rate: frac(
            rows.iter().filter(|(_, v)| v.false_alarm).count(),
            rows.len(),
        ),
        mean_delay: (!delays.is_empty()).then(|| delays.iter().sum::<f64>() / delays.len() as f64),
        p90_delay: (!delays.is_empty())
            .then(|| delays[((delays.len() - 1) as f64 * 0.9).round() as usize]),
        mean_friction_error_pct: (kind == Kind::Auto && !errors.is_empty())
            .then(|| 100.0 * errors.iter().sum::<f64>() / errors.len() as f64),
    }
}

fn progress_bar(shown: bool, runs: usize) -> indicatif::ProgressBar {
    if !shown {
        return indicatif::ProgressBar::hidden();
    }
    indicatif::ProgressBar::new(runs as u64).with_style(
        indicatif::ProgressStyle::with_template(
            "{elapsed_precise} [{bar:40}] {pos}/{len} runs, {per_sec}, eta {eta}",
        )
        .expect("a valid template")
        .progress_chars("=> "),
    )
}

/// One case simulated once and judged by every detector (its log written with `--log`).
fn run_case(
    ctx: &Context,
    case: &Case,
    onset: f64,
    kinds: &[Kind],
) -> Result<Vec<Verdicts>, ScenarioError> {
    let cfg = sim_config(case, ctx.duration, onset);
    let mut dets = detectors(case)?;
    let mut samples = Vec::new();
    let outcomes = evaluate::run_many(cfg, &mut dets, |rec| {
        if ctx.log {
            samples.push(rec.sample);
        }
    });
    if ctx.log {
        let known = &dets[1 + RATIOS.iter().position(|&r| r == 1.0).expect("1 is a ratio")];
        ctx.log(&format!("case-{:04}", case.index), &samples, known)?;
    }
    Ok(outcomes
        .iter()
        .zip(kinds)
        .map(|(o, &k)| judge(o, k, case, onset))
        .collect())
}

/// `cases.csv`: every case's parameters.
fn case_table(all: &[Case]) -> Table {
    let mut table = Table::new([
        "case",
        "friction",
        "trajectory",
        "fault_actuator",
        "magnitude",
        "replicate",
        "seed",
    ]);
    for c in all {
        table.push(vec![
            c.index as f64,
            c.friction,
            c.trajectory as f64,
            c.fault.map_or(0.0, f64::from),
            c.magnitude,
            c.replicate as f64,
            c.seed as f64,
        ]);
    }
    table
}

/// `runs.csv`: every detector's verdict on every case.
fn run_table(all: &[Case], kinds: &[Kind], results: &[Vec<Verdicts>]) -> Table {
    let mut table = Table::labelled(
        "detector",
        [
            "case",
            "ratio",
            "correct",
            "isolated",
            "false_alarm",
            "detected",
            "delay",
            "armed_at",
            "friction_error",
        ],
    );
    let flag = |b: bool| f64::from(u8::from(b));
    for (c, row) in all.iter().zip(results) {
        for (kind, v) in kinds.iter().zip(row) {
            table.push_labelled(
                kind.name(),
                vec![
                    c.index as f64,
                    kind.ratio(),
                    flag(v.correct),
                    flag(v.isolated),
                    flag(v.false_alarm),
                    flag(v.detected),
                    v.delay.unwrap_or(f64::NAN),
                    v.armed_at.unwrap_or(f64::NAN),
                    v.friction_error.unwrap_or(f64::NAN),
                ],
            );
        }
    }
    table
}

pub fn run(ctx: &Context) -> Result<Value, ScenarioError> {
    let replicates = ctx.replicates.unwrap_or(DEFAULT_REPLICATES).max(1);
    let onset = ctx.duration / 2.0;
    let all = cases(replicates, ctx.seed);
    let kinds = Kind::all();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(ctx.jobs.unwrap_or(0))
        .build()?;
    let bar = progress_bar(ctx.progress, all.len());
    let started = Instant::now();
    let results: Result<Vec<Vec<Verdicts>>, ScenarioError> = pool.install(|| {
        all.par_iter()
            .map(|case| {
                let verdicts = run_case(ctx, case, onset, &kinds);
                bar.inc(1);
                verdicts
            })
            .collect()
    });
    let results = results?;
    bar.finish_and_clear();
    let wall = started.elapsed().as_secs_f64();
    ctx.table("cases", &case_table(&all))?;
    ctx.table("runs", &run_table(&all, &kinds, &results))?;
    let merits: Vec<Merit> = kinds
        .iter()
        .enumerate()
        .map(|(k, &kind)| {
            let rows: Vec<_> = all.iter().zip(&results).map(|(c, r)| (c, r[k])).collect();
            merit(kind, &rows)
        })
        .collect();
    let (fig, table) = merit_figure(&merits, ctx.duration, all.len());
    ctx.figure("mismatch-sweep", &fig, &table)?;

    let trajectories: Vec<&str> = trajectories().iter().map(|t| t.0).collect();
    Ok(json!({
        "runs": all.len(),
        "detector_runs": all.len() * kinds.len(),
        "replicates": replicates,
        "fault_onset": onset,
        "isolation_window_s": WITHIN,
        "frictions": FRICTIONS,
        "ratios": RATIOS,
        "magnitudes_nm": MAGNITUDES,
        "trajectories": trajectories,
        "faults": "none, or a bias on actuator 1, 2, 3 or 4",
        "thresholds": "fixed and friction-free detectors: the default model's for the true β (10 % tolerance); auto: its own",
        "table": merits,
        "replay": ctx.log.then_some(
            "log/case-NNNN.csv for every case (cases.csv gives its parameters); replay one with `ugv-fdi detect --input log/case-NNNN.csv --friction BETA --thresholds log/case-NNNN.thresholds.json`, BETA its true friction"
        ),
        "detectors_per_run": kinds.len(),
        "timing": {
            "wall_s": wall,
            "runs_per_s": all.len() as f64 / wall,
            "threads": pool.current_num_threads(),
        },
    }))
}

/// Accuracy, false-alarm rate and delay against β̄/β (fixed), with the friction-free detector
/// at β̄/β = 0 and auto as a level line.
fn merit_figure(merits: &[Merit], duration: f64, runs: usize) -> (Figure, Table) {
    let mut columns: Vec<String> = [
        "ratio",
        "accuracy",
        "isolation_rate",
        "detection_rate",
        "false_alarm_rate",
        "mean_delay",
        "p90_delay",
    ]
    .map(String::from)
    .into();
    columns.extend(MAGNITUDES.map(|m| format!("isolation_rate_{m}")));
    let mut table = Table::labelled("detector", columns);
    for m in merits {
        let mut row = vec![
            m.ratio.unwrap_or(f64::NAN),
            m.accuracy,
            m.isolation_rate,
            m.detection_rate,
            m.false_alarm_rate,
            m.mean_delay.unwrap_or(f64::NAN),
            m.p90_delay.unwrap_or(f64::NAN),
        ];
        row.extend(
            m.isolation_rate_by_magnitude
                .iter()
                .map(|r| r.isolation_rate),
        );
        table.push_labelled(m.detector, row);
    }
    let x_max = RATIOS[RATIOS.len() - 1];
    let panel = |title: &str, y_label: &str, f: fn(&Merit) -> f64, y: Option<(f64, f64)>| {
        let pick = |name: &'static str| merits.iter().filter(move |m| m.detector == name);
        let fixed: Vec<(f64, f64)> = pick("fixed")
            .map(|m| (m.ratio.unwrap_or(f64::NAN), f(m)))
            .collect();
        let free: Vec<f64> = pick("friction-free").map(f).collect();
        let auto: Vec<f64> = pick("auto").map(f).collect();
        let level = |v: &[f64]| v.first().map_or(vec![], |&y| vec![(0.0, y), (x_max, y)]);
        let mut p = Panel::new(title, "β̄/β", y_label)
            .series(Series::new("fixed β̄", Style::Markers, 0).with_points(fixed))
            .series(
                Series::new("β̄ = 0 (friction ignored)", Style::Markers, 1)
                    .with_points(free.iter().map(|&y| (0.0, y)).collect()),
            )
            .series(Series::new("", Style::Dashed, 1).with_points(level(&free)))
            .series(Series::new("auto (estimated β̄)", Style::Dashed, 2).with_points(level(&auto)));
        p.y_range = y;
        p
    };
    let mut isolation = panel(
        "faults isolated within 2 s",
        "fraction of faulted runs",
        |m| m.isolation_rate,
        Some((0.0, 1.05)),
    );
    for (k, &magnitude) in MAGNITUDES.iter().enumerate() {
        let points = merits
            .iter()
            .filter(|m| m.detector == "fixed")
            .filter_map(|m| {
                let rate = m
                    .isolation_rate_by_magnitude
                    .iter()
                    .find(|r| r.magnitude == magnitude)?;
                Some((m.ratio?, rate.isolation_rate))
            })
            .collect();
        isolation = isolation.series(
            Series::new(format!("fixed β̄, {magnitude} N·m"), Style::Markers, 8 + k)
                .with_points(points),
        );
    }
    let fig = Figure::new(
        format!(
            "Friction mismatch: {runs} runs of {duration} s, each through β̄ = 0, 9 fixed β̄ and auto"
        ),
        2,
    )
    .panel_size(800, 420)
    .panel(panel(
        "accuracy (correct verdicts, all runs)",
        "fraction of runs",
        |m| m.accuracy,
        Some((0.0, 1.05)),
    ))
    .panel(isolation)
    .panel(panel(
        "false alarms (raised before the fault)",
        "fraction of runs",
        |m| m.false_alarm_rate,
        Some((0.0, 1.05)),
    ))
    .panel(panel(
        "detection delay of isolated faults",
        "mean delay (s)",
        |m| m.mean_delay.unwrap_or(f64::NAN),
        None,
    ));
    (fig, table)
}
