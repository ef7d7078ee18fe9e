//! The load generator: many simulated vehicles streaming at a fixed rate over their vehicle
//! WebSockets, measuring what the server sustains: samples per second sent and processed, the
//! latency from a frame's send to its acknowledgement (the server has processed every sample
//! in it by then), and the latency from a fault's onset to its alarm on `/alarms/stream`.

use super::drive::DriveError;
use super::{AlarmStream, VehicleStream, lock};
use crate::alarm::EventKind;
use crate::detector::FrictionMode;
use crate::dynamics::{ActuatorFault, Sample};
use crate::sim::trajectory::Trajectory;
use crate::sim::{SimConfig, Simulator};
use crate::wire::Ack;
use crate::wire::{RECORD_BYTES, VehicleConfig, encode_binary_into};
use serde::Serialize;
use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicU64, Ordering::Relaxed};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio_tungstenite::tungstenite::Message;

/// Why a load run could not start.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    /// A count, rate or duration that is not positive.
    #[error("vehicles, rate, batch and duration must be positive, and spacing not negative")]
    Options,
    /// Registering the vehicles or subscribing failed.
    #[error(transparent)]
    Drive(#[from] DriveError),
    /// A vehicle's connecting task ended without an answer (it panicked).
    #[error("connecting a vehicle failed: {0}")]
    Connect(String),
}

/// How long the load waits for the last acks after its last frame.
const DRAIN: Duration = Duration::from_secs(10);

/// What to load the server with.
#[derive(Debug, Clone)]
pub struct LoadOptions {
    /// The servers' base URLs: vehicle k streams to server k mod n (the nodes of a
    /// cluster); the first registers the vehicles and serves the alarm stream.
    pub servers: Vec<String>,
    /// The operator token, unless the server is in development mode.
    pub admin_token: Option<String>,
    /// Streaming vehicles.
    pub vehicles: usize,
    /// Samples per second per vehicle.
    pub rate: f64,
    /// Samples per frame.
    pub batch: usize,
    /// Binary frames instead of JSON.
    pub binary: bool,
    /// Wall seconds of streaming.
    pub duration: f64,
    /// One vehicle in this many carries a fault at half time (for the alarm latency).
    pub fault_every: usize,
    /// The server acks every this many frames (`?ack_every=`).
    pub ack_every: u32,
    /// Metres between neighbours of the formation (a square grid, one vehicle's circle at each
    /// point), so that a map of the loaded fleet shows a fleet; 0 puts every vehicle on the
    /// same circle.
    pub spacing: f64,
}

/// A latency distribution.
#[derive(Debug, Clone, Serialize)]
pub struct Percentiles {
    /// Median, ms.
    pub p50_ms: f64,
    /// 99th percentile, ms.
    pub p99_ms: f64,
    /// Largest, ms.
    pub max_ms: f64,
    /// Observations.
    pub count: usize,
}

/// The acks of one second of the run, by the send of the newest frame each answers: a tail
/// that a start-up transient or a slow spell of the machine leaves shows in its seconds.
#[derive(Debug, Clone, Serialize)]
pub struct SecondLatency {
    /// Whole seconds since the streaming started.
    pub second: u32,
    /// The acks of frames sent in that second.
    #[serde(flatten)]
    pub latency: Percentiles,
}

impl SecondLatency {
    /// `(second, latency s)` pairs grouped by second, in time order.
    fn of(pairs: &[(u32, f64)]) -> Vec<Self> {
        let mut seconds: Vec<Vec<f64>> = Vec::new();
        for &(second, latency) in pairs {
            let k = second as usize;
            if seconds.len() <= k {
                seconds.resize_with(k + 1, Vec::new);
            }
            seconds[k].push(latency);
        }
        seconds
            .into_iter()
            .zip(0..)
            .filter_map(|(v, second)| Percentiles::of(v).map(|latency| Self { second, latency }))
            .collect()
    }
}

impl Percentiles {
    fn of(mut v: Vec<f64>) -> Option<Self> {
        if v.is_empty() {
            return None;
        }
        v.sort_by(f64::total_cmp);
        let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize] * 1e3;
        Some(Self {
            p50_ms: at(0.5),
            p99_ms: at(0.99),
            max_ms: v[v.len() - 1] * 1e3,
            count: v.len(),
        })
    }
}

