//! Sample ingestion: `POST /vehicles/{id}/samples` (JSON array or NDJSON) and the vehicle
//! WebSocket `GET /vehicles/{id}/stream`.
//!
//! WebSocket protocol. On connect the server sends `{"type": "hello", "vehicle", "last_t"}`:
//! `last_t` is the vehicle time of the latest sample already processed, so a client that
//! reconnects resumes with the first sample after it (no gap, no duplicate). Text frames carry
//! one sample object or an array of them; binary frames carry records of nine little-endian
//! f64 (`t, x, y, theta, theta_dot, tau1, tau2, tau3, tau4`, 72 bytes each). Each frame is
//! answered with `{"type": "ack", "last_t", "accepted", "rejected": [{index, t, reason}]}`.
//! Close codes: 1007 for a frame that is not valid JSON or whose length is not a multiple of 72,
//! 1009 for a frame over the size limit, 1008 when the vehicle is deleted, 1001 at shutdown.

use super::error::ApiError;
use super::{AppState, auth};
use crate::detector::Sample;
use crate::fleet::{BatchResult, Rejection, Vehicle};
use axum::Json;
use axum::body::Bytes;
use axum::extract::ws::{CloseFrame, Message, WebSocket, WebSocketUpgrade};
use axum::extract::{Path, Query, State, rejection::PathRejection};
use axum::http::HeaderMap;
use axum::response::Response;
use serde::Deserialize;
use serde_json::{Value, json};
use std::sync::Arc;
use std::sync::atomic::Ordering::Relaxed;

pub const RECORD_BYTES: usize = 72;

/// Read buffer of each WebSocket: a frame of ten samples is under 1.5 KiB.
pub const READ_BUFFER: usize = 8 * 1024;

/// Samples that parsed, with their positions in the request, and those that did not.
#[derive(Debug, Default)]
pub struct Parsed {
    pub samples: Vec<Sample>,
    pub index: Vec<usize>,
    pub rejected: Vec<Rejection>,
}

impl Parsed {
    fn push(&mut self, i: usize, v: Value) {
        let t = v.get("t").and_then(Value::as_f64);
        match serde_json::from_value::<Sample>(v) {
            Ok(s) => {
                self.samples.push(s);
                self.index.push(i);
            }
            Err(e) => self.rejected.push(Rejection {
                index: i,
                t,
                reason: format!("invalid sample: {e}"),
            }),
        }
    }

    /// Merges the detector's answer (indexed within `samples`) back into request positions.
    fn finish(mut self, r: BatchResult) -> BatchResult {
        for mut rej in r.rejected {
            rej.index = self.index[rej.index];
            self.rejected.push(rej);
        }
        self.rejected.sort_by_key(|r| r.index);
        BatchResult {
            accepted: r.accepted,
            rejected: self.rejected,
            last_t: r.last_t,
        }
    }
}

/// A JSON array of samples, one sample object, or NDJSON (one object per line).
pub fn parse_json(body: &[u8]) -> Result<Parsed, String> {
    let text = std::str::from_utf8(body).map_err(|_| "the body is not UTF-8".to_string())?;
    let trimmed = text.trim_start();
    let mut p = Parsed::default();
    if trimmed.starts_with('[') {
        // Fast path: a well-formed batch parses straight into samples.
        if let Ok(samples) = serde_json::from_str::<Vec<Sample>>(text) {
            p.index = (0..samples.len()).collect();
            p.samples = samples;
            return Ok(p);
        }
        let items: Vec<Value> =
            serde_json::from_str(text).map_err(|e| format!("invalid JSON: {e}"))?;
        for (i, v) in items.into_iter().enumerate() {
            p.push(i, v);
        }
        return Ok(p);
    }
    if let Ok(v) = serde_json::from_str::<Value>(text) {
        if !v.is_object() {
            return Err("expected a sample object, an array of samples, or NDJSON".into());
        }
        p.push(0, v);
        return Ok(p);
    }
    for (i, line) in text.lines().filter(|l| !l.trim().is_empty()).enumerate() {
        let v: Value = serde_json::from_str(line)
            .map_err(|e| format!("invalid JSON on NDJSON line {}: {e}", i + 1))?;
        p.push(i, v);
    }
    if p.samples.is_empty() && p.rejected.is_empty() {
        return Err("the body holds no samples".into());
    }
    Ok(p)
}

/// Records of nine little-endian f64.
pub fn parse_binary(frame: &[u8]) -> Result<Parsed, String> {
    if !frame.len().is_multiple_of(RECORD_BYTES) {
        return Err(format!(
            "binary frames carry {RECORD_BYTES}-byte records; got {} bytes",
            frame.len()
        ));
    }
    let mut p = Parsed::default();
    for (i, rec) in frame.chunks_exact(RECORD_BYTES).enumerate() {
        let f = |k: usize| f64::from_le_bytes(rec[8 * k..8 * k + 8].try_into().unwrap_or([0; 8]));
        p.samples.push(Sample {
            t: f(0),
            y: [f(1), f(2), f(3), f(4)],
            tau: [f(5), f(6), f(7), f(8)],
        });
        p.index.push(i);
    }
    Ok(p)
}

