//! The HTTP and WebSocket API under /api/v1, plus /healthz, /metrics and /openapi.json.

mod alarms;
pub mod auth;
mod dashboard;
pub mod error;
pub mod ingest;
mod meta;
mod vehicles;

use crate::alarms::{Command, Hub};
use crate::fleet::Fleet;
use crate::metrics::Metrics;
use crate::store::Store;
use axum::Router;
use axum::extract::DefaultBodyLimit;
use axum::http::StatusCode;
use axum::routing::{get, post, put};
use error::problem;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::{mpsc, watch};

/// Limits and settings of a running server.
#[derive(Debug, Clone)]
pub struct ApiConfig {
    /// `None`: development mode, operator endpoints open.
    pub admin_token: Option<String>,
    pub max_body_bytes: usize,
    pub max_frame_bytes: usize,
    /// WebSocket connections of each kind (ingest, alarm subscribers).
    pub max_connections: u64,
    pub request_timeout: Duration,
    /// A subscriber whose socket takes longer than this to accept one message is closed.
    pub send_timeout: Duration,
}

impl Default for ApiConfig {
    fn default() -> Self {
        Self {
            admin_token: None,
            max_body_bytes: 4 << 20,
            max_frame_bytes: 1 << 20,
            max_connections: 20_000,
            request_timeout: Duration::from_secs(30),
            send_timeout: Duration::from_secs(10),
        }
    }
}

/// The one state object every handler gets.
pub struct Inner {
    pub fleet: Fleet,
    pub store: Store,
    pub alarms: mpsc::Sender<Command>,
    pub hub: Hub,
    pub metrics: Arc<Metrics>,
    pub config: ApiConfig,
    /// Becomes true when the server shuts down; WebSocket loops close with a reason.
    pub shutdown: watch::Receiver<bool>,
    /// Serialises registrations, so that two PUTs of one id cannot both create it.
    pub registry: tokio::sync::Mutex<()>,
}

pub type AppState = Arc<Inner>;

pub fn app(state: AppState) -> Router {
    let body_limit = state.config.max_body_bytes;
    let timeout = state.config.request_timeout;
    let api = Router::new()
        .route("/vehicles", get(vehicles::list))
        .route(
            "/vehicles/{id}",
            put(vehicles::put)
                .get(vehicles::get)
                .delete(vehicles::delete),
        )
        .route("/vehicles/{id}/samples", post(ingest::post_samples))
        .route("/vehicles/{id}/stream", get(ingest::stream))
        .route("/alarms", get(alarms::list))
        .route("/alarms/stream", get(alarms::stream))
        .route("/alarms/{id}/ack", post(alarms::ack))
        .route("/openapi.json", get(meta::openapi));
    Router::new()
        .nest("/api/v1", api)
        .route("/", get(dashboard::index))
        .route("/app.js", get(dashboard::app))
        .route("/style.css", get(dashboard::style))
        .route("/healthz", get(meta::healthz))
        .route("/metrics", get(meta::metrics))
        .route("/openapi.json", get(meta::openapi))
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
        .layer(DefaultBodyLimit::max(body_limit))
        .layer(tower_http::timeout::TimeoutLayer::with_status_code(
            StatusCode::REQUEST_TIMEOUT,
            timeout,
        ))
        .with_state(state)
}

/// Resolves once the server starts shutting down (holding no borrow of the flag).
pub async fn shutting_down(rx: &mut watch::Receiver<bool>) {
    let _ = rx.wait_for(|s| *s).await;
}
