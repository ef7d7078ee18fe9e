//! The HTTP and WebSocket API under /api/v1, plus /healthz, /metrics, /openapi.json and the
//! dashboard. [`app`] builds the router on the one state object, so that tests drive it with
//! `oneshot` as well as over a real socket.

mod alarms;
mod audit;
mod dashboard;
pub mod error;
pub mod extract;
mod fleet;
mod fleet_view;
mod foxglove;
mod friction;
mod ingest;
mod meta;
pub mod openapi;
mod page;
mod remarks;
mod service;
mod silences;
mod socket;
#[cfg(test)]
mod testing;
pub mod tokens;
mod vehicle_query;
mod vehicles;

pub use crate::server::dispatch::{Frame, FrameFailure, frame};
pub use ingest::encode_ack;

use crate::server::access::{FailedLogins, Tokens};
use crate::server::alarm_log::{Hub, Inbox};
use crate::server::board::BoardHub;
use crate::server::dispatch::Dispatch;
use crate::server::metrics::Metrics;
use crate::server::registry::Fleet;
use crate::server::service::Services;
use crate::server::silences::Silences;
use crate::server::store::Store;
use axum::Router;
use axum::extract::DefaultBodyLimit;
use axum::http::StatusCode;
use axum::routing::get;
use error::problem;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::Semaphore;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;
use utoipa::OpenApi;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// Limits and settings of a running server.
#[derive(Debug, Clone)]
pub struct ApiConfig {
    /// The bootstrap admin token. `None`: development mode, where a request without a
    /// token (or with one that is not ours) acts as the bootstrap admin.
    pub admin_token: Option<String>,
    pub max_body_bytes: usize,
    pub max_frame_bytes: usize,
    /// WebSocket connections of each kind (ingest, alarm subscribers).
    pub max_connections: usize,
    pub request_timeout: Duration,
    /// A subscriber whose socket takes longer than this to accept one message is closed.
    pub send_timeout: Duration,
    /// Origins besides the server's own from which a browser may pass `?access_token=` (for
    /// example Foxglove's web app, `https://app.foxglove.dev`).
    pub allowed_origins: Vec<String>,
}

impl Default for ApiConfig {
    fn default() -> Self {
        Self {
            admin_token: None,
            max_body_bytes: 4 << 20,
            max_frame_bytes: 1 << 20,
            max_connections: 20_000,
            request_timeout: Duration::from_secs(30),
            send_timeout: Duration::from_secs(5),
            allowed_origins: Vec::new(),
        }
    }
}

/// The one state object every handler gets.
pub struct Inner {
    /// The registry of vehicles and their actors.
    pub fleet: Arc<Fleet>,
    /// Where samples, registrations and deletions go: this node or its cluster.
    pub dispatch: Arc<Dispatch>,
    /// The fleet read every tick for the operator's view.
    pub boards: Arc<BoardHub>,
    /// Vehicles and the alarm history.
    pub store: Store,
    /// The alarm log's inbox (acknowledgements).
    pub alarms: Inbox,
    /// Committed alarm events, live.
    pub hub: Hub,
    /// Counters.
    pub metrics: Arc<Metrics>,
    /// The named operator tokens.
    pub tokens: Arc<Tokens>,
    /// The silences not yet over.
    pub silences: Arc<Silences>,
    /// Vehicles' service states.
    pub services: Arc<Services>,
    /// Failed authentications already audited (one row a token and a minute).
    pub failed_logins: FailedLogins,
    /// Vehicle streams still allowed (a permit per open stream).
    pub ingest_permits: Arc<Semaphore>,
    /// Alarm subscriptions still allowed.
    pub subscriber_permits: Arc<Semaphore>,
    /// Limits and settings.
    pub config: ApiConfig,
    /// Open client connections at most (the connection layer's limit).
    pub connection_limit: usize,
    /// Every socket task is tracked here, so that shutdown waits for it.
    pub tasks: TaskTracker,
    /// Cancelled at shutdown: WebSocket loops close with a reason.
    pub cancel: CancellationToken,
}

impl Inner {
    /// Open connections of a kind: its permits in use.
    fn in_use(&self, permits: &Semaphore) -> usize {
        self.config
            .max_connections
            .saturating_sub(permits.available_permits())
    }
}

/// What every handler extracts with `State`.
pub type AppState = Arc<Inner>;

/// Every documented route, each registered with its description, so that no route goes
/// undocumented ([`openapi`]).
fn routes() -> OpenApiRouter<AppState> {
    let api = OpenApiRouter::new()
        .routes(routes!(vehicles::list))
        .routes(routes!(vehicles::put, vehicles::get, vehicles::delete))
        .routes(routes!(vehicles::recent))
        .routes(routes!(service::set))
        .routes(routes!(friction::history))
        .routes(routes!(fleet::summary))
        .routes(routes!(fleet::stream))
        .routes(routes!(ingest::post_samples))
        .routes(routes!(ingest::stream))
        .routes(routes!(alarms::list))
        .routes(routes!(alarms::stream))
        .routes(routes!(alarms::get))
        .routes(routes!(alarms::ack))
        .routes(routes!(remarks::note))
        .routes(routes!(remarks::assign))
        .routes(routes!(silences::create, silences::list))
        .routes(routes!(silences::end))
        .routes(routes!(tokens::create, tokens::list))
        .routes(routes!(tokens::revoke))
        .routes(routes!(tokens::whoami))
        .routes(routes!(audit::list))
        // The description's own second address, documented once, at /openapi.json.
        .route("/openapi.json", get(meta::openapi));
    OpenApiRouter::with_openapi(openapi::ApiDoc::openapi())
        .nest("/api/v1", api)
        .routes(routes!(foxglove::foxglove))
        .routes(routes!(meta::healthz))
        .routes(routes!(meta::metrics))
        .routes(routes!(meta::openapi))
}

/// The whole router on its state.
pub fn app(state: AppState) -> Router {
    let body_limit = state.config.max_body_bytes;
    let timeout = state.config.request_timeout;
    let (documented, _) = routes().split_for_parts();
    documented
        .route("/", get(dashboard::index))
        .route("/app.js", get(dashboard::app))
        .route("/map.js", get(dashboard::map))
        .route("/style.css", get(dashboard::style))
        .fallback(|| async {
            problem(
                StatusCode::NOT_FOUND,
                "not-found",
                "Not found",
                "no such endpoint",
            )
        })
        .method_not_allowed_fallback(|| async {
            problem(
                StatusCode::METHOD_NOT_ALLOWED,
                "method-not-allowed",
                "Method not allowed",
                "this endpoint does not take that method",
            )
        })
        .layer(axum::middleware::from_fn_with_state(
            state.clone(),
            audit::record,
        ))
        .layer(DefaultBodyLimit::max(body_limit))
        .layer(tower_http::timeout::TimeoutLayer::with_status_code(
            StatusCode::REQUEST_TIMEOUT,
            timeout,
        ))
        .with_state(state)
}
