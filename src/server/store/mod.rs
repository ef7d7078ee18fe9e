//! Storage of vehicles (configuration and hashed device tokens) and alarms with their event
//! log, on SQLite (the embedded default) or PostgreSQL. One [`Store`] dispatches to two
//! instantiations of the same code ([`backend`]); the migrations of each backend are embedded
//! and applied at open. Queries are built at run time, so a fresh clone builds without
//! DATABASE_URL.
//!
//! SQLite: WAL journal, `synchronous = NORMAL` (each commit survives a process crash).
//! PostgreSQL: the server's durability (`synchronous_commit`); the seq counter row orders
//! committing writers, so several servers may share one database.

mod backend;
mod database;
mod migrations;
mod operators;
#[cfg(any(test, debug_assertions, feature = "testing"))]
pub mod scratch;

pub use database::{Backend, Database, InvalidDatabase};
pub use migrations::{MigrationState, MigrationStatus, planned_migrations};
pub use operators::AuditQuery;

use super::histogram::{ACQUIRE_BUCKETS_NS, Histogram};
use super::recorder::Trace;
use super::records::{AuditEntry, ServiceRow, SilenceRow, TokenRow};
use crate::alarm::{
    Alarm, AlarmKind, AlarmStatus, Entry, InvalidKind, KindName, Magnitude, StatusFilter,
};
use crate::detector::{Excitation, FrictionSource};
use sqlx::pool::PoolConnection;
use sqlx::postgres::{PgConnectOptions, PgPoolOptions};
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous};
use sqlx::{PgPool, SqlitePool};
use std::str::FromStr;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Connections in the pool unless `--db-pool` says otherwise.
pub const DEFAULT_POOL_SIZE: u32 = 8;
/// A query waits at most this long for a connection.
const ACQUIRE_TIMEOUT: Duration = Duration::from_secs(10);

