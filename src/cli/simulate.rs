//! `simulate` and `demo`: the swarm simulator driving a server over the network.

use crate::samplelog::Reader;
use crate::simulate::{self, Connection, Feed, Pace, Report};
use crate::swarm::{self, FaultSpec, Formation, Route};
use clap::Args;
use serde_json::Value;
use std::net::SocketAddr;
use std::path::PathBuf;

#[derive(Args, Debug, Clone)]
pub struct PaceArgs {
    /// Vehicle time runs X times faster than wall time.
    #[arg(long, default_value_t = 1.0, conflicts_with = "as_fast_as_possible")]
    pub speed: f64,
    /// Stream as fast as the server takes the samples.
    #[arg(long)]
    pub as_fast_as_possible: bool,
}

impl PaceArgs {
    fn pace(&self) -> Result<Pace, String> {
        if self.as_fast_as_possible {
            return Ok(Pace::AsFastAsPossible);
        }
        if !(self.speed.is_finite() && self.speed > 0.0) {
            return Err(format!("--speed must be positive, got {}", self.speed));
        }
        Ok(Pace::Speed(self.speed))
    }
}

#[derive(Args, Debug)]
pub struct SimulateArgs {
    /// The server, e.g. http://127.0.0.1:8080.
    #[arg(long)]
    pub server: String,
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
    #[command(flatten)]
    pub pace: PaceArgs,
    /// Binary frames instead of JSON.
    #[arg(long)]
    pub binary: bool,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

fn print_alarm(m: &Value) {
    let a = &m["alarm"];
    let what = match a["actuator"].as_u64() {
        Some(j) => format!("{} on actuator {j}", a["kind"].as_str().unwrap_or("")),
        None => a["kind"].as_str().unwrap_or("").to_string(),
    };
    let t = match m["event"].as_str() {
        Some("cleared") => a["cleared_t"].as_f64(),
        _ => a["raised_t"].as_f64(),
    };
    let t = t
        .map(|t| format!("{t:8.2} s"))
        .unwrap_or_else(|| "       - ".into());
    println!(
        "  t = {t}  {:6} {:8} {what}  (seq {}, {})",
        a["vehicle"].as_str().unwrap_or(""),
        m["event"].as_str().unwrap_or("").to_uppercase(),
        m["seq"],
        a["status"].as_str().unwrap_or("")
    );
}

fn finish(report: &Report) -> Result<(), String> {
    println!("\n{}", report.table());
    println!(
        "{} samples in {:.1} s ({:.0} samples/s)",
        report.samples,
        report.wall.as_secs_f64(),
        report.samples as f64 / report.wall.as_secs_f64().max(1e-9)
    );
    if report.agree() {
        Ok(())
    } else {
        Err("the alarms the server raised disagree with the faults injected".into())
    }
}

/// How the commands stream: with a progress bar, printing each alarm as it arrives.
fn connection(server: String, admin_token: Option<String>, pace: Pace, binary: bool) -> Connection {
    Connection {
        server,
        admin_token,
        pace,
        binary,
        progress: true,
        on_alarm: Some(Box::new(print_alarm)),
    }
}

fn admin_token() -> Option<String> {
    std::env::var("UGV_FDI_ADMIN_TOKEN")
        .ok()
        .filter(|t| !t.is_empty())
}

pub fn simulate(a: &SimulateArgs) -> Result<(), String> {
    if a.vehicles == 0 || a.vehicles > 10_000 {
        return Err("--vehicles must be 1 to 10000".into());
    }
    if !(a.duration.is_finite() && a.duration > 0.0) {
        return Err("--duration must be positive".into());
    }
    if let Some(f) = a.fault.iter().find(|f| f.vehicle > a.vehicles) {
        return Err(format!(
            "--fault names vehicle {} of {}",
            f.vehicle, a.vehicles
        ));
    }
    let members = swarm::formation(
        a.vehicles,
        a.formation,
        a.trajectory,
        &a.fault,
        a.duration,
        a.seed,
    );
    let conn = connection(a.server.clone(), admin_token(), a.pace.pace()?, a.binary);
    let rt = tokio::runtime::Runtime::new().map_err(|e| e.to_string())?;
    let report = rt.block_on(simulate::run(conn, members))?;
    finish(&report)
}

#[derive(Args, Debug)]
pub struct DemoArgs {
    /// Where the demo server listens.
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub bind: SocketAddr,
    /// SQLite file of the demo server.
    #[arg(long, default_value = "ugv-fdi-demo.db")]
    pub db: PathBuf,
    /// Simulated duration, s.
    #[arg(long, default_value_t = 80.0)]
    pub duration: f64,
    #[command(flatten)]
    pub pace: PaceArgs,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

/// Starts a server and runs the paper's swarm scenario against it; Ctrl-C stops both cleanly.
pub fn demo(a: &DemoArgs) -> Result<(), String> {
    super::serve::init_logging_quiet();
    let pace = a.pace.pace()?;
    let admin = admin_token();
    let mut cfg = crate::server::ServerConfig {
        db: a.db.clone(),
        ..Default::default()
    };
    cfg.api.admin_token = admin.clone();
    if admin.is_none() && !a.bind.ip().is_loopback() {
        return Err("without UGV_FDI_ADMIN_TOKEN the demo binds to loopback only".into());
    }
    let rt = tokio::runtime::Runtime::new().map_err(|e| e.to_string())?;
    rt.block_on(async {
        let listener = tokio::net::TcpListener::bind(a.bind)
            .await
            .map_err(|e| format!("cannot listen on {}: {e}", a.bind))?;
        let addr = listener.local_addr().map_err(|e| e.to_string())?;
        let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
        let server = tokio::spawn(crate::server::run(listener, cfg, async {
            let _ = stop_rx.await;
        }));
        let url = format!("http://{addr}");
        println!("ugv-fdi demo: server at {url} (database {})", a.db.display());
        println!("Dashboard: {url}/");
        println!(
            "Paper swarm scenario: 5 UGVs in a triangle formation on a circle; actuator 2 of ugv2 and actuator 3 of ugv5 fail at 50 s.\n"
        );
        let conn = connection(url, admin, pace, false);
        let members = swarm::paper_swarm(a.duration, a.seed);
        let outcome = tokio::select! {
            r = simulate::run(conn, members) => Some(r),
            _ = super::serve::signal() => None,
        };
        let _ = stop_tx.send(());
        let stopped = server.await.map_err(|e| e.to_string()).and_then(|r| r);
        match outcome {
            None => {
                stopped?;
                println!("\ninterrupted; the server has shut down cleanly");
                Ok(())
            }
            Some(r) => {
                stopped?;
                let report = r?;
                if a.duration < 52.0 {
                    println!("(shorter than the scenario: the faults at 50 s were not reached)");
                }
                finish(&report)
            }
        }
    })
}

#[derive(Args, Debug)]
pub struct ReplayArgs {
    /// Base URL of the server, e.g. http://127.0.0.1:8080
    #[arg(long)]
    pub server: String,
    /// Sample logs (CSV or NDJSON, as `detect` reads); each streams as its own vehicle.
    #[arg(long, required = true)]
    pub input: Vec<PathBuf>,
    /// Vehicle id (one input only); by default each file's name without its extension.
    #[arg(long)]
    pub vehicle: Option<String>,
    /// The detector to register for each vehicle, as `detect` takes it.
    #[command(flatten)]
    pub detector: super::DetectorArgs,
    #[command(flatten)]
    pub pace: PaceArgs,
    /// Send binary frames instead of JSON.
    #[arg(long)]
    pub binary: bool,
}

pub fn replay(a: &ReplayArgs) -> Result<(), String> {
    if a.vehicle.is_some() && a.input.len() != 1 {
        return Err("--vehicle names one vehicle: give one --input".into());
    }
    let config = serde_json::to_value(a.detector.vehicle_config()?).map_err(|e| e.to_string())?;
    let mut feeds = Vec::new();
    for path in &a.input {
        let file = std::fs::File::open(path)
            .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
        let samples = Reader::new(std::io::BufReader::new(file))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| format!("{}: {e}", path.display()))?;
        let name = match &a.vehicle {
            Some(v) => v.clone(),
            None => path
                .file_stem()
                .and_then(|s| s.to_str())
                .ok_or_else(|| format!("{}: give --vehicle", path.display()))?
                .to_string(),
        };
        feeds.push(Feed {
            name,
            config: config.clone(),
            samples,
        });
    }
    let conn = connection(a.server.clone(), admin_token(), a.pace.pace()?, a.binary);
    let names: Vec<String> = feeds.iter().map(|f| f.name.clone()).collect();
    let rt = tokio::runtime::Runtime::new().map_err(|e| e.to_string())?;
    let streamed = rt.block_on(simulate::stream(conn, feeds))?;
    println!();
    for name in names {
        let mine: Vec<String> = streamed
            .raised
            .iter()
            .filter(|r| r["vehicle"] == name.as_str())
            .map(|r| match r["actuator"].as_u64() {
                Some(j) => format!(
                    "{} {j} @ {}",
                    r["kind"].as_str().unwrap_or(""),
                    r["raised_t"]
                ),
                None => format!("{} @ {}", r["kind"].as_str().unwrap_or(""), r["raised_t"]),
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