/// Encodes samples in the binary frame layout.
pub fn encode_binary(samples: &[Sample]) -> Vec<u8> {
    let mut out = Vec::with_capacity(samples.len() * RECORD_BYTES);
    for s in samples {
        for v in [
            s.t, s.y[0], s.y[1], s.y[2], s.y[3], s.tau[0], s.tau[1], s.tau[2], s.tau[3],
        ] {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    out
}

async fn process(v: &Vehicle, mut p: Parsed) -> Result<BatchResult, ApiError> {
    let samples = std::mem::take(&mut p.samples);
    let r = v
        .process(samples)
        .await
        .ok_or_else(|| ApiError::NotFound(format!("vehicle {:?} was deleted", v.id)))?;
    Ok(p.finish(r))
}

#[derive(Deserialize)]
pub struct TokenQuery {
    access_token: Option<String>,
}

pub async fn post_samples(
    State(state): State<AppState>,
    headers: HeaderMap,
    path: Result<Path<String>, PathRejection>,
    body: Result<Bytes, axum::extract::rejection::BytesRejection>,
) -> Result<Json<BatchResult>, ApiError> {
    let Path(id) = path?;
    let v = auth::device(&state, &headers, None, &id)?;
    let body = body?;
    let parsed = parse_json(&body).map_err(ApiError::BadRequest)?;
    Ok(Json(process(&v, parsed).await?))
}

pub async fn stream(
    State(state): State<AppState>,
    headers: HeaderMap,
    path: Result<Path<String>, PathRejection>,
    Query(q): Query<TokenQuery>,
    ws: WebSocketUpgrade,
) -> Result<Response, ApiError> {
    let Path(id) = path?;
    let v = auth::device(&state, &headers, q.access_token.as_deref(), &id)?;
    if state.metrics.ingest_connections.load(Relaxed) >= state.config.max_connections {
        return Err(ApiError::Unavailable("too many vehicle connections".into()));
    }
    let max = state.config.max_frame_bytes;
    Ok(ws
        // tungstenite zero-fills its whole read buffer on every read: at the default 128 KiB
        // that memset was 40 % of the server's CPU with thousands of small-frame streams.
        .read_buffer_size(READ_BUFFER)
        .max_message_size(max)
        .max_frame_size(max)
        .on_upgrade(move |socket| ingest_loop(state, v, socket)))
}

/// `{"type": "ack", "last_t", "accepted", "rejected"}`.
#[derive(serde::Serialize)]
struct AckMessage<'a> {
    #[serde(rename = "type")]
    kind: &'static str,
    last_t: Option<f64>,
    accepted: usize,
    rejected: &'a [Rejection],
}

fn close(code: u16, reason: &str) -> Message {
    Message::Close(Some(CloseFrame {
        code,
        reason: reason.into(),
    }))
}

async fn ingest_loop(state: AppState, v: Arc<Vehicle>, mut socket: WebSocket) {
    state.metrics.ingest_connections.fetch_add(1, Relaxed);
    let mut shutdown = state.shutdown.clone();
    let hello = json!({"type": "hello", "vehicle": v.id, "last_t": v.status().last_t});
    if socket
        .send(Message::Text(hello.to_string().into()))
        .await
        .is_err()
    {
        state.metrics.ingest_connections.fetch_sub(1, Relaxed);
        return;
    }
    loop {
        let msg = tokio::select! {
            m = socket.recv() => m,
            _ = super::shutting_down(&mut shutdown) => {
                let _ = socket.send(close(1001, "server shutting down")).await;
                break;
            }
        };
        let parsed = match msg {
            Some(Ok(Message::Text(t))) => parse_json(t.as_bytes()),
            Some(Ok(Message::Binary(b))) => parse_binary(&b),
            Some(Ok(Message::Close(_))) | None => break,
            Some(Ok(_)) => continue,
            Some(Err(e)) => {
                let reason = e.to_string();
                let code = if reason.contains("too long") || reason.contains("too big") {
                    1009
                } else {
                    1002
                };
                let _ = socket.send(close(code, &reason)).await;
                break;
            }
        };
        let parsed = match parsed {
            Ok(p) => p,
            Err(reason) => {
                let _ = socket.send(close(1007, &reason)).await;
                break;
            }
        };
        // The vehicle as registered now: an update restarts its actor, a delete ends it.
        let current = state
            .fleet
            .get(&v.id)
            .filter(|c| c.token_hash == v.token_hash);
        let r = match current {
            Some(c) => process(&c, parsed).await,
            None => Err(ApiError::NotFound(String::new())),
        };
        let Ok(r) = r else {
            let _ = socket.send(close(1008, "vehicle deleted")).await;
            break;
        };
        let ack = AckMessage {
            kind: "ack",
            last_t: r.last_t,
            accepted: r.accepted,
            rejected: &r.rejected,
        };
        let text = serde_json::to_string(&ack).unwrap_or_default();
        if socket.send(Message::Text(text.into())).await.is_err() {
            break;
        }
    }
    state.metrics.ingest_connections.fetch_sub(1, Relaxed);
}
