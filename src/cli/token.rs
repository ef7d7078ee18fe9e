//! `token create|list|revoke --db URL`: named operator tokens straight in the database, for
//! the first admin and for scripts. A running server reads the same table: it knows a token
//! made here at its first use, and a revocation within a second. Each change is audited as
//! the actor `cli`.

use super::CliError;
use crate::api::tokens::{NewToken, TokenInfo, validate};
use crate::server::access::{AuditEntry, Outcome, Role, Scope, Tokens, now_ms};
use crate::server::store::{DEFAULT_POOL_SIZE, Database, Store};
use clap::{Args, Subcommand};

/// The audit's actor for changes made with this command.
pub const CLI_ACTOR: &str = "cli";

#[derive(Args, Debug)]
pub struct TokenArgs {
    /// The database: a SQLite file, sqlite://PATH, or postgres://USER@HOST:PORT/DB.
    #[arg(
        long,
        env = "UGV_FDI_DB",
        hide_env_values = true,
        default_value = "ugv-fdi.db",
        global = true
    )]
    pub db: Database,
    #[command(subcommand)]
    pub command: TokenCommand,
}

#[derive(Subcommand, Debug)]
pub enum TokenCommand {
    /// Make a token and print its secret (shown this once) on stdout.
    Create {
        /// Who holds it: 1 to 64 of A-Z a-z 0-9 _ . @ -.
        #[arg(long)]
        name: String,
        /// viewer, operator or admin.
        #[arg(long, value_parser = parse_role)]
        role: Role,
        /// Only vehicles whose id starts with this.
        #[arg(long)]
        vehicles: Option<String>,
        /// When it stops working (RFC 3339 UTC).
        #[arg(long)]
        expires_at: Option<String>,
    },
    /// The live tokens, without their secrets.
    List,
    /// Revoke a token by id.
    Revoke {
        /// The token's id (`token list`).
        id: i64,
    },
}

fn parse_role(s: &str) -> Result<Role, String> {
    Role::parse(s).ok_or_else(|| format!("{s:?} is not viewer, operator or admin"))
}

fn entry(action: &str, target: String, detail: serde_json::Value) -> AuditEntry {
    AuditEntry {
        id: 0,
        at_ms: now_ms(),
        actor: CLI_ACTOR.into(),
        role: Some(Role::Admin),
        action: action.into(),
        target,
        detail: Some(detail.to_string()),
        outcome: Outcome::Ok,
    }
}

pub fn token(a: TokenArgs) -> Result<(), CliError> {
    super::serve::init_logging_quiet();
    let store_error = |source| CliError::Store {
        database: a.db.clone(),
        source,
    };
    super::runtime()?.block_on(async {
        let store = Store::open(&a.db, DEFAULT_POOL_SIZE.min(2))
            .await
            .map_err(store_error)?;
        let tokens = Tokens::load(store.clone()).await.map_err(store_error)?;
        let done = match a.command {
            TokenCommand::Create {
                name,
                role,
                vehicles,
                expires_at,
            } => {
                let asked = NewToken {
                    name,
                    role,
                    vehicles,
                    expires_at,
                };
                let mut row = validate(asked, &Scope::all(), now_ms())
                    .map_err(|e| CliError::Usage(e.to_string()))?;
                let secret = crate::api::extract::new_token()
                    .map_err(|e| CliError::Usage(e.to_string()))?;
                row.secret_hash = crate::api::extract::hash_token(&secret);
                let detail = serde_json::json!({"name": row.name, "role": row.role, "vehicles": row.vehicles});
                let made = tokens
                    .create(row, &entry("create_token", "tokens".into(), detail))
                    .await
                    .map_err(store_error)?;
                eprintln!(
                    "token {} ({} {}): its secret, shown this once:",
                    made.id, made.name, made.role
                );
                println!("{secret}");
                Ok(())
            }
            TokenCommand::List => {
                let rows = tokens.list().await.map_err(store_error)?;
                println!("{:>4}  {:<20} {:<8} {:<16} {:<24} LAST USED", "ID", "NAME", "ROLE", "VEHICLES", "EXPIRES");
                for r in &rows {
                    let t = TokenInfo::from(r);
                    println!(
                        "{:>4}  {:<20} {:<8} {:<16} {:<24} {}",
                        t.id,
                        t.name,
                        t.role.as_str(),
                        t.vehicles.as_deref().unwrap_or("*"),
                        t.expires_at.as_deref().unwrap_or("never"),
                        t.last_used_at.as_deref().unwrap_or("never")
                    );
                }
                Ok(())
            }
            TokenCommand::Revoke { id } => {
                let e = entry("revoke_token", format!("tokens/{id}"), serde_json::json!({}));
                if tokens.revoke(id, &e).await.map_err(store_error)? {
                    eprintln!("token {id} revoked");
                    Ok(())
                } else {
                    Err(CliError::Usage(format!("no live token {id}")))
                }
            }
        };
        store.close().await;
        done
    })
}
