//! The `ugv-fdi` command line: one file per command, sharing the detector options
//! ([`DetectorArgs`]) and, for the commands that drive a server, the connection options.

mod calibrate;
mod connect;
mod demo;
mod design;
mod detect;
mod input;
mod load;
mod migrate;
mod replay;
mod ros2;
mod scenario;
pub mod serve;
mod simulate;
mod token;

use crate::client::drive::DriveError;
use crate::client::load::LoadError;
use crate::detector::{Detector, DetectorConfig, FrictionMode, SampleError};
use crate::dynamics::{TorqueMeaning, VehicleParams};
use crate::parameters::InvalidParameter;
use crate::samplelog::LogError;
use crate::scenario::ScenarioError;
use crate::server::ServerError;
use crate::wire::VehicleConfig;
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
    Calibrate(calibrate::CalibrateArgs),
    /// Print the observer matrices at one operating point and the polytope stability check.
    Design(design::DesignArgs),
    /// Run the fleet server: streaming ingestion, per-vehicle detectors, alarms in SQLite or
    /// PostgreSQL, REST and WebSocket API.
    Serve(serve::ServeArgs),
    /// Show the database's migrations (applied, pending, changed) and, with --apply, apply
    /// the pending ones.
    Migrate(migrate::MigrateArgs),
    /// Start a server and run the paper's swarm scenario against it (five UGVs, two faults):
    /// the dashboard URL, each alarm as it arrives, and the final table.
    Demo(demo::DemoArgs),
    /// Simulated vehicles streaming to a server over their WebSockets, with injected faults;
    /// ends with injected faults against the alarms raised.
    Simulate(simulate::SimulateArgs),
    /// Reproduce the paper's simulation results (figures as SVG, signals as CSV, summary.json),
    /// and the friction-mismatch Monte Carlo study.
    Scenario(scenario::ScenarioArgs),
    /// Stream sample logs (e.g. from `scenario --log`) to a server as vehicles, and print the
    /// alarms it raises.
    Replay(replay::ReplayArgs),
    /// Load generator: many vehicles streaming at a fixed rate; reports throughput and latency.
    Load(load::LoadArgs),
    /// ROS 2 on Zenoh: `ros2 topics` lists the topics seen, their types and rates, and the
    /// vehicles they bind to.
    Ros2(ros2::Ros2Args),
    /// Named operator tokens in the database: create (the secret printed once), list, revoke.
    Token(token::TokenArgs),
}