/// Why the store could not do what it was asked.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// The database answered with an error, or could not be reached.
    #[error("database: {0}")]
    Database(#[from] sqlx::Error),
    /// A migration failed.
    #[error("migration: {0}")]
    Migrate(#[from] sqlx::migrate::MigrateError),
    /// The database's schema is not the one this build expects, and migrating was not allowed.
    #[error("{pending} migration(s) to apply: run `ugv-fdi migrate --db URL` to see them")]
    NotMigrated {
        /// How many.
        pending: usize,
    },
    /// A row whose key or name is taken.
    #[error("{0}")]
    Duplicate(String),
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

/// Active alarms of one kind (and actuator).
#[derive(Debug, Clone, PartialEq, serde::Serialize, utoipa::ToSchema)]
pub struct ActiveAlarms {
    /// The kind (`kind` and `actuator` on the wire).
    #[serde(flatten)]
    pub kind: AlarmKind,
    /// How many are active.
    pub count: u64,
}

/// What the alarm history says of the fleet now.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct AlarmOverview {
    /// The active alarms counted by kind and actuator, in kind order.
    pub active: Vec<ActiveAlarms>,
    /// The oldest alarm, active or cleared, that no operator has acknowledged.
    pub oldest_unacknowledged: Option<Alarm>,
}

/// A registered vehicle as stored (and, in a cluster, as the registry bucket carries it).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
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

/// A vehicle's detector as a single node saved it ([`crate::detector::Detector::snapshot`]).
#[derive(Debug, Clone, PartialEq)]
pub struct SavedDetector {
    /// The vehicle's id.
    pub vehicle: String,
    /// SHA-256 of the registration the detector was built for, hex.
    pub digest: String,
    /// When it was saved, ms since the Unix epoch.
    pub saved_at_ms: i64,
    /// Samples accepted since the vehicle was (re)registered.
    pub samples_processed: i64,
    /// Samples refused since the vehicle was (re)registered.
    pub samples_rejected: i64,
    /// The snapshot's bytes.
    pub state: Vec<u8>,
}

/// A vehicle's friction at one moment of its streaming, as the history keeps it.
#[derive(Debug, Clone, PartialEq, serde::Serialize, utoipa::ToSchema)]
pub struct FrictionPoint {
    /// The vehicle's id.
    #[serde(skip)]
    pub vehicle: String,
    /// Server time (RFC 3339 UTC; kept as ms since the Unix epoch).
    #[schema(value_type = String, format = DateTime)]
    pub at: AtText,
    /// The vehicle's time of its last sample, s.
    pub t: Option<f64>,
    /// The estimate β̂, if the detector has one.
    pub estimate: Option<f64>,
    /// Its standard error.
    pub std_error: Option<f64>,
    /// β̄, the friction the observers use.
    pub nominal: f64,
    /// Where β̄ comes from.
    pub source: FrictionSource,
    /// How much the motion so far tells about β.
    pub excitation: Excitation,
}

/// A server time kept as ms since the epoch and written as RFC 3339 text.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AtText(pub i64);

impl serde::Serialize for AtText {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&super::clock::format_unix_millis(self.0))
    }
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
        /// The fault's size at the raise, and the isolation's confidence.
        assessment: Assessment,
        /// The flight recorder's trace up to the raise, kept with a new alarm.
        trace: Option<Box<Trace>>,
    },
    /// The whole trace of an alarm raised at `trace.raised_t`, once the seconds after the
    /// raise have passed: replaces the partial one. No event.
    Trace {
        /// The vehicle's id.
        vehicle: String,
        /// What the alarm is about.
        kind: AlarmKind,
        /// The trace.
        trace: Box<Trace>,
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
    /// A new estimate of an active actuator alarm's fault size (an `updated` event).
    Resize {
        /// The vehicle's id.
        vehicle: String,
        /// What the alarm is about.
        kind: AlarmKind,
        /// The size.
        magnitude: Magnitude,
    },
    /// Clear every active alarm of a vehicle (it was deleted; there is no vehicle time).
    ClearAll {
        /// The vehicle's id.
        vehicle: String,
    },
    /// A change a vehicle's detector caused, at its place in the cluster's sample stream:
    /// committed only if nothing at or after that place was committed for the vehicle before
    /// (a new owner replays what the old one may already have committed).
    Sequenced {
        /// The vehicle's id.
        vehicle: String,
        /// Where it came from.
        origin: StreamPosition,
        /// The change (a raise or a clear).
        change: Box<Change>,
    },
    /// An operator's acknowledgement.
    Ack {
        /// The alarm's id.
        id: i64,
        /// Who.
        by: String,
        /// Why, or what was done.
        comment: Option<String>,
        /// The audit entry, written with the acknowledgement when it changes the alarm.
        audit: Option<Box<AuditEntry>>,
    },
    /// An operator's note on an alarm (a `noted` event).
    Note {
        /// The alarm's id.
        id: i64,
        /// Who.
        by: String,
        /// What.
        text: String,
        /// The audit entry, written with the note.
        audit: Option<Box<AuditEntry>>,
    },
    /// Who is on an alarm: someone, or (`None`) no one (an `assigned` event).
    Assign {
        /// The alarm's id.
        id: i64,
        /// Who assigns.
        by: String,
        /// The assignee.
        name: Option<String>,
        /// The audit entry, written with the assignment.
        audit: Option<Box<AuditEntry>>,
    },
}

/// What a raise knows of its fault besides the wheel: its size so far and the isolation's
/// confidence (actuator faults; none for the other kinds).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Assessment {
    /// The fault's size, if the data already tell.
    pub magnitude: Option<Magnitude>,
    /// How sure the isolation is, in [0, 1].
    pub confidence: Option<f64>,
}

/// A change's place in a vehicle's sample stream: the stream sequence of the message whose
/// samples caused it, and its index among that message's changes. Ordered by both.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub struct StreamPosition {
    /// The message's stream sequence.
    pub seq: u64,
    /// The change's index among the message's changes.
    pub index: u32,
}

/// Filters of `GET /alarms`.
#[derive(Debug, Clone, Default)]
pub struct AlarmQuery {
    /// One vehicle.
    pub vehicle: Option<String>,
    /// Only vehicles whose id starts with this (a token's scope).
    pub prefix: Option<String>,
    /// One status, or every active or every cleared alarm.
    pub status: Option<StatusFilter>,
    /// One kind (every actuator of `actuator_fault`).
    pub kind: Option<KindName>,
    /// Raised at or after this server time.
    pub since: Option<std::time::SystemTime>,
    /// Only alarms with an id below this (the cursor).
    pub before_id: Option<i64>,
    /// At most this many, newest first.
    pub limit: i64,
}

