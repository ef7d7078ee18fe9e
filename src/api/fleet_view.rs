//! One client's `/fleet/stream`: what it asked about, and what it has been sent.
//!
//! A client is sent the changes between the last board it was sent and the newest one, so
//! that a slow client skips boards without losing a change. What it costs is bounded: the
//! boards it holds are shared with every other client, it watches at most [`MAX_IDS`]
//! vehicles, each at most every [`MIN_INTERVAL`], the fleet's positions come at most every
//! [`MIN_FLEET_INTERVAL`] (and no more than [`POSITIONS_PER_S`] a second), and no message
//! carries more than [`CHUNK`] states or positions or [`DELTAS`] vehicle deltas.

use super::AppState;
use super::socket::{self, Received};
use crate::server::access::{Caller, Scope};
use crate::server::board::{self, Board, BoardEntry, Change, FleetSummary};
use crate::server::store::AlarmOverview;
use crate::server::vehicle::{VehicleState, VehicleStatus};
use crate::wire::VehicleId;
use axum::extract::ws::{Message, WebSocket};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::OwnedSemaphorePermit;
use tokio::time::Instant;

/// Vehicles one client may watch.
pub const MAX_IDS: usize = 500;
/// The shortest interval between two updates of one watched vehicle.
pub const MIN_INTERVAL: Duration = Duration::from_millis(200);
/// The interval of watched vehicles unless the client asks for another.
const DEFAULT_INTERVAL: Duration = Duration::from_secs(1);
/// The shortest interval between two position messages of the fleet.
pub const MIN_FLEET_INTERVAL: Duration = Duration::from_secs(1);
const DEFAULT_FLEET_INTERVAL: Duration = Duration::from_secs(2);
/// Positions a second at most to one client: a larger fleet's positions come less often.
pub const POSITIONS_PER_S: f64 = 2000.0;
/// States or positions a message at most.
pub const CHUNK: usize = 1000;
/// Vehicle deltas a message at most (each about 450 bytes).
pub const DELTAS: usize = 100;
const MAX_INTERVAL: Duration = Duration::from_secs(60);

/// What a client asks for. Each subscription replaces the previous one.
#[derive(Debug, Deserialize, PartialEq)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
enum Request {
    Subscribe {
        /// The whole fleet: every state change, and positions at the fleet interval.
        #[serde(default)]
        fleet: bool,
        fleet_interval_ms: Option<u64>,
        /// Vehicles whose status deltas to send (a page of the table, say).
        #[serde(default)]
        ids: Vec<String>,
        interval_ms: Option<u64>,
        /// One vehicle to follow at the shortest interval (the one on screen).
        focus: Option<String>,
    },
}

