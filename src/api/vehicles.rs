//! Registering, reading and deleting vehicles.

use super::error::ApiError;
use super::{AppState, auth};
use crate::alarms::Command;
use crate::fleet::VehicleConfig;
use crate::store::{AlarmQuery, Change, VehicleRow};
use axum::Json;
use axum::body::Bytes;
use axum::extract::{Path, State, rejection::PathRejection};
use axum::http::{HeaderMap, StatusCode};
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

fn describe(v: &crate::fleet::Vehicle) -> Value {
    let mut s = serde_json::to_value(v.status()).unwrap_or(Value::Null);
    s["config"] = serde_json::to_value(&v.config).unwrap_or(Value::Null);
    s["created_at"] = json!(v.created_at);
    s
}

pub async fn put(
    State(state): State<AppState>,
    headers: HeaderMap,
    path: Result<Path<String>, PathRejection>,
    body: Result<Bytes, axum::extract::rejection::BytesRejection>,
) -> Result<Response, ApiError> {
    auth::operator(&state, &headers, None)?;
    let Path(id) = path?;
    valid_id(&id)?;
    let body = body?;
    let config: VehicleConfig = if body.iter().all(u8::is_ascii_whitespace) {
        VehicleConfig::default()
    } else {
        serde_json::from_slice(&body)
            .map_err(|e| ApiError::BadRequest(format!("invalid vehicle configuration: {e}")))?
    };
    config
        .detector()
        .map_err(|e| ApiError::BadRequest(format!("invalid vehicle configuration: {e}")))?;
    let text = serde_json::to_string(&config).map_err(ApiError::internal)?;
    let now = crate::clock::now_rfc3339();
    let _guard = state.registry.lock().await;
    match state.fleet.get(&id) {
        Some(old) => {
            state.store.update_vehicle(&id, &text, &now).await?;
            let v = state
                .fleet
                .insert(&id, config, old.token_hash.clone(), old.created_at.clone())
                .map_err(ApiError::internal)?;
            Ok((StatusCode::OK, Json(describe(&v))).into_response())
        }
        None => {
            let token = auth::new_token()?;
            let row = VehicleRow {
                id: id.clone(),
                config: text,
                token_hash: auth::hash_token(&token),
                created_at: now,
            };
            state.store.insert_vehicle(&row).await?;
            let v = state
                .fleet
                .insert(&id, config, row.token_hash, row.created_at)
                .map_err(ApiError::internal)?;
            let mut body = describe(&v);
            body["token"] = json!(token);
            Ok((StatusCode::CREATED, Json(body)).into_response())
        }
    }
}

pub async fn list(
    State(state): State<AppState>,
    headers: HeaderMap,
) -> Result<Json<Value>, ApiError> {
    auth::operator(&state, &headers, None)?;
    let items: Vec<Value> = state.fleet.all().iter().map(|v| describe(v)).collect();
    Ok(Json(json!({ "items": items })))
}

pub async fn get(
    State(state): State<AppState>,
    headers: HeaderMap,
    path: Result<Path<String>, PathRejection>,
) -> Result<Json<Value>, ApiError> {
    auth::operator(&state, &headers, None)?;
    let Path(id) = path?;
    let v = state
        .fleet
        .get(&id)
        .ok_or_else(|| ApiError::NotFound(format!("no vehicle {id:?}")))?;
    Ok(Json(describe(&v)))
}

pub async fn delete(
    State(state): State<AppState>,
    headers: HeaderMap,
    path: Result<Path<String>, PathRejection>,
) -> Result<StatusCode, ApiError> {
    auth::operator(&state, &headers, None)?;
    let Path(id) = path?;
    let _guard = state.registry.lock().await;
    if state.fleet.get(&id).is_none() {
        return Err(ApiError::NotFound(format!("no vehicle {id:?}")));
    }
    state.store.delete_vehicle(&id).await?;
    state.fleet.remove(&id);
    // A vehicle that no longer exists has no active alarms: clear them (cleared_t stays null,
    // there is no vehicle time for it).
    let active = state
        .store
        .alarms(&AlarmQuery {
            vehicle: Some(id.clone()),
            status: Some("ACTIVE".into()),
            limit: 500,
            ..AlarmQuery::default()
        })
        .await?;
    for a in active {
        let change = Change::Clear {
            vehicle: id.clone(),
            kind: a.kind,
            actuator: a.actuator,
            t: None,
        };
        state
            .alarms
            .send(Command::Change(change))
            .await
            .map_err(|_| ApiError::Unavailable("the server is shutting down".into()))?;
    }
    Ok(StatusCode::NO_CONTENT)
}
