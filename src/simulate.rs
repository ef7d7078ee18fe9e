//! The swarm simulator as fleet clients: registers each simulated vehicle, streams its samples
//! over its vehicle WebSocket at its simulated rate (in real time, faster, or as fast as the
//! server takes them), listens on the alarm stream, and compares the faults it injected with the
//! alarms the server raised.

use crate::client::{AlarmStream, VehicleStream};
use crate::detector::Sample;
use crate::swarm::Member;
use serde_json::{Value, json};
use std::sync::atomic::{AtomicU64, Ordering::Relaxed};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// How fast vehicle time runs against wall time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pace {
    /// Vehicle time runs this many times faster than wall time (1 = real time).
    Speed(f64),
    AsFastAsPossible,
}

/// A callback for alarm events as they arrive.
pub type AlarmCallback = Box<dyn Fn(&Value) + Send + Sync>;

/// One injected fault against what the server raised.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    pub vehicle: String,
    pub injected: Option<(u8, f64, f64)>,
    /// (kind, actuator, raised_t) of every non-stale alarm raised on this vehicle.
    pub raised: Vec<(String, Option<u8>, f64)>,
    pub delay: Option<f64>,
    pub ok: bool,
}

#[derive(Debug, Clone)]
pub struct Report {
    pub rows: Vec<Row>,
    pub samples: u64,
    pub wall: Duration,
}

impl Report {
    pub fn agree(&self) -> bool {
        self.rows.iter().all(|r| r.ok)
    }

    pub fn table(&self) -> String {
        let mut s = String::from(
            "| vehicle | fault injected | alarms raised | delay s | verdict |\n|---|---|---|---|---|\n",
        );
        for r in &self.rows {
            let inj = r
                .injected
                .map(|(j, t, m)| format!("actuator {j} @ {t} s ({m} N·m)"))
                .unwrap_or_else(|| "-".into());
            let raised = if r.raised.is_empty() {
                "-".to_string()
            } else {
                r.raised
                    .iter()
                    .map(|(k, a, t)| match a {
                        Some(a) => format!("{k} {a} @ {t:.2}"),
                        None => format!("{k} @ {t:.2}"),
                    })
                    .collect::<Vec<_>>()
                    .join(", ")
            };
            let delay = r
                .delay
                .map(|d| format!("{d:.2}"))
                .unwrap_or_else(|| "-".into());
            let verdict = if r.ok { "ok" } else { "DISAGREE" };
            s += &format!(
                "| {} | {inj} | {raised} | {delay} | {verdict} |\n",
                r.vehicle
            );
        }
        s
    }
}

fn http_error(what: &str, e: impl std::fmt::Display) -> String {
    format!("{what}: {e}")
}

/// Registers (or re-registers, for a fresh token) a vehicle; returns its device token.
pub async fn register(
    http: &reqwest::Client,
    server: &str,
    admin: Option<&str>,
    id: &str,
    config: &Value,
) -> Result<String, String> {
    let url = format!("{}/api/v1/vehicles/{id}", server.trim_end_matches('/'));
    let with_auth = |r: reqwest::RequestBuilder| match admin {
        Some(t) => r.bearer_auth(t),
        None => r,
    };
    let r = with_auth(http.delete(&url))
        .send()
        .await
        .map_err(|e| http_error("cannot reach the server", e))?;
    if !(r.status().is_success() || r.status() == 404) {
        return Err(format!(
            "deleting {id}: {} {}",
            r.status(),
            r.text().await.unwrap_or_default()
        ));
    }
    let r = with_auth(http.put(&url))
        .json(config)
        .send()
        .await
        .map_err(|e| http_error("cannot reach the server", e))?;
    if r.status() != 201 {
        return Err(format!(
            "registering {id}: {} {}",
            r.status(),
            r.text().await.unwrap_or_default()
        ));
    }
    let v: Value = r.json().await.map_err(|e| http_error("registering", e))?;
    v["token"]
        .as_str()
        .map(str::to_string)
        .ok_or_else(|| format!("registering {id}: no token in the answer"))
}

