//! The fleet server: the store, the alarm log (the one writer), one actor per vehicle, and
//! [`run`], which serves the API on a given listener until a shutdown future resolves.
//!
//! Every task (actors, the alarm log, sockets) is tracked; shutdown cancels them, closes every
//! socket with a reason, lets each actor finish its queue, and returns once the alarm log has
//! committed everything it was handed.

pub mod access;
pub(crate) mod actor;
pub mod alarm_log;
pub mod board;
pub mod clock;
pub mod cluster;
pub mod connections;
pub mod deadline;
pub mod dispatch;
pub mod feed;
pub mod histogram;
pub mod metrics;
pub mod notify;
pub mod poll_on_wake;
pub mod recorder;
pub mod records;
pub mod registry;
pub mod ros2;
pub mod saver;
pub mod service;
pub mod silences;
pub mod store;
pub mod vehicle;

use crate::api::{self, ApiConfig, AppState, Inner};
use connections::ConnectionLimits;
use dispatch::{Dispatch, Route, StartError, Startup};
use metrics::Metrics;
use registry::Fleet;
use std::future::Future;
use std::sync::Arc;
use std::time::Duration;
use store::{Database, Store, StoreError};
use tokio::net::TcpListener;
use tokio::sync::{Semaphore, broadcast, mpsc};
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;
use vehicle::ActorContext;

/// How the server runs.
#[derive(Debug, Clone)]
pub struct ServerConfig {
    /// Where the alarm history and the vehicles are kept.
    pub db: Database,
    /// Connections in the database pool.
    pub db_pool: u32,
    /// Apply pending migrations at start (otherwise refuse to start until they are applied).
    pub migrate: bool,
    /// Limits and settings of the API.
    pub api: ApiConfig,
    /// Limits of the connection layer (connections, header and idle timeouts).
    pub connections: ConnectionLimits,
    /// A vehicle silent for this long is shown stale and raises a `stale` alarm.
    pub stale_after: Duration,
    /// Capacity of the live alarm hub; a subscriber further behind is re-synced from the store.
    pub hub_capacity: usize,
    /// Capacity of each vehicle's mailbox, in batches.
    pub vehicle_queue: usize,
    /// Capacity of the alarm log's inbox, in changes.
    pub alarm_queue: usize,
    /// Where alarms are sent (Alertmanager, webhooks).
    pub notify: notify::NotifyConfig,
    /// A node of a cluster (`serve --cluster`), or the single server.
    pub cluster: Option<cluster::ClusterConfig>,
    /// How often a single server saves each streaming vehicle's detector (and it does once
    /// more at shutdown), so that a restart goes on watching.
    pub snapshot_every: Duration,
    /// How often each streaming vehicle's friction is recorded in the history.
    pub friction_every: Duration,
    /// How long the friction history is kept.
    pub friction_retention: Duration,
    /// Take bound vehicles' ROS 2 topics from Zenoh, and publish their diagnostics there.
    pub zenoh: Option<ros2::ZenohConfig>,
}

impl Default for ServerConfig {
    fn default() -> Self {
        Self {
            db: Database::Sqlite("ugv-fdi.db".into()),
            db_pool: store::DEFAULT_POOL_SIZE,
            migrate: true,
            api: ApiConfig::default(),
            connections: ConnectionLimits::default(),
            stale_after: Duration::from_secs(5),
            hub_capacity: 4096,
            vehicle_queue: 64,
            alarm_queue: 4096,
            notify: notify::NotifyConfig {
                alertmanager_resend: Duration::from_secs(60),
                ..notify::NotifyConfig::default()
            },
            cluster: None,
            snapshot_every: Duration::from_secs(5),
            friction_every: Duration::from_secs(60),
            friction_retention: Duration::from_secs(90 * 86_400),
            zenoh: None,
        }
    }
}

