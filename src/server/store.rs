//! SQLite storage: vehicles (configuration and hashed device tokens) and alarms with their
//! event log. WAL journal, `synchronous = NORMAL` (durable at every checkpoint, and each commit
//! survives a process crash), migrations from migrations/ applied at open. Queries are built at
//! run time, so a fresh clone builds without DATABASE_URL.

use crate::alarm::{
    Alarm, AlarmKind, AlarmStatus, Entry, EventKind, InvalidKind, KindName, StatusFilter,
};
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous};
use sqlx::{QueryBuilder, Row, Sqlite, SqlitePool, Transaction};
use std::path::Path;
use std::str::FromStr;
use std::time::Duration;

/// Why the store could not do what it was asked.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// The database answered with an error, or could not be reached.
    #[error("database: {0}")]
    Database(#[from] sqlx::Error),
    /// A migration failed.
    #[error("migration: {0}")]
    Migrate(#[from] sqlx::migrate::MigrateError),
    /// A row that does not decode (written by another program, or corrupted).
    #[error("row {table}/{id}: {reason}")]
    Corrupt {
        /// The table.
        table: &'static str,
        /// The row's key.
        id: String,
        /// What does not decode.
        reason: String,
    },
}

impl From<InvalidKind> for StoreError {
    fn from(e: InvalidKind) -> Self {
        StoreError::Corrupt {
            table: "alarms",
            id: String::new(),
            reason: e.to_string(),
        }
    }
}

/// The alarm history and the registered vehicles.
#[derive(Debug, Clone)]
pub struct Store {
    pool: SqlitePool,
}

/// A registered vehicle as stored.
#[derive(Debug, Clone)]
pub struct VehicleRow {
    /// Its id.
    pub id: String,
    /// The registration body, as JSON text.
    pub config: String,
    /// SHA-256 of the device token, hex.
    pub token_hash: String,
    /// Server time of the first registration.
    pub created_at: String,
}

/// An alarm change for the alarm log to commit.
#[derive(Debug, Clone, PartialEq)]
pub enum Change {
    /// Raise an alarm, or refresh it if it is active.
    Raise {
        /// The vehicle's id.
        vehicle: String,
        /// What it is about.
        kind: AlarmKind,
        /// Vehicle time of the raise.
        t: Option<f64>,
        /// The residuals at the raise.
        residuals: Option<[f64; 4]>,
        /// The thresholds at the raise.
        thresholds: Option<[f64; 4]>,
    },
    /// Clear the active alarm of a kind, if there is one.
    Clear {
        /// The vehicle's id.
        vehicle: String,
        /// What it is about.
        kind: AlarmKind,
        /// Vehicle time of the clear.
        t: Option<f64>,
    },
    /// Clear every active alarm of a vehicle (it was deleted; there is no vehicle time).
    ClearAll {
        /// The vehicle's id.
        vehicle: String,
    },
    /// An operator's acknowledgement.
    Ack {
        /// The alarm's id.
        id: i64,
        /// Who.
        by: String,
        /// Why, or what was done.
        comment: Option<String>,
    },
}

/// Filters of `GET /alarms`.
#[derive(Debug, Clone, Default)]
pub struct AlarmQuery {
    /// One vehicle.
    pub vehicle: Option<String>,
    /// One status, or every active or every cleared alarm.
    pub status: Option<StatusFilter>,
    /// One kind (every actuator of `actuator_fault`).
    pub kind: Option<KindName>,
    /// Raised at or after this server time (RFC 3339).
    pub since: Option<String>,
    /// Only alarms with an id below this (the cursor).
    pub before_id: Option<i64>,
    /// At most this many, newest first.
    pub limit: i64,
}

macro_rules! alarm_columns {
    () => {
        "id, seq, vehicle, kind, actuator, status, raised_t, raised_at, cleared_t, cleared_at, \
         acked_at, acked_by, comment, residuals, thresholds"
    };
}
const ALARM_BY_ID: &str = concat!("SELECT ", alarm_columns!(), " FROM alarms WHERE id = ?");

fn alarm_from_row(r: &sqlx::sqlite::SqliteRow) -> Result<Alarm, StoreError> {
    let id: i64 = r.try_get("id")?;
    let corrupt = |reason: String| StoreError::Corrupt {
        table: "alarms",
        id: id.to_string(),
        reason,
    };
    // A non-finite residual is stored as null and read back as no residuals.
    let four = |col: &str| -> Result<Option<[f64; 4]>, StoreError> {
        let text: Option<String> = r.try_get(col)?;
        Ok(text.and_then(|t| serde_json::from_str(&t).ok()))
    };
    let kind_name: String = r.try_get("kind")?;
    let kind_name = KindName::from_str(&kind_name).map_err(|e| corrupt(e.to_string()))?;
    let kind = AlarmKind::from_parts(kind_name, r.try_get("actuator")?)
        .map_err(|e| corrupt(e.to_string()))?;
    let status: String = r.try_get("status")?;
    Ok(Alarm {
        id,
        seq: r.try_get("seq")?,
        vehicle: r.try_get("vehicle")?,
        kind,
        status: AlarmStatus::from_str(&status).map_err(|e| corrupt(e.to_string()))?,
        raised_t: r.try_get("raised_t")?,
        raised_at: r.try_get("raised_at")?,
        cleared_t: r.try_get("cleared_t")?,
        cleared_at: r.try_get("cleared_at")?,
        acked_at: r.try_get("acked_at")?,
        acked_by: r.try_get("acked_by")?,
        comment: r.try_get("comment")?,
        residuals: four("residuals")?,
        thresholds: four("thresholds")?,
    })
}

/// JSON text of four numbers (a non-finite one is written as null).
fn json4(v: Option<[f64; 4]>) -> Option<String> {
    v.and_then(|a| serde_json::to_string(&a).ok())
}

impl Store {
    /// Opens (creating if missing) the database file and applies the migrations.
    pub async fn open(path: &Path) -> Result<Self, StoreError> {
        let opts = SqliteConnectOptions::from_str(&format!("sqlite://{}", path.display()))?
            .create_if_missing(true)
            .journal_mode(SqliteJournalMode::Wal)
            .synchronous(SqliteSynchronous::Normal)
            .busy_timeout(Duration::from_secs(5))
            .foreign_keys(true);
        let pool = SqlitePoolOptions::new()
            .max_connections(4)
            .connect_with(opts)
            .await?;
        sqlx::migrate!("./migrations").run(&pool).await?;
        Ok(Self { pool })
    }

    /// Closes every connection.
    pub async fn close(&self) {
        self.pool.close().await;
    }

    /// Every registered vehicle, by id.
    pub async fn vehicles(&self) -> Result<Vec<VehicleRow>, StoreError> {
        let rows =
            sqlx::query("SELECT id, config, token_hash, created_at FROM vehicles ORDER BY id")
                .fetch_all(&self.pool)
                .await?;
        rows.iter()
            .map(|r| {
                Ok(VehicleRow {
                    id: r.try_get("id")?,
                    config: r.try_get("config")?,
                    token_hash: r.try_get("token_hash")?,
                    created_at: r.try_get("created_at")?,
                })
            })
            .collect()
    }

    /// Registers a vehicle.
    pub async fn insert_vehicle(&self, v: &VehicleRow) -> Result<(), StoreError> {
        sqlx::query(
            "INSERT INTO vehicles (id, config, token_hash, created_at, updated_at) VALUES (?, ?, ?, ?, ?)",
        )
        .bind(&v.id)
        .bind(&v.config)
        .bind(&v.token_hash)
        .bind(&v.created_at)
        .bind(&v.created_at)
        .execute(&self.pool)
        .await?;
        Ok(())
    }

    /// Replaces a vehicle's configuration; false when there is no such vehicle.
    pub async fn update_vehicle(
        &self,
        id: &str,
        config: &str,
        at: &str,
    ) -> Result<bool, StoreError> {
        let r = sqlx::query("UPDATE vehicles SET config = ?, updated_at = ? WHERE id = ?")
            .bind(config)
            .bind(at)
            .bind(id)
            .execute(&self.pool)
            .await?;
        Ok(r.rows_affected() > 0)
    }

    /// Forgets a vehicle (its alarm history stays); false when there is no such vehicle.
    pub async fn delete_vehicle(&self, id: &str) -> Result<bool, StoreError> {
        let r = sqlx::query("DELETE FROM vehicles WHERE id = ?")
            .bind(id)
            .execute(&self.pool)
            .await?;
        Ok(r.rows_affected() > 0)
    }

    /// The last committed alarm event's seq (0 when there is none).
    pub async fn last_seq(&self) -> Result<i64, StoreError> {
        let r = sqlx::query("SELECT COALESCE(MAX(seq), 0) AS s FROM alarm_events")
            .fetch_one(&self.pool)
            .await?;
        Ok(r.try_get("s")?)
    }

    /// Commits a batch of changes in one transaction, numbering the resulting events from
    /// `next_seq`. Each change runs under its own savepoint: one that fails is rolled back
    /// alone and reported in its place, and the others commit. A change that changes nothing
    /// (clearing an alarm that is not active, acknowledging an unknown id) gives no entry.
    /// `Err` means the transaction itself failed (the database is unreachable or locked):
    /// nothing was committed and the whole batch may be retried.
    pub async fn commit(
        &self,
        changes: &[Change],
        mut next_seq: i64,
        now: &str,
    ) -> Result<Vec<Result<Vec<Entry>, StoreError>>, StoreError> {
        // IMMEDIATE: take the write lock up front. A deferred transaction that reads and then
        // writes fails at once with SQLITE_BUSY when another connection wrote in between.
        let mut tx = self.pool.begin_with("BEGIN IMMEDIATE").await?;
        let mut out = Vec::with_capacity(changes.len());
        for c in changes {
            sqlx::query("SAVEPOINT change").execute(&mut *tx).await?;
            match apply(&mut tx, c, next_seq, now).await {
                Ok(entries) => {
                    sqlx::query("RELEASE change").execute(&mut *tx).await?;
                    next_seq += entries.len() as i64;
                    out.push(Ok(entries));
                }
                Err(e) => {
                    sqlx::query("ROLLBACK TO change; RELEASE change")
                        .execute(&mut *tx)
                        .await?;
                    out.push(Err(e));
                }
            }
        }
        tx.commit().await?;
        Ok(out)
    }

    /// One alarm by id.
    pub async fn alarm(&self, id: i64) -> Result<Option<Alarm>, StoreError> {
        let row = sqlx::query(ALARM_BY_ID)
            .bind(id)
            .fetch_optional(&self.pool)
            .await?;
        row.as_ref().map(alarm_from_row).transpose()
    }

    /// The history, newest first.
    pub async fn alarms(&self, q: &AlarmQuery) -> Result<Vec<Alarm>, StoreError> {
        let mut b: QueryBuilder<Sqlite> = QueryBuilder::new(concat!(
            "SELECT ",
            alarm_columns!(),
            " FROM alarms WHERE 1 = 1"
        ));
        if let Some(v) = &q.vehicle {
            b.push(" AND vehicle = ").push_bind(v.clone());
        }
        match q.status {
            Some(StatusFilter::Active) => {
                b.push(" AND active = 1");
            }
            Some(StatusFilter::Cleared) => {
                b.push(" AND active = 0");
            }
            Some(StatusFilter::Is(s)) => {
                b.push(" AND status = ").push_bind(s.as_str());
            }
            None => {}
        }
        if let Some(k) = q.kind {
            b.push(" AND kind = ").push_bind(k.as_str());
        }
        if let Some(s) = &q.since {
            b.push(" AND raised_at >= ").push_bind(s.clone());
        }
        if let Some(id) = q.before_id {
            b.push(" AND id < ").push_bind(id);
        }
        b.push(" ORDER BY id DESC LIMIT ").push_bind(q.limit);
        let rows = b.build().fetch_all(&self.pool).await?;
        rows.iter().map(alarm_from_row).collect()
    }

    /// Committed events after `seq`, oldest first.
    pub async fn events_since(&self, seq: i64, limit: i64) -> Result<Vec<Entry>, StoreError> {
        let rows = sqlx::query(
            "SELECT seq, event, alarm FROM alarm_events WHERE seq > ? ORDER BY seq LIMIT ?",
        )
        .bind(seq)
        .bind(limit)
        .fetch_all(&self.pool)
        .await?;
        rows.iter()
            .map(|r| {
                let seq: i64 = r.try_get("seq")?;
                let corrupt = |reason: String| StoreError::Corrupt {
                    table: "alarm_events",
                    id: seq.to_string(),
                    reason,
                };
                let text: String = r.try_get("alarm")?;
                let alarm =
                    serde_json::from_str::<Alarm>(&text).map_err(|e| corrupt(e.to_string()))?;
                let event: String = r.try_get("event")?;
                Ok(Entry {
                    seq,
                    event: event
                        .parse()
                        .map_err(|e: crate::alarm::UnknownName| corrupt(e.to_string()))?,
                    alarm,
                })
            })
            .collect()
    }
}

/// Active alarms of a vehicle, of one kind or of every kind: (id, kind, status).
async fn active(
    tx: &mut Transaction<'_, Sqlite>,
    vehicle: &str,
    kind: Option<AlarmKind>,
) -> Result<Vec<(i64, AlarmStatus)>, StoreError> {
    let mut b: QueryBuilder<Sqlite> =
        QueryBuilder::new("SELECT id, status FROM alarms WHERE active = 1 AND vehicle = ");
    b.push_bind(vehicle.to_string());
    if let Some(k) = kind {
        b.push(" AND kind = ").push_bind(k.name().as_str());
        b.push(" AND COALESCE(actuator, 0) = ")
            .push_bind(i64::from(k.actuator().unwrap_or(0)));
    }
    b.push(" ORDER BY id");
    let rows = b.build().fetch_all(&mut **tx).await?;
    rows.iter()
        .map(|r| {
            let status: String = r.try_get("status")?;
            Ok((
                r.try_get("id")?,
                AlarmStatus::from_str(&status).map_err(|e| StoreError::Corrupt {
                    table: "alarms",
                    id: String::new(),
                    reason: e.to_string(),
                })?,
            ))
        })
        .collect()
}

async fn clear(
    tx: &mut Transaction<'_, Sqlite>,
    id: i64,
    status: AlarmStatus,
    t: Option<f64>,
    seq: i64,
    now: &str,
) -> Result<(), StoreError> {
    sqlx::query(
        "UPDATE alarms SET seq = ?, active = 0, status = ?, cleared_t = ?, cleared_at = ? WHERE id = ?",
    )
    .bind(seq)
    .bind(status.cleared().as_str())
    .bind(t)
    .bind(now)
    .bind(id)
    .execute(&mut **tx)
    .await?;
    Ok(())
}

/// Applies one change; returns the events it caused, numbered from `seq`.
async fn apply(
    tx: &mut Transaction<'_, Sqlite>,
    change: &Change,
    seq: i64,
    now: &str,
) -> Result<Vec<Entry>, StoreError> {
    let touched: Vec<(i64, EventKind)> = match change {
        Change::Raise {
            vehicle,
            kind,
            t,
            residuals,
            thresholds,
        } => match active(tx, vehicle, Some(*kind)).await?.first() {
            // A repeat of an active alarm refreshes it instead of piling up duplicates.
            Some(&(id, _)) => {
                sqlx::query(
                    "UPDATE alarms SET seq = ?, residuals = ?, thresholds = ? WHERE id = ?",
                )
                .bind(seq)
                .bind(json4(*residuals))
                .bind(json4(*thresholds))
                .bind(id)
                .execute(&mut **tx)
                .await?;
                vec![(id, EventKind::Updated)]
            }
            None => {
                let r = sqlx::query(
                    "INSERT INTO alarms (seq, vehicle, kind, actuator, status, active, raised_t, \
                     raised_at, residuals, thresholds) VALUES (?, ?, ?, ?, ?, 1, ?, ?, ?, ?)",
                )
                .bind(seq)
                .bind(vehicle)
                .bind(kind.name().as_str())
                .bind(kind.actuator().map(i64::from))
                .bind(AlarmStatus::ActiveUnack.as_str())
                .bind(t)
                .bind(now)
                .bind(json4(*residuals))
                .bind(json4(*thresholds))
                .execute(&mut **tx)
                .await?;
                vec![(r.last_insert_rowid(), EventKind::Raised)]
            }
        },
        Change::Clear { vehicle, kind, t } => {
            let Some(&(id, status)) = active(tx, vehicle, Some(*kind)).await?.first() else {
                return Ok(Vec::new());
            };
            clear(tx, id, status, *t, seq, now).await?;
            vec![(id, EventKind::Cleared)]
        }
        Change::ClearAll { vehicle } => {
            let mut out = Vec::new();
            for (k, (id, status)) in active(tx, vehicle, None).await?.into_iter().enumerate() {
                clear(tx, id, status, None, seq + k as i64, now).await?;
                out.push((id, EventKind::Cleared));
            }
            out
        }
        Change::Ack { id, by, comment } => {
            let r = sqlx::query(
                "UPDATE alarms SET seq = ?, acked_at = COALESCE(acked_at, ?), acked_by = ?, \
                 comment = COALESCE(?, comment), \
                 status = CASE active WHEN 1 THEN 'ACTIVE_ACK' ELSE 'CLEARED_ACK' END WHERE id = ?",
            )
            .bind(seq)
            .bind(now)
            .bind(by)
            .bind(comment)
            .bind(id)
            .execute(&mut **tx)
            .await?;
            if r.rows_affected() == 0 {
                return Ok(Vec::new());
            }
            vec![(*id, EventKind::Acked)]
        }
    };
    let mut entries = Vec::with_capacity(touched.len());
    for (k, (id, event)) in touched.into_iter().enumerate() {
        let row = sqlx::query(ALARM_BY_ID)
            .bind(id)
            .fetch_one(&mut **tx)
            .await?;
        let alarm = alarm_from_row(&row)?;
        let seq = seq + k as i64;
        let snapshot = serde_json::to_string(&alarm).map_err(|e| StoreError::Corrupt {
            table: "alarm_events",
            id: seq.to_string(),
            reason: e.to_string(),
        })?;
        sqlx::query("INSERT INTO alarm_events (seq, alarm_id, event, alarm) VALUES (?, ?, ?, ?)")
            .bind(seq)
            .bind(id)
            .bind(event.as_str())
            .bind(snapshot)
            .execute(&mut **tx)
            .await?;
        entries.push(Entry { seq, event, alarm });
    }
    Ok(entries)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A fresh database file of its own for one test.
    pub(crate) fn temp_db(name: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("ugv-fdi-unit-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir.join("store.db")
    }

    pub(crate) fn raise(vehicle: &str, kind: AlarmKind) -> Change {
        Change::Raise {
            vehicle: vehicle.into(),
            kind,
            t: Some(1.5),
            residuals: Some([0.1, 0.2, 0.01, 0.3]),
            thresholds: Some([0.05; 4]),
        }
    }

    /// Commits one batch from the next free seq, expecting the transaction to succeed.
    async fn commit(store: &Store, changes: &[Change]) -> Vec<Result<Vec<Entry>, StoreError>> {
        let next = store.last_seq().await.unwrap() + 1;
        store
            .commit(changes, next, "2026-12-13T08:00:00.000Z")
            .await
            .unwrap()
    }

    fn events(r: &[Result<Vec<Entry>, StoreError>]) -> Vec<(i64, EventKind)> {
        r.iter()
            .flat_map(|e| e.as_ref().unwrap().iter().map(|e| (e.seq, e.event)))
            .collect()
    }

    #[tokio::test]
    async fn migrations_apply_once_and_reopen() {
        let path = temp_db("migrations");
        let s = Store::open(&path).await.unwrap();
        assert_eq!(s.last_seq().await.unwrap(), 0);
        assert!(s.vehicles().await.unwrap().is_empty());
        s.close().await;
        let s = Store::open(&path).await.unwrap();
        let n: i64 = sqlx::query("SELECT COUNT(*) AS n FROM _sqlx_migrations")
            .fetch_one(&s.pool)
            .await
            .unwrap()
            .get("n");
        assert_eq!(n, 1);
    }

    #[tokio::test]
    async fn one_active_alarm_per_vehicle_kind_and_actuator() {
        let s = Store::open(&temp_db("one-active")).await.unwrap();
        let a3 = AlarmKind::Actuator(3);
        let r = commit(
            &s,
            &[
                raise("ugv1", a3),
                raise("ugv1", a3),
                raise("ugv1", AlarmKind::Actuator(2)),
                raise("ugv2", a3),
            ],
        )
        .await;
        assert_eq!(
            events(&r),
            [
                (1, EventKind::Raised),
                (2, EventKind::Updated),
                (3, EventKind::Raised),
                (4, EventKind::Raised)
            ]
        );
        let active = s
            .alarms(&AlarmQuery {
                vehicle: Some("ugv1".into()),
                status: Some(StatusFilter::Active),
                limit: 10,
                ..AlarmQuery::default()
            })
            .await
            .unwrap();
        assert_eq!(active.len(), 2);
        // The index refuses a second active row even from outside the alarm log.
        let dup = sqlx::query(
            "INSERT INTO alarms (seq, vehicle, kind, actuator, status, active, raised_at) \
             VALUES (99, 'ugv1', 'actuator_fault', 3, 'ACTIVE_UNACK', 1, 'x')",
        )
        .execute(&s.pool)
        .await;
        assert!(dup.is_err());
        // Cleared, the kind may be raised again: a new alarm.
        let clear = Change::Clear {
            vehicle: "ugv1".into(),
            kind: a3,
            t: Some(9.0),
        };
        let r = commit(&s, &[clear.clone(), clear, raise("ugv1", a3)]).await;
        assert_eq!(
            events(&r),
            [(5, EventKind::Cleared), (6, EventKind::Raised)]
        );
        assert!(
            r[1].as_ref().unwrap().is_empty(),
            "clearing nothing is no event"
        );
    }

    #[tokio::test]
    async fn events_replay_by_seq_in_order() {
        let s = Store::open(&temp_db("replay")).await.unwrap();
        for k in 0..30 {
            commit(&s, &[raise(&format!("v{k}"), AlarmKind::Unisolated)]).await;
        }
        let all = s.events_since(0, 1000).await.unwrap();
        let seqs: Vec<i64> = all.iter().map(|e| e.seq).collect();
        assert_eq!(seqs, (1..=30).collect::<Vec<_>>());
        let page = s.events_since(10, 5).await.unwrap();
        let seqs: Vec<i64> = page.iter().map(|e| e.seq).collect();
        assert_eq!(seqs, [11, 12, 13, 14, 15]);
        assert_eq!(page[0].alarm.vehicle, "v10");
        assert_eq!(page[0].alarm.kind, AlarmKind::Unisolated);
    }

    #[tokio::test]
    async fn acks_change_the_status_and_keep_the_first_time() {
        let s = Store::open(&temp_db("acks")).await.unwrap();
        let r = commit(&s, &[raise("ugv1", AlarmKind::Actuator(1))]).await;
        let id = r[0].as_ref().unwrap()[0].alarm.id;
        let ack = |by: &str| Change::Ack {
            id,
            by: by.into(),
            comment: Some("checked".into()),
        };
        let r = commit(&s, &[ack("ana")]).await;
        let a = &r[0].as_ref().unwrap()[0].alarm;
        assert_eq!(a.status, AlarmStatus::ActiveAck);
        assert_eq!(a.acked_by.as_deref(), Some("ana"));
        let first = a.acked_at.clone();
        let r = commit(
            &s,
            &[
                Change::Clear {
                    vehicle: "ugv1".into(),
                    kind: AlarmKind::Actuator(1),
                    t: Some(3.0),
                },
                Change::Ack {
                    id: 999,
                    by: "ana".into(),
                    comment: None,
                },
            ],
        )
        .await;
        assert_eq!(
            r[0].as_ref().unwrap()[0].alarm.status,
            AlarmStatus::ClearedAck
        );
        assert!(
            r[1].as_ref().unwrap().is_empty(),
            "an unknown id is no event"
        );
        assert_eq!(s.alarm(id).await.unwrap().unwrap().acked_at, first);
    }

    #[tokio::test]
    async fn a_failing_change_does_not_drop_its_batch() {
        let s = Store::open(&temp_db("failing")).await.unwrap();
        sqlx::query(
            "CREATE TRIGGER refuse BEFORE INSERT ON alarms WHEN NEW.vehicle = 'bad' \
             BEGIN SELECT RAISE(ABORT, 'refused'); END",
        )
        .execute(&s.pool)
        .await
        .unwrap();
        let r = commit(
            &s,
            &[
                raise("ugv1", AlarmKind::Actuator(1)),
                raise("bad", AlarmKind::Actuator(1)),
                raise("ugv2", AlarmKind::Actuator(2)),
            ],
        )
        .await;
        assert!(r[1].is_err());
        let seqs: Vec<i64> = [&r[0], &r[2]]
            .iter()
            .map(|e| e.as_ref().unwrap()[0].seq)
            .collect();
        assert_eq!(seqs, [1, 2], "no gap where the failed change was");
        let logged = s.events_since(0, 10).await.unwrap();
        let who: Vec<&str> = logged.iter().map(|e| e.alarm.vehicle.as_str()).collect();
        assert_eq!(who, ["ugv1", "ugv2"]);
    }

    #[tokio::test]
    async fn clear_all_clears_every_active_alarm_of_a_vehicle() {
        let s = Store::open(&temp_db("clear-all")).await.unwrap();
        commit(
            &s,
            &[
                raise("ugv1", AlarmKind::Actuator(4)),
                raise("ugv1", AlarmKind::Stale),
                raise("ugv2", AlarmKind::Stale),
            ],
        )
        .await;
        let r = commit(
            &s,
            &[Change::ClearAll {
                vehicle: "ugv1".into(),
            }],
        )
        .await;
        assert_eq!(
            events(&r),
            [(4, EventKind::Cleared), (5, EventKind::Cleared)]
        );
        let active = s
            .alarms(&AlarmQuery {
                status: Some(StatusFilter::Active),
                limit: 10,
                ..AlarmQuery::default()
            })
            .await
            .unwrap();
        let who: Vec<&str> = active.iter().map(|a| a.vehicle.as_str()).collect();
        assert_eq!(who, ["ugv2"]);
    }
}
