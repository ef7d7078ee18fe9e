//! Who may do what: named operator tokens, each with a role and a vehicle scope, held in
//! memory for the request path and kept in the store; and the audit entries that record what
//! operators did and were refused. The bootstrap admin (`serve --admin-token`) is a token
//! with no row, named `bootstrap`.
//!
//! The tokens table is shared: by the nodes of a cluster, and by `ugv-fdi token` beside a
//! running server. Each server reloads it once a second, so a token made elsewhere is known at
//! once (a miss asks the store) and a revocation made elsewhere reaches it within a second,
//! closing its sockets of that token.

use super::clock;
pub use super::records::{AuditEntry, Outcome, Role, TokenRow};
use super::store::{Store, StoreError};
use std::collections::HashMap;
use std::sync::atomic::{AtomicI64, Ordering::Relaxed};
use std::sync::{Arc, RwLock};
use std::time::Duration;
use tokio_util::sync::CancellationToken;

/// The name the bootstrap admin token acts as.
pub const BOOTSTRAP: &str = "bootstrap";

/// The vehicles a token sees and acts on: those whose id starts with a prefix, or all.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Scope(Option<String>);

impl Scope {
    /// Every vehicle.
    pub fn all() -> Self {
        Scope(None)
    }

    /// The vehicles whose id starts with `prefix` (every vehicle when it is empty).
    pub fn prefix(prefix: Option<String>) -> Self {
        Scope(prefix.filter(|p| !p.is_empty()))
    }

    /// Whether the token sees vehicle `id`.
    pub fn admits(&self, id: &str) -> bool {
        self.0.as_deref().is_none_or(|p| id.starts_with(p))
    }

    /// The prefix, when the scope is not every vehicle.
    pub fn as_prefix(&self) -> Option<&str> {
        self.0.as_deref()
    }
}

/// Who makes a request: a named token or the bootstrap admin.
#[derive(Debug, Clone)]
pub struct Caller {
    /// The token's name, or [`BOOTSTRAP`].
    pub name: String,
    /// Its role.
    pub role: Role,
    /// The vehicles it sees.
    pub scope: Scope,
    /// The token's id; none for the bootstrap admin.
    pub token: Option<i64>,
    /// Cancelled when the token is revoked: its open sockets close.
    pub revoked: CancellationToken,
}

impl Caller {
    /// The bootstrap admin (`--admin-token`, or any request in development mode).
    pub fn bootstrap() -> Self {
        Caller {
            name: BOOTSTRAP.into(),
            role: Role::Admin,
            scope: Scope::all(),
            token: None,
            revoked: CancellationToken::new(),
        }
    }

    /// Whether this is the bootstrap admin.
    pub fn is_bootstrap(&self) -> bool {
        self.token.is_none()
    }
}

/// The actor of a request without a valid token.
pub const ANONYMOUS: &str = "anonymous";

/// What a presented token is.
#[derive(Debug)]
pub enum Lookup {
    /// A live token: its caller.
    Valid(Caller),
    /// A token past its `expires_at`.
    Expired,
    /// A revoked token.
    Revoked,
    /// No token of ours.
    Unknown,
}

/// A token held in memory.
#[derive(Debug)]
struct Held {
    row: TokenRow,
    revoked: CancellationToken,
    /// When it was last used, ms; written to the store when it is ahead of `flushed_ms`.
    used_ms: AtomicI64,
    flushed_ms: AtomicI64,
}

impl Held {
    fn new(row: TokenRow) -> Arc<Self> {
        let used = row.last_used_ms.unwrap_or(i64::MIN);
        let revoked = CancellationToken::new();
        if row.revoked_ms.is_some() {
            revoked.cancel();
        }
        Arc::new(Held {
            row,
            revoked,
            used_ms: AtomicI64::new(used),
            flushed_ms: AtomicI64::new(used),
        })
    }
}

