//! The fleet server end to end: real server, real SQLite file, real HTTP and WebSocket clients.

use crate::common::*;
use serde_json::{Value, json};
use std::time::Duration;
use tokio_tungstenite::tungstenite::Message as WsMessage;
use ugv_fdi::client::{AlarmStream, ClientError, VehicleStream};
use ugv_fdi::server::store::Database;

ugv_fdi::on_both_backends!(
    stream_raise_ack_clear_and_batches_agree,
    restart_keeps_vehicles_and_alarms_and_replays_since_seq,
    bad_input_gets_clear_errors_and_the_server_keeps_serving,
    device_tokens_are_scoped_to_their_vehicle,
    a_stalled_subscriber_stalls_nothing,
    reconnect_resumes_without_loss_or_duplicates,
    acks_every_n_frames_count_every_sample_and_resume_exactly,
    frames_as_far_apart_as_the_idle_wait_are_acked_in_whole_groups,
    alarm_history_pages_with_a_cursor,
);

/// The next raise, clear or ack of the stream, with the `updated` events (a fault's new
/// size) that came before it.
async fn next_transition(sub: &mut AlarmStream) -> (Value, Vec<Value>) {
    let mut updates = vec![];
    loop {
        let e = next_json(sub).await;
        if e["event"] != "updated" {
            return (e, updates);
        }
        updates.push(e);
    }
}

async fn alarms_of(s: &TestServer, vehicle: &str) -> Vec<Value> {
    let v = get_json(s, &format!("/alarms?vehicle={vehicle}")).await;
    v["items"].as_array().unwrap().clone()
}

