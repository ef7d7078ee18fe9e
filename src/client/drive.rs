//! The swarm simulator as fleet clients: registers each simulated vehicle, streams its samples
//! over its vehicle WebSocket at its simulated rate (in real time, faster, or as fast as the
//! server takes them), listens on the alarm stream, and compares the faults it injected with the
//! alarms the server raised.

use super::{AlarmStream, ClientError, VehicleStream, lock};
use crate::alarm::{Alarm, AlarmKind, Entry, EventKind};
use crate::dynamics::{FaultProfile, Sample};
use crate::sim::evaluate::Verdict;
use crate::sim::formation::Member;
use crate::wire::{Rejection, VehicleConfig};
use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering::Relaxed};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Why a drive failed.
#[derive(Debug, thiserror::Error)]
pub enum DriveError {
    /// The HTTP request failed.
    #[error("cannot reach the server: {0}")]
    Http(#[from] reqwest::Error),
    /// The server refused a registration step.
    #[error("{step} {vehicle}: {status} {body}")]
    Refused {
        /// "deleting" or "registering".
        step: &'static str,
        /// The vehicle.
        vehicle: String,
        /// HTTP status.
        status: u16,
        /// The problem the server sent.
        body: String,
    },
    /// A registration answer without a token.
    #[error("registering {0}: no token in the answer")]
    NoToken(String),
    /// A vehicle's stream failed.
    #[error("{vehicle}: {source}")]
    Stream {
        /// The vehicle.
        vehicle: String,
        /// What failed.
        source: ClientError,
    },
    /// The server refused samples it should have taken.
    #[error("{vehicle}: the server rejected samples: {rejected:?}")]
    Rejected {
        /// The vehicle.
        vehicle: String,
        /// What it said.
        rejected: Vec<Rejection>,
    },
    /// The alarm subscription failed.
    #[error("alarm stream: {0}")]
    Alarms(ClientError),
    /// No server to stream to.
    #[error("no server given")]
    NoServer,
    /// A streaming task panicked or was cancelled.
    #[error("a streaming task failed: {0}")]
    Task(#[from] tokio::task::JoinError),
}

/// How fast vehicle time runs against wall time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pace {
    /// Vehicle time runs this many times faster than wall time (1 = real time).
    Speed(f64),
    /// Each frame as soon as the previous one is acknowledged.
    AsFastAsPossible,
}

/// A callback for alarm events as they arrive.
pub type AlarmCallback = Box<dyn Fn(&Entry) + Send + Sync>;

/// One vehicle's injected fault against what the server raised.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    /// The vehicle.
    pub vehicle: String,
    /// (actuator, onset s, magnitude N·m) of the injected fault.
    pub injected: Option<(u8, f64, f64)>,
    /// (kind, raised_t) of every fault alarm raised on this vehicle.
    pub raised: Vec<(AlarmKind, f64)>,
    /// The verdict.
    pub verdict: Verdict,
}

impl Row {
    /// Isolated within 2 s, or quiet with nothing injected.
    pub fn ok(&self) -> bool {
        self.verdict.is_correct()
    }
}

/// What a simulated fleet made of a server.
#[derive(Debug, Clone)]
pub struct Report {
    /// One row a vehicle.
    pub rows: Vec<Row>,
    /// Samples sent.
    pub samples: u64,
    /// Wall time of the streaming.
    pub wall: Duration,
}

impl Report {
    /// Every vehicle's verdict is correct.
    pub fn agree(&self) -> bool {
        self.rows.iter().all(Row::ok)
    }

    /// The rows as a Markdown table.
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
                    .map(|(k, t)| format!("{k} @ {t:.2}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            };
            let delay = match r.verdict {
                Verdict::Isolated { delay } => format!("{delay:.2}"),
                _ => "-".into(),
            };
            let verdict = if r.ok() { "ok" } else { "DISAGREE" };
            s += &format!(
                "| {} | {inj} | {raised} | {delay} | {verdict} |\n",
                r.vehicle
            );
        }
        s
    }
}

