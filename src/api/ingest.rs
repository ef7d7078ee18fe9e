//! Sample ingestion: `POST /vehicles/{id}/samples` (JSON array or NDJSON) and the vehicle
//! WebSocket `GET /vehicles/{id}/stream` (the protocol is in [`crate::wire`]).
//!
//! Close codes: 1007 for a frame that is not valid JSON or UTF-8, or whose length is not a
//! multiple of 72; 1009 for a frame over the size limit; 1002 for a protocol violation; 1008
//! when the vehicle is deleted or out of service, when a newer stream of the vehicle replaces
//! this one, or when the peer does not read its acks or pongs in time; 1001 at shutdown; 1011
//! on a cluster node whose samples stream did not take a frame (reconnect, to any node, and
//! resume at `hello.last_t`).

use super::AppState;
use super::error::{ApiError, SHUTTING_DOWN};
use super::extract::{AccessToken, Device, VehiclePath};
use super::socket::{self, Received};
use crate::dynamics::Sample;
use crate::server::deadline::{self, IdleWait};
use crate::server::dispatch::{Frame, FrameFailure};
use crate::server::poll_on_wake::PollOnWake;
use crate::server::registry::VehicleHandle;
use crate::server::vehicle::Refused;
use crate::wire::{Ack, VehicleMessage};
use axum::Json;
use axum::body::Bytes;
use axum::extract::Query;
use axum::extract::State;
use axum::extract::rejection::BytesRejection;
use axum::extract::rejection::QueryRejection;
use axum::extract::ws::rejection::WebSocketUpgradeRejection;
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::response::Response;
use serde::Deserialize;
use std::sync::Arc;
use tokio::sync::OwnedSemaphorePermit;

/// An ack as the stream sends it.
pub fn encode_ack(ack: Ack) -> String {
    serde_json::to_string(&VehicleMessage::Ack(ack)).unwrap_or_default()
}

/// How often the vehicle stream acks: `?ack_every=N`.
#[derive(Debug, Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
pub struct StreamOptions {
    /// Ack every N frames instead of every frame (1 to 100, default 1). The ack then counts
    /// the N frames (`frames`); a frame with a refusal is acked at once, ending its group,
    /// and frames left unacknowledged are acked once none has followed for 200 ms, or for twice
    /// the stream's last interval between frames when that is longer (at most 1 s; 1 s after
    /// the stream's first frame). Fewer acks cost the server (and the vehicle) fewer socket
    /// writes and wake-ups; the resume point (`hello.last_t`) is exact either way.
    #[param(minimum = 1, maximum = 100)]
    ack_every: Option<u32>,
}

/// The most frames one ack answers.
pub const MAX_ACK_EVERY: u32 = 100;

/// Post a batch of samples: a JSON array, or NDJSON (one sample a line). Each sample is
/// accepted or refused on its own; the answer says which, and the resume point.
#[utoipa::path(
    post,
    path = "/vehicles/{id}/samples",
    operation_id = "post_samples",
    tag = "ingest",
    params(VehiclePath),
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
        (status = 503, description = "a cluster node whose samples stream did not take the batch, or a server shutting down: nothing of it was accepted"),
    )
)]
pub async fn post_samples(
    State(state): State<AppState>,
    Device(v): Device,
    body: Result<Bytes, BytesRejection>,
) -> Result<Json<Ack>, ApiError> {
    let body = body?;
    Ok(Json(state.dispatch.submit(&v, Frame::Text(&body)).await?))
}

/// The vehicle's sample stream (WebSocket). Text frames: a sample or an array of them; binary
/// frames: 72-byte records of nine little-endian f64 (t, x, y, θ, θ̇, τ1..τ4). The server
/// sends `{"type": "hello", "vehicle", "last_t"}`, then an ack per frame (`Ack` with
/// `"type": "ack"`); with `ack_every`, a ping is answered by the pending ack, then the pong.
/// Close codes: 1007 an invalid frame, 1009 a frame over the limit, 1002 a
/// protocol violation, 1008 deleted, out of service, replaced by a newer stream or too slow to
/// read, 1001 shutdown, 1011 (a cluster node) the samples stream is unavailable.
#[utoipa::path(
    get,
    path = "/vehicles/{id}/stream",
    operation_id = "stream_samples",
    tag = "ingest",
    params(VehiclePath, AccessToken, StreamOptions),
    security(("device" = [])),
    responses(
        (status = 101, description = "switching protocols"),
        (status = 400, description = "an ack_every outside 1 to 100"),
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
    options: Result<Query<StreamOptions>, QueryRejection>,
    ws: Result<WebSocketUpgrade, WebSocketUpgradeRejection>,
) -> Result<Response, ApiError> {
    // Authentication first: without a token the answer is 401, upgrade or not. Then the
    // query: a bad one is 400 however it is asked.
    let Query(options) = options?;
    let ack_every = options.ack_every.unwrap_or(1);
    if !(1..=MAX_ACK_EVERY).contains(&ack_every) {
        return Err(ApiError::BadRequest(format!(
            "ack_every must be 1 to {MAX_ACK_EVERY}, got {ack_every}"
        )));
    }
    let ws = ws?;
    let permit = state
        .ingest_permits
        .clone()
        .try_acquire_owned()
        .map_err(|_| ApiError::Unavailable("too many vehicle connections".into()))?;
    let max = state.config.max_frame_bytes;
    let tasks = state.tasks.clone();
    Ok(socket::configure(ws, max).on_upgrade(move |socket| {
        tasks.track_future(ingest_loop(state, v, socket, ack_every as usize, permit))
    }))
}