/// Why a command failed.
#[derive(Debug, thiserror::Error)]
pub enum CliError {
    /// Arguments that do not make sense together or are out of range.
    #[error("{0}")]
    Usage(String),
    /// A file that cannot be read.
    #[error("cannot read {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// What failed.
        source: std::io::Error,
    },
    /// A JSON file that does not parse as what it should be.
    #[error("{path}: {source}")]
    Json {
        /// The file.
        path: PathBuf,
        /// What the parser said.
        source: serde_json::Error,
    },
    /// A sample log that cannot be read.
    #[error("{path}: {source}")]
    Log {
        /// The log.
        path: String,
        /// What is wrong.
        source: LogError,
    },
    /// A ROS 2 bag that cannot be read as samples.
    #[error("{path}: {source}")]
    Bag {
        /// The bag.
        path: String,
        /// What is wrong.
        source: crate::ros2::bag::BagError,
    },
    /// A sample the detector refused.
    #[error("{path}: {at}: {source}")]
    Sample {
        /// The log.
        path: String,
        /// `line 12`, or `sample 12` of a bag.
        at: String,
        /// Why.
        source: SampleError,
    },
    /// A vehicle or detector parameter out of range.
    #[error(transparent)]
    Parameter(#[from] InvalidParameter),
    /// A scenario failed.
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    /// The server failed.
    #[error(transparent)]
    Server(#[from] ServerError),
    /// The database could not be read or migrated.
    #[error("database {database}: {source}")]
    Store {
        /// Which (its password hidden).
        database: crate::server::store::Database,
        /// What failed.
        source: crate::server::store::StoreError,
    },
    /// The database's migrations are not all this build's: it refuses to touch them.
    #[error("the database's migrations do not match this build's")]
    MigrationMismatch,
    /// Driving a server failed.
    #[error(transparent)]
    Drive(#[from] DriveError),
    /// The load generator failed.
    #[error(transparent)]
    Load(#[from] LoadError),
    /// Writing the output, or starting the runtime, failed.
    #[error(transparent)]
    Io(#[from] std::io::Error),
    /// A run whose alarms do not match what was injected.
    #[error("the alarms the server raised disagree with the faults injected")]
    Disagree,
    /// The design is not stable over the paper's polytope.
    #[error("N is not Hurwitz at some vertex of the polytope")]
    NotHurwitz,
    /// A calibration log on which the detector never armed.
    #[error("the detector never armed on this log: nothing to calibrate from")]
    NeverArmed,
}

/// How to build a detector: shared by `detect`, `calibrate` and `replay`.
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
    /// What the log's torques are: the command at each sample (`point`), or the mean over the
    /// interval each sample closes (`interval-mean`). By default, what the log's header says.
    #[arg(long, value_enum)]
    pub torque: Option<TorqueMeaning>,
}

#[derive(serde::Deserialize)]
struct ThresholdFile {
    thresholds: [f64; 4],
}

/// Reads a JSON file as `T`.
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, CliError> {
    let text = std::fs::read_to_string(path).map_err(|source| CliError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    serde_json::from_str(&text).map_err(|source| CliError::Json {
        path: path.to_path_buf(),
        source,
    })
}

impl DetectorArgs {
    /// The vehicle parameters of `--params` (or the paper's).
    pub fn params(&self) -> Result<VehicleParams, CliError> {
        let p: VehicleParams = match &self.params {
            Some(path) => read_json(path)?,
            None => VehicleParams::default(),
        };
        p.validate()?;
        Ok(p)
    }

    /// The registration a server needs to build the same detector (`replay`), for a log
    /// whose torques are `log_torque` unless `--torque` says otherwise.
    pub fn vehicle_config(&self, log_torque: TorqueMeaning) -> Result<VehicleConfig, CliError> {
        let params = self.params()?;
        let mut config: DetectorConfig = match &self.config {
            Some(path) => read_json(path)?,
            None => DetectorConfig::default(),
        };
        if let Some(path) = &self.thresholds {
            config.thresholds = Some(read_json::<ThresholdFile>(path)?.thresholds);
        }
        let friction = self
            .friction
            .unwrap_or(FrictionMode::Fixed(params.friction));
        config.torque = self.torque.unwrap_or(log_torque);
        Ok(VehicleConfig::of(params, friction, config))
    }

    /// The detector these options describe for a log of `log_torque`: the same one `replay`
    /// registers.
    pub fn build(&self, log_torque: TorqueMeaning) -> Result<Detector, CliError> {
        Ok(self.vehicle_config(log_torque)?.detector()?)
    }
}

/// A multi-threaded runtime for the commands that talk to a server.
fn runtime() -> Result<tokio::runtime::Runtime, CliError> {
    Ok(tokio::runtime::Runtime::new()?)
}

/// Runs one command.
pub fn run(cli: Cli) -> Result<(), CliError> {
    match cli.command {
        Command::Detect(a) => detect::detect(&a),
        Command::Calibrate(a) => calibrate::calibrate(&a),
        Command::Design(a) => design::design(&a),
        Command::Demo(a) => demo::demo(&a),
        Command::Simulate(a) => simulate::simulate(&a),
        Command::Load(a) => load::load(&a),
        Command::Scenario(a) => scenario::scenario(&a),
        Command::Replay(a) => replay::replay(&a),
        Command::Serve(a) => serve::serve(&a),
        Command::Migrate(a) => migrate::migrate(&a),
        Command::Token(a) => token::token(a),
        Command::Ros2(a) => ros2::ros2(&a),
    }
}
