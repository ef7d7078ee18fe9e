//! One actor per vehicle, for life: back-pressure stays on the vehicle, a delete is ordered
//! with the vehicle's samples, a stored configuration that no longer builds a detector keeps
//! the vehicle out of service visibly, and socket errors close with the code of their type.

use crate::common::*;
use serde_json::{Value, json};
use std::time::{Duration, Instant};
use tokio_tungstenite::tungstenite::Message as WsMessage;
use tokio_tungstenite::tungstenite::protocol::frame::Frame;
use tokio_tungstenite::tungstenite::protocol::frame::coding::{Data, OpCode};
use ugv_fdi::client::{ClientError, VehicleStream};
use ugv_fdi::server::store::Database;
use ugv_fdi::server::store::scratch::{WriteLock, execute};

ugv_fdi::on_both_backends!(
    a_stalled_database_stalls_no_vehicle,
    a_delete_is_ordered_after_the_batch_in_flight,
    a_broken_stored_configuration_keeps_the_vehicle_out_of_service,
    replay_of_an_infinite_time_fails_with_a_reason,
    socket_errors_close_with_the_code_of_their_type,
);

/// Four vehicles stream through a fault and its clearing while another connection holds the
/// lock every alarm commit needs for 5 s. Acks keep flowing; nothing is committed until the lock
/// goes, and then every alarm is, in order. The alarm log's inbox holds one change, so a
/// vehicle that waited on it would stall at its second alarm.
async fn a_stalled_database_stalls_no_vehicle(db: Database) {
    let mut cfg = config(&db);
    cfg.alarm_queue = 1;
    let s = TestServer::start(cfg).await;
    let names = ["v1", "v2", "v3", "v4"];
    let mut tokens = vec![];
    for n in names {
        tokens.push(register(&s, n, default_config()).await);
    }
    let lock = WriteLock::take(&db).await.unwrap();
    let locked = Instant::now();

    let mut tasks = vec![];
    for (k, (n, t)) in names.iter().zip(tokens).enumerate() {
        let url = s.url.clone();
        let n = n.to_string();
        tasks.push(tokio::spawn(async move {
            let mut ws = VehicleStream::connect(&url, &n, &t, k % 2 == 0)
                .await
                .unwrap();
            let mut worst = Duration::ZERO;
            for chunk in faulted_run(20 + k as u64, 35.0).chunks(50) {
                let sent = Instant::now();
                let ack = ws.send(chunk).await.unwrap();
                worst = worst.max(sent.elapsed());
                assert_eq!(ack.accepted, chunk.len());
            }
            ws.close().await;
            worst
        }));
    }
    let mut worst = Duration::ZERO;
    for t in tasks {
        worst = worst.max(t.await.unwrap());
    }
    let streamed = locked.elapsed();
    assert!(
        streamed < Duration::from_secs(4),
        "streaming took {streamed:?}: it waited for the database"
    );
    assert!(worst < Duration::from_secs(1), "an ack took {worst:?}");
    assert_eq!(
        get_json(&s, "/alarms").await["items"],
        json!([]),
        "nothing can be committed while the lock is held"
    );
    tokio::time::sleep(Duration::from_secs(5).saturating_sub(locked.elapsed())).await;
    lock.release().await.unwrap();

    eventually("every alarm to be committed", || async {
        let items = get_json(&s, "/alarms").await["items"].clone();
        items.as_array().unwrap().len() == 4
            && items
                .as_array()
                .unwrap()
                .iter()
                .all(|a| a["status"] == "CLEARED_UNACK")
    })
    .await;
    let mut sub = ugv_fdi::client::AlarmStream::connect(&s.url, ADMIN, Some(0))
        .await
        .unwrap();
    // Every event once, in order: each vehicle's raise, the sizes of its fault while it
    // lasted, and its clear.
    let last = sub.last_seq;
    let mut log: Vec<Value> = vec![];
    while log.len() < last as usize {
        log.push(next_json(&mut sub).await);
    }
    let seqs: Vec<i64> = log.iter().map(|e| e["seq"].as_i64().unwrap()).collect();
    assert_eq!(seqs, (1..=last).collect::<Vec<_>>());
    for n in names {
        let mine: Vec<&str> = log
            .iter()
            .filter(|e| e["alarm"]["vehicle"] == n && e["event"] != "updated")
            .map(|e| e["event"].as_str().unwrap())
            .collect();
        assert_eq!(mine, ["raised", "cleared"], "{n}");
    }
    s.stop().await;
}

/// A delete sent while a frame that raises an alarm is in flight: the actor handles the frame
/// first and the delete second, so no alarm of the deleted vehicle stays active.
async fn a_delete_is_ordered_after_the_batch_in_flight(db: Database) {
    let s = TestServer::start(config(&db)).await;
    let run = faulted_run(3, 20.0);
    let before = run.iter().position(|x| x.t >= 15.0).unwrap();
    for round in 0..5 {
        let token = register(&s, "racer", default_config()).await;
        let mut ws = VehicleStream::connect(&s.url, "racer", &token, true)
            .await
            .unwrap();
        for chunk in run[..before].chunks(200) {
            ws.send(chunk).await.unwrap();
        }
        // The rest holds the raise; its frame and the delete race.
        let rest = run[before..].to_vec();
        let send = tokio::spawn(async move {
            let _ = ws.send(&rest).await;
        });
        tokio::time::sleep(Duration::from_millis(round)).await;
        let r = http()
            .delete(s.api("/vehicles/racer"))
            .bearer_auth(ADMIN)
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 204);
        let _ = send.await;
        tokio::time::sleep(Duration::from_millis(100)).await;
        let active = get_json(&s, "/alarms?vehicle=racer&status=ACTIVE").await;
        assert_eq!(active["items"], json!([]), "round {round}");
    }
    s.stop().await;
}