fn text(m: &VehicleMessage) -> Message {
    Message::Text(serde_json::to_string(m).unwrap_or_default().into())
}

/// Not an `async fn`: one of those keeps its arguments twice in its state, and every
/// streaming vehicle pays for this task (the socket alone is 368 bytes).
#[allow(clippy::manual_async_fn)]
fn ingest_loop(
    state: AppState,
    v: Arc<VehicleHandle>,
    mut socket: WebSocket,
    ack_every: usize,
    permit: OwnedSemaphorePermit,
) -> impl Future<Output = ()> + Send {
    async move {
        // Held, not moved: a moved capture would be kept twice in the task's state.
        let _permit = &permit;
        // One live stream per vehicle: this one replaces any other, and is replaced in turn.
        // The claim is a child of the server's shutdown, so one future waits for both, made
        // once for the connection rather than once a frame.
        let claim = v.claim_stream(&state.cancel);
        if !Box::pin(hello(&state, &v, &mut socket)).await {
            return;
        }
        let ended = claim.cancelled();
        tokio::pin!(ended);
        let mut ended = PollOnWake::new(ended);
        // The frames processed and not yet acknowledged (with `ack_every` > 1), and how long
        // they wait for more. The timer is set when a group starts and moved on only when it
        // fires early: resetting it for every frame was a timer-wheel update a frame.
        let mut pending: Option<Ack> = None;
        let mut idle = IdleWait::new();
        let flush = tokio::time::sleep(IdleWait::BASE);
        tokio::pin!(flush);
        loop {
            // In this order: the end of the stream first, then a frame that has come, and the
            // idle ack only when none has. Unbiased, a late server would often find the timer
            // and the next frame ready together, ack half a group, and leave a vehicle that
            // keeps `ack_every` frames in flight waiting out the delay for the rest.
            let msg = tokio::select! {
                biased;
                () = &mut ended => {
                    let (code, reason) = if state.cancel.is_cancelled() {
                        (1001, SHUTTING_DOWN)
                    } else {
                        (1008, "replaced by a newer stream of this vehicle")
                    };
                    Box::pin(end(&state, &mut socket, pending, code, reason)).await;
                    return;
                }
                m = socket.recv() => m,
                () = &mut flush, if pending.is_some() => {
                    if !deadline::passed_or_rearm(flush.as_mut(), idle.due()) {
                        continue;
                    }
                    if let Some(ack) = pending.take()
                        && !send_ack(&state, &mut socket, ack).await
                    {
                        return;
                    }
                    continue;
                }
            };
            if matches!(msg, Some(Ok(Message::Ping(_))))
                && let Some(ack) = pending.take()
            {
                // A ping asks for what is owed: the pending ack goes out before the pong, so a
                // vehicle that stops streaming need not wait out the idle delay.
                if !send_ack(&state, &mut socket, ack).await {
                    return;
                }
            }
            let answered = match socket::received(&state, &mut socket, msg).await {
                Received::Text(t) => state.dispatch.submit(&v, Frame::Text(t.as_bytes())).await,
                Received::Binary(b) => state.dispatch.submit(&v, Frame::Binary(&b)).await,
                Received::Handled => continue,
                Received::End => return,
            };
            let ack = match answered {
                Ok(ack) => ack,
                Err(failure) => {
                    let (code, reason) = close_for(failure);
                    Box::pin(end(&state, &mut socket, pending, code, &reason)).await;
                    return;
                }
            };
            if ack_every > 1 {
                idle.frame(tokio::time::Instant::now());
            }
            match group(&mut pending, ack, ack_every) {
                Grouped::Started => flush.as_mut().reset(idle.due()),
                Grouped::Waiting => {}
                Grouped::Due(group) => {
                    if !send_ack(&state, &mut socket, group).await {
                        return;
                    }
                }
            }
        }
    }
}

