//! Clients of the server's public API, as a vehicle or an operator would use it: the vehicle
//! WebSocket stream ([`VehicleStream`]) and the alarm subscription ([`AlarmStream`]), plus the
//! fleet driver ([`drive`]) and the load generator ([`load`]) built on them. The tests drive
//! the server through these too.

#![warn(missing_docs)]

pub mod drive;
pub mod load;

use crate::alarm::Entry;
use crate::dynamics::Sample;
use crate::wire::{Ack, AlarmMessage, VehicleMessage, encode_binary};
use futures_util::{SinkExt, StreamExt};
use tokio::net::TcpStream;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::http::HeaderValue;
use tokio_tungstenite::tungstenite::protocol::WebSocketConfig;
use tokio_tungstenite::{MaybeTlsStream, WebSocketStream};

type Ws = WebSocketStream<MaybeTlsStream<TcpStream>>;

/// Read buffer of each client socket (the server's frames are small).
const READ_BUFFER: usize = 1024;

/// How a connection ended, when the server closed it.
#[derive(Debug, Clone, PartialEq)]
pub struct Closed {
    /// The close code (1006 when the connection was lost without one).
    pub code: u16,
    /// The server's reason.
    pub reason: String,
}

/// What went wrong on a client connection.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// The connection or the handshake failed.
    #[error("cannot connect: {0}")]
    Connect(String),
    /// The server closed the connection.
    #[error("closed by the server ({}): {}", .0.code, .0.reason)]
    Closed(Closed),
    /// The server sent something this client does not understand, or the socket failed.
    #[error("protocol error: {0}")]
    Protocol(String),
}

/// `http://host:port` → `ws://host:port`.
pub fn ws_base(http: &str) -> String {
    let s = http.trim_end_matches('/');
    if let Some(rest) = s.strip_prefix("https://") {
        format!("wss://{rest}")
    } else if let Some(rest) = s.strip_prefix("http://") {
        format!("ws://{rest}")
    } else {
        s.to_string()
    }
}

async fn connect(url: &str, token: &str) -> Result<Ws, ClientError> {
    let mut req = url
        .into_client_request()
        .map_err(|e| ClientError::Connect(e.to_string()))?;
    let auth = HeaderValue::from_str(&format!("Bearer {token}"))
        .map_err(|e| ClientError::Connect(e.to_string()))?;
    req.headers_mut().insert("authorization", auth);
    let config = WebSocketConfig::default().read_buffer_size(READ_BUFFER);
    // No Nagle: a frame held back until the server's TCP ack of the one before (up to its
    // delayed-ack time, 40 ms) is a frame late by that much.
    let (ws, _) = tokio_tungstenite::connect_async_with_config(req, Some(config), true)
        .await
        .map_err(|e| ClientError::Connect(e.to_string()))?;
    Ok(ws)
}

/// The next text message, parsed as `T` (pings are answered by the socket); a close becomes
/// [`ClientError::Closed`].
async fn next_message<T: serde::de::DeserializeOwned>(ws: &mut Ws) -> Result<T, ClientError> {
    loop {
        match ws.next().await {
            Some(Ok(Message::Text(t))) => {
                return serde_json::from_str(&t).map_err(|e| ClientError::Protocol(e.to_string()));
            }
            Some(Ok(Message::Close(frame))) => {
                let (code, reason) = frame
                    .map(|f| (u16::from(f.code), f.reason.to_string()))
                    .unwrap_or((1005, String::new()));
                return Err(ClientError::Closed(Closed { code, reason }));
            }
            Some(Ok(_)) => continue,
            Some(Err(e)) => return Err(ClientError::Protocol(e.to_string())),
            None => {
                return Err(ClientError::Closed(Closed {
                    code: 1006,
                    reason: "connection lost".into(),
                }));
            }
        }
    }
}

/// A vehicle's live stream.
pub struct VehicleStream {
    ws: Ws,
    binary: bool,
    /// From the server's hello: the latest sample time it has already processed.
    pub resume_after: Option<f64>,
}

impl VehicleStream {
    /// Connects as vehicle `id` with its device token and reads the hello; the server acks
    /// every frame.
    pub async fn connect(
        server: &str,
        id: &str,
        token: &str,
        binary: bool,
    ) -> Result<Self, ClientError> {
        Self::connect_acking(server, id, token, binary, 1).await
    }

