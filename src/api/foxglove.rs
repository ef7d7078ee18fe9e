//! `GET /foxglove`: the live fleet in the Foxglove WebSocket protocol (subprotocols
//! `foxglove.sdk.v1` and `foxglove.websocket.v1`), for Foxglove, Lichtblick and PlotJuggler.
//!
//! The session sends `serverInfo`, then advertises a JSON channel per vehicle and signal
//! (`/ugv/<id>/residuals`, `/ugv/<id>/pose`, `/ugv/<id>/friction`) and `/alarms`, each with
//! its JSON Schema, and keeps the list current as vehicles come and go (`advertise`,
//! `unadvertise`). Subscribed vehicle channels get a message whenever the vehicle's status has
//! moved on, checked [`TICK`] times a second; `/alarms` gets every committed alarm event, in
//! order. Messages are binary frames: opcode 1, the subscription id (u32), the server's
//! receive time in ns (u64), the JSON payload. A client that does not take a frame within
//! the send timeout is dropped (1008), not queued for.

use super::error::ApiError;
use super::extract::Viewer;
use super::socket::{self, Received};
use super::{AppState, extract::AccessToken};
use crate::alarm::Entry;
use crate::detector::FrictionSource;
use crate::server::access::Caller;
use crate::server::feed::{Feed, Item};
use crate::server::vehicle::VehicleStatus;
use crate::wire::AlarmMessage;
use axum::extract::State;
use axum::extract::ws::rejection::WebSocketUpgradeRejection;
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::response::Response;
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};
use std::collections::{BTreeMap, HashMap};
use std::time::Duration;
use tokio::sync::OwnedSemaphorePermit;
use utoipa::PartialSchema;

/// The subprotocols offered, the newest first.
pub const SUBPROTOCOLS: [&str; 2] = ["foxglove.sdk.v1", "foxglove.websocket.v1"];
/// Status checks of the subscribed vehicles a second.
pub const TICK: u32 = 20;
/// How often the channel list is compared with the fleet.
const FLEET_CHECK: Duration = Duration::from_secs(1);

/// `/ugv/<id>/residuals`.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct ResidualsMsg {
    /// Vehicle time, s.
    pub t: f64,
    /// Filtered residuals r_1..r_4.
    pub residuals: [f64; 4],
    /// Thresholds δ_1..δ_4.
    pub thresholds: [f64; 4],
    /// `r_j > δ_j` (paper Table 2).
    pub signature: [bool; 4],
    /// The vehicle's state: initializing, healthy, fault, unisolated, stale, out_of_service.
    pub state: String,
    /// The isolated actuator, 0 when none.
    pub isolated_actuator: u8,
}

/// `/ugv/<id>/pose`.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct PoseMsg {
    /// Vehicle time, s.
    pub t: f64,
    /// m.
    pub x: f64,
    /// m.
    pub y: f64,
    /// Heading θ, rad.
    pub theta: f64,
}

/// `/ugv/<id>/friction`.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct FrictionMsg {
    /// Vehicle time, s.
    pub t: f64,
    /// β̄, the friction the observers use.
    pub nominal: f64,
    /// β̂, when the motion supports one (else null).
    pub estimate: Option<f64>,
    /// The relative friction error the thresholds tolerate.
    pub uncertainty: f64,
    /// Where β̄ comes from: fixed, estimating, prior, estimated.
    pub source: String,
}

/// The signals of a vehicle, each a channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
enum Signal {
    Residuals,
    Pose,
    Friction,
}

impl Signal {
    const ALL: [Signal; 3] = [Signal::Residuals, Signal::Pose, Signal::Friction];