/// Says hello with the resume point; false when the stream ends here (1011 when the
/// resume point is unavailable). Called boxed: it runs once a stream.
async fn hello(state: &AppState, v: &VehicleHandle, socket: &mut WebSocket) -> bool {
    let last_t = match state.dispatch.resume_point(v).await {
        Ok(t) => t,
        Err(e) => {
            socket::send_close(socket, 1011, &e.to_string()).await;
            return false;
        }
    };
    let hello = text(&VehicleMessage::Hello {
        vehicle: v.id.clone(),
        last_t,
    });
    socket::send(state, socket, hello).await.is_ok()
}

/// The close code and reason of a frame that got no ack.
fn close_for(failure: FrameFailure) -> (u16, String) {
    match failure {
        FrameFailure::Invalid(e) => (1007, e.to_string()),
        FrameFailure::Refused(Refused::Gone(_)) => (1008, "vehicle deleted".into()),
        FrameFailure::Refused(e @ Refused::OutOfService { .. }) => (1008, e.to_string()),
        FrameFailure::Unavailable(why) => (1011, why),
        FrameFailure::ShuttingDown => (1001, SHUTTING_DOWN.into()),
    }
}

/// Where a frame's ack went.
enum Grouped {
    /// It starts a group, which waits for more (the idle timer starts).
    Started,
    /// It joined the waiting group.
    Waiting,
    /// The group is complete, or the frame had a refusal: send it now.
    Due(Ack),
}

/// Adds a frame's ack to the pending group of up to `ack_every`; a refusal ends its group at
/// once.
fn group(pending: &mut Option<Ack>, ack: Ack, ack_every: usize) -> Grouped {
    let refused = ack.rejected_count > 0;
    let group = match pending.take() {
        Some(mut group) => {
            group.absorb(ack);
            group
        }
        None => ack,
    };
    if group.frames < ack_every && !refused {
        let first = group.frames == 1;
        *pending = Some(group);
        return if first {
            Grouped::Started
        } else {
            Grouped::Waiting
        };
    }
    Grouped::Due(group)
}

/// Acks what is pending, then closes with `code`: every processed frame is acknowledged
/// before the stream ends, when the peer still reads. Called boxed: it runs once a stream,
/// and inline its state would be room in every streaming vehicle's task.
async fn end(
    state: &AppState,
    socket: &mut WebSocket,
    pending: Option<Ack>,
    code: u16,
    reason: &str,
) {
    if let Some(ack) = pending
        && !send_ack(state, socket, ack).await
    {
        return;
    }
    socket::send_close(socket, code, reason).await;
}

/// Sends one ack; false when the peer is gone or too slow (then the stream ends).
async fn send_ack(state: &AppState, socket: &mut WebSocket, ack: Ack) -> bool {
    socket::send(state, socket, Message::Text(encode_ack(ack).into()))
        .await
        .is_ok()
}

#[cfg(test)]
mod tests {
    use crate::api::testing::{register, server};
    use crate::server::dispatch::{Frame, FrameFailure};

    const FRAME: &[u8] = br#"{"t": 0, "y": [0, 0, 0, 0], "tau": [0, 0, 0, 0]}"#;

    #[tokio::test]
    async fn a_frame_in_flight_at_shutdown_hears_that_the_server_is_going() {
        let (s, _db) = server("ingest-shutdown").await;
        register(&s, "ugv1").await;
        let state = s.state();
        // The handle a stream holds from its start.
        let v = state.fleet.get("ugv1").unwrap();
        assert!(state.dispatch.submit(&v, Frame::Text(FRAME)).await.is_ok());
        let shutdown = tokio::spawn(s.shutdown());
        while v.is_local() {
            tokio::task::yield_now().await;
        }
        let failure = state
            .dispatch
            .submit(&v, Frame::Text(FRAME))
            .await
            .unwrap_err();
        assert!(
            matches!(failure, FrameFailure::ShuttingDown),
            "the stream closes with 1001, not as for a deleted vehicle: {failure}"
        );
        drop((v, state));
        shutdown.await.unwrap();
    }

    /// Every streaming vehicle's task holds a submit future: the local branch inline, the
    /// cluster's boxed (inline, its JetStream futures were most of a 7 KiB task).
    #[tokio::test]
    async fn a_submit_holds_the_local_path_inline_and_the_cluster_boxed() {
        let (s, _db) = server("ingest-size").await;
        register(&s, "ugv1").await;
        let state = s.state();
        let v = state.fleet.get("ugv1").unwrap();
        let submit = state.dispatch.submit(&v, Frame::Text(FRAME));
        let size = size_of_val(&submit);
        println!("a submit's future: {size} bytes");
        assert!(size <= SUBMIT_BYTES, "{size} bytes");
        assert!(submit.await.is_ok());
        drop((v, state));
        s.shutdown().await;
    }

    const SUBMIT_BYTES: usize = 1024;
}