/// The connection pool's levels, as `/metrics` shows them.
#[derive(Debug, Clone, Copy)]
pub struct PoolStatus {
    /// `sqlite` or `postgres`.
    pub backend: Backend,
    /// Connections open.
    pub size: u64,
    /// Of which idle.
    pub idle: u64,
    /// The limit.
    pub max: u64,
}

macro_rules! alarm_columns {
    () => {
        "id, seq, vehicle, kind, actuator, status, raised_t, raised_at, cleared_t, cleared_at, \
         acked_at, acked_by, comment, residuals, thresholds, magnitude_torque, magnitude_std, \
         confidence, assignee"
    };
}
use alarm_columns;

/// Server times of a raise or a clear: (vehicle time, server time).
type Times<T> = (Option<f64>, T);

/// An alarm from its columns, as both backends read them.
#[allow(clippy::too_many_arguments)]
fn decode_alarm(
    id: i64,
    seq: i64,
    vehicle: String,
    kind: String,
    actuator: Option<i64>,
    status: String,
    (raised_t, raised_at): Times<String>,
    (cleared_t, cleared_at): Times<Option<String>>,
    (acked_at, acked_by, comment): (Option<String>, Option<String>, Option<String>),
    (residuals, thresholds): (Option<String>, Option<String>),
    (torque, std, confidence): (Option<f64>, Option<f64>, Option<f64>),
    assignee: Option<String>,
) -> Result<Alarm, StoreError> {
    let corrupt = |reason: String| StoreError::Corrupt {
        table: "alarms",
        id: id.to_string(),
        reason,
    };
    // A non-finite residual is stored as null and read back as no residuals.
    let four = |text: Option<String>| text.and_then(|t| serde_json::from_str(&t).ok());
    let kind_name = KindName::from_str(&kind).map_err(|e| corrupt(e.to_string()))?;
    let kind = AlarmKind::from_parts(kind_name, actuator).map_err(|e| corrupt(e.to_string()))?;
    Ok(Alarm {
        id,
        seq,
        vehicle,
        kind,
        status: AlarmStatus::from_str(&status).map_err(|e| corrupt(e.to_string()))?,
        raised_t,
        raised_at,
        cleared_t,
        cleared_at,
        acked_at,
        acked_by,
        comment,
        residuals: four(residuals),
        thresholds: four(thresholds),
        magnitude: torque
            .zip(std)
            .map(|(torque, std)| Magnitude { torque, std }),
        confidence,
        assignee,
        silenced_by: None,
    })
}

/// An event-log entry from its columns.
fn decode_entry(
    seq: i64,
    event: String,
    alarm: String,
    remark: Option<String>,
) -> Result<Entry, StoreError> {
    let corrupt = |reason: String| StoreError::Corrupt {
        table: "alarm_events",
        id: seq.to_string(),
        reason,
    };
    Ok(Entry {
        seq,
        event: event
            .parse()
            .map_err(|e: crate::alarm::UnknownName| corrupt(e.to_string()))?,
        alarm: serde_json::from_str(&alarm).map_err(|e| corrupt(e.to_string()))?,
        remark: remark
            .map(|r| serde_json::from_str(&r))
            .transpose()
            .map_err(|e| corrupt(e.to_string()))?,
    })
}

/// The wire name of a unit enum (its serde spelling), as a column stores it.
fn name_of<T: serde::Serialize>(v: &T) -> String {
    match serde_json::to_value(v) {
        Ok(serde_json::Value::String(s)) => s,
        _ => String::new(),
    }
}

/// A unit enum from the wire name a column stores.
fn named<T: serde::de::DeserializeOwned>(name: String) -> Result<T, String> {
    serde_json::from_value(serde_json::Value::String(name)).map_err(|e| e.to_string())
}

/// JSON text of four numbers (a non-finite one is written as null).
fn json4(v: Option<[f64; 4]>) -> Option<String> {
    v.and_then(|a| serde_json::to_string(&a).ok())
}

