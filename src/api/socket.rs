//! What both WebSocket endpoints share: their buffer limits, close frames and codes, and
//! sending within a deadline, so that a peer that does not read costs bounded memory and is
//! closed instead of held.
//!
//! The write buffer is capped: a pong or a message that does not fit waits (a pong replaces
//! the previous one) instead of growing the buffer. Every send and every answer to a ping must
//! reach the socket within the send timeout, or the connection is dropped.

use super::AppState;
use super::error::SHUTTING_DOWN;
use axum::extract::ws::{CloseFrame, Message, WebSocket, WebSocketUpgrade};
use futures_util::SinkExt;
use std::time::Duration;

/// The piece each WebSocket reads at a time, and its read buffer's first size. tungstenite
/// reserves a frame's whole length on top of what it has read when it parses the frame's
/// header, so its buffer settles at about this plus the largest frame: 1.9 KiB for a binary
/// frame of twenty samples (1,440 B), where a 1.5 KiB buffer that read the whole frame at once
/// doubled to 3 KiB. The connection layer serves the pieces from one read of the socket
/// (`server::connections`), so a frame is still one system call; each piece costs about 300
/// instructions of tungstenite's and hyper's layers, so smaller pieces save little memory for
/// their time (128 bytes: 0.8 KiB less a vehicle, 6 % more server instructions a sample;
/// 512 bytes: 1.3 %). tungstenite also zero-fills the piece before each read: at its default
/// 128 KiB that memset was 40 % of the server's CPU with thousands of small-frame streams.
pub const READ_BUFFER: usize = 512;
/// The close reason of a socket whose token was revoked (with 1008).
pub const TOKEN_REVOKED: &str = "token revoked";
/// Bytes collected before a write reaches the socket.
const WRITE_BUFFER: usize = 8 * 1024;
/// The most a connection buffers for a peer that does not read (its kernel buffer aside).
pub const MAX_WRITE_BUFFER: usize = 256 * 1024;
/// A close frame to a peer that may not be reading is given this long, then the socket drops.
const CLOSE_TIMEOUT: Duration = Duration::from_secs(1);

/// The upgrade with this server's limits: frames and messages up to `max_frame`.
pub fn configure(ws: WebSocketUpgrade, max_frame: usize) -> WebSocketUpgrade {
    ws.read_buffer_size(READ_BUFFER)
        .write_buffer_size(WRITE_BUFFER)
        .max_write_buffer_size(MAX_WRITE_BUFFER)
        .max_message_size(max_frame)
        .max_frame_size(max_frame)
}

/// A close frame; the reason is cut to the 123 bytes a close frame can carry.
pub fn close(code: u16, reason: &str) -> Message {
    let mut end = reason.len().min(123);
    while !reason.is_char_boundary(end) {
        end -= 1;
    }
    Message::Close(Some(CloseFrame {
        code,
        reason: reason[..end].into(),
    }))
}

/// Closes with 1001 (going away): the server shuts down.
pub async fn close_shutting_down(socket: &mut WebSocket) {
    send_close(socket, 1001, SHUTTING_DOWN).await;
}

/// Sends a close frame if the peer takes it within a second; the caller then drops the socket.
pub async fn send_close(socket: &mut WebSocket, code: u16, reason: &str) {
    let _ = tokio::time::timeout(CLOSE_TIMEOUT, socket.send(close(code, reason))).await;
}

/// The close code for a socket error, by its type: too big, not UTF-8, or a protocol
/// violation.
pub fn close_code(e: axum::Error) -> (u16, String) {
    let reason = e.to_string();
    let code = match e.into_inner().downcast_ref::<tungstenite::Error>() {
        Some(tungstenite::Error::Capacity(_)) => 1009,
        Some(tungstenite::Error::Utf8(_)) => 1007,
        _ => 1002,
    };
    (code, reason)
}

/// Why a send did not complete.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SendFailure {
    /// The connection is gone.
    Closed,
    /// The peer did not take it within the send timeout (it was told, if it listens, and is
    /// to be dropped).
    TooSlow,
}

/// Sends `m` within the send timeout.
pub async fn send(state: &AppState, socket: &mut WebSocket, m: Message) -> Result<(), SendFailure> {
    match tokio::time::timeout(state.config.send_timeout, socket.send(m)).await {
        Ok(Ok(())) => Ok(()),
        Ok(Err(_)) => Err(SendFailure::Closed),
        Err(_) => {
            // Boxed, here and below: a close is rare, and inline its state would be room in
            // every stream's task.
            Box::pin(send_close(
                socket,
                1008,
                "not reading: the server's messages were not taken in time",
            ))
            .await;
            Err(SendFailure::TooSlow)
        }
    }
}

/// After a ping: the pong (queued by the protocol) must reach the socket within the send
/// timeout, so that a peer that pings without reading is closed.
pub async fn answer_ping(state: &AppState, socket: &mut WebSocket) -> Result<(), SendFailure> {
    match tokio::time::timeout(state.config.send_timeout, socket.flush()).await {
        Ok(Ok(())) => Ok(()),
        Ok(Err(_)) => Err(SendFailure::Closed),
        Err(_) => {
            Box::pin(send_close(
                socket,
                1008,
                "not reading: pongs were not taken in time",
            ))
            .await;
            Err(SendFailure::TooSlow)
        }
    }
}

/// Sends `m` within the send timeout; false when the peer is gone or too slow (then logged
/// as `who`, and to be dropped).
pub async fn deliver(state: &AppState, socket: &mut WebSocket, m: Message, who: &str) -> bool {
    match send(state, socket, m).await {
        Ok(()) => true,
        Err(SendFailure::TooSlow) => {
            tracing::info!("{who} too slow to read was closed");
            false
        }
        Err(SendFailure::Closed) => false,
    }
}

/// A received frame, once what every endpoint handles alike is handled.
pub enum Received {
    /// A text frame for the endpoint.
    Text(axum::extract::ws::Utf8Bytes),
    /// A binary frame for the endpoint.
    Binary(axum::body::Bytes),
    /// A control frame, handled: wait for the next.
    Handled,
    /// The connection is over: the peer closed it, did not take a pong in time, or broke
    /// the protocol (closed with the code of the error's type).
    End,
}

/// Answers pings (within the send timeout), drops pongs, ends on the peer's close, and closes
/// a socket error with the code of its type.
pub async fn received(
    state: &AppState,
    socket: &mut WebSocket,
    m: Option<Result<Message, axum::Error>>,
) -> Received {
    match m {
        Some(Ok(Message::Text(t))) => Received::Text(t),
        Some(Ok(Message::Binary(b))) => Received::Binary(b),
        Some(Ok(Message::Ping(_))) => match answer_ping(state, socket).await {
            Ok(()) => Received::Handled,
            Err(_) => Received::End,
        },
        Some(Ok(Message::Pong(_))) => Received::Handled,
        Some(Ok(Message::Close(_))) | None => Received::End,
        Some(Err(e)) => {
            let (code, reason) = close_code(e);
            Box::pin(send_close(socket, code, &reason)).await;
            Received::End
        }
    }
}
