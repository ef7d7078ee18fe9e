//! The paper's simulation results (section 4), reproduced: each scenario simulates, runs the
//! detector offline, and writes the CSV of every plotted signal, SVG figures and
//! `summary.json` into one directory. Deterministic for a seed.

mod circle;
mod friction;
pub mod plot;
mod swarm;
mod sweep;

use crate::alarm::AlarmKind;
use crate::detector::{Detector, DetectorConfig, FrictionMode};
use crate::dynamics::{ActuatorFault, Sample, VehicleParams};
use crate::parameters::InvalidParameter;
use crate::scenario::plot::{Figure, Table};
use crate::sim::SimConfig;
use crate::sim::evaluate::{self, Outcome};
use crate::sim::trajectory::Trajectory;
use nalgebra::{Vector3, Vector6};
use serde_json::{Value, json};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// Why a scenario could not run or write its files.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// No scenario of that name.
    #[error("unknown scenario {name:?}; one of: {}", ALL.iter().map(|s| s.name).collect::<Vec<_>>().join(", "))]
    Unknown {
        /// The name given.
        name: String,
    },
    /// A duration that is not positive.
    #[error("--duration must be a positive number of seconds")]
    Duration,
    /// A duration that ends before the fault.
    #[error("the fault starts at {FAULT_ONSET} s: --duration must be over {} s", FAULT_ONSET + 2.0)]
    TooShort,
    /// A file could not be written.
    #[error("writing {path}: {source}")]
    Write {
        /// The file.
        path: PathBuf,
        /// What failed.
        source: std::io::Error,
    },
    /// A figure could not be drawn.
    #[error("drawing {path}: {reason}")]
    Plot {
        /// The figure's file.
        path: PathBuf,
        /// What the plotting library said.
        reason: String,
    },
    /// A detector setting out of range.
    #[error(transparent)]
    Detector(#[from] InvalidParameter),
    /// The worker threads could not start.
    #[error("worker threads: {0}")]
    Threads(#[from] rayon::ThreadPoolBuildError),
}

impl ScenarioError {
    /// An I/O error writing `path`.
    pub(crate) fn writing(path: &Path) -> impl Fn(std::io::Error) -> ScenarioError + '_ {
        move |source| ScenarioError::Write {
            path: path.to_path_buf(),
            source,
        }
    }
}

/// One named scenario.
pub struct Scenario {
    pub name: &'static str,
    /// Where in the paper.
    pub paper: &'static str,
    pub about: &'static str,
    /// Simulated duration, s, unless `--duration` says otherwise.
    pub default_duration: f64,
    run: fn(&Context) -> Result<Value, ScenarioError>,
}

pub const ALL: &[Scenario] = &[
    Scenario {
        name: "friction-estimate",
        paper: "Fig. 1",
        about: "friction estimate over time for β = 0.5, 1.0, 1.5 on a circle: eq. 17 and the least-squares estimator",
        default_duration: 100.0,
        run: friction::estimate,
    },
    Scenario {
        name: "circle",
        paper: "Fig. 2-3",
        about: "circle tracking without fault: trajectory against reference, observer 1's estimates against the true states",
        default_duration: 100.0,
        run: circle::healthy,
    },
    Scenario {
        name: "circle-fault",
        paper: "Fig. 4-5",
        about: "actuator 3 fails at 50 s: trajectory, per-actuator fault flags, residuals with thresholds",
        default_duration: 100.0,
        run: circle::faulty,
    },
    Scenario {
        name: "friction-free",
        paper: "Fig. 6",
        about: "observer 1's residual when the detector ignores friction (β̄ = 0), for β = 0.5, 1.0, 1.5",
        default_duration: 100.0,
        run: friction::ignored,
    },
    Scenario {
        name: "friction-known",
        paper: "Fig. 7",
        about: "observer 1's residual with the friction known (β̄ = β), for β = 0.5, 1.0, 1.5",
        default_duration: 100.0,
        run: friction::known,
    },
    Scenario {
        name: "friction-mismatch",
        paper: "Fig. 8",
        about: "observer 1's residual with β̄ = 1.2 (Table 3) while β = 0.5, 1.0, 1.5",
        default_duration: 100.0,
        run: friction::mismatched,
    },
    Scenario {
        name: "swarm",
        paper: "Fig. 9-11",
        about: "five UGVs in a triangle on a circle; UGV2/actuator 2 and UGV5/actuator 3 fail at 50 s",
        default_duration: 100.0,
        run: swarm::run,
    },
    Scenario {
        name: "mismatch-sweep",
        paper: "Sec. 5",
        about: "Monte Carlo over β̄/β, fault, magnitude, trajectory and seed: isolation accuracy, false alarms and delay for β̄ = 0, fixed β̄ and auto",
        default_duration: 100.0,
        run: sweep::run,
    },
];

