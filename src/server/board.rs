//! The board: what the operator's view reads of the whole fleet. Every [`TICK`], while anyone
//! watches, one task copies each vehicle's state, isolated actuator and position (a few fields
//! under its status lock) into a [`Board`] sorted by id, with the [`FleetSummary`], and
//! publishes it. Fleet-stream clients diff the boards they have sent against the newest, so
//! that each gets exactly the changes since its own last message however far it fell behind,
//! and the server serialises nothing per vehicle for a client that did not ask about it.
//!
//! Invariant: a board holds ids, never handles, so that it does not keep a deleted vehicle's
//! actor alive.

use super::alarm_log::Hub;
use super::registry::Fleet;
use super::store::{ActiveAlarms, AlarmOverview, Store};
use super::vehicle::VehicleState;
use crate::alarm::Alarm;
use serde::Serialize;
use std::collections::VecDeque;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::{broadcast, watch};
use tokio_util::sync::CancellationToken;

/// How often the board is read while anyone watches: the delay of a state change to a viewer.
pub const TICK: Duration = Duration::from_millis(100);
/// Boards kept for clients that reconnect with `since`: two seconds of them.
const HELD: usize = 20;

/// Vehicles in each state.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, utoipa::ToSchema)]
pub struct StateCounts {
    /// An actuator fault is raised.
    pub fault: u64,
    /// A fault that cannot be isolated is raised.
    pub unisolated: u64,
    /// No samples for the stale interval.
    pub stale: u64,
    /// A stored configuration that builds no detector.
    pub out_of_service: u64,
    /// Not armed yet.
    pub initializing: u64,
    /// Armed, nothing raised.
    pub healthy: u64,
}

impl StateCounts {
    fn add(&mut self, s: VehicleState) {
        *match s {
            VehicleState::Fault => &mut self.fault,
            VehicleState::Unisolated => &mut self.unisolated,
            VehicleState::Stale => &mut self.stale,
            VehicleState::OutOfService => &mut self.out_of_service,
            VehicleState::Initializing => &mut self.initializing,
            VehicleState::Healthy => &mut self.healthy,
        } += 1;
    }
}

/// The fleet's answer to "how many are in trouble, and which?"
#[derive(Debug, Clone, Default, PartialEq, Serialize, utoipa::ToSchema)]
pub struct FleetSummary {
    /// Registered vehicles.
    pub vehicles: u64,
    /// Vehicles in each state.
    pub states: StateCounts,
    /// Active alarms by kind and actuator.
    pub active_alarms: Vec<ActiveAlarms>,
    /// The oldest alarm, active or cleared, that no operator has acknowledged.
    pub oldest_unacknowledged: Option<Alarm>,
}

impl FleetSummary {
    /// The counts of `states` with the history's `alarms`.
    pub fn new(states: impl IntoIterator<Item = VehicleState>, alarms: AlarmOverview) -> Self {
        let mut counts = StateCounts::default();
        let mut vehicles = 0;
        for s in states {
            counts.add(s);
            vehicles += 1;
        }
        Self {
            vehicles,
            states: counts,
            active_alarms: alarms.active,
            oldest_unacknowledged: alarms.oldest_unacknowledged,
        }
    }
}

/// One vehicle on the board.
#[derive(Debug, Clone, PartialEq)]
pub struct BoardEntry {
    /// Shared with the previous board's entry when the vehicle was on it.
    pub id: Arc<str>,
    /// Where it is in its life.
    pub state: VehicleState,
    /// The actuator of an active actuator fault.
    pub isolated_actuator: Option<u8>,
    /// `[x, y, θ]` of the latest sample.
    pub position: Option<[f64; 3]>,
}

/// The fleet at one tick, sorted by id.
#[derive(Debug, Default)]
pub struct Board {
    /// Increases by one a board; 0 is the empty board before the first.
    pub seq: u64,
    /// Every vehicle, by id.
    pub entries: Vec<BoardEntry>,
    /// Shared with the previous board when nothing in it changed.
    pub summary: Arc<FleetSummary>,
}