/// Registers (or re-registers, for a fresh token) a vehicle; returns its device token.
pub async fn register(
    http: &reqwest::Client,
    server: &str,
    admin: Option<&str>,
    id: &str,
    config: &VehicleConfig,
) -> Result<String, DriveError> {
    let url = format!("{}/api/v1/vehicles/{id}", server.trim_end_matches('/'));
    let with_auth = |r: reqwest::RequestBuilder| match admin {
        Some(t) => r.bearer_auth(t),
        None => r,
    };
    let refused = |step, r: reqwest::Response| async move {
        DriveError::Refused {
            step,
            vehicle: id.to_string(),
            status: r.status().as_u16(),
            body: r.text().await.unwrap_or_default(),
        }
    };
    let r = with_auth(http.delete(&url)).send().await?;
    if !(r.status().is_success() || r.status() == 404) {
        return Err(refused("deleting", r).await);
    }
    let r = with_auth(http.put(&url)).json(config).send().await?;
    if r.status() != 201 {
        return Err(refused("registering", r).await);
    }
    let v: serde_json::Value = r.json().await?;
    v["token"]
        .as_str()
        .map(str::to_string)
        .ok_or_else(|| DriveError::NoToken(id.to_string()))
}

/// How long the end of a drive waits for the alarms the vehicles' detectors hold to come on
/// the alarm stream (a stalled database delays them).
pub(super) const SETTLE_LIMIT: Duration = Duration::from_secs(30);

/// The alarms the alarm stream says are active, vehicle by vehicle.
#[derive(Debug, Default)]
struct HeldAlarms(HashMap<String, Vec<AlarmKind>>);

impl HeldAlarms {
    fn apply(&mut self, event: EventKind, vehicle: &str, kind: AlarmKind) {
        let kinds = self.0.entry(vehicle.to_string()).or_default();
        match event {
            EventKind::Raised => kinds.push(kind),
            EventKind::Cleared => kinds.retain(|k| *k != kind),
            EventKind::Updated | EventKind::Acked | EventKind::Noted | EventKind::Assigned => {}
        }
    }

    fn holds(&self, vehicle: &str, kind: AlarmKind) -> bool {
        self.0.get(vehicle).is_some_and(|k| k.contains(&kind))
    }
}

/// The fault alarms the vehicles' detectors hold, from the server's listing of the vehicles in
/// the fault and unisolated states: vehicle → alarm. Empty when the server does not say.
pub(super) async fn held_by_detectors(
    http: &reqwest::Client,
    server: &str,
    admin: Option<&str>,
) -> HashMap<String, AlarmKind> {
    let mut held = HashMap::new();
    let base = server.trim_end_matches('/');
    let Ok(listing) = reqwest::Url::parse(&format!("{base}/api/v1/vehicles")) else {
        return held;
    };
    let mut cursor: Option<String> = None;
    loop {
        let mut url = listing.clone();
        url.query_pairs_mut()
            .extend_pairs([
                ("state", "fault"),
                ("state", "unisolated"),
                ("limit", "1000"),
            ])
            .extend_pairs(cursor.iter().map(|c| ("cursor", c)));
        let mut r = http.get(url);
        if let Some(t) = admin {
            r = r.bearer_auth(t);
        }
        let Some(page) = page_of(r).await else {
            return held;
        };
        for v in page["items"].as_array().into_iter().flatten() {
            let kind = match v["state"].as_str() {
                Some("fault") => v["isolated_actuator"]
                    .as_u64()
                    .and_then(|j| u8::try_from(j).ok())
                    .map(AlarmKind::Actuator),
                Some("unisolated") => Some(AlarmKind::Unisolated),
                _ => None,
            };
            if let (Some(id), Some(kind)) = (v["id"].as_str(), kind) {
                held.insert(id.to_string(), kind);
            }
        }
        match page["next_cursor"].as_str() {
            Some(c) => cursor = Some(c.to_string()),
            None => return held,
        }
    }
}

/// A page of a listing, or `None` when the request fails.
async fn page_of(r: reqwest::RequestBuilder) -> Option<serde_json::Value> {
    r.send()
        .await
        .ok()?
        .error_for_status()
        .ok()?
        .json()
        .await
        .ok()
}

