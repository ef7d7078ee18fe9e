//! Registering, reading, reconfiguring and deleting vehicles. Every change to a registered
//! vehicle is a message to its actor, handled in order with its samples.

use super::AppState;
use super::error::ApiError;
use super::extract::{Operator, hash_token, new_token};
use super::vehicle_query::{ListParams, ListQuery};
use crate::server::fleet::{ActorSeed, DeleteError, Registration, VehicleStatus};
use crate::server::recorder::TracePoint;
use crate::server::store::VehicleRow;
use crate::wire::VehicleConfig;
use axum::Json;
use axum::body::Bytes;
use axum::extract::rejection::{BytesRejection, PathRejection, QueryRejection};
use axum::extract::{Path, Query, RawQuery, State};
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use serde::Serialize;

/// `{id}` of a vehicle's paths: 1 to 64 of `A-Z a-z 0-9 _ . -` ([`valid_id`]).
#[derive(serde::Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Path)]
pub struct VehicleId {
    /// The vehicle's id.
    #[param(pattern = "^[A-Za-z0-9_.-]{1,64}$")]
    pub id: String,
}

/// Vehicle ids: 1 to 64 of `A-Z a-z 0-9 _ . -`.
pub fn valid_id(id: &str) -> Result<(), ApiError> {
    let ok = !id.is_empty()
        && id.len() <= 64
        && id
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b"_.-".contains(&b));
    if ok {
        Ok(())
    } else {
        Err(ApiError::BadRequest(format!(
            "vehicle ids are 1 to 64 characters of A-Z, a-z, 0-9, '_', '.', '-'; got {id:?}"
        )))
    }
}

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
    tag = "vehicles",
    params(VehicleId),
    request_body(content = Option<VehicleConfig>, description = "every field optional; the ranges are the physical ones, and every configuration within them builds a detector that can alarm"),
    responses(
        (status = 200, description = "reconfigured", body = VehicleStatus),
        (status = 201, description = "registered: the status and the device token, shown this once", body = Registered),
        (status = 400, description = "an invalid id or configuration; the detail names the field"),
        (status = 401, description = "no operator token"),
        (status = 403, description = "not the operator token"),
        (status = 413, description = "body over the size limit"),
    )
)]
pub async fn put(
    State(state): State<AppState>,
    _: Operator,
    path: Result<Path<VehicleId>, PathRejection>,
    body: Result<Bytes, BytesRejection>,
) -> Result<Response, ApiError> {
    let Path(VehicleId { id }) = path?;
    valid_id(&id)?;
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
    let text = serde_json::to_string(&config).map_err(ApiError::internal)?;
    let now = crate::server::clock::now_rfc3339();
    let _guard = state.registry.lock().await;
    if let Some(cluster) = &state.cluster {
        // Every node hears of it from the registry bucket; the owner starts the detector.
        let held = state.fleet.get(&id);
        let (token, token_hash, created_at) = match &held {
            Some(v) => (None, v.token_hash.clone(), v.status().created_at),
            None => {
                let token = new_token()?;
                let hash = hash_token(&token);
                (Some(token), hash, now.clone())
            }
        };
        let row = VehicleRow {
            id: id.clone(),
            config: text,
            token_hash,
            created_at,
        };
        match held {
            Some(_) => {
                state.store.update_vehicle(&id, &row.config, &now).await?;
            }
            None => state.store.insert_vehicle(&row).await?,
        }
        let v = cluster.register(&state.fleet, &row).await?;
        return Ok(match token {
            Some(token) => {
                let body = Registered {
                    status: v.status(),
                    token,
                };
                (StatusCode::CREATED, Json(body)).into_response()
            }
            None => (StatusCode::OK, Json(v.status())).into_response(),
        });
    }
    match state.fleet.get(&id) {
        Some(v) => {
            state.store.update_vehicle(&id, &text, &now).await?;
            v.reconfigure(config, detector).await?;
            Ok((StatusCode::OK, Json(v.status())).into_response())
        }
        None => {
            let token = new_token()?;
            let row = VehicleRow {
                id: id.clone(),
                config: text,
                token_hash: hash_token(&token),
                created_at: now,
            };
            state.store.insert_vehicle(&row).await?;
            let reg = Registration {
                id: id.clone(),
                config,
                token_hash: row.token_hash,
                created_at: row.created_at,
                generation: 0,
            };
            let v = state.fleet.spawn(reg, Ok(detector), ActorSeed::default());
            let body = Registered {
                status: v.status(),
                token,
            };
            Ok((StatusCode::CREATED, Json(body)).into_response())
        }
    }
}