/// Register, stream a faulted run over the WebSocket, see the alarm live and in history,
/// acknowledge it, see it clear; the same run posted as batches gives the same alarms.
async fn stream_raise_ack_clear_and_batches_agree(db: Database) {
    let s = TestServer::start(config(&db)).await;
    let token = register(&s, "ugv1", default_config()).await;
    let mut sub = AlarmStream::connect(&s.url, ADMIN, None).await.unwrap();
    let run = faulted_run(1, 35.0);
    let mut ws = VehicleStream::connect(&s.url, "ugv1", &token, false)
        .await
        .unwrap();
    assert_eq!(ws.resume_after, None);

    // Up to 20 s: the fault (15 s) is raised by then.
    let split = run.iter().position(|x| x.t >= 20.0).unwrap();
    for chunk in run[..split].chunks(50) {
        let ack = ws.send(chunk).await.unwrap();
        assert_eq!(ack.accepted, chunk.len());
        assert!(ack.rejected.is_empty());
    }
    let (raised, _) = tokio::time::timeout(Duration::from_secs(10), next_transition(&mut sub))
        .await
        .unwrap();
    assert_eq!(raised["event"], "raised");
    let c = raised["alarm"]["confidence"].as_f64().unwrap();
    assert!((0.5..=1.0).contains(&c), "{c}");
    assert_eq!(raised["alarm"]["vehicle"], "ugv1");
    assert_eq!(raised["alarm"]["kind"], "actuator_fault");
    assert_eq!(raised["alarm"]["actuator"], 3);
    assert_eq!(raised["alarm"]["status"], "ACTIVE_UNACK");
    let t_raised = raised["alarm"]["raised_t"].as_f64().unwrap();
    assert!((15.0..17.0).contains(&t_raised), "{t_raised}");

    let history = alarms_of(&s, "ugv1").await;
    assert_eq!(history.len(), 1);
    assert_eq!(history[0]["actuator"], 3);
    let id = history[0]["id"].as_i64().unwrap();

    let state = get_json(&s, "/vehicles/ugv1").await;
    assert_eq!(state["state"], "fault");
    assert_eq!(state["isolated_actuator"], 3);

    let r = http()
        .post(s.api(&format!("/alarms/{id}/ack")))
        .bearer_auth(ADMIN)
        .json(&json!({"by": "operator-1", "comment": "wheel 3 checked"}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    let acked: Value = r.json().await.unwrap();
    assert_eq!(acked["status"], "ACTIVE_ACK");
    assert_eq!(acked["acked_by"], "operator-1");
    let (ev, updates) = next_transition(&mut sub).await;
    assert_eq!(ev["event"], "acked");
    // The fault's size (0.4 N·m on actuator 3 from 15 s) followed the raise, at most once a
    // second of vehicle time, and is what the history shows.
    assert!(!updates.is_empty());
    let size = &updates.last().unwrap()["alarm"]["magnitude"];
    let torque = size["torque"].as_f64().unwrap();
    assert!((torque - 0.4).abs() <= 0.08, "{size}");
    assert!(size["std"].as_f64().unwrap() > 0.0, "{size}");
    assert_eq!(alarms_of(&s, "ugv1").await[0]["magnitude"], *size);
    assert_eq!(ev["alarm"]["magnitude"], *size);
    for chunk in run[split..].chunks(50) {
        ws.send(chunk).await.unwrap();
    }
    let (cleared, _) = tokio::time::timeout(Duration::from_secs(10), next_transition(&mut sub))
        .await
        .unwrap();
    assert_eq!(cleared["event"], "cleared");
    assert_eq!(cleared["alarm"]["status"], "CLEARED_ACK");
    assert_eq!(cleared["alarm"]["comment"], "wheel 3 checked");
    let t_cleared = cleared["alarm"]["cleared_t"].as_f64().unwrap();
    // The fault ends at 25 s; the residuals decay below the (motion-scheduled) threshold and
    // the clear hold (1 s) follows. The told friction has converged by then, so the threshold
    // is its estimate's (±1 %), not the told ±10 %, and the decay below it takes longer.
    assert!((25.0..29.5).contains(&t_cleared), "{t_cleared}");
    assert!(
        raised["seq"].as_i64() < ev["seq"].as_i64() && ev["seq"].as_i64() < cleared["seq"].as_i64()
    );
    ws.close().await;

    // The same run as HTTP batches.
    let token2 = register(&s, "ugv2", default_config()).await;
    post_samples(&s, "ugv2", &token2, &run).await;
    eventually("ugv2's alarm to clear", || async {
        let a = alarms_of(&s, "ugv2").await;
        a.len() == 1 && a[0]["status"] == "CLEARED_UNACK"
    })
    .await;
    let a2 = alarms_of(&s, "ugv2").await;
    assert_eq!(a2[0]["actuator"], 3);
    assert_eq!(a2[0]["raised_t"].as_f64().unwrap(), t_raised);
    assert_eq!(a2[0]["cleared_t"].as_f64().unwrap(), t_cleared);
    assert_eq!(a2[0]["residuals"], history[0]["residuals"]);
    assert_eq!(
        a2[0]["magnitude"],
        alarms_of(&s, "ugv1").await[0]["magnitude"]
    );

    let all = get_json(&s, "/vehicles").await;
    let ugv1 = &all["items"][0];
    assert_eq!(ugv1["samples_processed"], run.len());
    assert_eq!(ugv1["samples_rejected"], 0);
    s.stop().await;
}

/// Vehicles and alarms survive a restart; a subscriber with since_seq gets exactly what it
/// missed.
async fn restart_keeps_vehicles_and_alarms_and_replays_since_seq(db: Database) {
    let s = TestServer::start(config(&db)).await;
    let t1 = register(&s, "ugv1", default_config()).await;
    let t2 = register(&s, "ugv2", json!({"friction": "auto"})).await;
    let run = faulted_run(2, 35.0);
    let mut ws = VehicleStream::connect(&s.url, "ugv1", &t1, true)
        .await
        .unwrap();
    for chunk in run.chunks(100) {
        ws.send(chunk).await.unwrap();
    }
    ws.close().await;
    // Stop at once: the alarms still queued must be in SQLite when stop() returns.
    s.stop().await;

    let s = TestServer::start(config(&db)).await;
    let before = alarms_of(&s, "ugv1").await;
    assert_eq!(before.len(), 1, "{before:?}");
    assert_eq!(before[0]["status"], "CLEARED_UNACK");
    // The detector was saved at shutdown and restored: armed where it left off.
    let v = get_json(&s, "/vehicles/ugv1").await;
    assert_eq!(v["state"], "healthy", "{v}");
    assert_eq!(v["samples_processed"], run.len());
    assert_eq!(v["last_t"].as_f64(), run.last().map(|x| x.t));
    let v2 = get_json(&s, "/vehicles/ugv2").await;
    assert_eq!(v2["config"]["friction"], "auto");
    let sub0 = AlarmStream::connect(&s.url, ADMIN, None).await.unwrap();
    let seen = sub0.last_seq;
    assert_eq!(seen, before[0]["seq"].as_i64().unwrap());
    drop(sub0);

    // The old device token still works; new alarms while no one listens.
    let run2 = faulted_run(3, 35.0);
    post_samples(&s, "ugv1", &t1, &run2).await;
    let _ = t2;
    eventually("the second run's alarm to clear", || async {
        let a = alarms_of(&s, "ugv1").await;
        a.len() == 2 && a[0]["status"] == "CLEARED_UNACK"
    })
    .await;
    let mut sub = AlarmStream::connect(&s.url, ADMIN, Some(seen))
        .await
        .unwrap();
    let (a, _) = next_transition(&mut sub).await;
    let (b, updates) = next_transition(&mut sub).await;
    assert_eq!(
        (a["seq"].as_i64().unwrap(), a["event"].as_str().unwrap()),
        (seen + 1, "raised")
    );
    // Between them, the fault's sizes: every seq once, in order.
    let last = seen + 2 + updates.len() as i64;
    for (k, u) in updates.iter().enumerate() {
        assert_eq!(u["seq"].as_i64().unwrap(), seen + 2 + k as i64);
    }
    assert_eq!(
        (b["seq"].as_i64().unwrap(), b["event"].as_str().unwrap()),
        (last, "cleared")
    );
    assert_eq!(sub.last_seq, last);
    // Nothing more was missed: the next message does not come within a short wait.
    assert!(
        tokio::time::timeout(Duration::from_millis(300), sub.next())
            .await
            .is_err()
    );
    s.stop().await;
}

async fn status_of(r: reqwest::Response) -> (u16, Value) {
    let code = r.status().as_u16();
    let ct = r
        .headers()
        .get("content-type")
        .map(|v| v.to_str().unwrap().to_string());
    let body: Value = r.json().await.unwrap_or(Value::Null);
    if code >= 400 {
        assert_eq!(
            ct.as_deref(),
            Some("application/problem+json"),
            "{code} {body}"
        );
        assert_eq!(body["status"], code);
        assert!(
            body["title"].is_string() && body["detail"].is_string() && body["type"].is_string()
        );
    }
    (code, body)
}

async fn bad_input_gets_clear_errors_and_the_server_keeps_serving(db: Database) {
    let mut cfg = config(&db);
    cfg.api.max_body_bytes = 64 * 1024;
    cfg.api.max_frame_bytes = 64 * 1024;
    let s = TestServer::start(cfg).await;
    let token = register(&s, "ugv1", default_config()).await;
    let post = |body: String| {
        http()
            .post(s.api("/vehicles/ugv1/samples"))
            .bearer_auth(&token)
            .header("content-type", "application/json")
            .body(body)
            .send()
    };
    let ok = |t: f64| json!({"t": t, "y": [0, 0, 0, 0], "tau": [0, 0, 0, 0]});
    let (c, b) = status_of(post(json!([ok(0.0), ok(0.01)]).to_string()).await.unwrap()).await;
    assert_eq!((c, b["accepted"].as_u64()), (200, Some(2)));
    // Malformed JSON, NaN: the body is not JSON.
    for body in [
        "[{\"t\": 0.02,",
        "[{\"t\": NaN, \"y\": [0,0,0,0], \"tau\": [0,0,0,0]}]",
        "42",
    ] {
        let (c, b) = status_of(post(body.into()).await.unwrap()).await;
        assert_eq!(c, 400, "{body}: {b}");
    }
    // A number beyond f64 is JSON, but not a sample: that sample is refused.
    let (c, b) = status_of(
        post("[{\"t\": 1e999, \"y\": [0,0,0,0], \"tau\": [0,0,0,0]}]".into())
            .await
            .unwrap(),
    )
    .await;
    assert_eq!((c, b["rejected_count"].as_u64()), (200, Some(1)), "{b}");
    assert!(
        b["rejected"][0]["reason"]
            .as_str()
            .unwrap()
            .contains("out of range")
    );
    // Wrong lengths and time going backwards are rejected one by one.
    let batch = json!([
        ok(0.02),
        {"t": 0.03, "y": [0, 0, 0], "tau": [0, 0, 0, 0]},
        ok(0.015),
        ok(0.02),
        {"t": 0.04, "y": [0, 0, 0, 0], "tau": [0, 0, 0, 0, 0]},
        ok(0.05),
    ]);
    let (c, b) = status_of(post(batch.to_string()).await.unwrap()).await;
    assert_eq!(c, 200);
    assert_eq!(b["accepted"], 2);
    let rejected: Vec<u64> = b["rejected"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["index"].as_u64().unwrap())
        .collect();
    assert_eq!(rejected, vec![1, 2, 3, 4]);
    assert!(
        b["rejected"][0]["reason"]
            .as_str()
            .unwrap()
            .contains("invalid sample")
    );
    assert!(
        b["rejected"][1]["reason"]
            .as_str()
            .unwrap()
            .contains("not after")
    );
    assert_eq!(b["last_t"], 0.05);
    // NDJSON works too.
    let nd = format!("{}\n{}\n", ok(0.06), ok(0.07));
    let (c, b) = status_of(post(nd).await.unwrap()).await;
    assert_eq!((c, b["accepted"].as_u64()), (200, Some(2)));
    // Oversize body.
    let big: Vec<Value> = (0..2000).map(|k| ok(1.0 + k as f64 * 0.01)).collect();
    let (c, _) = status_of(post(json!(big).to_string()).await.unwrap()).await;
    assert_eq!(c, 413);
    // Unknown vehicle, missing and wrong tokens, bad configuration, bad ack, unknown route and
    // method: (method, path, token, body, sent as JSON, expected status).
    use reqwest::Method;
    #[rustfmt::skip]
    let cases = [
        (Method::POST, "/vehicles/nope/samples", Some(token.as_str()), Some("[]"), false, 404),
        (Method::POST, "/vehicles/ugv1/samples", None, Some("[]"), false, 401),
        (Method::POST, "/vehicles/ugv1/samples", Some("nope"), Some("[]"), false, 401),
        (Method::PUT, "/vehicles/ugv9", Some(ADMIN), Some("{\"friction\": -3}"), false, 400),
        (Method::PUT, "/vehicles/bad%20id", Some(ADMIN), Some("{}"), false, 400),
        (Method::PUT, "/vehicles/ugv9", Some(ADMIN), Some("{\"colour\": 1}"), false, 400),
        (Method::POST, "/alarms/999/ack", Some(ADMIN), Some("{\"by\": \"me\"}"), true, 404),
        (Method::POST, "/alarms/999/ack", Some(ADMIN), Some("{"), true, 400),
        (Method::GET, "/no/such", None, None, false, 404),
        (Method::DELETE, "/alarms", Some(ADMIN), None, false, 405),
    ];
    for (method, path, bearer, body, as_json, want) in cases {
        let mut req = http().request(method.clone(), s.api(path));
        if let Some(t) = bearer {
            req = req.bearer_auth(t);
        }
        if let Some(b) = body {
            req = req.body(b);
        }
        if as_json {
            req = req.header("content-type", "application/json");
        }
        let r = req.send().await.unwrap();
        assert_eq!(status_of(r).await.0, want, "{method} {path}");
    }
    // Bad queries.
    for q in [
        "?status=OPEN",
        "?limit=0",
        "?cursor=x",
        "?since=yesterday",
        "?kind=flat_tyre",
        "?bogus=1",
    ] {
        let r = http()
            .get(s.api(&format!("/alarms{q}")))
            .bearer_auth(ADMIN)
            .send()
            .await
            .unwrap();
        assert_eq!(status_of(r).await.0, 400, "{q}");
    }

    // WebSocket: per-sample rejections keep the connection; a malformed frame closes it with
    // 1007 and a reason; an oversize frame with 1009.
    let mut ws = VehicleStream::connect(&s.url, "ugv1", &token, false)
        .await
        .unwrap();
    assert_eq!(ws.resume_after, Some(0.07));
    let ack = ws
        .send_raw(WsMessage::Text(
            json!([ok(0.05), ok(0.08)]).to_string().into(),
        ))
        .await
        .unwrap();
    assert_eq!((ack.accepted, ack.rejected.len()), (1, 1));
    let err = ws
        .send_raw(WsMessage::Text("{not json".into()))
        .await
        .unwrap_err();
    match err {
        ClientError::Closed(c) => assert_eq!(c.code, 1007, "{c:?}"),
        e => panic!("{e}"),
    }
    let mut ws = VehicleStream::connect(&s.url, "ugv1", &token, true)
        .await
        .unwrap();
    let mut nan = ugv_fdi::wire::encode_binary(&[ugv_fdi::dynamics::Sample {
        t: 0.09,
        y: [0.0; 4],
        tau: [0.0; 4],
    }]);
    nan[8..16].copy_from_slice(&f64::NAN.to_le_bytes());
    let ack = ws.send_raw(WsMessage::Binary(nan.into())).await.unwrap();
    assert_eq!((ack.accepted, ack.rejected.len()), (0, 1));
    let err = ws
        .send_raw(WsMessage::Binary(vec![0u8; 71].into()))
        .await
        .unwrap_err();
    assert!(
        matches!(err, ClientError::Closed(ref c) if c.code == 1007),
        "{err}"
    );
    let mut ws = VehicleStream::connect(&s.url, "ugv1", &token, false)
        .await
        .unwrap();
    let err = ws
        .send_raw(WsMessage::Text("x".repeat(100_000).into()))
        .await
        .unwrap_err();
    assert!(
        matches!(err, ClientError::Closed(ref c) if c.code == 1009)
            || matches!(err, ClientError::Protocol(_)),
        "{err}"
    );

    // Still serving, and nothing accepted was lost.
    let h: Value = http()
        .get(format!("{}/healthz", s.url))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(h["status"], "ok");
    let v = get_json(&s, "/vehicles/ugv1").await;
    assert_eq!(v["samples_processed"], 7);
    assert_eq!(v["last_t"], 0.08);
    let metrics = http()
        .get(format!("{}/metrics", s.url))
        .send()
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    assert!(
        metrics.contains("ugv_fdi_samples_accepted_total 7"),
        "{metrics}"
    );
    assert!(metrics.contains("ugv_fdi_sample_processing_seconds_count"));
    let spec: Value = http()
        .get(format!("{}/openapi.json", s.url))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert!(spec["paths"]["/api/v1/alarms/stream"].is_object());
    s.stop().await;
}

async fn device_tokens_are_scoped_to_their_vehicle(db: Database) {
    let s = TestServer::start(config(&db)).await;
    let t1 = register(&s, "ugv1", default_config()).await;
    let t2 = register(&s, "ugv2", default_config()).await;
    assert_ne!(t1, t2);
    let body = json!([{"t": 0.0, "y": [0, 0, 0, 0], "tau": [0, 0, 0, 0]}]);
    let r = http()
        .post(s.api("/vehicles/ugv2/samples"))
        .bearer_auth(&t1)
        .json(&body)
        .send()
        .await
        .unwrap();
    assert_eq!(status_of(r).await.0, 403);
    let r = http()
        .post(s.api("/vehicles/ugv2/samples"))
        .bearer_auth(&t2)
        .json(&body)
        .send()
        .await
        .unwrap();
    assert_eq!(status_of(r).await.0, 200);
    for (method, path) in [
        ("GET", "/vehicles"),
        ("GET", "/alarms"),
        ("PUT", "/vehicles/ugv3"),
        ("DELETE", "/vehicles/ugv2"),
    ] {
        let req = http()
            .request(method.parse().unwrap(), s.api(path))
            .body("{}");
        let r = req
            .try_clone()
            .unwrap()
            .bearer_auth(&t1)
            .send()
            .await
            .unwrap();
        assert_eq!(
            status_of(r).await.0,
            403,
            "{method} {path} with a device token"
        );
        let r = req.try_clone().unwrap().send().await.unwrap();
        assert_eq!(status_of(r).await.0, 401, "{method} {path} without a token");
        let r = req
            .try_clone()
            .unwrap()
            .bearer_auth("wrong")
            .send()
            .await
            .unwrap();
        assert_eq!(
            status_of(r).await.0,
            401,
            "{method} {path} with a wrong token"
        );
    }
    assert!(matches!(
        VehicleStream::connect(&s.url, "ugv2", &t1, false).await,
        Err(ClientError::Connect(_))
    ));
    assert!(matches!(
        AlarmStream::connect(&s.url, &t1, None).await,
        Err(ClientError::Connect(_))
    ));
    // The admin token is not a device token.
    let r = http()
        .post(s.api("/vehicles/ugv1/samples"))
        .bearer_auth(ADMIN)
        .json(&body)
        .send()
        .await
        .unwrap();
    assert_eq!(status_of(r).await.0, 401);
    // Deleting a vehicle revokes its token: it is as good as no token.
    let r = http()
        .delete(s.api("/vehicles/ugv1"))
        .bearer_auth(ADMIN)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 204);
    let r = http()
        .post(s.api("/vehicles/ugv1/samples"))
        .bearer_auth(&t1)
        .json(&body)
        .send()
        .await
        .unwrap();
    assert_eq!(status_of(r).await.0, 401);
    s.stop().await;
}

/// A subscriber that connects with a tiny receive window and then never reads.
async fn stalled_subscriber(
    s: &TestServer,
) -> tokio_tungstenite::WebSocketStream<tokio::net::TcpStream> {
    use tokio_tungstenite::tungstenite::client::IntoClientRequest;
    let addr: std::net::SocketAddr = s.url.trim_start_matches("http://").parse().unwrap();
    let sock = tokio::net::TcpSocket::new_v4().unwrap();
    sock.set_recv_buffer_size(2048).unwrap();
    let stream = sock.connect(addr).await.unwrap();
    let mut req = format!("ws://{addr}/api/v1/alarms/stream")
        .into_client_request()
        .unwrap();
    req.headers_mut()
        .insert("authorization", format!("Bearer {ADMIN}").parse().unwrap());
    let (ws, _) = tokio_tungstenite::client_async(req, stream).await.unwrap();
    ws
}

async fn open_subscribers(s: &TestServer) -> u64 {
    metric(&s.url, "ugv_fdi_open_connections{kind=\"alarms\"}").await as u64
}

/// A subscriber that never reads neither stalls ingestion nor the other subscribers; one that
/// falls behind the hub is re-synced and misses nothing; one whose socket stops taking data is
/// closed after the send timeout.
async fn a_stalled_subscriber_stalls_nothing(db: Database) {
    let mut cfg = config(&db);
    cfg.hub_capacity = 2;
    cfg.api.send_timeout = Duration::from_millis(500);
    let s = TestServer::start(cfg).await;
    let _stalled = stalled_subscriber(&s).await;
    let mut reader = AlarmStream::connect(&s.url, ADMIN, None).await.unwrap();
    // The server counts a subscriber once its task runs, which can be just after the handshake.
    eventually("both subscribers to be counted", || async {
        open_subscribers(&s).await == 2
    })
    .await;
    let run = faulted_run(4, 35.0);
    let mut tokens = vec![];
    for k in 0..4 {
        tokens.push(register(&s, &format!("ugv{k}"), default_config()).await);
    }
    let mut tasks = vec![];
    for (k, token) in tokens.into_iter().enumerate() {
        let url = s.url.clone();
        let run = run.clone();
        tasks.push(tokio::spawn(async move {
            let mut ws = VehicleStream::connect(&url, &format!("ugv{k}"), &token, true)
                .await
                .unwrap();
            for chunk in run.chunks(200) {
                ws.send(chunk).await.unwrap();
            }
        }));
    }
    for t in tasks {
        tokio::time::timeout(Duration::from_secs(60), t)
            .await
            .unwrap()
            .unwrap();
    }
    // Then 100 more vehicles raise an alarm each; each alarm is acknowledged (with a long
    // comment) and its vehicle deleted, which clears it: some 300 events of a few KB, enough
    // to fill the stalled socket. The reader gets every event, in seq order, without gaps.
    let mut tasks = vec![];
    for k in 0..100u64 {
        let id = format!("f{k}");
        let token = register(&s, &id, default_config()).await;
        let url = s.url.clone();
        tasks.push(tokio::spawn(async move {
            let mut ws = VehicleStream::connect(&url, &id, &token, true)
                .await
                .unwrap();
            for chunk in faulted_run(10 + k, 20.0).chunks(500) {
                ws.send(chunk).await.unwrap();
            }
        }));
    }
    for t in tasks {
        tokio::time::timeout(Duration::from_secs(60), t)
            .await
            .unwrap()
            .unwrap();
    }
    let active = get_json(&s, "/alarms?status=ACTIVE_UNACK&limit=500").await;
    let active = active["items"].as_array().unwrap();
    assert!(active.len() >= 90, "{}", active.len());
    for a in active {
        let r = http()
            .post(s.api(&format!("/alarms/{}/ack", a["id"])))
            .bearer_auth(ADMIN)
            .json(&json!({"by": "op", "comment": "x".repeat(2000)}))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 200);
    }
    for k in 0..100 {
        let r = http()
            .delete(s.api(&format!("/vehicles/f{k}")))
            .bearer_auth(ADMIN)
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 204);
    }
    let total = AlarmStream::connect(&s.url, ADMIN, None)
        .await
        .unwrap()
        .last_seq as usize;
    assert!(total > 300, "{total}");
    let collect = tokio::spawn(async move {
        let mut seqs = vec![];
        while seqs.len() < total {
            let m = next_json(&mut reader).await;
            seqs.push(m["seq"].as_i64().unwrap());
        }
        seqs
    });
    let seqs = tokio::time::timeout(Duration::from_secs(30), collect)
        .await
        .unwrap()
        .unwrap();
    assert_eq!(seqs, (1..=total as i64).collect::<Vec<i64>>());
    eventually("the stalled subscriber to be closed", || async {
        open_subscribers(&s).await == 1
    })
    .await;
    s.stop().await;
}