/// Until every alarm that a vehicle of `waiting` holds (its detector, as the server lists it)
/// has been `heard`, or until [`SETTLE_LIMIT`].
pub(super) async fn await_held_alarms(
    http: &reqwest::Client,
    server: &str,
    admin: Option<&str>,
    waiting: &[String],
    heard: impl Fn(&str, AlarmKind) -> bool,
) {
    let settle_by = Instant::now() + SETTLE_LIMIT;
    while Instant::now() < settle_by {
        let held = held_by_detectors(http, server, admin).await;
        let unheard = waiting
            .iter()
            .any(|v| held.get(v).is_some_and(|k| !heard(v, *k)));
        if !unheard {
            return;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// One vehicle's stream: where to, which samples, how fast.
struct Streamer {
    /// Every server; the vehicle starts on `first` and moves to the next when one fails.
    servers: Arc<[String]>,
    first: usize,
    id: String,
    token: String,
    samples: Vec<Sample>,
    pace: Pace,
    binary: bool,
    start: Instant,
    sent: Arc<AtomicU64>,
}

/// How long a vehicle keeps trying other servers without an ack before it gives up.
const RECONNECT_FOR: Duration = Duration::from_secs(30);

/// Whether another server may take the vehicle where this one failed: it was lost, is
/// shutting down or could not reach its stream; not when it refused the vehicle.
fn may_move(e: &ClientError) -> bool {
    match e {
        ClientError::Connect(_) | ClientError::Protocol(_) => true,
        ClientError::Closed(c) => matches!(c.code, 1001 | 1005 | 1006 | 1011 | 1012 | 1013),
    }
}

async fn stream_vehicle(v: Streamer) -> Result<(), DriveError> {
    let Streamer {
        servers,
        first,
        id,
        token,
        samples,
        pace,
        binary,
        start,
        sent,
    } = v;
    let failed = |source| DriveError::Stream {
        vehicle: id.clone(),
        source,
    };
    // 10 samples (0.1 s at 100 Hz) a frame in paced mode; bigger frames when unpaced.
    let frame = if pace == Pace::AsFastAsPossible {
        100
    } else {
        10
    };
    let t0 = samples.first().map_or(0.0, |s| s.t);
    let mut server = first;
    let mut moves = 0u32;
    let mut progress = Instant::now();
    // Whether to try the next server, after a pause that grows while none answers.
    let retry = |e: &ClientError, moves: u32, progress: Instant| {
        (servers.len() > 1 && progress.elapsed() < RECONNECT_FOR && may_move(e))
            .then(|| Duration::from_millis(50 << moves.min(4)))
    };
    // Samples acknowledged: counted once, however often the vehicle reconnects.
    let mut counted = 0;
    'connect: loop {
        let at = &servers[server % servers.len()];
        let mut ws = match VehicleStream::connect(at, &id, &token, binary).await {
            Ok(ws) => ws,
            Err(e) => match retry(&e, moves, progress) {
                Some(pause) => {
                    moves += 1;
                    server += 1;
                    tokio::time::sleep(pause).await;
                    continue;
                }
                None => return Err(failed(e)),
            },
        };
        // The server says where the vehicle's samples end: no gap, no duplicate.
        let from = match ws.resume_after {
            Some(t) if moves > 0 => samples
                .iter()
                .position(|s| s.t > t)
                .unwrap_or(samples.len()),
            _ => 0,
        };
        for (k, chunk) in samples[from..].chunks(frame).enumerate() {
            // A log may hold a time that is not finite: send it at once (the server refuses it
            // and says why) rather than compute a wait from it.
            if let Pace::Speed(x) = pace
                && let Ok(wait) =
                    Duration::try_from_secs_f64(((chunk[chunk.len() - 1].t - t0) / x).max(0.0))
            {
                tokio::time::sleep_until((start + wait).into()).await;
            }
            let ack = match ws.send(chunk).await {
                Ok(ack) => ack,
                Err(e) => match retry(&e, moves, progress) {
                    Some(_) => {
                        moves += 1;
                        server += 1;
                        continue 'connect;
                    }
                    None => return Err(failed(e)),
                },
            };
            progress = Instant::now();
            moves = 0;
            if !ack.rejected.is_empty() {
                return Err(DriveError::Rejected {
                    vehicle: id,
                    rejected: ack.rejected,
                });
            }
            let done = from + k * frame + chunk.len();
            if done > counted {
                sent.fetch_add((done - counted) as u64, Relaxed);
                counted = done;
            }
        }
        ws.close().await;
        return Ok(());
    }
}

/// One vehicle to stream: how to register it and what it sends.
pub struct Feed {
    /// The vehicle's id.
    pub name: String,
    /// The registration body (`PUT /vehicles/{id}`).
    pub config: VehicleConfig,
    /// Its samples, in order.
    pub samples: Vec<Sample>,
}

/// Where to stream, how fast, and who hears the alarms.
pub struct Connection {
    /// The servers' base URLs: the vehicles are spread over them round-robin, and move to
    /// the next when theirs fails (the nodes of a cluster). The first registers them and
    /// serves the alarm stream.
    pub servers: Vec<String>,
    /// The operator token, unless the server is in development mode.
    pub admin_token: Option<String>,
    /// How fast.
    pub pace: Pace,
    /// Binary frames instead of JSON.
    pub binary: bool,
    /// Show a progress bar.
    pub progress: bool,
    /// Called with every alarm event of the streamed vehicles.
    pub on_alarm: Option<AlarmCallback>,
}

/// What the server made of the feeds.
#[derive(Debug, Clone)]
pub struct Streamed {
    /// Every alarm of the streamed vehicles raised while they streamed, as the server sent it.
    pub raised: Vec<Alarm>,
    /// Samples sent.
    pub samples: u64,
    /// Wall time of the streaming.
    pub wall: Duration,
}

/// Points of each simulated vehicle's reference path, for the map.
const REFERENCE_POINTS: usize = 400;

/// Simulates each member and streams it; judges the alarms against the injected faults.
pub async fn run(conn: Connection, members: Vec<Member>) -> Result<Report, DriveError> {
    let feeds = members
        .iter()
        .map(|m| Feed {
            name: m.name.clone(),
            config: VehicleConfig {
                friction: Some(crate::detector::FrictionMode::Fixed(m.sim.plant.friction)),
                // Below their control rate the simulated vehicles send interval means.
                torque: Some(m.sim.torque_meaning()),
                // The map draws it beside the path driven.
                reference_path: Some(m.sim.reference_path(REFERENCE_POINTS)),
                ..VehicleConfig::default()
            },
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

/// What the alarm stream brought of the streamed vehicles.
#[derive(Default)]
struct Heard {
    raised: Mutex<Vec<Alarm>>,
    held: Mutex<HeldAlarms>,
    last_event: Mutex<Option<Instant>>,
}

/// Follows the alarm stream, moving to the next server when its own fails (every node serves
/// every event, and the subscription goes on after the last one seen).
fn follow_alarms(
    mut ws: AlarmStream,
    servers: Arc<[String]>,
    admin_token: String,
    names: Vec<String>,
    on_alarm: Option<AlarmCallback>,
    heard: Arc<Heard>,
) -> tokio::task::JoinHandle<()> {
    tokio::spawn(async move {
        let mut last_seq = None;
        let mut at = 0;
        loop {
            let m = match ws.next_alarm().await {
                Ok(m) => m,
                Err(_) if servers.len() > 1 => {
                    at += 1;
                    let next = &servers[at % servers.len()];
                    match AlarmStream::connect(next, &admin_token, last_seq).await {
                        Ok(next) => ws = next,
                        Err(_) => tokio::time::sleep(Duration::from_millis(100)).await,
                    }
                    continue;
                }
                Err(_) => break,
            };
            last_seq = Some(m.seq);
            if !names.contains(&m.alarm.vehicle) {
                continue;
            }
            *lock(&heard.last_event) = Some(Instant::now());
            if let Some(f) = &on_alarm {
                f(&m);
            }
            lock(&heard.held).apply(m.event, &m.alarm.vehicle, m.alarm.kind);
            if m.event == EventKind::Raised {
                lock(&heard.raised).push(m.alarm);
            }
        }
    })
}

fn progress_bar(shown: bool, total: u64) -> indicatif::ProgressBar {
    let bar = if shown {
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
    bar
}

/// Streams every feed on its own task, with a progress bar; the samples sent, or the first
/// error.
async fn stream_feeds(
    servers: &Arc<[String]>,
    feeds: Vec<Feed>,
    tokens: Vec<String>,
    opts: &Connection,
    start: Instant,
) -> Result<u64, DriveError> {
    let total: u64 = feeds.iter().map(|f| f.samples.len() as u64).sum();
    let bar = progress_bar(opts.progress, total);
    let sent = Arc::new(AtomicU64::new(0));
    let mut tasks = Vec::new();
    for (i, (f, token)) in feeds.into_iter().zip(tokens).enumerate() {
        tasks.push(tokio::spawn(stream_vehicle(Streamer {
            servers: servers.clone(),
            first: i,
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
        let (bar, sent) = (bar.clone(), sent.clone());
        tokio::spawn(async move {
            loop {
                bar.set_position(sent.load(Relaxed));
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        })
    };
    let mut first_error = None;
    for t in tasks {
        if let Err(e) = t.await.map_err(DriveError::from).and_then(|r| r) {
            first_error.get_or_insert(e);
        }
    }
    ticker.abort();
    bar.set_position(sent.load(Relaxed));
    bar.finish_and_clear();
    first_error.map_or(Ok(sent.load(Relaxed)), Err)
}

/// Registers each feed's vehicle (afresh), streams all of them concurrently over their
/// WebSockets, and collects their alarms from the alarm stream until it has been quiet.
pub async fn stream(mut opts: Connection, feeds: Vec<Feed>) -> Result<Streamed, DriveError> {
    let http = reqwest::Client::new();
    let servers: Arc<[String]> = opts
        .servers
        .iter()
        .map(|s| s.trim_end_matches('/').to_string())
        .collect();
    let Some(server) = servers.first().cloned() else {
        return Err(DriveError::NoServer);
    };
    let admin = opts.admin_token.as_deref();
    let mut tokens = Vec::new();
    for f in &feeds {
        tokens.push(register(&http, &server, admin, &f.name, &f.config).await?);
    }
    let names: Vec<String> = feeds.iter().map(|f| f.name.clone()).collect();
    let admin_token = admin.unwrap_or("").to_string();
    let alarms = AlarmStream::connect(&server, &admin_token, None)
        .await
        .map_err(DriveError::Alarms)?;
    let heard = Arc::new(Heard::default());
    let on_alarm = opts.on_alarm.take();
    let collector = follow_alarms(
        alarms,
        servers.clone(),
        admin_token,
        names.clone(),
        on_alarm,
        heard.clone(),
    );
    let start = Instant::now();
    let sent = match stream_feeds(&servers, feeds, tokens, &opts, start).await {
        Ok(sent) => sent,
        Err(e) => {
            collector.abort();
            return Err(e);
        }
    };
    // Alarms are committed, then published, after the acks of the samples that raised them.
    // An alarm each vehicle's detector holds now is waited for until the stream brings it;
    // then the stream must have been quiet a moment since the streaming ended, for alarms
    // raised and cleared again near its end.
    await_held_alarms(&http, &server, admin, &names, |v, k| {
        lock(&heard.held).holds(v, k)
    })
    .await;
    *lock(&heard.last_event) = Some(Instant::now());
    while lock(&heard.last_event).is_some_and(|t| t.elapsed() <= Duration::from_millis(500)) {
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    collector.abort();
    let wall = start.elapsed();
    let raised = lock(&heard.raised).clone();
    Ok(Streamed {
        raised,
        samples: sent,
        wall,
    })
}

/// One vehicle's verdict ([`Verdict`]): its injected fault isolated within 2 s of the onset
/// and no other fault alarm at any time; stale alarms, which say nothing about the wheels,
/// are not counted.
fn judge(m: &Member, raised: &[Alarm]) -> Row {
    let mine: Vec<(AlarmKind, f64)> = raised
        .iter()
        .filter(|a| a.vehicle == m.name && a.kind.is_fault())
        .map(|a| (a.kind, a.raised_t.unwrap_or(f64::NAN)))
        .collect();
    let injected = m.sim.faults.first().map(|f| {
        let mag = match f.profile {
            FaultProfile::Bias { magnitude } => magnitude,
            _ => f64::NAN,
        };
        (f.actuator, f.onset + m.sim.start_time, mag)
    });
    // A fault scheduled after the end of the run was never injected.
    let within_run = |t: f64| t <= m.sim.start_time + m.sim.duration;
    let fault = injected
        .filter(|(_, onset, _)| within_run(*onset))
        .map(|(j, onset, _)| (j, onset));
    Row {
        vehicle: m.name.clone(),
        injected,
        verdict: Verdict::judge(&mine, fault, 2.0),
        raised: mine,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn held_alarms_follow_raises_and_clears_of_each_vehicle() {
        let mut held = HeldAlarms::default();
        let fault = AlarmKind::Actuator(3);
        held.apply(EventKind::Raised, "ugv1", fault);
        held.apply(EventKind::Raised, "ugv1", AlarmKind::Stale);
        held.apply(EventKind::Acked, "ugv1", fault);
        assert!(held.holds("ugv1", fault));
        assert!(!held.holds("ugv1", AlarmKind::Actuator(2)));
        assert!(!held.holds("ugv2", fault));
        held.apply(EventKind::Cleared, "ugv1", AlarmKind::Stale);
        assert!(held.holds("ugv1", fault));
        held.apply(EventKind::Cleared, "ugv1", fault);
        assert!(!held.holds("ugv1", fault));
    }
}
