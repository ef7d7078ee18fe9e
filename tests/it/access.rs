//! Operator teams against the real server: the role matrix generated from /openapi.json
//! (every operator operation × seven kinds of caller), and a scripted session whose audit
//! trail, acknowledgements and revocations are read back.

use crate::common::{
    ADMIN, TestServer, config, default_config, eventually, eventually_some, faulted_run, http,
    make_token, post_samples, register,
};
use serde_json::{Value, json};
use std::collections::BTreeMap;
use std::time::Duration;
use tokio_tungstenite::tungstenite::Message;
use ugv_fdi::client::{AlarmStream, ClientError};
use ugv_fdi::on_both_backends;
use ugv_fdi::server::store::Database;

on_both_backends!(
    a_scoped_token_sees_only_its_vehicles_in_listings_summaries_and_streams,
    the_token_command_beside_a_running_server_makes_and_revokes_tokens,
    every_operation_answers_each_caller_as_its_description_says,
    a_scripted_session_is_audited_and_a_revocation_closes_its_sockets,
);

/// One cell of the matrix: the answer's status.
async fn call(s: &TestServer, method: &str, path: &str, token: Option<&str>, n: usize) -> u16 {
    let url = format!("{}{path}", s.url);
    let mut r = http().request(method.parse().unwrap(), url);
    if let Some(t) = token {
        r = r.bearer_auth(t);
    }
    r = match (method, path) {
        ("PUT", p) if p.ends_with("/assignee") => r.json(&json!({"name": "otto"})),
        ("PUT", p) if p.ends_with("/service") => r.json(&json!({"state": "maintenance"})),
        ("PUT", _) => r.json(&json!({"friction": 1.0})),
        ("POST", p) if p.ends_with("/notes") => r.json(&json!({"text": "seen"})),
        ("POST", p) if p.ends_with("/silences") => {
            let ends = ugv_fdi::server::clock::format_system_time(
                std::time::SystemTime::now() + Duration::from_secs(600),
            );
            r.json(&json!({"vehicle": "site-b-1", "ends_at": ends, "comment": "matrix"}))
        }
        ("POST", p) if p.ends_with("/tokens") => {
            r.json(&json!({"name": format!("made-{n}"), "role": "viewer"}))
        }
        ("POST", _) => r.json(&json!({"comment": "seen"})),
        _ => r,
    };
    r.send().await.unwrap().status().as_u16()
}

