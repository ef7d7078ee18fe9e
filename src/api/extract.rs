//! Authentication as extractors. Operators send `Authorization: Bearer <admin token>`
//! ([`Operator`]); each vehicle's ingest endpoints take that vehicle's device token
//! ([`Device`]), stored only as a SHA-256 hash. A browser WebSocket, which cannot set headers,
//! may pass the token as `?access_token=` on an upgrade request; such requests must come with
//! an `Origin` that matches the `Host` they are sent to.

use super::AppState;
use super::error::ApiError;
use crate::server::fleet::VehicleHandle;
use axum::extract::{FromRequestParts, Path, Query};
use axum::http::request::Parts;
use axum::http::{HeaderMap, header};
use serde::Deserialize;
use sha2::{Digest, Sha256};
use std::sync::Arc;

/// SHA-256 of a token, hex: what the store and the registry keep.
pub fn hash_token(token: &str) -> String {
    hex::encode(Sha256::digest(token.as_bytes()))
}

/// A new random device token (256 bits, hex).
pub fn new_token() -> Result<String, ApiError> {
    let mut b = [0u8; 32];
    getrandom::fill(&mut b).map_err(ApiError::internal)?;
    Ok(hex::encode(b))
}

/// Compares without an early exit, so timing does not reveal how much of a token matched.
fn same(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

fn is_websocket_upgrade(headers: &HeaderMap) -> bool {
    headers
        .get(header::UPGRADE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.eq_ignore_ascii_case("websocket"))
}

#[derive(Deserialize)]
struct TokenQuery {
    access_token: Option<String>,
}

/// The token a request carries: the bearer header, or (browser WebSockets) `access_token`
/// with a matching Origin.
fn presented(parts: &Parts) -> Result<Option<String>, ApiError> {
    let headers = &parts.headers;
    if let Some(v) = headers.get(header::AUTHORIZATION) {
        let v = v
            .to_str()
            .map_err(|_| ApiError::Unauthorized("malformed Authorization header".into()))?;
        let t = v.strip_prefix("Bearer ").ok_or_else(|| {
            ApiError::Unauthorized("expected `Authorization: Bearer <token>`".into())
        })?;
        return Ok(Some(t.trim().to_string()));
    }
    if !is_websocket_upgrade(headers) {
        return Ok(None);
    }
    let Some(t) = Query::<TokenQuery>::try_from_uri(&parts.uri)
        .ok()
        .and_then(|Query(q)| q.access_token)
    else {
        return Ok(None);
    };
    let host = headers.get(header::HOST).and_then(|h| h.to_str().ok());
    if let Some(origin) = headers.get(header::ORIGIN).and_then(|o| o.to_str().ok()) {
        let origin_host = origin.split("://").nth(1).unwrap_or("");
        if Some(origin_host) != host {
            return Err(ApiError::Forbidden(format!(
                "access_token is accepted only from the server's own origin, not {origin}"
            )));
        }
    }
    Ok(Some(t))
}

/// An operator: the request carries the admin token (any request, in development mode).
#[derive(Debug, Clone, Copy)]
pub struct Operator;

impl FromRequestParts<AppState> for Operator {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &AppState) -> Result<Self, ApiError> {
        let Some(admin) = &state.config.admin_token else {
            return Ok(Operator);
        };
        let Some(t) = presented(parts)? else {
            return Err(ApiError::Unauthorized(
                "this endpoint needs the operator token".into(),
            ));
        };
        if same(t.as_bytes(), admin.as_bytes()) {
            return Ok(Operator);
        }
        if state.fleet.owner_of(&hash_token(&t)).is_some() {
            return Err(ApiError::Forbidden(
                "a device token cannot be used for operator endpoints".into(),
            ));
        }
        Err(ApiError::Unauthorized("invalid token".into()))
    }
}

/// The vehicle of the path's `{id}`, authenticated by its own device token. A connection
/// resolves it once and keeps the handle.
#[derive(Debug, Clone)]
pub struct Device(pub Arc<VehicleHandle>);

impl FromRequestParts<AppState> for Device {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &AppState) -> Result<Self, ApiError> {
        let Path(id) = Path::<String>::from_request_parts(parts, state).await?;
        let t = presented(parts)?.ok_or_else(|| {
            ApiError::Unauthorized("this endpoint needs the vehicle's device token".into())
        })?;
        let Some(v) = state.fleet.get(&id) else {
            return Err(ApiError::NotFound(format!("no vehicle {id:?}")));
        };
        let h = hash_token(&t);
        if same(v.token_hash.as_bytes(), h.as_bytes()) {
            return Ok(Device(v));
        }
        match state.fleet.owner_of(&h) {
            Some(_) => Err(ApiError::Forbidden(format!(
                "this device token is not {id:?}'s"
            ))),
            None => Err(ApiError::Unauthorized("invalid device token".into())),
        }
    }
}
