//! `/foxglove` against Foxglove's own client code (the npm package @foxglove/ws-protocol,
//! run by Node.js; `.ci/run` installs it into tests/foxglove), and the protocol's details
//! (subprotocols, advertise, unadvertise) with a raw WebSocket.

use crate::common::*;
use futures_util::{SinkExt, StreamExt};
use serde_json::{Value, json};
use std::path::PathBuf;
use std::time::Duration;
use tokio::io::AsyncBufReadExt;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::{Message, http::HeaderValue};
use ugv_fdi::client::VehicleStream;
use ugv_fdi::server::store::Database;

ugv_fdi::on_both_backends!(
    the_foxglove_client_gets_residuals_with_their_schema_and_the_alarm,
    channels_follow_the_fleet_in_either_subprotocol,
    an_allowed_origin_may_pass_the_token_in_the_url,
    message_frames_stop_at_unsubscribe,
);

fn client_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/foxglove")
}

/// Whether Node.js and the client package are there; a loud SKIPPED (a failure under CI).
fn node_ready() -> bool {
    let ok = client_dir()
        .join("node_modules/@foxglove/ws-protocol")
        .is_dir()
        && std::process::Command::new("node")
            .arg("--version")
            .output()
            .is_ok();
    if !ok {
        if std::env::var("CI").as_deref() == Ok("true") {
            panic!("the Foxglove client is required in CI (.ci/run runs npm ci in tests/foxglove)");
        }
        eprintln!(
            "\n!!!!! SKIPPED: no Node.js or no tests/foxglove/node_modules; `npm ci --prefix tests/foxglove` to run the Foxglove client test !!!!!\n"
        );
    }
    ok
}

