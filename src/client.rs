//! Clients of the server's public API, as a vehicle or an operator would use it: the vehicle
//! WebSocket stream and the alarm subscription. The simulator, the load generator and the
//! tests drive the server through these.

use crate::api::ingest::encode_binary;
use crate::detector::Sample;
use futures_util::{SinkExt, StreamExt};
use serde::Deserialize;
use serde_json::Value;
use tokio::net::TcpStream;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::http::HeaderValue;
use tokio_tungstenite::tungstenite::protocol::frame::coding::CloseCode;
use tokio_tungstenite::{MaybeTlsStream, WebSocketStream};

type Ws = WebSocketStream<MaybeTlsStream<TcpStream>>;

/// The server's answer to one frame.
#[derive(Debug, Clone, Deserialize, PartialEq)]
pub struct Ack {
    pub last_t: Option<f64>,
    pub accepted: usize,
    pub rejected: Vec<Value>,
}

/// How a connection ended, when the server closed it.
#[derive(Debug, Clone, PartialEq)]
pub struct Closed {
    pub code: u16,
    pub reason: String,
}

#[derive(Debug)]
pub enum ClientError {
    Connect(String),
    Closed(Closed),
    Protocol(String),
}

impl std::fmt::Display for ClientError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ClientError::Connect(e) => write!(f, "cannot connect: {e}"),
            ClientError::Closed(c) => write!(f, "closed by the server ({}): {}", c.code, c.reason),
            ClientError::Protocol(e) => write!(f, "protocol error: {e}"),
        }
    }
}

impl std::error::Error for ClientError {}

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
    let config = tokio_tungstenite::tungstenite::protocol::WebSocketConfig::default()
        .read_buffer_size(crate::api::ingest::READ_BUFFER);
    let (ws, _) = tokio_tungstenite::connect_async_with_config(req, Some(config), false)
        .await
        .map_err(|e| ClientError::Connect(e.to_string()))?;
    Ok(ws)
}

/// Reads the next text message as JSON, answering pings; a close becomes `ClientError::Closed`.
async fn next_json(ws: &mut Ws) -> Result<Value, ClientError> {
    next_message(ws).await
}

/// The next text message, parsed as `T`.
async fn next_message<T: serde::de::DeserializeOwned>(ws: &mut Ws) -> Result<T, ClientError> {
    loop {
        match ws.next().await {
            Some(Ok(Message::Text(t))) => {
                return serde_json::from_str(&t).map_err(|e| ClientError::Protocol(e.to_string()));
            }
            Some(Ok(Message::Close(frame))) => {
                let (code, reason) = frame
                    .map(|f| (u16::from(f.code), f.reason.to_string()))
                    .unwrap_or((u16::from(CloseCode::Status), String::new()));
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
    pub async fn connect(
        server: &str,
        id: &str,
        token: &str,
        binary: bool,
    ) -> Result<Self, ClientError> {
        let url = format!("{}/api/v1/vehicles/{id}/stream", ws_base(server));
        let mut ws = connect(&url, token).await?;
        let hello = next_json(&mut ws).await?;
        if hello["type"] != "hello" {
            return Err(ClientError::Protocol(format!(
                "expected hello, got {hello}"
            )));
        }
        Ok(Self {
            ws,
            binary,
            resume_after: hello["last_t"].as_f64(),
        })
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
        self.ws
            .send(msg)
            .await
            .map_err(|e| ClientError::Protocol(e.to_string()))?;
        next_message(&mut self.ws).await
    }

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
        let hello = next_json(&mut ws).await?;
        Ok(Self {
            ws,
            last_seq: hello["last_seq"].as_i64().unwrap_or(0),
        })
    }

    /// The next message: `{"type": "alarm", ...}` or `{"type": "resync", ...}`.
    pub async fn next(&mut self) -> Result<Value, ClientError> {
        next_json(&mut self.ws).await
    }

    /// The next alarm event, skipping resync notices.
    pub async fn next_alarm(&mut self) -> Result<Value, ClientError> {
        loop {
            let v = self.next().await?;
            if v["type"] == "alarm" {
                return Ok(v);
            }
        }
    }
}
