//! SQLite storage: vehicles (configuration and hashed device tokens) and alarms with their
//! event log. WAL journal, `synchronous = NORMAL` (durable at every checkpoint, and each commit
//! survives a process crash), migrations from migrations/ applied at open. Queries are built at
//! run time, so a fresh clone builds without DATABASE_URL.

use serde::{Deserialize, Serialize};
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous};
use sqlx::{QueryBuilder, Row, Sqlite, SqlitePool, Transaction};
use std::path::Path;
use std::str::FromStr;
use std::time::Duration;

#[derive(Debug, Clone)]
pub struct Store {
    pool: SqlitePool,
}

#[derive(Debug, Clone)]
pub struct VehicleRow {
    pub id: String,
    pub config: String,
    pub token_hash: String,
    pub created_at: String,
}

/// One alarm as stored and as served.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Alarm {
    pub id: i64,
    pub seq: i64,
    pub vehicle: String,
    pub kind: String,
    pub actuator: Option<u8>,
    pub status: String,
    pub raised_t: Option<f64>,
    pub raised_at: String,
    pub cleared_t: Option<f64>,
    pub cleared_at: Option<String>,
    pub acked_at: Option<String>,
    pub acked_by: Option<String>,
    pub comment: Option<String>,
    pub residuals: Option<[f64; 4]>,
    pub thresholds: Option<[f64; 4]>,
}

/// An alarm change for the writer to commit.
#[derive(Debug, Clone)]
pub enum Change {
    Raise {
        vehicle: String,
        kind: String,
        actuator: Option<u8>,
        t: Option<f64>,
        residuals: Option<[f64; 4]>,
        thresholds: Option<[f64; 4]>,
    },
    Clear {
        vehicle: String,
        kind: String,
        actuator: Option<u8>,
        t: Option<f64>,
    },
    Ack {
        id: i64,
        by: String,
        comment: Option<String>,
    },
}

/// A committed change: the event name (`raised`, `updated`, `cleared`, `acked`) and the alarm
/// after it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Committed {
    pub seq: i64,
    pub event: String,
    pub alarm: Alarm,
}

/// Filters of `GET /alarms`.
#[derive(Debug, Clone, Default)]
pub struct AlarmQuery {
    pub vehicle: Option<String>,
    /// One of the four statuses, or `ACTIVE` / `CLEARED` for both of a kind.
    pub status: Option<String>,
    pub kind: Option<String>,
    /// Raised at or after this server time (RFC 3339).
    pub since: Option<String>,
    /// Only alarms with an id below this (the cursor).
    pub before_id: Option<i64>,
    pub limit: i64,
}

pub const STATUSES: [&str; 4] = ["ACTIVE_UNACK", "ACTIVE_ACK", "CLEARED_UNACK", "CLEARED_ACK"];

macro_rules! alarm_columns {
    () => {
        "id, seq, vehicle, kind, actuator, status, raised_t, raised_at, cleared_t, cleared_at, \
         acked_at, acked_by, comment, residuals, thresholds"
    };
}
const ALARM_BY_ID: &str = concat!("SELECT ", alarm_columns!(), " FROM alarms WHERE id = ?");

