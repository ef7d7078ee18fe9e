//! The operator's view at fleet scale over real HTTP and WebSocket: the listing's filters,
//! order and pages, the summary, and the live fleet stream with its subscriptions, limits and
//! resume.

use crate::common::*;
use futures_util::{SinkExt, StreamExt};
use serde_json::{Value, json};
use std::collections::{BTreeMap, BTreeSet};
use std::time::Duration;
use tokio_tungstenite::tungstenite::Message;
use ugv_fdi::server::store::Database;
use ugv_fdi::sim::trajectory::Trajectory;
use ugv_fdi::sim::{SimConfig, Simulator};

ugv_fdi::on_both_backends!(
    the_listing_filters_orders_and_pages_the_fleet,
    the_fleet_stream_sends_changes_and_resumes,
);

/// No vehicle goes stale while a test reads the fleet: on a loaded machine, more than the
/// usual 30 s passed between a vehicle's last sample and a listing, which then moved it.
fn unhurried(db: &Database) -> ugv_fdi::server::ServerConfig {
    ugv_fdi::server::ServerConfig {
        stale_after: Duration::from_secs(3600),
        ..config(db)
    }
}

fn clean_run(duration: f64) -> Vec<ugv_fdi::dynamics::Sample> {
    let mut cfg = SimConfig::new(Trajectory::turning_circle(2.0, 1.0));
    cfg.duration = duration;
    Simulator::new(cfg).map(|r| r.sample).collect()
}

/// Three healthy vehicles, two in fault (the fault of `faulted_run` is active from 15 s to
/// 25 s), one that never streamed; returns once both faults show.
async fn fleet(s: &TestServer) {
    let clean = clean_run(10.0);
    let faulted = faulted_run(7, 20.0);
    for id in ["b-ok", "a-ok", "c-ok"] {
        let t = register(s, id, default_config()).await;
        post_samples(s, id, &t, &clean).await;
    }
    for id in ["z-bad", "m-bad"] {
        let t = register(s, id, default_config()).await;
        post_samples(s, id, &t, &faulted).await;
    }
    register(s, "new-one", default_config()).await;
    eventually("two vehicles in fault", || async {
        get_json(s, "/vehicles?state=fault").await["total"] == 2
    })
    .await;
}

fn ids(page: &Value) -> Vec<String> {
    page["items"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v["id"].as_str().unwrap().to_string())
        .collect()
}