    fn name(self) -> &'static str {
        match self {
            Signal::Residuals => "residuals",
            Signal::Pose => "pose",
            Signal::Friction => "friction",
        }
    }

    fn schema(self) -> (&'static str, Value) {
        let s = match self {
            Signal::Residuals => ResidualsMsg::schema(),
            Signal::Pose => PoseMsg::schema(),
            Signal::Friction => FrictionMsg::schema(),
        };
        let name = match self {
            Signal::Residuals => "ugv_fdi.Residuals",
            Signal::Pose => "ugv_fdi.Pose",
            Signal::Friction => "ugv_fdi.Friction",
        };
        (name, serde_json::to_value(s).unwrap_or_default())
    }

    /// This signal's message for a status, if the vehicle has sent anything.
    fn message(self, s: &VehicleStatus) -> Option<Value> {
        let t = s.last_t?;
        let state = serde_json::to_value(s.state).ok()?.as_str()?.to_string();
        let v = match self {
            Signal::Residuals => serde_json::to_value(ResidualsMsg {
                t,
                residuals: s.residuals,
                thresholds: s.thresholds,
                signature: std::array::from_fn(|j| s.residuals[j] > s.thresholds[j]),
                state,
                isolated_actuator: s.isolated_actuator.unwrap_or(0),
            }),
            Signal::Pose => {
                let [x, y, theta] = s.position?;
                serde_json::to_value(PoseMsg { t, x, y, theta })
            }
            Signal::Friction => {
                let f = s.friction?;
                let source = match f.source {
                    FrictionSource::Fixed => "fixed",
                    FrictionSource::Disputed => "disputed",
                    FrictionSource::Prior => "prior",
                    FrictionSource::Estimated => "estimated",
                };
                serde_json::to_value(FrictionMsg {
                    t,
                    nominal: f.nominal,
                    estimate: f.estimate,
                    uncertainty: f.uncertainty,
                    source: source.into(),
                })
            }
        };
        v.ok()
    }
}

/// What a channel carries.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
enum Topic {
    Vehicle(String, Signal),
    Alarms,
}

impl Topic {
    fn name(&self) -> String {
        match self {
            Topic::Vehicle(id, s) => format!("/ugv/{id}/{}", s.name()),
            Topic::Alarms => "/alarms".into(),
        }
    }

    fn advertisement(&self, id: u32) -> Value {
        let (schema_name, schema) = match self {
            Topic::Vehicle(_, s) => s.schema(),
            Topic::Alarms => (
                "ugv_fdi.AlarmEvent",
                json!({
                    "type": "object",
                    "required": ["type", "seq", "event", "alarm"],
                    "properties": {
                        "type": {"type": "string", "enum": ["alarm"]},
                        "seq": {"type": "integer"},
                        "event": {"type": "string", "enum": crate::alarm::EventKind::NAMES},
                        "alarm": {
                            "type": "object",
                            "required": ["id", "vehicle", "kind", "status", "raised_at"],
                            "properties": {
                                "id": {"type": "integer"},
                                "vehicle": {"type": "string"},
                                "kind": {"type": "string", "enum": crate::alarm::KindName::NAMES},
                                "actuator": {"type": ["integer", "null"]},
                                "status": {"type": "string", "enum": crate::alarm::AlarmStatus::NAMES},
                                "raised_t": {"type": ["number", "null"]},
                                "raised_at": {"type": "string"},
                                "cleared_t": {"type": ["number", "null"]},
                                "residuals": {"type": ["array", "null"], "items": {"type": "number"}},
                                "thresholds": {"type": ["array", "null"], "items": {"type": "number"}},
                            }
                        },
                    }
                }),
            ),
        };
        json!({
            "id": id,
            "topic": self.name(),
            "encoding": "json",
            "schemaName": schema_name,
            "schema": schema.to_string(),
            "schemaEncoding": "jsonschema",
        })
    }
}

/// What a client sends.
#[derive(Debug, Deserialize)]
#[serde(tag = "op", rename_all = "camelCase")]
enum ClientOp {
    Subscribe {
        subscriptions: Vec<Subscription>,
    },
    Unsubscribe {
        #[serde(rename = "subscriptionIds")]
        subscription_ids: Vec<u32>,
    },
    #[serde(other)]
    Other,
}

#[derive(Debug, Deserialize)]
struct Subscription {
    id: u32,
    #[serde(rename = "channelId")]
    channel_id: u32,
}