fn alarm_from_row(r: &sqlx::sqlite::SqliteRow) -> Result<Alarm, sqlx::Error> {
    let four = |col: &str| -> Result<Option<[f64; 4]>, sqlx::Error> {
        let text: Option<String> = r.try_get(col)?;
        Ok(text.and_then(|t| serde_json::from_str(&t).ok()))
    };
    Ok(Alarm {
        id: r.try_get("id")?,
        seq: r.try_get("seq")?,
        vehicle: r.try_get("vehicle")?,
        kind: r.try_get("kind")?,
        actuator: r.try_get::<Option<i64>, _>("actuator")?.map(|a| a as u8),
        status: r.try_get("status")?,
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

fn json4(v: Option<[f64; 4]>) -> Option<String> {
    v.map(|a| serde_json::to_string(&a).unwrap_or_default())
}

impl Store {
    pub async fn open(path: &Path) -> Result<Self, sqlx::Error> {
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

    pub async fn close(&self) {
        self.pool.close().await;
    }

    pub async fn vehicles(&self) -> Result<Vec<VehicleRow>, sqlx::Error> {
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

    pub async fn insert_vehicle(&self, v: &VehicleRow) -> Result<(), sqlx::Error> {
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

    pub async fn update_vehicle(
        &self,
        id: &str,
        config: &str,
        at: &str,
    ) -> Result<bool, sqlx::Error> {
        let r = sqlx::query("UPDATE vehicles SET config = ?, updated_at = ? WHERE id = ?")
            .bind(config)
            .bind(at)
            .bind(id)
            .execute(&self.pool)
            .await?;
        Ok(r.rows_affected() > 0)
    }

    pub async fn delete_vehicle(&self, id: &str) -> Result<bool, sqlx::Error> {
        let r = sqlx::query("DELETE FROM vehicles WHERE id = ?")
            .bind(id)
            .execute(&self.pool)
            .await?;
        Ok(r.rows_affected() > 0)
    }

    /// The last committed alarm event's seq (0 when there is none).
    pub async fn last_seq(&self) -> Result<i64, sqlx::Error> {
        let r = sqlx::query("SELECT COALESCE(MAX(seq), 0) AS s FROM alarm_events")
            .fetch_one(&self.pool)
            .await?;
        r.try_get("s")
    }

    /// Commits a batch of changes in one transaction, numbering the resulting events from
    /// `next_seq`. Changes that change nothing (clearing an alarm that is not active,
    /// acknowledging an unknown id) give `None` in their place.
    pub async fn commit(
        &self,
        changes: &[Change],
        mut next_seq: i64,
        now: &str,
    ) -> Result<Vec<Option<Committed>>, sqlx::Error> {
        // IMMEDIATE: take the write lock up front. A deferred transaction that reads and then
        // writes fails at once with SQLITE_BUSY when another connection wrote in between.
        let mut tx = self.pool.begin_with("BEGIN IMMEDIATE").await?;
        let mut out = Vec::with_capacity(changes.len());
        for c in changes {
            let done = apply(&mut tx, c, next_seq, now).await?;
            if done.is_some() {
                next_seq += 1;
            }
            out.push(done);
        }
        tx.commit().await?;
        Ok(out)
    }

    pub async fn alarm(&self, id: i64) -> Result<Option<Alarm>, sqlx::Error> {
        let row = sqlx::query(ALARM_BY_ID)
            .bind(id)
            .fetch_optional(&self.pool)
            .await?;
        row.as_ref().map(alarm_from_row).transpose()
    }

    pub async fn alarms(&self, q: &AlarmQuery) -> Result<Vec<Alarm>, sqlx::Error> {
        let mut b: QueryBuilder<Sqlite> = QueryBuilder::new(concat!(
            "SELECT ",
            alarm_columns!(),
            " FROM alarms WHERE 1 = 1"
        ));
        if let Some(v) = &q.vehicle {
            b.push(" AND vehicle = ").push_bind(v.clone());
        }
        match q.status.as_deref() {
            Some("ACTIVE") => {
                b.push(" AND active = 1");
            }
            Some("CLEARED") => {
                b.push(" AND active = 0");
            }
            Some(s) => {
                b.push(" AND status = ").push_bind(s.to_string());
            }
            None => {}
        }
        if let Some(k) = &q.kind {
            b.push(" AND kind = ").push_bind(k.clone());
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
    pub async fn events_since(&self, seq: i64, limit: i64) -> Result<Vec<Committed>, sqlx::Error> {
        let rows = sqlx::query(
            "SELECT seq, event, alarm FROM alarm_events WHERE seq > ? ORDER BY seq LIMIT ?",
        )
        .bind(seq)
        .bind(limit)
        .fetch_all(&self.pool)
        .await?;
        rows.iter()
            .map(|r| {
                let text: String = r.try_get("alarm")?;
                let alarm = serde_json::from_str::<Alarm>(&text)
                    .map_err(|e| sqlx::Error::Decode(Box::new(e)))?;
                Ok(Committed {
                    seq: r.try_get("seq")?,
                    event: r.try_get("event")?,
                    alarm,
                })
            })
            .collect()
    }
}

async fn active_id(
    tx: &mut Transaction<'_, Sqlite>,
    vehicle: &str,
    kind: &str,
    actuator: Option<u8>,
) -> Result<Option<(i64, bool)>, sqlx::Error> {
    let row = sqlx::query(
        "SELECT id, acked_at IS NOT NULL AS acked FROM alarms \
         WHERE active = 1 AND vehicle = ? AND kind = ? AND COALESCE(actuator, 0) = ?",
    )
    .bind(vehicle)
    .bind(kind)
    .bind(i64::from(actuator.unwrap_or(0)))
    .fetch_optional(&mut **tx)
    .await?;
    row.map(|r| Ok((r.try_get("id")?, r.try_get("acked")?)))
        .transpose()
}

async fn apply(
    tx: &mut Transaction<'_, Sqlite>,
    change: &Change,
    seq: i64,
    now: &str,
) -> Result<Option<Committed>, sqlx::Error> {
    let (id, event) = match change {
        Change::Raise {
            vehicle,
            kind,
            actuator,
            t,
            residuals,
            thresholds,
        } => match active_id(tx, vehicle, kind, *actuator).await? {
            // A repeat of an active alarm refreshes it instead of piling up duplicates.
            Some((id, _)) => {
                sqlx::query(
                    "UPDATE alarms SET seq = ?, residuals = ?, thresholds = ? WHERE id = ?",
                )
                .bind(seq)
                .bind(json4(*residuals))
                .bind(json4(*thresholds))
                .bind(id)
                .execute(&mut **tx)
                .await?;
                (id, "updated")
            }
            None => {
                let r = sqlx::query(
                    "INSERT INTO alarms (seq, vehicle, kind, actuator, status, active, raised_t, \
                     raised_at, residuals, thresholds) VALUES (?, ?, ?, ?, 'ACTIVE_UNACK', 1, ?, ?, ?, ?)",
                )
                .bind(seq)
                .bind(vehicle)
                .bind(kind)
                .bind(actuator.map(i64::from))
                .bind(t)
                .bind(now)
                .bind(json4(*residuals))
                .bind(json4(*thresholds))
                .execute(&mut **tx)
                .await?;
                (r.last_insert_rowid(), "raised")
            }
        },
        Change::Clear {
            vehicle,
            kind,
            actuator,
            t,
        } => {
            let Some((id, acked)) = active_id(tx, vehicle, kind, *actuator).await? else {
                return Ok(None);
            };
            let status = if acked {
                "CLEARED_ACK"
            } else {
                "CLEARED_UNACK"
            };
            sqlx::query(
                "UPDATE alarms SET seq = ?, active = 0, status = ?, cleared_t = ?, cleared_at = ? WHERE id = ?",
            )
            .bind(seq)
            .bind(status)
            .bind(t)
            .bind(now)
            .bind(id)
            .execute(&mut **tx)
            .await?;
            (id, "cleared")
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
                return Ok(None);
            }
            (*id, "acked")
        }
    };
    let row = sqlx::query(ALARM_BY_ID)
        .bind(id)
        .fetch_one(&mut **tx)
        .await?;
    let alarm = alarm_from_row(&row)?;
    let snapshot = serde_json::to_string(&alarm).map_err(|e| sqlx::Error::Encode(Box::new(e)))?;
    sqlx::query("INSERT INTO alarm_events (seq, alarm_id, event, alarm) VALUES (?, ?, ?, ?)")
        .bind(seq)
        .bind(id)
        .bind(event)
        .bind(snapshot)
        .execute(&mut **tx)
        .await?;
    Ok(Some(Committed {
        seq,
        event: event.to_string(),
        alarm,
    }))
}