async fn every_operation_answers_each_caller_as_its_description_says(db: Database) {
    let s = TestServer::start(config(&db)).await;
    let spec: Value = http()
        .get(format!("{}/openapi.json", s.url))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    register(&s, "site-b-1", default_config()).await;
    let (_, viewer) = make_token(&s, json!({"name": "vera", "role": "viewer"})).await;
    let (_, operator) = make_token(&s, json!({"name": "otto", "role": "operator"})).await;
    let (_, admin) = make_token(&s, json!({"name": "ada", "role": "admin"})).await;
    let (_, scoped) = make_token(
        &s,
        json!({"name": "sam", "role": "viewer", "vehicles": "site-a-"}),
    )
    .await;
    let (revoked_id, revoked) = make_token(&s, json!({"name": "rex", "role": "admin"})).await;
    let r = http()
        .delete(s.api(&format!("/tokens/{revoked_id}")))
        .bearer_auth(ADMIN)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 204);
    let soon = ugv_fdi::server::clock::format_system_time(
        std::time::SystemTime::now() + Duration::from_millis(1500),
    );
    let (_, expired) = make_token(
        &s,
        json!({"name": "eve", "role": "admin", "expires_at": soon}),
    )
    .await;
    tokio::time::sleep(Duration::from_millis(1600)).await;

    // (caller, its token, its role's rank: none is below every role).
    let callers: [(&str, Option<&str>, Option<u8>); 7] = [
        ("no token", None, None),
        ("viewer", Some(&viewer), Some(0)),
        ("operator", Some(&operator), Some(1)),
        ("admin", Some(&admin), Some(2)),
        ("scoped viewer", Some(&scoped), Some(0)),
        ("revoked", Some(&revoked), None),
        ("expired", Some(&expired), None),
    ];
    let rank = |r: &str| ["viewer", "operator", "admin"].iter().position(|x| *x == r);
    let mut cells = 0;
    let mut seen: BTreeMap<u16, usize> = BTreeMap::new();
    let mut n = 0;
    for (template, item) in spec["paths"].as_object().unwrap() {
        for (method, op) in item.as_object().unwrap() {
            let Some(role) = op["x-role"].as_str() else {
                continue;
            };
            let needed = rank(role).unwrap() as u8;
            let documented: Vec<u16> = op["responses"]
                .as_object()
                .unwrap()
                .keys()
                .map(|k| k.parse().unwrap())
                .collect();
            // Vehicles out of the scoped viewer's scope; ids no alarm or token has.
            let path = template
                .replace("/vehicles/{id}", "/vehicles/site-b-1")
                .replace("/alarms/{id}", "/alarms/987654")
                .replace("/tokens/{id}", "/tokens/987654")
                .replace("/silences/{id}", "/silences/987654");
            let names_a_vehicle = path.contains("/vehicles/site-b-1");
            let method = method.to_uppercase();
            for (who, t, have) in callers {
                n += 1;
                let got = call(&s, &method, &path, t, n).await;
                let want: &[u16] = match have {
                    None => &[401],
                    Some(h) if h < needed => &[403],
                    Some(_) if who == "scoped viewer" && names_a_vehicle => &[404],
                    _ => &[],
                };
                let cell = format!("{method} {path} as {who}: {got}");
                if want.is_empty() {
                    assert!(
                        documented.contains(&got),
                        "{cell}, documented {documented:?}"
                    );
                    assert!(got != 401, "{cell}");
                    assert!(got != 403, "{cell}: the role suffices");
                } else {
                    assert!(want.contains(&got), "{cell}, expected {want:?}");
                    assert!(
                        documented.contains(&got),
                        "{cell}, documented {documented:?}"
                    );
                }
                *seen.entry(got).or_default() += 1;
                cells += 1;
            }
            if method == "DELETE" && path.contains("/vehicles/") {
                // The admins deleted it: back for the next operation.
                if http()
                    .get(s.api("/vehicles/site-b-1"))
                    .bearer_auth(ADMIN)
                    .send()
                    .await
                    .unwrap()
                    .status()
                    == 404
                {
                    register(&s, "site-b-1", default_config()).await;
                }
            }
        }
    }
    eprintln!("role matrix: {cells} cells, statuses {seen:?}");
    assert_eq!(cells, 24 * 7, "24 operator operations × 7 callers");
    s.stop().await;
}

async fn audit(s: &TestServer, query: &str) -> Vec<Value> {
    let v: Value = http()
        .get(s.api(&format!("/audit{query}")))
        .bearer_auth(ADMIN)
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    v["items"].as_array().unwrap().clone()
}

