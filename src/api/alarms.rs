//! Alarm history, acknowledgement and the live alarm WebSocket.
//!
//! `GET /alarms/stream[?since_seq=N]`: first `{"type": "hello", "last_seq"}`; with `since_seq`
//! every committed event after N is replayed from SQLite, then live events follow, each
//! `{"type": "alarm", "seq", "event", "alarm"}` in seq order. A subscriber that falls behind the
//! hub is sent `{"type": "resync", "missed"}` and re-synced from SQLite: it never silently
//! loses an event, and it never slows ingestion. One whose socket does not take a message
//! within the send timeout is closed (1008).

use super::error::ApiError;
use super::{AppState, auth};
use crate::alarms::Command;
use crate::store::{AlarmQuery, Change, Committed, STATUSES};
use axum::Json;
use axum::extract::ws::{CloseFrame, Message, WebSocket, WebSocketUpgrade};
use axum::extract::{Path, Query, State, rejection::PathRejection, rejection::QueryRejection};
use axum::http::HeaderMap;
use axum::response::Response;
use serde::Deserialize;
use serde_json::{Value, json};
use std::sync::atomic::Ordering::Relaxed;
use tokio::sync::broadcast::error::RecvError;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ListQuery {
    vehicle: Option<String>,
    status: Option<String>,
    kind: Option<String>,
    since: Option<String>,
    limit: Option<i64>,
    cursor: Option<String>,
}

