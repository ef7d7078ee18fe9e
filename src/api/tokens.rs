//! Named operator tokens: `POST /tokens` makes one (its secret shown this once), `GET /tokens`
//! lists the live ones, `DELETE /tokens/{id}` revokes one at once: its open WebSockets close
//! with 1008. A scoped admin manages only tokens within its own scope.

use super::AppState;
use super::error::ApiError;
use super::extract::{Admin, JsonObject, Viewer, hash_token, new_token};
use crate::server::access::{ANONYMOUS, BOOTSTRAP, Role, Scope, TokenRow, now_ms};
use crate::server::clock::{format_unix_millis, parse_rfc3339_utc, unix_millis};
use axum::Json;
use axum::extract::rejection::PathRejection;
use axum::extract::{Path, State};
use axum::http::StatusCode;
use serde::{Deserialize, Serialize};

/// A new token.
#[derive(Debug, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct NewToken {
    /// Who holds it, as the audit and acknowledgements name them: 1 to 64 of
    /// `A-Z a-z 0-9 _ . @ -`, unique among live tokens (`bootstrap` and `anonymous` are taken).
    #[schema(pattern = "^[A-Za-z0-9_.@-]{1,64}$")]
    pub name: String,
    /// What it may do.
    pub role: Role,
    /// Only vehicles whose id starts with this (1 to 64 of `A-Z a-z 0-9 _ . -`); every vehicle
    /// when absent.
    #[schema(pattern = "^[A-Za-z0-9_.-]{1,64}$", required = false)]
    pub vehicles: Option<String>,
    /// When it stops working (RFC 3339 UTC, in the future); never when absent.
    #[schema(format = DateTime, required = false, pattern = "^[0-9]{4}-[0-9]{2}-[0-9]{2}T[0-9]{2}:[0-9]{2}:[0-9]{2}(\\.[0-9]{1,9})?(Z|\\+00:00)$")]
    pub expires_at: Option<String>,
}

/// A token without its secret.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct TokenInfo {
    /// Its id (`DELETE /tokens/{id}`).
    pub id: i64,
    /// Who holds it.
    pub name: String,
    /// What it may do.
    pub role: Role,
    /// The vehicle id prefix it is limited to; null for every vehicle.
    pub vehicles: Option<String>,
    /// When it was made.
    pub created_at: String,
    /// When it stops working; null for never.
    pub expires_at: Option<String>,
    /// When it last authenticated a request (to the second); null if never.
    pub last_used_at: Option<String>,
}

impl From<&TokenRow> for TokenInfo {
    fn from(t: &TokenRow) -> Self {
        TokenInfo {
            id: t.id,
            name: t.name.clone(),
            role: t.role,
            vehicles: t.vehicles.clone(),
            created_at: format_unix_millis(t.created_ms),
            expires_at: t.expires_ms.map(format_unix_millis),
            last_used_at: t.last_used_ms.map(format_unix_millis),
        }
    }
}

/// A token just made: its secret, shown only this once.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct CreatedToken {
    /// The token.
    #[serde(flatten)]
    pub info: TokenInfo,
    /// The secret to send as `Authorization: Bearer <token>`; only its SHA-256 is stored.
    pub token: String,
}

/// `GET /tokens`.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct TokenList {
    /// The live tokens (revoked ones are gone), by id.
    pub items: Vec<TokenInfo>,
}

/// `{id}` of a token.
#[derive(Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Path)]
pub struct TokenPath {
    /// The token's id.
    #[param(minimum = 1)]
    pub id: i64,
}

fn id_chars(s: &str, extra: &[u8]) -> bool {
    (1..=64).contains(&s.len())
        && s.bytes()
            .all(|b| b.is_ascii_alphanumeric() || b"_.-".contains(&b) || extra.contains(&b))
}