/// The alarm history and the registered vehicles.
#[derive(Debug, Clone)]
pub struct Store {
    pool: Pool,
    acquire_wait: Arc<Histogram>,
}

#[derive(Debug, Clone)]
enum Pool {
    Sqlite(SqlitePool),
    Postgres(PgPool),
}

/// Runs one backend operation on a connection from the pool, timing the wait for it.
macro_rules! on_backend {
    ($store:expr, $op:ident ( $($arg:expr),* )) => {
        on_backend!($store, backend::$op($($arg),*))
    };
    ($store:expr, $module:ident :: $op:ident ( $($arg:expr),* )) => {{
        let store = $store;
        match &store.pool {
            Pool::Sqlite(p) => {
                let mut c = store.acquire(p).await?;
                $module::sqlite::$op(&mut c, $($arg),*).await
            }
            Pool::Postgres(p) => {
                let mut c = store.acquire(p).await?;
                $module::postgres::$op(&mut c, $($arg),*).await
            }
        }
    }};
}

impl Store {
    /// Connects to the database (creating a missing SQLite file) without touching its schema.
    pub async fn connect(db: &Database, pool_size: u32) -> Result<Self, StoreError> {
        let pool_size = pool_size.max(1);
        let pool = match db {
            Database::Sqlite(path) => {
                let opts = SqliteConnectOptions::new()
                    .filename(path)
                    .create_if_missing(true)
                    .journal_mode(SqliteJournalMode::Wal)
                    .synchronous(SqliteSynchronous::Normal)
                    .busy_timeout(Duration::from_secs(5))
                    .foreign_keys(true);
                Pool::Sqlite(
                    SqlitePoolOptions::new()
                        .max_connections(pool_size)
                        .acquire_timeout(ACQUIRE_TIMEOUT)
                        .connect_with(opts)
                        .await?,
                )
            }
            Database::Postgres(url) => {
                let opts = PgConnectOptions::from_str(url)?.application_name("ugv-fdi");
                Pool::Postgres(
                    PgPoolOptions::new()
                        .max_connections(pool_size)
                        .acquire_timeout(ACQUIRE_TIMEOUT)
                        .connect_with(opts)
                        .await?,
                )
            }
        };
        Ok(Self {
            pool,
            acquire_wait: Arc::new(Histogram::new(&ACQUIRE_BUCKETS_NS)),
        })
    }

    /// Connects and applies every pending migration.
    pub async fn open(db: &Database, pool_size: u32) -> Result<Self, StoreError> {
        let store = Self::connect(db, pool_size).await?;
        store.migrate().await?;
        Ok(store)
    }

    /// Connects and refuses a database with migrations still to apply (an operator who
    /// migrates by hand, with `ugv-fdi migrate --apply`).
    pub async fn open_migrated(db: &Database, pool_size: u32) -> Result<Self, StoreError> {
        let store = Self::connect(db, pool_size).await?;
        let pending = store
            .migrations()
            .await?
            .iter()
            .filter(|m| m.state != MigrationState::Applied)
            .count();
        if pending > 0 {
            return Err(StoreError::NotMigrated { pending });
        }
        Ok(store)
    }

    /// Closes every connection.
    pub async fn close(&self) {
        match &self.pool {
            Pool::Sqlite(p) => p.close().await,
            Pool::Postgres(p) => p.close().await,
        }
    }

    async fn acquire<DB: sqlx::Database>(
        &self,
        pool: &sqlx::Pool<DB>,
    ) -> Result<PoolConnection<DB>, StoreError> {
        let start = Instant::now();
        let c = pool.acquire().await;
        let waited = u64::try_from(start.elapsed().as_nanos()).unwrap_or(u64::MAX);
        self.acquire_wait.observe_ns(waited);
        Ok(c?)
    }

    /// How long queries waited for a connection.
    pub fn acquire_wait(&self) -> Arc<Histogram> {
        self.acquire_wait.clone()
    }

    /// The pool's levels.
    pub fn pool_status(&self) -> PoolStatus {
        let (backend, size, idle, max) = match &self.pool {
            Pool::Sqlite(p) => (
                Backend::Sqlite,
                p.size(),
                p.num_idle(),
                p.options().get_max_connections(),
            ),
            Pool::Postgres(p) => (
                Backend::Postgres,
                p.size(),
                p.num_idle(),
                p.options().get_max_connections(),
            ),
        };
        PoolStatus {
            backend,
            size: u64::from(size),
            idle: idle as u64,
            max: u64::from(max),
        }
    }