    /// [`Self::connect`] with the server acking every `ack_every` frames (`?ack_every=`):
    /// send with [`Self::push_raw`] and read the acks with [`Self::next_ack`].
    pub async fn connect_acking(
        server: &str,
        id: &str,
        token: &str,
        binary: bool,
        ack_every: u32,
    ) -> Result<Self, ClientError> {
        let mut url = format!("{}/api/v1/vehicles/{id}/stream", ws_base(server));
        if ack_every != 1 {
            url += &format!("?ack_every={ack_every}");
        }
        let mut ws = connect(&url, token).await?;
        match next_message(&mut ws).await? {
            VehicleMessage::Hello { last_t, .. } => Ok(Self {
                ws,
                binary,
                resume_after: last_t,
            }),
            other => Err(ClientError::Protocol(format!(
                "expected hello, got {other:?}"
            ))),
        }
    }

    /// Sends one frame of samples and waits for its acknowledgement.
    pub async fn send(&mut self, samples: &[Sample]) -> Result<Ack, ClientError> {
        let msg = if self.binary {
            Message::Binary(encode_binary(samples).into())
        } else {
            let text =
                serde_json::to_string(samples).map_err(|e| ClientError::Protocol(e.to_string()))?;
            Message::Text(text.into())
        };
        self.send_raw(msg).await
    }

    /// Sends any message (tests use this for malformed frames) and waits for the answer.
    pub async fn send_raw(&mut self, msg: Message) -> Result<Ack, ClientError> {
        self.push_raw(msg).await?;
        self.next_ack().await
    }

    /// Sends any message without waiting for an answer.
    pub async fn push_raw(&mut self, msg: Message) -> Result<(), ClientError> {
        self.ws
            .send(msg)
            .await
            .map_err(|e| ClientError::Protocol(e.to_string()))
    }

    /// Asks for the acks still owed (with `ack_every` > 1): the server sends the pending ack
    /// at once, instead of after its idle delay, then the pong.
    pub async fn ask_for_acks(&mut self) -> Result<(), ClientError> {
        self.push_raw(Message::Ping(Default::default())).await
    }

    /// The next ack (cancel-safe: nothing is lost when a `select!` drops it).
    pub async fn next_ack(&mut self) -> Result<Ack, ClientError> {
        match next_message(&mut self.ws).await? {
            VehicleMessage::Ack(ack) => Ok(ack),
            other => Err(ClientError::Protocol(format!(
                "expected an ack, got {other:?}"
            ))),
        }
    }

    /// Closes the stream politely.
    pub async fn close(mut self) {
        let _ = self.ws.close(None).await;
    }
}

/// A live alarm subscription.
pub struct AlarmStream {
    ws: Ws,
    /// From the server's hello: the last committed seq when the subscription started.
    pub last_seq: i64,
}

impl AlarmStream {
    /// Subscribes with the operator token; with `since_seq`, the events after it are
    /// replayed first.
    pub async fn connect(
        server: &str,
        token: &str,
        since_seq: Option<i64>,
    ) -> Result<Self, ClientError> {
        let mut url = format!("{}/api/v1/alarms/stream", ws_base(server));
        if let Some(s) = since_seq {
            url += &format!("?since_seq={s}");
        }
        let mut ws = connect(&url, token).await?;
        match next_message(&mut ws).await? {
            AlarmMessage::Hello { last_seq } => Ok(Self { ws, last_seq }),
            other => Err(ClientError::Protocol(format!(
                "expected hello, got {other:?}"
            ))),
        }
    }

    /// The next message: an alarm event or a resync notice.
    pub async fn next(&mut self) -> Result<AlarmMessage, ClientError> {
        next_message(&mut self.ws).await
    }

    /// The next alarm event, skipping resync notices.
    pub async fn next_alarm(&mut self) -> Result<Entry, ClientError> {
        loop {
            if let AlarmMessage::Alarm(e) = self.next().await? {
                return Ok(*e);
            }
        }
    }
}

/// A mutex's guard, also after a panic elsewhere: what it guards (counts, alarms heard) is
/// still worth reading.
pub(crate) fn lock<T>(m: &std::sync::Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}
