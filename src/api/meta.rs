//! /healthz, /metrics and /openapi.json.

use super::AppState;
use crate::server::dispatch::ClusterHealth;
use crate::server::metrics::Gauges;
use axum::Json;
use axum::extract::State;
use axum::http::{StatusCode, header};
use axum::response::IntoResponse;
use serde::Serialize;
use std::time::{Duration, Instant};

/// A database that does not answer within this is reported unreachable.
const PING_TIMEOUT: Duration = Duration::from_secs(2);

/// `GET /healthz`.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct Health {
    /// `ok`, or `degraded` while the database does not answer.
    pub status: HealthStatus,
    /// Registered vehicles.
    pub vehicles: usize,
    /// The database.
    pub database: DatabaseHealth,
    /// This node of its cluster (`serve --cluster` only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cluster: Option<ClusterHealth>,
}

/// See [`Health`].
#[derive(Debug, Clone, Copy, Serialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum HealthStatus {
    /// Everything answers.
    Ok,
    /// The database does not: detection goes on, nothing new is durable.
    Degraded,
}

/// The database, as the health check saw it.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct DatabaseHealth {
    /// `sqlite` or `postgres`.
    pub backend: &'static str,
    /// It answered a ping within 2 s.
    pub reachable: bool,
    /// How long the ping took, ms.
    pub latency_ms: f64,
    /// Why it is unreachable, in general terms (the details are in the log).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<&'static str>,
}

/// Health: 200 while the database answers, 503 when it does not. Detection goes on without
/// it (alarm changes wait in the alarm log's queue and are retried), but nothing new is
/// durable.
#[utoipa::path(
    get,
    path = "/healthz",
    operation_id = "health",
    tag = "meta",
    security(()),
    responses(
        (status = 200, description = "the server and its database answer", body = Health),
        (status = 503, description = "the database does not answer", body = Health),
    )
)]
pub async fn healthz(State(state): State<AppState>) -> impl IntoResponse {
    let started = Instant::now();
    let ping = tokio::time::timeout(PING_TIMEOUT, state.store.ping()).await;
    let (reachable, error) = match ping {
        Ok(Ok(())) => (true, None),
        Ok(Err(e)) => {
            tracing::warn!("health check: the database did not answer: {e}");
            (false, Some("the database returned an error"))
        }
        Err(_) => (false, Some("the database did not answer in time")),
    };
    let database = DatabaseHealth {
        backend: state.store.pool_status().backend.as_str(),
        reachable,
        latency_ms: started.elapsed().as_secs_f64() * 1e3,
        error,
    };
    let (code, status) = if reachable {
        (StatusCode::OK, HealthStatus::Ok)
    } else {
        (StatusCode::SERVICE_UNAVAILABLE, HealthStatus::Degraded)
    };
    let cluster = state.dispatch.health();
    let body = Health {
        status,
        vehicles: state.fleet.len(),
        database,
        cluster,
    };
    (code, Json(body))
}

/// Prometheus metrics, as OpenMetrics text (what prometheus-client writes and Prometheus reads).
/// Readable without a token: they name no vehicle and no secret.
#[utoipa::path(
    get,
    path = "/metrics",
    operation_id = "metrics",
    tag = "meta",
    security(()),
    responses((status = 200, description = "OpenMetrics text", body = String, content_type = "application/openmetrics-text"))
)]
pub async fn metrics(State(state): State<AppState>) -> impl IntoResponse {
    let text = state.dispatch.render_metrics(Gauges {
        vehicles: state.fleet.len(),
        ingest_connections: state.in_use(&state.ingest_permits),
        subscriber_connections: state.in_use(&state.subscriber_permits),
        pool: state.store.pool_status(),
        max_connections: state.connection_limit,
    });
    (
        [(
            header::CONTENT_TYPE,
            "application/openmetrics-text; version=1.0.0; charset=utf-8",
        )],
        text,
    )
}

/// This document: the OpenAPI 3.1 description of every endpoint (also at
/// `/api/v1/openapi.json`).
#[utoipa::path(
    get,
    path = "/openapi.json",
    operation_id = "openapi",
    tag = "meta",
    security(()),
    responses((status = 200, description = "OpenAPI 3.1 JSON"))
)]
pub async fn openapi() -> impl IntoResponse {
    (
        [(header::CONTENT_TYPE, "application/json")],
        super::openapi::json(),
    )
}