async fn the_listing_filters_orders_and_pages_the_fleet(db: Database) {
    let s = TestServer::start(unhurried(&db)).await;
    fleet(&s).await;

    // Most urgent first, the latest to enter its state first within it (m-bad's fault was
    // raised after z-bad's, c-ok armed last); every vehicle without a limit.
    let all = get_json(&s, "/vehicles").await;
    assert_eq!(
        ids(&all),
        ["m-bad", "z-bad", "new-one", "c-ok", "a-ok", "b-ok"]
    );
    assert_eq!(all["total"], 6);
    assert!(all["next_cursor"].is_null());
    let faults = get_json(&s, "/vehicles?state=fault").await;
    assert_eq!(ids(&faults), ["m-bad", "z-bad"]);
    assert!(
        faults["items"]
            .as_array()
            .unwrap()
            .iter()
            .all(|v| v["isolated_actuator"] == 3)
    );
    let two = get_json(&s, "/vehicles?state=fault&state=initializing&sort=id").await;
    assert_eq!(ids(&two), ["m-bad", "new-one", "z-bad"]);
    assert_eq!(ids(&get_json(&s, "/vehicles?q=b-&sort=id").await), ["b-ok"]);
    assert_eq!(get_json(&s, "/vehicles?q=nothing").await["total"], 0);
    // Never seen first, then the longest silent.
    let silent = ids(&get_json(&s, "/vehicles?sort=last_seen").await);
    assert_eq!(silent[0], "new-one");
    assert_eq!(
        &silent[1..4],
        ["b-ok", "a-ok", "c-ok"],
        "streamed first, silent longest"
    );

    // Pages of two: every vehicle once, in order, with the total on every page.
    let mut paged = Vec::new();
    let mut cursor: Option<String> = None;
    for _ in 0..4 {
        let path = match &cursor {
            Some(c) => format!("/vehicles?limit=2&cursor={c}"),
            None => "/vehicles?limit=2".into(),
        };
        let page = get_json(&s, &path).await;
        assert_eq!(page["total"], 6);
        paged.extend(ids(&page));
        cursor = page["next_cursor"].as_str().map(str::to_string);
        if cursor.is_none() {
            break;
        }
    }
    assert_eq!(paged, ids(&all));
    assert!(cursor.is_none(), "three pages of two");

    for (path, says) in [
        ("/vehicles?state=broken", "out_of_service"),
        ("/vehicles?limit=0", "1 to 1000"),
        ("/vehicles?sort=fastest", "severity"),
        ("/vehicles?cursor=nope", "cursor"),
        ("/vehicles?page=2", "unknown parameter"),
    ] {
        let (code, body) = get_with_status(&s, path).await;
        assert_eq!(code, 400, "{path}");
        assert!(
            body["detail"].as_str().unwrap().contains(says),
            "{path}: {body}"
        );
    }

    // The summary: counts per state, active alarms by kind, the oldest unacknowledged alarm.
    let sum = get_json(&s, "/fleet/summary").await;
    assert_eq!(sum["vehicles"], 6);
    assert_eq!(
        sum["states"],
        json!({"fault": 2, "unisolated": 0, "stale": 0, "out_of_service": 0, "initializing": 1, "healthy": 3})
    );
    assert_eq!(
        sum["active_alarms"],
        json!([{"kind": "actuator_fault", "actuator": 3, "count": 2}])
    );
    let oldest = &sum["oldest_unacknowledged"];
    let history = get_json(&s, "/alarms?status=ACTIVE_UNACK").await;
    let first_id = history["items"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a["id"].as_i64().unwrap())
        .min();
    assert_eq!(oldest["id"].as_i64(), first_id);
    // Acknowledged, it is no longer the oldest unacknowledged.
    let r = http()
        .post(s.api(&format!("/alarms/{}/ack", oldest["id"])))
        .bearer_auth(ADMIN)
        .json(&json!({"by": "test"}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    let sum = get_json(&s, "/fleet/summary").await;
    assert_ne!(sum["oldest_unacknowledged"]["id"], oldest["id"]);
    assert_eq!(
        sum["active_alarms"][0]["count"], 2,
        "acknowledged, still active"
    );
    let (code, _) = get_with_status(&s, "/fleet/summary").await;
    assert_eq!(code, 200);
    let r = http().get(s.api("/fleet/summary")).send().await.unwrap();
    assert_eq!(r.status(), 401);
    s.stop().await;
}

type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

async fn connect(s: &TestServer, query: &str) -> Ws {
    use tokio_tungstenite::tungstenite::client::IntoClientRequest;
    let url = format!(
        "{}?{query}",
        s.api("/fleet/stream").replace("http://", "ws://")
    );
    let mut req = url.into_client_request().unwrap();
    req.headers_mut()
        .insert("authorization", format!("Bearer {ADMIN}").parse().unwrap());
    tokio_tungstenite::connect_async(req).await.unwrap().0
}

async fn next(ws: &mut Ws) -> Value {
    loop {
        let m = tokio::time::timeout(Duration::from_secs(20), ws.next())
            .await
            .expect("a fleet message")
            .expect("open")
            .unwrap();
        if let Message::Text(t) = m {
            return serde_json::from_str(&t).unwrap();
        }
    }
}

/// Messages until one of `kind` passes `done`.
async fn until(ws: &mut Ws, kind: &str, mut done: impl FnMut(&Value) -> bool) -> Value {
    loop {
        let m = next(ws).await;
        if m["type"] == kind && done(&m) {
            return m;
        }
    }
}

async fn subscribe(ws: &mut Ws, sub: Value) {
    ws.send(Message::Text(sub.to_string().into()))
        .await
        .unwrap();
}

async fn the_fleet_stream_sends_changes_and_resumes(db: Database) {
    let s = TestServer::start(unhurried(&db)).await;
    fleet(&s).await;

    let mut ws = connect(&s, "").await;
    let hello = next(&mut ws).await;
    assert_eq!(hello["type"], "hello");
    assert_eq!(hello["resumed"], false);
    assert_eq!(hello["max_ids"], 500);
    let sum = until(&mut ws, "summary", |_| true).await;
    assert_eq!(sum["summary"]["states"]["fault"], 2);
    assert_eq!(sum["summary"]["vehicles"], 6);

    // The fleet: every state at once (reset), then every position.
    subscribe(
        &mut ws,
        json!({"type": "subscribe", "fleet": true, "ids": ["a-ok"], "focus": "z-bad"}),
    )
    .await;
    let states = until(&mut ws, "states", |_| true).await;
    assert_eq!(states["reset"], true);
    let mut known: BTreeMap<String, Value> = states["changes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| (c["id"].as_str().unwrap().to_string(), c.clone()))
        .collect();
    assert_eq!(known.len(), 6);
    assert_eq!(known["z-bad"]["state"], "fault");
    assert_eq!(known["z-bad"]["isolated_actuator"], 3);
    assert_eq!(known["new-one"]["state"], "initializing");
    let positions = until(&mut ws, "positions", |_| true).await;
    assert_eq!(positions["reset"], true);
    let placed: BTreeSet<&str> = positions["items"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p[0].as_str().unwrap())
        .collect();
    assert_eq!(placed.len(), 5, "every vehicle that streamed: {placed:?}");
    let z = get_json(&s, "/vehicles/z-bad").await;
    let p = positions["items"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p[0] == "z-bad")
        .unwrap();
    for k in 0..3 {
        let exact = z["position"][k].as_f64().unwrap();
        assert!(
            (p[k + 1].as_f64().unwrap() - exact).abs() <= 0.005 + 1e-12,
            "{p} {exact}"
        );
    }
    // The watched vehicles' deltas: what a table row and a chart need.
    let watched = until(&mut ws, "vehicles", |m| {
        m["items"].as_array().unwrap().len() == 2
    })
    .await;
    let w: Vec<&str> = watched["items"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v["id"].as_str().unwrap())
        .collect();
    assert_eq!(w, ["a-ok", "z-bad"]);
    assert_eq!(watched["items"][1]["residuals"], z["residuals"]);
    assert_eq!(
        watched["items"][1]["samples_processed"],
        z["samples_processed"]
    );

    // A new vehicle and a state change arrive as deltas (no reset), with a new summary.
    let t = register(&s, "d-late", default_config()).await;
    // The board's summary comes before its states.
    let sum = until(&mut ws, "summary", |m| m["summary"]["vehicles"] == 7).await;
    assert_eq!(sum["summary"]["states"]["initializing"], 2);
    let added = until(&mut ws, "states", |_| true).await;
    assert_eq!(added["reset"], false);
    assert_eq!(added["seq"], sum["seq"], "one board, one change");
    assert_eq!(added["changes"].as_array().unwrap().len(), 1);
    assert_eq!(added["changes"][0]["id"], "d-late");
    let seq = added["seq"].as_u64().unwrap();
    known.insert("d-late".into(), added["changes"][0].clone());

    // Resume: after a reconnect with `since`, only the changes since then.
    ws.close(None).await.unwrap();
    post_samples(&s, "d-late", &t, &clean_run(10.0)).await;
    let mut ws = connect(&s, &format!("since={seq}")).await;
    let hello = next(&mut ws).await;
    assert_eq!(hello["resumed"], true, "{hello}");
    subscribe(&mut ws, json!({"type": "subscribe", "fleet": true})).await;
    let resumed = until(&mut ws, "states", |_| true).await;
    assert_eq!(resumed["reset"], false);
    let changed: Vec<&str> = resumed["changes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["id"].as_str().unwrap())
        .collect();
    assert_eq!(changed, ["d-late"], "only what changed since seq {seq}");
    assert_eq!(resumed["changes"][0]["state"], "healthy");
    // A board no longer held: everything again.
    let mut old = connect(&s, "since=999999").await;
    assert_eq!(next(&mut old).await["resumed"], false);
    old.close(None).await.unwrap();

    // A deleted vehicle: state null.
    let r = http()
        .delete(s.api("/vehicles/d-late"))
        .bearer_auth(ADMIN)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 204);
    let gone = until(&mut ws, "states", |m| m["changes"][0]["id"] == "d-late").await;
    assert!(gone["changes"][0]["state"].is_null());
    ws.close(None).await.unwrap();

    // A subscription that breaks the rules is closed with 1008 and the reason.
    for (bad, says) in [
        (
            json!({"type": "subscribe", "interval_ms": 10}),
            "200 to 60000",
        ),
        (
            json!({"type": "subscribe", "ids": ["no spaces"]}),
            "invalid vehicle id",
        ),
        (json!({"type": "watch"}), "not a subscription"),
    ] {
        let mut ws = connect(&s, "").await;
        subscribe(&mut ws, bad).await;
        let close = loop {
            match tokio::time::timeout(Duration::from_secs(10), ws.next())
                .await
                .unwrap()
            {
                Some(Ok(Message::Close(Some(f)))) => break f,
                Some(Ok(_)) => continue,
                other => panic!("no close frame: {other:?}"),
            }
        };
        assert_eq!(u16::from(close.code), 1008);
        assert!(close.reason.contains(says), "{}", close.reason);
    }
    // Without the operator token: no upgrade.
    let url = s.api("/fleet/stream").replace("http://", "ws://");
    let err = tokio_tungstenite::connect_async(url).await.unwrap_err();
    assert!(err.to_string().contains("401"), "{err}");
    s.stop().await;
}
