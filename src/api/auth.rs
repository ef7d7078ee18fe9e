//! Tokens. Operators send `Authorization: Bearer <admin token>`; each vehicle's ingest
//! endpoints take that vehicle's device token, stored only as a SHA-256 hash. A browser
//! WebSocket, which cannot set headers, may pass the token as `?access_token=`; such requests
//! must come with an `Origin` that matches the `Host` they are sent to.

use super::AppState;
use super::error::ApiError;
use crate::fleet::Vehicle;
use axum::http::{HeaderMap, header};
use sha2::{Digest, Sha256};
use std::sync::Arc;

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

/// The token a request carries: the bearer header, or (browsers) `access_token` with a
/// matching Origin.
pub fn token(headers: &HeaderMap, query_token: Option<&str>) -> Result<Option<String>, ApiError> {
    if let Some(v) = headers.get(header::AUTHORIZATION) {
        let v = v
            .to_str()
            .map_err(|_| ApiError::Unauthorized("malformed Authorization header".into()))?;
        let t = v.strip_prefix("Bearer ").ok_or_else(|| {
            ApiError::Unauthorized("expected `Authorization: Bearer <token>`".into())
        })?;
        return Ok(Some(t.trim().to_string()));
    }
    let Some(t) = query_token else {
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
    Ok(Some(t.to_string()))
}

/// Operator endpoints: the admin token (open in development mode).
pub fn operator(
    state: &AppState,
    headers: &HeaderMap,
    query_token: Option<&str>,
) -> Result<(), ApiError> {
    let Some(admin) = &state.config.admin_token else {
        return Ok(());
    };
    let Some(t) = token(headers, query_token)? else {
        return Err(ApiError::Unauthorized(
            "this endpoint needs the operator token".into(),
        ));
    };
    if same(t.as_bytes(), admin.as_bytes()) {
        return Ok(());
    }
    let h = hash_token(&t);
    if state
        .fleet
        .all()
        .iter()
        .any(|v| same(v.token_hash.as_bytes(), h.as_bytes()))
    {
        return Err(ApiError::Forbidden(
            "a device token cannot be used for operator endpoints".into(),
        ));
    }
    Err(ApiError::Unauthorized("invalid token".into()))
}

/// A vehicle's ingest endpoints: that vehicle's device token.
pub fn device(
    state: &AppState,
    headers: &HeaderMap,
    query_token: Option<&str>,
    id: &str,
) -> Result<Arc<Vehicle>, ApiError> {
    let t = token(headers, query_token)?.ok_or_else(|| {
        ApiError::Unauthorized("this endpoint needs the vehicle's device token".into())
    })?;
    let h = hash_token(&t);
    let Some(v) = state.fleet.get(id) else {
        return Err(ApiError::NotFound(format!("no vehicle {id:?}")));
    };
    if same(v.token_hash.as_bytes(), h.as_bytes()) {
        return Ok(v);
    }
    let other = state
        .fleet
        .all()
        .iter()
        .any(|o| same(o.token_hash.as_bytes(), h.as_bytes()));
    if other {
        Err(ApiError::Forbidden(format!(
            "this device token is not {id:?}'s"
        )))
    } else {
        Err(ApiError::Unauthorized("invalid device token".into()))
    }
}
