//! Authentication as extractors. Operators send `Authorization: Bearer <token>`, a named
//! token or the bootstrap admin's, and each operation takes the role it needs ([`Viewer`],
//! [`Operator`], [`Admin`]); each vehicle's ingest endpoints take that vehicle's device token
//! ([`Device`]), stored only as a SHA-256 hash. A browser WebSocket, which cannot set headers,
//! may pass the token as `?access_token=` on an upgrade request; such requests must come with
//! an `Origin` that matches the `Host` they are sent to, or one the operator allowed.

use super::AppState;
use super::error::ApiError;
use crate::server::access::{ANONYMOUS, AuditEntry, Caller, Lookup, Outcome, Role, now_ms};
use crate::server::registry::VehicleHandle;
use crate::wire::VehicleId;
use axum::extract::{FromRequestParts, MatchedPath, Path, Query};
use axum::http::request::Parts;
use axum::http::{HeaderMap, header};
use serde::Deserialize;
use sha2::{Digest, Sha256};
use std::sync::{Arc, Mutex};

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

/// `?access_token=`: the token of a browser's WebSocket, which cannot set headers (same
/// origin only).
#[derive(Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
pub struct AccessToken {
    /// The token, for a browser's WebSocket upgrade from the server's own origin.
    access_token: Option<String>,
}

/// A JSON object body as `T`: serde alone would also read a struct from an array of its
/// fields, which the description does not admit. Refused with 400 naming what is wrong
/// (413 over the size limit).
#[derive(Debug)]
pub struct JsonObject<T>(pub T);

impl<T: serde::de::DeserializeOwned, S: Send + Sync> axum::extract::FromRequest<S>
    for JsonObject<T>
{
    type Rejection = ApiError;

    async fn from_request(req: axum::extract::Request, state: &S) -> Result<Self, ApiError> {
        let json = req
            .headers()
            .get(header::CONTENT_TYPE)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.split(';').next())
            .is_some_and(|m| {
                let m = m.trim();
                m == "application/json" || (m.starts_with("application/") && m.ends_with("+json"))
            });
        if !json {
            return Err(ApiError::BadRequest(
                "expected `Content-Type: application/json`".into(),
            ));
        }
        let body = axum::body::Bytes::from_request(req, state).await?;
        if body.iter().find(|b| !b.is_ascii_whitespace()) != Some(&b'{') {
            return Err(ApiError::BadRequest("the body is a JSON object".into()));
        }
        let axum::Json(t) = axum::Json::<T>::from_bytes(&body)?;
        Ok(JsonObject(t))
    }
}

/// `{id}` of a vehicle's paths, refused with 400 unless it is a [`VehicleId`].
#[derive(Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Path)]
pub struct VehiclePath {
    /// The vehicle's id: 1 to 64 of `A-Z a-z 0-9 _ . -`.
    #[param(value_type = String, pattern = "^[A-Za-z0-9_.-]{1,64}$")]
    pub id: VehicleId,
}

/// The token a request carries: the bearer header, or (browser WebSockets) `access_token`
/// with a matching Origin.
fn presented(parts: &Parts, allowed: &[String]) -> Result<Option<String>, ApiError> {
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
    let Some(t) = Query::<AccessToken>::try_from_uri(&parts.uri)
        .ok()
        .and_then(|Query(q)| q.access_token)
    else {
        return Ok(None);
    };
    // The server speaks plain HTTP: its own origin is http://HOST, port included.
    let host = headers.get(header::HOST).and_then(|h| h.to_str().ok());
    let origin = headers.get(header::ORIGIN).and_then(|o| o.to_str().ok());
    match (origin, host) {
        (Some(o), Some(h)) if o.strip_prefix("http://") == Some(h) => {}
        // Origins the operator named (`serve --allow-origin`), such as Foxglove's web app.
        (Some(o), _) if allowed.iter().any(|a| a == o) => {}
        (None, _) => {
            return Err(ApiError::Forbidden(
                "access_token is accepted only with an Origin header (a browser's); \
                 other clients send `Authorization: Bearer <token>`"
                    .into(),
            ));
        }
        (Some(o), _) => {
            return Err(ApiError::Forbidden(format!(
                "access_token is accepted only from the server's own origin, not {o}"
            )));
        }
    }
    Ok(Some(t))
}

/// What the role extractor decided about a request, for [`super::audit::record`], which puts a
/// slot in every request and reads it after the answer.
#[derive(Debug, Clone, Default)]
pub struct Slot(Arc<Mutex<Option<Decided>>>);

#[derive(Debug)]
pub struct Decided {
    /// The entry, as far as the extractor can tell.
    pub entry: AuditEntry,
    /// The token's hash, for the limit on failed authentications.
    pub key: String,
}