/// Why the server could not start or stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum ServerError {
    /// The database could not be opened or read.
    #[error("database {database}: {source}")]
    Store {
        /// Which (its password hidden).
        database: Database,
        /// What failed.
        source: StoreError,
    },
    /// Serving failed.
    #[error("serving: {0}")]
    Io(#[from] std::io::Error),
    /// The notifications cannot be set up.
    #[error(transparent)]
    Notify(#[from] notify::NotifyError),
    /// The cluster could not be joined.
    #[error("cluster: {0}")]
    Cluster(#[from] cluster::ClusterError),
    /// The nodes of a cluster share one history.
    #[error(transparent)]
    Zenoh(#[from] ros2::ZenohError),
    #[error("a cluster keeps its history in PostgreSQL: --db postgres://..., not {0}")]
    ClusterNeedsPostgres(Database),
}

/// A server that has opened its store, restored its vehicles and started its actors and
/// alarm log, but serves nothing yet: [`Server::serve`] does, and tests drive
/// [`Server::state`] through [`api::app`] with `oneshot`.
pub struct Server {
    state: AppState,
    store: Store,
    header_timeout: Duration,
    tasks: TaskTracker,
    cancel: CancellationToken,
}

impl Server {
    /// Opens the store (applying migrations), restores every registered vehicle and starts
    /// the alarm log.
    pub async fn open(config: &ServerConfig) -> Result<Self, ServerError> {
        let store = if config.migrate {
            Store::open(&config.db, config.db_pool).await
        } else {
            Store::open_migrated(&config.db, config.db_pool).await
        }
        .map_err(|source| ServerError::Store {
            database: config.db.clone(),
            source,
        })?;
        let route = route(config, &store).await?;
        let mut metrics = Metrics::default();
        metrics.watch_store(&store);
        route.register_metrics(&mut metrics);
        let core = Core::start(config, &store, route, Arc::new(metrics)).await?;
        let (tasks, cancel) = (core.tasks.clone(), core.cancel.clone());
        Ok(Self {
            state: core.serving(config, &store),
            store,
            header_timeout: config.connections.header_timeout,
            tasks,
            cancel,
        })
    }

    /// The state every handler shares.
    pub fn state(&self) -> AppState {
        self.state.clone()
    }

    /// Serves on `listener` until `shutdown` resolves, then shuts down.
    pub async fn serve(
        self,
        listener: TcpListener,
        shutdown: impl Future<Output = ()> + Send + 'static,
    ) -> Result<(), ServerError> {
        let app = api::app(self.state.clone());
        let stop = self.cancel.clone();
        let dispatch = self.state.dispatch.clone();
        self.tasks.spawn(async move {
            tokio::select! {
                _ = shutdown => {
                    tracing::info!("shutting down");
                    // Partitions are handed over while the actors still run.
                    dispatch.leave().await;
                    stop.cancel();
                }
                _ = stop.cancelled() => {}
            }
        });
        let served = connections::accept_loop(
            listener,
            app,
            self.state.connection_limit,
            self.header_timeout,
            self.state.metrics.clone(),
            self.tasks.clone(),
            self.cancel.clone(),
        )
        .await;
        self.shutdown().await;
        Ok(served?)
    }

    /// Closes every socket with a reason, lets each actor finish its queue and hand over its
    /// last changes, and returns once the alarm log has committed everything.
    pub async fn shutdown(self) {
        self.state.dispatch.leave().await;
        self.cancel.cancel();
        self.state.fleet.clear();
        drop(self.state);
        self.tasks.close();
        self.tasks.wait().await;
        self.store.close().await;
    }
}

/// This node alone, or a node of the cluster `config.cluster` names (its name, when not
/// given, the one the database keeps for its nodes).
async fn route(config: &ServerConfig, store: &Store) -> Result<Route, ServerError> {
    let Some(c) = &config.cluster else {
        return Ok(Route::Local);
    };
    if !matches!(config.db, Database::Postgres(_)) {
        return Err(ServerError::ClusterNeedsPostgres(config.db.clone()));
    }
    let mut c = c.clone();
    if c.name.is_none() {
        // The nodes of one database share one name; another database, another.
        let mut id = [0u8; 4];
        getrandom::fill(&mut id).map_err(|e| std::io::Error::other(e.to_string()))?;
        let candidate = format!("ugv-fdi-{}", hex::encode(id));
        let name = store.cluster_name(&candidate).await;
        c.name = Some(name.map_err(|source| ServerError::Store {
            database: config.db.clone(),
            source,
        })?);
    }
    Ok(Route::Cluster(Arc::new(
        cluster::Cluster::connect(c).await?,
    )))
}

/// What runs before anything is served: the alarm log, the notifications, the saver, and the
/// fleet behind its dispatch, with every vehicle brought.
struct Core {
    fleet: Arc<Fleet>,
    dispatch: Arc<Dispatch>,
    alarms: alarm_log::Inbox,
    hub: alarm_log::Hub,
    metrics: Arc<Metrics>,
    tokens: Arc<access::Tokens>,
    silences: Arc<silences::Silences>,
    services: Arc<service::Services>,
    tasks: TaskTracker,
    cancel: CancellationToken,
}

impl Core {
    async fn start(
        config: &ServerConfig,
        store: &Store,
        route: Route,
        metrics: Arc<Metrics>,
    ) -> Result<Self, ServerError> {
        let local = matches!(route, Route::Local);
        let cancel = CancellationToken::new();
        let tasks = TaskTracker::new();
        let (alarms, alarm_rx) = mpsc::channel(config.alarm_queue);
        let (hub, _) = broadcast::channel(config.hub_capacity);
        // What this node commits, for the cluster to relay: the log awaits no relay.
        let (committed, relayed) = broadcast::channel(config.hub_capacity);
        let store_error = |source| ServerError::Store {
            database: config.db.clone(),
            source,
        };
        let services = service::Services::load(store.clone())
            .await
            .map_err(store_error)?;
        let silences = silences::Silences::load(store.clone(), services.clone())
            .await
            .map_err(store_error)?;
        tasks.spawn(silences.clone().run(cancel.clone()));
        notify::spawn(
            &config.notify,
            &hub,
            store,
            &silences,
            &metrics,
            &tasks,
            &cancel,
        )
        .await?;
        let outlets = alarm_log::Outlets {
            hub: hub.clone(),
            committed,
        };
        let log = alarm_log::run(
            store.clone(),
            alarm_rx,
            outlets,
            metrics.clone(),
            cancel.clone(),
        );
        tasks.spawn(log);
        // A single node saves each detector, so that a restart goes on watching; every node
        // records its vehicles' friction.
        let schedule = saver::Schedule {
            snapshot_every: local.then_some(config.snapshot_every),
            friction_every: config.friction_every,
            friction_retention: config.friction_retention,
        };
        let (saver, run) = saver::Saver::new(store.clone(), schedule);
        tasks.spawn(run);
        let fleet = Arc::new(Fleet::new(ActorContext {
            alarms: alarms.clone(),
            metrics: metrics.clone(),
            tasks: tasks.clone(),
            cancel: cancel.clone(),
            stale_after: config.stale_after,
            queue: config.vehicle_queue,
            node: config.cluster.as_ref().map(|c| c.node_id.clone()),
            saver: Some(saver),
        }));
        let dispatch = Dispatch::new(
            fleet.clone(),
            store.clone(),
            metrics.clone(),
            cancel.clone(),
            route,
        );
        let dispatch = Arc::new(dispatch);
        let startup = Startup {
            hub: hub.clone(),
            committed: relayed,
            tasks: tasks.clone(),
        };
        dispatch.start(startup).await.map_err(|e| match e {
            StartError::Store(source) => ServerError::Store {
                database: config.db.clone(),
                source,
            },
            StartError::Cluster(e) => ServerError::Cluster(e),
        })?;
        tasks.spawn(services.clone().run(fleet.clone(), cancel.clone()));
        let tokens = access::Tokens::load(store.clone())
            .await
            .map_err(store_error)?;
        tasks.spawn(tokens.clone().run(cancel.clone()));
        if let Some(z) = &config.zenoh {
            let session = ros2::open(z).await?;
            let bridge = ros2::Bridge::new(
                session,
                dispatch.clone(),
                store.clone(),
                metrics.clone(),
                tasks.clone(),
                cancel.clone(),
            );
            tasks.spawn(bridge.run(hub.subscribe()));
        }
        Ok(Self {
            fleet,
            dispatch,
            alarms,
            hub,
            metrics,
            tokens,
            silences,
            services,
            tasks,
            cancel,
        })
    }

    /// The state every handler shares, with the dashboard's board task started.
    fn serving(self, config: &ServerConfig, store: &Store) -> AppState {
        // Each kind of WebSocket fits under the global limit, or its own cap would never bite.
        let connection_limit = config.connections.resolved_max();
        let mut api_config = config.api.clone();
        api_config.max_connections = api_config.max_connections.min(connection_limit);
        let max = api_config.max_connections;
        let boards = Arc::new(board::BoardHub::default());
        self.tasks.spawn(board::run(
            self.fleet.clone(),
            store.clone(),
            self.hub.clone(),
            boards.clone(),
            self.cancel.clone(),
        ));
        Arc::new(Inner {
            fleet: self.fleet,
            dispatch: self.dispatch,
            boards,
            store: store.clone(),
            alarms: self.alarms,
            hub: self.hub,
            metrics: self.metrics,
            tokens: self.tokens,
            silences: self.silences,
            services: self.services,
            failed_logins: Default::default(),
            ingest_permits: Arc::new(Semaphore::new(max)),
            subscriber_permits: Arc::new(Semaphore::new(max)),
            config: api_config,
            connection_limit,
            tasks: self.tasks,
            cancel: self.cancel,
        })
    }
}

/// Serves until `shutdown` resolves, then shuts down gracefully.
pub async fn run(
    listener: TcpListener,
    config: ServerConfig,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), ServerError> {
    Server::open(&config).await?.serve(listener, shutdown).await
}