async fn the_foxglove_client_gets_residuals_with_their_schema_and_the_alarm(db: Database) {
    if !node_ready() {
        return;
    }
    let s = TestServer::start(config(&db)).await;
    let token = register(&s, "ugv1", default_config()).await;
    let ws_url = format!("{}/foxglove", s.url.replace("http://", "ws://"));
    let mut node = tokio::process::Command::new("node")
        .arg(client_dir().join("client.mjs"))
        .args([&ws_url, ADMIN, "ugv1", "20"])
        .current_dir(client_dir())
        .stdout(std::process::Stdio::piped())
        .kill_on_drop(true)
        .spawn()
        .unwrap();
    let mut lines = tokio::io::BufReader::new(node.stdout.take().unwrap()).lines();
    let mut seen = Vec::new();
    // Subscribed first, then the vehicle streams (actuator 3 faults at 15 s).
    while seen
        .iter()
        .filter(|l: &&Value| l["kind"] == "subscribed")
        .count()
        < 2
    {
        let l = lines
            .next_line()
            .await
            .unwrap()
            .expect("the client's output");
        seen.push(serde_json::from_str(&l).unwrap());
    }
    let mut ws = VehicleStream::connect(&s.url, "ugv1", &token, false)
        .await
        .unwrap();
    let streamer = tokio::spawn(async move {
        for chunk in faulted_run(1, 20.0).chunks(20) {
            ws.send(chunk).await.unwrap();
            // About real time at 10x: the session samples the status 20 times a second.
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    });
    let done = tokio::time::timeout(Duration::from_secs(60), async {
        while let Some(l) = lines.next_line().await.unwrap() {
            let v: Value = serde_json::from_str(&l).unwrap();
            let end = v["kind"] == "done" || v["kind"] == "error";
            seen.push(v);
            if end {
                break;
            }
        }
    })
    .await;
    assert!(done.is_ok(), "{seen:#?}");
    streamer.abort();
    let last = seen.last().unwrap();
    assert_eq!(last["kind"], "done", "{seen:#?}");
    assert_eq!(seen[0]["kind"], "serverInfo");
    assert_eq!(seen[0]["protocol"], "foxglove.websocket.v1");
    let alarm = seen.iter().find(|v| v["kind"] == "alarm").unwrap();
    assert_eq!(
        alarm,
        &json!({"kind": "alarm", "event": "raised", "vehicle": "ugv1", "actuator": 3})
    );
    let t: Vec<f64> = seen
        .iter()
        .filter(|v| v["kind"] == "residuals")
        .map(|v| v["t"].as_f64().unwrap())
        .collect();
    assert!(
        t.windows(2).all(|w| w[1] > w[0]),
        "vehicle time moves on: {t:?}"
    );
    s.stop().await;
}

type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

async fn next_text(ws: &mut Ws) -> Value {
    loop {
        let m = tokio::time::timeout(Duration::from_secs(10), ws.next())
            .await
            .expect("a message in time")
            .unwrap()
            .unwrap();
        if let Message::Text(t) = m {
            return serde_json::from_str(&t).unwrap();
        }
    }
}

async fn channels_follow_the_fleet_in_either_subprotocol(db: Database) {
    let s = TestServer::start(config(&db)).await;
    register(&s, "ugv1", default_config()).await;
    let url = format!("{}/foxglove", s.url.replace("http://", "ws://"));
    for (offered, chosen) in [
        ("foxglove.sdk.v1, foxglove.websocket.v1", "foxglove.sdk.v1"),
        ("foxglove.websocket.v1", "foxglove.websocket.v1"),
    ] {
        let mut req = url.as_str().into_client_request().unwrap();
        let h = req.headers_mut();
        h.insert("Sec-WebSocket-Protocol", HeaderValue::from_static(offered));
        h.insert(
            "Authorization",
            HeaderValue::from_str(&format!("Bearer {ADMIN}")).unwrap(),
        );
        let (mut ws, resp) = tokio_tungstenite::connect_async(req).await.unwrap();
        assert_eq!(resp.headers()["sec-websocket-protocol"], chosen);
        assert_eq!(next_text(&mut ws).await["op"], "serverInfo");
        let adv = next_text(&mut ws).await;
        assert_eq!(adv["op"], "advertise");
        let mut topics: Vec<&str> = adv["channels"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| c["topic"].as_str().unwrap())
            .collect();
        topics.sort();
        assert_eq!(
            topics,
            [
                "/alarms",
                "/ugv/ugv1/friction",
                "/ugv/ugv1/pose",
                "/ugv/ugv1/residuals"
            ]
        );
        for c in adv["channels"].as_array().unwrap() {
            let schema: Value = serde_json::from_str(c["schema"].as_str().unwrap()).unwrap();
            assert_eq!(schema["type"], "object", "{c}");
        }
        // A vehicle that comes is advertised, one that goes unadvertised.
        register(&s, "ugv2", default_config()).await;
        let adv = next_text(&mut ws).await;
        assert_eq!(adv["op"], "advertise");
        assert_eq!(adv["channels"].as_array().unwrap().len(), 3);
        let ugv2: Vec<i64> = adv["channels"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| c["id"].as_i64().unwrap())
            .collect();
        let r = http()
            .delete(s.api("/vehicles/ugv2"))
            .bearer_auth(ADMIN)
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 204);
        let gone = next_text(&mut ws).await;
        assert_eq!(gone["op"], "unadvertise");
        let mut ids: Vec<i64> = gone["channelIds"]
            .as_array()
            .unwrap()
            .iter()
            .map(|i| i.as_i64().unwrap())
            .collect();
        ids.sort();
        assert_eq!(ids, ugv2);
        // A subscription to no channel is a status, not a disconnection.
        let sub = json!({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": 9999}]});
        ws.send(Message::Text(sub.to_string().into()))
            .await
            .unwrap();
        assert_eq!(next_text(&mut ws).await["op"], "status");
        let _ = ws.close(None).await;
    }
    // Without a token: 401.
    let r = http()
        .get(format!("{}/foxglove", s.url))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 401);
    s.stop().await;
}

/// Foxglove's web app cannot set headers: `?access_token=` from an origin the operator
/// allowed (`serve --allow-origin`), and from no other.
async fn an_allowed_origin_may_pass_the_token_in_the_url(db: Database) {
    let mut cfg = config(&db);
    cfg.api.allowed_origins = vec!["https://app.foxglove.dev".into()];
    let s = TestServer::start(cfg).await;
    let url = format!(
        "{}/foxglove?access_token={ADMIN}",
        s.url.replace("http://", "ws://")
    );
    for (origin, ok) in [
        ("https://app.foxglove.dev", true),
        ("https://evil.example", false),
    ] {
        let mut req = url.as_str().into_client_request().unwrap();
        let h = req.headers_mut();
        h.insert("Origin", HeaderValue::from_static(origin));
        h.insert(
            "Sec-WebSocket-Protocol",
            HeaderValue::from_static("foxglove.websocket.v1"),
        );
        match tokio_tungstenite::connect_async(req).await {
            Ok((mut ws, _)) => {
                assert!(ok, "{origin} was let in");
                assert_eq!(next_text(&mut ws).await["op"], "serverInfo");
            }
            Err(tungstenite::Error::Http(r)) => {
                assert!(!ok, "{origin}: {}", r.status());
                assert_eq!(r.status(), 403);
            }
            Err(e) => panic!("{e}"),
        }
    }
    s.stop().await;
}

/// Binary frames (opcode 1, the subscription id, a ns timestamp, the JSON) while subscribed,
/// none after `unsubscribe`.
async fn message_frames_stop_at_unsubscribe(db: Database) {
    let s = TestServer::start(config(&db)).await;
    let token = register(&s, "ugv1", default_config()).await;
    let mut req = format!("{}/foxglove", s.url.replace("http://", "ws://"))
        .into_client_request()
        .unwrap();
    let h = req.headers_mut();
    h.insert(
        "Sec-WebSocket-Protocol",
        HeaderValue::from_static("foxglove.websocket.v1"),
    );
    h.insert(
        "Authorization",
        HeaderValue::from_str(&format!("Bearer {ADMIN}")).unwrap(),
    );
    let (mut ws, _) = tokio_tungstenite::connect_async(req).await.unwrap();
    next_text(&mut ws).await;
    let adv = next_text(&mut ws).await;
    let pose = adv["channels"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["topic"] == "/ugv/ugv1/pose")
        .unwrap()["id"]
        .clone();
    let sub = json!({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": pose}]});
    ws.send(Message::Text(sub.to_string().into()))
        .await
        .unwrap();
    let mut vehicle = VehicleStream::connect(&s.url, "ugv1", &token, false)
        .await
        .unwrap();
    let run = faulted_run(1, 4.0);
    vehicle.send(&run[..100]).await.unwrap();
    let frame = loop {
        match tokio::time::timeout(Duration::from_secs(10), ws.next())
            .await
            .unwrap()
            .unwrap()
            .unwrap()
        {
            Message::Binary(b) => break b,
            _ => continue,
        }
    };
    assert_eq!(frame[0], 1, "opcode");
    assert_eq!(u32::from_le_bytes(frame[1..5].try_into().unwrap()), 7);
    let ns = u64::from_le_bytes(frame[5..13].try_into().unwrap());
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64;
    assert!(now - ns < 10_000_000_000, "a recent timestamp");
    let pose: Value = serde_json::from_slice(&frame[13..]).unwrap();
    assert!(
        (pose["t"].as_f64().unwrap() - run[99].t).abs() < 1e-9,
        "{pose}"
    );
    assert_eq!(pose["x"].as_f64(), Some(run[99].y[0]));
    let unsub = json!({"op": "unsubscribe", "subscriptionIds": [7]});
    ws.send(Message::Text(unsub.to_string().into()))
        .await
        .unwrap();
    // What was in flight may still arrive; after a moment, nothing more does.
    tokio::time::sleep(Duration::from_millis(300)).await;
    while let Ok(Some(_)) = tokio::time::timeout(Duration::from_millis(50), ws.next()).await {}
    vehicle.send(&run[100..200]).await.unwrap();
    let more = tokio::time::timeout(Duration::from_millis(500), async {
        loop {
            if let Some(Ok(Message::Binary(_))) = ws.next().await {
                return;
            }
        }
    })
    .await;
    assert!(more.is_err(), "a frame after unsubscribe");
    s.stop().await;
}
