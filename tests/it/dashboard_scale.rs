//! The dashboard at fleet scale, in a real browser: 1,000 vehicles streaming from the load
//! generator, one in fifty faulted. The tiles agree with `/fleet/summary`, the table leads
//! with a faulted vehicle and holds one page of rows, a new fault reaches the tiles and the
//! top of the table within a second, and one open dashboard costs under 50 kB/s while no
//! state changes (bytes read off DevTools' network events).
//!
//! `UGV_FDI_OLD_STATIC=DIR cargo test --test it -- --ignored old_dashboard` measures a
//! dashboard of another version (its index.html, app.js and style.css, served in place of
//! this one's) on the same fleet, for a before-and-after comparison.

use crate::common::*;
use crate::dashboard::{Browser, chromium};
use serde_json::{Value, json};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use ugv_fdi::client::AlarmStream;
use ugv_fdi::client::load::{self, LoadOptions};
use ugv_fdi::server::store::{Backend, Database, scratch};

/// Vehicles streaming; `UGV_FDI_DASHBOARD_VEHICLES=10000` measures a larger fleet.
fn vehicles() -> usize {
    std::env::var("UGV_FDI_DASHBOARD_VEHICLES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1000)
}
/// Frames of 10 samples at 20 Hz: what fleets stream, and light enough for two cores shared
/// with the browser.
const RATE: f64 = 20.0;
/// Streaming seconds; the load's faults come at half time.
const DURATION: f64 = 60.0;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn dashboard_at_1000_vehicles() {
    scratch::run_on(Backend::Sqlite, "dashboard_at_1000_vehicles", |db| {
        at_scale(db, None)
    })
    .await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "a measurement of another version's dashboard: UGV_FDI_OLD_STATIC=DIR"]
async fn old_dashboard_at_1000_vehicles() {
    let dir = PathBuf::from(std::env::var("UGV_FDI_OLD_STATIC").expect("UGV_FDI_OLD_STATIC"));
    scratch::run_on(Backend::Sqlite, "old_dashboard_at_1000_vehicles", |db| {
        at_scale(db, Some(dir))
    })
    .await;
}

async fn summary(s: &TestServer) -> Value {
    get_json(s, "/fleet/summary").await
}

/// Polls the server until `done` holds (the fleet's own pace: minutes, not seconds).
async fn server_until(s: &TestServer, what: &str, done: impl Fn(&Value) -> bool) -> Value {
    let end = Instant::now() + Duration::from_secs(200);
    loop {
        let v = summary(s).await;
        if done(&v) {
            return v;
        }
        assert!(Instant::now() < end, "the fleet never reached {what}: {v}");
        tokio::time::sleep(Duration::from_millis(250)).await;
    }
}

/// Opens the page; `old`: the static files of another version are served in place of this
/// one's (DevTools' Fetch domain answers for them).
async fn open(b: &mut Browser, url: &str, old: Option<&Path>) {
    b.call("Network.enable", json!({})).await;
    b.call("Performance.enable", json!({})).await;
    let Some(dir) = old else {
        b.call("Page.navigate", json!({"url": url})).await;
        return;
    };
    b.call("Fetch.enable", json!({"patterns": [{"urlPattern": "*"}]}))
        .await;
    b.send("Page.navigate", json!({"url": url})).await;
    let mut served = 0;
    while served < 3 {
        let m = b.receive().await;
        if m["method"] != "Fetch.requestPaused" {
            continue;
        }
        let id = m["params"]["requestId"].clone();
        let path = m["params"]["request"]["url"]
            .as_str()
            .unwrap()
            .trim_start_matches(url)
            .to_string();
        let file = match path.as_str() {
            "" | "/" => Some(("index.html", "text/html")),
            "app.js" | "/app.js" => Some(("app.js", "text/javascript")),
            "style.css" | "/style.css" => Some(("style.css", "text/css")),
            _ => None,
        };
        match file {
            Some((name, mime)) => {
                use base64::Engine;
                let body = std::fs::read(dir.join(name)).unwrap();
                let body = base64::engine::general_purpose::STANDARD.encode(body);
                b.send(
                    "Fetch.fulfillRequest",
                    json!({"requestId": id, "responseCode": 200, "body": body,
                           "responseHeaders": [{"name": "content-type", "value": mime}]}),
                )
                .await;
                served += 1;
            }
            None => {
                b.send("Fetch.continueRequest", json!({"requestId": id}))
                    .await;
            }
        }
    }
    b.call("Fetch.disable", json!({})).await;
}

/// Bytes the page received in `window`: HTTP responses (headers and bodies, as on the wire)
/// and WebSocket frames' payloads.
async fn received_bytes(b: &mut Browser, window: Duration) -> u64 {
    b.events().await;
    tokio::time::sleep(window).await;
    let mut bytes = 0;
    for e in b.events().await {
        let p = &e["params"];
        bytes += match e["method"].as_str() {
            Some("Network.loadingFinished") => {
                p["encodedDataLength"].as_f64().unwrap_or(0.0) as u64
            }
            Some("Network.webSocketFrameReceived") => p["response"]["payloadData"]
                .as_str()
                .map_or(0, |d| d.len() as u64),
            _ => 0,
        };
    }
    bytes
}

async fn js_heap_bytes(b: &mut Browser) -> f64 {
    b.call("HeapProfiler.collectGarbage", json!({})).await;
    let m = b.call("Performance.getMetrics", json!({})).await;
    m["metrics"]
        .as_array()
        .unwrap()
        .iter()
        .find(|x| x["name"] == "JSHeapUsedSize")
        .and_then(|x| x["value"].as_f64())
        .unwrap()
}

fn counts(v: &Value) -> Vec<(String, u64)> {
    let mut c: Vec<(String, u64)> = v["states"]
        .as_object()
        .unwrap()
        .iter()
        .map(|(k, n)| (k.clone(), n.as_u64().unwrap()))
        .collect();
    c.push(("all".into(), v["vehicles"].as_u64().unwrap()));
    c.sort();
    c
}

const TILE_COUNTS: &str = "JSON.stringify([...document.querySelectorAll('#tiles .tile')]\
    .map(t => [t.dataset.state || 'all', +t.querySelector('.count').textContent])\
    .sort((a, b) => a[0] < b[0] ? -1 : 1))";

/// The load generator: in this process, or (above a few thousand vehicles, whose sockets at
/// both ends would pass one process's descriptor limit) as `ugv-fdi load` beside it.
enum Load {
    Task(tokio::task::JoinHandle<Result<load::LoadReport, load::LoadError>>),
    Process(std::process::Child),
}

impl Load {
    fn start(s: &TestServer) -> Self {
        if vehicles() <= 4000 {
            return Load::Task(tokio::spawn(load::run(LoadOptions {
                servers: vec![s.url.clone()],
                admin_token: Some(ADMIN.into()),
                vehicles: vehicles(),
                rate: RATE,
                batch: 10,
                binary: true,
                duration: DURATION,
                fault_every: 50,
                ack_every: 1,
                spacing: 6.0,
            })));
        }
        let child = std::process::Command::new(env!("CARGO_BIN_EXE_ugv-fdi"))
            .args([
                "load",
                "--server",
                &s.url,
                "--binary",
                "--batch",
                "10",
                "--fault-every",
                "50",
            ])
            .args([
                "--vehicles",
                &vehicles().to_string(),
                "--rate",
                &RATE.to_string(),
            ])
            .args(["--duration", &DURATION.to_string()])
            .env("UGV_FDI_ADMIN_TOKEN", ADMIN)
            .stdout(std::process::Stdio::null())
            .spawn()
            .expect("ugv-fdi load");
        Load::Process(child)
    }

    fn stop(self) {
        match self {
            Load::Task(t) => t.abort(),
            Load::Process(mut c) => {
                let _ = c.kill();
                let _ = c.wait();
            }
        }
    }
}

async fn at_scale(db: Database, old: Option<PathBuf>) {
    let Some(exe) = chromium("the dashboard at scale") else {
        return;
    };
    let s = TestServer::start(config(&db)).await;
    let load = Load::start(&s);
    server_until(&s, "every vehicle streaming", |v| {
        v["vehicles"] == vehicles()
            && v["states"]["healthy"].as_u64() > Some(vehicles() as u64 * 9 / 10)
    })
    .await;

    let mut b = Browser::launch(&exe, "about:blank").await;
    open(&mut b, &format!("{}/", s.url), old.as_deref()).await;
    b.sign_in(ADMIN).await;

    // The load's faults, at half time: one vehicle in fifty.
    let faults = vehicles() as u64 / 50;
    server_until(&s, "the load's faults", |v| v["states"]["fault"] == faults).await;
    if old.is_some() {
        b.wait_for(
            "every row",
            &format!(
                "document.querySelectorAll('#vehicles tbody tr').length === {}",
                vehicles()
            ),
        )
        .await;
    } else {
        // The tiles agree with the summary (read until both settle on the same counts).
        let end = Instant::now() + Duration::from_secs(20);
        loop {
            let tiles: Vec<(String, u64)> =
                serde_json::from_str(b.eval(TILE_COUNTS).await.as_str().unwrap()).unwrap();
            let server = counts(&summary(&s).await);
            if tiles == server {
                break;
            }
            assert!(Instant::now() < end, "tiles {tiles:?}, summary {server:?}");
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
        b.wait_for(
            "a faulted vehicle first in the table",
            "document.querySelector('#vehicles tbody tr td.state').textContent === 'fault'",
        )
        .await;
        let rows = b
            .eval("document.querySelectorAll('#vehicles tbody tr').length")
            .await;
        assert_eq!(rows, 50, "one page of rows");
        let elements = b.eval("document.getElementsByTagName('*').length").await;
        assert!(elements.as_u64() < Some(1500), "{elements} elements");
        b.wait_for(
            "every vehicle on the map",
            &format!(
                "+document.querySelector('#map').dataset.dots === {}",
                vehicles()
            ),
        )
        .await;
        // Labels for faulted vehicles only, and none over another (a label that does not fit
        // waits for a closer zoom): at 1,000 most of the faulted fit.
        let min_labels = if vehicles() <= 1000 { faults / 2 } else { 1 };
        b.wait_for(
            "the faulted vehicles labelled",
            &format!(
                "(() => {{ const {{ dots, labels }} = ugvFdiMap.drawn; \
                 const faulted = new Set(dots.filter(d => d.state === 'fault').map(d => d.id)); \
                 return labels.length >= {min_labels} && labels.every(l => faulted.has(l.id)); }})()"
            ),
        )
        .await;
        let stacked = b
            .eval(
                "(() => { const ls = ugvFdiMap.drawn.labels; let n = 0; \
                 for (const a of ls) for (const b of ls) if (a !== b && a.x < b.x + b.w && b.x < a.x + a.w && a.y < b.y + b.h && b.y < a.y + a.h) n++; \
                 return n; })()",
            )
            .await;
        assert_eq!(stacked, 0, "labels over labels");
    }
    let name = if old.is_some() { "old" } else { "new" };
    b.screenshot(&format!("scale-1-{name}-{}-vehicles.png", vehicles()))
        .await;

    // Steady state: no state changes for 10 s.
    tokio::time::sleep(Duration::from_secs(2)).await;
    let before = counts(&summary(&s).await);
    let window = Duration::from_secs(10);
    let bytes = received_bytes(&mut b, window).await;
    let after = counts(&summary(&s).await);
    assert_eq!(before, after, "the fleet changed state during the window");
    let rate = bytes as f64 / window.as_secs_f64();
    let heap = js_heap_bytes(&mut b).await;
    eprintln!(
        "MEASURED {name} dashboard at {} vehicles: {:.1} kB/s received over {window:?}, JS heap {:.1} MB",
        vehicles(),
        rate / 1e3,
        heap / 1e6
    );
    if old.is_some() {
        load.stop();
        s.stop().await;
        return;
    }
    if vehicles() <= 1000 {
        assert!(rate < 50e3, "{:.1} kB/s to one dashboard", rate / 1e3);
    }

    // A new fault: the paper's swarm joins (ugv2 and ugv5 fault at 50 s of its time).
    let mut alarms = AlarmStream::connect(&s.url, ADMIN, None).await.unwrap();
    let swarm = paper_swarm_at_15x(&s, 55.0, true);
    let raised = loop {
        let m = alarms.next_alarm().await.unwrap();
        if m.alarm.vehicle.starts_with("ugv") {
            break m.alarm.vehicle;
        }
    };
    let seen = Instant::now();
    let shown = format!(
        "+document.querySelector(\"#tiles [data-state='fault'] .count\").textContent > {faults} && \
         ['ugv2', 'ugv5'].includes(document.querySelector('#vehicles tbody tr').dataset.vehicle)"
    );
    loop {
        if b.eval(&shown).await.as_bool() == Some(true) {
            break;
        }
        assert!(
            seen.elapsed() < Duration::from_secs(1),
            "{raised}'s fault not on the tiles and at the top of the table within 1 s"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    eprintln!(
        "MEASURED {raised}'s fault on the tiles and at the top of the table {:.0} ms after its alarm",
        seen.elapsed().as_secs_f64() * 1e3
    );
    b.screenshot("scale-2-new-fault.png").await;
    let report = swarm.await.unwrap().unwrap();
    assert!(report.agree(), "{}", report.table());
    // The map zoomed on the faulted corner.
    b.eval(
        "(() => { const d = ugvFdiMap.drawn.dots.find(d => d.state === 'fault'); const r = document.querySelector('#map').getBoundingClientRect(); \
         document.querySelector('#map').dispatchEvent(new WheelEvent('wheel', { deltaY: -900, clientX: r.left + d.x, clientY: r.top + d.y, bubbles: true, cancelable: true })); return true; })()",
    )
    .await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    b.screenshot("scale-3-zoomed.png").await;
    load.stop();
    s.stop().await;
}
