//! `simulate`: the swarm simulator driving a server over the network.

use super::CliError;
use super::connect::{PaceArgs, admin_token, connection, finish};
use crate::client::drive;
use crate::sim::formation::{self, FaultSpec, Formation, Route};
use clap::Args;

#[derive(Args, Debug)]
pub struct SimulateArgs {
    /// The server, e.g. http://127.0.0.1:8080. Repeat it for the nodes of a cluster: the
    /// vehicles are spread over them round-robin, and a vehicle whose node fails moves to the
    /// next (resuming where the stream ends).
    #[arg(long, required = true)]
    pub server: Vec<String>,
    #[arg(long, default_value_t = 5)]
    pub vehicles: usize,
    #[arg(long, value_enum, default_value = "triangle")]
    pub formation: Formation,
    #[arg(long, value_enum, default_value = "circle")]
    pub trajectory: Route,
    /// VEHICLE:ACTUATOR@TIME[:MAGNITUDE], repeatable (e.g. --fault 2:2@50 --fault 5:3@50:0.4).
    #[arg(long)]
    pub fault: Vec<FaultSpec>,
    /// Simulated duration, s.
    #[arg(long, default_value_t = 80.0)]
    pub duration: f64,
    /// How often each vehicle streams a sample, Hz. The vehicles control at about 100 Hz (a
    /// whole multiple of this rate); below it they send interval-mean torques.
    #[arg(long, default_value_t = 100.0)]
    pub rate: f64,
    #[command(flatten)]
    pub pace: PaceArgs,
    /// Binary frames instead of JSON.
    #[arg(long)]
    pub binary: bool,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

pub fn simulate(a: &SimulateArgs) -> Result<(), CliError> {
    if a.vehicles == 0 || a.vehicles > 10_000 {
        return Err(CliError::Usage("--vehicles must be 1 to 10000".into()));
    }
    if !(a.duration.is_finite() && a.duration > 0.0) {
        return Err(CliError::Usage("--duration must be positive".into()));
    }
    if !(a.rate.is_finite() && a.rate > 0.0 && a.rate <= 1000.0) {
        return Err(CliError::Usage("--rate must be in (0, 1000] Hz".into()));
    }
    if let Some(f) = a.fault.iter().find(|f| f.vehicle > a.vehicles) {
        return Err(CliError::Usage(format!(
            "--fault names vehicle {} of {}",
            f.vehicle, a.vehicles
        )));
    }
    let mut members = formation::formation(
        a.vehicles,
        a.formation,
        a.trajectory,
        &a.fault,
        a.duration,
        a.seed,
    );
    for m in &mut members {
        m.sim.stream_at(a.rate);
    }
    let conn = connection(a.server.clone(), admin_token(), a.pace.pace()?, a.binary);
    let report = super::runtime()?.block_on(drive::run(conn, members))?;
    finish(&report)
}
