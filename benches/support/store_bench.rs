//! The alarm store on each backend, side by side (`cargo run --release --example store_bench
//! [-- sqlite|postgres]`):
//!
//! - **burst**: 10,000 alarm changes (a raise and a clear in turn, over actuators 1-4) from
//!   1,000 vehicles sent at once through the server's alarm log, which batches them into
//!   transactions: alarms committed per second, first send to last commit. Then one change per
//!   transaction, each awaited: the latency of a lone commit.
//! - **history**: 1,000,000 alarms bulk-inserted in one statement (1,000 vehicles, the six
//!   kinds in turn, the newest per vehicle active), then `GET /api/v1/alarms` against the real
//!   server over HTTP for the queries the dashboard and operators make: p50 and p99 of 100
//!   requests after 5 warm-ups.
//!
//! PostgreSQL comes from `UGV_FDI_TEST_POSTGRES` (a scratch database is created and dropped).

use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::{broadcast, mpsc, oneshot};
use tokio_util::sync::CancellationToken;
use ugv_fdi::alarm::AlarmKind;
use ugv_fdi::server::alarm_log::{self, Request};
use ugv_fdi::server::metrics::Metrics;
use ugv_fdi::server::store::scratch::{ScratchDatabase, execute};
use ugv_fdi::server::store::{Backend, Change, DEFAULT_POOL_SIZE, Database, Store};
use ugv_fdi::server::{self, ServerConfig};

const VEHICLES: usize = 1_000;
const BURST: usize = 10_000;
const LONE: usize = 200;
const HISTORY: i64 = 1_000_000;
const TOKEN: &str = "bench-operator";

#[tokio::main]
async fn main() {
    let only = std::env::args().nth(1);
    let mut rows = Vec::new();
    for backend in [Backend::Sqlite, Backend::Postgres] {
        if only.as_deref().is_some_and(|o| o != backend.as_str()) {
            continue;
        }
        let Some(scratch) = open(backend, "burst").await else {
            continue;
        };
        let (rate, lone) = burst(scratch.database()).await;
        drop(scratch);
        let Some(scratch) = open(backend, "history").await else {
            continue;
        };
        let (insert, latencies) = history(scratch.database()).await;
        rows.push((backend, rate, lone, insert, latencies));
    }
    report(&rows);
}

async fn open(backend: Backend, label: &str) -> Option<ScratchDatabase> {
    match backend {
        Backend::Sqlite => Some(ScratchDatabase::sqlite(label)),
        Backend::Postgres => match ScratchDatabase::postgres(label).await {
            Ok(s) => Some(s),
            Err(e) => {
                eprintln!("postgres: SKIPPED ({e})");
                None
            }
        },
    }
}

/// The i-th change of the burst: vehicle i mod 1,000 raises, then clears, each actuator in turn.
fn change(i: usize) -> Change {
    let vehicle = format!("v{:04}", i % VEHICLES);
    let round = i / VEHICLES;
    let kind = AlarmKind::Actuator((round / 2 % 4) as u8 + 1);
    let t = Some(round as f64);
    if round.is_multiple_of(2) {
        Change::Raise {
            vehicle,
            kind,
            t,
            residuals: Some([0.1, 0.2, 0.3, 0.4]),
            thresholds: Some([0.05; 4]),
            assessment: Default::default(),
            trace: None,
        }
    } else {
        Change::Clear { vehicle, kind, t }
    }
}