/// Open a Foxglove session (WebSocket, operator token; `?access_token=` from the server's own
/// origin).
#[utoipa::path(
    get,
    path = "/foxglove",
    operation_id = "foxglove",
    extensions(("x-role" = json!("viewer"))),
    tag = "meta",
    params(AccessToken),
    responses(
        (status = 101, description = "switching protocols: foxglove.sdk.v1 or foxglove.websocket.v1"),
        (status = 403, description = "`access_token` from another origin"),
        (status = 426, description = "a plain request: this endpoint speaks WebSocket only"),
        (status = 503, description = "too many live sessions"),
    )
)]
pub async fn foxglove(
    State(state): State<AppState>,
    viewer: Viewer,
    ws: Result<WebSocketUpgrade, WebSocketUpgradeRejection>,
) -> Result<Response, ApiError> {
    let ws = ws?;
    let permit = state
        .subscriber_permits
        .clone()
        .try_acquire_owned()
        .map_err(|_| ApiError::Unavailable("too many live sessions".into()))?;
    let tasks = state.tasks.clone();
    let max = state.config.max_frame_bytes;
    Ok(socket::configure(ws, max)
        .protocols(SUBPROTOCOLS)
        .on_upgrade(move |socket| {
            tasks.track_future(session(state, socket, permit, viewer.0.caller))
        }))
}

/// One client's channels and subscriptions.
#[derive(Default)]
struct Channels {
    next_id: u32,
    by_topic: BTreeMap<Topic, u32>,
    subscriptions: HashMap<u32, Subscribed>,
}

/// One subscription: its channel, what the channel carries, the vehicle time last sent.
struct Subscribed {
    channel: u32,
    topic: Topic,
    last: Option<f64>,
}

impl Channels {
    fn topic(&self, channel: u32) -> Option<&Topic> {
        self.by_topic
            .iter()
            .find_map(|(t, id)| (*id == channel).then_some(t))
    }

    /// The fleet's topics now; returns the advertisements of new ones and the ids of gone ones.
    fn update(&mut self, state: &AppState, caller: &Caller) -> (Vec<Value>, Vec<u32>) {
        let mut now: Vec<Topic> = vec![Topic::Alarms];
        for v in state.fleet.all() {
            if !caller.scope.admits(&v.id) {
                continue;
            }
            now.extend(Signal::ALL.map(|s| Topic::Vehicle(v.id.clone(), s)));
        }
        let gone: Vec<u32> = self
            .by_topic
            .iter()
            .filter(|(t, _)| !now.contains(t))
            .map(|(_, id)| *id)
            .collect();
        self.by_topic.retain(|_, id| !gone.contains(id));
        self.subscriptions.retain(|_, s| !gone.contains(&s.channel));
        let mut added = Vec::new();
        for t in now {
            if !self.by_topic.contains_key(&t) {
                self.next_id += 1;
                added.push(t.advertisement(self.next_id));
                self.by_topic.insert(t, self.next_id);
            }
        }
        (added, gone)
    }
}

/// A Message Data frame: opcode 1, subscription id, timestamp (ns), payload.
fn data(subscription: u32, payload: &[u8]) -> Message {
    let ns = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64);
    let mut b = Vec::with_capacity(13 + payload.len());
    b.push(1);
    b.extend_from_slice(&subscription.to_le_bytes());
    b.extend_from_slice(&ns.to_le_bytes());
    b.extend_from_slice(payload);
    Message::Binary(b.into())
}

fn text(v: &Value) -> Message {
    Message::Text(v.to_string().into())
}

async fn send(state: &AppState, socket: &mut WebSocket, m: Message) -> bool {
    socket::deliver(state, socket, m, "a Foxglove client").await
}

/// Sends the advertisements and unadvertisements of the fleet's changes.
async fn sync_channels(
    state: &AppState,
    socket: &mut WebSocket,
    ch: &mut Channels,
    caller: &Caller,
) -> bool {
    let (added, gone) = ch.update(state, caller);
    if !gone.is_empty()
        && !send(
            state,
            socket,
            text(&json!({"op": "unadvertise", "channelIds": gone})),
        )
        .await
    {
        return false;
    }
    added.is_empty()
        || send(
            state,
            socket,
            text(&json!({"op": "advertise", "channels": added})),
        )
        .await
}

