//! Alarm history, acknowledgement and the live alarm WebSocket.
//!
//! `GET /alarms/stream[?since_seq=N]`: first `{"type": "hello", "last_seq"}`; with `since_seq`
//! every committed event after N is replayed from SQLite, then live events follow, each
//! `{"type": "alarm", "seq", "event", "alarm"}` in seq order. A subscriber that falls behind the
//! hub is sent `{"type": "resync", "missed"}` and re-synced from SQLite: it never silently
//! loses an event, and it never slows ingestion. One whose socket does not take a message
//! within the send timeout is closed (1008).

use super::AppState;
use super::error::ApiError;
use super::extract::{AccessToken, JsonObject, Operator, Viewer};
use super::page;
use super::socket::{self, Received};
use crate::alarm::{Alarm, Entry};
use crate::alarm::{KindName, StatusFilter};
use crate::server::access::{Caller, now_ms};
use crate::server::alarm_log::{CommitError, Request};
use crate::server::feed::{Feed, Item};
use crate::server::recorder::Trace;
use crate::server::store::{AlarmQuery, Change};
use crate::wire::AlarmMessage;
use axum::Json;
use axum::extract::rejection::{PathRejection, QueryRejection};
use axum::extract::ws::rejection::WebSocketUpgradeRejection;
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::extract::{Path, Query, State};
use axum::response::Response;
use serde::{Deserialize, Serialize};

use tokio::sync::OwnedSemaphorePermit;

/// The filters and the page of `GET /alarms`.
#[derive(Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct ListQuery {
    /// One vehicle's alarms.
    vehicle: Option<String>,
    /// One status, or `ACTIVE` / `CLEARED` for both of a kind.
    #[param(value_type = Option<StatusFilter>)]
    status: Option<String>,
    /// Every actuator of `actuator_fault`, or one kind.
    #[param(value_type = Option<KindName>)]
    kind: Option<String>,
    /// Raised at or after this time (RFC 3339 UTC).
    #[param(format = DateTime, pattern = "^[0-9]{4}-[0-9]{2}-[0-9]{2}T[0-9]{2}:[0-9]{2}:[0-9]{2}(\\.[0-9]{1,9})?(Z|\\+00:00)$")]
    since: Option<String>,
    /// Alarms a page, 50 by default.
    #[param(minimum = 1, maximum = 500)]
    limit: Option<i64>,
    /// `next_cursor` of the previous page.
    #[param(pattern = "^[0-9]{1,18}$")]
    cursor: Option<String>,
}

/// A page of the alarm history, newest first.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct AlarmPage {
    /// The alarms of this page.
    pub items: Vec<Alarm>,
    /// Pass as `cursor` for the next page; null on the last.
    pub next_cursor: Option<String>,
}

/// The alarm history, newest first, filtered, a page at a time.
#[utoipa::path(
    get,
    path = "/alarms",
    operation_id = "list_alarms",
    extensions(("x-role" = json!("viewer"))),
    tag = "alarms",
    params(ListQuery),
    responses(
        (status = 200, description = "a page", body = AlarmPage),
        (status = 400, description = "an invalid filter or cursor"),
    )
)]
pub async fn list(
    State(state): State<AppState>,
    viewer: Viewer,
    q: Result<Query<ListQuery>, QueryRejection>,
) -> Result<Json<AlarmPage>, ApiError> {
    let Query(q) = q?;
    let bad = |e: crate::alarm::UnknownName| ApiError::BadRequest(e.to_string());
    let status = q
        .status
        .as_deref()
        .map(str::parse::<StatusFilter>)
        .transpose()
        .map_err(bad)?;
    let kind = q
        .kind
        .as_deref()
        .map(str::parse::<KindName>)
        .transpose()
        .map_err(bad)?;
    let since = page::since(q.since.as_deref())?;
    let limit = page::limit(q.limit, 50, 500)?;
    let before_id = page::cursor(q.cursor.as_deref())?;
    let items = state
        .store
        .alarms(&AlarmQuery {
            vehicle: q.vehicle,
            prefix: viewer.caller.scope.as_prefix().map(Into::into),
            status,
            kind,
            since,
            before_id,
            limit,
        })
        .await?;
    let next_cursor = page::next(&items, limit, |a| a.id);
    let mut items = items;
    let now = now_ms();
    for a in &mut items {
        state.silences.mark(a, now);
    }
    Ok(Json(AlarmPage { items, next_cursor }))
}