/// A client that drops mid-run and reconnects resumes after the server's last processed sample:
/// nothing lost, nothing duplicated.
async fn reconnect_resumes_without_loss_or_duplicates(db: Database) {
    let mut cfg = config(&db);
    cfg.stale_after = Duration::from_millis(400);
    let s = TestServer::start(cfg).await;
    let token = register(&s, "ugv1", default_config()).await;
    let run = faulted_run(5, 20.0);
    let mut sent = 0;
    let mut sub = AlarmStream::connect(&s.url, ADMIN, None).await.unwrap();
    for round in 0..3 {
        let mut ws = VehicleStream::connect(&s.url, "ugv1", &token, round % 2 == 0)
            .await
            .unwrap();
        let start = match ws.resume_after {
            Some(t) => run.iter().position(|x| x.t > t).unwrap(),
            None => 0,
        };
        assert_eq!(start, sent, "resume point");
        let end = if round == 2 { run.len() } else { start + 700 };
        for chunk in run[start..end].chunks(64) {
            let ack = ws.send(chunk).await.unwrap();
            assert_eq!(ack.accepted, chunk.len());
            sent += chunk.len();
        }
        // Drop without a close handshake, as a lost link would.
        drop(ws);
        if round == 0 {
            // Long enough to go stale and raise a stale alarm.
            let m = tokio::time::timeout(Duration::from_secs(10), next_json(&mut sub))
                .await
                .unwrap();
            assert_eq!(
                (m["event"].as_str(), m["alarm"]["kind"].as_str()),
                (Some("raised"), Some("stale"))
            );
            assert_eq!(get_json(&s, "/vehicles/ugv1").await["state"], "stale");
        }
    }
    let v = get_json(&s, "/vehicles/ugv1").await;
    assert_eq!(v["samples_processed"], run.len());
    assert_eq!(v["samples_rejected"], 0);
    // The stale alarm cleared when samples resumed (committed a moment after the ack; a
    // loaded machine may have let the vehicle go stale again between rounds, and that one
    // cleared too). The vehicle goes stale once more 400 ms after the run's last sample,
    // at its last time: that alarm stays active, as it should.
    let end_t = run.last().unwrap().t;
    eventually("every stale alarm between rounds to be cleared", || async {
        let stale = get_json(&s, "/alarms?kind=stale").await;
        let between: Vec<Value> = stale["items"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|a| a["raised_t"].as_f64().is_some_and(|t| t < end_t))
            .cloned()
            .collect();
        !between.is_empty() && between.iter().all(|a| a["status"] == "CLEARED_UNACK")
    })
    .await;
    s.stop().await;
}

