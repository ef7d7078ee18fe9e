//! Alarm notifications against real receivers: Debian's Alertmanager, started by the test on
//! a loopback port, and a local HTTP receiver that checks signatures and fails on purpose.

use crate::common::*;
use axum::body::Bytes;
use axum::extract::State;
use axum::http::{HeaderMap, StatusCode};
use serde_json::Value;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use ugv_fdi::client::{AlarmStream, VehicleStream};
use ugv_fdi::server::notify::webhook::{SIGNATURE, signature};
use ugv_fdi::server::store::Database;

ugv_fdi::on_both_backends!(
    maintenance_silences_retirement_ends_staleness_and_service_restarts_the_detector,
    a_silence_keeps_a_webhook_quiet_until_it_is_ended_early,
    webhooks_are_signed_retried_and_in_order,
    alertmanager_shows_the_alert_then_resolves_it,
);

const SECRET: &str = "webhook-secret";

/// What the receiver saw: every attempt's status, and the bodies it took.
#[derive(Default)]
struct Received {
    attempts: Vec<u16>,
    taken: Vec<Value>,
}

async fn receive(
    State(r): State<Arc<Mutex<Received>>>,
    headers: HeaderMap,
    body: Bytes,
) -> StatusCode {
    let mut r = r.lock().unwrap();
    let sig = headers.get(SIGNATURE).and_then(|v| v.to_str().ok());
    assert_eq!(
        sig,
        Some(signature(SECRET, &body).as_str()),
        "a valid signature"
    );
    // Every third attempt fails: each of those deliveries must be retried.
    let status = if r.attempts.len() % 3 == 1 { 500 } else { 200 };
    r.attempts.push(status);
    if status == 200 {
        r.taken.push(serde_json::from_slice(&body).unwrap());
    }
    StatusCode::from_u16(status).unwrap()
}

/// Streams the faulted run (raise at about 15 s, clear after 25 s) as one vehicle.
async fn stream_fault(s: &TestServer) {
    let token = register(s, "ugv1", default_config()).await;
    let mut ws = VehicleStream::connect(&s.url, "ugv1", &token, false)
        .await
        .unwrap();
    for chunk in faulted_run(1, 35.0).chunks(50) {
        ws.send(chunk).await.unwrap();
    }
}

