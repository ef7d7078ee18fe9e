//! `serve`: run the fleet server until SIGINT or SIGTERM.

use super::CliError;
use crate::server::cluster::ClusterConfig;
use crate::server::connections::ConnectionLimits;
use crate::server::notify::NotifyConfig;
use crate::server::store::{DEFAULT_POOL_SIZE, Database};
use crate::server::{self, ServerConfig};
use clap::Args;
use std::net::SocketAddr;
use std::time::Duration;

#[derive(Args, Debug)]
pub struct ServeArgs {
    /// Address to listen on.
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub bind: SocketAddr,
    /// The database: a SQLite file (created if missing), sqlite://PATH, or
    /// postgres://USER[:PASSWORD]@HOST:PORT/DB.
    #[arg(
        long,
        env = "UGV_FDI_DB",
        hide_env_values = true,
        default_value = "ugv-fdi.db"
    )]
    pub db: Database,
    /// Connections in the database pool (PostgreSQL's max_connections must cover every
    /// server's pool).
    #[arg(long, default_value_t = DEFAULT_POOL_SIZE, value_parser = clap::value_parser!(u32).range(1..=1000))]
    pub db_pool: u32,
    /// Refuse to start while migrations are pending, instead of applying them (apply them
    /// with `ugv-fdi migrate --apply`).
    #[arg(long)]
    pub no_migrate: bool,
    /// Operator token; without one (and without UGV_FDI_ADMIN_TOKEN) the server runs in
    /// development mode: operator endpoints open, loopback only.
    #[arg(long, env = "UGV_FDI_ADMIN_TOKEN", hide_env_values = true)]
    pub admin_token: Option<String>,
    /// Seconds without samples after which a vehicle is stale.
    #[arg(long, default_value_t = 5.0)]
    pub stale_after: f64,
    /// Seconds between the points of each streaming vehicle's friction history.
    #[arg(long, default_value_t = 60.0)]
    pub friction_every: f64,
    /// Days the friction history is kept.
    #[arg(long, default_value_t = 90.0)]
    pub friction_retention_days: f64,
    /// Open client connections at most, WebSockets included; more are closed at once.
    /// Default: the descriptor limit (raised to its hard value) less 256.
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=10_000_000))]
    pub max_connections: Option<u64>,
    /// Seconds a connection has to deliver a request's headers, from its start or from the
    /// previous response (so also the idle keep-alive timeout).
    #[arg(long, default_value_t = 10.0)]
    pub header_timeout: f64,
    /// Seconds a WebSocket peer has to take each message (an ack, an alarm, a pong) before
    /// it is closed as not reading.
    #[arg(long, default_value_t = 5.0)]
    pub send_timeout: f64,
    /// Alertmanager's base URL (e.g. http://127.0.0.1:9093): every active alarm is an alert
    /// there, resolved when the alarm clears.
    #[arg(long)]
    pub alertmanager: Option<String>,
    /// Seconds between re-sends of every active alert to Alertmanager.
    #[arg(long, default_value_t = 60.0)]
    pub alertmanager_resend: f64,
    /// POST every alarm event to this URL, signed (X-Ugv-Fdi-Signature: sha256=HMAC of the
    /// body under UGV_FDI_WEBHOOK_SECRET), in order, retried until taken. Repeatable.
    #[arg(long)]
    pub webhook: Vec<String>,
    /// The key of the webhooks' signature.
    #[arg(long, env = "UGV_FDI_WEBHOOK_SECRET", hide_env_values = true)]
    pub webhook_secret: Option<String>,
    /// An origin besides the server's own from which a browser may pass `?access_token=` on
    /// a WebSocket, e.g. https://app.foxglove.dev for Foxglove's web app. Repeatable.
    #[arg(long)]
    pub allow_origin: Vec<String>,
    /// The dashboard's address as operators reach it, for the links in notifications
    /// (default: http://BIND/).
    #[arg(long)]
    pub public_url: Option<String>,
    /// Run as a node of a cluster on this NATS JetStream server (nats://HOST:PORT), with the
    /// other nodes on the same --db (PostgreSQL). Any node takes any vehicle.
    #[arg(long, value_name = "NATS_URL")]
    pub cluster: Option<String>,
    /// This node's name in the cluster (unique; A-Z a-z 0-9 _ -).
    #[arg(long, requires = "cluster")]
    pub node_id: Option<String>,
    /// Partitions of the fleet; every node of a cluster must agree.
    #[arg(long, default_value_t = 64, requires = "cluster", value_parser = clap::value_parser!(u32).range(1..=4096))]
    pub partitions: u32,
    /// Names the cluster's stream, buckets and subjects (`[A-Za-z0-9_-]`, at most 32), so
    /// that clusters can share a NATS. Default: a name the database's first node chose and
    /// keeps in the database, so that the nodes of one database always agree.
    #[arg(long, requires = "cluster")]
    pub cluster_name: Option<String>,
    /// Seconds a partition's lease lasts unrenewed: how long a dead node's vehicles wait.
    #[arg(long, default_value_t = 6.0, requires = "cluster")]
    pub lease_ttl: f64,
    /// Seconds between snapshots of each vehicle's detector: on a single server, saved in the
    /// database (and once more at shutdown), so that a restart, even after a crash, goes on
    /// watching from the last; in a cluster, how much a new owner replays.
    #[arg(long, default_value_t = 5.0)]
    pub snapshot_every: f64,
    /// Seconds the samples stream keeps samples: how long a partition may go unprocessed
    /// without losing any, and a vehicle stay silent and still resume exactly. Applies when
    /// the stream is created.
    #[arg(long, default_value_t = 3600.0, requires = "cluster")]
    pub retention: f64,
    /// Take the ROS 2 topics of vehicles registered with `ros2` from Zenoh, and publish their
    /// diagnostics there.
    #[command(flatten)]
    pub zenoh: super::ros2::ZenohArgs,
}

