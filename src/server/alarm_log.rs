//! The alarm log: one task that commits every alarm change to the store and only then
//! publishes it, with its seq, on the hub the subscribers read. The store numbers events in
//! commit order; being this server's only writer makes the hub's order the same. It awaits
//! the database and nothing else: publishing is a broadcast send, which never waits, and a
//! cluster relays the committed events from its own subscription.
//!
//! A transaction that fails (the database is locked or unreachable) is retried with back-off
//! until it commits: nothing a vehicle raised is dropped for a stall. A change that fails on
//! its own is rolled back alone (a savepoint each), logged, counted and answered, and the rest
//! of its batch commits.

use super::metrics::Metrics;
use super::store::{Change, Store, StoreError};
use crate::alarm::Entry;
use crate::alarm::EventKind;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::{broadcast, mpsc, oneshot};
use tokio_util::sync::CancellationToken;

/// The live feed of committed events.
pub type Hub = broadcast::Sender<Arc<Entry>>;

/// Where committed events go, without waiting for any reader.
#[derive(Debug, Clone)]
pub struct Outlets {
    /// This node's subscribers (alarm streams, notifications, the dashboard).
    pub hub: Hub,
    /// The events this node committed, for a cluster to relay to the other nodes.
    pub committed: Hub,
}

/// The alarm log's inbox: shared by every actor and the operator endpoints.
pub type Inbox = mpsc::Sender<Request>;

/// Changes committed together at most.
const BATCH: usize = 256;
/// Longest wait between two attempts at a failed transaction.
const MAX_BACKOFF: Duration = Duration::from_secs(2);
/// After shutdown begins, how long a failing database is retried before the queue is given up.
const SHUTDOWN_GRACE: Duration = Duration::from_secs(10);

/// Why a change was not committed.
#[derive(Debug, thiserror::Error)]
pub enum CommitError {
    /// The change itself failed (its batch committed without it).
    #[error("the change failed: {0}")]
    Change(#[source] StoreError),
    /// The database stayed unreachable through shutdown.
    #[error("the alarm log could not reach the database before shutting down")]
    Unavailable,
}

/// What to commit, and where to say what became of it.
#[derive(Debug)]
pub struct Request {
    /// The change.
    pub change: Change,
    /// Answered with the events the change caused once they are committed.
    pub reply: Option<oneshot::Sender<Result<Vec<Entry>, CommitError>>>,
}

impl Request {
    /// A change nobody waits for.
    pub fn change(change: Change) -> Self {
        Self {
            change,
            reply: None,
        }
    }