/// Alarms committed per second in the burst, and the lone commit's latencies (p50, p99).
async fn burst(db: &Database) -> (f64, (Duration, Duration)) {
    let store = Store::open(db, DEFAULT_POOL_SIZE)
        .await
        .expect("open the store");
    let (tx, rx) = mpsc::channel(ServerConfig::default().alarm_queue);
    let (hub, _) = broadcast::channel(16);
    let (committed, _) = broadcast::channel(16);
    let metrics = Arc::new(Metrics::default());
    let log = tokio::spawn(alarm_log::run(
        store.clone(),
        rx,
        alarm_log::Outlets { hub, committed },
        metrics,
        CancellationToken::new(),
    ));

    let changes: Vec<Change> = (0..BURST).map(change).collect();
    let start = Instant::now();
    let mut last = None;
    for (i, c) in changes.into_iter().enumerate() {
        let req = if i + 1 == BURST {
            let (req, done) = Request::with_reply(c);
            last = Some(done);
            req
        } else {
            Request::change(c)
        };
        tx.send(req).await.expect("the log runs");
    }
    // The log commits in order: once the last change is answered, all are committed.
    last.expect("a last change")
        .await
        .expect("answered")
        .expect("committed");
    let rate = BURST as f64 / start.elapsed().as_secs_f64();
    assert_eq!(
        store.last_seq().await.expect("read the seq"),
        BURST as i64,
        "every change made one event"
    );

    let mut lone = Vec::with_capacity(LONE);
    for i in 0..LONE {
        let (req, done) = Request::with_reply(change(BURST + i));
        let start = Instant::now();
        tx.send(req).await.expect("the log runs");
        done.await.expect("answered").expect("committed");
        lone.push(start.elapsed());
    }
    drop(tx);
    log.await.expect("the log ends");
    store.close().await;
    (rate, percentiles(&mut lone))
}

/// One INSERT … SELECT of `HISTORY` alarms in the backend's dialect.
fn bulk_insert(backend: Backend) -> String {
    let columns = "seq, vehicle, kind, actuator, status, active, raised_t, raised_at, \
                   cleared_t, cleared_at, residuals, thresholds";
    // Row i: vehicle i mod 1,000; kind (i mod 6): actuator 1-4, unisolated, stale; the last
    // 1,000 rows are active (one per vehicle), the rest cleared.
    let n = HISTORY;
    let first_active = HISTORY - VEHICLES as i64;
    let values = |vehicle: &str, raised_at: &str, cleared_at: &str| {
        format!(
            "i, {vehicle}, \
             CASE WHEN i % 6 < 4 THEN 'actuator_fault' WHEN i % 6 = 4 THEN 'unisolated_fault' \
             ELSE 'stale' END, \
             CASE WHEN i % 6 < 4 THEN i % 6 + 1 END, \
             CASE WHEN i > {first_active} THEN 'ACTIVE_UNACK' ELSE 'CLEARED_UNACK' END, \
             CASE WHEN i > {first_active} THEN 1 ELSE 0 END, \
             i * 0.01, {raised_at}, \
             CASE WHEN i > {first_active} THEN NULL ELSE i * 0.01 + 5 END, \
             CASE WHEN i > {first_active} THEN NULL ELSE {cleared_at} END, \
             '[0.1,0.2,0.3,0.4]', '[0.05,0.05,0.05,0.05]'"
        )
    };
    match backend {
        Backend::Sqlite => format!(
            "WITH RECURSIVE n(i) AS (SELECT 1 UNION ALL SELECT i + 1 FROM n WHERE i < {n}) \
             INSERT INTO alarms ({columns}) SELECT {} FROM n; \
             UPDATE alarm_seq SET last = {n} WHERE id = 1;",
            values(
                "printf('v%04d', i % 1000)",
                "strftime('%Y-%m-%dT%H:%M:%fZ', 1767225600 + i, 'unixepoch')",
                "strftime('%Y-%m-%dT%H:%M:%fZ', 1767225605 + i, 'unixepoch')",
            )
        ),
        Backend::Postgres => format!(
            "INSERT INTO alarms ({columns}) SELECT {} FROM generate_series(1, {n}) AS i; \
             UPDATE alarm_seq SET last = {n} WHERE id = 1; ANALYZE alarms;",
            values(
                "'v' || lpad((i % 1000)::text, 4, '0')",
                "to_char(to_timestamp(1767225600 + i) AT TIME ZONE 'UTC', \
                 'YYYY-MM-DD\"T\"HH24:MI:SS.MS\"Z\"')",
                "to_char(to_timestamp(1767225605 + i) AT TIME ZONE 'UTC', \
                 'YYYY-MM-DD\"T\"HH24:MI:SS.MS\"Z\"')",
            )
        ),
    }
}

