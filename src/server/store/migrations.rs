//! The embedded migrations of each backend, and what a database has applied of them: what
//! `ugv-fdi migrate` shows before anything changes.

use super::{Database, Pool, Store, StoreError};
use sqlx::migrate::{Migration, MigrationType, Migrator};
use sqlx::{AssertSqlSafe, Row, SqlSafeStr};
use std::sync::LazyLock;

/// A backend's migration files, in the binary: (file name, text).
type Files = &'static [(&'static str, &'static str)];

/// The files of `migrations/<dir>`, listed by name: a file added there and not here fails
/// the test `the_embedded_migrations_are_the_directorys`.
macro_rules! files_of {
    ($dir:literal: $($file:literal),+ $(,)?) => {
        &[$((
            $file,
            include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/migrations/", $dir, "/", $file)),
        )),+]
    };
}

const SQLITE_FILES: Files = files_of!("sqlite":
    "0001_init.sql",
    "0002_seq_counter.sql",
    "0003_alarm_traces.sql",
    "0004_stream_marks.sql",
    "0005_cluster_name.sql",
    "0006_alarm_size.sql",
    "0007_detector_snapshots.sql",
    "0008_friction_history.sql",
    "0009_tokens_audit.sql",
    "0010_alarm_remarks.sql",
    "0011_silences.sql",
    "0012_vehicle_service.sql",
);
const POSTGRES_FILES: Files = files_of!("postgres":
    "0001_init.sql",
    "0002_alarm_traces.sql",
    "0003_stream_marks.sql",
    "0004_cluster_name.sql",
    "0005_alarm_size.sql",
    "0006_detector_snapshots.sql",
    "0007_friction_history.sql",
    "0008_tokens_audit.sql",
    "0009_alarm_remarks.sql",
    "0010_silences.sql",
    "0011_vehicle_service.sql",
);

// Built at run time, not by `sqlx::migrate!`: the macro needs sqlx's drivers (SQLite's C
// source among them) compiled a second time, for the compiler, which was minutes of every
// fresh build. Read as sqlx reads a directory (version, description, checksum, the
// `-- no-transaction` opt-out), so that databases migrated by either agree.
static SQLITE: LazyLock<Migrator> = LazyLock::new(|| migrator(SQLITE_FILES));
static POSTGRES: LazyLock<Migrator> = LazyLock::new(|| migrator(POSTGRES_FILES));

fn migrator(files: Files) -> Migrator {
    let migrations = files
        .iter()
        .map(|&(name, sql)| {
            let (version, rest) = name.split_once('_').expect("<version>_<description>.sql");
            let migration_type = MigrationType::from_filename(rest);
            Migration::new(
                version.parse().expect("an integer version"),
                rest.trim_end_matches(migration_type.suffix())
                    .replace('_', " ")
                    .into(),
                migration_type,
                AssertSqlSafe(sql).into_sql_str(),
                sql.starts_with("-- no-transaction"),
            )
        })
        .collect();
    Migrator::with_migrations(migrations)
}

/// Where a database stands with one migration.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MigrationState {
    /// Applied, and the same text as this build's.
    Applied,
    /// Not applied yet: it would run at the next start (or `migrate --apply`).
    Pending,
    /// Applied, but its text differs from this build's: the server refuses to start.
    Changed,
    /// Applied by a newer build (this build does not know it): the server refuses to start.
    Unknown,
    /// Started and failed: the schema needs a person.
    Failed,
}

impl MigrationState {
    /// How `migrate` prints it.
    pub fn as_str(self) -> &'static str {
        match self {
            MigrationState::Applied => "applied",
            MigrationState::Pending => "pending",
            MigrationState::Changed => "changed since applied",
            MigrationState::Unknown => "applied by a newer build",
            MigrationState::Failed => "failed",
        }
    }
}

/// One migration and where the database stands with it.
#[derive(Debug, Clone)]
pub struct MigrationStatus {
    /// Its version (the file's number).
    pub version: i64,
    /// Its description (the file's name).
    pub description: String,
    /// Where the database stands.
    pub state: MigrationState,
    /// Its SQL, as this build would run it (empty for [`MigrationState::Unknown`]).
    pub sql: String,
}

fn migrator_of(db: &Database) -> &'static Migrator {
    match db {
        Database::Sqlite(_) => &SQLITE,
        Database::Postgres(_) => &POSTGRES,
    }
}