/// Each subscribed vehicle channel whose vehicle has moved on since its last message.
async fn publish(state: &AppState, socket: &mut WebSocket, ch: &mut Channels) -> bool {
    let mut out = Vec::new();
    for (sub, s) in ch.subscriptions.iter_mut() {
        let Topic::Vehicle(id, signal) = &s.topic else {
            continue;
        };
        let Some(v) = state.fleet.get(id) else {
            continue;
        };
        let message = v.with_status(|status| match status.last_t {
            Some(t) if Some(t) != s.last => signal.message(status).map(|m| (t, m)),
            _ => None,
        });
        if let Some((t, m)) = message {
            s.last = Some(t);
            out.push((*sub, m.to_string()));
        }
    }
    for (sub, m) in out {
        if !send(state, socket, data(sub, m.as_bytes())).await {
            return false;
        }
    }
    true
}

fn alarm_frame(ch: &Channels, e: &Entry) -> Vec<Message> {
    let Some(&alarms) = ch.by_topic.get(&Topic::Alarms) else {
        return Vec::new();
    };
    let payload = serde_json::to_vec(&AlarmMessage::Alarm(Box::new(e.clone()))).unwrap_or_default();
    ch.subscriptions
        .iter()
        .filter(|(_, s)| s.channel == alarms)
        .map(|(sub, _)| data(*sub, &payload))
        .collect()
}

async fn session(
    state: AppState,
    mut socket: WebSocket,
    _permit: OwnedSemaphorePermit,
    caller: Caller,
) {
    let info = json!({
        "op": "serverInfo",
        "name": format!("ugv-fdi {}", env!("CARGO_PKG_VERSION")),
        "capabilities": [],
        "metadata": {"description": "actuator fault detection: residuals, pose, friction and alarms per vehicle"},
        "sessionId": crate::server::clock::now_rfc3339(),
    });
    let mut ch = Channels::default();
    let (mut feed, _) = Feed::new(&state.hub, state.store.clone(), None).await;
    let mut alive = send(&state, &mut socket, text(&info)).await
        && sync_channels(&state, &mut socket, &mut ch, &caller).await;
    let mut tick = tokio::time::interval(Duration::from_secs(1) / TICK);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut fleet_check = tokio::time::interval(FLEET_CHECK);
    while alive {
        tokio::select! {
            _ = tick.tick() => alive = publish(&state, &mut socket, &mut ch).await,
            _ = fleet_check.tick() => alive = sync_channels(&state, &mut socket, &mut ch, &caller).await,
            item = feed.next() => match item {
                Some(Item::Event(e)) if caller.scope.admits(&e.alarm.vehicle) => {
                    for m in alarm_frame(&ch, &e) {
                        alive = alive && send(&state, &mut socket, m).await;
                    }
                }
                Some(Item::Event(_) | Item::Resync { .. }) => {}
                None => {
                    socket::close_shutting_down(&mut socket).await;
                    break;
                }
            },
            m = socket.recv() => match socket::received(&state, &mut socket, m).await {
                Received::Text(t) => match serde_json::from_str::<ClientOp>(&t) {
                    Ok(ClientOp::Subscribe { subscriptions }) => {
                        for s in subscriptions {
                            if let Some(topic) = ch.topic(s.channel_id).cloned() {
                                let sub = Subscribed { channel: s.channel_id, topic, last: None };
                                ch.subscriptions.insert(s.id, sub);
                            } else {
                                let m = json!({"op": "status", "level": 1, "message": format!("no channel {}", s.channel_id)});
                                alive = alive && send(&state, &mut socket, text(&m)).await;
                            }
                        }
                    }
                    Ok(ClientOp::Unsubscribe { subscription_ids }) => {
                        for id in subscription_ids {
                            ch.subscriptions.remove(&id);
                        }
                    }
                    // Capabilities this server does not offer: ignored, as the spec allows.
                    Ok(ClientOp::Other) => {}
                    Err(e) => {
                        socket::send_close(&mut socket, 1007, &format!("not a Foxglove message: {e}")).await;
                        break;
                    }
                },
                Received::Binary(_) | Received::Handled => {}
                Received::End => break,
            },
            _ = state.cancel.cancelled() => {
                socket::close_shutting_down(&mut socket).await;
                break;
            }
            _ = caller.revoked.cancelled() => {
                socket::send_close(&mut socket, 1008, socket::TOKEN_REVOKED).await;
                break;
            }
        }
    }
}
