//! Throw-away databases for tests and benchmarks: a SQLite file in a directory of its own, or
//! a PostgreSQL database created on the server named by `UGV_FDI_TEST_POSTGRES` (default
//! `postgres://postgres@127.0.0.1:5432/postgres`, used only to create and drop it). Each is
//! removed when dropped, so that tests run in parallel and leave nothing behind.

use super::{Backend, Database};
use sqlx::{Connection, PgConnection, SqliteConnection};
use std::path::PathBuf;
use std::sync::atomic::{AtomicU32, Ordering::Relaxed};

/// The environment variable naming the PostgreSQL server for tests.
pub const TEST_POSTGRES_ENV: &str = "UGV_FDI_TEST_POSTGRES";
const DEFAULT_ADMIN: &str = "postgres://postgres@127.0.0.1:5432/postgres";

/// A database that exists until this is dropped.
#[derive(Debug)]
pub struct ScratchDatabase {
    database: Database,
    cleanup: Cleanup,
}

#[derive(Debug)]
enum Cleanup {
    Directory(PathBuf),
    Postgres { admin: String, name: String },
}

/// Why a scratch PostgreSQL database could not be made.
#[derive(Debug, thiserror::Error)]
#[error("PostgreSQL at {admin}: {source}")]
pub struct ScratchError {
    admin: String,
    source: sqlx::Error,
}

static COUNTER: AtomicU32 = AtomicU32::new(0);

/// A name unique to this process and call, from a label.
fn unique(label: &str) -> String {
    let clean: String = label
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() {
                c.to_ascii_lowercase()
            } else {
                '_'
            }
        })
        .take(32)
        .collect();
    format!(
        "ugv_fdi_{clean}_{}_{}",
        std::process::id(),
        COUNTER.fetch_add(1, Relaxed)
    )
}

/// The URL of `admin` with its database replaced by `name`.
fn with_database(admin: &str, name: &str) -> String {
    let (base, query) = match admin.split_once('?') {
        Some((b, q)) => (b, Some(q)),
        None => (admin, None),
    };
    let authority_start = base.find("://").map_or(0, |i| i + 3);
    let path_start = base[authority_start..]
        .find('/')
        .map_or(base.len(), |i| authority_start + i);
    let mut url = format!("{}/{name}", &base[..path_start]);
    if let Some(q) = query {
        url.push('?');
        url.push_str(q);
    }
    url
}

impl ScratchDatabase {
    /// A SQLite file in a fresh directory.
    pub fn sqlite(label: &str) -> Self {
        let dir = std::env::temp_dir().join(unique(label));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("a scratch directory");
        Self {
            database: Database::Sqlite(dir.join("store.db")),
            cleanup: Cleanup::Directory(dir),
        }
    }

    /// A fresh, empty PostgreSQL database.
    pub async fn postgres(label: &str) -> Result<Self, ScratchError> {
        let admin = std::env::var(TEST_POSTGRES_ENV).unwrap_or_else(|_| DEFAULT_ADMIN.to_string());
        let name = unique(label);
        let fail = |source| ScratchError {
            admin: Database::Postgres(admin.clone()).to_string(),
            source,
        };
        let mut c = PgConnection::connect(&admin).await.map_err(fail)?;
        // The name is ours (ASCII letters, digits and underscores): no quoting needed.
        sqlx::query(sqlx::AssertSqlSafe(format!("CREATE DATABASE {name}")))
            .execute(&mut c)
            .await
            .map_err(fail)?;
        let _ = c.close().await;
        Ok(Self {
            database: Database::Postgres(with_database(&admin, &name)),
            cleanup: Cleanup::Postgres { admin, name },
        })
    }

    /// A scratch database for a test, or `None` (after a loud SKIPPED line) when the backend
    /// is PostgreSQL and no server answers. Under `CI=true` an unreachable server fails the
    /// test instead: CI must run both halves.
    pub async fn for_test(backend: Backend, label: &str) -> Option<Self> {
        match backend {
            Backend::Sqlite => Some(Self::sqlite(label)),
            Backend::Postgres => match Self::postgres(label).await {
                Ok(db) => Some(db),
                Err(e) if std::env::var("CI").as_deref() == Ok("true") => {
                    panic!("CI=true and the PostgreSQL half cannot run: {e}")
                }
                Err(e) => {
                    eprintln!(
                        "\n******** SKIPPED {label} on PostgreSQL: {e} (set {TEST_POSTGRES_ENV}) ********\n"
                    );
                    None
                }
            },
        }
    }

    /// The database, for `--db` or [`super::Store::open`].
    pub fn database(&self) -> &Database {
        &self.database
    }
}

/// `mod NAME { sqlite, postgres }` for each `async fn NAME(Database)` named: two tests, each
/// on a scratch database of its own (the PostgreSQL one SKIPPED or failed as
/// [`ScratchDatabase::for_test`] says).
#[macro_export]
macro_rules! on_both_backends {
    ($($name:ident),* $(,)?) => {$(
        mod $name {
            #[::tokio::test(flavor = "multi_thread", worker_threads = 2)]
            async fn sqlite() {
                $crate::server::store::scratch::run_on(
                    $crate::server::store::Backend::Sqlite,
                    stringify!($name),
                    super::$name,
                )
                .await
            }
            #[::tokio::test(flavor = "multi_thread", worker_threads = 2)]
            async fn postgres() {
                $crate::server::store::scratch::run_on(
                    $crate::server::store::Backend::Postgres,
                    stringify!($name),
                    super::$name,
                )
                .await
            }
        }
    )*};
}

