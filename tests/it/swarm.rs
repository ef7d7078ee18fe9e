//! The paper's swarm scenario through a real server, as fast as possible: exactly two alarms,
//! UGV2 actuator 2 and UGV5 actuator 3, each raised within 2 s after 50 s, and no other.

use crate::common::*;
use serde_json::Value;
use std::time::Duration;
use ugv_fdi::client::drive::{self, Connection, Pace};
use ugv_fdi::server::store::scratch::{ScratchDatabase, WriteLock};
use ugv_fdi::server::store::{Backend, Database};
use ugv_fdi::sim::formation;

ugv_fdi::on_both_backends!(
    paper_swarm_raises_exactly_the_two_faults,
    load_generator_counts_add_up,
    load_at_10_and_20_hz_raises_every_fault,
);

async fn paper_swarm_raises_exactly_the_two_faults(db: Database) {
    let s = TestServer::start(config(&db)).await;
    for binary in [false, true] {
        let conn = Connection {
            servers: vec![s.url.clone()],
            admin_token: Some(ADMIN.into()),
            pace: Pace::AsFastAsPossible,
            binary,
            progress: false,
            on_alarm: None,
        };
        let report = drive::run(conn, formation::paper_swarm(70.0, 11))
            .await
            .unwrap();
        if !report.agree() {
            let all = get_json(&s, "/alarms").await;
            panic!("binary={binary}\n{}\n{all:#}", report.table());
        }
        assert_eq!(report.samples, 5 * 7001);
        // And the server's own history says the same.
        let active = get_json(&s, "/alarms?status=ACTIVE").await;
        let items = active["items"].as_array().unwrap();
        let mut got: Vec<(String, u64)> = items
            .iter()
            .map(|a: &Value| {
                let t = a["raised_t"].as_f64().unwrap();
                assert!((50.0..=52.0).contains(&t), "{a}");
                assert_eq!(a["kind"], "actuator_fault");
                (
                    a["vehicle"].as_str().unwrap().to_string(),
                    a["actuator"].as_u64().unwrap(),
                )
            })
            .collect();
        got.sort();
        assert_eq!(got, vec![("ugv2".to_string(), 2), ("ugv5".to_string(), 3)]);
    }
    s.stop().await;
}

/// A server on PostgreSQL whose alarm log cannot commit (another client holds the seq
/// counter's [`WriteLock`]) until a while after it has accepted `samples`: longer than the
/// quiet moment a client waits for at its end. Not on SQLite, whose write lock would also stop
/// the registrations. `None` when PostgreSQL is skipped.
async fn server_holding_alarms_back(label: &str, samples: u64) -> Option<HeldBack> {
    let db = ScratchDatabase::for_test(Backend::Postgres, label).await?;
    let s = TestServer::start(config(db.database())).await;
    // Answered once the server has opened (and migrated) the database.
    get_json(&s, "/vehicles").await;
    let lock = WriteLock::take(db.database()).await.unwrap();
    let base = s.url.clone();
    let release = tokio::spawn(async move {
        while (metric(&base, "ugv_fdi_samples_accepted_total").await as u64) < samples {
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        tokio::time::sleep(Duration::from_millis(1500)).await;
        lock.release().await.unwrap();
    });
    Some(HeldBack {
        server: s,
        release,
        _db: db,
    })
}

struct HeldBack {
    server: TestServer,
    release: tokio::task::JoinHandle<()>,
    _db: ScratchDatabase,
}

/// The swarm streams as fast as it can while the database holds its alarms back: the drive
/// waits for the alarms the detectors hold, where it would otherwise end on a stream that was
/// quiet only because nothing could commit.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_drive_waits_for_the_alarms_a_stalled_database_holds_back() {
    let Some(h) = server_holding_alarms_back("drive-held-back", 5 * 7001).await else {
        return;
    };
    let conn = Connection {
        servers: vec![h.server.url.clone()],
        admin_token: Some(ADMIN.into()),
        pace: Pace::AsFastAsPossible,
        binary: true,
        progress: false,
        on_alarm: None,
    };
    let report = drive::run(conn, formation::paper_swarm(70.0, 11))
        .await
        .unwrap();
    h.release.await.unwrap();
    assert!(report.agree(), "{}", report.table());
    h.server.stop().await;
}