/// The acks that answer the next `frames` frames, each within 5 s.
async fn acks_for(ws: &mut VehicleStream, frames: usize) -> Vec<ugv_fdi::wire::Ack> {
    let mut acks: Vec<ugv_fdi::wire::Ack> = Vec::new();
    while acks.iter().map(|a| a.frames).sum::<usize>() < frames {
        let ack = tokio::time::timeout(Duration::from_secs(5), ws.next_ack())
            .await
            .expect("an ack")
            .unwrap();
        acks.push(ack);
    }
    acks
}

/// `?ack_every=5`: one ack for five frames, counting all of them; a frame with a refusal is
/// acked at once; the frames left over are acked after a pause; a reconnect resumes exactly
/// after what was processed. Out-of-range values are refused before the upgrade.
async fn acks_every_n_frames_count_every_sample_and_resume_exactly(db: Database) {
    let s = TestServer::start(config(&db)).await;
    let token = register(&s, "ugv1", default_config()).await;
    for bad in ["0", "101", "x"] {
        let r = http()
            .get(s.api(&format!("/vehicles/ugv1/stream?ack_every={bad}")))
            .bearer_auth(&token)
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 400, "ack_every={bad}");
    }
    let run = faulted_run(7, 10.0);
    let frames: Vec<&[ugv_fdi::dynamics::Sample]> = run.chunks(10).collect();
    let mut ws = VehicleStream::connect_acking(&s.url, "ugv1", &token, true, 5)
        .await
        .unwrap();
    // Twelve frames sent without waiting: two acks of five, then the last two after the pause
    // (a machine that stalls the server for 200 ms between two frames splits a group: the
    // sums hold whatever the split).
    let push =
        |f: &[ugv_fdi::dynamics::Sample]| WsMessage::Binary(ugv_fdi::wire::encode_binary(f).into());
    for f in &frames[..12] {
        ws.push_raw(push(f)).await.unwrap();
    }
    let acks = acks_for(&mut ws, 12).await;
    for ack in &acks {
        assert!(
            ack.frames <= 5 && ack.accepted == 10 * ack.frames,
            "{ack:?}"
        );
    }
    assert_eq!(acks[0].frames, 5, "{acks:?}");
    assert!(acks.len() <= 4, "{} acks for 12 frames", acks.len());
    assert_eq!(acks.last().unwrap().last_t, Some(frames[11][9].t));
    // A lone frame is acked after the pause.
    let ack = ws.send(frames[12]).await.unwrap();
    assert_eq!((ack.frames, ack.accepted), (1, 10));
    // Or at once when asked with a ping: two frames, the ping, a third frame sent right after
    // it. Only the ping splits the group (the frames follow each other far within the pause).
    ws.push_raw(push(frames[13])).await.unwrap();
    ws.push_raw(push(frames[14])).await.unwrap();
    ws.ask_for_acks().await.unwrap();
    ws.push_raw(push(frames[15])).await.unwrap();
    let acks = acks_for(&mut ws, 3).await;
    assert_eq!(
        (acks[0].frames, acks[0].last_t),
        (2, Some(frames[14][9].t)),
        "the ping's ack answers what came before it: {acks:?}"
    );
    drop(ws);
    let mut ws = VehicleStream::connect_acking(&s.url, "ugv1", &token, true, 5)
        .await
        .unwrap();
    assert_eq!(ws.resume_after, Some(frames[15][9].t), "resume point");
    // A refused sample (its time not after the previous one) ends its group at once.
    ws.push_raw(push(frames[16])).await.unwrap();
    let mut late = frames[17].to_vec();
    late[3].t = late[2].t;
    let ack = ws.send(&late).await.unwrap();
    assert_eq!((ack.frames, ack.accepted, ack.rejected_count), (2, 19, 1));
    assert_eq!(ack.rejected[0].index, 3, "indexed within its frame");
    let v = get_json(&s, "/vehicles/ugv1").await;
    assert_eq!(v["samples_processed"], 18 * 10 - 1);
    assert_eq!(v["samples_rejected"], 1);
    s.stop().await;
}

