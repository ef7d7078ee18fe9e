//! Registering, reading, reconfiguring and deleting vehicles. Every change to a registered
//! vehicle is a message to its actor, handled in order with its samples.

use super::AppState;
use super::error::ApiError;
use super::extract::{Admin, VehiclePath, Viewer, hash_token, new_token};
use super::vehicle_query::{ListParams, ListQuery};
use crate::server::dispatch::DeviceToken;
use crate::server::recorder::TracePoint;
use crate::server::vehicle::VehicleStatus;
use crate::wire::VehicleConfig;
use axum::Json;
use axum::body::Bytes;
use axum::extract::rejection::{BytesRejection, PathRejection, QueryRejection};
use axum::extract::{Path, Query, RawQuery, State};
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use serde::Serialize;

/// `GET /vehicles`.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct VehicleList {
    /// The live status of the page's vehicles, in the query's order.
    pub items: Vec<VehicleStatus>,
    /// Pass as `cursor` for the next page; null on the last.
    pub next_cursor: Option<String>,
    /// Vehicles that match the filters, on every page.
    pub total: usize,
}

/// A new vehicle: its status and its device token, shown this once.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct Registered {
    /// The live status.
    #[serde(flatten)]
    pub status: VehicleStatus,
    /// The device token the vehicle sends its samples with. Only its hash is stored.
    pub token: String,
}

/// Register (201, with the device token, shown once) or reconfigure (200) a vehicle.
/// Every field of the configuration is optional; no body registers with the defaults.
#[utoipa::path(
    put,
    path = "/vehicles/{id}",
    operation_id = "register_vehicle",
    extensions(("x-role" = json!("admin"))),
    tag = "vehicles",
    params(VehiclePath),
    request_body(content = Option<VehicleConfig>, description = "every field optional; the ranges are the physical ones, and every configuration within them builds a detector that can alarm"),
    responses(
        (status = 200, description = "reconfigured", body = VehicleStatus),
        (status = 201, description = "registered: the status and the device token, shown this once", body = Registered),
        (status = 400, description = "an invalid id or configuration; the detail names the field"),
        (status = 413, description = "body over the size limit"),
    )
)]
pub async fn put(
    State(state): State<AppState>,
    admin: Admin,
    path: Result<Path<VehiclePath>, PathRejection>,
    body: Result<Bytes, BytesRejection>,
) -> Result<Response, ApiError> {
    let Path(VehiclePath { id }) = path?;
    if !admin.caller.scope.admits(&id) {
        return Err(ApiError::NotFound(format!("no vehicle {id:?}")));
    }
    let body = body?;
    let first = body.iter().find(|b| !b.is_ascii_whitespace());
    // No body, or JSON null: the defaults.
    let config: VehicleConfig = if first.is_none() || body.trim_ascii() == b"null" {
        VehicleConfig::default()
    } else if first != Some(&b'{') {
        // serde would also read a struct from an array of its fields, in order.
        return Err(ApiError::BadRequest(
            "a vehicle configuration is a JSON object".into(),
        ));
    } else {
        let invalid = |e: serde_json::Error| {
            ApiError::BadRequest(format!("invalid vehicle configuration: {e}"))
        };
        // Straight to the struct first: it refuses duplicate keys, which a Value would merge.
        let config = serde_json::from_slice(&body).map_err(invalid)?;
        let value: serde_json::Value = serde_json::from_slice(&body).map_err(invalid)?;
        if let Some(at) = super::openapi::misplaced_array("VehicleConfig", &value) {
            return Err(ApiError::BadRequest(format!(
                "invalid vehicle configuration: `{at}` is not an array"
            )));
        }
        config
    };
    let detector = config.detector()?;
    let token = new_token()?;
    let fresh = DeviceToken {
        hash: hash_token(&token),
        token,
    };
    let audit = admin.audit(serde_json::to_value(&config).ok());
    let enrolled = state
        .dispatch
        .register(&id, config, detector, fresh, Some(&audit))
        .await?;
    let status = enrolled.vehicle.status();
    Ok(match enrolled.token {
        Some(token) => (StatusCode::CREATED, Json(Registered { status, token })).into_response(),
        None => (StatusCode::OK, Json(status)).into_response(),
    })
}