    /// Whether the database answers a trivial query.
    pub async fn ping(&self) -> Result<(), StoreError> {
        on_backend!(self, ping())
    }

    /// Every registered vehicle, by id.
    pub async fn vehicles(&self) -> Result<Vec<VehicleRow>, StoreError> {
        on_backend!(self, vehicles())
    }

    /// Registers a vehicle, with the audit entry of the registration.
    pub async fn insert_vehicle(
        &self,
        v: &VehicleRow,
        audit: Option<&AuditEntry>,
    ) -> Result<(), StoreError> {
        on_backend!(self, insert_vehicle(v, audit))
    }

    /// Replaces a vehicle's configuration, with its audit entry; false when there is no such
    /// vehicle (and no entry is written).
    pub async fn update_vehicle(
        &self,
        id: &str,
        config: &str,
        at: &str,
        audit: Option<&AuditEntry>,
    ) -> Result<bool, StoreError> {
        on_backend!(self, update_vehicle(id, config, at, audit))
    }

    /// Saves each detector over its vehicle's last (one transaction); vehicles no longer
    /// registered are skipped.
    pub async fn save_detectors(&self, saved: &[SavedDetector]) -> Result<(), StoreError> {
        on_backend!(self, save_detectors(saved))
    }

    /// Every saved detector.
    pub async fn saved_detectors(&self) -> Result<Vec<SavedDetector>, StoreError> {
        on_backend!(self, saved_detectors())
    }

    /// Adds points to the friction history (a point already there is kept).
    pub async fn add_friction(&self, points: &[FrictionPoint]) -> Result<(), StoreError> {
        on_backend!(self, add_friction(points))
    }

    /// A vehicle's friction history from `since_ms` on (inclusive), oldest first, at most
    /// `limit` points.
    pub async fn friction(
        &self,
        vehicle: &str,
        since_ms: i64,
        limit: i64,
    ) -> Result<Vec<FrictionPoint>, StoreError> {
        on_backend!(self, friction(vehicle, since_ms, limit))
    }

    /// Deletes the friction history older than `before_ms`; how many points went.
    pub async fn expire_friction(&self, before_ms: i64) -> Result<u64, StoreError> {
        on_backend!(self, expire_friction(before_ms))
    }

    /// Forgets a vehicle (its alarm history stays), with the audit entry of the deletion;
    /// false when there is no such vehicle (and no entry is written).
    pub async fn delete_vehicle(
        &self,
        id: &str,
        audit: Option<&AuditEntry>,
    ) -> Result<bool, StoreError> {
        on_backend!(self, delete_vehicle(id, audit))
    }

    /// Writes one audit entry (a refusal: a change's own entry is written with it).
    pub async fn audit(&self, entry: &AuditEntry) -> Result<(), StoreError> {
        on_backend!(self, operators::audit(entry))
    }

    /// A page of the audit trail, newest first.
    pub async fn audit_page(&self, q: &AuditQuery) -> Result<Vec<AuditEntry>, StoreError> {
        on_backend!(self, operators::audit_page(q))
    }

    /// Stores a new token with the audit entry of its creation; its id.
    pub async fn insert_token(
        &self,
        token: &TokenRow,
        audit: &AuditEntry,
    ) -> Result<i64, StoreError> {
        on_backend!(self, operators::insert_token(token, audit))
    }

    /// Revokes a live token at `at_ms` with its audit entry; its secret's hash, or none when
    /// no live token has that id.
    pub async fn revoke_token(
        &self,
        id: i64,
        at_ms: i64,
        audit: &AuditEntry,
    ) -> Result<Option<String>, StoreError> {
        on_backend!(self, operators::revoke_token(id, at_ms, audit))
    }

    /// Every token, revoked ones included.
    pub async fn tokens(&self) -> Result<Vec<TokenRow>, StoreError> {
        on_backend!(self, operators::tokens())
    }