/// What the server sends.
#[derive(Debug, Serialize)]
#[serde(tag = "type", rename_all = "snake_case")]
enum Update<'a> {
    /// First, once.
    Hello {
        /// The newest board; pass it as `since` to resume.
        seq: u64,
        /// `since` was still held: only the changes since it follow.
        resumed: bool,
        tick_ms: u64,
        max_ids: usize,
        min_interval_ms: u64,
        min_fleet_interval_ms: u64,
    },
    /// The counts, whenever they change.
    Summary { seq: u64, summary: &'a FleetSummary },
    /// State changes of the fleet; `reset`: the first of a complete list (forget the rest).
    States {
        seq: u64,
        reset: bool,
        changes: Vec<StateChange<'a>>,
    },
    /// `[id, x, y, θ]` of every vehicle that moved by 1 cm or 0.01 rad; `reset`: as for states.
    Positions {
        seq: u64,
        reset: bool,
        items: Vec<(&'a str, f64, f64, f64)>,
    },
    /// Status deltas of watched vehicles.
    Vehicles { seq: u64, items: &'a [VehicleDelta] },
}

/// A vehicle's new state; `state` null: it was deleted.
#[derive(Debug, Serialize)]
struct StateChange<'a> {
    id: &'a str,
    state: Option<VehicleState>,
    isolated_actuator: Option<u8>,
}

/// What a table row and a chart need of a vehicle's status.
#[derive(Debug, Serialize)]
struct VehicleDelta {
    id: String,
    state: VehicleState,
    isolated_actuator: Option<u8>,
    residuals: [f64; 4],
    thresholds: [f64; 4],
    friction_estimate: Option<f64>,
    friction_nominal: f64,
    last_t: Option<f64>,
    #[serde(serialize_with = "crate::server::clock::serialize_rfc3339")]
    last_seen_at: Option<std::time::SystemTime>,
    position: Option<[f64; 3]>,
    samples_processed: u64,
}

impl VehicleDelta {
    fn of(s: &VehicleStatus) -> Self {
        Self {
            id: s.id.clone(),
            state: s.state,
            isolated_actuator: s.isolated_actuator,
            residuals: s.residuals,
            thresholds: s.thresholds,
            friction_estimate: s.friction_estimate,
            friction_nominal: s.friction_nominal,
            last_t: s.last_t,
            last_seen_at: s.last_seen_at,
            position: s.position,
            samples_processed: s.samples_processed,
        }
    }
}

/// A position to the centimetre and the hundredth of a radian: what a map can show.
fn rounded(p: Option<[f64; 3]>) -> Option<[f64; 3]> {
    p.map(|p| p.map(|v| (v * 100.0).round() / 100.0))
}

/// The fleet part of a subscription.
struct FleetWatch {
    interval: Duration,
    /// The last board whose states were sent; `None`: send them all.
    states: Option<Arc<Board>>,
    positions: Option<Arc<Board>>,
    positions_due: Instant,
}

/// A watched vehicle: what was last sent of it, and when it is next due.
struct Watched {
    last_t: Option<f64>,
    state: Option<VehicleState>,
    every: Duration,
    due: Instant,
}

/// One client's view.
struct View {
    summary: Option<Arc<FleetSummary>>,
    fleet: Option<FleetWatch>,
    /// The board a resuming client had reached: the base of its first fleet subscription.
    resumed_from: Option<Arc<Board>>,
    watched: BTreeMap<String, Watched>,
    /// The vehicles the client's token sees; the others are as if absent.
    scope: Scope,
}

/// Why a subscription was refused (the socket is closed with 1008 and this reason).
#[derive(Debug, thiserror::Error)]
enum Refusal {
    #[error("not a subscription: {0}")]
    Unparsed(serde_json::Error),
    #[error("at most {MAX_IDS} ids a subscription; got {0}")]
    TooMany(usize),
    #[error("invalid vehicle id {0:?}")]
    Id(String),
    #[error("{what} must be {min} to 60000 ms; got {got}")]
    Interval {
        what: &'static str,
        min: u128,
        got: u64,
    },
}

fn interval(
    what: &'static str,
    ms: Option<u64>,
    min: Duration,
    default: Duration,
) -> Result<Duration, Refusal> {
    let Some(ms) = ms else { return Ok(default) };
    let d = Duration::from_millis(ms);
    if d < min || d > MAX_INTERVAL {
        return Err(Refusal::Interval {
            what,
            min: min.as_millis(),
            got: ms,
        });
    }
    Ok(d)
}

impl View {
    fn subscribe(&mut self, text: &str, now: Instant) -> Result<(), Refusal> {
        let Request::Subscribe {
            fleet,
            fleet_interval_ms,
            ids,
            interval_ms,
            focus,
        } = serde_json::from_str(text).map_err(Refusal::Unparsed)?;
        if ids.len() > MAX_IDS {
            return Err(Refusal::TooMany(ids.len()));
        }
        for id in ids.iter().chain(&focus) {
            if !VehicleId::is_valid(id) {
                return Err(Refusal::Id(id.clone()));
            }
        }
        let every = interval("interval_ms", interval_ms, MIN_INTERVAL, DEFAULT_INTERVAL)?;
        let fleet_every = interval(
            "fleet_interval_ms",
            fleet_interval_ms,
            MIN_FLEET_INTERVAL,
            DEFAULT_FLEET_INTERVAL,
        )?;
        self.fleet = match (fleet, self.fleet.take()) {
            (false, _) => None,
            (true, Some(mut f)) => {
                f.interval = fleet_every;
                Some(f)
            }
            (true, None) => {
                let base = self.resumed_from.take();
                Some(FleetWatch {
                    interval: fleet_every,
                    states: base,
                    // Positions are sent less often than states: after a reconnect, all.
                    positions: None,
                    positions_due: now,
                })
            }
        };
        let mut old = std::mem::take(&mut self.watched);
        for id in ids.into_iter().chain(focus.iter().cloned()) {
            let every = if focus.as_ref() == Some(&id) {
                MIN_INTERVAL
            } else {
                every
            };
            // A vehicle still watched keeps what it was sent; a new one is due at once.
            let w = old.remove(&id).unwrap_or(Watched {
                last_t: None,
                state: None,
                every,
                due: now,
            });
            let due = w.due.min(now + every);
            self.watched.insert(id, Watched { every, due, ..w });
        }
        Ok(())
    }

    /// The messages `board` calls for.
    fn updates(&mut self, state: &AppState, board: &Arc<Board>, now: Instant) -> Vec<Message> {
        let mut out = Vec::new();
        let seq = board.seq;
        let changed = self
            .summary
            .as_ref()
            .is_none_or(|s| !Arc::ptr_eq(s, &board.summary) && **s != *board.summary);
        if changed {
            out.push(text(&Update::Summary {
                seq,
                summary: &board.summary,
            }));
        }
        self.summary = Some(board.summary.clone());
        if let Some(f) = &mut self.fleet {
            let empty = Board::default();
            let base = f.states.as_deref().unwrap_or(&empty);
            let reset = f.states.is_none();
            let differs = |a: &BoardEntry, b: &BoardEntry| {
                a.state != b.state || a.isolated_actuator != b.isolated_actuator
            };
            let changes: Vec<_> = board::diff(base, board, differs)
                .into_iter()
                .map(|c| match c {
                    Change::Now(e) => StateChange {
                        id: &e.id,
                        state: Some(e.state),
                        isolated_actuator: e.isolated_actuator,
                    },
                    Change::Gone(e) => StateChange {
                        id: &e.id,
                        state: None,
                        isolated_actuator: None,
                    },
                })
                .collect();
            out.extend(chunks(changes, reset, |changes, reset| Update::States {
                seq,
                reset,
                changes,
            }));
            f.states = Some(board.clone());
            if now >= f.positions_due {
                let base = f.positions.as_deref().unwrap_or(&empty);
                let reset = f.positions.is_none();
                let moved =
                    |a: &BoardEntry, b: &BoardEntry| rounded(a.position) != rounded(b.position);
                let items: Vec<_> = board::diff(base, board, moved)
                    .into_iter()
                    .filter_map(|c| match c {
                        Change::Now(e) => rounded(e.position).map(|p| (&*e.id, p[0], p[1], p[2])),
                        Change::Gone(_) => None,
                    })
                    .collect();
                out.extend(chunks(items, reset, |items, reset| Update::Positions {
                    seq,
                    reset,
                    items,
                }));
                f.positions = Some(board.clone());
                // A larger fleet's positions come less often, so that they stay bounded.
                let spread = Duration::from_secs_f64(board.entries.len() as f64 / POSITIONS_PER_S);
                f.positions_due = now + f.interval.max(spread);
            }
        }
        let mut items = Vec::new();
        for (id, w) in &mut self.watched {
            let state_now = board.get(id).map(|e| e.state);
            if now < w.due && state_now == w.state {
                continue;
            }
            w.due = now + w.every;
            let Some(h) = state.fleet.get(id).filter(|h| self.scope.admits(&h.id)) else {
                continue;
            };
            let delta = h.with_status(VehicleDelta::of);
            if delta.last_t != w.last_t || Some(delta.state) != w.state {
                w.last_t = delta.last_t;
                w.state = Some(delta.state);
                items.push(delta);
            }
        }
        for part in items.chunks(DELTAS) {
            out.push(text(&Update::Vehicles { seq, items: part }));
        }
        out
    }
}

/// `items` in messages of at most [`CHUNK`]; only the first carries `reset`. An empty list
/// is a message only when it resets.
fn chunks<'a, T>(
    mut items: Vec<T>,
    reset: bool,
    msg: impl Fn(Vec<T>, bool) -> Update<'a>,
) -> impl Iterator<Item = Message> {
    let mut parts = Vec::new();
    let mut first = true;
    while first || !items.is_empty() {
        let rest = items.split_off(items.len().min(CHUNK));
        let part = std::mem::replace(&mut items, rest);
        if !part.is_empty() || (first && reset) {
            parts.push(text(&msg(part, first && reset)));
        }
        first = false;
    }
    parts.into_iter()
}