/// Frames 300 ms apart with `?ack_every=3` (one frame in 300 ms of 100 Hz samples is 30 samples;
/// 20-sample frames are 200 ms apart): the idle ack waits twice the stream's interval, not the
/// base 200 ms, so steady streaming is acked in groups of three, not frame by frame an interval
/// late; the first frame, before any interval is known, waits up to 1 s. The last one is acked
/// alone once nothing has followed it.
async fn frames_as_far_apart_as_the_idle_wait_are_acked_in_whole_groups(db: Database) {
    let s = TestServer::start(config(&db)).await;
    let token = register(&s, "ugv1", default_config()).await;
    let run = faulted_run(8, 3.0);
    let frames: Vec<&[ugv_fdi::dynamics::Sample]> = run.chunks(20).take(7).collect();
    let mut ws = VehicleStream::connect_acking(&s.url, "ugv1", &token, true, 3)
        .await
        .unwrap();
    for f in &frames {
        let frame = WsMessage::Binary(ugv_fdi::wire::encode_binary(f).into());
        ws.push_raw(frame).await.unwrap();
        tokio::time::sleep(Duration::from_millis(300)).await;
    }
    let acks = acks_for(&mut ws, 7).await;
    let groups: Vec<usize> = acks.iter().map(|a| a.frames).collect();
    assert_eq!(groups, [3, 3, 1], "groups of {groups:?} frames");
    assert_eq!(acks.last().unwrap().last_t, Some(frames[6][19].t));
    s.stop().await;
}