    /// The token of a secret's hash.
    pub async fn token_by_hash(&self, hash: &str) -> Result<Option<TokenRow>, StoreError> {
        on_backend!(self, operators::token_by_hash(hash))
    }

    /// Stores a silence with the audit entry of its making; its id.
    pub async fn insert_silence(
        &self,
        silence: &SilenceRow,
        audit: &AuditEntry,
    ) -> Result<i64, StoreError> {
        on_backend!(self, operators::insert_silence(silence, audit))
    }

    /// Ends a silence at `at_ms` with its audit entry; false when it was over already.
    pub async fn end_silence(
        &self,
        id: i64,
        at_ms: i64,
        audit: &AuditEntry,
    ) -> Result<bool, StoreError> {
        on_backend!(self, operators::end_silence(id, at_ms, audit))
    }

    /// The silences not over at `now_ms`.
    pub async fn silences(&self, now_ms: i64) -> Result<Vec<SilenceRow>, StoreError> {
        on_backend!(self, operators::silences(now_ms))
    }

    /// Sets a vehicle's service state with its audit entry; false when there is no such
    /// vehicle.
    pub async fn set_service(
        &self,
        row: &ServiceRow,
        audit: &AuditEntry,
    ) -> Result<bool, StoreError> {
        on_backend!(self, operators::set_service(row, audit))
    }

    /// Every vehicle's service state as set (no row: in service).
    pub async fn services(&self) -> Result<Vec<ServiceRow>, StoreError> {
        on_backend!(self, operators::services())
    }

    /// Moves tokens' last use forward: (id, ms) pairs.
    pub async fn touch_tokens(&self, used: &[(i64, i64)]) -> Result<(), StoreError> {
        on_backend!(self, operators::touch_tokens(used))
    }

    /// The cluster name of this database: `candidate` if none was set before.
    pub async fn cluster_name(&self, candidate: &str) -> Result<String, StoreError> {
        on_backend!(self, cluster_name(candidate))
    }

    /// The last committed alarm event's seq (0 when there is none).
    pub async fn last_seq(&self) -> Result<i64, StoreError> {
        on_backend!(self, last_seq())
    }

    /// Commits a batch of changes in one transaction; its events take the next seqs. Each
    /// change runs under its own savepoint: one that fails is rolled back alone (its seqs are
    /// reused) and reported in its place, and the others commit. A change that changes
    /// nothing (clearing an alarm that is not active, acknowledging an unknown id) gives no
    /// entry. `Err` means the transaction itself failed (the database is unreachable or
    /// locked): nothing was committed and the whole batch may be retried.
    pub async fn commit(
        &self,
        changes: &[Change],
        now: &str,
    ) -> Result<Vec<Result<Vec<Entry>, StoreError>>, StoreError> {
        on_backend!(self, commit(changes, now))
    }

    /// One alarm by id.
    pub async fn alarm(&self, id: i64) -> Result<Option<Alarm>, StoreError> {
        on_backend!(self, alarm_by_id(id))
    }

    /// An alarm's events, oldest first (at most 1,000): raised, updated, acked, noted,
    /// assigned, cleared.
    pub async fn alarm_events(&self, alarm_id: i64) -> Result<Vec<Entry>, StoreError> {
        on_backend!(self, alarm_events(alarm_id))
    }

    /// The flight recorder's trace of an alarm, when it has one.
    pub async fn trace(&self, alarm_id: i64) -> Result<Option<Trace>, StoreError> {
        on_backend!(self, trace(alarm_id))
    }

    /// The history, newest first.
    pub async fn alarms(&self, q: &AlarmQuery) -> Result<Vec<Alarm>, StoreError> {
        on_backend!(self, alarms(q))
    }

    /// The active alarms counted by kind, and the oldest alarm nobody has acknowledged, of
    /// the vehicles whose id starts with `prefix` (every vehicle: "").
    pub async fn alarm_overview(&self, prefix: &str) -> Result<AlarmOverview, StoreError> {
        on_backend!(self, alarm_overview(prefix))
    }

    /// Committed events after `seq`, oldest first.
    pub async fn events_since(&self, seq: i64, limit: i64) -> Result<Vec<Entry>, StoreError> {
        on_backend!(self, events_since(seq, limit))
    }
}

#[cfg(test)]
pub(crate) mod tests;
