//! `GET /vehicles/{id}/friction?since=&limit=&cursor=`: the vehicle's friction history, once
//! a minute of streaming, oldest first, a page at a time (the cursor is the last point's time).

use super::AppState;
use super::error::ApiError;
use super::extract::VehiclePath;
use super::extract::Viewer;
use super::page;
use crate::server::clock::unix_millis;
use crate::server::store::FrictionPoint;
use axum::Json;
use axum::extract::rejection::{PathRejection, QueryRejection};
use axum::extract::{Path, Query, State};
use serde::{Deserialize, Serialize};

/// Points a page at most.
const MAX_LIMIT: i64 = 1000;

/// Where a page of the friction history starts, and its size.
#[derive(Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct FrictionQuery {
    /// Points at or after this time (RFC 3339 UTC); the whole history when absent.
    #[param(format = DateTime, pattern = "^[0-9]{4}-[0-9]{2}-[0-9]{2}T[0-9]{2}:[0-9]{2}:[0-9]{2}(\\.[0-9]{1,9})?(Z|\\+00:00)$")]
    since: Option<String>,
    /// Points a page, 100 by default.
    #[param(minimum = 1, maximum = 1000)]
    limit: Option<i64>,
    /// `next_cursor` of the previous page.
    #[param(pattern = "^[0-9]{1,18}$")]
    cursor: Option<String>,
}

/// A page of a vehicle's friction history, oldest first.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct FrictionPage {
    /// The points of this page.
    pub items: Vec<FrictionPoint>,
    /// Pass as `cursor` for the next page; null on the last.
    pub next_cursor: Option<String>,
}

/// The vehicle's friction (β̂ with its standard error, β̄ and its source, the excitation),
/// recorded once a minute while it streams, kept for the retention period.
#[utoipa::path(
    get,
    path = "/vehicles/{id}/friction",
    operation_id = "friction_history",
    extensions(("x-role" = json!("viewer"))),
    tag = "vehicles",
    params(VehiclePath, FrictionQuery),
    responses(
        (status = 200, description = "a page", body = FrictionPage),
        (status = 400, description = "an invalid id, since, limit or cursor"),
        (status = 404, description = "no such vehicle"),
    )
)]
pub async fn history(
    State(state): State<AppState>,
    viewer: Viewer,
    path: Result<Path<VehiclePath>, PathRejection>,
    q: Result<Query<FrictionQuery>, QueryRejection>,
) -> Result<Json<FrictionPage>, ApiError> {
    let Path(VehiclePath { id }) = path?;
    let Query(q) = q?;
    let since_ms = page::since(q.since.as_deref())?.map_or(i64::MIN, unix_millis);
    let limit = page::limit(q.limit, 100, MAX_LIMIT)?;
    // The cursor is the last point's time: the next page starts after it.
    let from = match page::cursor(q.cursor.as_deref())? {
        Some(ms) => ms
            .checked_add(1)
            .ok_or_else(|| ApiError::BadRequest(format!("invalid cursor {ms}")))?
            .max(since_ms),
        None => since_ms,
    };
    viewer.vehicle(&state, &id)?;
    let items = state.store.friction(&id, from, limit).await?;
    let next_cursor = page::next(&items, limit, |p| p.at.0);
    Ok(Json(FrictionPage { items, next_cursor }))
}