/// What the server sustained.
#[derive(Debug, Clone, Serialize)]
pub struct LoadReport {
    /// Streaming vehicles.
    pub vehicles: usize,
    /// Samples per second per vehicle.
    pub rate_hz: f64,
    /// Samples per frame.
    pub batch: usize,
    /// Frames per ack.
    pub ack_every: u32,
    /// Binary frames.
    pub binary: bool,
    /// Wall seconds of streaming: from the first frame due to the last ack.
    pub duration_s: f64,
    /// Wall seconds to connect every vehicle, before the streaming starts.
    pub connect_s: f64,
    /// Wall seconds to close every stream, after the last ack.
    pub close_s: f64,
    /// vehicles × rate.
    pub target_samples_per_s: f64,
    /// Samples sent per second.
    pub sent_samples_per_s: f64,
    /// Samples acknowledged as processed per second.
    pub processed_samples_per_s: f64,
    /// Samples sent.
    pub samples_sent: u64,
    /// Samples acknowledged.
    pub samples_processed: u64,
    /// Send → acknowledgement, per ack: from the send of the newest frame it answers.
    pub latency: Option<Percentiles>,
    /// [`Self::latency`] second by second.
    pub latency_by_second: Vec<SecondLatency>,
    /// Fault onset (the send of the frame that carries it) → the alarm on the stream.
    pub fault_to_alarm: Option<Percentiles>,
    /// Vehicles that carried a fault.
    pub faults_injected: usize,
    /// Their alarms seen on the stream.
    pub alarms_received: usize,
    /// Failed frames and connections.
    pub errors: u64,
    /// Vehicles that moved to another server when theirs failed (several `servers`).
    pub moves: u64,
    /// The first failure, in words.
    pub first_error: Option<String>,
}

impl LoadReport {
    /// The second whose acks had the highest p99.
    pub fn worst_second(&self) -> Option<&SecondLatency> {
        self.latency_by_second
            .iter()
            .max_by(|a, b| a.latency.p99_ms.total_cmp(&b.latency.p99_ms))
    }

    /// The report as a Markdown table.
    pub fn table(&self) -> String {
        let lat = |p: Option<&Percentiles>| match p {
            Some(p) => format!(
                "p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms (n = {})",
                p.p50_ms, p.p99_ms, p.max_ms, p.count
            ),
            None => "-".into(),
        };
        format!(
            "| measure | value |\n|---|---|\n\
             | vehicles × rate | {} × {} Hz, {} samples/frame, an ack every {} frames, {} |\n\
             | connect, then close, every vehicle | {:.2} s, {:.2} s |\n\
             | target | {:.0} samples/s |\n\
             | sent | {:.0} samples/s ({} samples) |\n\
             | processed | {:.0} samples/s ({} samples) |\n\
             | send → processed | {} |\n\
             | the second of the highest p99 | {} |\n\
             | fault onset → alarm | {} ({} of {} faults) |\n\
             | errors | {}{} |\n\
             | moved to another server | {} |\n",
            self.vehicles,
            self.rate_hz,
            self.batch,
            self.ack_every,
            if self.binary { "binary" } else { "JSON" },
            self.connect_s,
            self.close_s,
            self.target_samples_per_s,
            self.sent_samples_per_s,
            self.samples_sent,
            self.processed_samples_per_s,
            self.samples_processed,
            lat(self.latency.as_ref()),
            self.worst_second()
                .map(|s| format!("second {}: {}", s.second, lat(Some(&s.latency))))
                .unwrap_or_else(|| "-".into()),
            lat(self.fault_to_alarm.as_ref()),
            self.alarms_received,
            self.faults_injected,
            self.errors,
            self.first_error
                .as_ref()
                .map(|e| format!(" (first: {e})"))
                .unwrap_or_default(),
            self.moves,
        )
    }
}

/// The frames every vehicle sends: a fault-free run and one with a fault at half time,
/// simulated once and shared; each vehicle sends them from its own place.
struct Frames {
    clean: Vec<Vec<Sample>>,
    faulted: Vec<Vec<Sample>>,
    onset_frame: usize,
}

