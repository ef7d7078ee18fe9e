//! Sample ingestion: `POST /vehicles/{id}/samples` (JSON array or NDJSON) and the vehicle
//! WebSocket `GET /vehicles/{id}/stream` (the protocol is in [`crate::wire`]).
//!
//! Close codes: 1007 for a frame that is not valid JSON or UTF-8, or whose length is not a
//! multiple of 72; 1009 for a frame over the size limit; 1002 for a protocol violation; 1008
//! when the vehicle is deleted or out of service, when a newer stream of the vehicle replaces
//! this one, or when the peer does not read its acks or pongs in time; 1001 at shutdown.

use super::AppState;
use super::error::ApiError;
use super::extract::{AccessToken, Device};
use super::socket::{self, Received};
use super::vehicles::VehicleId;
use crate::dynamics::Sample;
use crate::server::fleet::{Refused, VehicleHandle};
use crate::wire::{self, Ack, Parsed, VehicleMessage};
use axum::Json;
use axum::body::Bytes;
use axum::extract::State;
use axum::extract::rejection::BytesRejection;
use axum::extract::ws::rejection::WebSocketUpgradeRejection;
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::response::Response;
use std::sync::Arc;
use tokio::sync::OwnedSemaphorePermit;

/// A frame of the vehicle stream, as it arrived.
#[derive(Debug, Clone, Copy)]
pub enum Frame<'a> {
    /// JSON: a sample or an array of them.
    Text(&'a [u8]),
    /// 72-byte records.
    Binary(&'a [u8]),
}

/// Why a frame got no ack.
#[derive(Debug, thiserror::Error)]
pub enum FrameFailure {
    /// It is not a frame of samples (1007).
    #[error(transparent)]
    Invalid(#[from] wire::FrameError),
    /// The vehicle takes no samples (1008).
    #[error(transparent)]
    Refused(#[from] Refused),
}

/// One frame through the ingest path without its socket: decoded, processed in order by the
/// vehicle's actor (its detector), and its ack encoded as the stream sends it. What the
/// stream does for each frame, and what `benches/ingest.rs` measures.
pub async fn frame(v: &VehicleHandle, frame: Frame<'_>) -> Result<String, FrameFailure> {
    let parsed = match frame {
        Frame::Text(t) => wire::parse_json(t)?,
        Frame::Binary(b) => wire::parse_binary(b)?,
    };
    let ack = process(v, parsed).await?;
    Ok(serde_json::to_string(&VehicleMessage::Ack(ack)).unwrap_or_default())
}

async fn process(v: &VehicleHandle, mut p: Parsed) -> Result<Ack, Refused> {
    let samples = std::mem::take(&mut p.samples);
    let ack = v.process(samples, p.rejected.len()).await?;
    Ok(p.finish(ack))
}

/// Post a batch of samples: a JSON array, or NDJSON (one sample a line). Each sample is
/// accepted or refused on its own; the answer says which, and the resume point.
#[utoipa::path(
    post,
    path = "/vehicles/{id}/samples",
    operation_id = "post_samples",
    tag = "ingest",
    params(VehicleId),
    security(("device" = [])),
    request_body(content = Vec<Sample>, description = "a JSON array of samples (or NDJSON with `Content-Type: application/x-ndjson`)"),
    responses(
        (status = 200, description = "what was accepted and refused", body = Ack),
        (status = 400, description = "not a JSON array or NDJSON of objects"),
        (status = 401, description = "no device token, or not a vehicle's token"),
        (status = 403, description = "another vehicle's token"),
        (status = 404, description = "the vehicle was deleted"),
        (status = 409, description = "the vehicle is out of service: its configuration cannot build a detector"),
        (status = 413, description = "body over the size limit"),
    )
)]
pub async fn post_samples(
    Device(v): Device,
    body: Result<Bytes, BytesRejection>,
) -> Result<Json<Ack>, ApiError> {
    let parsed = wire::parse_json(&body?).map_err(|e| ApiError::BadRequest(e.to_string()))?;
    Ok(Json(process(&v, parsed).await?))
}

/// The vehicle's sample stream (WebSocket). Text frames: a sample or an array of them; binary
/// frames: 72-byte records of nine little-endian f64 (t, x, y, θ, θ̇, τ1..τ4). The server
/// sends `{"type": "hello", "vehicle", "last_t"}`, then an ack per frame (`Ack` with
/// `"type": "ack"`). Close codes: 1007 an invalid frame, 1009 a frame over the limit, 1002 a
/// protocol violation, 1008 deleted, out of service, replaced by a newer stream or too slow to
/// read, 1001 shutdown.
#[utoipa::path(
    get,
    path = "/vehicles/{id}/stream",
    operation_id = "stream_samples",
    tag = "ingest",
    params(VehicleId, AccessToken),
    security(("device" = [])),
    responses(
        (status = 101, description = "switching protocols"),
        (status = 401, description = "no device token, or not a vehicle's token"),
        (status = 403, description = "another vehicle's token, or `access_token` from another origin"),
        (status = 404, description = "the vehicle was deleted"),
        (status = 426, description = "a plain request: this endpoint speaks WebSocket only"),
        (status = 503, description = "too many vehicle connections"),
    )
)]
pub async fn stream(
    State(state): State<AppState>,
    Device(v): Device,
    ws: Result<WebSocketUpgrade, WebSocketUpgradeRejection>,
) -> Result<Response, ApiError> {
    // Authentication first: without a token the answer is 401, upgrade or not.
    let ws = ws?;
    let permit = state
        .ingest_permits
        .clone()
        .try_acquire_owned()
        .map_err(|_| ApiError::Unavailable("too many vehicle connections".into()))?;
    let max = state.config.max_frame_bytes;
    let tasks = state.tasks.clone();
    Ok(socket::configure(ws, max)
        .on_upgrade(move |socket| tasks.track_future(ingest_loop(state, v, socket, permit))))
}

