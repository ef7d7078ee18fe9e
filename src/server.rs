//! `serve`: the fleet server. Launches on a given listener with a shutdown future (so tests run
//! it on port 0), and on shutdown closes every WebSocket with a reason and commits every
//! pending alarm before returning.

use crate::alarms::{self, Command};
use crate::api::{self, ApiConfig, Inner};
use crate::fleet::{Fleet, VehicleConfig};
use crate::metrics::Metrics;
use crate::store::Store;
use std::future::Future;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;
use tokio::net::TcpListener;
use tokio::sync::{broadcast, mpsc, watch};

#[derive(Debug, Clone)]
pub struct ServerConfig {
    pub db: PathBuf,
    pub api: ApiConfig,
    /// A vehicle silent for this long is shown stale and raises a `stale` alarm.
    pub stale_after: Duration,
    /// Capacity of the live alarm hub; a subscriber further behind is re-synced from SQLite.
    pub hub_capacity: usize,
}

impl Default for ServerConfig {
    fn default() -> Self {
        Self {
            db: PathBuf::from("ugv-fdi.db"),
            api: ApiConfig::default(),
            stale_after: Duration::from_secs(5),
            hub_capacity: 4096,
        }
    }
}

/// Serves until `shutdown` resolves, then shuts down gracefully.
pub async fn run(
    listener: TcpListener,
    config: ServerConfig,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), String> {
    let store = Store::open(&config.db)
        .await
        .map_err(|e| format!("cannot open the database {}: {e}", config.db.display()))?;
    let metrics = Arc::new(Metrics::default());
    let (alarm_tx, alarm_rx) = mpsc::channel::<Command>(4096);
    let (hub, _) = broadcast::channel(config.hub_capacity);
    let writer = tokio::spawn(alarms::writer(
        store.clone(),
        alarm_rx,
        hub.clone(),
        metrics.clone(),
    ));

    let fleet = Fleet::new(alarm_tx.clone(), metrics.clone());
    let rows = store.vehicles().await.map_err(|e| e.to_string())?;
    for row in rows {
        // A restarted server starts each detector afresh: the vehicle is initializing again.
        let cfg: VehicleConfig = serde_json::from_str(&row.config).unwrap_or_default();
        if let Err(e) = fleet.insert(&row.id, cfg, row.token_hash, row.created_at) {
            tracing::error!(
                "vehicle {} has an invalid stored configuration: {e}",
                row.id
            );
        }
    }

    let (stop_tx, stop_rx) = watch::channel(false);
    let state = Arc::new(Inner {
        fleet,
        store: store.clone(),
        alarms: alarm_tx,
        hub,
        metrics,
        config: config.api.clone(),
        shutdown: stop_rx.clone(),
        registry: tokio::sync::Mutex::new(()),
    });

    let stale_state = state.clone();
    let stale_after = config.stale_after;
    let mut stale_stop = stop_rx.clone();
    let stale = tokio::spawn(async move {
        let mut tick = tokio::time::interval((stale_after / 4).max(Duration::from_millis(50)));
        loop {
            tokio::select! {
                _ = tick.tick() => stale_state.fleet.check_stale(stale_after).await,
                _ = api::shutting_down(&mut stale_stop) => break,
            }
        }
    });

    let app = api::app(state.clone());
    let mut serve_stop = stop_rx.clone();
    let server = axum::serve(listener, app).with_graceful_shutdown(async move {
        api::shutting_down(&mut serve_stop).await;
    });
    tokio::spawn(async move {
        shutdown.await;
        tracing::info!("shutting down");
        let _ = stop_tx.send(true);
    });
    let result = server.await.map_err(|e| e.to_string());

    // Drain: actors finish their queues and send their last events, then the writer commits
    // everything still queued and ends when the last sender is gone.
    let _ = stale.await;
    state.fleet.clear();
    drop(state);
    let _ = writer.await;
    store.close().await;
    result
}