async fn webhooks_are_signed_retried_and_in_order(db: Database) {
    let received = Arc::new(Mutex::new(Received::default()));
    let app = axum::Router::new()
        .route("/hook", axum::routing::post(receive))
        .with_state(received.clone());
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let hook = format!("http://{}/hook", listener.local_addr().unwrap());
    tokio::spawn(async move { axum::serve(listener, app).await });

    let mut cfg = config(&db);
    cfg.notify.webhooks = vec![hook];
    cfg.notify.webhook_secret = Some(SECRET.into());
    let s = TestServer::start(cfg).await;
    stream_fault(&s).await;
    let id = eventually_some("the alarm", || async {
        get_json(&s, "/alarms?vehicle=ugv1").await["items"][0]["id"].as_i64()
    })
    .await;
    let r = http()
        .post(s.api(&format!("/alarms/{id}/ack")))
        .bearer_auth(ADMIN)
        .json(&serde_json::json!({"by": "op"}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    // raised, the fault's sizes (updated), cleared, acked: every event, each once, in seq
    // order.
    let events = eventually_some("the ack's delivery", || async {
        let r = received.lock().unwrap();
        r.taken
            .iter()
            .any(|e| e["event"] == "acked")
            .then(|| r.taken.clone())
    })
    .await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    let (taken, attempts) = {
        let r = received.lock().unwrap();
        (r.taken.len(), r.attempts.clone())
    };
    let last = AlarmStream::connect(&s.url, ADMIN, None)
        .await
        .unwrap()
        .last_seq;
    assert_eq!(
        taken as i64, last,
        "no duplicates, nothing missed: {events:?}"
    );
    let seqs: Vec<i64> = events.iter().map(|e| e["seq"].as_i64().unwrap()).collect();
    assert_eq!(seqs, (1..=last).collect::<Vec<_>>());
    let kinds: Vec<&str> = events
        .iter()
        .map(|e| e["event"].as_str().unwrap())
        .collect();
    let transitions: Vec<&str> = kinds.iter().copied().filter(|k| *k != "updated").collect();
    assert_eq!(transitions, ["raised", "cleared", "acked"], "{kinds:?}");
    let sizes: Vec<&Value> = events
        .iter()
        .filter(|e| e["event"] == "updated")
        .map(|e| &e["alarm"]["magnitude"])
        .collect();
    assert!(
        !sizes.is_empty() && sizes.iter().all(|m| m["torque"].is_f64()),
        "{sizes:?}"
    );
    assert!(
        events
            .iter()
            .all(|e| e["type"] == "alarm" && e["alarm"]["vehicle"] == "ugv1")
    );
    assert!(attempts.contains(&500), "{attempts:?}");
    let failed = metric(
        &s.url,
        "ugv_fdi_notifications_failed_total{sink=\"webhook\"}",
    )
    .await;
    let sent = metric(&s.url, "ugv_fdi_notifications_sent_total{sink=\"webhook\"}").await;
    assert!(
        failed >= 1.0 && sent == last as f64,
        "failed {failed}, sent {sent}"
    );
    s.stop().await;
}

struct Alertmanager {
    child: Child,
    url: String,
    _dir: std::path::PathBuf,
}

impl Drop for Alertmanager {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Debian's prometheus-alertmanager on a free loopback port, clustering off.
fn start_alertmanager(tag: &str) -> Option<Alertmanager> {
    let exe = std::path::Path::new("/usr/bin/prometheus-alertmanager");
    if !exe.exists() {
        if std::env::var("CI").as_deref() == Ok("true") {
            panic!("Alertmanager is required in CI (.ci/run installs prometheus-alertmanager)");
        }
        eprintln!(
            "\n!!!!! SKIPPED: no /usr/bin/prometheus-alertmanager; `apt-get install prometheus-alertmanager` to run the Alertmanager test !!!!!\n"
        );
        return None;
    }
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let dir = std::env::temp_dir().join(format!("ugv-fdi-am-{}-{tag}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = dir.join("alertmanager.yml");
    std::fs::write(
        &cfg,
        "route:\n  receiver: none\nreceivers:\n  - name: none\n",
    )
    .unwrap();
    let child = Command::new(exe)
        .arg(format!("--config.file={}", cfg.display()))
        .arg(format!("--storage.path={}", dir.display()))
        .arg(format!("--web.listen-address=127.0.0.1:{port}"))
        .arg("--cluster.listen-address=")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("start alertmanager");
    Some(Alertmanager {
        child,
        url: format!("http://127.0.0.1:{port}"),
        _dir: dir,
    })
}

/// Alertmanager's alerts for ugv1 (active ones; a resolved alert is not listed).
async fn alerts(am: &str) -> Option<Vec<Value>> {
    let r = http()
        .get(format!("{am}/api/v2/alerts?filter=vehicle%3D%22ugv1%22"))
        .send()
        .await
        .ok()?;
    r.json().await.ok()
}

async fn alertmanager_shows_the_alert_then_resolves_it(db: Database) {
    let Some(am) = start_alertmanager(db.backend().as_str()) else {
        return;
    };
    eventually_some("Alertmanager up", || alerts(&am.url)).await;
    let mut cfg = config(&db);
    cfg.notify.alertmanager = Some(am.url.clone());
    cfg.notify.public_url = "http://fleet.example:8080/".into();
    let s = TestServer::start(cfg).await;
    let token = register(&s, "ugv1", default_config()).await;
    let mut ws = VehicleStream::connect(&s.url, "ugv1", &token, false)
        .await
        .unwrap();
    let run = faulted_run(1, 35.0);
    let split = run.iter().position(|x| x.t >= 20.0).unwrap();
    for chunk in run[..split].chunks(50) {
        ws.send(chunk).await.unwrap();
    }
    let alert = eventually_some("the alert in Alertmanager", || async {
        alerts(&am.url).await?.into_iter().next()
    })
    .await;
    assert_eq!(alert["labels"]["alertname"], "UgvActuatorFault");
    assert_eq!(alert["labels"]["vehicle"], "ugv1");
    assert_eq!(alert["labels"]["actuator"], "3");
    assert_eq!(alert["labels"]["severity"], "critical");
    assert_eq!(alert["status"]["state"], "active");
    assert_eq!(
        alert["annotations"]["dashboard"],
        "http://fleet.example:8080/"
    );
    let a = &get_json(&s, "/alarms?vehicle=ugv1").await["items"][0];
    let starts = alert["startsAt"].as_str().unwrap();
    // The fault's size, once sized, in the annotations: "+0.40 ± 0.01 N·m".
    let size = eventually_some("the fault's size in Alertmanager", || async {
        let alert = alerts(&am.url).await?.into_iter().next()?;
        alert["annotations"]["magnitude"].as_str().map(String::from)
    })
    .await;
    assert!(size.starts_with("+0.") && size.ends_with(" N·m"), "{size}");
    let torque: f64 = size[1..5].parse().unwrap();
    assert!((torque - 0.4).abs() <= 0.08, "{size}");
    assert_eq!(&starts[..19], &a["raised_at"].as_str().unwrap()[..19]);

    for chunk in run[split..].chunks(50) {
        ws.send(chunk).await.unwrap();
    }
    eventually_some("the alert resolved", || async {
        alerts(&am.url).await.filter(|a| a.is_empty())
    })
    .await;
    let sent = metric(
        &s.url,
        "ugv_fdi_notifications_sent_total{sink=\"alertmanager\"}",
    )
    .await;
    assert!(sent >= 2.0, "{sent}");
    s.stop().await;
}

/// Takes every delivery (200), and keeps its body.
async fn take_all(State(r): State<Arc<Mutex<Vec<Value>>>>, body: Bytes) -> StatusCode {
    r.lock()
        .unwrap()
        .push(serde_json::from_slice(&body).unwrap());
    StatusCode::OK
}

async fn a_silence_keeps_a_webhook_quiet_until_it_is_ended_early(db: Database) {
    let taken = Arc::new(Mutex::new(Vec::<Value>::new()));
    let app = axum::Router::new()
        .route("/hook", axum::routing::post(take_all))
        .with_state(taken.clone());
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let hook = format!("http://{}/hook", listener.local_addr().unwrap());
    tokio::spawn(async move { axum::serve(listener, app).await });
    let mut cfg = config(&db);
    cfg.notify.webhooks = vec![hook];
    cfg.notify.webhook_secret = Some(SECRET.into());
    let s = TestServer::start(cfg).await;

    let ends = ugv_fdi::server::clock::format_system_time(
        std::time::SystemTime::now() + Duration::from_secs(3600),
    );
    let r = http()
        .post(s.api("/silences"))
        .bearer_auth(ADMIN)
        .json(&serde_json::json!({"vehicle": "bench-*", "ends_at": ends, "comment": "on the test bench"}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 201);
    let silence: Value = r.json().await.unwrap();
    let id = silence["id"].as_i64().unwrap();
    assert_eq!(silence["created_by"], "bootstrap");
    // The same fault on a bench robot (silenced) and a field robot (not).
    for v in ["bench-1", "field-1"] {
        let token = register(&s, v, default_config()).await;
        post_samples(&s, v, &token, &faulted_run(5, 20.0)).await;
    }
    let of = |v: &'static str| {
        let taken = taken.clone();
        move || {
            taken
                .lock()
                .unwrap()
                .iter()
                .filter(|e| e["alarm"]["vehicle"] == v)
                .cloned()
                .collect::<Vec<_>>()
        }
    };
    let (bench, field) = (of("bench-1"), of("field-1"));
    eventually("the field robot's raise delivered", || async {
        field().iter().any(|e| e["event"] == "raised")
    })
    .await;
    // Stored, streamed and shown, with who silenced it; not delivered.
    let alarm = eventually_some("the bench robot's alarm", || async {
        let v = get_json(&s, "/alarms?vehicle=bench-1&status=ACTIVE").await;
        v["items"].get(0).cloned()
    })
    .await;
    assert_eq!(alarm["silenced_by"]["silence"], id, "{alarm}");
    assert_eq!(alarm["silenced_by"]["by"], "bootstrap");
    let mut stream = AlarmStream::connect(&s.url, ADMIN, Some(0)).await.unwrap();
    let streamed = stream.next_alarm().await.unwrap();
    assert!(streamed.alarm.vehicle == "field-1" || streamed.alarm.silenced_by.is_some());
    tokio::time::sleep(Duration::from_millis(1500)).await;
    assert!(
        bench().is_empty(),
        "a silenced alarm is not delivered: {:?}",
        bench()
    );
    let listed = get_json(&s, "/silences").await;
    assert_eq!(listed["items"][0]["id"], id);

    // Ended early while the alarm is active: it is delivered then, as a raise.
    let r = http()
        .delete(s.api(&format!("/silences/{id}")))
        .bearer_auth(ADMIN)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 204);
    eventually("the bench robot's raise delivered", || async {
        bench().iter().any(|e| e["event"] == "raised")
    })
    .await;
    let delivered = bench();
    assert_eq!(
        delivered.len(),
        1,
        "once, with its latest state: {delivered:?}"
    );
    assert_eq!(delivered[0]["alarm"]["id"], alarm["id"]);
    let now = get_json(&s, &format!("/alarms/{}", alarm["id"])).await;
    assert!(now["silenced_by"].is_null(), "{now}");
    assert!(
        get_json(&s, "/silences").await["items"]
            .as_array()
            .unwrap()
            .is_empty()
    );
    let r = http()
        .delete(s.api(&format!("/silences/{id}")))
        .bearer_auth(ADMIN)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 404, "over already");
    let audit = get_json(&s, "/audit?target=silences/").await;
    let actions: Vec<String> = audit["items"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| {
            format!(
                "{} {}",
                e["action"].as_str().unwrap(),
                e["outcome"].as_str().unwrap()
            )
        })
        .collect();
    assert_eq!(
        actions,
        ["end_silence failed", "end_silence ok", "create_silence ok"],
        "newest first"
    );
    s.stop().await;
}

async fn service(s: &TestServer, id: &str, state: &str) -> Value {
    let r = http()
        .put(s.api(&format!("/vehicles/{id}/service")))
        .bearer_auth(ADMIN)
        .json(&serde_json::json!({"state": state, "comment": "workshop"}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    r.json().await.unwrap()
}

async fn maintenance_silences_retirement_ends_staleness_and_service_restarts_the_detector(
    db: Database,
) {
    let taken = Arc::new(Mutex::new(Vec::<Value>::new()));
    let app = axum::Router::new()
        .route("/hook", axum::routing::post(take_all))
        .with_state(taken.clone());
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let hook = format!("http://{}/hook", listener.local_addr().unwrap());
    tokio::spawn(async move { axum::serve(listener, app).await });
    let mut cfg = config(&db);
    cfg.notify.webhooks = vec![hook];
    cfg.notify.webhook_secret = Some(SECRET.into());
    cfg.stale_after = Duration::from_secs(1);
    let s = TestServer::start(cfg).await;
    let delivered = |v: &'static str| {
        let taken = taken.clone();
        move || {
            let t = taken.lock().unwrap();
            t.iter()
                .filter(|e| e["alarm"]["vehicle"] == v)
                .cloned()
                .collect::<Vec<_>>()
        }
    };

    // In maintenance: the fault is raised and stored, silenced by the maintenance.
    let m = register(&s, "m-1", default_config()).await;
    let set = service(&s, "m-1", "maintenance").await;
    assert_eq!(
        (set["state"].as_str(), set["set_by"].as_str()),
        (Some("maintenance"), Some("bootstrap"))
    );
    assert_eq!(
        get_json(&s, "/vehicles/m-1").await["service"],
        "maintenance"
    );
    post_samples(&s, "m-1", &m, &faulted_run(6, 20.0)).await;
    let alarm = eventually_some("m-1's alarm", || async {
        get_json(&s, "/alarms?vehicle=m-1&kind=actuator_fault").await["items"]
            .get(0)
            .cloned()
    })
    .await;
    assert_eq!(alarm["silenced_by"]["maintenance"], true, "{alarm}");
    assert_eq!(alarm["silenced_by"]["by"], "bootstrap");

    // Retired and silent: no stale alarm; in service and silent: one (the control).
    let r = register(&s, "r-1", default_config()).await;
    let c = register(&s, "c-1", default_config()).await;
    post_samples(&s, "r-1", &r, &faulted_run(7, 1.0)).await;
    post_samples(&s, "c-1", &c, &faulted_run(8, 1.0)).await;
    service(&s, "r-1", "retired").await;
    eventually("c-1 goes stale", || async {
        !get_json(&s, "/alarms?vehicle=c-1&kind=stale").await["items"]
            .as_array()
            .unwrap()
            .is_empty()
    })
    .await;
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let stale = get_json(&s, "/alarms?vehicle=r-1&kind=stale").await;
    assert!(stale["items"].as_array().unwrap().is_empty(), "{stale}");
    assert!(delivered("m-1")().is_empty(), "maintenance is silenced");
    assert!(
        !delivered("c-1")().is_empty(),
        "c-1's stale alarm is delivered"
    );

    // Back in service: the held alarm is delivered, and the detector starts afresh.
    let before = get_json(&s, "/vehicles/m-1").await;
    assert!(before["samples_processed"].as_u64().unwrap() > 0);
    service(&s, "m-1", "in_service").await;
    eventually("m-1's raise delivered", || async {
        delivered("m-1")().iter().any(|e| e["event"] == "raised")
    })
    .await;
    let after = get_json(&s, "/vehicles/m-1").await;
    assert_eq!(after["service"], "in_service");
    assert_eq!(after["samples_processed"], 0, "a fresh detector: {after}");
    // Silent since its samples, it is stale; its fault is the old detector's.
    assert_eq!(after["state"], "stale", "{after}");
    assert!(after["isolated_actuator"].is_null(), "{after}");
    assert!(after["friction_estimate"].is_null());
    let audit = get_json(&s, "/audit?action=set_service").await;
    assert_eq!(audit["items"].as_array().unwrap().len(), 3);
    s.stop().await;
}
