//! The flight recorder through the API: an alarm keeps the residuals from 10 s before its
//! raise (at once) to 5 s after (once they have passed), and a vehicle's recent residuals are
//! there for a chart to open full.

use crate::common::*;
use serde_json::Value;
use ugv_fdi::client::VehicleStream;
use ugv_fdi::server::store::Database;

ugv_fdi::on_both_backends!(an_alarm_keeps_the_residuals_around_its_raise,);

fn times(trace: &Value) -> Vec<f64> {
    trace["points"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["t"].as_f64().unwrap())
        .collect()
}

async fn an_alarm_keeps_the_residuals_around_its_raise(db: Database) {
    let s = TestServer::start(config(&db)).await;
    let token = register(&s, "ugv1", default_config()).await;
    // Actuator 3 biased from 15 s to 25 s.
    let run = faulted_run(1, 30.0);
    let mut ws = VehicleStream::connect(&s.url, "ugv1", &token, false)
        .await
        .unwrap();
    let split = run.iter().position(|x| x.t >= 19.0).unwrap();
    for chunk in run[..split].chunks(50) {
        ws.send(chunk).await.unwrap();
    }
    let id = eventually_some("the raise", || async {
        let a = get_json(&s, "/alarms?vehicle=ugv1").await;
        a["items"][0]["id"].as_i64()
    })
    .await;
    let detail = get_json(&s, &format!("/alarms/{id}")).await;
    assert_eq!(
        (&detail["kind"], &detail["actuator"]),
        (&"actuator_fault".into(), &3.into())
    );
    let raised = detail["raised_t"].as_f64().unwrap();
    let trace = &detail["trace"];
    assert_eq!(trace["raised_t"].as_f64(), Some(raised));
    assert_eq!(
        trace["complete"], false,
        "19 s streamed, the raise + 5 s not yet"
    );
    let t = times(trace);
    // The 10 s before the raise at 10 Hz, and what has come since.
    assert!(
        (t[0] - (raised - 10.0)).abs() < 0.11,
        "{} for a raise at {raised}",
        t[0]
    );
    assert!(
        t.windows(2).all(|w| (w[1] - w[0] - 0.1).abs() < 0.011),
        "10 Hz"
    );
    assert!(*t.last().unwrap() < 19.0);
    // At the raise the trace shows actuator 3's signature (paper Table 2): every residual
    // but r3 over its threshold. The raise follows the signature held for `raise_hold`
    // (0.2 s), so the last point at or before it (at most 0.1 s before, at 10 Hz) shows it.
    let at_raise = trace["points"]
        .as_array()
        .unwrap()
        .iter()
        .rfind(|p| p["t"].as_f64().unwrap() <= raised)
        .unwrap();
    assert!(raised - at_raise["t"].as_f64().unwrap() < 0.11);
    let over: Vec<bool> = (0..4)
        .map(|j| at_raise["residuals"][j].as_f64() > at_raise["thresholds"][j].as_f64())
        .collect();
    assert_eq!(over, [true, true, false, true], "{at_raise}");

    for chunk in run[split..].chunks(50) {
        ws.send(chunk).await.unwrap();
    }
    let detail = eventually_some("the completed trace", || async {
        let d = get_json(&s, &format!("/alarms/{id}")).await;
        (d["trace"]["complete"] == true).then_some(d)
    })
    .await;
    let t = times(&detail["trace"]);
    assert!(
        (t.last().unwrap() - (raised + 5.0)).abs() < 0.11,
        "{:?}",
        t.last()
    );
    assert!((150..=152).contains(&t.len()), "{} points", t.len());

    let recent = get_json(&s, "/vehicles/ugv1/residuals?since=25").await;
    let t = times(&recent);
    assert!(t.iter().all(|t| *t >= 25.0) && t.len() >= 49, "{t:?}");
    assert!((t.last().unwrap() - run.last().unwrap().t).abs() < 0.11);
    let all = times(&get_json(&s, "/vehicles/ugv1/residuals").await);
    assert_eq!(all.len(), 101, "the last 10 s at 10 Hz");
    let r = http()
        .get(s.api("/vehicles/nobody/residuals"))
        .bearer_auth(ADMIN)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 404);
    s.stop().await;
}