impl Board {
    /// Reads every vehicle, reusing `prev`'s ids (both are sorted by id).
    fn read(fleet: &Fleet, prev: &Board, alarms: &AlarmOverview) -> Self {
        let handles = fleet.all();
        let mut entries = Vec::with_capacity(handles.len());
        let mut old = prev.entries.iter().peekable();
        for h in &handles {
            while old.next_if(|e| *e.id < *h.id).is_some() {}
            let id = match old.peek() {
                Some(e) if *e.id == *h.id => e.id.clone(),
                _ => Arc::from(h.id.as_str()),
            };
            entries.push(h.with_status(|s| BoardEntry {
                id,
                state: s.state,
                isolated_actuator: s.isolated_actuator,
                position: s.position,
            }));
        }
        let summary = FleetSummary::new(entries.iter().map(|e| e.state), alarms.clone());
        let summary = if summary == *prev.summary {
            prev.summary.clone()
        } else {
            Arc::new(summary)
        };
        Self {
            seq: prev.seq + 1,
            entries,
            summary,
        }
    }

    /// This board as a token limited to the vehicles of `prefix` sees it: their entries, and
    /// a summary of them alone with `alarms`, the history's overview of the same vehicles.
    pub fn scoped(&self, prefix: &str, alarms: AlarmOverview) -> Board {
        let entries: Vec<BoardEntry> = self
            .entries
            .iter()
            .filter(|e| e.id.starts_with(prefix))
            .cloned()
            .collect();
        let summary = FleetSummary::new(entries.iter().map(|e| e.state), alarms);
        Board {
            seq: self.seq,
            entries,
            summary: Arc::new(summary),
        }
    }

    /// The entry of `id`.
    pub fn get(&self, id: &str) -> Option<&BoardEntry> {
        self.entries
            .binary_search_by(|e| (*e.id).cmp(id))
            .ok()
            .map(|i| &self.entries[i])
    }
}

/// A change between two boards, for one vehicle.
#[derive(Debug, PartialEq)]
pub enum Change<'a> {
    /// On the newer board only, or changed: the newer entry.
    Now(&'a BoardEntry),
    /// On the older board only: deleted.
    Gone(&'a BoardEntry),
}

/// The vehicles whose entry `differs` between `old` and `new` (both sorted by id), and those
/// added or removed, in id order.
pub fn diff<'a>(
    old: &'a Board,
    new: &'a Board,
    differs: impl Fn(&BoardEntry, &BoardEntry) -> bool,
) -> Vec<Change<'a>> {
    let mut out = Vec::new();
    let (mut a, mut b) = (old.entries.iter().peekable(), new.entries.iter().peekable());
    loop {
        match (a.peek(), b.peek()) {
            (Some(x), Some(y)) => match x.id.cmp(&y.id) {
                std::cmp::Ordering::Less => {
                    out.push(Change::Gone(x));
                    a.next();
                }
                std::cmp::Ordering::Greater => {
                    out.push(Change::Now(y));
                    b.next();
                }
                std::cmp::Ordering::Equal => {
                    if differs(x, y) {
                        out.push(Change::Now(y));
                    }
                    a.next();
                    b.next();
                }
            },
            (Some(x), None) => {
                out.push(Change::Gone(x));
                a.next();
            }
            (None, Some(y)) => {
                out.push(Change::Now(y));
                b.next();
            }
            (None, None) => return out,
        }
    }
}

/// Where boards are published, and the last few kept.
pub struct BoardHub {
    latest: watch::Sender<Arc<Board>>,
    held: Mutex<VecDeque<Arc<Board>>>,
}

impl Default for BoardHub {
    fn default() -> Self {
        Self {
            latest: watch::Sender::new(Arc::default()),
            held: Mutex::default(),
        }
    }
}

impl BoardHub {
    /// Boards from now on; the task reads the fleet only while someone subscribes.
    pub fn subscribe(&self) -> watch::Receiver<Arc<Board>> {
        self.latest.subscribe()
    }

    /// The board of `seq`, if it is one of the last few.
    pub fn held(&self, seq: u64) -> Option<Arc<Board>> {
        let held = self.held.lock().unwrap_or_else(|e| e.into_inner());
        held.iter().find(|b| b.seq == seq).cloned()
    }

