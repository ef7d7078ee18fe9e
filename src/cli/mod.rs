//! The `ugv-fdi` command line.

mod design;
mod detect;
mod load;
mod scenario;
pub mod serve;
mod simulate;

use crate::detector::{Detector, DetectorConfig, FrictionMode};
use crate::dynamics::VehicleParams;
use crate::fleet::{BodyParams, VehicleConfig};
use clap::{Args, Parser, Subcommand};
use std::path::{Path, PathBuf};

#[derive(Parser, Debug)]
#[command(
    name = "ugv-fdi",
    version,
    about = "Actuator fault detection and isolation for mecanum-wheel UGV fleets"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Replay a sample log through the detector; one JSON line per alarm event on stdout.
    Detect(detect::DetectArgs),
    /// Derive thresholds from a fault-free log, as JSON that `detect --thresholds` accepts.
    Calibrate(detect::CalibrateArgs),
    /// Print the observer matrices at one operating point and the polytope stability check.
    Design(design::DesignArgs),
    /// Run the fleet server: streaming ingestion, per-vehicle detectors, alarms in SQLite,
    /// REST and WebSocket API.
    Serve(serve::ServeArgs),
    /// Start a server and run the paper's swarm scenario against it (five UGVs, two faults):
    /// the dashboard URL, each alarm as it arrives, and the final table.
    Demo(simulate::DemoArgs),
    /// Simulated vehicles streaming to a server over their WebSockets, with injected faults;
    /// ends with injected faults against the alarms raised.
    Simulate(simulate::SimulateArgs),
    /// Reproduce the paper's simulation results (figures as SVG, signals as CSV, summary.json),
    /// and the friction-mismatch Monte Carlo study.
    Scenario(scenario::ScenarioArgs),
    /// Stream sample logs (e.g. from `scenario --log`) to a server as vehicles, and print the
    /// alarms it raises.
    Replay(simulate::ReplayArgs),
    /// Load generator: many vehicles streaming at a fixed rate; reports throughput and latency.
    Load(load::LoadArgs),
}

/// How to build a detector: shared by `detect` and `calibrate`.
#[derive(Args, Debug, Clone)]
pub struct DetectorArgs {
    /// JSON file with vehicle parameters (mass, inertia, wheel_radius, half_width, half_length,
    /// friction); missing fields take the paper's values.
    #[arg(long)]
    pub params: Option<PathBuf>,
    /// Nominal friction β̄, or `auto` to estimate it online (defaults to params.friction).
    #[arg(long)]
    pub friction: Option<FrictionMode>,
    /// JSON file with detector settings (poles, holds, noise model, ...); see DetectorConfig.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// JSON file with `{"thresholds": [4 numbers]}` (the output of `calibrate`).
    #[arg(long)]
    pub thresholds: Option<PathBuf>,
}

#[derive(serde::Deserialize)]
struct ThresholdFile {
    thresholds: [f64; 4],
}

pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))
}

impl DetectorArgs {
    pub fn params(&self) -> Result<VehicleParams, String> {
        let p: VehicleParams = match &self.params {
            Some(path) => read_json(path)?,
            None => VehicleParams::default(),
        };
        p.validate().map(|_| p)
    }

    /// The registration a server needs to build the same detector (`replay`).
    pub fn vehicle_config(&self) -> Result<VehicleConfig, String> {
        let params = self.params()?;
        let mut config: DetectorConfig = match &self.config {
            Some(path) => read_json(path)?,
            None => DetectorConfig::default(),
        };
        if let Some(path) = &self.thresholds {
            config.thresholds = Some(read_json::<ThresholdFile>(path)?.thresholds);
        }
        Ok(VehicleConfig {
            params: Some(BodyParams {
                mass: Some(params.mass),
                inertia: Some(params.inertia),
                wheel_radius: Some(params.wheel_radius),
                half_width: Some(params.half_width),
                half_length: Some(params.half_length),
            }),
            friction: Some(
                self.friction
                    .unwrap_or(FrictionMode::Fixed(params.friction)),
            ),
            detector: Some(config),
            noise: None,
        })
    }

    pub fn build(&self) -> Result<Detector, String> {
        self.vehicle_config()?.detector()
    }
}

pub fn run(cli: Cli) -> Result<(), String> {
    match cli.command {
        Command::Detect(a) => detect::detect(&a),
        Command::Calibrate(a) => detect::calibrate(&a),
        Command::Design(a) => design::design(&a),
        Command::Demo(a) => simulate::demo(&a),
        Command::Simulate(a) => simulate::simulate(&a),
        Command::Load(a) => load::load(&a),
        Command::Scenario(a) => scenario::scenario(&a),
        Command::Replay(a) => simulate::replay(&a),
        Command::Serve(a) => serve::serve(&a),
    }
}
