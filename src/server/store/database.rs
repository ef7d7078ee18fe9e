//! Where the store lives: the `--db` argument.

use std::fmt;
use std::path::PathBuf;
use std::str::FromStr;

/// A database the store opens: a SQLite file (the embedded default) or a PostgreSQL server.
#[derive(Clone, PartialEq, Eq)]
pub enum Database {
    /// A SQLite file, created if missing.
    Sqlite(PathBuf),
    /// A PostgreSQL connection URL (`postgres://USER[:PASSWORD]@HOST[:PORT]/DB[?OPTIONS]`).
    Postgres(String),
}

/// A `--db` value that names no database.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("--db {0:?}: expected a file path, sqlite://PATH or postgres://USER@HOST:PORT/DB")]
pub struct InvalidDatabase(String);

impl FromStr for Database {
    type Err = InvalidDatabase;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let invalid = || InvalidDatabase(s.to_string());
        if s.starts_with("postgres://") || s.starts_with("postgresql://") {
            return Ok(Database::Postgres(s.to_string()));
        }
        let path = match s.strip_prefix("sqlite://") {
            Some(p) => p,
            None if s.contains("://") => return Err(invalid()),
            None => s,
        };
        if path.is_empty() {
            return Err(invalid());
        }
        Ok(Database::Sqlite(PathBuf::from(path)))
    }
}

/// Which of the two databases the store is on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    /// SQLite, the embedded default.
    Sqlite,
    /// PostgreSQL.
    Postgres,
}

impl Backend {
    /// Its name, as metrics, logs and `/healthz` spell it.
    pub fn as_str(self) -> &'static str {
        match self {
            Backend::Sqlite => "sqlite",
            Backend::Postgres => "postgres",
        }
    }
}

impl fmt::Display for Backend {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl Database {
    /// The backend it is on.
    pub fn backend(&self) -> Backend {
        match self {
            Database::Sqlite(_) => Backend::Sqlite,
            Database::Postgres(_) => Backend::Postgres,
        }
    }
}

/// The URL with its password replaced, fit for logs.
impl fmt::Display for Database {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Database::Sqlite(p) => write!(f, "sqlite://{}", p.display()),
            Database::Postgres(url) => f.write_str(&redact_password(url)),
        }
    }
}

impl fmt::Debug for Database {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Database({self})")
    }
}

fn redact_password(url: &str) -> String {
    let Some((scheme, rest)) = url.split_once("://") else {
        return url.to_string();
    };
    let authority_end = rest.find(['/', '?']).unwrap_or(rest.len());
    let (authority, tail) = rest.split_at(authority_end);
    match authority.rsplit_once('@') {
        Some((userinfo, host)) => match userinfo.split_once(':') {
            Some((user, _)) => format!("{scheme}://{user}:***@{host}{tail}"),
            None => url.to_string(),
        },
        None => url.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_paths_sqlite_and_postgres_urls() {
        let db = |s: &str| s.parse::<Database>();
        assert_eq!(db("fleet.db"), Ok(Database::Sqlite("fleet.db".into())));
        assert_eq!(
            db("sqlite:///var/lib/fleet.db"),
            Ok(Database::Sqlite("/var/lib/fleet.db".into()))
        );
        assert_eq!(
            db("postgres://fdi@db:5432/fleet"),
            Ok(Database::Postgres("postgres://fdi@db:5432/fleet".into()))
        );
        assert!(matches!(
            db("postgresql://db/fleet"),
            Ok(Database::Postgres(_))
        ));
        assert!(db("mysql://db/fleet").is_err());
        assert!(db("").is_err());
        assert!(db("sqlite://").is_err());
    }

    #[test]
    fn display_hides_the_password() {
        let db: Database = "postgres://fdi:s3cret@db:5432/fleet?sslmode=require"
            .parse()
            .unwrap();
        assert_eq!(
            db.to_string(),
            "postgres://fdi:***@db:5432/fleet?sslmode=require"
        );
        assert!(!format!("{db:?}").contains("s3cret"));
        let db: Database = "postgres://fdi@db/fleet".parse().unwrap();
        assert_eq!(db.to_string(), "postgres://fdi@db/fleet");
        assert_eq!(
            "x.db".parse::<Database>().unwrap().to_string(),
            "sqlite://x.db"
        );
    }
}