/// Where vehicle `k` of `n` drives: a point of a square grid `spacing` metres apart.
pub fn formation_offset(k: usize, n: usize, spacing: f64) -> [f64; 2] {
    let columns = (n as f64).sqrt().ceil().max(1.0) as usize;
    [
        (k % columns) as f64 * spacing,
        (k / columns) as f64 * spacing,
    ]
}

/// A frame of `samples` moved by `offset` (positions only: the dynamics do not depend on
/// where the vehicle is).
fn encode(samples: &[Sample], offset: [f64; 2], binary: bool) -> Message {
    let moved = samples.iter().map(|s| {
        let mut s = *s;
        s.y[0] += offset[0];
        s.y[1] += offset[1];
        s
    });
    if binary {
        // One allocation a frame, as when the frames were encoded once and cloned.
        let mut out = Vec::with_capacity(samples.len() * RECORD_BYTES);
        encode_binary_into(moved, &mut out);
        Message::Binary(out.into())
    } else {
        let moved: Vec<Sample> = moved.collect();
        Message::Text(serde_json::to_string(&moved).unwrap_or_default().into())
    }
}

/// What every load vehicle simulates: a turning circle, controlled at about 100 Hz and
/// streamed at the load's rate (interval-mean torques below the control rate).
fn sim_config(o: &LoadOptions) -> SimConfig {
    let mut cfg = SimConfig::new(Trajectory::turning_circle(2.0, 1.0));
    cfg.stream_at(o.rate);
    cfg.duration = o.duration;
    cfg
}

fn frames(o: &LoadOptions) -> Frames {
    let mut cfg = sim_config(o);
    let clean: Vec<Sample> = Simulator::new(cfg.clone()).map(|r| r.sample).collect();
    let onset = o.duration / 2.0;
    cfg.faults.push(ActuatorFault::bias(2, onset, 0.5));
    let faulted: Vec<Sample> = Simulator::new(cfg).map(|r| r.sample).collect();
    let onset_index = faulted.iter().position(|s| s.t >= onset).unwrap_or(0);
    let split =
        |v: &[Sample]| -> Vec<Vec<Sample>> { v.chunks(o.batch).map(<[Sample]>::to_vec).collect() };
    Frames {
        clean: split(&clean),
        faulted: split(&faulted),
        onset_frame: onset_index / o.batch,
    }
}

#[derive(Default)]
struct Totals {
    sent: AtomicU64,
    processed: AtomicU64,
    errors: AtomicU64,
    /// Vehicles that moved to another server when theirs failed.
    moves: AtomicU64,
    first_error: Mutex<Option<String>>,
}

impl Totals {
    fn error(&self, e: String) {
        self.errors.fetch_add(1, Relaxed);
        self.first_error
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .get_or_insert(e);
    }
}

/// How long a vehicle tries the other servers before it gives up.
const RECONNECT_FOR: Duration = Duration::from_secs(30);

