//! What operators add to an alarm besides an acknowledgement: notes, and who is on it. Each
//! is an event of the alarm log (`noted`, `assigned`), streamed like the others and written
//! with its audit entry.

use super::AppState;
use super::alarms::{commit, served, visible};
use super::error::ApiError;
use super::extract::{JsonObject, Operator};
use crate::alarm::Alarm;
use crate::server::alarm_log::Request;
use crate::server::store::Change;
use axum::Json;
use axum::extract::rejection::PathRejection;
use axum::extract::{Path, State};
use axum::http::StatusCode;
use serde::Deserialize;

/// Characters a note may have.
const MAX_NOTE: usize = 2000;
/// Characters an assignee's name may have.
const MAX_NAME: usize = 200;

/// A note.
#[derive(Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct NoteBody {
    /// What the operator has to say: 1 to 2000 characters.
    #[schema(min_length = 1, max_length = 2000, pattern = "\\S")]
    text: String,
}

/// Who is on the alarm.
#[derive(Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct AssigneeBody {
    /// The assignee: 1 to 200 characters; null to leave it to no one.
    #[schema(min_length = 1, max_length = 200, pattern = "\\S")]
    name: Option<String>,
}

fn bounded(what: &str, text: &str, max: usize) -> Result<(), ApiError> {
    // Characters, as the description's maxLength counts them.
    if text.trim().is_empty() || text.chars().count() > max {
        return Err(ApiError::BadRequest(format!(
            "`{what}` must be 1 to {max} characters, not all spaces"
        )));
    }
    Ok(())
}

/// Commits an operator's `change` to alarm `id`, one the token sees: the alarm after it, as
/// served, or 404 as if there were none.
async fn on_alarm(
    state: &AppState,
    operator: &Operator,
    id: i64,
    change: Change,
) -> Result<Alarm, ApiError> {
    visible(state, &operator.caller, id).await?;
    let (req, done) = Request::with_reply(change);
    let entry = commit(state, req, done).await?;
    let entry = entry.ok_or_else(|| ApiError::NotFound(format!("no alarm {id}")))?;
    Ok(served(state, entry.alarm))
}

/// Add a note to an alarm (201): a `noted` event, whose remark has the note, its author (the
/// token's name) and time.
#[utoipa::path(
    post,
    path = "/alarms/{id}/notes",
    operation_id = "note_alarm",
    extensions(("x-role" = json!("operator"))),
    tag = "alarms",
    params(("id" = i64, Path, minimum = 1, description = "the alarm's id")),
    request_body = NoteBody,
    responses(
        (status = 201, description = "noted: the alarm", body = Alarm),
        (status = 400, description = "an invalid id or body"),
        (status = 404, description = "no such alarm"),
        (status = 503, description = "the database is unavailable"),
    )
)]
pub async fn note(
    State(state): State<AppState>,
    operator: Operator,
    path: Result<Path<i64>, PathRejection>,
    body: Result<JsonObject<NoteBody>, ApiError>,
) -> Result<(StatusCode, Json<Alarm>), ApiError> {
    let Path(id) = path?;
    let JsonObject(b) = body?;
    bounded("text", &b.text, MAX_NOTE)?;
    let detail = serde_json::json!({"text": b.text});
    let change = Change::Note {
        id,
        by: operator.caller.name.clone(),
        text: b.text,
        audit: Some(Box::new(operator.audit(Some(detail)))),
    };
    let alarm = on_alarm(&state, &operator, id, change).await?;
    Ok((StatusCode::CREATED, Json(alarm)))
}

/// Say who is on an alarm, or (null) no one: an `assigned` event.
#[utoipa::path(
    put,
    path = "/alarms/{id}/assignee",
    operation_id = "assign_alarm",
    extensions(("x-role" = json!("operator"))),
    tag = "alarms",
    params(("id" = i64, Path, minimum = 1, description = "the alarm's id")),
    request_body = AssigneeBody,
    responses(
        (status = 200, description = "assigned: the alarm", body = Alarm),
        (status = 400, description = "an invalid id or body"),
        (status = 404, description = "no such alarm"),
        (status = 503, description = "the database is unavailable"),
    )
)]
pub async fn assign(
    State(state): State<AppState>,
    operator: Operator,
    path: Result<Path<i64>, PathRejection>,
    body: Result<JsonObject<AssigneeBody>, ApiError>,
) -> Result<Json<Alarm>, ApiError> {
    let Path(id) = path?;
    let JsonObject(b) = body?;
    if let Some(n) = &b.name {
        bounded("name", n, MAX_NAME)?;
    }
    let detail = serde_json::json!({"name": b.name});
    let change = Change::Assign {
        id,
        by: operator.caller.name.clone(),
        name: b.name,
        audit: Some(Box::new(operator.audit(Some(detail)))),
    };
    Ok(Json(on_alarm(&state, &operator, id, change).await?))
}
