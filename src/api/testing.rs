//! What the API's unit tests share: a server on a scratch database, requests through the
//! router without a socket, and a registered vehicle.

use crate::api::AppState;
use crate::server::store::scratch::ScratchDatabase;
use crate::server::{Server, ServerConfig};
use axum::body::Body;
use axum::http::{Request, StatusCode, header};
use serde_json::Value;
use tower::ServiceExt;

pub const ADMIN: &str = "admin-secret";

/// A server on a SQLite scratch database, which lives as long as the server is used.
pub async fn server(name: &str) -> (Server, ScratchDatabase) {
    let db = ScratchDatabase::sqlite(name);
    let mut cfg = ServerConfig {
        db: db.database().clone(),
        ..ServerConfig::default()
    };
    cfg.api.admin_token = Some(ADMIN.into());
    (Server::open(&cfg).await.unwrap(), db)
}

pub fn request(method: &str, uri: &str, token: Option<&str>, body: &str) -> Request<Body> {
    let mut r = Request::builder().method(method).uri(uri);
    if let Some(t) = token {
        r = r.header(header::AUTHORIZATION, format!("Bearer {t}"));
    }
    r.body(Body::from(body.to_string())).unwrap()
}

pub async fn call(s: &Server, req: Request<Body>) -> (StatusCode, Value) {
    respond(s.state(), req).await
}

/// [`call`] on a server's state alone: for a test whose server is already shutting down.
pub async fn respond(state: AppState, req: Request<Body>) -> (StatusCode, Value) {
    let r = crate::api::app(state).oneshot(req).await.unwrap();
    let status = r.status();
    let bytes = axum::body::to_bytes(r.into_body(), 1 << 20).await.unwrap();
    (
        status,
        serde_json::from_slice(&bytes).unwrap_or(Value::Null),
    )
}

/// Registers `id` with the default configuration; returns its device token.
pub async fn register(s: &Server, id: &str) -> String {
    let (status, v) = call(
        s,
        request("PUT", &format!("/api/v1/vehicles/{id}"), Some(ADMIN), "{}"),
    )
    .await;
    assert_eq!(status, StatusCode::CREATED, "{v}");
    v["token"].as_str().unwrap().to_string()
}