/// One alarm, with the residuals around its raise.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct AlarmDetail {
    /// The alarm.
    #[serde(flatten)]
    pub alarm: Alarm,
    /// The flight recorder's trace: residuals, thresholds and pose from 10 s before the raise
    /// to 5 s after (`complete` once those have passed). Null for an alarm without one (a
    /// stale alarm, or one raised before the recorder existed).
    pub trace: Option<Trace>,
    /// Its story, oldest first: raised, updated, acknowledged (with `acked_by` and `comment`
    /// in the alarm as it was then), noted and assigned (with their remark), cleared.
    pub events: Vec<StoryEvent>,
}

/// One event of an alarm's story.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct StoryEvent {
    /// Its place in the event log.
    pub seq: i64,
    /// What happened.
    #[schema(value_type = String)]
    pub event: crate::alarm::EventKind,
    /// Server time: of the raise, the clear, the acknowledgement or the remark; null for an
    /// update.
    pub at: Option<String>,
    /// The operator: who acknowledged, noted or assigned.
    pub by: Option<String>,
    /// The acknowledgement's comment, or the note.
    pub text: Option<String>,
    /// Whoever is on the alarm after this event.
    pub assignee: Option<String>,
}

impl From<Entry> for StoryEvent {
    fn from(e: Entry) -> Self {
        use crate::alarm::EventKind::*;
        let a = e.alarm;
        let (at, by, text) = match (e.event, e.remark) {
            (_, Some(r)) => (Some(r.at), Some(r.by), r.text),
            (Raised, None) => (Some(a.raised_at), None, None),
            (Cleared, None) => (a.cleared_at, None, None),
            (Acked, None) => (a.acked_at, a.acked_by, a.comment),
            (Updated | Noted | Assigned, None) => (None, None, None),
        };
        StoryEvent {
            seq: e.seq,
            event: e.event,
            at,
            by,
            text,
            assignee: a.assignee,
        }
    }
}

/// One alarm and the residuals around its raise: what an operator needs to judge it.
#[utoipa::path(
    get,
    path = "/alarms/{id}",
    operation_id = "get_alarm",
    extensions(("x-role" = json!("viewer"))),
    tag = "alarms",
    params(("id" = i64, Path, minimum = 1, description = "the alarm's id")),
    responses(
        (status = 200, description = "the alarm, its trace and its story", body = AlarmDetail),
        (status = 400, description = "an invalid id"),
        (status = 404, description = "no such alarm"),
    )
)]
pub async fn get(
    State(state): State<AppState>,
    viewer: Viewer,
    path: Result<Path<i64>, PathRejection>,
) -> Result<Json<AlarmDetail>, ApiError> {
    let Path(id) = path?;
    let alarm = visible(&state, &viewer.caller, id).await?;
    let trace = state.store.trace(id).await?;
    let events = state.store.alarm_events(id).await?;
    let events = events.into_iter().map(StoryEvent::from).collect();
    Ok(Json(AlarmDetail {
        alarm,
        trace,
        events,
    }))
}

/// Hands one change to the alarm log and waits for its commit: its event, if it made one.
pub(super) async fn commit(
    state: &AppState,
    req: Request,
    done: tokio::sync::oneshot::Receiver<Result<Vec<Entry>, CommitError>>,
) -> Result<Option<Entry>, ApiError> {
    state
        .alarms
        .send(req)
        .await
        .map_err(|_| ApiError::shutting_down())?;
    match done.await.map_err(|_| ApiError::shutting_down())? {
        Ok(entries) => Ok(entries.into_iter().next()),
        Err(e @ CommitError::Unavailable) => Err(ApiError::Unavailable(e.to_string())),
        Err(e @ CommitError::Change(_)) => Err(ApiError::internal(e)),
    }
}

