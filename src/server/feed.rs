//! Every committed alarm event, in seq order, without a gap: the live hub, and the store
//! whenever the hub has moved on without us (a reader that lags is re-synced from the event
//! log). What the alarm stream's subscribers and the notifiers read.

use super::alarm_log::Hub;
use super::store::Store;
use crate::alarm::Entry;
use std::collections::VecDeque;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::broadcast::{self, error::RecvError};

/// What a feed hands out.
#[derive(Debug, Clone, PartialEq)]
pub enum Item {
    /// The next event.
    Event(Box<Entry>),
    /// The reader fell behind the hub by `missed` events; the events after `from_seq` follow
    /// from the store.
    Resync {
        /// Live events the hub skipped.
        missed: u64,
        /// The last seq handed out before.
        from_seq: i64,
    },
}

/// A reader of the event log from a seq on. [`Feed::next`] is cancel-safe: a `select!` may
/// drop it and call it again without losing an event.
pub struct Feed {
    rx: broadcast::Receiver<Arc<Entry>>,
    store: Store,
    /// The last seq handed out.
    last: i64,
    /// Events read from the store, not yet handed out.
    backlog: VecDeque<Entry>,
    /// The store must be read before the hub: we lagged, or started in the past.
    replaying: bool,
}

impl Feed {
    /// Every event after `since`, or (`None`) every event committed from now on. Also the
    /// last seq committed when it started.
    pub async fn new(hub: &Hub, store: Store, since: Option<i64>) -> (Self, i64) {
        // Subscribe before reading the store, so that nothing committed in between is missed.
        let rx = hub.subscribe();
        let current = store.last_seq().await.unwrap_or(0);
        let feed = Self {
            rx,
            store,
            last: since.unwrap_or(current),
            backlog: VecDeque::new(),
            replaying: true,
        };
        (feed, current)
    }

    /// The last seq handed out (at the start: the one the feed reads after).
    pub fn last(&self) -> i64 {
        self.last
    }

    /// The next event; `None` once the hub has closed (shutdown).
    pub async fn next_event(&mut self) -> Option<Entry> {
        loop {
            match self.next().await? {
                Item::Event(e) => return Some(*e),
                Item::Resync { .. } => {}
            }
        }
    }

    /// The next event, or word that the reader fell behind; `None` once the hub has closed.
    pub async fn next(&mut self) -> Option<Item> {
        loop {
            if let Some(e) = self.backlog.pop_front() {
                self.last = e.seq;
                return Some(Item::Event(Box::new(e)));
            }
            if self.replaying {
                match self.store.events_since(self.last, 500).await {
                    Ok(page) if page.is_empty() => self.replaying = false,
                    Ok(page) => self.backlog.extend(page),
                    Err(e) => {
                        tracing::warn!("alarm feed: reading the event log failed, retrying: {e}");
                        tokio::time::sleep(Duration::from_secs(1)).await;
                    }
                }
                continue;
            }
            match self.rx.recv().await {
                Ok(e) if e.seq <= self.last => {}
                Ok(e) if e.seq > self.last + 1 => {
                    // Something between is only in the store (it was committed before this
                    // feed caught up): read it from there, in order.
                    self.replaying = true;
                }
                Ok(e) => {
                    self.last = e.seq;
                    return Some(Item::Event(Box::new((*e).clone())));
                }
                Err(RecvError::Lagged(missed)) => {
                    self.replaying = true;
                    return Some(Item::Resync {
                        missed,
                        from_seq: self.last,
                    });
                }
                Err(RecvError::Closed) => return None,
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::alarm::AlarmKind;
    use crate::on_both_backends;
    use crate::server::store::Database;
    use crate::server::store::tests::raise;

    on_both_backends!(a_lagging_feed_is_told_and_misses_nothing,);

    async fn a_lagging_feed_is_told_and_misses_nothing(db: Database) {
        let store = Store::open(&db, 4).await.unwrap();
        // A hub of two: the third event published without a reader laps it.
        let (hub, _) = broadcast::channel(2);
        let (mut feed, current) = Feed::new(&hub, store.clone(), None).await;
        assert_eq!(current, 0);
        for j in 1..=4u8 {
            let changes = [raise(&format!("ugv{j}"), AlarmKind::Actuator(j))];
            let r = store
                .commit(&changes, "2026-12-14T04:00:00.000Z")
                .await
                .unwrap();
            for e in r.into_iter().flat_map(|r| r.unwrap()) {
                let _ = hub.send(Arc::new(e));
            }
        }
        drop(hub);
        let mut got = Vec::new();
        while let Some(item) = feed.next().await {
            got.push(match item {
                Item::Event(e) => format!("event {}", e.seq),
                Item::Resync { missed, from_seq } => format!("resync {missed} after {from_seq}"),
            });
        }
        // The store first (the feed starts by reading it), then word of the lap; the hub's
        // copies of what the store gave are not handed out twice.
        assert_eq!(
            got,
            [
                "event 1",
                "event 2",
                "event 3",
                "event 4",
                "resync 2 after 4"
            ]
        );
    }
}