    /// A change and the receiver of its outcome.
    pub fn with_reply(
        change: Change,
    ) -> (Self, oneshot::Receiver<Result<Vec<Entry>, CommitError>>) {
        let (tx, rx) = oneshot::channel();
        (
            Self {
                change,
                reply: Some(tx),
            },
            rx,
        )
    }
}

/// Runs until every sender is gone and the queue is drained. Requests waiting in the queue are
/// committed together in one transaction.
pub async fn run(
    store: Store,
    mut rx: mpsc::Receiver<Request>,
    out: Outlets,
    metrics: Arc<Metrics>,
    cancel: CancellationToken,
) {
    let mut batch = Vec::with_capacity(BATCH);
    while rx.recv_many(&mut batch, BATCH).await > 0 {
        let changes: Vec<Change> = batch.iter().map(|r| r.change.clone()).collect();
        let now = super::clock::now_rfc3339();
        match commit_with_retry(&store, &changes, &now, &cancel).await {
            Some(results) => {
                for (req, result) in batch.drain(..).zip(results) {
                    let result = match result {
                        Ok(entries) => {
                            for e in &entries {
                                match e.event {
                                    EventKind::Raised => metrics.alarms_raised.inc(),
                                    EventKind::Cleared => metrics.alarms_cleared.inc(),
                                    EventKind::Updated
                                    | EventKind::Acked
                                    | EventKind::Noted
                                    | EventKind::Assigned => 0,
                                };
                                // No subscriber is not an error.
                                let e = Arc::new(e.clone());
                                let _ = out.committed.send(e.clone());
                                let _ = out.hub.send(e);
                            }
                            Ok(entries)
                        }
                        Err(e) => {
                            tracing::error!("alarm change {:?} failed: {e}", req.change);
                            metrics.alarm_changes_failed.inc();
                            Err(CommitError::Change(e))
                        }
                    };
                    if let Some(reply) = req.reply {
                        let _ = reply.send(result);
                    }
                }
            }
            None => {
                tracing::error!(
                    "alarm log: the database stayed unreachable during shutdown; {} change(s) not committed",
                    batch.len()
                );
                metrics.alarm_changes_failed.inc_by(batch.len() as u64);
                for req in batch.drain(..) {
                    if let Some(reply) = req.reply {
                        let _ = reply.send(Err(CommitError::Unavailable));
                    }
                }
            }
        }
    }
}

/// Commits the batch, retrying a failed transaction with back-off. `None`: it still failed
/// `SHUTDOWN_GRACE` after shutdown began.
async fn commit_with_retry(
    store: &Store,
    changes: &[Change],
    now: &str,
    cancel: &CancellationToken,
) -> Option<Vec<Result<Vec<Entry>, StoreError>>> {
    let mut backoff = Duration::from_millis(50);
    let mut attempt = 0u32;
    let mut deadline = None;
    loop {
        match store.commit(changes, now).await {
            Ok(results) => return Some(results),
            Err(e) => {
                attempt += 1;
                tracing::warn!("alarm commit failed (attempt {attempt}), retrying: {e}");
            }
        }
        if cancel.is_cancelled() {
            let d = *deadline.get_or_insert_with(|| tokio::time::Instant::now() + SHUTDOWN_GRACE);
            if tokio::time::Instant::now() >= d {
                return None;
            }
        }
        tokio::time::sleep(backoff).await;
        backoff = (backoff * 2).min(MAX_BACKOFF);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::alarm::AlarmKind;
    use crate::on_both_backends;
    use crate::server::store::Database;
    use crate::server::store::scratch::{WriteLock, execute};
    use crate::server::store::tests::raise;

    struct Log {
        tx: Inbox,
        hub: broadcast::Receiver<Arc<Entry>>,
        metrics: Arc<Metrics>,
        task: tokio::task::JoinHandle<()>,
    }

    fn start(store: &Store) -> Log {
        let (hub, sub) = broadcast::channel(64);
        let (committed, _) = broadcast::channel(64);
        start_with(store, Outlets { hub, committed }, sub)
    }

    fn start_with(store: &Store, out: Outlets, sub: broadcast::Receiver<Arc<Entry>>) -> Log {
        let (tx, rx) = mpsc::channel(16);
        let metrics = Arc::new(Metrics::default());
        let task = tokio::spawn(run(
            store.clone(),
            rx,
            out,
            metrics.clone(),
            CancellationToken::new(),
        ));
        Log {
            tx,
            hub: sub,
            metrics,
            task,
        }
    }

    on_both_backends!(
        publishes_what_it_committed_in_seq_order_and_answers_failures,
        a_locked_database_delays_changes_and_loses_none,
        a_relay_that_never_completes_does_not_delay_a_commit,
    );

    /// The cluster's relay (here: a reader that takes one event and then awaits forever, and
    /// one that never reads) cannot hold the writer back: three times the channels' capacity
    /// of changes, each answered once committed.
    async fn a_relay_that_never_completes_does_not_delay_a_commit(db: Database) {
        let store = Store::open(&db, 4).await.unwrap();
        let (hub, sub) = broadcast::channel(8);
        let (committed, mut stuck) = broadcast::channel(8);
        let _never_read = committed.subscribe();
        let relay = tokio::spawn(async move {
            let _first = stuck.recv().await;
            std::future::pending::<()>().await;
        });
        let log = start_with(&store, Outlets { hub, committed }, sub);
        let mut answers = Vec::new();
        for k in 0..24 {
            let (req, done) = Request::with_reply(raise(&format!("v{k}"), AlarmKind::Stale));
            log.tx.send(req).await.unwrap();
            answers.push(done);
        }
        for (k, done) in answers.into_iter().enumerate() {
            let entries = tokio::time::timeout(Duration::from_secs(20), done)
                .await
                .expect("a commit waited on the relay")
                .unwrap()
                .unwrap();
            assert_eq!(entries[0].alarm.vehicle, format!("v{k}"));
        }
        assert_eq!(store.events_since(0, 100).await.unwrap().len(), 24);
        assert!(!relay.is_finished(), "the relay is still stuck");
        relay.abort();
        drop(log.tx);
        log.task.await.unwrap();
    }

    async fn publishes_what_it_committed_in_seq_order_and_answers_failures(db: Database) {
        let store = Store::open(&db, 4).await.unwrap();
        let refuse = match db {
            Database::Sqlite(_) => {
                "CREATE TRIGGER refuse BEFORE INSERT ON alarms WHEN NEW.vehicle = 'bad' \
                 BEGIN SELECT RAISE(ABORT, 'refused'); END"
            }
            Database::Postgres(_) => {
                "CREATE FUNCTION refuse() RETURNS trigger LANGUAGE plpgsql AS $$ \
                 BEGIN IF NEW.vehicle = 'bad' THEN RAISE EXCEPTION 'refused'; END IF; \
                 RETURN NEW; END $$; \
                 CREATE TRIGGER refuse BEFORE INSERT ON alarms FOR EACH ROW EXECUTE FUNCTION refuse();"
            }
        };
        execute(&db, refuse).await.unwrap();
        let mut log = start(&store);
        let (bad, bad_done) = Request::with_reply(raise("bad", AlarmKind::Unisolated));
        log.tx
            .send(Request::change(raise("ugv1", AlarmKind::Actuator(1))))
            .await
            .unwrap();
        log.tx.send(bad).await.unwrap();
        log.tx
            .send(Request::change(raise("ugv2", AlarmKind::Actuator(2))))
            .await
            .unwrap();
        assert!(matches!(
            bad_done.await.unwrap(),
            Err(CommitError::Change(_))
        ));
        let a = log.hub.recv().await.unwrap();
        let b = log.hub.recv().await.unwrap();
        assert_eq!((a.seq, a.alarm.vehicle.as_str()), (1, "ugv1"));
        assert_eq!((b.seq, b.alarm.vehicle.as_str()), (2, "ugv2"));
        assert_eq!(log.metrics.alarm_changes_failed.get(), 1);
        assert_eq!(log.metrics.alarms_raised.get(), 2);
        // Every entry published was committed first.
        assert_eq!(store.events_since(0, 10).await.unwrap().len(), 2);
        drop(log.tx);
        log.task.await.unwrap();
    }

    async fn a_locked_database_delays_changes_and_loses_none(db: Database) {
        let store = Store::open(&db, 4).await.unwrap();
        let mut log = start(&store);
        let lock = WriteLock::take(&db).await.unwrap();
        // Fewer than the inbox holds: the log takes the first and stalls on the lock.
        for k in 0..12 {
            log.tx
                .send(Request::change(raise(&format!("v{k}"), AlarmKind::Stale)))
                .await
                .unwrap();
        }
        tokio::time::sleep(Duration::from_millis(600)).await;
        assert!(
            log.hub.try_recv().is_err(),
            "nothing is published before it commits"
        );
        lock.release().await.unwrap();
        for k in 0..12 {
            let e = log.hub.recv().await.unwrap();
            assert_eq!((e.seq, e.alarm.vehicle.clone()), (k + 1, format!("v{k}")));
        }
        drop(log.tx);
        log.task.await.unwrap();
    }
}