/// Runs `test` on a scratch database of `backend`, then drops the database.
pub async fn run_on<F, Fut>(backend: Backend, label: &str, test: F)
where
    F: FnOnce(Database) -> Fut,
    Fut: Future<Output = ()>,
{
    let Some(scratch) = ScratchDatabase::for_test(backend, label).await else {
        return;
    };
    // A test that hangs fails instead, so that CI ends.
    if tokio::time::timeout(TEST_LIMIT, test(scratch.database().clone()))
        .await
        .is_err()
    {
        panic!("{label} on {backend}: still running after {TEST_LIMIT:?}");
    }
}

/// The longest a test on a scratch database may run.
const TEST_LIMIT: std::time::Duration = std::time::Duration::from_secs(300);

/// Runs SQL the store has no operation for, on its own connection (test set-up: triggers,
/// forged rows). Several statements may be separated by semicolons.
pub async fn execute(db: &Database, sql: &str) -> Result<(), sqlx::Error> {
    let sql = sqlx::AssertSqlSafe(sql.to_string());
    match db {
        Database::Sqlite(path) => {
            let mut c = SqliteConnection::connect(&sqlite_url(path)).await?;
            sqlx::raw_sql(sql).execute(&mut c).await?;
            c.close().await
        }
        Database::Postgres(url) => {
            let mut c = PgConnection::connect(url).await?;
            sqlx::raw_sql(sql).execute(&mut c).await?;
            c.close().await
        }
    }
}

fn sqlite_url(path: &std::path::Path) -> String {
    format!("sqlite://{}", path.display())
}

/// Another client holding what every alarm commit needs (SQLite: the write lock;
/// PostgreSQL: the seq counter row), until [`WriteLock::release`]: a stalled database.
pub enum WriteLock {
    /// `BEGIN IMMEDIATE` held.
    Sqlite(SqliteConnection),
    /// `SELECT … FOR UPDATE` of the counter row held.
    Postgres(PgConnection),
}

impl WriteLock {
    /// Takes the lock.
    pub async fn take(db: &Database) -> Result<Self, sqlx::Error> {
        Ok(match db {
            Database::Sqlite(path) => {
                let mut c = SqliteConnection::connect(&sqlite_url(path)).await?;
                sqlx::raw_sql("BEGIN IMMEDIATE").execute(&mut c).await?;
                WriteLock::Sqlite(c)
            }
            Database::Postgres(url) => {
                let mut c = PgConnection::connect(url).await?;
                sqlx::raw_sql("BEGIN; SELECT last FROM alarm_seq WHERE id = 1 FOR UPDATE")
                    .execute(&mut c)
                    .await?;
                WriteLock::Postgres(c)
            }
        })
    }

    /// Ends the other client's transaction.
    pub async fn release(self) -> Result<(), sqlx::Error> {
        match self {
            WriteLock::Sqlite(mut c) => {
                sqlx::raw_sql("COMMIT").execute(&mut c).await?;
                c.close().await
            }
            WriteLock::Postgres(mut c) => {
                sqlx::raw_sql("COMMIT").execute(&mut c).await?;
                c.close().await
            }
        }
    }
}

impl Drop for ScratchDatabase {
    fn drop(&mut self) {
        match &self.cleanup {
            Cleanup::Directory(dir) => {
                let _ = std::fs::remove_dir_all(dir);
            }
            Cleanup::Postgres { admin, name } => {
                // Drop may run inside a runtime (or while unwinding): drop the database from a
                // thread of its own with a runtime of its own. FORCE ends connections still open.
                let (admin, name) = (admin.clone(), name.clone());
                let dropped = std::thread::spawn(move || {
                    let rt = tokio::runtime::Builder::new_current_thread()
                        .enable_all()
                        .build()?;
                    rt.block_on(async {
                        let mut c = PgConnection::connect(&admin).await?;
                        sqlx::query(sqlx::AssertSqlSafe(format!(
                            "DROP DATABASE IF EXISTS {name} WITH (FORCE)"
                        )))
                        .execute(&mut c)
                        .await?;
                        c.close().await
                    })
                    .map_err(std::io::Error::other)
                })
                .join();
                if !matches!(dropped, Ok(Ok(()))) {
                    eprintln!("scratch database {} was not dropped", self.database);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replaces_the_database_of_a_url() {
        assert_eq!(
            with_database("postgres://postgres@127.0.0.1:5432/postgres", "x"),
            "postgres://postgres@127.0.0.1:5432/x"
        );
        assert_eq!(
            with_database("postgres://u:p@h/db?sslmode=disable", "x"),
            "postgres://u:p@h/x?sslmode=disable"
        );
        assert_eq!(
            with_database("postgres://h:5432", "x"),
            "postgres://h:5432/x"
        );
    }

    #[test]
    fn names_are_unique_and_plain() {
        let a = unique("Mixed-Case label!");
        let b = unique("Mixed-Case label!");
        assert_ne!(a, b);
        assert!(a.starts_with("ugv_fdi_mixed_case_label__"));
        assert!(a.chars().all(|c| c.is_ascii_alphanumeric() || c == '_'));
        assert!(a.len() < 64, "PostgreSQL truncates identifiers at 63 bytes");
    }
}