/// Every named token, by the hash of its secret, as the request path reads them.
#[derive(Debug)]
pub struct Tokens {
    store: Store,
    by_hash: RwLock<HashMap<String, Arc<Held>>>,
}

/// How often tokens' last use is written, and the table reloaded.
pub const REFRESH_EVERY: Duration = Duration::from_secs(1);

impl Tokens {
    /// Every token of the store, revoked ones included (so that they answer "revoked").
    pub async fn load(store: Store) -> Result<Arc<Self>, StoreError> {
        let tokens = Arc::new(Tokens {
            store,
            by_hash: RwLock::new(HashMap::new()),
        });
        tokens.reload().await?;
        Ok(tokens)
    }

    fn read(&self) -> std::sync::RwLockReadGuard<'_, HashMap<String, Arc<Held>>> {
        self.by_hash.read().unwrap_or_else(|e| e.into_inner())
    }

    fn write(&self) -> std::sync::RwLockWriteGuard<'_, HashMap<String, Arc<Held>>> {
        self.by_hash.write().unwrap_or_else(|e| e.into_inner())
    }

    /// What the token with this secret hash is, at `now_ms`; a use of a valid token is noted.
    pub async fn lookup(&self, hash: &str, now_ms: i64) -> Result<Lookup, StoreError> {
        let held = self.read().get(hash).cloned();
        let held = match held {
            Some(h) => h,
            // Another node, or `ugv-fdi token`, may have made it a moment ago.
            None => match self.store.token_by_hash(hash).await? {
                Some(row) => self.hold(row),
                None => return Ok(Lookup::Unknown),
            },
        };
        if held.revoked.is_cancelled() {
            return Ok(Lookup::Revoked);
        }
        if held.row.expires_ms.is_some_and(|e| e <= now_ms) {
            return Ok(Lookup::Expired);
        }
        held.used_ms.fetch_max(now_ms, Relaxed);
        Ok(Lookup::Valid(Caller {
            name: held.row.name.clone(),
            role: held.row.role,
            scope: Scope::prefix(held.row.vehicles.clone()),
            token: Some(held.row.id),
            revoked: held.revoked.clone(),
        }))
    }

    /// Holds a row (the store's word on revocation wins over an older one here).
    fn hold(&self, row: TokenRow) -> Arc<Held> {
        let mut map = self.write();
        if let Some(h) = map.get(&row.secret_hash) {
            if row.revoked_ms.is_some() {
                h.revoked.cancel();
            }
            return h.clone();
        }
        let h = Held::new(row);
        map.insert(h.row.secret_hash.clone(), h.clone());
        h
    }

    /// A new token, stored with its audit entry in one transaction.
    pub async fn create(&self, row: TokenRow, audit: &AuditEntry) -> Result<TokenRow, StoreError> {
        let id = self.store.insert_token(&row, audit).await?;
        let row = TokenRow { id, ..row };
        self.hold(row.clone());
        Ok(row)
    }

    /// Revokes a token (with its audit entry, in one transaction): its sockets here close at
    /// once. False when there is no live token of that id.
    pub async fn revoke(&self, id: i64, audit: &AuditEntry) -> Result<bool, StoreError> {
        let Some(hash) = self.store.revoke_token(id, audit.at_ms, audit).await? else {
            return Ok(false);
        };
        if let Some(h) = self.read().get(&hash) {
            h.revoked.cancel();
        }
        Ok(true)
    }

    /// Every live token, with its last use as this node knows it.
    pub async fn list(&self) -> Result<Vec<TokenRow>, StoreError> {
        let mut rows = self.store.tokens().await?;
        rows.retain(|r| r.revoked_ms.is_none());
        let map = self.read();
        for r in &mut rows {
            if let Some(h) = map.get(&r.secret_hash) {
                let used = h.used_ms.load(Relaxed);
                r.last_used_ms = r.last_used_ms.max((used != i64::MIN).then_some(used));
            }
        }
        Ok(rows)
    }

    /// Reads the whole table: new tokens are held, revoked ones cancelled.
    async fn reload(&self) -> Result<(), StoreError> {
        for row in self.store.tokens().await? {
            self.hold(row);
        }
        Ok(())
    }

    /// Writes the last uses not yet written.
    async fn flush(&self) -> Result<(), StoreError> {
        let due: Vec<(i64, i64)> = self
            .read()
            .values()
            .filter_map(|h| {
                let used = h.used_ms.load(Relaxed);
                (used > h.flushed_ms.swap(used, Relaxed)).then_some((h.row.id, used))
            })
            .collect();
        if due.is_empty() {
            return Ok(());
        }
        self.store.touch_tokens(&due).await
    }

    /// Once a second until `cancel`: the last uses written and the table reloaded. The uses
    /// once more at the end, so that a clean stop loses none.
    pub async fn run(self: Arc<Self>, cancel: CancellationToken) {
        super::deadline::every(REFRESH_EVERY, &cancel, || async {
            if let Err(e) = self.flush().await {
                tracing::warn!("tokens: writing their last use: {e}");
            }
            if let Err(e) = self.reload().await {
                tracing::warn!("tokens: reloading: {e}");
            }
        })
        .await;
        if let Err(e) = self.flush().await {
            tracing::warn!("tokens: writing their last use: {e}");
        }
    }
}