/// One vehicle's stream: where to, which samples, how fast.
struct Streamer {
    server: String,
    id: String,
    token: String,
    samples: Vec<Sample>,
    pace: Pace,
    binary: bool,
    start: Instant,
    sent: Arc<AtomicU64>,
}

async fn stream_vehicle(v: Streamer) -> Result<(), String> {
    let Streamer {
        server,
        id,
        token,
        samples,
        pace,
        binary,
        start,
        sent,
    } = v;
    let mut ws = VehicleStream::connect(&server, &id, &token, binary)
        .await
        .map_err(|e| format!("{id}: {e}"))?;
    // 10 samples (0.1 s at 100 Hz) a frame in paced mode; bigger frames when unpaced.
    let frame = if pace == Pace::AsFastAsPossible {
        100
    } else {
        10
    };
    let t0 = samples.first().map_or(0.0, |s| s.t);
    for chunk in samples.chunks(frame) {
        if let Pace::Speed(x) = pace {
            let due =
                start + Duration::from_secs_f64(((chunk[chunk.len() - 1].t - t0) / x).max(0.0));
            tokio::time::sleep_until(due.into()).await;
        }
        let ack = ws.send(chunk).await.map_err(|e| format!("{id}: {e}"))?;
        if !ack.rejected.is_empty() {
            return Err(format!(
                "{id}: the server rejected samples: {:?}",
                ack.rejected
            ));
        }
        sent.fetch_add(chunk.len() as u64, Relaxed);
    }
    ws.close().await;
    Ok(())
}

/// One vehicle to stream: how to register it and what it sends.
pub struct Feed {
    pub name: String,
    /// The registration body (`PUT /vehicles/{id}`).
    pub config: Value,
    pub samples: Vec<Sample>,
}

/// Where to stream, how fast, and who hears the alarms.
pub struct Connection {
    pub server: String,
    pub admin_token: Option<String>,
    pub pace: Pace,
    pub binary: bool,
    pub progress: bool,
    pub on_alarm: Option<AlarmCallback>,
}

/// What the server made of the feeds.
#[derive(Debug, Clone)]
pub struct Streamed {
    /// Every alarm of the streamed vehicles raised while they streamed, as the server sent it.
    pub raised: Vec<Value>,
    pub samples: u64,
    pub wall: Duration,
}

/// Simulates each member and streams it; judges the alarms against the injected faults.
pub async fn run(conn: Connection, members: Vec<Member>) -> Result<Report, String> {
    let feeds = members
        .iter()
        .map(|m| Feed {
            name: m.name.clone(),
            config: json!({"friction": m.sim.plant.friction}),
            samples: crate::sim::Simulator::new(m.sim.clone())
                .filter(|r| !r.dropped)
                .map(|r| r.sample)
                .collect(),
        })
        .collect();
    let streamed = stream(conn, feeds).await?;
    let rows = members.iter().map(|m| judge(m, &streamed.raised)).collect();
    Ok(Report {
        rows,
        samples: streamed.samples,
        wall: streamed.wall,
    })
}

