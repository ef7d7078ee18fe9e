//! Input the server must refuse, each with a clear error, and what it must count.

use crate::common::{ADMIN, TestServer, config, default_config, get_json, http, metric, register};
use serde_json::{Value, json};
use ugv_fdi::server::store::Database;

ugv_fdi::on_both_backends!(
    a_configuration_that_cannot_alarm_is_refused_with_its_field,
    impossible_timestamps_are_refused,
    samples_that_do_not_parse_are_refused_counted_and_listed_within_a_bound,
    a_second_acknowledgement_leaves_the_first_standing,
    websocket_endpoints_answer_a_plain_get_with_a_problem,
);

/// A plain GET on a WebSocket endpoint: 401 without a token (as any request), 426 with one,
/// problem+json both, and the description documents both.
async fn websocket_endpoints_answer_a_plain_get_with_a_problem(db: Database) {
    let s = TestServer::start(config(&db)).await;
    let token = register(&s, "ugv1", default_config()).await;
    for (path, good) in [
        ("/alarms/stream", ADMIN.to_string()),
        ("/vehicles/ugv1/stream", token),
    ] {
        for (bearer, code) in [(None, 401), (Some(good.as_str()), 426)] {
            let mut r = http().get(s.api(path));
            if let Some(b) = bearer {
                r = r.bearer_auth(b);
            }
            let r = r.send().await.unwrap();
            assert_eq!(r.status().as_u16(), code, "{path}");
            assert_eq!(
                r.headers()["content-type"],
                "application/problem+json",
                "{path}"
            );
        }
    }
    let spec = http()
        .get(format!("{}/openapi.json", s.url))
        .send()
        .await
        .unwrap()
        .json::<Value>()
        .await
        .unwrap();
    let paths = &spec["paths"];
    for code in ["101", "401", "426"] {
        assert!(paths["/api/v1/alarms/stream"]["get"]["responses"][code].is_object());
        assert!(paths["/api/v1/vehicles/{id}/stream"]["get"]["responses"][code].is_object());
    }
    for code in ["200", "201", "400", "401", "403", "413"] {
        assert!(
            paths["/api/v1/vehicles/{id}"]["put"]["responses"][code].is_object(),
            "PUT documents {code}"
        );
    }
    s.stop().await;
}

async fn put(s: &TestServer, id: &str, body: Value) -> (u16, Value) {
    let r = http()
        .put(s.api(&format!("/vehicles/{id}")))
        .bearer_auth(ADMIN)
        .json(&body)
        .send()
        .await
        .unwrap();
    let status = r.status().as_u16();
    (status, r.json().await.unwrap_or(Value::Null))
}

async fn a_configuration_that_cannot_alarm_is_refused_with_its_field(db: Database) {
    let s = TestServer::start(config(&db)).await;
    for (body, field) in [
        (json!({"noise": {"x": 1e308}}), "noise.x"),
        (json!({"friction": 1e308}), "friction"),
        (json!({"params": {"wheel_radius": 1e-320}}), "wheel_radius"),
        (json!({"params": {"mass": 1e9}}), "mass"),
        (json!({"params": {"half_width": 0.0}}), "half_width"),
        (json!({"noise": {"theta_dot": -1.0}}), "noise.theta_dot"),
    ] {
        let (status, problem) = put(&s, "odd", body.clone()).await;
        assert_eq!(status, 400, "{body}: {problem}");
        let detail = problem["detail"].as_str().unwrap();
        assert!(detail.contains(field), "{body}: {detail}");
    }
    // serde would read the struct from an array of its fields; a configuration is an object.
    let (status, problem) = put(&s, "odd", json!([null, null])).await;
    assert_eq!(status, 400, "{problem}");
    assert!(problem["detail"].as_str().unwrap().contains("JSON object"));
    let v = get_json(&s, "/vehicles").await;
    assert_eq!(v["items"].as_array().map(Vec::len), Some(0), "{v}");
    assert_eq!(put(&s, "fine", default_config()).await.0, 201);
    s.stop().await;
}

async fn impossible_timestamps_are_refused(db: Database) {
    let s = TestServer::start(config(&db)).await;
    for since in [
        "2026-13-45T99:99:99Z",
        "2026-02-29T00:00:00Z",
        "2026-12-13T08:16:09junkZ",
    ] {
        let r = http()
            .get(s.api(&format!("/alarms?since={since}")))
            .bearer_auth(ADMIN)
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 400, "{since}");
        assert_eq!(
            r.headers()["content-type"],
            "application/problem+json",
            "{since}"
        );
    }
    let r = http()
        .get(s.api("/alarms?since=2024-02-29T23:59:59.5Z"))
        .bearer_auth(ADMIN)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    s.stop().await;
}

