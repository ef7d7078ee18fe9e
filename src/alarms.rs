//! The alarm writer: one task that commits every alarm change to SQLite and only then
//! publishes it, with an increasing `seq`, on the broadcast hub the subscribers read.

use crate::detector::{AlarmEvent, Transition};
use crate::metrics::Metrics;
use crate::store::{Alarm, Change, Committed, Store};
use std::sync::Arc;
use std::sync::atomic::Ordering::Relaxed;
use tokio::sync::{broadcast, mpsc, oneshot};

/// What the writer is asked to do.
#[derive(Debug)]
pub enum Command {
    Change(Change),
    /// An operator acknowledgement; the reply is the alarm after it (None: unknown id).
    Ack {
        change: Change,
        reply: oneshot::Sender<Result<Option<Alarm>, String>>,
    },
}

pub type Hub = broadcast::Sender<Arc<Committed>>;

/// The change a detector event stands for.
pub fn change_for(vehicle: &str, e: &AlarmEvent) -> Change {
    let kind = e.kind.name().to_string();
    let actuator = e.kind.actuator();
    match e.transition {
        Transition::Raised => Change::Raise {
            vehicle: vehicle.to_string(),
            kind,
            actuator,
            t: Some(e.t),
            residuals: Some(e.residuals),
            thresholds: Some(e.thresholds),
        },
        Transition::Cleared => Change::Clear {
            vehicle: vehicle.to_string(),
            kind,
            actuator,
            t: Some(e.t),
        },
    }
}

/// Runs until every sender is gone and the queue is drained. Commands waiting in the queue are
/// committed together in one transaction.
pub async fn writer(
    store: Store,
    mut rx: mpsc::Receiver<Command>,
    hub: Hub,
    metrics: Arc<Metrics>,
) {
    let mut next_seq = match store.last_seq().await {
        Ok(s) => s + 1,
        Err(e) => {
            tracing::error!("cannot read the alarm sequence: {e}");
            return;
        }
    };
    let mut batch = Vec::new();
    while let Some(first) = rx.recv().await {
        batch.push(first);
        while batch.len() < 256 {
            match rx.try_recv() {
                Ok(c) => batch.push(c),
                Err(_) => break,
            }
        }
        let changes: Vec<Change> = batch
            .iter()
            .map(|c| match c {
                Command::Change(ch) | Command::Ack { change: ch, .. } => ch.clone(),
            })
            .collect();
        let now = crate::clock::now_rfc3339();
        let mut result = store.commit(&changes, next_seq, &now).await;
        // A transient failure (the disk, a lock) must not lose alarms: retry with back-off.
        for attempt in 0..6 {
            let Err(e) = &result else { break };
            tracing::warn!("alarm commit failed (attempt {}): {e}", attempt + 1);
            tokio::time::sleep(std::time::Duration::from_millis(50 << attempt)).await;
            result = store.commit(&changes, next_seq, &now).await;
        }
        match result {
            Ok(done) => {
                for (cmd, committed) in batch.drain(..).zip(done) {
                    if let Some(c) = &committed {
                        next_seq = c.seq + 1;
                        match c.event.as_str() {
                            "raised" => metrics.alarms_raised.fetch_add(1, Relaxed),
                            "cleared" => metrics.alarms_cleared.fetch_add(1, Relaxed),
                            _ => 0,
                        };
                    }
                    if let Command::Ack { reply, .. } = cmd {
                        let _ = reply.send(Ok(committed.as_ref().map(|c| c.alarm.clone())));
                    }
                    if let Some(c) = committed {
                        // No subscriber is not an error.
                        let _ = hub.send(Arc::new(c));
                    }
                }
            }
            Err(e) => {
                tracing::error!("alarm commit failed: {e}");
                for cmd in batch.drain(..) {
                    if let Command::Ack { reply, .. } = cmd {
                        let _ = reply.send(Err(e.to_string()));
                    }
                }
            }
        }
    }
}
