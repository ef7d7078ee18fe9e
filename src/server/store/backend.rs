//! The store's operations, written once and instantiated for each backend: the same SQL text
//! (`$N` placeholders, which SQLite takes too) and the same code, over concrete sqlx types.
//! The differences are parameters: how a write transaction begins and takes the seq counter
//! (SQLite: `BEGIN IMMEDIATE` takes the database's write lock; PostgreSQL: the counter row
//! `FOR UPDATE`), and how a raise is written (PostgreSQL: one upsert on the partial unique
//! index).
//!
//! Invariant: a committing transaction holds the seq counter from its first statement to its
//! commit, so committers are serialized, seq order is commit order, and every statement after
//! the lock sees everything committed before it.

macro_rules! backend {
    (
        $module:ident, $db:ty,
        begin: $begin:literal,
        lock_seq: $lock_seq:literal,
        upsert: $upsert:literal
    ) => {
        pub(super) mod $module {
            use super::super::{
                ActiveAlarms, AlarmOverview, AlarmQuery, Assessment, Change, StoreError,
                AtText, FrictionPoint, SavedDetector, StreamPosition, Trace, VehicleRow,
                alarm_columns, decode_alarm, decode_entry, json4, name_of, named,
            };
            use super::super::operators::$module::audit as write_audit;
            use crate::alarm::{
                Alarm, AlarmKind, AlarmStatus, Entry, EventKind, Remark, StatusFilter,
            };
            use crate::server::records::AuditEntry;
            use sqlx::{Connection, QueryBuilder, Row};

            type Conn = <$db as sqlx::Database>::Connection;
            type Tx<'a> = sqlx::Transaction<'a, $db>;

            const ALARM_BY_ID: &str =
                concat!("SELECT ", alarm_columns!(), " FROM alarms WHERE id = $1");

            fn alarm(r: &<$db as sqlx::Database>::Row) -> Result<Alarm, StoreError> {
                decode_alarm(
                    r.try_get("id")?,
                    r.try_get("seq")?,
                    r.try_get("vehicle")?,
                    r.try_get("kind")?,
                    r.try_get("actuator")?,
                    r.try_get("status")?,
                    (r.try_get("raised_t")?, r.try_get("raised_at")?),
                    (r.try_get("cleared_t")?, r.try_get("cleared_at")?),
                    (
                        r.try_get("acked_at")?,
                        r.try_get("acked_by")?,
                        r.try_get("comment")?,
                    ),
                    (r.try_get("residuals")?, r.try_get("thresholds")?),
                    (
                        r.try_get("magnitude_torque")?,
                        r.try_get("magnitude_std")?,
                        r.try_get("confidence")?,
                    ),
                    r.try_get("assignee")?,
                )
            }

            /// An event-log row (`seq, event, alarm, remark`).
            fn entry(r: &<$db as sqlx::Database>::Row) -> Result<Entry, StoreError> {
                decode_entry(
                    r.try_get("seq")?,
                    r.try_get("event")?,
                    r.try_get("alarm")?,
                    r.try_get("remark")?,
                )
            }

            pub(crate) async fn vehicles(c: &mut Conn) -> Result<Vec<VehicleRow>, StoreError> {
                let rows = sqlx::query(
                    "SELECT id, config, token_hash, created_at FROM vehicles ORDER BY id",
                )
                .fetch_all(&mut *c)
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

            pub(crate) async fn insert_vehicle(
                c: &mut Conn,
                v: &VehicleRow,
                audit: Option<&AuditEntry>,
            ) -> Result<(), StoreError> {
                let mut tx = c.begin().await?;
                sqlx::query(
                    "INSERT INTO vehicles (id, config, token_hash, created_at, updated_at) \
                     VALUES ($1, $2, $3, $4, $4)",
                )
                .bind(&v.id)
                .bind(&v.config)
                .bind(&v.token_hash)
                .bind(&v.created_at)
                .execute(&mut *tx)
                .await?;
                if let Some(a) = audit {
                    write_audit(&mut tx, a).await?;
                }
                tx.commit().await?;
                Ok(())
            }

            pub(crate) async fn update_vehicle(
                c: &mut Conn,
                id: &str,
                config: &str,
                at: &str,
                audit: Option<&AuditEntry>,
            ) -> Result<bool, StoreError> {
                let mut tx = c.begin().await?;
                let r =
                    sqlx::query("UPDATE vehicles SET config = $1, updated_at = $2 WHERE id = $3")
                        .bind(config)
                        .bind(at)
                        .bind(id)
                        .execute(&mut *tx)
                        .await?;
                let changed = r.rows_affected() > 0;
                if let (true, Some(a)) = (changed, audit) {
                    write_audit(&mut tx, a).await?;
                }
                tx.commit().await?;
                Ok(changed)
            }

            pub(crate) async fn delete_vehicle(
                c: &mut Conn,
                id: &str,
                audit: Option<&AuditEntry>,
            ) -> Result<bool, StoreError> {
                let mut tx = c.begin().await?;
                let r = sqlx::query("DELETE FROM vehicles WHERE id = $1")
                    .bind(id)
                    .execute(&mut *tx)
                    .await?;
                sqlx::query("DELETE FROM vehicle_service WHERE vehicle = $1")
                    .bind(id)
                    .execute(&mut *tx)
                    .await?;
                let deleted = r.rows_affected() > 0;
                if let (true, Some(a)) = (deleted, audit) {
                    write_audit(&mut tx, a).await?;
                }
                tx.commit().await?;
                Ok(deleted)
            }

            /// Saves detectors, each replacing its vehicle's last, in one transaction; a
            /// vehicle no longer registered is skipped.
            pub(crate) async fn save_detectors(
                c: &mut Conn,
                saved: &[SavedDetector],
            ) -> Result<(), StoreError> {
                let mut tx = c.begin().await?;
                for d in saved {
                    sqlx::query(
                        "INSERT INTO detector_snapshots (vehicle, digest, saved_at_ms, \
                         samples_processed, samples_rejected, state) \
                         SELECT $1, $2, $3, $4, $5, $6 WHERE EXISTS \
                         (SELECT 1 FROM vehicles WHERE id = $1) \
                         ON CONFLICT (vehicle) DO UPDATE SET digest = excluded.digest, \
                         saved_at_ms = excluded.saved_at_ms, \
                         samples_processed = excluded.samples_processed, \
                         samples_rejected = excluded.samples_rejected, state = excluded.state",
                    )
                    .bind(&d.vehicle)
                    .bind(&d.digest)
                    .bind(d.saved_at_ms)
                    .bind(d.samples_processed)
                    .bind(d.samples_rejected)
                    .bind(&d.state)
                    .execute(&mut *tx)
                    .await?;
                }
                tx.commit().await?;
                Ok(())
            }

            pub(crate) async fn saved_detectors(
                c: &mut Conn,
            ) -> Result<Vec<SavedDetector>, StoreError> {
                let rows = sqlx::query(
                    "SELECT vehicle, digest, saved_at_ms, samples_processed, samples_rejected, \
                     state FROM detector_snapshots",
                )
                .fetch_all(&mut *c)
                .await?;
                rows.iter()
                    .map(|r| {
                        Ok(SavedDetector {
                            vehicle: r.try_get("vehicle")?,
                            digest: r.try_get("digest")?,
                            saved_at_ms: r.try_get("saved_at_ms")?,
                            samples_processed: r.try_get("samples_processed")?,
                            samples_rejected: r.try_get("samples_rejected")?,
                            state: r.try_get("state")?,
                        })
                    })
                    .collect()
            }

            pub(crate) async fn add_friction(
                c: &mut Conn,
                points: &[FrictionPoint],
            ) -> Result<(), StoreError> {
                let mut tx = c.begin().await?;
                for p in points {
                    sqlx::query(
                        "INSERT INTO friction_history (vehicle, at_ms, t, estimate, std_error, \
                         nominal, source, excitation) VALUES ($1, $2, $3, $4, $5, $6, $7, $8) \
                         ON CONFLICT (vehicle, at_ms) DO NOTHING",
                    )
                    .bind(&p.vehicle)
                    .bind(p.at.0)
                    .bind(p.t)
                    .bind(p.estimate)
                    .bind(p.std_error)
                    .bind(p.nominal)
                    .bind(name_of(&p.source))
                    .bind(name_of(&p.excitation))
                    .execute(&mut *tx)
                    .await?;
                }
                tx.commit().await?;
                Ok(())
            }

            pub(crate) async fn friction(
                c: &mut Conn,
                vehicle: &str,
                since_ms: i64,
                limit: i64,
            ) -> Result<Vec<FrictionPoint>, StoreError> {
                let rows = sqlx::query(
                    "SELECT vehicle, at_ms, t, estimate, std_error, nominal, source, excitation \
                     FROM friction_history WHERE vehicle = $1 AND at_ms >= $2 \
                     ORDER BY at_ms LIMIT $3",
                )
                .bind(vehicle)
                .bind(since_ms)
                .bind(limit)
                .fetch_all(&mut *c)
                .await?;
                rows.iter()
                    .map(|r| {
                        let at_ms: i64 = r.try_get("at_ms")?;
                        let corrupt = |reason: String| StoreError::Corrupt {
                            table: "friction_history",
                            id: format!("{vehicle}@{at_ms}"),
                            reason,
                        };
                        Ok(FrictionPoint {
                            vehicle: r.try_get("vehicle")?,
                            at: AtText(at_ms),
                            t: r.try_get("t")?,
                            estimate: r.try_get("estimate")?,
                            std_error: r.try_get("std_error")?,
                            nominal: r.try_get("nominal")?,
                            source: named(r.try_get("source")?).map_err(corrupt)?,
                            excitation: named(r.try_get("excitation")?).map_err(corrupt)?,
                        })
                    })
                    .collect()
            }

            pub(crate) async fn expire_friction(
                c: &mut Conn,
                before_ms: i64,
            ) -> Result<u64, StoreError> {
                let r = sqlx::query("DELETE FROM friction_history WHERE at_ms < $1")
                    .bind(before_ms)
                    .execute(&mut *c)
                    .await?;
                Ok(r.rows_affected())
            }

            pub(crate) async fn last_seq(c: &mut Conn) -> Result<i64, StoreError> {
                let r = sqlx::query("SELECT last FROM alarm_seq WHERE id = 1")
                    .fetch_one(&mut *c)
                    .await?;
                Ok(r.try_get("last")?)
            }

            pub(crate) async fn cluster_name(
                c: &mut Conn,
                candidate: &str,
            ) -> Result<String, StoreError> {
                sqlx::query(
                    "INSERT INTO cluster_name (id, name) VALUES (1, $1) ON CONFLICT (id) DO NOTHING",
                )
                .bind(candidate)
                .execute(&mut *c)
                .await?;
                let r = sqlx::query("SELECT name FROM cluster_name WHERE id = 1")
                    .fetch_one(&mut *c)
                    .await?;
                Ok(r.try_get("name")?)
            }

            pub(crate) async fn ping(c: &mut Conn) -> Result<(), StoreError> {
                sqlx::query("SELECT 1").execute(&mut *c).await?;
                Ok(())
            }

            /// Commits the changes in one transaction. The batch is tried whole first; if a
            /// change fails, it is tried again with a savepoint per change, so that the failing
            /// change is rolled back alone (and takes no seq) and the rest commit.
            pub(crate) async fn commit(
                c: &mut Conn,
                changes: &[Change],
                now: &str,
            ) -> Result<Vec<Result<Vec<Entry>, StoreError>>, StoreError> {
                match commit_batch(c, changes, now, false).await {
                    Ok(out) => Ok(out),
                    Err(_) => commit_batch(c, changes, now, true).await,
                }
            }

            /// One transaction: the seq counter locked first, each change applied (under a
            /// savepoint when `isolate`; otherwise the first failure fails the batch), the
            /// counter advanced, then the commit.
            async fn commit_batch(
                c: &mut Conn,
                changes: &[Change],
                now: &str,
                isolate: bool,
            ) -> Result<Vec<Result<Vec<Entry>, StoreError>>, StoreError> {
                let mut tx = c.begin_with($begin).await?;
                let last: i64 = sqlx::query($lock_seq)
                    .fetch_one(&mut *tx)
                    .await?
                    .try_get("last")?;
                let mut seq = Seq { next: last + 1 };
                let mut out = Vec::with_capacity(changes.len());
                for change in changes {
                    if !isolate {
                        out.push(Ok(apply(&mut tx, change, &mut seq, now).await?));
                        continue;
                    }
                    sqlx::query("SAVEPOINT change").execute(&mut *tx).await?;
                    let mark = seq.next;
                    match apply(&mut tx, change, &mut seq, now).await {
                        Ok(entries) => {
                            sqlx::query("RELEASE SAVEPOINT change")
                                .execute(&mut *tx)
                                .await?;
                            out.push(Ok(entries));
                        }
                        Err(e) => {
                            // Its events were rolled back with it: their seqs are free again.
                            seq.next = mark;
                            sqlx::query("ROLLBACK TO SAVEPOINT change")
                                .execute(&mut *tx)
                                .await?;
                            sqlx::query("RELEASE SAVEPOINT change")
                                .execute(&mut *tx)
                                .await?;
                            out.push(Err(e));
                        }
                    }
                }
                if seq.next != last + 1 {
                    sqlx::query("UPDATE alarm_seq SET last = $1 WHERE id = 1")
                        .bind(seq.next - 1)
                        .execute(&mut *tx)
                        .await?;
                }
                tx.commit().await?;
                Ok(out)
            }

            pub(crate) async fn alarm_by_id(
                c: &mut Conn,
                id: i64,
            ) -> Result<Option<Alarm>, StoreError> {
                let row = sqlx::query(ALARM_BY_ID)
                    .bind(id)
                    .fetch_optional(&mut *c)
                    .await?;
                row.as_ref().map(alarm).transpose()
            }

            pub(crate) async fn trace(
                c: &mut Conn,
                alarm_id: i64,
            ) -> Result<Option<Trace>, StoreError> {
                let row = sqlx::query("SELECT trace FROM alarm_traces WHERE alarm_id = $1")
                    .bind(alarm_id)
                    .fetch_optional(&mut *c)
                    .await?;
                let Some(row) = row else { return Ok(None) };
                let text: String = row.try_get("trace")?;
                serde_json::from_str(&text)
                    .map(Some)
                    .map_err(|e| StoreError::Corrupt {
                        table: "alarm_traces",
                        id: alarm_id.to_string(),
                        reason: e.to_string(),
                    })
            }

            fn trace_text(alarm: &str, t: &Trace) -> Result<String, StoreError> {
                serde_json::to_string(t).map_err(|e| StoreError::Corrupt {
                    table: "alarm_traces",
                    id: alarm.to_string(),
                    reason: e.to_string(),
                })
            }

            pub(crate) async fn alarms(
                c: &mut Conn,
                q: &AlarmQuery,
            ) -> Result<Vec<Alarm>, StoreError> {
                let mut b: QueryBuilder<$db> = QueryBuilder::new(concat!(
                    "SELECT ",
                    alarm_columns!(),
                    " FROM alarms WHERE 1 = 1"
                ));
                if let Some(v) = &q.vehicle {
                    b.push(" AND vehicle = ").push_bind(v.clone());
                }
                if let Some(p) = &q.prefix {
                    b.push(" AND substr(vehicle, 1, ")
                        .push_bind(p.chars().count() as i32)
                        .push(") = ")
                        .push_bind(p.clone());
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
                if let Some(t) = q.since {
                    // Stored times are one fixed format (`clock::format_system_time`), so
                    // the bound written the same way compares as the instants do.
                    b.push(" AND raised_at >= ")
                        .push_bind(crate::server::clock::format_system_time(t));
                }
                if let Some(id) = q.before_id {
                    b.push(" AND id < ").push_bind(id);
                }
                b.push(" ORDER BY id DESC LIMIT ").push_bind(q.limit);
                let rows = b.build().fetch_all(&mut *c).await?;
                rows.iter().map(alarm).collect()
            }

            pub(crate) async fn alarm_overview(
                c: &mut Conn,
                prefix: &str,
            ) -> Result<AlarmOverview, StoreError> {
                // A prefix compared as text (LIKE would read `_` as a wildcard).
                let rows = sqlx::query(
                    "SELECT kind, actuator, COUNT(*) AS n FROM alarms WHERE active = 1 \
                     AND substr(vehicle, 1, length($1)) = $1 \
                     GROUP BY kind, actuator ORDER BY kind, actuator",
                )
                .bind(prefix)
                .fetch_all(&mut *c)
                .await?;
                let mut active = Vec::with_capacity(rows.len());
                for r in &rows {
                    let kind: String = r.try_get("kind")?;
                    let name = kind.parse().map_err(|e: crate::alarm::UnknownName| {
                        StoreError::Corrupt {
                            table: "alarms",
                            id: String::new(),
                            reason: e.to_string(),
                        }
                    })?;
                    let count: i64 = r.try_get("n")?;
                    active.push(ActiveAlarms {
                        kind: AlarmKind::from_parts(name, r.try_get("actuator")?)?,
                        count: count.max(0) as u64,
                    });
                }
                let oldest = sqlx::query(concat!(
                    "SELECT ",
                    alarm_columns!(),
                    " FROM alarms WHERE acked_at IS NULL \
                     AND substr(vehicle, 1, length($1)) = $1 ORDER BY id LIMIT 1"
                ))
                .bind(prefix)
                .fetch_optional(&mut *c)
                .await?;
                Ok(AlarmOverview {
                    active,
                    oldest_unacknowledged: oldest.as_ref().map(alarm).transpose()?,
                })
            }

            pub(crate) async fn events_since(
                c: &mut Conn,
                seq: i64,
                limit: i64,
            ) -> Result<Vec<Entry>, StoreError> {
                let rows = sqlx::query(
                    "SELECT seq, event, alarm, remark FROM alarm_events WHERE seq > $1 \
                     ORDER BY seq LIMIT $2",
                )
                .bind(seq)
                .bind(limit)
                .fetch_all(&mut *c)
                .await?;
                rows.iter().map(entry).collect()
            }

            /// The seqs of the transaction's events, counted locally from the locked counter.
            struct Seq {
                next: i64,
            }

            impl Seq {
                fn take(&mut self) -> i64 {
                    self.next += 1;
                    self.next - 1
                }
            }

            /// The active alarms of a vehicle, of one kind or of every kind: (id, status).
            async fn active(
                tx: &mut Tx<'_>,
                vehicle: &str,
                kind: Option<AlarmKind>,
            ) -> Result<Vec<(i64, String)>, StoreError> {
                let mut b: QueryBuilder<$db> = QueryBuilder::new(
                    "SELECT id, status FROM alarms WHERE active = 1 AND vehicle = ",
                );
                b.push_bind(vehicle.to_string());
                if let Some(k) = kind {
                    b.push(" AND kind = ").push_bind(k.name().as_str());
                    b.push(" AND COALESCE(actuator, 0) = ")
                        .push_bind(i64::from(k.actuator().unwrap_or(0)));
                }
                b.push(" ORDER BY id");
                let rows = b.build().fetch_all(&mut **tx).await?;
                rows.iter()
                    .map(|r| Ok((r.try_get("id")?, r.try_get("status")?)))
                    .collect()
            }

            const RETURNING_ALARM: &str = concat!(" RETURNING ", alarm_columns!());

            async fn clear(
                tx: &mut Tx<'_>,
                id: i64,
                status: &str,
                t: Option<f64>,
                seq: i64,
                now: &str,
            ) -> Result<Alarm, StoreError> {
                let status: AlarmStatus =
                    status
                        .parse()
                        .map_err(|e: crate::alarm::UnknownName| StoreError::Corrupt {
                            table: "alarms",
                            id: id.to_string(),
                            reason: e.to_string(),
                        })?;
                let row = sqlx::query(sqlx::AssertSqlSafe(
                    [
                        "UPDATE alarms SET seq = $1, active = 0, status = $2, cleared_t = $3, \
                         cleared_at = $4 WHERE id = $5",
                        RETURNING_ALARM,
                    ]
                    .concat(),
                ))
                .bind(seq)
                .bind(status.cleared().as_str())
                .bind(t)
                .bind(now)
                .bind(id)
                .fetch_one(&mut **tx)
                .await?;
                alarm(&row)
            }

            /// Raises an alarm, or refreshes the active one of its kind: the alarm as it now
            /// is, and the event.
            #[allow(clippy::too_many_arguments)]
            async fn raise(
                tx: &mut Tx<'_>,
                vehicle: &str,
                kind: AlarmKind,
                t: Option<f64>,
                (residuals, thresholds): (Option<[f64; 4]>, Option<[f64; 4]>),
                assessment: Assessment,
                seq: i64,
                now: &str,
            ) -> Result<(Alarm, EventKind), StoreError> {
                const INSERT: &str = "INSERT INTO alarms (seq, vehicle, kind, actuator, status, \
                     active, raised_t, raised_at, residuals, thresholds, magnitude_torque, \
                     magnitude_std, confidence) \
                     VALUES ($1, $2, $3, $4, $5, 1, $6, $7, $8, $9, $10, $11, $12)";
                let size = assessment.magnitude;
                // The new row's values, bound once for both forms of the statement.
                let insert = |tail: &[&str]| {
                    let sql = std::iter::once(INSERT)
                        .chain(tail.iter().copied())
                        .collect::<String>();
                    sqlx::query(sqlx::AssertSqlSafe(sql))
                        .bind(seq)
                        .bind(vehicle)
                        .bind(kind.name().as_str())
                        .bind(kind.actuator().map(i64::from))
                        .bind(AlarmStatus::ActiveUnack.as_str())
                        .bind(t)
                        .bind(now)
                        .bind(json4(residuals))
                        .bind(json4(thresholds))
                        .bind(size.map(|m| m.torque))
                        .bind(size.map(|m| m.std))
                        .bind(assessment.confidence)
                };
                if $upsert {
                    // The conflict target repeats the partial unique index, WHERE included;
                    // xmax is 0 on a row this statement inserted.
                    let row = insert(&[
                        " ON CONFLICT (vehicle, kind, (COALESCE(actuator, 0))) \
                         WHERE active = 1 \
                         DO UPDATE SET seq = EXCLUDED.seq, residuals = EXCLUDED.residuals, \
                         thresholds = EXCLUDED.thresholds, \
                         magnitude_torque = EXCLUDED.magnitude_torque, \
                         magnitude_std = EXCLUDED.magnitude_std, \
                         confidence = EXCLUDED.confidence",
                        RETURNING_ALARM,
                        ", (xmax = 0) AS inserted",
                    ])
                    .fetch_one(&mut **tx)
                    .await?;
                    let event = if row.try_get::<bool, _>("inserted")? {
                        EventKind::Raised
                    } else {
                        EventKind::Updated
                    };
                    return Ok((alarm(&row)?, event));
                }
                // A repeat of an active alarm refreshes it instead of piling up duplicates.
                if let Some(&(id, _)) = active(tx, vehicle, Some(kind)).await?.first() {
                    let row = sqlx::query(sqlx::AssertSqlSafe(
                        [
                            "UPDATE alarms SET seq = $1, residuals = $2, thresholds = $3, \
                             magnitude_torque = $4, magnitude_std = $5, confidence = $6 \
                             WHERE id = $7",
                            RETURNING_ALARM,
                        ]
                        .concat(),
                    ))
                    .bind(seq)
                    .bind(json4(residuals))
                    .bind(json4(thresholds))
                    .bind(size.map(|m| m.torque))
                    .bind(size.map(|m| m.std))
                    .bind(assessment.confidence)
                    .bind(id)
                    .fetch_one(&mut **tx)
                    .await?;
                    return Ok((alarm(&row)?, EventKind::Updated));
                }
                let row = insert(&[RETURNING_ALARM]).fetch_one(&mut **tx).await?;
                Ok((alarm(&row)?, EventKind::Raised))
            }

            /// Applies one change; returns the events it caused, each with its seq.
            async fn apply(
                tx: &mut Tx<'_>,
                change: &Change,
                seq: &mut Seq,
                now: &str,
            ) -> Result<Vec<Entry>, StoreError> {
                let mut entries = Vec::new();
                match change {
                    Change::Raise {
                        vehicle,
                        kind,
                        t,
                        residuals,
                        thresholds,
                        assessment,
                        trace,
                    } => {
                        let s = seq.take();
                        let readings = (*residuals, *thresholds);
                        let (alarm, event) =
                            raise(tx, vehicle, *kind, *t, readings, *assessment, s, now).await?;
                        // A new alarm keeps the trace of its raise; a refresh keeps the first.
                        if let (Some(trace), EventKind::Raised) = (trace, event) {
                            sqlx::query(
                                "INSERT INTO alarm_traces (alarm_id, raised_t, trace) \
                                 VALUES ($1, $2, $3)",
                            )
                            .bind(alarm.id)
                            .bind(trace.raised_t)
                            .bind(trace_text(&alarm.id.to_string(), trace)?)
                            .execute(&mut **tx)
                            .await?;
                        }
                        entries.push(Entry {
                            seq: s,
                            event,
                            alarm,
                            remark: None,
                        });
                    }
                    Change::Trace {
                        vehicle,
                        kind,
                        trace,
                    } => {
                        // The trace of the alarm this vehicle raised at raised_t.
                        sqlx::query(
                            "UPDATE alarm_traces SET trace = $1 WHERE raised_t = $2 AND \
                             alarm_id IN (SELECT id FROM alarms WHERE vehicle = $3 AND \
                             kind = $4 AND COALESCE(actuator, 0) = $5)",
                        )
                        .bind(trace_text(vehicle, trace)?)
                        .bind(trace.raised_t)
                        .bind(vehicle)
                        .bind(kind.name().as_str())
                        .bind(i64::from(kind.actuator().unwrap_or(0)))
                        .execute(&mut **tx)
                        .await?;
                    }
                    Change::Clear { vehicle, kind, t } => {
                        if let Some((id, status)) = active(tx, vehicle, Some(*kind)).await?.first()
                        {
                            let s = seq.take();
                            let alarm = clear(tx, *id, status, *t, s, now).await?;
                            entries.push(Entry {
                                seq: s,
                                event: EventKind::Cleared,
                                alarm,
                                remark: None,
                            });
                        }
                    }
                    Change::Sequenced {
                        vehicle,
                        origin,
                        change,
                    } => {
                        // Its events were written by the inner change.
                        return sequenced(tx, vehicle, origin, change, seq, now).await;
                    }
                    Change::Resize {
                        vehicle,
                        kind,
                        magnitude,
                    } => entries.extend(resize(tx, vehicle, *kind, magnitude, seq).await?),
                    Change::ClearAll { vehicle } => {
                        for (id, status) in active(tx, vehicle, None).await? {
                            let s = seq.take();
                            let alarm = clear(tx, id, &status, None, s, now).await?;
                            entries.push(Entry {
                                seq: s,
                                event: EventKind::Cleared,
                                alarm,
                                remark: None,
                            });
                        }
                    }
                    Change::Ack {
                        id,
                        by,
                        comment,
                        audit,
                    } => {
                        let acked = ack(tx, *id, by, comment.as_deref(), seq, now).await?;
                        if let (Some(_), Some(a)) = (&acked, audit) {
                            write_audit(&mut **tx, a).await?;
                        }
                        entries.extend(acked)
                    }
                    Change::Note {
                        id,
                        by,
                        text,
                        audit,
                    } => {
                        let remark = Remark {
                            at: now.to_string(),
                            by: by.clone(),
                            text: Some(text.clone()),
                        };
                        let noted = remarked(tx, *id, None, EventKind::Noted, remark, seq).await?;
                        if let (Some(_), Some(a)) = (&noted, audit) {
                            write_audit(&mut **tx, a).await?;
                        }
                        entries.extend(noted)
                    }
                    Change::Assign {
                        id,
                        by,
                        name,
                        audit,
                    } => {
                        let remark = Remark {
                            at: now.to_string(),
                            by: by.clone(),
                            text: None,
                        };
                        let to = Some(name.as_deref());
                        let assigned =
                            remarked(tx, *id, to, EventKind::Assigned, remark, seq).await?;
                        if let (Some(_), Some(a)) = (&assigned, audit) {
                            write_audit(&mut **tx, a).await?;
                        }
                        entries.extend(assigned)
                    }
                }
                log_events(tx, &entries).await?;
                Ok(entries)
            }

            /// A change from the cluster's stream, applied unless this or an earlier owner
            /// committed it at its stream position, which it then marks.
            async fn sequenced(
                tx: &mut Tx<'_>,
                vehicle: &str,
                origin: &StreamPosition,
                change: &Change,
                seq: &mut Seq,
                now: &str,
            ) -> Result<Vec<Entry>, StoreError> {
                let mark = sqlx::query("SELECT seq, idx FROM stream_marks WHERE vehicle = $1")
                    .bind(vehicle)
                    .fetch_optional(&mut **tx)
                    .await?;
                if let Some(r) = mark {
                    let committed = StreamPosition {
                        seq: r.try_get::<i64, _>("seq")? as u64,
                        index: r.try_get::<i32, _>("idx")? as u32,
                    };
                    if *origin <= committed {
                        // Committed before, by this owner or the one before it.
                        return Ok(Vec::new());
                    }
                }
                let entries = Box::pin(apply(tx, change, seq, now)).await?;
                sqlx::query(
                    "INSERT INTO stream_marks (vehicle, seq, idx) VALUES ($1, $2, $3) \
                     ON CONFLICT (vehicle) DO UPDATE SET seq = excluded.seq, idx = excluded.idx",
                )
                .bind(vehicle)
                .bind(origin.seq as i64)
                .bind(origin.index as i32)
                .execute(&mut **tx)
                .await?;
                Ok(entries)
            }

            /// A new size of the active alarm of this vehicle and kind (an `updated` event).
            async fn resize(
                tx: &mut Tx<'_>,
                vehicle: &str,
                kind: AlarmKind,
                magnitude: &crate::alarm::Magnitude,
                seq: &mut Seq,
            ) -> Result<Option<Entry>, StoreError> {
                let Some(&(id, _)) = active(tx, vehicle, Some(kind)).await?.first() else {
                    return Ok(None);
                };
                let s = seq.take();
                let row = sqlx::query(sqlx::AssertSqlSafe(
                    [
                        "UPDATE alarms SET seq = $1, magnitude_torque = $2, \
                         magnitude_std = $3 WHERE id = $4",
                        RETURNING_ALARM,
                    ]
                    .concat(),
                ))
                .bind(s)
                .bind(magnitude.torque)
                .bind(magnitude.std)
                .bind(id)
                .fetch_one(&mut **tx)
                .await?;
                Ok(Some(Entry {
                    seq: s,
                    event: EventKind::Updated,
                    alarm: alarm(&row)?,
                    remark: None,
                }))
            }

            /// The first acknowledgement of an alarm; a second writes nothing (it would rewrite
            /// the audit of the first).
            async fn ack(
                tx: &mut Tx<'_>,
                id: i64,
                by: &str,
                comment: Option<&str>,
                seq: &mut Seq,
                now: &str,
            ) -> Result<Option<Entry>, StoreError> {
                let row = sqlx::query(sqlx::AssertSqlSafe(
                    [
                        "UPDATE alarms SET seq = $1, acked_at = $2, acked_by = $3, \
                         comment = $4, \
                         status = CASE active WHEN 1 THEN 'ACTIVE_ACK' \
                         ELSE 'CLEARED_ACK' END WHERE id = $5 AND acked_at IS NULL",
                        RETURNING_ALARM,
                    ]
                    .concat(),
                ))
                .bind(seq.next)
                .bind(now)
                .bind(by)
                .bind(comment)
                .bind(id)
                .fetch_optional(&mut **tx)
                .await?;
                let Some(row) = row else {
                    return Ok(None);
                };
                Ok(Some(Entry {
                    seq: seq.take(),
                    event: EventKind::Acked,
                    alarm: alarm(&row)?,
                    remark: None,
                }))
            }

            /// An operator's event on an alarm: its seq moves on and, with `assignee`, whoever
            /// is on it changes. None when there is no such alarm.
            async fn remarked(
                tx: &mut Tx<'_>,
                id: i64,
                assignee: Option<Option<&str>>,
                event: EventKind,
                remark: Remark,
                seq: &mut Seq,
            ) -> Result<Option<Entry>, StoreError> {
                let set = if assignee.is_some() {
                    "UPDATE alarms SET seq = $1, assignee = $3 WHERE id = $2"
                } else {
                    "UPDATE alarms SET seq = $1 WHERE id = $2"
                };
                let row = sqlx::query(sqlx::AssertSqlSafe([set, RETURNING_ALARM].concat()))
                    .bind(seq.next)
                    .bind(id);
                let row = match assignee {
                    Some(a) => row.bind(a),
                    None => row,
                }
                .fetch_optional(&mut **tx)
                .await?;
                let Some(row) = row else {
                    return Ok(None);
                };
                Ok(Some(Entry {
                    seq: seq.take(),
                    event,
                    alarm: alarm(&row)?,
                    remark: Some(remark),
                }))
            }

            /// An alarm's events, oldest first: its story.
            pub(crate) async fn alarm_events(
                c: &mut Conn,
                alarm_id: i64,
            ) -> Result<Vec<Entry>, StoreError> {
                let rows = sqlx::query(
                    "SELECT seq, event, alarm, remark FROM alarm_events WHERE alarm_id = $1 \
                     ORDER BY seq LIMIT 1000",
                )
                .bind(alarm_id)
                .fetch_all(&mut *c)
                .await?;
                rows.iter().map(entry).collect()
            }

            /// Each event into the event log, with the alarm as it is after it.
            async fn log_events(tx: &mut Tx<'_>, entries: &[Entry]) -> Result<(), StoreError> {
                for e in entries {
                    let snapshot =
                        serde_json::to_string(&e.alarm).map_err(|err| StoreError::Corrupt {
                            table: "alarm_events",
                            id: e.seq.to_string(),
                            reason: err.to_string(),
                        })?;
                    let remark = e
                        .remark
                        .as_ref()
                        .map(serde_json::to_string)
                        .transpose()
                        .map_err(|err| StoreError::Corrupt {
                            table: "alarm_events",
                            id: e.seq.to_string(),
                            reason: err.to_string(),
                        })?;
                    sqlx::query(
                        "INSERT INTO alarm_events (seq, alarm_id, event, alarm, remark) \
                         VALUES ($1, $2, $3, $4, $5)",
                    )
                    .bind(e.seq)
                    .bind(e.alarm.id)
                    .bind(e.event.as_str())
                    .bind(snapshot)
                    .bind(remark)
                    .execute(&mut **tx)
                    .await?;
                }
                Ok(())
            }
        }
    };
}

backend!(
    sqlite, sqlx::Sqlite,
    begin: "BEGIN IMMEDIATE",
    lock_seq: "SELECT last FROM alarm_seq WHERE id = 1",
    upsert: false
);
backend!(
    postgres, sqlx::Postgres,
    begin: "BEGIN",
    lock_seq: "SELECT last FROM alarm_seq WHERE id = 1 FOR UPDATE",
    upsert: true
);