/// The queries timed against the history: (name, path and query).
const QUERIES: [(&str, &str); 7] = [
    ("newest 50", "/alarms"),
    ("one vehicle", "/alarms?vehicle=v0421"),
    ("active", "/alarms?status=ACTIVE"),
    ("one kind", "/alarms?kind=unisolated_fault"),
    ("vehicle and kind", "/alarms?vehicle=v0421&kind=stale"),
    ("since an hour ago", "/alarms?since=2026-01-12T13:00:00Z"),
    ("page at the middle", "/alarms?cursor=500000&limit=500"),
];

/// The bulk insert's time, and each query's latencies (p50, p99).
async fn history(db: &Database) -> (Duration, Vec<(Duration, Duration)>) {
    // The migrations first, through the store, as the server would.
    Store::open(db, 1).await.expect("migrate").close().await;
    let start = Instant::now();
    execute(db, &bulk_insert(db.backend()))
        .await
        .expect("bulk insert");
    let insert = start.elapsed();

    let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
        .await
        .expect("bind");
    let base = format!("http://{}/api/v1", listener.local_addr().expect("address"));
    let mut cfg = ServerConfig {
        db: db.clone(),
        ..ServerConfig::default()
    };
    cfg.api.admin_token = Some(TOKEN.into());
    let (stop, stopped) = oneshot::channel::<()>();
    let server = tokio::spawn(server::run(listener, cfg, async {
        let _ = stopped.await;
    }));
    let http = reqwest::Client::new();
    let mut out = Vec::new();
    for (name, query) in QUERIES {
        let get = || async {
            let r = http
                .get(format!("{base}{query}"))
                .bearer_auth(TOKEN)
                .send()
                .await
                .expect("the server answers");
            assert!(r.status().is_success(), "{name}: {}", r.status());
            let body: serde_json::Value = r.json().await.expect("JSON");
            assert!(
                !body["items"].as_array().expect("items").is_empty(),
                "{name} found nothing"
            );
        };
        for _ in 0..5 {
            get().await;
        }
        let mut times = Vec::with_capacity(100);
        for _ in 0..100 {
            let start = Instant::now();
            get().await;
            times.push(start.elapsed());
        }
        out.push(percentiles(&mut times));
    }
    let _ = stop.send(());
    server.await.expect("joined").expect("server ran");
    (insert, out)
}

fn percentiles(times: &mut [Duration]) -> (Duration, Duration) {
    times.sort();
    let at = |q: f64| times[((times.len() - 1) as f64 * q).round() as usize];
    (at(0.5), at(0.99))
}

type Row = (
    Backend,
    f64,
    (Duration, Duration),
    Duration,
    Vec<(Duration, Duration)>,
);

fn report(rows: &[Row]) {
    let ms = |d: Duration| format!("{:.2}", d.as_secs_f64() * 1e3);
    let head: Vec<&str> = rows.iter().map(|r| r.0.as_str()).collect();
    println!("| figure | {} |", head.join(" | "));
    println!("|---|{}", "---|".repeat(rows.len()));
    let line = |name: &str, f: &dyn Fn(&Row) -> String| {
        let cells: Vec<String> = rows.iter().map(f).collect();
        println!("| {name} | {} |", cells.join(" | "));
    };
    line(
        &format!("burst of {BURST} changes from {VEHICLES} vehicles, alarms/s"),
        &|r| format!("{:.0}", r.1),
    );
    line("one change per transaction, p50 / p99 ms", &|r| {
        format!("{} / {}", ms(r.2.0), ms(r.2.1))
    });
    line(&format!("bulk insert of {HISTORY} alarms, s"), &|r| {
        format!("{:.1}", r.3.as_secs_f64())
    });
    for (k, (name, query)) in QUERIES.iter().enumerate() {
        line(&format!("GET `{query}` ({name}), p50 / p99 ms"), &|r| {
            format!("{} / {}", ms(r.4[k].0), ms(r.4[k].1))
        });
    }
}