/// An alarm the caller's scope admits (with the silence that holds it), or 404 as if there
/// were none.
pub(super) async fn visible(state: &AppState, caller: &Caller, id: i64) -> Result<Alarm, ApiError> {
    let mut a = state
        .store
        .alarm(id)
        .await?
        .filter(|a| caller.scope.admits(&a.vehicle))
        .ok_or_else(|| ApiError::NotFound(format!("no alarm {id}")))?;
    state.silences.mark(&mut a, now_ms());
    Ok(a)
}

/// A committed alarm as served: with the silence that holds it.
pub(super) fn served(state: &AppState, mut a: Alarm) -> Alarm {
    state.silences.mark(&mut a, now_ms());
    a
}

/// Who acknowledges an alarm, and why.
#[derive(Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct AckBody {
    /// The operator's name: with a named token, its name (the default; another is refused);
    /// with the bootstrap admin token, whoever it says (`bootstrap` by default).
    #[schema(min_length = 1, max_length = 200, pattern = "\\S", required = false)]
    by: Option<String>,
    /// A note for the history.
    #[schema(max_length = 2000)]
    comment: Option<String>,
}

/// Acknowledge an alarm, once: a second acknowledgement is 409, and the first stands.
#[utoipa::path(
    post,
    path = "/alarms/{id}/ack",
    operation_id = "ack_alarm",
    extensions(("x-role" = json!("operator"))),
    tag = "alarms",
    params(("id" = i64, Path, minimum = 1, description = "the alarm's id")),
    request_body = AckBody,
    responses(
        (status = 200, description = "the alarm, acknowledged", body = Alarm),
        (status = 400, description = "an invalid id or body"),
        (status = 404, description = "no such alarm"),
        (status = 409, description = "already acknowledged: the first acknowledgement stands"),
        (status = 503, description = "the database is unavailable"),
    )
)]
pub async fn ack(
    State(state): State<AppState>,
    operator: Operator,
    path: Result<Path<i64>, PathRejection>,
    body: Result<JsonObject<AckBody>, ApiError>,
) -> Result<Json<Alarm>, ApiError> {
    let Path(id) = path?;
    let JsonObject(b) = body?;
    let caller = &operator.caller;
    // Characters, as the description's maxLength counts them.
    if b.by
        .as_ref()
        .is_some_and(|by| by.trim().is_empty() || by.chars().count() > 200)
    {
        return Err(ApiError::BadRequest(
            "`by` must be 1 to 200 characters".into(),
        ));
    }
    let by = match b.by {
        Some(by) if caller.is_bootstrap() || by == caller.name => by,
        Some(by) => {
            return Err(ApiError::BadRequest(format!(
                "`by` is the token's name, {:?}, not {by:?}",
                caller.name
            )));
        }
        None => caller.name.clone(),
    };
    if b.comment.as_ref().is_some_and(|c| c.chars().count() > 2000) {
        return Err(ApiError::BadRequest(
            "`comment` is limited to 2000 characters".into(),
        ));
    }
    visible(&state, caller, id).await?;
    let detail = serde_json::json!({"by": by, "comment": b.comment});
    let (req, done) = Request::with_reply(Change::Ack {
        id,
        by,
        comment: b.comment,
        audit: Some(Box::new(operator.audit(Some(detail)))),
    });
    let Some(alarm) = commit(&state, req, done)
        .await?
        .map(|e| served(&state, e.alarm))
    else {
        // No event: the alarm is unknown, or it was acknowledged before (which stands).
        return Err(match state.store.alarm(id).await? {
            Some(a) => ApiError::Conflict(format!(
                "alarm {id} was already acknowledged by {:?} at {}; that acknowledgement stands",
                a.acked_by.unwrap_or_default(),
                a.acked_at.unwrap_or_default()
            )),
            None => ApiError::NotFound(format!("no alarm {id}")),
        });
    };
    Ok(Json(alarm))
}

/// Where a subscription starts.
#[derive(Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
pub struct StreamQuery {
    /// Replay every committed event after this seq from the store first.
    #[param(minimum = 0)]
    since_seq: Option<i64>,
}

