//! The friction history: each streaming vehicle's friction recorded on a schedule, paged
//! by `GET /vehicles/{id}/friction`, expired after the retention.

use crate::common::*;
use serde_json::{Value, json};
use std::time::Duration;
use ugv_fdi::client::VehicleStream;
use ugv_fdi::detector::{Excitation, FrictionSource};
use ugv_fdi::server::store::{AtText, Database, FrictionPoint, Store};
use ugv_fdi::sim::trajectory::Trajectory;
use ugv_fdi::sim::{SimConfig, Simulator};

ugv_fdi::on_both_backends!(
    the_friction_history_follows_the_estimate_and_pages,
    the_friction_history_past_its_retention_is_deleted,
);

/// Streams 40 s of a circle at β = 0.8 in `auto`, paced so that the history takes several
/// points; the points follow the estimate to the plant's friction, oldest first, and page.
async fn the_friction_history_follows_the_estimate_and_pages(db: Database) {
    let mut cfg = config(&db);
    cfg.friction_every = Duration::from_millis(150);
    let s = TestServer::start(cfg).await;
    let token = register(&s, "ugv1", json!({"friction": "auto"})).await;
    let mut sim = SimConfig::new(Trajectory::turning_circle(2.0, 1.0));
    sim.plant.friction = 0.8;
    sim.duration = 40.0;
    sim.seed = 7;
    let run: Vec<_> = Simulator::new(sim).map(|r| r.sample).collect();
    let mut ws = VehicleStream::connect(&s.url, "ugv1", &token, true)
        .await
        .unwrap();
    for frame in run.chunks(400) {
        ws.send(frame).await.unwrap();
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    ws.close().await;
    let all = eventually_some("the history's points", || async {
        let page = get_json(&s, "/vehicles/ugv1/friction?limit=1000").await;
        let items = page["items"].as_array().unwrap().clone();
        (items.len() >= 8).then_some(items)
    })
    .await;
    let times: Vec<f64> = all.iter().map(|p| p["t"].as_f64().unwrap()).collect();
    assert!(
        times.windows(2).all(|w| w[0] < w[1]),
        "oldest first: {times:?}"
    );
    // From the prior (1.2, nothing learned) to the estimate of the plant's 0.8.
    assert_eq!(all[0]["source"], "prior", "{}", all[0]);
    let last = all.last().unwrap();
    assert_eq!(last["source"], "estimated", "{last}");
    assert_eq!(last["excitation"], "sufficient", "{last}");
    let b = last["estimate"].as_f64().unwrap();
    assert!((b - 0.8).abs() < 0.04, "{last}");
    assert!(
        (last["nominal"].as_f64().unwrap() - 0.8).abs() < 0.04,
        "{last}"
    );
    assert!(last["std_error"].as_f64().unwrap() > 0.0, "{last}");

    // Pages of two, by cursor, give the same points; `since` starts at a point's time.
    let mut paged: Vec<Value> = vec![];
    let mut cursor: Option<String> = None;
    loop {
        let q = match &cursor {
            Some(c) => format!("?limit=2&cursor={c}"),
            None => "?limit=2".into(),
        };
        let page = get_json(&s, &format!("/vehicles/ugv1/friction{q}")).await;
        paged.extend(page["items"].as_array().unwrap().iter().cloned());
        match page["next_cursor"].as_str() {
            Some(c) => cursor = Some(c.to_string()),
            None => break,
        }
        assert!(paged.len() <= all.len() + 2, "the pages end");
    }
    assert_eq!(paged[..all.len()], all[..]);
    let third = all[2]["at"].as_str().unwrap();
    let since = get_json(&s, &format!("/vehicles/ugv1/friction?since={third}")).await;
    assert_eq!(since["items"][0], all[2]);

    // Bad input is a clear 400; an unknown vehicle a 404.
    for q in [
        "?since=yesterday",
        "?limit=0",
        "?limit=1001",
        "?cursor=x",
        "?until=1",
    ] {
        let r = http()
            .get(s.api(&format!("/vehicles/ugv1/friction{q}")))
            .bearer_auth(ADMIN)
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 400, "{q}");
        assert_eq!(
            r.headers()["content-type"],
            "application/problem+json",
            "{q}"
        );
    }
    let r = http()
        .get(s.api("/vehicles/nobody/friction"))
        .bearer_auth(ADMIN)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 404);
    s.stop().await;
}

/// Points older than the retention (90 days by default) are deleted when the server starts;
/// younger ones stay.
async fn the_friction_history_past_its_retention_is_deleted(db: Database) {
    let s = TestServer::start(config(&db)).await;
    register(&s, "ugv1", json!({"friction": 1.0})).await;
    s.stop().await;
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_millis() as i64;
    let day = 86_400_000;
    let point = |age_days: i64| FrictionPoint {
        vehicle: "ugv1".into(),
        at: AtText(now - age_days * day),
        t: Some(1.0),
        estimate: Some(1.01),
        std_error: Some(0.01),
        nominal: 1.0,
        source: FrictionSource::Estimated,
        excitation: Excitation::Sufficient,
    };
    let store = Store::open(&db, 2).await.unwrap();
    store
        .add_friction(&[point(120), point(91), point(89), point(1)])
        .await
        .unwrap();
    store.close().await;
    let s = TestServer::start(config(&db)).await;
    let kept = eventually_some("the old points deleted", || async {
        let page = get_json(&s, "/vehicles/ugv1/friction").await;
        let items = page["items"].as_array().unwrap().clone();
        (items.len() == 2).then_some(items)
    })
    .await;
    let ages: Vec<i64> = kept
        .iter()
        .map(|p| {
            let at = ugv_fdi::server::clock::parse_rfc3339_utc(p["at"].as_str().unwrap()).unwrap();
            let ms = at
                .duration_since(std::time::UNIX_EPOCH)
                .unwrap()
                .as_millis() as i64;
            (now - ms + day / 2) / day
        })
        .collect();
    assert_eq!(ages, [89, 1]);
    s.stop().await;
}
