//! `PUT /vehicles/{id}/service`: whether a vehicle is expected to work. In maintenance its
//! alarms are silenced (and the dashboard greys it); retired it raises no stale alarm; back in
//! service its detector starts afresh, friction baseline and all.

use super::AppState;
use super::error::ApiError;
use super::extract::{JsonObject, Operator, VehiclePath};
use crate::server::access::now_ms;
use crate::server::clock::format_unix_millis;
use crate::server::service::ServiceRow;
use crate::server::vehicle::ServiceState;
use axum::Json;
use axum::extract::rejection::PathRejection;
use axum::extract::{Path, State};
use serde::{Deserialize, Serialize};

/// A service state to set.
#[derive(Debug, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ServiceBody {
    /// The state.
    pub state: ServiceState,
    /// Why: at most 2000 characters.
    #[schema(max_length = 2000, required = false)]
    pub comment: Option<String>,
}

/// A vehicle's service state.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct Service {
    /// The vehicle.
    pub vehicle: String,
    /// Its state.
    pub state: ServiceState,
    /// Why.
    pub comment: Option<String>,
    /// Who set it.
    pub set_by: String,
    /// Since when.
    pub since: String,
}

/// Put a vehicle in service, in maintenance (its alarms silenced) or out of use (retired: no
/// stale alarm). Back in service, its detector starts afresh from its registration.
#[utoipa::path(
    put,
    path = "/vehicles/{id}/service",
    operation_id = "set_service",
    extensions(("x-role" = json!("operator"))),
    tag = "vehicles",
    params(VehiclePath),
    request_body = ServiceBody,
    responses(
        (status = 200, description = "set", body = Service),
        (status = 400, description = "an invalid id, state or comment"),
        (status = 404, description = "no such vehicle"),
    )
)]
pub async fn set(
    State(state): State<AppState>,
    operator: Operator,
    path: Result<Path<VehiclePath>, PathRejection>,
    body: Result<JsonObject<ServiceBody>, ApiError>,
) -> Result<Json<Service>, ApiError> {
    let Path(VehiclePath { id }) = path?;
    let JsonObject(b) = body?;
    if b.comment.as_ref().is_some_and(|c| c.chars().count() > 2000) {
        return Err(ApiError::BadRequest(
            "comment is limited to 2000 characters".into(),
        ));
    }
    operator.vehicle(&state, &id)?;
    let row = ServiceRow {
        vehicle: id.to_string(),
        state: b.state,
        comment: b.comment,
        set_by: operator.caller.name.clone(),
        since_ms: now_ms(),
    };
    let detail = serde_json::json!({"state": row.state, "comment": row.comment});
    let audit = operator.audit(Some(detail));
    if !state
        .services
        .set(&state.fleet, row.clone(), &audit)
        .await?
    {
        return Err(ApiError::NotFound(format!("no vehicle {id:?}")));
    }
    Ok(Json(Service {
        vehicle: row.vehicle,
        state: row.state,
        comment: row.comment,
        set_by: row.set_by,
        since: format_unix_millis(row.since_ms),
    }))
}