/// The row of a valid request, or what is wrong with it.
pub fn validate(t: NewToken, within: &Scope, now: i64) -> Result<TokenRow, ApiError> {
    if !id_chars(&t.name, b"@") {
        return Err(ApiError::BadRequest(format!(
            "name must be 1 to 64 of A-Z a-z 0-9 _ . @ -; got {:?}",
            t.name
        )));
    }
    if t.name == BOOTSTRAP || t.name == ANONYMOUS {
        return Err(ApiError::BadRequest(format!(
            "the name {:?} is the audit's own",
            t.name
        )));
    }
    if let Some(v) = &t.vehicles
        && !id_chars(v, b"")
    {
        return Err(ApiError::BadRequest(format!(
            "vehicles must be an id prefix: 1 to 64 of A-Z a-z 0-9 _ . -; got {v:?}"
        )));
    }
    // A scoped admin makes tokens within its scope, never wider.
    if let Some(p) = within.as_prefix()
        && !t.vehicles.as_deref().is_some_and(|v| v.starts_with(p))
    {
        return Err(ApiError::Forbidden(format!(
            "a token limited to {p:?} makes only tokens whose vehicles start with {p:?}"
        )));
    }
    let expires_ms = match &t.expires_at {
        Some(s) => {
            let at = parse_rfc3339_utc(s).map(unix_millis).ok_or_else(|| {
                ApiError::BadRequest(format!(
                    "expires_at must be an RFC 3339 UTC time such as 2027-01-01T00:00:00Z; got {s:?}"
                ))
            })?;
            if at <= now {
                return Err(ApiError::BadRequest(format!("expires_at {s:?} has passed")));
            }
            Some(at)
        }
        None => None,
    };
    Ok(TokenRow {
        id: 0,
        name: t.name,
        role: t.role,
        vehicles: t.vehicles,
        secret_hash: String::new(),
        created_ms: now,
        expires_ms,
        revoked_ms: None,
        last_used_ms: None,
    })
}

/// Make a named token (201, with its secret, shown this once).
#[utoipa::path(
    post,
    path = "/tokens",
    operation_id = "create_token",
    tag = "access",
    request_body = NewToken,
    extensions(("x-role" = json!("admin"))),
    responses(
        (status = 201, description = "made: the token and its secret, shown this once", body = CreatedToken),
        (status = 400, description = "an invalid name, role, scope or expiry"),
        (status = 409, description = "a live token already has that name"),
        (status = 413, description = "body over the size limit"),
    )
)]
pub async fn create(
    State(state): State<AppState>,
    admin: Admin,
    body: Result<JsonObject<NewToken>, ApiError>,
) -> Result<(StatusCode, Json<CreatedToken>), ApiError> {
    let JsonObject(body) = body?;
    let now = now_ms();
    let mut row = validate(body, &admin.caller.scope, now)?;
    let secret = new_token()?;
    row.secret_hash = hash_token(&secret);
    let detail = serde_json::json!({
        "name": row.name, "role": row.role, "vehicles": row.vehicles,
        "expires_at": row.expires_ms.map(format_unix_millis),
    });
    let row = state.tokens.create(row, &admin.audit(Some(detail))).await?;
    let info = TokenInfo::from(&row);
    Ok((
        StatusCode::CREATED,
        Json(CreatedToken {
            info,
            token: secret,
        }),
    ))
}

/// Who a token is: what the dashboard shows, and what it offers.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct WhoAmI {
    /// The token's name, or `bootstrap`.
    pub name: String,
    /// Its role.
    pub role: Role,
    /// The vehicle id prefix it is limited to; null for every vehicle.
    pub vehicles: Option<String>,
}

/// The caller's own name, role and scope.
#[utoipa::path(
    get,
    path = "/whoami",
    operation_id = "whoami",
    tag = "access",
    extensions(("x-role" = json!("viewer"))),
    responses(
        (status = 200, description = "who the token is", body = WhoAmI),
    )
)]
pub async fn whoami(viewer: Viewer) -> Json<WhoAmI> {
    let c = &viewer.caller;
    Json(WhoAmI {
        name: c.name.clone(),
        role: c.role,
        vehicles: c.scope.as_prefix().map(Into::into),
    })
}

/// Whether a scoped admin may see a token: its scope lies within the admin's.
fn within(scope: &Scope, t: &TokenRow) -> bool {
    match scope.as_prefix() {
        None => true,
        Some(p) => t.vehicles.as_deref().is_some_and(|v| v.starts_with(p)),
    }
}

