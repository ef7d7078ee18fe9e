//! The audit trail: what each operator did and was refused. A change's entry is written in
//! the change's own transaction by its handler; [`record`], around every request, writes the
//! rest from what the role extractors left in the request's [`Slot`]: refusals (403 always,
//! 401 once a token and a minute) and mutating calls that failed. `GET /audit` pages it.

use super::AppState;
use super::error::ApiError;
use super::extract::{Admin, Decided, Slot};
use super::page;
use crate::server::access::{AuditEntry, Outcome, Role};
use crate::server::clock::{format_unix_millis, unix_millis};
use crate::server::store::AuditQuery;
use axum::Json;
use axum::extract::rejection::QueryRejection;
use axum::extract::{Query, Request, State};
use axum::http::Method;
use axum::middleware::Next;
use axum::response::Response;
use serde::{Deserialize, Serialize};

/// The middleware: a slot in every request, and after the answer the entries its handler
/// could not write.
pub async fn record(State(state): State<AppState>, mut req: Request, next: Next) -> Response {
    let slot = Slot::default();
    req.extensions_mut().insert(slot.clone());
    let mutating = !matches!(*req.method(), Method::GET | Method::HEAD | Method::OPTIONS);
    let response = next.run(req).await;
    let Some(Decided { mut entry, key }) = slot.take() else {
        return response;
    };
    let status = response.status();
    let write = match entry.outcome {
        Outcome::Unauthenticated => state.failed_logins.due(&key, entry.at_ms),
        Outcome::Denied => true,
        Outcome::Ok if mutating && !status.is_success() => {
            entry.outcome = Outcome::Failed;
            entry.detail = Some(serde_json::json!({"status": status.as_u16()}).to_string());
            true
        }
        Outcome::Ok | Outcome::Failed => false,
    };
    if write && let Err(e) = state.store.audit(&entry).await {
        tracing::error!("audit: writing {} on {}: {e}", entry.action, entry.target);
    }
    response
}

/// The filters and page of `GET /audit`.
#[derive(Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct AuditParams {
    /// One actor: a token's name, `bootstrap` or `anonymous`.
    #[param(max_length = 256)]
    actor: Option<String>,
    /// One action (an operation id, such as `ack_alarm`).
    #[param(max_length = 256)]
    action: Option<String>,
    /// One target (`vehicles/robot7`), or every target under one that ends in `/`
    /// (`vehicles/`).
    #[param(max_length = 256)]
    target: Option<String>,
    /// At or after this time (RFC 3339 UTC).
    #[param(format = DateTime, pattern = "^[0-9]{4}-[0-9]{2}-[0-9]{2}T[0-9]{2}:[0-9]{2}:[0-9]{2}(\\.[0-9]{1,9})?(Z|\\+00:00)$")]
    since: Option<String>,
    /// Entries a page, 100 by default.
    #[param(minimum = 1, maximum = 1000)]
    limit: Option<i64>,
    /// `next_cursor` of the previous page.
    #[param(pattern = "^[0-9]{1,18}$")]
    cursor: Option<String>,
}

/// One audit entry as the API shows it.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct AuditRecord {
    /// Its id, in the order written.
    pub id: i64,
    /// When (server time, RFC 3339).
    pub at: String,
    /// The token's name, `bootstrap` (the admin token of `serve --admin-token`) or
    /// `anonymous` (no valid token).
    pub actor: String,
    /// The actor's role, when it had a valid token.
    pub role: Option<Role>,
    /// The operation id.
    pub action: String,
    /// What it acted on: `vehicles/robot7`, `alarms/12`, `tokens/3`.
    pub target: String,
    /// What was asked, or why it was refused.
    #[schema(value_type = Option<Object>)]
    pub detail: Option<serde_json::Value>,
    /// How it ended.
    pub outcome: Outcome,
}

impl From<AuditEntry> for AuditRecord {
    fn from(e: AuditEntry) -> Self {
        AuditRecord {
            id: e.id,
            at: format_unix_millis(e.at_ms),
            actor: e.actor,
            role: e.role,
            action: e.action,
            target: e.target,
            detail: e.detail.and_then(|d| serde_json::from_str(&d).ok()),
            outcome: e.outcome,
        }
    }
}

/// A page of the audit trail, newest first.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct AuditPage {
    /// The entries.
    pub items: Vec<AuditRecord>,
    /// Pass as `cursor` for the next page; null on the last.
    pub next_cursor: Option<String>,
}

/// The audit trail, newest first: every change an operator made and every refusal, filtered,
/// a page at a time.
#[utoipa::path(
    get,
    path = "/audit",
    operation_id = "list_audit",
    tag = "access",
    params(AuditParams),
    extensions(("x-role" = json!("admin"))),
    responses(
        (status = 200, description = "a page", body = AuditPage),
        (status = 400, description = "an invalid filter or cursor"),
        (status = 403, description = "a token limited to some vehicles"),
    )
)]
pub async fn list(
    State(state): State<AppState>,
    admin: Admin,
    q: Result<Query<AuditParams>, QueryRejection>,
) -> Result<Json<AuditPage>, ApiError> {
    if let Some(p) = admin.caller.scope.as_prefix() {
        // The trail names every vehicle and token: none of it is a scoped token's to read.
        return Err(ApiError::Forbidden(format!(
            "the audit covers every vehicle; a token limited to {p:?} cannot read it"
        )));
    }
    let Query(q) = q?;
    for (name, v) in [
        ("actor", &q.actor),
        ("action", &q.action),
        ("target", &q.target),
    ] {
        if v.as_ref().is_some_and(|v| v.chars().count() > 256) {
            return Err(ApiError::BadRequest(format!(
                "{name} is at most 256 characters"
            )));
        }
    }
    let since_ms = page::since(q.since.as_deref())?.map(unix_millis);
    let limit = page::limit(q.limit, 100, 1000)?;
    let before_id = page::cursor(q.cursor.as_deref())?;
    let items = state
        .store
        .audit_page(&AuditQuery {
            actor: q.actor,
            action: q.action,
            target: q.target,
            since_ms,
            before_id,
            limit,
        })
        .await?;
    let next_cursor = page::next(&items, limit, |e| e.id);
    Ok(Json(AuditPage {
        items: items.into_iter().map(AuditRecord::from).collect(),
        next_cursor,
    }))
}
