//! The store's operator records (tokens, the audit trail, silences, service states), written
//! once and
//! instantiated for each backend as
//! [`super::backend`] is. A change and the audit entry that records it share a transaction:
//! [`audit`] is the one way an entry is written, on whatever connection or transaction the
//! change holds.

use crate::server::records::{Outcome, Role};

/// The audit trail's filters and page.
#[derive(Debug, Clone, Default)]
pub struct AuditQuery {
    /// One actor.
    pub actor: Option<String>,
    /// One action.
    pub action: Option<String>,
    /// One target, or every target under it (`vehicles/robot7` matches `vehicles/robot7`
    /// only; `vehicles/` every vehicle).
    pub target: Option<String>,
    /// At or after this time, ms.
    pub since_ms: Option<i64>,
    /// Entries with an id below this (the cursor).
    pub before_id: Option<i64>,
    /// At most this many, newest first.
    pub limit: i64,
}

fn corrupt(table: &'static str, id: i64, reason: String) -> super::StoreError {
    super::StoreError::Corrupt {
        table,
        id: id.to_string(),
        reason,
    }
}

pub(super) fn role_of(table: &'static str, id: i64, name: &str) -> Result<Role, super::StoreError> {
    Role::parse(name).ok_or_else(|| corrupt(table, id, format!("unknown role {name:?}")))
}

pub(super) fn outcome_of(id: i64, name: &str) -> Result<Outcome, super::StoreError> {
    Outcome::parse(name).ok_or_else(|| corrupt("audit", id, format!("unknown outcome {name:?}")))
}