pub fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let _ = tracing_subscriber::fmt().with_env_filter(filter).try_init();
}

/// Logging for commands whose own output is the point (`demo`): warnings only by default.
pub fn init_logging_quiet() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn"));
    let _ = tracing_subscriber::fmt().with_env_filter(filter).try_init();
}

/// Resolves on SIGINT (Ctrl-C) or SIGTERM.
pub async fn signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! { _ = ctrl_c => {}, _ = term => {} }
}

/// The server configuration of these arguments, refusing development mode off loopback.
pub fn config(a: &ServeArgs) -> Result<ServerConfig, CliError> {
    let token = a.admin_token.clone().filter(|t| !t.is_empty());
    if token.is_none() && !a.bind.ip().is_loopback() {
        return Err(CliError::Usage(format!(
            "no admin token (--admin-token or UGV_FDI_ADMIN_TOKEN): development mode may only bind to loopback, not {}",
            a.bind
        )));
    }
    if !(a.friction_retention_days.is_finite()
        && (0.001..=36_500.0).contains(&a.friction_retention_days))
    {
        return Err(CliError::Usage(format!(
            "--friction-retention-days must be 0.001 to 36500; got {}",
            a.friction_retention_days
        )));
    }
    if !(a.stale_after.is_finite() && a.stale_after > 0.0) {
        return Err(CliError::Usage("--stale-after must be positive".into()));
    }
    for (flag, v) in [
        ("--header-timeout", a.header_timeout),
        ("--send-timeout", a.send_timeout),
        ("--alertmanager-resend", a.alertmanager_resend),
        ("--snapshot-every", a.snapshot_every),
        ("--friction-every", a.friction_every),
    ] {
        if !(v.is_finite() && (0.1..=3600.0).contains(&v)) {
            return Err(CliError::Usage(format!(
                "{flag} must be 0.1 to 3600 seconds; got {v}"
            )));
        }
    }
    let mut c = ServerConfig {
        db: a.db.clone(),
        db_pool: a.db_pool,
        migrate: !a.no_migrate,
        stale_after: Duration::from_secs_f64(a.stale_after),
        snapshot_every: Duration::from_secs_f64(a.snapshot_every),
        friction_every: Duration::from_secs_f64(a.friction_every),
        friction_retention: Duration::from_secs_f64(a.friction_retention_days * 86_400.0),
        connections: ConnectionLimits {
            max: a.max_connections.map(|m| m as usize),
            header_timeout: Duration::from_secs_f64(a.header_timeout),
        },
        ..ServerConfig::default()
    };
    c.api.admin_token = token;
    c.api.send_timeout = Duration::from_secs_f64(a.send_timeout);
    for o in &a.allow_origin {
        if !(o.starts_with("http://") || o.starts_with("https://")) || o.ends_with('/') {
            return Err(CliError::Usage(format!(
                "--allow-origin takes an origin such as https://app.foxglove.dev, not {o:?}"
            )));
        }
    }
    c.api.allowed_origins = a.allow_origin.clone();
    c.notify = NotifyConfig {
        alertmanager: a.alertmanager.clone(),
        alertmanager_resend: Duration::from_secs_f64(a.alertmanager_resend),
        webhooks: a.webhook.clone(),
        webhook_secret: a.webhook_secret.clone(),
        public_url: a
            .public_url
            .clone()
            .unwrap_or_else(|| format!("http://{}/", a.bind)),
    };
    c.notify
        .validate()
        .map_err(|e| CliError::Usage(e.to_string()))?;
    c.cluster = cluster_config(a)?;
    c.zenoh = a.zenoh.config()?;
    Ok(c)
}