/// Live alarm events (WebSocket): `{"type": "hello", "last_seq"}`, then
/// `{"type": "alarm", "seq", "event", "alarm"}` for each committed event in seq order, and
/// `{"type": "resync", "missed", "from_seq"}` after falling behind (the missed events follow
/// from the store). With `since_seq` the events after it are replayed first.
#[utoipa::path(
    get,
    path = "/alarms/stream",
    operation_id = "stream_alarms",
    extensions(("x-role" = json!("viewer"))),
    tag = "alarms",
    params(StreamQuery, AccessToken),
    responses(
        (status = 101, description = "switching protocols"),
        (status = 400, description = "an invalid since_seq"),
        (status = 403, description = "`access_token` from another origin"),
        (status = 426, description = "a plain request: this endpoint speaks WebSocket only"),
        (status = 503, description = "too many alarm subscribers"),
    )
)]
pub async fn stream(
    State(state): State<AppState>,
    viewer: Viewer,
    q: Result<Query<StreamQuery>, QueryRejection>,
    ws: Result<WebSocketUpgrade, WebSocketUpgradeRejection>,
) -> Result<Response, ApiError> {
    // Authentication first (an extractor): without a token the answer is 401, upgrade or
    // not. Then the query, then the upgrade: a bad query is 400 however it is asked.
    let Query(q) = q?;
    if q.since_seq.is_some_and(|s| s < 0) {
        return Err(ApiError::BadRequest(
            "since_seq must be non-negative".into(),
        ));
    }
    let ws = ws?;
    let permit = state
        .subscriber_permits
        .clone()
        .try_acquire_owned()
        .map_err(|_| ApiError::Unavailable("too many alarm subscribers".into()))?;
    let tasks = state.tasks.clone();
    let max = state.config.max_frame_bytes;
    Ok(socket::configure(ws, max).on_upgrade(move |socket| {
        tasks.track_future(subscriber(
            state,
            socket,
            q.since_seq,
            permit,
            viewer.0.caller,
        ))
    }))
}

fn message(m: &AlarmMessage) -> Message {
    Message::Text(serde_json::to_string(m).unwrap_or_default().into())
}

fn entry(e: &Entry) -> Message {
    Message::Text(
        serde_json::to_string(&AlarmMessage::Alarm(Box::new(e.clone())))
            .unwrap_or_default()
            .into(),
    )
}

/// Sends with the send timeout; false when the subscriber is gone or too slow.
async fn send(state: &AppState, socket: &mut WebSocket, m: Message) -> bool {
    socket::deliver(state, socket, m, "an alarm subscriber").await
}

async fn subscriber(
    state: AppState,
    mut socket: WebSocket,
    since: Option<i64>,
    _permit: OwnedSemaphorePermit,
    caller: Caller,
) {
    let (mut feed, current) = Feed::new(&state.hub, state.store.clone(), since).await;
    let hello = AlarmMessage::Hello { last_seq: current };
    let mut alive = send(&state, &mut socket, message(&hello)).await;
    while alive {
        tokio::select! {
            item = feed.next() => match item {
                Some(Item::Event(mut e)) if caller.scope.admits(&e.alarm.vehicle) => {
                    state.silences.mark(&mut e.alarm, now_ms());
                    alive = send(&state, &mut socket, entry(&e)).await
                }
                Some(Item::Event(_)) => {}
                Some(Item::Resync { missed, from_seq }) => {
                    state.metrics.subscribers_lagged.inc();
                    let m = AlarmMessage::Resync { missed, from_seq };
                    alive = send(&state, &mut socket, message(&m)).await;
                }
                None => {
                    socket::close_shutting_down(&mut socket).await;
                    break;
                }
            },
            // A subscriber has nothing to say: whatever it sends is read and dropped, so that
            // it costs nothing.
            m = socket.recv() => match socket::received(&state, &mut socket, m).await {
                Received::End => break,
                Received::Text(_) | Received::Binary(_) | Received::Handled => {}
            },
            _ = state.cancel.cancelled() => {
                socket::close_shutting_down(&mut socket).await;
                break;
            }
            _ = caller.revoked.cancelled() => {
                socket::send_close(&mut socket, 1008, socket::TOKEN_REVOKED).await;
                break;
            }
        }
    }
}