fn text(u: &Update<'_>) -> Message {
    Message::Text(serde_json::to_string(u).unwrap_or_default().into())
}

/// The boards as a scoped token sees them, with the alarm overview of its vehicles: read
/// from the store again only when the whole fleet's changes.
#[derive(Default)]
struct Scoped {
    /// The whole fleet's summary the overview was read at.
    at: Option<Arc<FleetSummary>>,
    alarms: AlarmOverview,
}

impl Scoped {
    async fn view(&mut self, state: &AppState, scope: &Scope, board: Arc<Board>) -> Arc<Board> {
        let Some(prefix) = scope.as_prefix() else {
            return board;
        };
        let changed = self.at.as_ref().is_none_or(|s| {
            s.active_alarms != board.summary.active_alarms
                || s.oldest_unacknowledged != board.summary.oldest_unacknowledged
        });
        if changed {
            match state.store.alarm_overview(prefix).await {
                Ok(o) => {
                    self.alarms = o;
                    self.at = Some(board.summary.clone());
                }
                Err(e) => tracing::warn!("a scoped fleet summary's alarms: {e}"),
            }
        }
        Arc::new(board.scoped(prefix, self.alarms.clone()))
    }
}

/// Runs one client's stream until it closes, breaks a rule or the server shuts down.
pub async fn run(
    state: AppState,
    mut ws: WebSocket,
    since: Option<u64>,
    _permit: OwnedSemaphorePermit,
    caller: Caller,
) {
    let mut boards = state.boards.subscribe();
    let mut scoped = Scoped::default();
    let resumed_from = match since.and_then(|s| state.boards.held(s)) {
        Some(b) => Some(scoped.view(&state, &caller.scope, b).await),
        None => None,
    };
    let hello = Update::Hello {
        seq: boards.borrow().seq,
        resumed: resumed_from.is_some(),
        tick_ms: board::TICK.as_millis() as u64,
        max_ids: MAX_IDS,
        min_interval_ms: MIN_INTERVAL.as_millis() as u64,
        min_fleet_interval_ms: MIN_FLEET_INTERVAL.as_millis() as u64,
    };
    let who = "a fleet viewer";
    if !socket::deliver(&state, &mut ws, text(&hello), who).await {
        return;
    }
    let mut view = View {
        summary: None,
        fleet: None,
        resumed_from,
        watched: BTreeMap::new(),
        scope: caller.scope.clone(),
    };
    loop {
        tokio::select! {
            changed = boards.changed() => {
                if changed.is_err() {
                    socket::close_shutting_down(&mut ws).await;
                    return;
                }
                let board = boards.borrow_and_update().clone();
                let board = scoped.view(&state, &caller.scope, board).await;
                for m in view.updates(&state, &board, Instant::now()) {
                    if !socket::deliver(&state, &mut ws, m, who).await {
                        return;
                    }
                }
            }
            m = ws.recv() => match socket::received(&state, &mut ws, m).await {
                Received::Text(t) => {
                    if let Err(e) = view.subscribe(&t, Instant::now()) {
                        socket::send_close(&mut ws, 1008, &e.to_string()).await;
                        return;
                    }
                }
                Received::Binary(_) => {
                    socket::send_close(&mut ws, 1003, "subscriptions are JSON text").await;
                    return;
                }
                Received::Handled => {}
                Received::End => return,
            },
            _ = state.cancel.cancelled() => {
                socket::close_shutting_down(&mut ws).await;
                return;
            }
            _ = caller.revoked.cancelled() => {
                socket::send_close(&mut ws, 1008, socket::TOKEN_REVOKED).await;
                return;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn view() -> View {
        View {
            summary: None,
            fleet: None,
            resumed_from: None,
            watched: BTreeMap::new(),
            scope: Scope::all(),
        }
    }

    #[test]
    fn a_subscription_is_checked_and_replaces_the_previous_one() {
        let now = Instant::now();
        let mut v = view();
        v.subscribe(
            r#"{"type":"subscribe","fleet":true,"ids":["a","b"],"focus":"c"}"#,
            now,
        )
        .unwrap();
        assert!(v.fleet.is_some());
        assert_eq!(v.watched.len(), 3);
        assert_eq!(v.watched["c"].every, MIN_INTERVAL);
        assert_eq!(v.watched["a"].every, DEFAULT_INTERVAL);
        v.subscribe(r#"{"type":"subscribe","ids":["b"]}"#, now)
            .unwrap();
        assert!(v.fleet.is_none());
        assert_eq!(v.watched.keys().collect::<Vec<_>>(), ["b"]);
        let refused = |t: &str| view().subscribe(t, now).unwrap_err().to_string();
        assert!(refused(r#"{"type":"subscribe","interval_ms":50}"#).contains("200 to 60000"));
        assert!(refused(r#"{"type":"subscribe","fleet_interval_ms":500}"#).contains("1000"));
        assert!(refused(r#"{"type":"subscribe","ids":["a b"]}"#).contains("invalid vehicle id"));
        assert!(refused(r#"{"type":"subscribe","colour":1}"#).contains("not a subscription"));
        assert!(refused(r#"{"type":"unsubscribe"}"#).contains("not a subscription"));
        let many: Vec<String> = (0..=MAX_IDS).map(|i| format!("v{i}")).collect();
        let t = serde_json::json!({"type": "subscribe", "ids": many}).to_string();
        assert!(refused(&t).contains("at most 500"));
    }

    #[test]
    fn chunks_split_long_lists_and_keep_reset_on_the_first() {
        let msgs: Vec<_> = chunks(
            (0..2500).map(|i| ("x", i as f64, 0.0, 0.0)).collect(),
            true,
            |items, reset| Update::Positions {
                seq: 1,
                reset,
                items,
            },
        )
        .collect();
        assert_eq!(msgs.len(), 3);
        let first: serde_json::Value = match &msgs[0] {
            Message::Text(t) => serde_json::from_str(t).unwrap(),
            _ => unreachable!(),
        };
        assert_eq!(first["reset"], true);
        assert_eq!(first["items"].as_array().unwrap().len(), CHUNK);
        let none = chunks(
            Vec::<(&str, f64, f64, f64)>::new(),
            false,
            |items, reset| Update::Positions {
                seq: 1,
                reset,
                items,
            },
        )
        .count();
        assert_eq!(none, 0, "no change, no message");
        let reset = chunks(Vec::<(&str, f64, f64, f64)>::new(), true, |items, reset| {
            Update::Positions {
                seq: 1,
                reset,
                items,
            }
        })
        .count();
        assert_eq!(reset, 1, "an empty fleet still resets");
    }
}