/// The same for the load generator: every injected fault is heard, late as its alarm is.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_load_generator_waits_for_the_alarms_a_stalled_database_holds_back() {
    let Some(h) = server_holding_alarms_back("load-held-back", 6 * 800).await else {
        return;
    };
    let r = ugv_fdi::client::load::run(ugv_fdi::client::load::LoadOptions {
        servers: vec![h.server.url.clone()],
        admin_token: Some(ADMIN.into()),
        vehicles: 6,
        rate: 100.0,
        batch: 10,
        binary: true,
        duration: 8.0,
        fault_every: 2,
        ack_every: 1,
        spacing: 6.0,
    })
    .await
    .unwrap();
    h.release.await.unwrap();
    assert_eq!(r.samples_processed, 6 * 800);
    assert_eq!(r.faults_injected, 3);
    assert_eq!(r.alarms_received, 3, "{}", r.table());
    h.server.stop().await;
}

/// The load generator against a real server: everything sent is processed, every injected
/// fault comes back as an alarm. (Its speed figures are measured, not asserted.)
async fn load_generator_counts_add_up(db: Database) {
    let s = TestServer::start(config(&db)).await;
    for (binary, ack_every) in [(false, 1), (true, 1), (true, 10)] {
        let r = ugv_fdi::client::load::run(ugv_fdi::client::load::LoadOptions {
            servers: vec![s.url.clone()],
            admin_token: Some(ADMIN.into()),
            vehicles: 6,
            rate: 100.0,
            batch: 10,
            binary,
            duration: 8.0,
            fault_every: 2,
            ack_every,
            spacing: 6.0,
        })
        .await
        .unwrap();
        assert_eq!(r.errors, 0, "{:?}", r.first_error);
        assert_eq!(r.samples_processed, r.samples_sent);
        assert_eq!(r.samples_sent, 6 * 800);
        assert_eq!(r.faults_injected, 3);
        assert_eq!(r.alarms_received, 3, "{}", r.table());
        // 80 frames a vehicle, an ack for every `ack_every` of them.
        assert_eq!(
            r.latency.as_ref().unwrap().count,
            6 * 80 / ack_every as usize
        );
        // Every ack in one of the run's 8 seconds, by the send of the frame it answers.
        let seconds = &r.latency_by_second;
        assert_eq!(
            seconds.iter().map(|s| s.latency.count).sum::<usize>(),
            6 * 80 / ack_every as usize
        );
        assert!(seconds.windows(2).all(|w| w[0].second < w[1].second));
        // A frame is sent before the last ack, where the run's duration ends (a frame due
        // in second 7 may go out in second 8 on a busy machine).
        assert!(
            f64::from(seconds.last().unwrap().second) <= r.duration_s,
            "{seconds:?} in {} s",
            r.duration_s
        );
        let worst = r.worst_second().unwrap();
        assert!(
            seconds
                .iter()
                .all(|s| s.latency.p99_ms <= worst.latency.p99_ms)
        );
        assert!(r.table().contains(&format!("second {}:", worst.second)));
    }
    s.stop().await;
}

/// The load generator's vehicles control at 100 Hz and stream at 10 and 20 Hz (interval-mean
/// torques): every injected fault comes back as an alarm.
async fn load_at_10_and_20_hz_raises_every_fault(db: Database) {
    let s = TestServer::start(config(&db)).await;
    let run = |rate: f64, prefix: &'static str| {
        let url = s.url.clone();
        async move {
            let r = ugv_fdi::client::load::run(ugv_fdi::client::load::LoadOptions {
                servers: vec![url],
                admin_token: Some(ADMIN.into()),
                vehicles: 4,
                rate,
                batch: 2,
                binary: prefix == "b",
                duration: 10.0,
                fault_every: 1,
                ack_every: 1,
                spacing: 6.0,
            })
            .await
            .unwrap();
            (rate, r)
        }
    };
    // The two runs register the same vehicle names: one after the other.
    for (rate, kind) in [(10.0, "b"), (20.0, "j")] {
        let (rate, r) = run(rate, kind).await;
        assert_eq!(r.errors, 0, "{rate} Hz: {:?}", r.first_error);
        assert_eq!(r.samples_processed, r.samples_sent, "{rate} Hz");
        assert_eq!(r.faults_injected, 4, "{rate} Hz");
        assert_eq!(r.alarms_received, 4, "{rate} Hz: {}", r.table());
    }
    s.stop().await;
}
