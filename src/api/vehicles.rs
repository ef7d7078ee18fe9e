//! Registering, reading, reconfiguring and deleting vehicles. Every change to a registered
//! vehicle is a message to its actor, handled in order with its samples.

use super::AppState;
use super::error::ApiError;
use super::extract::{Operator, hash_token, new_token};
use crate::server::fleet::DeleteError;
use crate::server::store::VehicleRow;
use crate::wire::VehicleConfig;
use axum::Json;
use axum::body::Bytes;
use axum::extract::rejection::{BytesRejection, PathRejection};
use axum::extract::{Path, State};
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use serde_json::{Value, json};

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

fn describe(v: &crate::server::fleet::VehicleHandle) -> Value {
    serde_json::to_value(v.status()).unwrap_or(Value::Null)
}

pub async fn put(
    State(state): State<AppState>,
    _: Operator,
    path: Result<Path<String>, PathRejection>,
    body: Result<Bytes, BytesRejection>,
) -> Result<Response, ApiError> {
    let Path(id) = path?;
    valid_id(&id)?;
    let body = body?;
    let first = body.iter().find(|b| !b.is_ascii_whitespace());
    let config: VehicleConfig = if first.is_none() {
        VehicleConfig::default()
    } else if first != Some(&b'{') {
        // serde would also read a struct from an array of its fields, in order.
        return Err(ApiError::BadRequest(
            "a vehicle configuration is a JSON object".into(),
        ));
    } else {
        serde_json::from_slice(&body)
            .map_err(|e| ApiError::BadRequest(format!("invalid vehicle configuration: {e}")))?
    };
    let detector = config.detector()?;
    let text = serde_json::to_string(&config).map_err(ApiError::internal)?;
    let now = crate::server::clock::now_rfc3339();
    let _guard = state.registry.lock().await;
    match state.fleet.get(&id) {
        Some(v) => {
            state.store.update_vehicle(&id, &text, &now).await?;
            v.reconfigure(config, detector).await?;
            Ok((StatusCode::OK, Json(describe(&v))).into_response())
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
            let v = state
                .fleet
                .spawn(&id, config, Ok(detector), row.token_hash, row.created_at);
            let mut body = describe(&v);
            body["token"] = json!(token);
            Ok((StatusCode::CREATED, Json(body)).into_response())
        }
    }
}

pub async fn list(State(state): State<AppState>, _: Operator) -> Json<Value> {
    let items: Vec<Value> = state.fleet.all().iter().map(|v| describe(v)).collect();
    Json(json!({ "items": items }))
}

pub async fn get(
    State(state): State<AppState>,
    _: Operator,
    path: Result<Path<String>, PathRejection>,
) -> Result<Json<Value>, ApiError> {
    let Path(id) = path?;
    let v = state
        .fleet
        .get(&id)
        .ok_or_else(|| ApiError::NotFound(format!("no vehicle {id:?}")))?;
    Ok(Json(describe(&v)))
}

pub async fn delete(
    State(state): State<AppState>,
    _: Operator,
    path: Result<Path<String>, PathRejection>,
) -> Result<StatusCode, ApiError> {
    let Path(id) = path?;
    let _guard = state.registry.lock().await;
    if state.fleet.get(&id).is_none() {
        return Err(ApiError::NotFound(format!("no vehicle {id:?}")));
    }
    state.store.delete_vehicle(&id).await?;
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