macro_rules! access {
    ($module:ident, $db:ty) => {
        pub(super) mod $module {
            use super::super::StoreError;
            use super::{AuditQuery, outcome_of, role_of};
            use crate::server::records::{
                AuditEntry, ServiceRow, ServiceState, SilenceRow, TokenRow, VehiclePattern,
            };
            use sqlx::{Connection, QueryBuilder, Row};

            type Conn = <$db as sqlx::Database>::Connection;
            type Row_ = <$db as sqlx::Database>::Row;

            const TOKEN_COLUMNS: &str = "id, name, role, vehicles, secret_hash, created_ms, \
                 expires_ms, revoked_ms, last_used_ms";

            fn token(r: &Row_) -> Result<TokenRow, StoreError> {
                let id: i64 = r.try_get("id")?;
                Ok(TokenRow {
                    id,
                    name: r.try_get("name")?,
                    role: role_of("tokens", id, r.try_get("role")?)?,
                    vehicles: r.try_get("vehicles")?,
                    secret_hash: r.try_get("secret_hash")?,
                    created_ms: r.try_get("created_ms")?,
                    expires_ms: r.try_get("expires_ms")?,
                    revoked_ms: r.try_get("revoked_ms")?,
                    last_used_ms: r.try_get("last_used_ms")?,
                })
            }

            /// Writes one audit entry on `c`, which may be a change's transaction.
            pub(crate) async fn audit(c: &mut Conn, e: &AuditEntry) -> Result<(), StoreError> {
                sqlx::query(
                    "INSERT INTO audit (at_ms, actor, role, action, target, detail, outcome) \
                     VALUES ($1, $2, $3, $4, $5, $6, $7)",
                )
                .bind(e.at_ms)
                .bind(&e.actor)
                .bind(e.role.map(|r| r.as_str()))
                .bind(&e.action)
                .bind(&e.target)
                .bind(&e.detail)
                .bind(e.outcome.as_str())
                .execute(&mut *c)
                .await?;
                Ok(())
            }

            /// The audit entry of a row just made in `table`: its target gains the new id.
            async fn audit_made(
                c: &mut Conn,
                e: &AuditEntry,
                table: &str,
                id: i64,
            ) -> Result<(), StoreError> {
                let e = AuditEntry {
                    target: format!("{table}/{id}"),
                    ..e.clone()
                };
                audit(c, &e).await
            }

            /// A new token and its audit entry (whose target gains the new id).
            pub(crate) async fn insert_token(
                c: &mut Conn,
                t: &TokenRow,
                e: &AuditEntry,
            ) -> Result<i64, StoreError> {
                let mut tx = c.begin().await?;
                let r = sqlx::query(
                    "INSERT INTO tokens (name, role, vehicles, secret_hash, created_ms, \
                     expires_ms) VALUES ($1, $2, $3, $4, $5, $6) RETURNING id",
                )
                .bind(&t.name)
                .bind(t.role.as_str())
                .bind(&t.vehicles)
                .bind(&t.secret_hash)
                .bind(t.created_ms)
                .bind(t.expires_ms)
                .fetch_one(&mut *tx)
                .await
                .map_err(|e| match e.as_database_error() {
                    Some(d) if d.is_unique_violation() => {
                        StoreError::Duplicate(format!("a live token is already named {:?}", t.name))
                    }
                    _ => StoreError::Database(e),
                })?;
                let id: i64 = r.try_get("id")?;
                audit_made(&mut tx, e, "tokens", id).await?;
                tx.commit().await?;
                Ok(id)
            }

            /// Revokes a live token with its audit entry; its secret's hash, or none when
            /// there is no live token of that id.
            pub(crate) async fn revoke_token(
                c: &mut Conn,
                id: i64,
                at_ms: i64,
                e: &AuditEntry,
            ) -> Result<Option<String>, StoreError> {
                let mut tx = c.begin().await?;
                let r = sqlx::query(
                    "UPDATE tokens SET revoked_ms = $1 WHERE id = $2 AND revoked_ms IS NULL \
                     RETURNING secret_hash",
                )
                .bind(at_ms)
                .bind(id)
                .fetch_optional(&mut *tx)
                .await?;
                let Some(r) = r else {
                    return Ok(None);
                };
                audit(&mut tx, e).await?;
                tx.commit().await?;
                Ok(Some(r.try_get("secret_hash")?))
            }

            /// Every token, revoked ones included, by id.
            pub(crate) async fn tokens(c: &mut Conn) -> Result<Vec<TokenRow>, StoreError> {
                let sql = format!("SELECT {TOKEN_COLUMNS} FROM tokens ORDER BY id");
                let rows = sqlx::query(sqlx::AssertSqlSafe(sql))
                    .fetch_all(&mut *c)
                    .await?;
                rows.iter().map(token).collect()
            }

            /// The token of a secret's hash.
            pub(crate) async fn token_by_hash(
                c: &mut Conn,
                hash: &str,
            ) -> Result<Option<TokenRow>, StoreError> {
                let sql = format!("SELECT {TOKEN_COLUMNS} FROM tokens WHERE secret_hash = $1");
                let row = sqlx::query(sqlx::AssertSqlSafe(sql))
                    .bind(hash)
                    .fetch_optional(&mut *c)
                    .await?;
                row.as_ref().map(token).transpose()
            }

            /// Moves tokens' last use forward (never back: another node may be ahead).
            pub(crate) async fn touch_tokens(
                c: &mut Conn,
                used: &[(i64, i64)],
            ) -> Result<(), StoreError> {
                let mut tx = c.begin().await?;
                for (id, at_ms) in used {
                    sqlx::query(
                        "UPDATE tokens SET last_used_ms = $1 WHERE id = $2 \
                         AND (last_used_ms IS NULL OR last_used_ms < $1)",
                    )
                    .bind(at_ms)
                    .bind(id)
                    .execute(&mut *tx)
                    .await?;
                }
                tx.commit().await?;
                Ok(())
            }

            /// A new silence and its audit entry (whose target gains the new id).
            pub(crate) async fn insert_silence(
                c: &mut Conn,
                s: &SilenceRow,
                e: &AuditEntry,
            ) -> Result<i64, StoreError> {
                let mut tx = c.begin().await?;
                let r = sqlx::query(
                    "INSERT INTO silences (vehicles, kind, actuator, starts_ms, ends_ms, \
                     comment, created_by, created_ms) VALUES ($1, $2, $3, $4, $5, $6, $7, $8) \
                     RETURNING id",
                )
                .bind(s.vehicles.as_str())
                .bind(s.kind.map(|k| k.as_str()))
                .bind(s.actuator.map(i64::from))
                .bind(s.starts_ms)
                .bind(s.ends_ms)
                .bind(&s.comment)
                .bind(&s.created_by)
                .bind(s.created_ms)
                .fetch_one(&mut *tx)
                .await?;
                let id: i64 = r.try_get("id")?;
                audit_made(&mut tx, e, "silences", id).await?;
                tx.commit().await?;
                Ok(id)
            }

            /// Ends a silence not yet over at `at_ms`, with its audit entry; false when it
            /// was over already (or never was).
            pub(crate) async fn end_silence(
                c: &mut Conn,
                id: i64,
                at_ms: i64,
                e: &AuditEntry,
            ) -> Result<bool, StoreError> {
                let mut tx = c.begin().await?;
                let r = sqlx::query(
                    "UPDATE silences SET ended_ms = $1 WHERE id = $2 AND ended_ms IS NULL \
                     AND ends_ms > $1",
                )
                .bind(at_ms)
                .bind(id)
                .execute(&mut *tx)
                .await?;
                if r.rows_affected() == 0 {
                    return Ok(false);
                }
                audit(&mut tx, e).await?;
                tx.commit().await?;
                Ok(true)
            }

            /// The silences not over at `now_ms` (in force, or to come).
            pub(crate) async fn silences(
                c: &mut Conn,
                now_ms: i64,
            ) -> Result<Vec<SilenceRow>, StoreError> {
                let rows = sqlx::query(
                    "SELECT id, vehicles, kind, actuator, starts_ms, ends_ms, comment, \
                     created_by, created_ms, ended_ms FROM silences \
                     WHERE ends_ms > $1 AND (ended_ms IS NULL OR ended_ms > $1) ORDER BY id",
                )
                .bind(now_ms)
                .fetch_all(&mut *c)
                .await?;
                rows.iter()
                    .map(|r| {
                        let id: i64 = r.try_get("id")?;
                        let bad = |reason: String| StoreError::Corrupt {
                            table: "silences",
                            id: id.to_string(),
                            reason,
                        };
                        let vehicles: String = r.try_get("vehicles")?;
                        let kind: Option<String> = r.try_get("kind")?;
                        let actuator: Option<i64> = r.try_get("actuator")?;
                        Ok(SilenceRow {
                            id,
                            vehicles: VehiclePattern::parse(&vehicles)
                                .ok_or_else(|| bad(format!("vehicles {vehicles:?}")))?,
                            kind: kind
                                .map(|k| k.parse().map_err(|e: crate::alarm::UnknownName| bad(e.to_string())))
                                .transpose()?,
                            actuator: actuator
                                .map(|j| u8::try_from(j).map_err(|e| bad(e.to_string())))
                                .transpose()?,
                            starts_ms: r.try_get("starts_ms")?,
                            ends_ms: r.try_get("ends_ms")?,
                            comment: r.try_get("comment")?,
                            created_by: r.try_get("created_by")?,
                            created_ms: r.try_get("created_ms")?,
                            ended_ms: r.try_get("ended_ms")?,
                        })
                    })
                    .collect()
            }

            /// Sets a vehicle's service state with its audit entry; false when there is no
            /// such vehicle.
            pub(crate) async fn set_service(
                c: &mut Conn,
                row: &ServiceRow,
                e: &AuditEntry,
            ) -> Result<bool, StoreError> {
                let mut tx = c.begin().await?;
                let r = sqlx::query(
                    "INSERT INTO vehicle_service (vehicle, state, comment, set_by, since_ms) \
                     SELECT $1, $2, $3, $4, $5 WHERE EXISTS (SELECT 1 FROM vehicles WHERE id = $1) \
                     ON CONFLICT (vehicle) DO UPDATE SET state = excluded.state, \
                     comment = excluded.comment, set_by = excluded.set_by, \
                     since_ms = excluded.since_ms",
                )
                .bind(&row.vehicle)
                .bind(row.state.as_str())
                .bind(&row.comment)
                .bind(&row.set_by)
                .bind(row.since_ms)
                .execute(&mut *tx)
                .await?;
                if r.rows_affected() == 0 {
                    return Ok(false);
                }
                audit(&mut tx, e).await?;
                tx.commit().await?;
                Ok(true)
            }

            /// Every vehicle's service state that is not the default (in service), and those
            /// set back to it.
            pub(crate) async fn services(c: &mut Conn) -> Result<Vec<ServiceRow>, StoreError> {
                let rows = sqlx::query(
                    "SELECT vehicle, state, comment, set_by, since_ms FROM vehicle_service",
                )
                .fetch_all(&mut *c)
                .await?;
                rows.iter()
                    .map(|r| {
                        let vehicle: String = r.try_get("vehicle")?;
                        let state: String = r.try_get("state")?;
                        Ok(ServiceRow {
                            state: ServiceState::parse(&state).ok_or_else(|| {
                                StoreError::Corrupt {
                                    table: "vehicle_service",
                                    id: vehicle.clone(),
                                    reason: format!("unknown state {state:?}"),
                                }
                            })?,
                            vehicle,
                            comment: r.try_get("comment")?,
                            set_by: r.try_get("set_by")?,
                            since_ms: r.try_get("since_ms")?,
                        })
                    })
                    .collect()
            }

            /// A page of the audit trail, newest first.
            pub(crate) async fn audit_page(
                c: &mut Conn,
                q: &AuditQuery,
            ) -> Result<Vec<AuditEntry>, StoreError> {
                let mut b: QueryBuilder<$db> = QueryBuilder::new(
                    "SELECT id, at_ms, actor, role, action, target, detail, outcome \
                     FROM audit WHERE 1 = 1",
                );
                if let Some(a) = &q.actor {
                    b.push(" AND actor = ").push_bind(a.clone());
                }
                if let Some(a) = &q.action {
                    b.push(" AND action = ").push_bind(a.clone());
                }
                match q.target.as_deref() {
                    // A prefix, compared as text (LIKE would read `_` as a wildcard).
                    Some(t) if t.ends_with('/') => {
                        b.push(" AND substr(target, 1, ")
                            .push_bind(t.chars().count() as i32)
                            .push(") = ")
                            .push_bind(t.to_string());
                    }
                    Some(t) => {
                        b.push(" AND target = ").push_bind(t.to_string());
                    }
                    None => {}
                }
                if let Some(s) = q.since_ms {
                    b.push(" AND at_ms >= ").push_bind(s);
                }
                if let Some(id) = q.before_id {
                    b.push(" AND id < ").push_bind(id);
                }
                b.push(" ORDER BY id DESC LIMIT ").push_bind(q.limit);
                let rows = b.build().fetch_all(&mut *c).await?;
                rows.iter()
                    .map(|r| {
                        let id: i64 = r.try_get("id")?;
                        let role: Option<String> = r.try_get("role")?;
                        Ok(AuditEntry {
                            id,
                            at_ms: r.try_get("at_ms")?,
                            actor: r.try_get("actor")?,
                            role: role.map(|n| role_of("audit", id, &n)).transpose()?,
                            action: r.try_get("action")?,
                            target: r.try_get("target")?,
                            detail: r.try_get("detail")?,
                            outcome: outcome_of(id, r.try_get("outcome")?)?,
                        })
                    })
                    .collect()
            }
        }
    };
}

access!(sqlite, sqlx::Sqlite);
access!(postgres, sqlx::Postgres);