impl Slot {
    fn put(&self, d: Decided) {
        *self.0.lock().unwrap_or_else(|e| e.into_inner()) = Some(d);
    }

    /// What was decided, once.
    pub fn take(&self) -> Option<Decided> {
        self.0.lock().unwrap_or_else(|e| e.into_inner()).take()
    }

    /// The request was refused.
    pub fn refused(
        &self,
        outcome: Outcome,
        key: String,
        caller: Option<&Caller>,
        action: &str,
        target: &str,
        why: &ApiError,
    ) {
        let entry = AuditEntry {
            id: 0,
            at_ms: now_ms(),
            actor: caller.map_or(ANONYMOUS.into(), |c| c.name.clone()),
            role: caller.map(|c| c.role),
            action: action.into(),
            target: target.into(),
            detail: Some(serde_json::json!({"detail": why.to_string()}).to_string()),
            outcome,
        };
        self.put(Decided { entry, key });
    }

    /// The request may go on: its handler writes the entry if it changes something.
    pub fn authorized(&self, caller: &Caller, action: &str, target: &str) {
        let entry = AuditEntry {
            id: 0,
            at_ms: now_ms(),
            actor: caller.name.clone(),
            role: Some(caller.role),
            action: action.into(),
            target: target.into(),
            detail: None,
            outcome: Outcome::Ok,
        };
        self.put(Decided {
            entry,
            key: String::new(),
        });
    }
}

/// A request's operator, authorized for the operation: who, and the audit entry's action
/// (the operation id) and target (the path's resource, such as `vehicles/robot7`).
#[derive(Debug, Clone)]
pub struct Authorized {
    /// Who.
    pub caller: Caller,
    /// The operation id.
    pub action: &'static str,
    /// What it acts on.
    pub target: String,
}

impl Authorized {
    /// The audit entry of this operation, done, with what was asked.
    pub fn audit(&self, detail: Option<serde_json::Value>) -> AuditEntry {
        AuditEntry {
            id: 0,
            at_ms: now_ms(),
            actor: self.caller.name.clone(),
            role: Some(self.caller.role),
            action: self.action.into(),
            target: self.target.clone(),
            detail: detail.map(|d| d.to_string()),
            outcome: Outcome::Ok,
        }
    }

    /// A vehicle this token may see, or 404 as if there were none.
    pub fn vehicle(&self, state: &AppState, id: &str) -> Result<Arc<VehicleHandle>, ApiError> {
        let v = self.caller.scope.admits(id).then(|| state.fleet.get(id));
        v.flatten()
            .ok_or_else(|| ApiError::NotFound(format!("no vehicle {id:?}")))
    }
}

/// The resource a path names, for the audit: `/api/v1/alarms/12/ack` → `alarms/12`.
fn target_of(path: &str) -> String {
    let rest = path
        .strip_prefix("/api/v1/")
        .unwrap_or(path.trim_start_matches('/'));
    rest.split('/').take(2).collect::<Vec<_>>().join("/")
}

/// Who the request's token is, then whether its role suffices; what was decided is left in
/// the request's audit slot, for [`super::audit::record`].
async fn authorize(
    parts: &mut Parts,
    state: &AppState,
    needed: Role,
) -> Result<Authorized, ApiError> {
    let action = parts
        .extensions
        .get::<MatchedPath>()
        .and_then(|p| super::openapi::operation_id(&parts.method, p.as_str()))
        .unwrap_or("unknown");
    let target = target_of(parts.uri.path());
    let slot = parts.extensions.get::<Slot>().cloned().unwrap_or_default();
    let refuse = |outcome, key: String, caller: Option<&Caller>, e: ApiError| {
        slot.refused(outcome, key, caller, action, &target, &e);
        e
    };
    let presented = match presented(parts, &state.config.allowed_origins) {
        Ok(p) => p,
        // Development mode: a malformed header is no token.
        Err(ApiError::Unauthorized(_)) if state.config.admin_token.is_none() => None,
        Err(e @ ApiError::Unauthorized(_)) => {
            return Err(refuse(Outcome::Unauthenticated, String::new(), None, e));
        }
        Err(e) => return Err(e),
    };
    let caller = match (presented, &state.config.admin_token) {
        (None, None) => Caller::bootstrap(),
        (None, Some(_)) => {
            let e = ApiError::Unauthorized("this endpoint needs an operator token".into());
            return Err(refuse(Outcome::Unauthenticated, String::new(), None, e));
        }
        (Some(t), admin)
            if admin
                .as_ref()
                .is_some_and(|a| same(t.as_bytes(), a.as_bytes())) =>
        {
            Caller::bootstrap()
        }
        (Some(t), admin) => {
            let h = hash_token(&t);
            let why = match state.tokens.lookup(&h, now_ms()).await? {
                Lookup::Valid(c) => Ok(c),
                Lookup::Expired => Err("this token has expired"),
                Lookup::Revoked => Err("this token has been revoked"),
                // Development mode: a token that is not ours is no token.
                Lookup::Unknown if admin.is_none() => Ok(Caller::bootstrap()),
                Lookup::Unknown if state.fleet.owner_of(&h).is_some() => {
                    let e = ApiError::Forbidden(
                        "a device token cannot be used for operator endpoints".into(),
                    );
                    return Err(refuse(Outcome::Denied, h, None, e));
                }
                Lookup::Unknown => Err("invalid token"),
            };
            match why {
                Ok(c) => c,
                Err(why) => {
                    let e = ApiError::Unauthorized(why.into());
                    return Err(refuse(Outcome::Unauthenticated, h, None, e));
                }
            }
        }
    };
    if caller.role < needed {
        let e = ApiError::Forbidden(format!(
            "{action} needs the {needed} role; {} is {} {}",
            caller.name,
            if caller.role == Role::Admin {
                "an"
            } else {
                "a"
            },
            caller.role
        ));
        return Err(refuse(Outcome::Denied, String::new(), Some(&caller), e));
    }
    slot.authorized(&caller, action, &target);
    Ok(Authorized {
        caller,
        action,
        target,
    })
}

