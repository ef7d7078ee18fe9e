//! What an operator's monitoring sees of the database: `/healthz` says whether it answers,
//! `/metrics` shows the pool's levels and the wait for a connection.

use crate::common::{TestServer, config, http, metrics_text, sample, series, series_file};
use serde_json::Value;
use ugv_fdi::server::store::scratch::execute;
use ugv_fdi::server::store::{Backend, Database};

ugv_fdi::on_both_backends!(health_and_metrics_report_the_database,);

/// `/metrics` through prometheus-client keeps every series, name and labels, that the
/// hand-written text had (`tests/data/metrics-series.txt`, from ea91613).
#[tokio::test]
async fn every_series_of_metrics_is_the_one_it_was() {
    let db = ugv_fdi::server::store::scratch::ScratchDatabase::sqlite("metrics-series");
    let s = TestServer::start(config(db.database())).await;
    let text = metrics_text(&s.url).await;
    assert!(text.ends_with("# EOF\n"), "OpenMetrics text");
    assert_eq!(series(&text), series_file("metrics-series.txt"));
    s.stop().await;
}

async fn healthz(s: &TestServer) -> (u16, Value) {
    let r = http()
        .get(format!("{}/healthz", s.url))
        .send()
        .await
        .unwrap();
    (r.status().as_u16(), r.json().await.unwrap())
}

async fn health_and_metrics_report_the_database(db: Database) {
    let mut cfg = config(&db);
    cfg.db_pool = 3;
    let s = TestServer::start(cfg).await;
    let (code, h) = healthz(&s).await;
    assert_eq!(code, 200, "{h}");
    assert_eq!(h["status"], "ok");
    assert_eq!(h["database"]["backend"], db.backend().as_str());
    assert_eq!(h["database"]["reachable"], true);
    assert!(h["database"]["latency_ms"].as_f64().unwrap() >= 0.0);

    let m = metrics_text(&s.url).await;
    let label = format!("{{backend=\"{}\"}}", db.backend());
    assert_eq!(sample(&m, &format!("ugv_fdi_db_pool_max{label}")), 3.0);
    let size = sample(&m, &format!("ugv_fdi_db_pool_connections{label}"));
    assert!((1.0..=3.0).contains(&size), "{size}");
    assert!(sample(&m, &format!("ugv_fdi_db_pool_idle{label}")) <= size);
    // Every query so far (the start's reads, the health check's ping) waited for a connection.
    assert!(sample(&m, &format!("ugv_fdi_db_acquire_wait_seconds_count{label}")) >= 2.0);
    assert!(m.contains(&format!(
        "ugv_fdi_db_acquire_wait_seconds_bucket{{backend=\"{}\",le=\"+Inf\"}}",
        db.backend()
    )));
    s.stop().await;
}

/// A PostgreSQL server that stops taking the service's connections: 503 "degraded", then
/// 200 again once it takes them, without a restart.
#[tokio::test]
async fn healthz_is_degraded_while_postgres_refuses_connections() {
    ugv_fdi::server::store::scratch::run_on(Backend::Postgres, "healthz", |db| async move {
        let Database::Postgres(url) = &db else {
            unreachable!()
        };
        let name = url.rsplit('/').next().unwrap().to_string();
        let admin = std::env::var("UGV_FDI_TEST_POSTGRES")
            .unwrap_or_else(|_| "postgres://postgres@127.0.0.1:5432/postgres".into());
        let admin = Database::Postgres(admin);
        let s = TestServer::start(config(&db)).await;
        assert_eq!(healthz(&s).await.0, 200);

        execute(
            &admin,
            &format!(
                "ALTER DATABASE {name} ALLOW_CONNECTIONS false; \
                 SELECT pg_terminate_backend(pid) FROM pg_stat_activity WHERE datname = '{name}'"
            ),
        )
        .await
        .unwrap();
        let (code, h) = healthz(&s).await;
        assert_eq!(code, 503, "{h}");
        assert_eq!(h["status"], "degraded");
        assert_eq!(h["database"]["reachable"], false);
        assert!(h["database"]["error"].is_string());
        // Internals stay in the log.
        assert!(!h.to_string().contains("ALLOW_CONNECTIONS"), "{h}");

        execute(
            &admin,
            &format!("ALTER DATABASE {name} ALLOW_CONNECTIONS true"),
        )
        .await
        .unwrap();
        let (code, h) = healthz(&s).await;
        assert_eq!(code, 200, "{h}");
        s.stop().await;
    })
    .await;
}