async fn a_scripted_session_is_audited_and_a_revocation_closes_its_sockets(db: Database) {
    let s = TestServer::start(config(&db)).await;
    let (alice_id, alice) = make_token(&s, json!({"name": "alice", "role": "operator"})).await;
    let (bob_id, bob) = make_token(&s, json!({"name": "bob", "role": "viewer"})).await;
    let r = http()
        .post(s.api("/tokens"))
        .bearer_auth(ADMIN)
        .json(&json!({"name": "alice", "role": "viewer"}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 409, "a live name is unique");
    let device = register(&s, "ugv1", default_config()).await;
    post_samples(&s, "ugv1", &device, &faulted_run(7, 20.0)).await;
    let alarm = eventually_some("the fault's alarm", || async {
        let v: Value = http()
            .get(s.api("/alarms?vehicle=ugv1"))
            .bearer_auth(&bob)
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        v["items"][0]["id"].as_i64()
    })
    .await;
    let ack = |t: &str, body: Value| {
        http()
            .post(s.api(&format!("/alarms/{alarm}/ack")))
            .bearer_auth(t.to_string())
            .json(&body)
            .send()
    };
    // Bob may look, not acknowledge; the refusal names the role.
    let r = ack(&bob, json!({"comment": "mine"})).await.unwrap();
    assert_eq!(r.status(), 403);
    let p: Value = r.json().await.unwrap();
    assert!(
        p["detail"].as_str().unwrap().contains("operator role"),
        "{p}"
    );
    let r = ack(&alice, json!({"by": "mallory"})).await.unwrap();
    assert_eq!(r.status(), 400, "a named token acknowledges as itself");
    let r = ack(&alice, json!({"comment": "wheel 3 replaced"}))
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    let a: Value = r.json().await.unwrap();
    assert_eq!(a["acked_by"], "alice");
    // Alice notes it and takes it; the alarm stream carries both, and the alarm its story.
    let mut events = AlarmStream::connect(&s.url, &alice, None).await.unwrap();
    let r = http()
        .post(s.api(&format!("/alarms/{alarm}/notes")))
        .bearer_auth(&alice)
        .json(&json!({"text": "bearing noise on wheel 3"}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 201);
    let r = http()
        .put(s.api(&format!("/alarms/{alarm}/assignee")))
        .bearer_auth(&alice)
        .json(&json!({"name": "alice"}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    assert_eq!(r.json::<Value>().await.unwrap()["assignee"], "alice");
    let noted = events.next_alarm().await.unwrap();
    assert_eq!(noted.event.as_str(), "noted");
    let remark = noted.remark.unwrap();
    assert_eq!(
        (remark.by.as_str(), remark.text.as_deref()),
        ("alice", Some("bearing noise on wheel 3"))
    );
    let assigned = events.next_alarm().await.unwrap();
    assert_eq!(assigned.event.as_str(), "assigned");
    assert_eq!(assigned.alarm.assignee.as_deref(), Some("alice"));
    assert_eq!(assigned.seq, noted.seq + 1);
    let r = http()
        .post(s.api(&format!("/alarms/{alarm}/notes")))
        .bearer_auth(&bob)
        .json(&json!({"text": "I saw it too"}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 403, "a viewer writes no notes");
    let detail: Value = http()
        .get(s.api(&format!("/alarms/{alarm}")))
        .bearer_auth(&bob)
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let story: Vec<String> = detail["events"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|e| e["event"] != "updated")
        .map(|e| format!("{} {} {}", e["event"].as_str().unwrap(), e["by"], e["text"]))
        .collect();
    assert_eq!(
        story,
        [
            "raised null null",
            "acked \"alice\" \"wheel 3 replaced\"",
            "noted \"alice\" \"bearing noise on wheel 3\"",
            "assigned \"alice\" null",
        ]
    );
    // A wrong token, twice in a minute: one audit row.
    for _ in 0..2 {
        let r = ack("not-a-token", json!({})).await.unwrap();
        assert_eq!(r.status(), 401);
    }

    // Bob's alarm stream closes with 1008 when his token is revoked.
    let mut stream = AlarmStream::connect(&s.url, &bob, None).await.unwrap();
    let r = http()
        .delete(s.api(&format!("/tokens/{bob_id}")))
        .bearer_auth(ADMIN)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 204);
    let closed = tokio::time::timeout(Duration::from_secs(5), stream.next_alarm()).await;
    match closed.expect("closed at once") {
        Err(ClientError::Closed(c)) => {
            assert_eq!((c.code, c.reason.as_str()), (1008, "token revoked"))
        }
        other => panic!("expected a close, got {other:?}"),
    }
    let r = http()
        .get(s.api("/vehicles"))
        .bearer_auth(&bob)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 401);

    // GET /tokens: no secrets, the revoked one gone, alice's last use written.
    eventually("alice's last use", || async {
        let v: Value = http()
            .get(s.api("/tokens"))
            .bearer_auth(ADMIN)
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        let items = v["items"].as_array().unwrap();
        assert!(
            items
                .iter()
                .all(|t| t.get("token").is_none() && t["id"] != bob_id)
        );
        items
            .iter()
            .any(|t| t["id"] == alice_id && t["last_used_at"].is_string())
    })
    .await;

    let rows = audit(&s, "").await;
    let story: Vec<String> = rows
        .iter()
        .rev()
        .map(|r| {
            format!(
                "{} {} {} {} {}",
                r["actor"].as_str().unwrap(),
                r["role"].as_str().unwrap_or("-"),
                r["action"].as_str().unwrap(),
                r["target"].as_str().unwrap(),
                r["outcome"].as_str().unwrap()
            )
        })
        .collect();
    eprintln!(
        "audit of the session, oldest first:\n  {}",
        story.join("\n  ")
    );
    let alarm_target = format!("alarms/{alarm}");
    assert_eq!(
        story,
        [
            format!("bootstrap admin create_token tokens/{alice_id} ok"),
            format!("bootstrap admin create_token tokens/{bob_id} ok"),
            "bootstrap admin create_token tokens failed".into(),
            "bootstrap admin register_vehicle vehicles/ugv1 ok".into(),
            format!("bob viewer ack_alarm {alarm_target} denied"),
            format!("alice operator ack_alarm {alarm_target} failed"),
            format!("alice operator ack_alarm {alarm_target} ok"),
            format!("alice operator note_alarm {alarm_target} ok"),
            format!("alice operator assign_alarm {alarm_target} ok"),
            format!("bob viewer note_alarm {alarm_target} denied"),
            format!("anonymous - ack_alarm {alarm_target} unauthenticated"),
            format!("bootstrap admin revoke_token tokens/{bob_id} ok"),
            "anonymous - list_vehicles vehicles unauthenticated".into(),
        ]
    );
    let acked = &rows
        .iter()
        .find(|r| r["outcome"] == "ok" && r["action"] == "ack_alarm")
        .unwrap();
    assert_eq!(acked["detail"]["comment"], "wheel 3 replaced");
    // The filters and the cursor.
    assert_eq!(audit(&s, "?actor=alice").await.len(), 4);
    assert_eq!(audit(&s, &format!("?target={alarm_target}")).await.len(), 7);
    assert_eq!(audit(&s, "?target=tokens/").await.len(), 3);
    let page: Value = http()
        .get(s.api("/audit?limit=4"))
        .bearer_auth(ADMIN)
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let cursor = page["next_cursor"].as_str().unwrap();
    let rest = audit(&s, &format!("?limit=100&cursor={cursor}")).await;
    assert_eq!(rest.len(), rows.len() - 4);
    let r = http()
        .get(s.api("/audit"))
        .bearer_auth(&alice)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 403, "the audit is the admins'");
    let (_, site_admin) = make_token(
        &s,
        json!({"name": "sia", "role": "admin", "vehicles": "site-a-"}),
    )
    .await;
    let r = http()
        .get(s.api("/audit"))
        .bearer_auth(&site_admin)
        .send()
        .await
        .unwrap();
    assert_eq!(
        r.status(),
        403,
        "nor a scoped admin's: it names every vehicle"
    );
    s.stop().await;
}

/// `ugv-fdi token ARGS --db DB`: its stdout, and whether it succeeded.
async fn token_command(db: &Database, args: &[&str]) -> (String, bool) {
    let db_arg = match db {
        Database::Sqlite(p) => p.display().to_string(),
        Database::Postgres(u) => u.clone(),
    };
    let out = tokio::process::Command::new(env!("CARGO_BIN_EXE_ugv-fdi"))
        .arg("token")
        .args(args)
        .args(["--db", &db_arg])
        .output()
        .await
        .unwrap();
    if !out.status.success() {
        eprintln!("token {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    }
    (String::from_utf8(out.stdout).unwrap(), out.status.success())
}

async fn the_token_command_beside_a_running_server_makes_and_revokes_tokens(db: Database) {
    let s = TestServer::start(config(&db)).await;
    // Open (migrated) before the command opens the same database.
    let health = format!("{}/healthz", s.url);
    eventually("the server is up", || async {
        http()
            .get(&health)
            .send()
            .await
            .is_ok_and(|r| r.status() == 200)
    })
    .await;
    let (secret, ok) = token_command(&db, &["create", "--name", "ci-bot", "--role", "admin"]).await;
    assert!(ok);
    let secret = secret.trim().to_string();
    assert_eq!(secret.len(), 64, "256 bits, hex");
    let url = s.api("/tokens");
    let status = |t: String| {
        let url = url.clone();
        async move {
            http()
                .get(url)
                .bearer_auth(t)
                .send()
                .await
                .unwrap()
                .status()
                .as_u16()
        }
    };
    assert_eq!(status(secret.clone()).await, 200, "known at its first use");
    let (_, ok) = token_command(&db, &["create", "--name", "ci-bot", "--role", "viewer"]).await;
    assert!(!ok, "a live name is unique");
    let (_, ok) = token_command(&db, &["create", "--name", "x", "--role", "root"]).await;
    assert!(!ok, "no such role");
    let (list, ok) = token_command(&db, &["list"]).await;
    assert!(
        ok && list.contains("ci-bot") && !list.contains(&secret),
        "{list}"
    );
    let id = list
        .lines()
        .nth(1)
        .unwrap()
        .split_whitespace()
        .next()
        .unwrap()
        .to_string();
    let (_, ok) = token_command(&db, &["revoke", &id]).await;
    assert!(ok);
    eventually("the revocation reaches the server", || async {
        status(secret.clone()).await == 401
    })
    .await;
    let (_, ok) = token_command(&db, &["revoke", &id]).await;
    assert!(!ok, "revoked once");
    let rows = audit(&s, "?actor=cli").await;
    let actions: Vec<&str> = rows.iter().map(|r| r["action"].as_str().unwrap()).collect();
    assert_eq!(actions, ["revoke_token", "create_token"]);
    s.stop().await;
}

type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

async fn ws(s: &TestServer, path: &str, token: &str) -> Ws {
    use tokio_tungstenite::tungstenite::client::IntoClientRequest;
    let mut req = s
        .api(path)
        .replace("http://", "ws://")
        .into_client_request()
        .unwrap();
    let bearer = format!("Bearer {token}").parse().unwrap();
    req.headers_mut().insert("authorization", bearer);
    tokio_tungstenite::connect_async(req).await.unwrap().0
}

/// The text messages a socket sends within `quiet` of each other.
async fn drain(ws: &mut Ws, quiet: Duration) -> Vec<Value> {
    use futures_util::StreamExt;
    let mut out = Vec::new();
    while let Ok(Some(Ok(m))) = tokio::time::timeout(quiet, ws.next()).await {
        if let Message::Text(t) = m {
            out.push(serde_json::from_str(&t).unwrap());
        }
    }
    out
}

async fn as_json(s: &TestServer, path: &str, token: &str) -> (u16, Value) {
    let r = http()
        .get(s.api(path))
        .bearer_auth(token)
        .send()
        .await
        .unwrap();
    (r.status().as_u16(), r.json().await.unwrap_or(Value::Null))
}

async fn a_scoped_token_sees_only_its_vehicles_in_listings_summaries_and_streams(db: Database) {
    let s = TestServer::start(config(&db)).await;
    for (id, seed) in [("site-a-1", 3), ("site-b-1", 4)] {
        let device = register(&s, id, default_config()).await;
        post_samples(&s, id, &device, &faulted_run(seed, 20.0)).await;
    }
    let (_, sam) = make_token(
        &s,
        json!({"name": "sam", "role": "viewer", "vehicles": "site-a-"}),
    )
    .await;
    eventually("both faults raised", || async {
        let (_, v) = as_json(&s, "/alarms", ADMIN).await;
        let items = v["items"].as_array().unwrap();
        ["site-a-1", "site-b-1"]
            .iter()
            .all(|id| items.iter().any(|a| a["vehicle"] == *id))
    })
    .await;

    let (_, list) = as_json(&s, "/vehicles", &sam).await;
    assert_eq!(list["total"], 1);
    assert_eq!(list["items"][0]["id"], "site-a-1");
    assert_eq!(as_json(&s, "/vehicles/site-b-1", &sam).await.0, 404);
    assert_eq!(
        as_json(&s, "/vehicles/site-b-1/friction", &sam).await.0,
        404
    );
    let (_, alarms) = as_json(&s, "/alarms", &sam).await;
    let alarms = alarms["items"].as_array().unwrap().clone();
    assert!(!alarms.is_empty() && alarms.iter().all(|a| a["vehicle"] == "site-a-1"));
    let other = as_json(&s, "/alarms?vehicle=site-b-1", ADMIN).await.1["items"][0]["id"].clone();
    assert_eq!(as_json(&s, &format!("/alarms/{other}"), &sam).await.0, 404);
    let (_, mine) = as_json(&s, "/fleet/summary", &sam).await;
    let (_, all) = as_json(&s, "/fleet/summary", ADMIN).await;
    let active = |v: &Value| -> u64 {
        v["active_alarms"]
            .as_array()
            .unwrap()
            .iter()
            .map(|a| a["count"].as_u64().unwrap())
            .sum()
    };
    assert_eq!(
        (mine["vehicles"].as_u64(), all["vehicles"].as_u64()),
        (Some(1), Some(2))
    );
    assert!(
        active(&mine) >= 1 && active(&all) == 2 * active(&mine),
        "{mine} {all}"
    );
    assert!(
        mine["oldest_unacknowledged"]["vehicle"] == "site-a-1",
        "{mine}"
    );

    // The alarm stream, replayed from the start: only site-a-1's events.
    let mut alarm_ws = ws(&s, "/alarms/stream?since_seq=0", &sam).await;
    let events = drain(&mut alarm_ws, Duration::from_millis(700)).await;
    let vehicles: std::collections::BTreeSet<&str> = events
        .iter()
        .filter(|m| m["type"] == "alarm")
        .map(|m| m["alarm"]["vehicle"].as_str().unwrap())
        .collect();
    assert_eq!(vehicles.into_iter().collect::<Vec<_>>(), ["site-a-1"]);

    // The fleet stream: its summary, the states and the deltas of site-a-1 alone, even when
    // the subscription names site-b-1.
    use futures_util::SinkExt;
    let mut fleet_ws = ws(&s, "/fleet/stream", &sam).await;
    let sub = json!({"type": "subscribe", "fleet": true, "ids": ["site-a-1", "site-b-1"]});
    fleet_ws
        .send(Message::Text(sub.to_string().into()))
        .await
        .unwrap();
    let messages = drain(&mut fleet_ws, Duration::from_millis(1500)).await;
    let of = |kind: &'static str| messages.iter().filter(move |m| m["type"] == kind);
    let summary = of("summary").next_back().expect("a summary");
    assert_eq!(summary["summary"]["vehicles"], 1, "{summary}");
    let mut seen = std::collections::BTreeSet::new();
    for m in of("states") {
        for c in m["changes"].as_array().unwrap() {
            seen.insert(c["id"].as_str().unwrap().to_string());
        }
    }
    for m in of("vehicles") {
        for v in m["items"].as_array().unwrap() {
            seen.insert(v["id"].as_str().unwrap().to_string());
        }
    }
    assert_eq!(seen.into_iter().collect::<Vec<_>>(), ["site-a-1"]);
    s.stop().await;
}