macro_rules! role_extractor {
    ($(#[$doc:meta])* $name:ident, $role:expr) => {
        $(#[$doc])*
        #[derive(Debug, Clone)]
        pub struct $name(pub Authorized);

        impl FromRequestParts<AppState> for $name {
            type Rejection = ApiError;

            async fn from_request_parts(
                parts: &mut Parts,
                state: &AppState,
            ) -> Result<Self, ApiError> {
                authorize(parts, state, $role).await.map($name)
            }
        }

        impl std::ops::Deref for $name {
            type Target = Authorized;

            fn deref(&self) -> &Authorized {
                &self.0
            }
        }
    };
}

role_extractor!(
    /// A token with the viewer role or above: every GET and the read-only streams.
    Viewer,
    Role::Viewer
);
role_extractor!(
    /// A token with the operator role or above: acknowledgements and the like.
    Operator,
    Role::Operator
);
role_extractor!(
    /// A token with the admin role: vehicles, tokens and the audit.
    Admin,
    Role::Admin
);

/// The vehicle of the path's `{id}`, authenticated by its own device token. A connection
/// resolves it once and keeps the handle.
#[derive(Debug, Clone)]
pub struct Device(pub Arc<VehicleHandle>);

impl FromRequestParts<AppState> for Device {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &AppState) -> Result<Self, ApiError> {
        let Path(id) = Path::<String>::from_request_parts(parts, state).await?;
        let t = presented(parts, &state.config.allowed_origins)?.ok_or_else(|| {
            ApiError::Unauthorized("this endpoint needs the vehicle's device token".into())
        })?;
        if state.cancel.is_cancelled() {
            // The fleet lets go of every vehicle at shutdown: past this point a vehicle would
            // read its own token as invalid, and stop.
            return Err(ApiError::shutting_down());
        }
        // The token first: without a valid one, a registered id and an unknown one get the
        // same answer, so that ids cannot be enumerated.
        let h = hash_token(&t);
        if state.fleet.owner_of(&h).is_none() {
            return Err(ApiError::Unauthorized("invalid device token".into()));
        }
        let Some(v) = state.fleet.get(&id) else {
            return Err(ApiError::NotFound(format!("no vehicle {id:?}")));
        };
        if same(v.token_hash.as_bytes(), h.as_bytes()) {
            return Ok(Device(v));
        }
        Err(ApiError::Forbidden(format!(
            "this device token is not {id:?}'s"
        )))
    }
}

#[cfg(test)]
mod tests {
    use crate::api::testing::{ADMIN, call, register, request, respond, server};
    use axum::body::Body;
    use axum::http::{Request, StatusCode, header};

    #[tokio::test]
    async fn operator_takes_only_the_admin_token() {
        let (s, _db) = server("extract-operator").await;
        let device = register(&s, "ugv1").await;
        let list = |t| request("GET", "/api/v1/vehicles", t, "");
        let (status, body) = call(&s, list(None)).await;
        assert_eq!(status, StatusCode::UNAUTHORIZED);
        assert_eq!(body["status"], 401);
        assert_eq!(
            call(&s, list(Some("nope"))).await.0,
            StatusCode::UNAUTHORIZED
        );
        assert_eq!(call(&s, list(Some(&device))).await.0, StatusCode::FORBIDDEN);
        let (status, body) = call(&s, list(Some(ADMIN))).await;
        assert_eq!(status, StatusCode::OK);
        assert_eq!(body["items"][0]["id"], "ugv1");
        // A query token counts only on a WebSocket upgrade.
        let q = request(
            "GET",
            &format!("/api/v1/vehicles?access_token={ADMIN}"),
            None,
            "",
        );
        assert_eq!(call(&s, q).await.0, StatusCode::UNAUTHORIZED);
        s.shutdown().await;
    }

    #[tokio::test]
    async fn device_takes_only_its_own_token() {
        let (s, _db) = server("extract-device").await;
        let one = register(&s, "ugv1").await;
        let two = register(&s, "ugv2").await;
        let body = r#"[{"t": 0, "y": [0, 0, 0, 0], "tau": [0, 0, 0, 0]}]"#;
        let post = |t| request("POST", "/api/v1/vehicles/ugv1/samples", t, body);
        assert_eq!(call(&s, post(None)).await.0, StatusCode::UNAUTHORIZED);
        assert_eq!(
            call(&s, post(Some(ADMIN))).await.0,
            StatusCode::UNAUTHORIZED
        );
        assert_eq!(call(&s, post(Some(&two))).await.0, StatusCode::FORBIDDEN);
        // Without a valid token, a registered id and an unknown one look the same.
        let ghost = request(
            "POST",
            "/api/v1/vehicles/ghost/samples",
            Some("guess"),
            body,
        );
        let known = request("POST", "/api/v1/vehicles/ugv1/samples", Some("guess"), body);
        let (a, b) = (call(&s, ghost).await, call(&s, known).await);
        assert_eq!(
            (a.0, b.0),
            (StatusCode::UNAUTHORIZED, StatusCode::UNAUTHORIZED)
        );
        assert_eq!(a.1, b.1);
        let ghost = request("POST", "/api/v1/vehicles/ghost/samples", Some(&one), body);
        assert_eq!(call(&s, ghost).await.0, StatusCode::NOT_FOUND);
        let (status, ack) = call(&s, post(Some(&one))).await;
        assert_eq!(status, StatusCode::OK);
        assert_eq!(ack["accepted"], 1);
        s.shutdown().await;
    }

    #[tokio::test]
    async fn a_device_at_shutdown_hears_that_the_server_is_going() {
        let (s, _db) = server("extract-shutdown").await;
        let token = register(&s, "ugv1").await;
        // A request that comes once the fleet has let go of its vehicles, and before the
        // shutdown is over (which waits for every handler, so for this state too).
        let state = s.state();
        let shutdown = tokio::spawn(s.shutdown());
        while state.fleet.get("ugv1").is_some() {
            tokio::task::yield_now().await;
        }
        let body = r#"[{"t": 0, "y": [0, 0, 0, 0], "tau": [0, 0, 0, 0]}]"#;
        let post = request("POST", "/api/v1/vehicles/ugv1/samples", Some(&token), body);
        let (status, problem) = respond(state, post).await;
        assert_eq!(status, StatusCode::SERVICE_UNAVAILABLE);
        assert_eq!(problem["detail"], "server shutting down", "{problem}");
        shutdown.await.unwrap();
    }

    #[tokio::test]
    async fn a_browser_token_must_come_from_the_servers_own_origin() {
        let (s, _db) = server("extract-origin").await;
        let upgrade = |origin: &str| {
            let mut r = Request::builder()
                .uri(format!("/api/v1/alarms/stream?access_token={ADMIN}"))
                .header(header::HOST, "127.0.0.1:8080");
            if !origin.is_empty() {
                r = r.header(header::ORIGIN, origin);
            }
            r.header(header::UPGRADE, "websocket")
                .header(header::CONNECTION, "upgrade")
                .header(header::SEC_WEBSOCKET_VERSION, "13")
                .header(header::SEC_WEBSOCKET_KEY, "dGhlIHNhbXBsZSBub25jZQ==")
                .body(Body::empty())
                .unwrap()
        };
        for origin in [
            "http://evil.example",
            "https://127.0.0.1:8080",
            "http://127.0.0.1:8081",
            "http://127.0.0.1",
            "127.0.0.1:8080",
            "",
        ] {
            let (status, body) = call(&s, upgrade(origin)).await;
            assert_eq!(status, StatusCode::FORBIDDEN, "{origin:?}: {body}");
        }
        // The origin matches: authentication passes (oneshot cannot complete an upgrade, so
        // the answer is the upgrade extractor's, not ours).
        let (status, _) = call(&s, upgrade("http://127.0.0.1:8080")).await;
        assert_ne!(status, StatusCode::FORBIDDEN);
        assert_ne!(status, StatusCode::UNAUTHORIZED);
        s.shutdown().await;
    }
}
