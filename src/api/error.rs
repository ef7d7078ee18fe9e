//! Every error answer is application/problem+json (RFC 9457): type, title, status, detail.
//! Internal errors are logged and never shown.

use crate::parameters::InvalidParameter;
use crate::server::dispatch::{DispatchError, FrameFailure};
use crate::server::store::StoreError;
use crate::server::vehicle::Refused;
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};

pub use crate::server::dispatch::SHUTTING_DOWN;

/// Every way a request can fail, each with its status; the text is the problem's `detail`.
#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    /// 400.
    #[error("{0}")]
    BadRequest(String),
    /// 401.
    #[error("{0}")]
    Unauthorized(String),
    /// 403.
    #[error("{0}")]
    Forbidden(String),
    /// 404.
    #[error("{0}")]
    NotFound(String),
    /// 409: the request conflicts with the resource's state.
    #[error("{0}")]
    Conflict(String),
    /// 413.
    #[error("{0}")]
    PayloadTooLarge(String),
    /// 426: a WebSocket endpoint asked without a WebSocket upgrade.
    #[error("{0}")]
    UpgradeRequired(String),
    /// 503.
    #[error("{0}")]
    Unavailable(String),
    /// 500: logged, never shown.
    #[error("{0}")]
    Internal(String),
}

impl ApiError {
    /// The server is going: a request it can no longer serve (the client retries elsewhere,
    /// or later).
    pub fn shutting_down() -> Self {
        ApiError::Unavailable(SHUTTING_DOWN.into())
    }

    /// An internal error: its text is logged, the client sees a generic detail.
    pub fn internal(e: impl std::fmt::Display) -> Self {
        ApiError::Internal(e.to_string())
    }

    fn parts(&self) -> (StatusCode, &'static str, &'static str, String) {
        match self {
            ApiError::BadRequest(d) => (
                StatusCode::BAD_REQUEST,
                "bad-request",
                "Bad request",
                d.clone(),
            ),
            ApiError::Unauthorized(d) => (
                StatusCode::UNAUTHORIZED,
                "unauthorized",
                "Unauthorized",
                d.clone(),
            ),
            ApiError::Forbidden(d) => (StatusCode::FORBIDDEN, "forbidden", "Forbidden", d.clone()),
            ApiError::NotFound(d) => (StatusCode::NOT_FOUND, "not-found", "Not found", d.clone()),
            ApiError::Conflict(d) => (StatusCode::CONFLICT, "conflict", "Conflict", d.clone()),
            ApiError::PayloadTooLarge(d) => (
                StatusCode::PAYLOAD_TOO_LARGE,
                "payload-too-large",
                "Payload too large",
                d.clone(),
            ),
            ApiError::UpgradeRequired(d) => (
                StatusCode::UPGRADE_REQUIRED,
                "upgrade-required",
                "Upgrade required",
                d.clone(),
            ),
            ApiError::Unavailable(d) => (
                StatusCode::SERVICE_UNAVAILABLE,
                "unavailable",
                "Service unavailable",
                d.clone(),
            ),
            ApiError::Internal(d) => {
                tracing::error!("internal error: {d}");
                (
                    StatusCode::INTERNAL_SERVER_ERROR,
                    "internal",
                    "Internal server error",
                    "the server could not complete the request; it has been logged".into(),
                )
            }
        }
    }
}

impl From<axum::extract::ws::rejection::WebSocketUpgradeRejection> for ApiError {
    fn from(e: axum::extract::ws::rejection::WebSocketUpgradeRejection) -> Self {
        ApiError::UpgradeRequired(format!(
            "this endpoint is a WebSocket: connect with `Upgrade: websocket` ({e})"
        ))
    }
}

impl From<StoreError> for ApiError {
    fn from(e: StoreError) -> Self {
        match e {
            StoreError::Duplicate(d) => ApiError::Conflict(d),
            e => ApiError::internal(e),
        }
    }
}

impl From<InvalidParameter> for ApiError {
    fn from(e: InvalidParameter) -> Self {
        ApiError::BadRequest(format!("invalid vehicle configuration: {e}"))
    }
}

impl From<DispatchError> for ApiError {
    fn from(e: DispatchError) -> Self {
        match e {
            DispatchError::NotFound(_) => ApiError::NotFound(e.to_string()),
            DispatchError::Refused(r) => r.into(),
            DispatchError::Store(e) => e.into(),
            DispatchError::Unavailable(_) | DispatchError::NotCleared(_) => {
                ApiError::Unavailable(e.to_string())
            }
            DispatchError::Encode(e) => ApiError::internal(e),
        }
    }
}

impl From<FrameFailure> for ApiError {
    fn from(e: FrameFailure) -> Self {
        match e {
            FrameFailure::Refused(r) => ApiError::from(r),
            FrameFailure::Invalid(e) => ApiError::BadRequest(e.to_string()),
            FrameFailure::Unavailable(why) => ApiError::Unavailable(why),
            FrameFailure::ShuttingDown => ApiError::shutting_down(),
        }
    }
}

impl From<Refused> for ApiError {
    fn from(e: Refused) -> Self {
        match e {
            Refused::Gone(_) => ApiError::NotFound(e.to_string()),
            Refused::OutOfService { .. } => ApiError::Conflict(e.to_string()),
        }
    }
}

/// The body of every error answer (RFC 9457).
#[derive(Debug, serde::Serialize, utoipa::ToSchema)]
pub struct Problem {
    /// `/problems/<slug>`: what went wrong, for programs.
    #[serde(rename = "type")]
    pub kind: String,
    /// The same, for people.
    pub title: String,
    /// The HTTP status.
    pub status: u16,
    /// What exactly, for this request.
    pub detail: String,
}

/// A problem+json response (RFC 9457).
pub fn problem(status: StatusCode, slug: &str, title: &str, detail: &str) -> Response {
    let body = Problem {
        kind: format!("/problems/{slug}"),
        title: title.into(),
        status: status.as_u16(),
        detail: detail.into(),
    };
    let text = serde_json::to_string(&body).unwrap_or_default();
    let mut r = (status, text).into_response();
    r.headers_mut().insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("application/problem+json"),
    );
    r
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let (status, slug, title, detail) = self.parts();
        let mut r = problem(status, slug, title, &detail);
        if status == StatusCode::UNAUTHORIZED {
            r.headers_mut()
                .insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
        }
        r
    }
}

impl From<axum::extract::rejection::JsonRejection> for ApiError {
    fn from(e: axum::extract::rejection::JsonRejection) -> Self {
        use axum::extract::rejection::JsonRejection::*;
        match e {
            BytesRejection(b) if b.status() == StatusCode::PAYLOAD_TOO_LARGE => {
                ApiError::PayloadTooLarge(b.body_text())
            }
            other => ApiError::BadRequest(other.body_text()),
        }
    }
}

impl From<axum::extract::rejection::BytesRejection> for ApiError {
    fn from(e: axum::extract::rejection::BytesRejection) -> Self {
        if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
            ApiError::PayloadTooLarge(e.body_text())
        } else {
            ApiError::BadRequest(e.body_text())
        }
    }
}

impl From<axum::extract::rejection::QueryRejection> for ApiError {
    fn from(e: axum::extract::rejection::QueryRejection) -> Self {
        ApiError::BadRequest(e.body_text())
    }
}

impl From<axum::extract::rejection::PathRejection> for ApiError {
    fn from(e: axum::extract::rejection::PathRejection) -> Self {
        ApiError::BadRequest(e.body_text())
    }
}
