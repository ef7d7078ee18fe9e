//! What the ingest benchmark and the ingest profile share: a server on a scratch SQLite
//! database, fresh vehicles on it, and a turning circle's frames as the load generator sends
//! them.

use std::path::PathBuf;
use std::sync::Arc;
use ugv_fdi::api::AppState;
use ugv_fdi::server::registry::VehicleHandle;
use ugv_fdi::server::store::Database;
use ugv_fdi::server::vehicle::{ActorSeed, Registration};
use ugv_fdi::server::{Server, ServerConfig};
use ugv_fdi::sim::trajectory::Trajectory;
use ugv_fdi::sim::{SimConfig, Simulator};
use ugv_fdi::wire::{VehicleConfig, encode_binary};

/// Samples a frame, as the load generator sends them.
pub const BATCH: usize = 10;

/// A turning circle's samples in frames of [`BATCH`], JSON or 72-byte records.
pub fn frames(binary: bool) -> Vec<Vec<u8>> {
    let mut cfg = SimConfig::new(Trajectory::turning_circle(2.0, 1.0));
    cfg.duration = 3000.0;
    let samples: Vec<_> = Simulator::new(cfg).map(|r| r.sample).collect();
    samples
        .chunks(BATCH)
        .map(|c| {
            if binary {
                encode_binary(c)
            } else {
                serde_json::to_vec(c).unwrap()
            }
        })
        .collect()
}

/// The runtime the server's actors run on: two workers, as on the 2-core machine.
pub fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
}

/// A server on a scratch database (call inside the runtime the actors should run on).
pub struct Bench {
    pub server: Server,
    pub state: AppState,
    dir: PathBuf,
    vehicles: usize,
}

impl Bench {
    pub async fn open(name: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("ugv-fdi-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let cfg = ServerConfig {
            db: Database::Sqlite(dir.join("bench.db")),
            ..ServerConfig::default()
        };
        let server = Server::open(&cfg).await.unwrap();
        let state = server.state();
        Self {
            server,
            state,
            dir,
            vehicles: 0,
        }
    }

    /// A fresh vehicle: each time a log's frames run out, so that time keeps increasing.
    pub fn vehicle(&mut self) -> Arc<VehicleHandle> {
        self.vehicles += 1;
        let n = self.vehicles;
        let config = VehicleConfig::default();
        let detector = config.detector().map_err(Into::into);
        let reg = Registration {
            id: format!("bench{n}"),
            config,
            token_hash: format!("{n:064}"),
            created_at: "2026-12-14T00:00:00Z".into(),
            generation: 0,
        };
        self.state.fleet.spawn(reg, detector, ActorSeed::default())
    }

    pub async fn close(self) {
        drop(self.state);
        self.server.shutdown().await;
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}