fn status(m: &Migration, state: MigrationState) -> MigrationStatus {
    MigrationStatus {
        version: m.version,
        description: m.description.to_string(),
        state,
        sql: m.sql.as_str().to_string(),
    }
}

/// Every migration of this build for `db`'s backend, as pending: what a new database gets.
pub fn planned_migrations(db: &Database) -> Vec<MigrationStatus> {
    migrator_of(db)
        .iter()
        .map(|m| status(m, MigrationState::Pending))
        .collect()
}

impl Store {
    fn migrator(&self) -> &'static Migrator {
        match self.pool {
            Pool::Sqlite(_) => &SQLITE,
            Pool::Postgres(_) => &POSTGRES,
        }
    }

    /// Applies every pending migration (each in its own transaction, under sqlx's lock).
    pub async fn migrate(&self) -> Result<(), StoreError> {
        match &self.pool {
            Pool::Sqlite(p) => SQLITE.run(p).await?,
            Pool::Postgres(p) => POSTGRES.run(p).await?,
        }
        Ok(())
    }

    /// Every migration of this build and of the database, by version; reads only.
    pub async fn migrations(&self) -> Result<Vec<MigrationStatus>, StoreError> {
        let applied = self.applied().await?;
        let mut out: Vec<MigrationStatus> = self
            .migrator()
            .iter()
            .map(|m| {
                let state = match applied.iter().find(|a| a.0 == m.version) {
                    None => MigrationState::Pending,
                    Some((_, _, false)) => MigrationState::Failed,
                    Some((_, sum, true)) if sum.as_slice() != &*m.checksum => {
                        MigrationState::Changed
                    }
                    Some(_) => MigrationState::Applied,
                };
                status(m, state)
            })
            .collect();
        for (version, _, _) in &applied {
            if !self.migrator().version_exists(*version) {
                out.push(MigrationStatus {
                    version: *version,
                    description: String::new(),
                    state: MigrationState::Unknown,
                    sql: String::new(),
                });
            }
        }
        out.sort_by_key(|m| m.version);
        Ok(out)
    }

    /// (version, checksum, success) of every applied migration; none when sqlx's table does
    /// not exist yet (reading must not create it).
    async fn applied(&self) -> Result<Vec<(i64, Vec<u8>, bool)>, StoreError> {
        const PRESENT_SQLITE: &str = "SELECT COUNT(*) > 0 AS present FROM sqlite_master \
                                      WHERE type = 'table' AND name = '_sqlx_migrations'";
        const PRESENT_POSTGRES: &str =
            "SELECT to_regclass('_sqlx_migrations') IS NOT NULL AS present";
        const APPLIED: &str =
            "SELECT version, checksum, success FROM _sqlx_migrations ORDER BY version";
        macro_rules! read {
            ($pool:expr, $present:expr) => {{
                let mut c = self.acquire($pool).await?;
                let present: bool = sqlx::query($present)
                    .fetch_one(&mut *c)
                    .await?
                    .try_get("present")?;
                if !present {
                    return Ok(Vec::new());
                }
                let rows = sqlx::query(APPLIED).fetch_all(&mut *c).await?;
                rows.iter()
                    .map(|r| {
                        Ok((
                            r.try_get("version")?,
                            r.try_get("checksum")?,
                            r.try_get("success")?,
                        ))
                    })
                    .collect()
            }};
        }
        match &self.pool {
            Pool::Sqlite(p) => read!(p, PRESENT_SQLITE),
            Pool::Postgres(p) => read!(p, PRESENT_POSTGRES),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The embedded migrations are the directory's, file for file, as sqlx itself reads a
    /// directory: the same versions, descriptions, checksums and transaction choice.
    #[tokio::test]
    async fn the_embedded_migrations_are_the_directorys() {
        for (dir, ours) in [("sqlite", &*SQLITE), ("postgres", &*POSTGRES)] {
            let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("migrations")
                .join(dir);
            let theirs = Migrator::new(path).await.unwrap();
            let key = |m: &Migration| {
                (
                    m.version,
                    m.description.to_string(),
                    m.migration_type,
                    m.checksum.to_vec(),
                    m.no_tx,
                    m.sql.as_str().to_string(),
                )
            };
            let ours: Vec<_> = ours.iter().map(key).collect();
            let theirs: Vec<_> = theirs.iter().map(key).collect();
            assert_eq!(ours, theirs, "migrations/{dir}");
            assert!(ours.len() >= 4);
        }
    }
}