/// The live tokens, without their secrets.
#[utoipa::path(
    get,
    path = "/tokens",
    operation_id = "list_tokens",
    tag = "access",
    extensions(("x-role" = json!("admin"))),
    responses(
        (status = 200, description = "the live tokens", body = TokenList),
    )
)]
pub async fn list(
    State(state): State<AppState>,
    admin: Admin,
) -> Result<Json<TokenList>, ApiError> {
    let rows = state.tokens.list().await?;
    let items = rows
        .iter()
        .filter(|t| within(&admin.caller.scope, t))
        .map(TokenInfo::from)
        .collect();
    Ok(Json(TokenList { items }))
}

/// Revoke a token at once: it is refused from now on (on every node of a cluster within a
/// second), and its open WebSockets close with 1008.
#[utoipa::path(
    delete,
    path = "/tokens/{id}",
    operation_id = "revoke_token",
    tag = "access",
    params(TokenPath),
    extensions(("x-role" = json!("admin"))),
    responses(
        (status = 204, description = "revoked"),
        (status = 400, description = "an invalid id"),
        (status = 404, description = "no live token of that id"),
    )
)]
pub async fn revoke(
    State(state): State<AppState>,
    admin: Admin,
    path: Result<Path<TokenPath>, PathRejection>,
) -> Result<StatusCode, ApiError> {
    let Path(TokenPath { id }) = path?;
    let gone = || ApiError::NotFound(format!("no live token {id}"));
    let rows = state.tokens.list().await?;
    let t = rows.iter().find(|t| t.id == id).ok_or_else(gone)?;
    if !within(&admin.caller.scope, t) {
        return Err(gone());
    }
    let detail = serde_json::json!({"name": t.name, "role": t.role});
    if !state.tokens.revoke(id, &admin.audit(Some(detail))).await? {
        return Err(gone());
    }
    Ok(StatusCode::NO_CONTENT)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn new(name: &str, vehicles: Option<&str>, expires_at: Option<&str>) -> NewToken {
        NewToken {
            name: name.into(),
            role: Role::Viewer,
            vehicles: vehicles.map(Into::into),
            expires_at: expires_at.map(Into::into),
        }
    }

    #[test]
    fn a_token_request_is_checked_field_by_field() {
        let now = 1_800_000_000_000;
        let ok = validate(new("alice@site", Some("site-a-"), None), &Scope::all(), now);
        assert_eq!(ok.unwrap().vehicles.as_deref(), Some("site-a-"));
        for bad in ["", "bob smith", "bootstrap", "anonymous", &"x".repeat(65)] {
            let r = validate(new(bad, None, None), &Scope::all(), now);
            assert!(matches!(r, Err(ApiError::BadRequest(_))), "{bad:?}");
        }
        let r = validate(new("a", Some("site a"), None), &Scope::all(), now);
        assert!(matches!(r, Err(ApiError::BadRequest(_))));
        let r = validate(
            new("a", None, Some("2020-01-01T00:00:00Z")),
            &Scope::all(),
            now,
        );
        assert!(matches!(r, Err(ApiError::BadRequest(d)) if d.contains("passed")));
        let r = validate(new("a", None, Some("tomorrow")), &Scope::all(), now);
        assert!(matches!(r, Err(ApiError::BadRequest(_))));
        let later = validate(
            new("a", None, Some("2030-01-01T00:00:00Z")),
            &Scope::all(),
            now,
        );
        assert_eq!(later.unwrap().expires_ms, Some(1_893_456_000_000));
    }

    #[test]
    fn a_scoped_admin_makes_tokens_only_within_its_scope() {
        let site = Scope::prefix(Some("site-a-".into()));
        let now = 0;
        assert!(validate(new("a", Some("site-a-7"), None), &site, now).is_ok());
        for wider in [None, Some("site-"), Some("site-b-")] {
            let r = validate(new("a", wider, None), &site, now);
            assert!(matches!(r, Err(ApiError::Forbidden(_))), "{wider:?}");
        }
    }
}
