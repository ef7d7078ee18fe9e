//! `demo`: a server and the paper's swarm scenario against it, in one process.

use super::CliError;
use super::connect::{PaceArgs, admin_token, connection, finish};
use crate::client::drive;
use crate::server::store::Database;
use crate::sim::formation;
use clap::Args;
use std::net::SocketAddr;

#[derive(Args, Debug)]
pub struct DemoArgs {
    /// Where the demo server listens.
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub bind: SocketAddr,
    /// The demo server's database: a SQLite file, or postgres://USER@HOST:PORT/DB.
    #[arg(long, default_value = "ugv-fdi-demo.db")]
    pub db: Database,
    /// Simulated duration, s.
    #[arg(long, default_value_t = 80.0)]
    pub duration: f64,
    #[command(flatten)]
    pub pace: PaceArgs,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

/// Starts a server and runs the paper's swarm scenario against it; Ctrl-C stops both cleanly.
pub fn demo(a: &DemoArgs) -> Result<(), CliError> {
    super::serve::init_logging_quiet();
    let pace = a.pace.pace()?;
    let admin = admin_token();
    let mut cfg = crate::server::ServerConfig {
        db: a.db.clone(),
        ..Default::default()
    };
    cfg.api.admin_token = admin.clone();
    if admin.is_none() && !a.bind.ip().is_loopback() {
        return Err(CliError::Usage(
            "without UGV_FDI_ADMIN_TOKEN the demo binds to loopback only".into(),
        ));
    }
    super::runtime()?.block_on(async {
        let listener = tokio::net::TcpListener::bind(a.bind).await.map_err(|e| {
            CliError::Usage(format!("cannot listen on {}: {e}", a.bind))
        })?;
        let addr = listener.local_addr()?;
        let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
        let server = tokio::spawn(crate::server::run(listener, cfg, async {
            let _ = stop_rx.await;
        }));
        let url = format!("http://{addr}");
        println!("ugv-fdi demo: server at {url} (database {})", a.db);
        println!("Dashboard: {url}/");
        println!(
            "Paper swarm scenario: 5 UGVs in a triangle formation on a circle; actuator 2 of ugv2 and actuator 3 of ugv5 fail at 50 s.\n"
        );
        let conn = connection(vec![url], admin, pace, false);
        let members = formation::paper_swarm(a.duration, a.seed);
        let outcome = tokio::select! {
            r = drive::run(conn, members) => Some(r),
            _ = super::serve::signal() => None,
        };
        let _ = stop_tx.send(());
        let stopped = server.await.map_err(drive::DriveError::from)?;
        stopped?;
        match outcome {
            None => {
                println!("\ninterrupted; the server has shut down cleanly");
                Ok(())
            }
            Some(r) => {
                let report = r?;
                if a.duration < 52.0 {
                    println!("(shorter than the scenario: the faults at 50 s were not reached)");
                }
                finish(&report)
            }
        }
    })
}