/// Failed authentications already audited, by token: one row a token and a minute, in a
/// bounded map (when full it forgets everything, which at worst writes a row early).
#[derive(Debug, Default)]
pub struct FailedLogins {
    last: std::sync::Mutex<HashMap<String, i64>>,
}

/// The tokens whose failures [`FailedLogins`] remembers at most.
const FAILED_LOGINS_HELD: usize = 10_000;
/// One audit row a token and this long.
pub const FAILED_LOGIN_EVERY_MS: i64 = 60_000;

impl FailedLogins {
    /// Whether a failure of the token of `key` (its hash, or empty for none) at `now_ms`
    /// should be written.
    pub fn due(&self, key: &str, now_ms: i64) -> bool {
        let mut last = self.last.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(&at) = last.get(key)
            && now_ms - at < FAILED_LOGIN_EVERY_MS
        {
            return false;
        }
        if last.len() >= FAILED_LOGINS_HELD {
            last.clear();
        }
        last.insert(key.to_string(), now_ms);
        true
    }
}

/// Now, as the access rules read it.
pub fn now_ms() -> i64 {
    clock::now_unix_millis()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn roles_are_ordered_and_named() {
        assert!(Role::Viewer < Role::Operator && Role::Operator < Role::Admin);
        for r in Role::ALL {
            assert_eq!(Role::parse(r.as_str()), Some(r));
        }
        assert_eq!(Role::parse("Admin"), None);
        assert_eq!(Role::parse("root"), None);
    }

    #[test]
    fn a_scope_is_an_id_prefix() {
        let site = Scope::prefix(Some("site-a-".into()));
        assert!(site.admits("site-a-7"));
        assert!(!site.admits("site-b-7"));
        assert!(!site.admits("site-a"));
        assert!(Scope::prefix(Some(String::new())).admits("anything"));
        assert!(Scope::all().admits("anything"));
        assert_eq!(site.as_prefix(), Some("site-a-"));
    }

    #[test]
    fn a_failed_login_is_written_once_a_minute_per_token() {
        let f = FailedLogins::default();
        assert!(f.due("a", 0));
        assert!(!f.due("a", 59_999));
        assert!(f.due("b", 1));
        assert!(f.due("a", 60_000));
        for i in 0..FAILED_LOGINS_HELD {
            f.due(&i.to_string(), 70_000);
        }
        assert!(f.last.lock().unwrap().len() <= FAILED_LOGINS_HELD);
    }
}