async fn samples_that_do_not_parse_are_refused_counted_and_listed_within_a_bound(db: Database) {
    let s = TestServer::start(config(&db)).await;
    let token = register(&s, "ugv1", default_config()).await;
    let post = |body: String| {
        let token = token.clone();
        let url = s.api("/vehicles/ugv1/samples");
        async move {
            let r = http()
                .post(url)
                .bearer_auth(token)
                .header("content-type", "application/json")
                .body(body)
                .send()
                .await
                .unwrap();
            assert_eq!(r.status(), 200);
            r.json::<Value>().await.unwrap()
        }
    };
    // A duplicate key is refused, not resolved by the last one.
    let ack = post(
        r#"[{"t": 0, "y": [0,0,0,0], "tau": [0,0,0,0]},
            {"t": 0.01, "t": 9, "y": [0,0,0,0], "tau": [0,0,0,0]},
            {"t": 0.02, "y": [0,0,0,0], "tau": [0,0,0,0]}]"#
            .into(),
    )
    .await;
    assert_eq!(ack["accepted"], 2, "{ack}");
    assert_eq!(ack["rejected_count"], 1);
    assert_eq!(ack["rejected"][0]["index"], 1);
    assert!(
        ack["rejected"][0]["reason"]
            .as_str()
            .unwrap()
            .contains("duplicate field"),
        "{ack}"
    );
    // 20,000 items that are not samples: listed up to 100, counted in full, everywhere.
    let junk: Vec<Value> = (0..20_000).map(|k| json!({"t": k, "y": "no"})).collect();
    let ack = post(Value::from(junk).to_string()).await;
    assert_eq!(ack["accepted"], 0);
    assert_eq!(ack["rejected_count"], 20_000);
    assert_eq!(ack["rejected"].as_array().unwrap().len(), 100);
    let v = get_json(&s, "/vehicles/ugv1").await;
    assert_eq!(v["samples_rejected"], 20_001, "{v}");
    assert_eq!(v["samples_processed"], 2);
    assert_eq!(
        metric(&s.url, "ugv_fdi_samples_rejected_total").await,
        20_001.0
    );
    s.stop().await;
}

async fn a_second_acknowledgement_leaves_the_first_standing(db: Database) {
    let s = TestServer::start(config(&db)).await;
    let token = register(&s, "ugv1", default_config()).await;
    let run = crate::common::faulted_run(7, 20.0);
    let mut ws = ugv_fdi::client::VehicleStream::connect(&s.url, "ugv1", &token, true)
        .await
        .unwrap();
    for chunk in run.chunks(200) {
        ws.send(chunk).await.unwrap();
    }
    // The alarm is committed a moment after the ack of the frame that raised it.
    crate::common::eventually("the alarm", || async {
        get_json(&s, "/alarms?vehicle=ugv1").await["items"][0]["id"].is_i64()
    })
    .await;
    let alarms = get_json(&s, "/alarms?vehicle=ugv1").await;
    let id = alarms["items"][0]["id"].as_i64().unwrap();
    let ack = |by: &'static str| {
        let url = s.api(&format!("/alarms/{id}/ack"));
        async move {
            let r = http()
                .post(url)
                .bearer_auth(ADMIN)
                .json(&json!({"by": by, "comment": format!("seen by {by}")}))
                .send()
                .await
                .unwrap();
            (r.status().as_u16(), r.json::<Value>().await.unwrap())
        }
    };
    let (status, first) = ack("ana").await;
    assert_eq!(status, 200, "{first}");
    let seq = get_json(&s, "/alarms?vehicle=ugv1").await["items"][0]["seq"].clone();
    let (status, problem) = ack("bob").await;
    assert_eq!(status, 409, "{problem}");
    assert!(
        problem["detail"].as_str().unwrap().contains("ana"),
        "{problem}"
    );
    let now = &get_json(&s, "/alarms?vehicle=ugv1").await["items"][0];
    assert_eq!(now["acked_by"], "ana");
    assert_eq!(now["comment"], "seen by ana");
    assert_eq!(now["acked_at"], first["acked_at"]);
    assert_eq!(now["seq"], seq, "no new event");
    let (status, _) = {
        let r = http()
            .post(s.api("/alarms/999999/ack"))
            .bearer_auth(ADMIN)
            .json(&json!({"by": "ana"}))
            .send()
            .await
            .unwrap();
        (r.status().as_u16(), ())
    };
    assert_eq!(status, 404);
    ws.close().await;
    s.stop().await;
}