/// Registers each feed's vehicle (afresh), streams all of them concurrently over their
/// WebSockets, and collects their alarms from the alarm stream until it has been quiet.
pub async fn stream(opts: Connection, feeds: Vec<Feed>) -> Result<Streamed, String> {
    let http = reqwest::Client::new();
    let server = opts.server.trim_end_matches('/').to_string();
    let admin = opts.admin_token.as_deref();
    let mut tokens = Vec::new();
    for f in &feeds {
        tokens.push(register(&http, &server, admin, &f.name, &f.config).await?);
    }
    let names: Vec<String> = feeds.iter().map(|f| f.name.clone()).collect();
    let mut alarms_ws = AlarmStream::connect(&server, admin.unwrap_or(""), None)
        .await
        .map_err(|e| format!("alarm stream: {e}"))?;
    let raised: Arc<Mutex<Vec<Value>>> = Arc::default();
    let last_event = Arc::new(Mutex::new(Instant::now()));
    let collector = {
        let raised = raised.clone();
        let last_event = last_event.clone();
        let names = names.clone();
        let on_alarm = opts.on_alarm;
        tokio::spawn(async move {
            while let Ok(m) = alarms_ws.next_alarm().await {
                let vehicle = m["alarm"]["vehicle"].as_str().unwrap_or("");
                if !names.iter().any(|n| n == vehicle) {
                    continue;
                }
                *last_event.lock().unwrap_or_else(|e| e.into_inner()) = Instant::now();
                if let Some(f) = &on_alarm {
                    f(&m);
                }
                if m["event"] == "raised" {
                    raised
                        .lock()
                        .unwrap_or_else(|e| e.into_inner())
                        .push(m["alarm"].clone());
                }
            }
        })
    };

    let total: u64 = feeds.iter().map(|f| f.samples.len() as u64).sum();
    let bar = if opts.progress {
        indicatif::ProgressBar::new(total)
    } else {
        indicatif::ProgressBar::hidden()
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:40} {pos}/{len} samples ({per_sec})",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let sent = Arc::new(AtomicU64::new(0));
    let start = Instant::now();
    let mut tasks = Vec::new();
    for (f, token) in feeds.into_iter().zip(tokens) {
        tasks.push(tokio::spawn(stream_vehicle(Streamer {
            server: server.clone(),
            id: f.name,
            token,
            samples: f.samples,
            pace: opts.pace,
            binary: opts.binary,
            start,
            sent: sent.clone(),
        })));
    }
    let ticker = {
        let bar = bar.clone();
        let sent = sent.clone();
        tokio::spawn(async move {
            loop {
                bar.set_position(sent.load(Relaxed));
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        })
    };
    let mut first_error = None;
    for t in tasks {
        match t.await {
            Ok(Ok(())) => {}
            Ok(Err(e)) => {
                first_error.get_or_insert(e);
            }
            Err(e) => {
                first_error.get_or_insert(e.to_string());
            }
        }
    }
    ticker.abort();
    bar.set_position(sent.load(Relaxed));
    bar.finish_and_clear();
    if let Some(e) = first_error {
        collector.abort();
        return Err(e);
    }
    // Alarms are committed, then published: wait until the stream has been quiet a moment.
    loop {
        let quiet = last_event
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .elapsed();
        if quiet > Duration::from_millis(500) {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    collector.abort();
    let wall = start.elapsed();
    let raised = raised.lock().unwrap_or_else(|e| e.into_inner()).clone();
    Ok(Streamed {
        raised,
        samples: sent.load(Relaxed),
        wall,
    })
}

/// One vehicle's verdict: each injected fault isolated within 2 s of its onset, and no other
/// fault alarm (stale alarms, which say nothing about the wheels, are not counted).
fn judge(m: &Member, raised: &[Value]) -> Row {
    let mine: Vec<(String, Option<u8>, f64)> = raised
        .iter()
        .filter(|a| a["vehicle"] == m.name.as_str() && a["kind"] != "stale")
        .map(|a| {
            (
                a["kind"].as_str().unwrap_or("").to_string(),
                a["actuator"].as_u64().map(|x| x as u8),
                a["raised_t"].as_f64().unwrap_or(f64::NAN),
            )
        })
        .collect();
    let injected = m.sim.faults.first().map(|f| {
        let mag = match f.profile {
            crate::dynamics::FaultProfile::Bias { magnitude } => magnitude,
            _ => f64::NAN,
        };
        (f.actuator, f.onset + m.sim.start_time, mag)
    });
    let within_run = |t: f64| t <= m.sim.start_time + m.sim.duration;
    let (ok, delay) = match injected {
        None => (mine.is_empty(), None),
        Some((_, onset, _)) if !within_run(onset) => (mine.is_empty(), None),
        Some((j, onset, _)) => {
            let hit = mine.iter().find(|(k, a, t)| {
                k == "actuator_fault" && *a == Some(j) && *t >= onset && *t <= onset + 2.0
            });
            let delay = hit.map(|(_, _, t)| t - onset);
            (hit.is_some() && mine.len() == 1, delay)
        }
    };
    Row {
        vehicle: m.name.clone(),
        injected,
        raised: mine,
        delay,
        ok,
    }
}
