//! The operator's view of the whole fleet: `GET /fleet/summary` and the live `GET
//! /fleet/stream` ([`super::fleet_view`] runs each stream).

use super::AppState;
use super::error::ApiError;
use super::extract::{AccessToken, Viewer};
use super::fleet_view;
use super::socket;
use crate::server::board::FleetSummary;
use axum::Json;
use axum::extract::rejection::QueryRejection;
use axum::extract::ws::WebSocketUpgrade;
use axum::extract::ws::rejection::WebSocketUpgradeRejection;
use axum::extract::{Query, State};
use axum::response::Response;
use serde::Deserialize;

/// How many vehicles are in each state and which alarms are active: the first thing an
/// operator asks.
#[utoipa::path(
    get,
    path = "/fleet/summary",
    operation_id = "fleet_summary",
    extensions(("x-role" = json!("viewer"))),
    tag = "fleet",
    responses(
        (status = 200, description = "counts per state and per active alarm kind, and the oldest unacknowledged alarm", body = FleetSummary),
        (status = 503, description = "the database is unavailable"),
    )
)]
pub async fn summary(
    State(state): State<AppState>,
    viewer: Viewer,
) -> Result<Json<FleetSummary>, ApiError> {
    let scope = &viewer.caller.scope;
    let alarms = state
        .store
        .alarm_overview(scope.as_prefix().unwrap_or(""))
        .await?;
    let states: Vec<_> = state
        .fleet
        .all()
        .iter()
        .filter(|h| scope.admits(&h.id))
        .map(|h| h.with_status(|s| s.state))
        .collect();
    Ok(Json(FleetSummary::new(states, alarms)))
}

/// Where a fleet stream resumes.
#[derive(Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
pub struct FleetStreamQuery {
    /// The `seq` of the last message taken before a disconnect: the changes since are sent
    /// instead of the whole fleet, when that board is still held (about 2 s).
    #[param(minimum = 0)]
    since: Option<i64>,
}

/// The live fleet (WebSocket, JSON text). The server sends `hello`, then `summary` whenever
/// the counts change; after `{"type": "subscribe", "fleet": true}`, `states` (every state
/// change, within 100 ms) and `positions` (every vehicle that moved, at the fleet interval);
/// for the `ids` and `focus` of a subscription, `vehicles` (status deltas at the interval, and
/// at once on a state change).
#[utoipa::path(
    get,
    path = "/fleet/stream",
    operation_id = "stream_fleet",
    extensions(("x-role" = json!("viewer"))),
    tag = "fleet",
    params(FleetStreamQuery, AccessToken),
    responses(
        (status = 101, description = "switching protocols"),
        (status = 400, description = "an invalid since"),
        (status = 403, description = "`access_token` from another origin"),
        (status = 426, description = "a plain request: this endpoint speaks WebSocket only"),
        (status = 503, description = "too many subscribers"),
    )
)]
pub async fn stream(
    State(state): State<AppState>,
    viewer: Viewer,
    q: Result<Query<FleetStreamQuery>, QueryRejection>,
    ws: Result<WebSocketUpgrade, WebSocketUpgradeRejection>,
) -> Result<Response, ApiError> {
    let Query(q) = q?;
    let since = match q.since {
        Some(s) if s < 0 => {
            return Err(ApiError::BadRequest("since must be non-negative".into()));
        }
        s => s.map(|s| s as u64),
    };
    let ws = ws?;
    let permit = state
        .subscriber_permits
        .clone()
        .try_acquire_owned()
        .map_err(|_| ApiError::Unavailable("too many subscribers".into()))?;
    let tasks = state.tasks.clone();
    let max = state.config.max_frame_bytes;
    Ok(socket::configure(ws, max).on_upgrade(move |ws| {
        tasks.track_future(fleet_view::run(state, ws, since, permit, viewer.0.caller))
    }))
}