/// The vehicles with their live status: filtered by state and id prefix, most urgent first
/// (or by id, or the longest silent first), a page at a time.
#[utoipa::path(
    get,
    path = "/vehicles",
    operation_id = "list_vehicles",
    tag = "vehicles",
    params(ListParams),
    responses(
        (status = 200, description = "a page of vehicles; every match without `limit`", body = VehicleList),
        (status = 400, description = "an unknown state, sort or parameter, a limit out of range, or an invalid cursor"),
        (status = 401, description = "no operator token"),
        (status = 403, description = "not the operator token"),
    )
)]
pub async fn list(
    State(state): State<AppState>,
    _: Operator,
    RawQuery(raw): RawQuery,
) -> Result<Json<VehicleList>, ApiError> {
    let q = ListQuery::parse(raw.as_deref())?;
    let (page, next, total) = q.page(state.fleet.all());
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
    tag = "vehicles",
    params(VehicleId),
    responses(
        (status = 200, description = "the live status", body = VehicleStatus),
        (status = 400, description = "an invalid id"),
        (status = 401, description = "no operator token"),
        (status = 403, description = "not the operator token"),
        (status = 404, description = "no such vehicle"),
    )
)]
pub async fn get(
    State(state): State<AppState>,
    _: Operator,
    path: Result<Path<VehicleId>, PathRejection>,
) -> Result<Json<VehicleStatus>, ApiError> {
    let Path(VehicleId { id }) = path?;
    let v = state
        .fleet
        .get(&id)
        .ok_or_else(|| ApiError::NotFound(format!("no vehicle {id:?}")))?;
    Ok(Json(v.status()))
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
    tag = "vehicles",
    params(VehicleId, SinceQuery),
    responses(
        (status = 200, description = "the recent points", body = RecentPoints),
        (status = 400, description = "an invalid id or since"),
        (status = 401, description = "no operator token"),
        (status = 403, description = "not the operator token"),
        (status = 404, description = "no such vehicle"),
    )
)]
pub async fn recent(
    State(state): State<AppState>,
    _: Operator,
    path: Result<Path<VehicleId>, PathRejection>,
    q: Result<Query<SinceQuery>, QueryRejection>,
) -> Result<Json<RecentPoints>, ApiError> {
    let Path(VehicleId { id }) = path?;
    let Query(q) = q?;
    let since = q.since.unwrap_or(f64::NEG_INFINITY);
    if since.is_nan() {
        return Err(ApiError::BadRequest("since must be a number".into()));
    }
    let v = state
        .fleet
        .get(&id)
        .ok_or_else(|| ApiError::NotFound(format!("no vehicle {id:?}")))?;
    let points = match &state.cluster {
        Some(c) => c.recent(&v, since).await?,
        None => v.recent(since).await?,
    };
    Ok(Json(RecentPoints { points }))
}

/// Delete a vehicle: its active alarms are cleared, its history stays.
#[utoipa::path(
    delete,
    path = "/vehicles/{id}",
    operation_id = "delete_vehicle",
    tag = "vehicles",
    params(VehicleId),
    responses(
        (status = 204, description = "deleted"),
        (status = 400, description = "an invalid id"),
        (status = 401, description = "no operator token"),
        (status = 403, description = "not the operator token"),
        (status = 404, description = "no such vehicle"),
        (status = 503, description = "deleted, but clearing its alarms failed"),
    )
)]
pub async fn delete(
    State(state): State<AppState>,
    _: Operator,
    path: Result<Path<VehicleId>, PathRejection>,
) -> Result<StatusCode, ApiError> {
    let Path(VehicleId { id }) = path?;
    let _guard = state.registry.lock().await;
    if state.fleet.get(&id).is_none() {
        return Err(ApiError::NotFound(format!("no vehicle {id:?}")));
    }
    state.store.delete_vehicle(&id).await?;
    if let Some(cluster) = &state.cluster {
        // The owner clears its active alarms, here at once or when the registry tells it.
        cluster.unregister(&state.fleet, &id).await?;
        return Ok(StatusCode::NO_CONTENT);
    }
    let Some(v) = state.fleet.remove(&id) else {
        return Err(ApiError::NotFound(format!("no vehicle {id:?}")));
    };
    // The actor finishes what was queued before, then clears the vehicle's active alarms
    // (cleared_t stays null: there is no vehicle time for it) and ends.
    match v.delete().await {
        Ok(()) | Err(DeleteError::Gone) => Ok(StatusCode::NO_CONTENT),
        Err(DeleteError::Commit(e)) => Err(ApiError::Unavailable(format!(
            "the vehicle was deleted, but clearing its alarms failed: {e}"
        ))),
    }
}