/// The vehicles with their live status: filtered by state and id prefix, most urgent first
/// (or by id, or the longest silent first), a page at a time.
#[utoipa::path(
    get,
    path = "/vehicles",
    operation_id = "list_vehicles",
    extensions(("x-role" = json!("viewer"))),
    tag = "vehicles",
    params(ListParams),
    responses(
        (status = 200, description = "a page of vehicles; every match without `limit`", body = VehicleList),
        (status = 400, description = "an unknown state, sort or parameter, a limit out of range, or an invalid cursor"),
    )
)]
pub async fn list(
    State(state): State<AppState>,
    viewer: Viewer,
    RawQuery(raw): RawQuery,
) -> Result<Json<VehicleList>, ApiError> {
    let q = ListQuery::parse(raw.as_deref())?;
    let scope = &viewer.caller.scope;
    let mut all = state.fleet.all();
    all.retain(|v| scope.admits(&v.id));
    let (page, next, total) = q.page(all);
    Ok(Json(VehicleList {
        items: page.iter().map(|v| v.status()).collect(),
        next_cursor: next.map(|c| c.text()),
        total,
    }))
}

/// A vehicle's live status: state, isolated actuator, residuals, thresholds, friction, last
/// sample, counts.
#[utoipa::path(
    get,
    path = "/vehicles/{id}",
    operation_id = "get_vehicle",
    extensions(("x-role" = json!("viewer"))),
    tag = "vehicles",
    params(VehiclePath),
    responses(
        (status = 200, description = "the live status", body = VehicleStatus),
        (status = 400, description = "an invalid id"),
        (status = 404, description = "no such vehicle"),
    )
)]
pub async fn get(
    State(state): State<AppState>,
    viewer: Viewer,
    path: Result<Path<VehiclePath>, PathRejection>,
) -> Result<Json<VehicleStatus>, ApiError> {
    let Path(VehiclePath { id }) = path?;
    Ok(Json(viewer.vehicle(&state, &id)?.status()))
}

/// `?since=` of the recent residuals.
#[derive(serde::Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct SinceQuery {
    /// Only points after this vehicle time, s (default: the whole buffer, about 10 s).
    since: Option<f64>,
}

/// The flight recorder's recent points.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct RecentPoints {
    /// Residuals, thresholds and pose at up to 10 Hz of vehicle time, oldest first.
    pub points: Vec<TracePoint>,
}

/// The vehicle's recent residuals, thresholds and pose (about the last 10 s, at up to 20
/// Hz), so that a chart opens full.
#[utoipa::path(
    get,
    path = "/vehicles/{id}/residuals",
    operation_id = "recent_residuals",
    extensions(("x-role" = json!("viewer"))),
    tag = "vehicles",
    params(VehiclePath, SinceQuery),
    responses(
        (status = 200, description = "the recent points", body = RecentPoints),
        (status = 400, description = "an invalid id or since"),
        (status = 404, description = "no such vehicle"),
    )
)]
pub async fn recent(
    State(state): State<AppState>,
    viewer: Viewer,
    path: Result<Path<VehiclePath>, PathRejection>,
    q: Result<Query<SinceQuery>, QueryRejection>,
) -> Result<Json<RecentPoints>, ApiError> {
    let Path(VehiclePath { id }) = path?;
    let Query(q) = q?;
    let since = q.since.unwrap_or(f64::NEG_INFINITY);
    if since.is_nan() {
        return Err(ApiError::BadRequest("since must be a number".into()));
    }
    let v = viewer.vehicle(&state, &id)?;
    let points = state.dispatch.recent(&v, since).await?;
    Ok(Json(RecentPoints { points }))
}

/// Delete a vehicle: its active alarms are cleared, its history stays.
#[utoipa::path(
    delete,
    path = "/vehicles/{id}",
    operation_id = "delete_vehicle",
    extensions(("x-role" = json!("admin"))),
    tag = "vehicles",
    params(VehiclePath),
    responses(
        (status = 204, description = "deleted"),
        (status = 400, description = "an invalid id"),
        (status = 404, description = "no such vehicle"),
        (status = 503, description = "deleted, but clearing its alarms failed"),
    )
)]
pub async fn delete(
    State(state): State<AppState>,
    admin: Admin,
    path: Result<Path<VehiclePath>, PathRejection>,
) -> Result<StatusCode, ApiError> {
    let Path(VehiclePath { id }) = path?;
    admin.vehicle(&state, &id)?;
    state
        .dispatch
        .unregister(&id, Some(&admin.audit(None)))
        .await?;
    Ok(StatusCode::NO_CONTENT)
}
