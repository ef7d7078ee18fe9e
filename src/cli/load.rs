//! `load`: the load generator.

use super::CliError;
use crate::client::load::{self, LoadOptions};
use clap::Args;

#[derive(Args, Debug)]
pub struct LoadArgs {
    /// The server; repeat it for the nodes of a cluster (the vehicles are spread over them
    /// round-robin).
    #[arg(long, required = true)]
    pub server: Vec<String>,
    #[arg(long, default_value_t = 100)]
    pub vehicles: usize,
    /// Samples per second per vehicle. Each vehicle controls at about 100 Hz (a whole multiple
    /// of this rate) and streams at this rate, with interval-mean torques below 100 Hz.
    #[arg(long, default_value_t = 100.0)]
    pub rate: f64,
    /// Samples per frame.
    #[arg(long, default_value_t = 10)]
    pub batch: usize,
    /// Binary frames instead of JSON.
    #[arg(long)]
    pub binary: bool,
    /// Seconds of streaming.
    #[arg(long, default_value_t = 20.0)]
    pub duration: f64,
    /// One vehicle in this many carries a fault at half time (0: none).
    #[arg(long, default_value_t = 100)]
    pub fault_every: usize,
    /// The server acks every N frames (`?ack_every=N`, 1 to 100).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=100))]
    pub ack_every: u32,
    /// Metres between neighbours of the formation: each vehicle drives its own circle at a
    /// point of a square grid (0: all on one circle).
    #[arg(long, default_value_t = 6.0)]
    pub spacing: f64,
}

pub fn load(a: &LoadArgs) -> Result<(), CliError> {
    let opts = LoadOptions {
        servers: a.server.clone(),
        admin_token: std::env::var("UGV_FDI_ADMIN_TOKEN")
            .ok()
            .filter(|t| !t.is_empty()),
        vehicles: a.vehicles,
        rate: a.rate,
        batch: a.batch,
        binary: a.binary,
        duration: a.duration,
        fault_every: a.fault_every,
        ack_every: a.ack_every,
        spacing: a.spacing,
    };
    let report = super::runtime()?.block_on(load::run(opts))?;
    println!("{}", report.table());
    println!(
        "{}",
        serde_json::to_string(&report).map_err(std::io::Error::from)?
    );
    Ok(())
}