async fn alarm_history_pages_with_a_cursor(db: Database) {
    let s = TestServer::start(config(&db)).await;
    let run = faulted_run(6, 30.0);
    for k in 0..3 {
        let id = format!("v{k}");
        let token = register(&s, &id, default_config()).await;
        post_samples(&s, &id, &token, &run).await;
    }
    eventually("three alarms", || async {
        get_json(&s, "/alarms?status=CLEARED").await["items"]
            .as_array()
            .unwrap()
            .len()
            == 3
    })
    .await;
    let p1 = get_json(&s, "/alarms?limit=2").await;
    assert_eq!(p1["items"].as_array().unwrap().len(), 2);
    let cursor = p1["next_cursor"].as_str().unwrap().to_string();
    let p2 = get_json(&s, &format!("/alarms?limit=2&cursor={cursor}")).await;
    assert_eq!(p2["items"].as_array().unwrap().len(), 1);
    assert!(p2["next_cursor"].is_null());
    let ids: Vec<i64> = p1["items"]
        .as_array()
        .unwrap()
        .iter()
        .chain(p2["items"].as_array().unwrap())
        .map(|a| a["id"].as_i64().unwrap())
        .collect();
    assert_eq!(ids, vec![3, 2, 1]);
    assert_eq!(
        get_json(&s, "/alarms?vehicle=v1&kind=actuator_fault").await["items"]
            .as_array()
            .unwrap()
            .len(),
        1
    );
    assert_eq!(
        get_json(&s, "/alarms?status=ACTIVE_UNACK").await["items"]
            .as_array()
            .unwrap()
            .len(),
        0
    );
    assert_eq!(
        get_json(&s, "/alarms?since=2999-01-01T00:00:00Z").await["items"]
            .as_array()
            .unwrap()
            .len(),
        0
    );
    s.stop().await;
}