fn text(m: &VehicleMessage) -> Message {
    Message::Text(serde_json::to_string(m).unwrap_or_default().into())
}

async fn ingest_loop(
    state: AppState,
    v: Arc<VehicleHandle>,
    mut socket: WebSocket,
    _permit: OwnedSemaphorePermit,
) {
    // One live stream per vehicle: this one replaces any other, and is replaced in turn.
    let replaced = v.claim_stream();
    let hello = VehicleMessage::Hello {
        vehicle: v.id.clone(),
        last_t: v.status().last_t,
    };
    if socket::send(&state, &mut socket, text(&hello))
        .await
        .is_err()
    {
        return;
    }
    loop {
        let msg = tokio::select! {
            m = socket.recv() => m,
            _ = replaced.cancelled() => {
                socket::send_close(&mut socket, 1008, "replaced by a newer stream of this vehicle").await;
                return;
            }
            _ = state.cancel.cancelled() => {
                socket::send_close(&mut socket, 1001, "server shutting down").await;
                return;
            }
        };
        let answered = match socket::received(&state, &mut socket, msg).await {
            Received::Text(t) => frame(&v, Frame::Text(t.as_bytes())).await,
            Received::Binary(b) => frame(&v, Frame::Binary(&b)).await,
            Received::Handled => continue,
            Received::End => return,
        };
        let ack = match answered {
            Ok(ack) => ack,
            Err(FrameFailure::Invalid(e)) => {
                socket::send_close(&mut socket, 1007, &e.to_string()).await;
                return;
            }
            Err(FrameFailure::Refused(Refused::Gone(_))) => {
                socket::send_close(&mut socket, 1008, "vehicle deleted").await;
                return;
            }
            Err(FrameFailure::Refused(e @ Refused::OutOfService { .. })) => {
                socket::send_close(&mut socket, 1008, &e.to_string()).await;
                return;
            }
        };
        if socket::send(&state, &mut socket, Message::Text(ack.into()))
            .await
            .is_err()
        {
            return;
        }
    }
}