/// A stored configuration that no longer builds a detector keeps the vehicle out of service,
/// visibly and with the reason, until an operator registers it again.
async fn a_broken_stored_configuration_keeps_the_vehicle_out_of_service(db: Database) {
    let s = TestServer::start(config(&db)).await;
    let t1 = register(&s, "ugv1", default_config()).await;
    register(&s, "ugv2", default_config()).await;
    s.stop().await;
    execute(
        &db,
        "UPDATE vehicles SET config = '{\"friction\": \"lots\"}' WHERE id = 'ugv1'; \
         UPDATE vehicles SET config = '{\"params\": {\"mass\": -1}}' WHERE id = 'ugv2'",
    )
    .await
    .unwrap();

    let s = TestServer::start(config(&db)).await;
    let v1 = get_json(&s, "/vehicles/ugv1").await;
    assert_eq!(v1["state"], "out_of_service");
    assert!(
        v1["problem"].as_str().unwrap().contains("does not parse"),
        "{v1}"
    );
    let v2 = get_json(&s, "/vehicles/ugv2").await;
    assert_eq!(v2["state"], "out_of_service");
    assert!(v2["problem"].as_str().unwrap().contains("mass"), "{v2}");

    let post = || {
        http()
            .post(s.api("/vehicles/ugv1/samples"))
            .bearer_auth(&t1)
            .json(&json!([{"t": 0.0, "y": [0, 0, 0, 0], "tau": [0, 0, 0, 0]}]))
            .send()
    };
    let r = post().await.unwrap();
    assert_eq!(r.status(), 409);
    assert_eq!(
        r.headers()["content-type"].to_str().unwrap(),
        "application/problem+json"
    );
    assert!(r.text().await.unwrap().contains("out of service"));

    let r = http()
        .put(s.api("/vehicles/ugv1"))
        .bearer_auth(ADMIN)
        .json(&default_config())
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    assert_eq!(
        get_json(&s, "/vehicles/ugv1").await["state"],
        "initializing"
    );
    let r = post().await.unwrap();
    assert_eq!(r.status(), 200);
    s.stop().await;
}

/// `replay` of a log whose time is infinite ends with the server's reason, not a panic.
async fn replay_of_an_infinite_time_fails_with_a_reason(db: Database) {
    let s = TestServer::start(config(&db)).await;
    let dir = std::env::temp_dir().join(format!(
        "ugv-fdi-inf-{}-{}",
        std::process::id(),
        db.backend()
    ));
    std::fs::create_dir_all(&dir).unwrap();
    let log = dir.join("inf.csv");
    std::fs::write(
        &log,
        "t,x,y,theta,theta_dot,tau1,tau2,tau3,tau4\n0,0,0,0,0,0,0,0,0\ninf,0,0,0,0,0,0,0,0\n",
    )
    .unwrap();
    // JSON cannot carry an infinity (it goes as null); binary records can.
    for (form, reason) in [
        ("--speed=10", "invalid sample"),
        ("--binary", "NaN or infinite"),
    ] {
        let out = tokio::process::Command::new(env!("CARGO_BIN_EXE_ugv-fdi"))
            .args(["replay", "--server", &s.url, form, "--input"])
            .arg(&log)
            .env("UGV_FDI_ADMIN_TOKEN", ADMIN)
            .output()
            .await
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{err}");
        assert!(err.contains("rejected") && err.contains(reason), "{err}");
    }
    s.stop().await;
}

async fn closed_with(ws: &mut VehicleStream, m: WsMessage) -> u16 {
    match ws.send_raw(m).await.unwrap_err() {
        ClientError::Closed(c) => c.code,
        e => panic!("{e}"),
    }
}

/// The close code follows the error's type: a text frame that is not UTF-8 is 1007 (RFC
/// 6455), a control frame over 125 bytes is a protocol error, 1002.
async fn socket_errors_close_with_the_code_of_their_type(db: Database) {
    let s = TestServer::start(config(&db)).await;
    let token = register(&s, "ugv1", default_config()).await;
    let connect = || VehicleStream::connect(&s.url, "ugv1", &token, false);
    let bad_utf8 = Frame::message(vec![b'[', 0xff, 0xfe, b']'], OpCode::Data(Data::Text), true);
    let mut ws = connect().await.unwrap();
    assert_eq!(closed_with(&mut ws, WsMessage::Frame(bad_utf8)).await, 1007);
    let mut ws = connect().await.unwrap();
    let big_ping = Frame::ping(vec![0u8; 126]);
    assert_eq!(closed_with(&mut ws, WsMessage::Frame(big_ping)).await, 1002);
    assert_eq!(
        http()
            .get(format!("{}/healthz", s.url))
            .send()
            .await
            .unwrap()
            .status(),
        200
    );
    s.stop().await;
}