    fn publish(&self, board: Arc<Board>) {
        let mut held = self.held.lock().unwrap_or_else(|e| e.into_inner());
        if held.len() == HELD {
            held.pop_front();
        }
        held.push_back(board.clone());
        drop(held);
        self.latest.send_replace(board);
    }
}

/// Reads the board every [`TICK`] while anyone subscribes; the alarm part of the summary is
/// read from the store again after every committed alarm event.
pub async fn run(
    fleet: Arc<Fleet>,
    store: Store,
    hub: Hub,
    boards: Arc<BoardHub>,
    cancel: CancellationToken,
) {
    let mut events = hub.subscribe();
    let mut tick = tokio::time::interval(TICK);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut alarms = AlarmOverview::default();
    let mut alarms_stale = true;
    loop {
        tokio::select! {
            _ = cancel.cancelled() => break,
            e = events.recv() => match e {
                Ok(_) | Err(broadcast::error::RecvError::Lagged(_)) => alarms_stale = true,
                Err(broadcast::error::RecvError::Closed) => break,
            },
            _ = tick.tick() => {
                if boards.latest.receiver_count() == 0 {
                    continue;
                }
                if alarms_stale {
                    match store.alarm_overview("").await {
                        Ok(o) => {
                            alarms = o;
                            alarms_stale = false;
                        }
                        Err(e) => tracing::warn!("the fleet summary's alarms: {e}"),
                    }
                }
                let prev = boards.latest.borrow().clone();
                let board = Board::read(&fleet, &prev, &alarms);
                boards.publish(Arc::new(board));
            }
        }
    }
    // Dropping the boards drops nothing but ids; this ends every client's wait.
    boards
        .held
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .clear();
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry(id: &str, state: VehicleState, x: f64) -> BoardEntry {
        BoardEntry {
            id: Arc::from(id),
            state,
            isolated_actuator: None,
            position: Some([x, 0.0, 0.0]),
        }
    }

    fn board(seq: u64, entries: Vec<BoardEntry>) -> Board {
        Board {
            seq,
            entries,
            summary: Arc::default(),
        }
    }

    #[test]
    fn diff_finds_changes_additions_and_removals_in_id_order() {
        use VehicleState::*;
        let old = board(
            1,
            vec![
                entry("a", Healthy, 0.0),
                entry("b", Healthy, 0.0),
                entry("d", Healthy, 0.0),
            ],
        );
        let new = board(
            2,
            vec![
                entry("a", Healthy, 1.0),
                entry("c", Initializing, 0.0),
                entry("d", Fault, 0.0),
            ],
        );
        let by_state = diff(&old, &new, |x, y| x.state != y.state);
        let names: Vec<String> = by_state
            .iter()
            .map(|c| match c {
                Change::Now(e) => format!("+{}:{}", e.id, e.state.as_str()),
                Change::Gone(e) => format!("-{}", e.id),
            })
            .collect();
        assert_eq!(names, ["-b", "+c:initializing", "+d:fault"]);
        let moved = diff(&old, &new, |x, y| x.position != y.position);
        assert_eq!(moved.len(), 3, "a moved, b gone, c new");
        assert!(diff(&new, &new, |x, y| x != y).is_empty());
        // From the empty board every vehicle is new.
        assert_eq!(diff(&Board::default(), &new, |_, _| true).len(), 3);
    }

    #[test]
    fn summary_counts_every_state_once() {
        use VehicleState::*;
        let s = FleetSummary::new(
            [Fault, Healthy, Healthy, Stale, Initializing],
            AlarmOverview::default(),
        );
        assert_eq!(s.vehicles, 5);
        assert_eq!(
            s.states,
            StateCounts {
                fault: 1,
                healthy: 2,
                stale: 1,
                initializing: 1,
                ..StateCounts::default()
            }
        );
    }

    #[test]
    fn the_hub_keeps_the_last_boards_only() {
        let hub = BoardHub::default();
        for seq in 1..=HELD as u64 + 5 {
            hub.publish(Arc::new(board(seq, Vec::new())));
        }
        assert!(hub.held(5).is_none());
        assert_eq!(hub.held(6).map(|b| b.seq), Some(6));
        assert_eq!(hub.subscribe().borrow().seq, HELD as u64 + 5);
    }
}