pub async fn list(
    State(state): State<AppState>,
    headers: HeaderMap,
    q: Result<Query<ListQuery>, QueryRejection>,
) -> Result<Json<Value>, ApiError> {
    auth::operator(&state, &headers, None)?;
    let Query(q) = q?;
    if let Some(s) = &q.status
        && !STATUSES.contains(&s.as_str())
        && s != "ACTIVE"
        && s != "CLEARED"
    {
        return Err(ApiError::BadRequest(format!(
            "status must be one of {STATUSES:?}, ACTIVE or CLEARED; got {s:?}"
        )));
    }
    if let Some(k) = &q.kind
        && !["actuator_fault", "unisolated_fault", "stale"].contains(&k.as_str())
    {
        return Err(ApiError::BadRequest(format!(
            "kind must be actuator_fault, unisolated_fault or stale; got {k:?}"
        )));
    }
    if let Some(s) = &q.since
        && !crate::clock::is_rfc3339_utc(s)
    {
        return Err(ApiError::BadRequest(format!(
            "since must be an RFC 3339 UTC time such as 2026-12-13T08:00:00Z; got {s:?}"
        )));
    }
    let limit = q.limit.unwrap_or(50);
    if !(1..=500).contains(&limit) {
        return Err(ApiError::BadRequest(format!(
            "limit must be 1 to 500; got {limit}"
        )));
    }
    let before_id = match &q.cursor {
        Some(c) => Some(
            c.parse::<i64>()
                .map_err(|_| ApiError::BadRequest(format!("invalid cursor {c:?}")))?,
        ),
        None => None,
    };
    let items = state
        .store
        .alarms(&AlarmQuery {
            vehicle: q.vehicle,
            status: q.status,
            kind: q.kind,
            since: q.since,
            before_id,
            limit,
        })
        .await?;
    let next_cursor = (items.len() as i64 == limit)
        .then(|| items.last().map(|a| a.id.to_string()))
        .flatten();
    Ok(Json(json!({"items": items, "next_cursor": next_cursor})))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AckBody {
    by: String,
    comment: Option<String>,
}

pub async fn ack(
    State(state): State<AppState>,
    headers: HeaderMap,
    path: Result<Path<i64>, PathRejection>,
    body: Result<Json<AckBody>, axum::extract::rejection::JsonRejection>,
) -> Result<Json<Value>, ApiError> {
    auth::operator(&state, &headers, None)?;
    let Path(id) = path?;
    let Json(b) = body?;
    if b.by.trim().is_empty() || b.by.len() > 200 {
        return Err(ApiError::BadRequest(
            "`by` must be 1 to 200 characters".into(),
        ));
    }
    if b.comment.as_ref().is_some_and(|c| c.len() > 2000) {
        return Err(ApiError::BadRequest(
            "`comment` is limited to 2000 characters".into(),
        ));
    }
    let (reply, rx) = tokio::sync::oneshot::channel();
    let change = Change::Ack {
        id,
        by: b.by,
        comment: b.comment,
    };
    state
        .alarms
        .send(Command::Ack { change, reply })
        .await
        .map_err(|_| ApiError::Unavailable("the server is shutting down".into()))?;
    let alarm = rx
        .await
        .map_err(|_| ApiError::Unavailable("the server is shutting down".into()))?
        .map_err(ApiError::Internal)?
        .ok_or_else(|| ApiError::NotFound(format!("no alarm {id}")))?;
    Ok(Json(
        serde_json::to_value(alarm).map_err(ApiError::internal)?,
    ))
}

#[derive(Deserialize)]
pub struct StreamQuery {
    since_seq: Option<i64>,
    access_token: Option<String>,
}

pub async fn stream(
    State(state): State<AppState>,
    headers: HeaderMap,
    q: Result<Query<StreamQuery>, QueryRejection>,
    ws: WebSocketUpgrade,
) -> Result<Response, ApiError> {
    let Query(q) = q?;
    auth::operator(&state, &headers, q.access_token.as_deref())?;
    if state.metrics.subscriber_connections.load(Relaxed) >= state.config.max_connections {
        return Err(ApiError::Unavailable("too many alarm subscribers".into()));
    }
    if q.since_seq.is_some_and(|s| s < 0) {
        return Err(ApiError::BadRequest(
            "since_seq must be non-negative".into(),
        ));
    }
    Ok(ws
        .read_buffer_size(super::ingest::READ_BUFFER)
        .on_upgrade(move |socket| subscriber(state, socket, q.since_seq)))
}

fn message(c: &Committed) -> Message {
    let v = json!({"type": "alarm", "seq": c.seq, "event": c.event, "alarm": c.alarm});
    Message::Text(v.to_string().into())
}

/// Sends with the send timeout; false when the subscriber is gone or too slow.
async fn send(state: &AppState, socket: &mut WebSocket, m: Message) -> bool {
    match tokio::time::timeout(state.config.send_timeout, socket.send(m)).await {
        Ok(Ok(())) => true,
        Ok(Err(_)) => false,
        Err(_) => {
            let _ = socket
                .send(Message::Close(Some(CloseFrame {
                    code: 1008,
                    reason: "subscriber too slow".into(),
                })))
                .await;
            false
        }
    }
}

/// Replays committed events after `*last` from SQLite; false when the subscriber is gone.
async fn replay(state: &AppState, socket: &mut WebSocket, last: &mut i64) -> bool {
    loop {
        let page = match state.store.events_since(*last, 500).await {
            Ok(p) => p,
            Err(e) => {
                tracing::error!("alarm replay failed: {e}");
                return false;
            }
        };
        if page.is_empty() {
            return true;
        }
        for c in &page {
            if !send(state, socket, message(c)).await {
                return false;
            }
            *last = c.seq;
        }
    }
}

async fn subscriber(state: AppState, mut socket: WebSocket, since: Option<i64>) {
    state.metrics.subscriber_connections.fetch_add(1, Relaxed);
    // Subscribe before reading the database, so nothing committed in between is missed.
    let mut rx = state.hub.subscribe();
    let mut shutdown = state.shutdown.clone();
    let current = state.store.last_seq().await.unwrap_or(0);
    let mut last = since.unwrap_or(current);
    let hello = json!({"type": "hello", "last_seq": current});
    let mut alive = send(&state, &mut socket, Message::Text(hello.to_string().into())).await;
    if alive && since.is_some() {
        alive = replay(&state, &mut socket, &mut last).await;
    }
    while alive {
        tokio::select! {
            r = rx.recv() => match r {
                Ok(c) if c.seq <= last => {}
                Ok(c) => {
                    alive = send(&state, &mut socket, message(&c)).await;
                    last = c.seq;
                }
                Err(RecvError::Lagged(missed)) => {
                    state.metrics.subscribers_lagged.fetch_add(1, Relaxed);
                    let m = json!({"type": "resync", "missed": missed, "from_seq": last});
                    alive = send(&state, &mut socket, Message::Text(m.to_string().into())).await
                        && replay(&state, &mut socket, &mut last).await;
                }
                Err(RecvError::Closed) => {
                    let _ = socket.send(Message::Close(Some(CloseFrame { code: 1001, reason: "server shutting down".into() }))).await;
                    break;
                }
            },
            m = socket.recv() => match m {
                Some(Ok(Message::Close(_))) | None | Some(Err(_)) => break,
                Some(Ok(_)) => {}
            },
            _ = super::shutting_down(&mut shutdown) => {
                let _ = socket.send(Message::Close(Some(CloseFrame { code: 1001, reason: "server shutting down".into() }))).await;
                break;
            }
        }
    }
    state.metrics.subscriber_connections.fetch_sub(1, Relaxed);
}