/// A vehicle's stream on `servers[at]`, or the next that takes it (moving `at`), trying for
/// [`RECONNECT_FOR`] when there are several.
async fn connect_any(
    servers: &[String],
    at: &mut usize,
    name: &str,
    token: &str,
    binary: bool,
    ack_every: u32,
) -> Result<VehicleStream, super::ClientError> {
    let since = Instant::now();
    loop {
        let server = &servers[*at % servers.len()];
        match VehicleStream::connect_acking(server, name, token, binary, ack_every).await {
            Ok(ws) => return Ok(ws),
            Err(e) if servers.len() == 1 || since.elapsed() > RECONNECT_FOR => return Err(e),
            Err(_) => {
                *at += 1;
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        }
    }
}

/// Onsets of the faults sent and not yet alarmed, by vehicle.
type Onsets = Arc<Mutex<HashMap<String, Instant>>>;

fn check(o: &LoadOptions) -> Result<(), LoadError> {
    let positive = |x: f64| x.is_finite() && x > 0.0;
    let valid = o.vehicles > 0
        && o.batch > 0
        && o.ack_every > 0
        && positive(o.rate)
        && positive(o.duration)
        && o.spacing.is_finite()
        && o.spacing >= 0.0
        && !o.servers.is_empty();
    valid.then_some(()).ok_or(LoadError::Options)
}

/// The alarm stream's raises, each turned into the time from its vehicle's fault onset.
fn collect_alarms(
    mut alarms: AlarmStream,
    onsets: Onsets,
    latencies: Arc<Mutex<Vec<f64>>>,
) -> tokio::task::JoinHandle<()> {
    tokio::spawn(async move {
        while let Ok(m) = alarms.next_alarm().await {
            if m.event != EventKind::Raised {
                continue;
            }
            if let Some(t0) = lock(&onsets).remove(&m.alarm.vehicle) {
                lock(&latencies).push(t0.elapsed().as_secs_f64());
            }
        }
    })
}

/// Every vehicle's stream, connected before the clock starts: thousands of handshakes in the
/// same instant are not streaming, and a frame sent among them would measure them.
async fn connect_all(
    servers: &Arc<[String]>,
    vehicles: &[(String, String)],
    o: &LoadOptions,
) -> Result<Vec<Connected>, LoadError> {
    let mut connections = Vec::with_capacity(vehicles.len());
    for (k, (name, token)) in vehicles.iter().enumerate() {
        let (servers, name, token) = (servers.clone(), name.clone(), token.clone());
        let (binary, ack_every) = (o.binary, o.ack_every);
        connections.push(tokio::spawn(async move {
            let mut at = k;
            let ws = connect_any(&servers, &mut at, &name, &token, binary, ack_every).await;
            (at, ws)
        }));
    }
    let mut streams = Vec::with_capacity(vehicles.len());
    for c in connections {
        streams.push(c.await.map_err(|e| LoadError::Connect(e.to_string()))?);
    }
    Ok(streams)
}

/// A stream as connecting left it: the index of its server, and the stream or why not.
type Connected = (usize, Result<VehicleStream, super::ClientError>);

/// The run's clock: every vehicle's frame `i` is due at `start + offset + i · interval`.
#[derive(Debug, Clone, Copy)]
struct Clock {
    start: Instant,
    end: Instant,
    interval: Duration,
}

/// One simulated vehicle streaming its frames.
struct Driver {
    name: String,
    token: String,
    servers: Arc<[String]>,
    frames: Arc<Frames>,
    faulted: bool,
    place: [f64; 2],
    /// Where in the frame interval this vehicle sends, so that frames do not arrive in bursts.
    offset: Duration,
    binary: bool,
    batch: usize,
    ack_every: u32,
    clock: Clock,
    totals: Arc<Totals>,
    onsets: Onsets,
    /// (second of the run, ack latency s) of each answered frame.
    latencies: Vec<(u32, f64)>,
}

/// Why a vehicle's stream stopped before its last frame: its server is gone.
struct Lost(super::ClientError);

impl Driver {
    fn list(&self) -> &[Vec<Sample>] {
        if self.faulted {
            &self.frames.faulted
        } else {
            &self.frames.clean
        }
    }

    fn due(&self, i: usize) -> Instant {
        self.clock.start + self.offset + self.clock.interval.mul_f64(i as f64)
    }

    /// An ack answers the oldest frames still waiting.
    fn on_ack(&mut self, ack: Ack, waiting: &mut VecDeque<Instant>) {
        let answered = waiting.drain(..ack.frames.min(waiting.len())).next_back();
        if let Some(sent_at) = answered {
            let second = sent_at
                .saturating_duration_since(self.clock.start)
                .as_secs();
            self.latencies
                .push((second as u32, sent_at.elapsed().as_secs_f64()));
        }
        self.totals
            .processed
            .fetch_add(ack.accepted as u64, Relaxed);
        if ack.rejected_count > 0 {
            let e = format!("{}: {} samples rejected", self.name, ack.rejected_count);
            self.totals.error(e);
        }
    }

    /// Streams every frame due before the end, then takes the last acks; the stream, when
    /// it is still open.
    async fn run(
        mut self,
        mut at: usize,
        ws: Result<VehicleStream, super::ClientError>,
    ) -> (Vec<(u32, f64)>, Option<VehicleStream>) {
        let mut ws = match ws {
            Ok(ws) => ws,
            Err(e) => {
                self.totals.error(format!("{}: {e}", self.name));
                return (self.latencies, None);
            }
        };
        let mut waiting = VecDeque::new();
        let mut i = 0;
        while i < self.list().len() && self.due(i) < self.clock.end {
            match self.step(&mut ws, &mut waiting, &mut i).await {
                Ok(()) => continue,
                Err(Lost(e)) => {
                    match self.move_on(&mut at, e).await {
                        Some(next) => ws = next,
                        None => return (self.latencies, None),
                    }
                    waiting.clear();
                    if let Some(t) = ws.resume_after {
                        let list = self.list();
                        i = list
                            .iter()
                            .position(|f| f[f.len() - 1].t > t)
                            .unwrap_or(list.len());
                    }
                }
            }
        }
        let open = self.drain(&mut ws, &mut waiting).await;
        (self.latencies, open.then_some(ws))
    }

    /// One thing on the stream: an ack taken, or frame `i` sent when it is due. The vehicle
    /// keeps at most `ack_every` frames waiting for an ack (one at a time when the server acks
    /// each), so that a slow server slows its vehicles rather than queueing without bound.
    async fn step(
        &mut self,
        ws: &mut VehicleStream,
        waiting: &mut VecDeque<Instant>,
        i: &mut usize,
    ) -> Result<(), Lost> {
        if waiting.len() >= self.ack_every as usize {
            let ack = ws.next_ack().await.map_err(Lost)?;
            self.on_ack(ack, waiting);
            return Ok(());
        }
        tokio::select! {
            biased;
            ack = ws.next_ack() => {
                self.on_ack(ack.map_err(Lost)?, waiting);
                Ok(())
            }
            () = tokio::time::sleep_until(self.due(*i).into()) => {
                let sent_at = Instant::now();
                if self.faulted && *i == self.frames.onset_frame {
                    lock(&self.onsets).insert(self.name.clone(), sent_at);
                }
                let msg = encode(&self.list()[*i], self.place, self.binary);
                ws.push_raw(msg).await.map_err(Lost)?;
                self.totals.sent.fetch_add(self.batch as u64, Relaxed);
                waiting.push_back(sent_at);
                *i += 1;
                Ok(())
            }
        }
    }

    /// Its server is gone: with others, the next that takes the stream (frames sent and not
    /// acknowledged are sent again if not taken); `None` when there is none.
    async fn move_on(
        &mut self,
        at: &mut usize,
        failed: super::ClientError,
    ) -> Option<VehicleStream> {
        if self.servers.len() == 1 {
            self.totals.error(format!("{}: {failed}", self.name));
            return None;
        }
        *at += 1;
        let next = connect_any(
            &self.servers,
            at,
            &self.name,
            &self.token,
            self.binary,
            self.ack_every,
        );
        match next.await {
            Ok(ws) => {
                self.totals.moves.fetch_add(1, Relaxed);
                Some(ws)
            }
            Err(e) => {
                self.totals.error(format!("{}: {e}", self.name));
                None
            }
        }
    }

    /// The last acks: asked for, rather than waited for until the server's idle delay (a
    /// group that a stall split leaves the last one short). False when the stream failed.
    async fn drain(&mut self, ws: &mut VehicleStream, waiting: &mut VecDeque<Instant>) -> bool {
        if !waiting.is_empty()
            && let Err(e) = ws.ask_for_acks().await
        {
            self.totals.error(format!("{}: {e}", self.name));
            return false;
        }
        while !waiting.is_empty() {
            match tokio::time::timeout(DRAIN, ws.next_ack()).await {
                Ok(Ok(ack)) => self.on_ack(ack, waiting),
                Ok(Err(e)) => {
                    self.totals.error(format!("{}: {e}", self.name));
                    break;
                }
                Err(_) => {
                    let e = format!("{}: {} frames never acknowledged", self.name, waiting.len());
                    self.totals.error(e);
                    break;
                }
            }
        }
        true
    }
}

/// What the vehicles' tasks measured.
struct Measured {
    latencies: Vec<(u32, f64)>,
    elapsed_s: f64,
    connect_s: f64,
    close_s: f64,
}

/// Registers the vehicles, streams for the duration, and reports.
pub async fn run(o: LoadOptions) -> Result<LoadReport, LoadError> {
    check(&o)?;
    let http = reqwest::Client::new();
    let admin = o.admin_token.as_deref();
    let first = o.servers[0].clone();
    let cfg = VehicleConfig {
        friction: Some(FrictionMode::Fixed(1.2)),
        torque: Some(sim_config(&o).torque_meaning()),
        ..VehicleConfig::default()
    };
    let mut vehicles = Vec::with_capacity(o.vehicles);
    for k in 1..=o.vehicles {
        let name = format!("load-{k:05}");
        let token = super::drive::register(&http, &first, admin, &name, &cfg).await?;
        vehicles.push((name, token));
    }
    let frames = Arc::new(frames(&o));
    let onsets: Onsets = Arc::default();
    let alarm_latencies: Arc<Mutex<Vec<f64>>> = Arc::default();
    let alarms = AlarmStream::connect(&first, admin.unwrap_or(""), None)
        .await
        .map_err(DriveError::Alarms)?;
    let collector = collect_alarms(alarms, onsets.clone(), alarm_latencies.clone());
    let totals = Arc::new(Totals::default());
    let measured = stream_all(&o, vehicles, &frames, &totals, &onsets).await?;
    // A vehicle whose fault went out but whose alarm has not come yet is waited for while
    // its detector holds an alarm: alarms are committed, then published, after the acks.
    let unheard: Vec<String> = lock(&onsets).keys().cloned().collect();
    super::drive::await_held_alarms(&http, &first, admin, &unheard, |v, _| {
        !lock(&onsets).contains_key(v)
    })
    .await;
    collector.abort();
    let faults_injected = if frames.onset_frame * o.batch < (o.duration * o.rate) as usize {
        (0..o.vehicles).filter(|k| faulty(&o, *k)).count()
    } else {
        0
    };
    let alarm_lat = lock(&alarm_latencies).clone();
    Ok(report(&o, measured, &totals, alarm_lat, faults_injected))
}

fn faulty(o: &LoadOptions, k: usize) -> bool {
    o.fault_every > 0 && k.is_multiple_of(o.fault_every)
}

/// Connects every vehicle, streams them all on one clock, and closes every stream only once
/// every vehicle has its last ack (thousands of closes at once are not streaming either).
async fn stream_all(
    o: &LoadOptions,
    vehicles: Vec<(String, String)>,
    frames: &Arc<Frames>,
    totals: &Arc<Totals>,
    onsets: &Onsets,
) -> Result<Measured, LoadError> {
    let servers: Arc<[String]> = o.servers.iter().cloned().collect();
    let connecting = Instant::now();
    let streams = connect_all(&servers, &vehicles, o).await?;
    let connect_s = connecting.elapsed().as_secs_f64();
    let interval = Duration::from_secs_f64(o.batch as f64 / o.rate);
    let start = Instant::now() + Duration::from_millis(200);
    let clock = Clock {
        start,
        end: start + Duration::from_secs_f64(o.duration),
        interval,
    };
    let mut tasks = Vec::with_capacity(o.vehicles);
    for (k, ((name, token), (at, ws))) in vehicles.into_iter().zip(streams).enumerate() {
        let driver = Driver {
            name,
            token,
            servers: servers.clone(),
            frames: frames.clone(),
            faulted: faulty(o, k),
            place: formation_offset(k, o.vehicles, o.spacing),
            offset: interval.mul_f64(k as f64 / o.vehicles as f64),
            binary: o.binary,
            batch: o.batch,
            ack_every: o.ack_every,
            clock,
            totals: totals.clone(),
            onsets: onsets.clone(),
            latencies: Vec::new(),
        };
        tasks.push(tokio::spawn(driver.run(at, ws)));
    }
    let mut latencies = Vec::new();
    let mut open = Vec::with_capacity(o.vehicles);
    for t in tasks {
        if let Ok((l, ws)) = t.await {
            latencies.extend(l);
            open.extend(ws);
        }
    }
    let elapsed_s = start.elapsed().as_secs_f64().max(1e-9);
    let closing = Instant::now();
    let closes: Vec<_> = open
        .into_iter()
        .map(|ws| tokio::spawn(ws.close()))
        .collect();
    for c in closes {
        let _ = c.await;
    }
    Ok(Measured {
        latencies,
        elapsed_s,
        connect_s,
        close_s: closing.elapsed().as_secs_f64(),
    })
}

fn report(
    o: &LoadOptions,
    m: Measured,
    totals: &Totals,
    alarm_lat: Vec<f64>,
    faults_injected: usize,
) -> LoadReport {
    let sent = totals.sent.load(Relaxed);
    let processed = totals.processed.load(Relaxed);
    let elapsed = m.elapsed_s;
    LoadReport {
        vehicles: o.vehicles,
        rate_hz: o.rate,
        batch: o.batch,
        ack_every: o.ack_every,
        binary: o.binary,
        duration_s: elapsed,
        connect_s: m.connect_s,
        close_s: m.close_s,
        target_samples_per_s: o.vehicles as f64 * o.rate,
        sent_samples_per_s: sent as f64 / elapsed,
        processed_samples_per_s: processed as f64 / elapsed,
        samples_sent: sent,
        samples_processed: processed,
        latency_by_second: SecondLatency::of(&m.latencies),
        latency: Percentiles::of(m.latencies.into_iter().map(|(_, l)| l).collect()),
        alarms_received: alarm_lat.len(),
        fault_to_alarm: Percentiles::of(alarm_lat),
        faults_injected,
        errors: totals.errors.load(Relaxed),
        moves: totals.moves.load(Relaxed),
        first_error: lock(&totals.first_error).clone(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn latencies_are_grouped_by_the_second_of_their_send() {
        // Seconds 0 and 2 have acks, in any order; second 1 has none and is left out.
        let pairs = [(2, 0.010), (0, 0.001), (2, 0.030), (0, 0.003), (2, 0.020)];
        let seconds = SecondLatency::of(&pairs);
        let got: Vec<_> = seconds
            .iter()
            .map(|s| {
                (
                    s.second,
                    s.latency.count,
                    s.latency.p50_ms,
                    s.latency.max_ms,
                )
            })
            .collect();
        assert_eq!(got, [(0, 2, 3.0, 3.0), (2, 3, 20.0, 30.0)]);
        assert!(SecondLatency::of(&[]).is_empty());
    }

    #[test]
    fn the_formation_is_a_square_grid_one_vehicle_a_point() {
        let places: Vec<[f64; 2]> = (0..10).map(|k| formation_offset(k, 10, 6.0)).collect();
        // 10 vehicles: 4 columns.
        assert_eq!(places[0], [0.0, 0.0]);
        assert_eq!(places[3], [18.0, 0.0]);
        assert_eq!(places[4], [0.0, 6.0]);
        assert_eq!(places[9], [6.0, 12.0]);
        let distinct: std::collections::BTreeSet<_> = places
            .iter()
            .map(|p| (p[0].to_bits(), p[1].to_bits()))
            .collect();
        assert_eq!(distinct.len(), 10);
        assert_eq!(formation_offset(5, 10, 0.0), [0.0, 0.0]);
    }

    /// A vehicle moved 200 m raises the same alarms at the same samples: the detector sees
    /// where it is only through the observers' error, which does not depend on the place.
    #[test]
    fn a_vehicle_elsewhere_raises_the_same_alarms_at_the_same_times() {
        let o = LoadOptions {
            servers: vec![String::new()],
            admin_token: None,
            vehicles: 1,
            rate: 20.0,
            batch: 10,
            binary: true,
            duration: 30.0,
            fault_every: 1,
            ack_every: 1,
            spacing: 6.0,
        };
        let frames = frames(&o);
        let cfg = VehicleConfig {
            friction: Some(FrictionMode::Fixed(1.2)),
            torque: Some(sim_config(&o).torque_meaning()),
            ..VehicleConfig::default()
        };
        let events = |offset: [f64; 2]| {
            let mut det = cfg.detector().unwrap();
            let mut out = Vec::new();
            for s in frames.faulted.iter().flatten() {
                let mut s = *s;
                s.y[0] += offset[0];
                s.y[1] += offset[1];
                let step = det.push(&s).unwrap();
                out.extend(
                    step.events(s.t)
                        .iter()
                        .map(|e| (e.t, format!("{:?} {:?}", e.transition, e.kind))),
                );
            }
            out
        };
        let here = events([0.0, 0.0]);
        assert!(!here.is_empty(), "the fault at half time is raised");
        assert_eq!(events([200.0, -150.0]), here);
    }
}