fn cluster_config(a: &ServeArgs) -> Result<Option<ClusterConfig>, CliError> {
    let Some(url) = &a.cluster else {
        return Ok(None);
    };
    let Some(node) = &a.node_id else {
        return Err(CliError::Usage("--cluster needs --node-id NAME".into()));
    };
    if !matches!(a.db, Database::Postgres(_)) {
        return Err(CliError::Usage(
            "--cluster needs --db postgres://...: the nodes share one history".into(),
        ));
    }
    for (flag, v) in [
        ("--lease-ttl", a.lease_ttl),
        ("--snapshot-every", a.snapshot_every),
    ] {
        if !(v.is_finite() && (0.3..=600.0).contains(&v)) {
            return Err(CliError::Usage(format!(
                "{flag} must be 0.3 to 600 seconds; got {v}"
            )));
        }
    }
    let mut c = ClusterConfig::new(url, node);
    c.name = a.cluster_name.clone();
    c.partitions = a.partitions;
    c.lease_ttl = Duration::from_secs_f64(a.lease_ttl);
    c.snapshot_every = Duration::from_secs_f64(a.snapshot_every);
    if !(a.retention.is_finite() && (60.0..=365.0 * 86_400.0).contains(&a.retention)) {
        return Err(CliError::Usage(format!(
            "--retention must be 60 s to a year; got {}",
            a.retention
        )));
    }
    c.retention = Duration::from_secs_f64(a.retention);
    Ok(Some(c))
}

pub fn serve(a: &ServeArgs) -> Result<(), CliError> {
    init_logging();
    let cfg = config(a)?;
    super::runtime()?.block_on(async {
        let listener = tokio::net::TcpListener::bind(a.bind)
            .await
            .map_err(|e| CliError::Usage(format!("cannot listen on {}: {e}", a.bind)))?;
        if cfg.api.admin_token.is_none() {
            tracing::warn!(
                "development mode: no admin token, operator endpoints are open (loopback only)"
            );
        }
        // The address bound, port 0 resolved: what a supervisor or a test reads to connect.
        let bound = listener.local_addr().unwrap_or(a.bind);
        tracing::info!("listening on http://{bound} (database {})", cfg.db);
        Ok(server::run(listener, cfg, signal()).await?)
    })
}