/// The scenario of this name.
pub fn find(name: &str) -> Result<&'static Scenario, ScenarioError> {
    ALL.iter()
        .find(|s| s.name == name)
        .ok_or_else(|| ScenarioError::Unknown {
            name: name.to_string(),
        })
}

/// How to run a scenario, and where its files go.
#[derive(Debug)]
pub struct Context {
    pub out: PathBuf,
    pub seed: u64,
    pub duration: f64,
    /// Also write each run's sample log (the CSV `detect` reads) under `log/`.
    pub log: bool,
    /// Show a progress bar (long scenarios).
    pub progress: bool,
    /// Monte Carlo replicates per cell (`mismatch-sweep`).
    pub replicates: Option<usize>,
    /// Worker threads (`mismatch-sweep`); all cores by default.
    pub jobs: Option<usize>,
    files: Mutex<Vec<String>>,
}

impl Context {
    pub fn new(out: impl Into<PathBuf>, seed: u64, duration: f64) -> Self {
        Self {
            out: out.into(),
            seed,
            duration,
            log: false,
            progress: false,
            replicates: None,
            jobs: None,
            files: Mutex::new(Vec::new()),
        }
    }

    fn record(&self, name: String) {
        self.files.lock().expect("file list").push(name);
    }

    /// Writes `STEM.svg` and `STEM.csv`, the table holding every plotted signal.
    fn figure(&self, stem: &str, figure: &Figure, table: &Table) -> Result<(), ScenarioError> {
        figure.write_svg(&self.out.join(format!("{stem}.svg")))?;
        self.record(format!("{stem}.svg"));
        self.table(stem, table)
    }

    /// Writes a table alone (data behind a summary rather than a plot).
    fn table(&self, stem: &str, table: &Table) -> Result<(), ScenarioError> {
        table.write_csv(&self.out.join(format!("{stem}.csv")))?;
        self.record(format!("{stem}.csv"));
        Ok(())
    }

    /// With `--log`, writes `log/NAME.csv` and returns how to replay it with `detect`.
    fn log(
        &self,
        name: &str,
        samples: &[Sample],
        detector: &Detector,
    ) -> Result<Value, ScenarioError> {
        if !self.log {
            return Ok(Value::Null);
        }
        let dir = self.out.join("log");
        std::fs::create_dir_all(&dir).map_err(ScenarioError::writing(&dir))?;
        let file = format!("log/{name}.csv");
        let path = self.out.join(&file);
        let err = ScenarioError::writing(&path);
        let w = std::io::BufWriter::new(std::fs::File::create(&path).map_err(&err)?);
        crate::samplelog::write_csv(w, samples.iter().copied(), detector.config().torque)
            .map_err(&err)?;
        self.record(file.clone());
        let mut args = format!("--input {file} --friction {}", friction_arg(detector));
        if let Some(thresholds) = detector.config().thresholds {
            let th_file = format!("log/{name}.thresholds.json");
            let text = json!({ "thresholds": thresholds }).to_string();
            let th_path = self.out.join(&th_file);
            std::fs::write(&th_path, text).map_err(ScenarioError::writing(&th_path))?;
            args.push_str(&format!(" --thresholds {th_file}"));
            self.record(th_file);
        }
        Ok(json!({
            "log": file,
            "detect": format!("ugv-fdi detect {args}"),
            "server": format!(
                "ugv-fdi replay --server http://127.0.0.1:8080 {args} --as-fast-as-possible"
            ),
        }))
    }
}

/// `--friction` as `detect` takes it.
fn friction_arg(det: &Detector) -> String {
    match det.friction_mode() {
        FrictionMode::Auto => "auto".to_string(),
        FrictionMode::Fixed(b) => format!("fixed:{b}"),
        FrictionMode::Told(b) => b.to_string(),
    }
}

/// Runs a scenario into `ctx.out` and returns its summary (also in `summary.json`).
pub fn run(scenario: &Scenario, ctx: &Context) -> Result<Value, ScenarioError> {
    if !(ctx.duration.is_finite() && ctx.duration > 0.0) {
        return Err(ScenarioError::Duration);
    }
    std::fs::create_dir_all(&ctx.out).map_err(ScenarioError::writing(&ctx.out))?;
    let results = (scenario.run)(ctx)?;
    let mut files = ctx.files.lock().expect("file list").clone();
    files.sort();
    let summary = json!({
        "scenario": scenario.name,
        "paper": scenario.paper,
        "about": scenario.about,
        "seed": ctx.seed,
        "duration": ctx.duration,
        "results": results,
        "files": files,
    });
    let path = ctx.out.join("summary.json");
    let text = serde_json::to_string_pretty(&summary).expect("a summary is plain JSON");
    std::fs::write(&path, text + "\n").map_err(ScenarioError::writing(&path))?;
    Ok(summary)
}

