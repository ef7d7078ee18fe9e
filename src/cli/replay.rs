//! `replay`: sample logs streamed to a server as vehicles.

use super::connect::{PaceArgs, admin_token, connection};
use super::input::{BagArgs, Input};
use super::{CliError, DetectorArgs};
use crate::client::drive::{self, Feed};
use clap::Args;
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct ReplayArgs {
    /// Base URL of the server, e.g. http://127.0.0.1:8080
    #[arg(long)]
    pub server: String,
    /// Sample logs (CSV, NDJSON or ROS 2 bags in MCAP, as `detect` reads); each streams as its
    /// own vehicle.
    #[arg(long, required = true)]
    pub input: Vec<PathBuf>,
    /// Vehicle id (one input only); by default each file's name without its extension.
    #[arg(long)]
    pub vehicle: Option<String>,
    /// The detector to register for each vehicle, as `detect` takes it.
    #[command(flatten)]
    pub detector: DetectorArgs,
    #[command(flatten)]
    pub bag: BagArgs,
    #[command(flatten)]
    pub pace: PaceArgs,
    /// Send binary frames instead of JSON.
    #[arg(long)]
    pub binary: bool,
}

pub fn replay(a: &ReplayArgs) -> Result<(), CliError> {
    if a.vehicle.is_some() && a.input.len() != 1 {
        return Err(CliError::Usage(
            "--vehicle names one vehicle: give one --input".into(),
        ));
    }
    let mut feeds = Vec::new();
    for path in &a.input {
        let mut reader = Input::open(path, &a.bag)?;
        let samples = reader
            .by_ref()
            .collect::<Result<Vec<_>, _>>()
            .map_err(|source| CliError::Log {
                path: path.display().to_string(),
                source,
            })?;
        // Each vehicle is registered with what its own log's torques are.
        let config = a
            .detector
            .vehicle_config(reader.torque().unwrap_or_default())?;
        let name = match &a.vehicle {
            Some(v) => v.clone(),
            None => path
                .file_stem()
                .and_then(|s| s.to_str())
                .ok_or_else(|| CliError::Usage(format!("{}: give --vehicle", path.display())))?
                .to_string(),
        };
        feeds.push(Feed {
            name,
            config,
            samples,
        });
    }
    let conn = connection(
        vec![a.server.clone()],
        admin_token(),
        a.pace.pace()?,
        a.binary,
    );
    let names: Vec<String> = feeds.iter().map(|f| f.name.clone()).collect();
    let streamed = super::runtime()?.block_on(drive::stream(conn, feeds))?;
    println!();
    for name in names {
        let mine: Vec<String> = streamed
            .raised
            .iter()
            .filter(|r| r.vehicle == name)
            .map(|r| match r.raised_t {
                Some(t) => format!("{} @ {t}", r.kind),
                None => format!("{} @ null", r.kind),
            })
            .collect();
        let list = if mine.is_empty() {
            "-".to_string()
        } else {
            mine.join(", ")
        };
        println!("{name}: {list}");
    }
    println!(
        "{} samples in {:.1} s",
        streamed.samples,
        streamed.wall.as_secs_f64()
    );
    Ok(())
}
