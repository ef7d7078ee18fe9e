//! `migrate`: what the database's schema lacks, before anything changes; `--apply` applies it.
//! The server applies pending migrations at start unless `serve --no-migrate`.

use super::CliError;
use crate::server::store::{
    DEFAULT_POOL_SIZE, Database, MigrationState, MigrationStatus, Store, planned_migrations,
};
use clap::Args;

#[derive(Args, Debug)]
pub struct MigrateArgs {
    /// The database: a SQLite file, sqlite://PATH, or postgres://USER@HOST:PORT/DB.
    #[arg(
        long,
        env = "UGV_FDI_DB",
        hide_env_values = true,
        default_value = "ugv-fdi.db"
    )]
    pub db: Database,
    /// Apply the pending migrations (without it, nothing is written).
    #[arg(long)]
    pub apply: bool,
    /// Print the SQL of each pending migration.
    #[arg(long)]
    pub sql: bool,
}

fn print(db: &Database, list: &[MigrationStatus], with_sql: bool) {
    println!("database {db}");
    for m in list {
        println!(
            "  {:>4}  {:<24} {}",
            m.version,
            m.description,
            m.state.as_str()
        );
        if with_sql && m.state == MigrationState::Pending {
            for line in m.sql.lines() {
                println!("        | {line}");
            }
        }
    }
}

pub fn migrate(a: &MigrateArgs) -> Result<(), CliError> {
    super::serve::init_logging_quiet();
    let store_error = |source| CliError::Store {
        database: a.db.clone(),
        source,
    };
    // Looking must not create: a missing SQLite file has every migration pending.
    if let Database::Sqlite(path) = &a.db
        && !a.apply
        && !path.exists()
    {
        print(&a.db, &planned_migrations(&a.db), a.sql);
        println!("the file does not exist: `--apply` (or the server's start) creates it");
        return Ok(());
    }
    super::runtime()?.block_on(async {
        let store = Store::connect(&a.db, DEFAULT_POOL_SIZE.min(2))
            .await
            .map_err(store_error)?;
        let before = store.migrations().await.map_err(store_error)?;
        print(&a.db, &before, a.sql);
        let count = |state| before.iter().filter(|m| m.state == state).count();
        if before
            .iter()
            .any(|m| !matches!(m.state, MigrationState::Applied | MigrationState::Pending))
        {
            store.close().await;
            return Err(CliError::MigrationMismatch);
        }
        let pending = count(MigrationState::Pending);
        match (pending, a.apply) {
            (0, _) => println!("up to date"),
            (n, false) => println!(
                "{n} pending: `ugv-fdi migrate --apply` applies them (so does `serve` at start, unless --no-migrate)"
            ),
            (n, true) => {
                store.migrate().await.map_err(store_error)?;
                println!("applied {n}");
            }
        }
        store.close().await;
        Ok(())
    })
}
