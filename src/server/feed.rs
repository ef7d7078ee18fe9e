//! Every committed alarm event, in seq order, without a gap: the live hub, and the store
//! whenever the hub has moved on without us (a reader that lags is re-synced from the event
//! log). What a notifier reads.

use super::alarm_log::Hub;
use super::store::Store;
use crate::alarm::Entry;
use std::collections::VecDeque;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::broadcast::{self, error::RecvError};

/// A reader of the event log from a seq on.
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
    /// Every event after `since`, or (`None`) every event committed from now on.
    pub async fn new(hub: &Hub, store: Store, since: Option<i64>) -> Self {
        // Subscribe before reading the store, so that nothing committed in between is missed.
        let rx = hub.subscribe();
        let (last, replaying) = match since {
            Some(s) => (s, true),
            None => (store.last_seq().await.unwrap_or(0), true),
        };
        Self {
            rx,
            store,
            last,
            backlog: VecDeque::new(),
            replaying,
        }
    }

    /// The next event; `None` once the hub has closed (shutdown).
    pub async fn next(&mut self) -> Option<Entry> {
        loop {
            if let Some(e) = self.backlog.pop_front() {
                self.last = e.seq;
                return Some(e);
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
                    return Some((*e).clone());
                }
                Err(RecvError::Lagged(_)) => self.replaying = true,
                Err(RecvError::Closed) => return None,
            }
        }
    }
}