/// The circle every single-vehicle scenario tracks: radius 2 m at 1 m/s, heading along the
/// path (so that the yaw row excites the friction estimate).
fn paper_circle() -> Trajectory {
    Trajectory::turning_circle(2.0, 1.0)
}

/// The frictions of Figs. 1 and 6-8.
const FRICTIONS: [f64; 3] = [0.5, 1.0, 1.5];

/// A fault-free run of the paper circle with true friction `beta`.
fn circle_run(ctx: &Context, beta: f64, seed_offset: u64) -> SimConfig {
    let mut cfg = SimConfig::new(paper_circle());
    cfg.plant.friction = beta;
    cfg.duration = ctx.duration;
    cfg.seed = ctx.seed.wrapping_add(seed_offset);
    cfg
}

fn detector(friction: FrictionMode, config: DetectorConfig) -> Result<Detector, InvalidParameter> {
    Detector::with_friction(VehicleParams::default(), config, friction)
}

/// One sample of a run, as the figures need it.
#[derive(Debug, Clone, Copy)]
struct Point {
    sample: Sample,
    truth: Vector6<f64>,
    reference: Vector3<f64>,
    residuals: [f64; 4],
    thresholds: [f64; 4],
    alarm: Option<AlarmKind>,
    /// Observer 1's state estimate.
    estimate: Option<Vector6<f64>>,
}

impl Point {
    /// Distance from the reference position, m.
    fn deviation(&self) -> f64 {
        (self.truth.xy() - self.reference.xy()).norm()
    }

    /// 0/1 flag of an actuator-`j` fault (1..4), or of an unisolated fault for `j = 0`.
    fn flag(&self, j: u8) -> f64 {
        let on = match self.alarm {
            Some(AlarmKind::Actuator(a)) => a == j,
            Some(AlarmKind::Unisolated) => j == 0,
            Some(AlarmKind::Stale) | None => false,
        };
        f64::from(u8::from(on))
    }
}

/// Runs `cfg` through `det` and keeps every sample.
fn trace(cfg: SimConfig, det: &mut Detector) -> (Vec<Point>, Outcome) {
    let mut points = Vec::with_capacity((cfg.duration * cfg.rate) as usize + 2);
    let out = evaluate::run_with(cfg, det, |rec, step, det| {
        if let Some(step) = step {
            points.push(Point {
                sample: rec.sample,
                truth: rec.truth,
                reference: rec.reference.pos,
                residuals: step.residuals,
                thresholds: det.thresholds(),
                alarm: det.active_alarm(),
                estimate: det.estimate(0),
            });
        }
    });
    (points, out)
}

fn samples(points: &[Point]) -> Vec<Sample> {
    points.iter().map(|p| p.sample).collect()
}

/// The injected fault of `circle-fault` and of the swarm: a 0.5 N·m bias from 50 s.
const FAULT_ONSET: f64 = 50.0;
const FAULT_MAGNITUDE: f64 = 0.5;

fn require_onset(ctx: &Context) -> Result<(), ScenarioError> {
    if ctx.duration <= FAULT_ONSET + 2.0 {
        return Err(ScenarioError::TooShort);
    }
    Ok(())
}

fn paper_fault(actuator: u8) -> ActuatorFault {
    ActuatorFault::bias(actuator, FAULT_ONSET, FAULT_MAGNITUDE)
}

/// Every raised alarm of a run, for a summary.
fn raised(out: &Outcome) -> Vec<Value> {
    out.raised()
        .map(|e| {
            json!({
                "kind": e.kind.name().as_str(),
                "actuator": e.kind.actuator(),
                "t": e.t,
            })
        })
        .collect()
}

/// Mean and largest value of `f` over the points at or after `from` s.
fn mean_max(points: &[Point], from: f64, f: impl Fn(&Point) -> f64) -> (f64, f64) {
    let v: Vec<f64> = points
        .iter()
        .filter(|p| p.sample.t >= from)
        .map(f)
        .collect();
    let mean = v.iter().sum::<f64>() / v.len().max(1) as f64;
    (mean, v.iter().copied().fold(0.0, f64::max))
}
