//! The load generator: many simulated vehicles streaming at a fixed rate over their vehicle
//! WebSockets, measuring what the server sustains: samples per second sent and processed, the
//! latency from a frame's send to its acknowledgement (the server has processed every sample
//! in it by then), and the latency from a fault's onset to its alarm on `/alarms/stream`.

use super::drive::DriveError;
use super::{AlarmStream, VehicleStream};
use crate::alarm::EventKind;
use crate::detector::FrictionMode;
use crate::dynamics::{ActuatorFault, Sample};
use crate::sim::trajectory::Trajectory;
use crate::sim::{SimConfig, Simulator};
use crate::wire::Ack;
use crate::wire::{VehicleConfig, encode_binary};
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
    #[error("vehicles, rate, batch and duration must be positive")]
    Options,
    /// Registering the vehicles or subscribing failed.
    #[error(transparent)]
    Drive(#[from] DriveError),
}

/// How long the load waits for the last acks after its last frame.
const DRAIN: Duration = Duration::from_secs(10);

/// What to load the server with.
#[derive(Debug, Clone)]
pub struct LoadOptions {
    /// The server's base URL.
    pub server: String,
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
    /// Wall seconds of streaming.
    pub duration_s: f64,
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
    /// Fault onset (the send of the frame that carries it) → the alarm on the stream.
    pub fault_to_alarm: Option<Percentiles>,
    /// Vehicles that carried a fault.
    pub faults_injected: usize,
    /// Their alarms seen on the stream.
    pub alarms_received: usize,
    /// Failed frames and connections.
    pub errors: u64,
    /// The first failure, in words.
    pub first_error: Option<String>,
}

impl LoadReport {
    /// The report as a Markdown table.
    pub fn table(&self) -> String {
        let lat = |p: &Option<Percentiles>| match p {
            Some(p) => format!(
                "p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms (n = {})",
                p.p50_ms, p.p99_ms, p.max_ms, p.count
            ),
            None => "-".into(),
        };
        format!(
            "| measure | value |\n|---|---|\n\
             | vehicles × rate | {} × {} Hz, {} samples/frame, an ack every {} frames, {} |\n\
             | target | {:.0} samples/s |\n\
             | sent | {:.0} samples/s ({} samples) |\n\
             | processed | {:.0} samples/s ({} samples) |\n\
             | send → processed | {} |\n\
             | fault onset → alarm | {} ({} of {} faults) |\n\
             | errors | {}{} |\n",
            self.vehicles,
            self.rate_hz,
            self.batch,
            self.ack_every,
            if self.binary { "binary" } else { "JSON" },
            self.target_samples_per_s,
            self.sent_samples_per_s,
            self.samples_sent,
            self.processed_samples_per_s,
            self.samples_processed,
            lat(&self.latency),
            lat(&self.fault_to_alarm),
            self.alarms_received,
            self.faults_injected,
            self.errors,
            self.first_error
                .as_ref()
                .map(|e| format!(" (first: {e})"))
                .unwrap_or_default(),
        )
    }
}

/// The frames every vehicle sends: a fault-free run and one with a fault at half time,
/// encoded once and shared.
struct Frames {
    clean: Vec<Arc<Payload>>,
    faulted: Vec<Arc<Payload>>,
    onset_frame: usize,
}

enum Payload {
    Text(String),
    Binary(Vec<u8>),
}

fn encode(samples: &[Sample], binary: bool) -> Payload {
    if binary {
        Payload::Binary(encode_binary(samples))
    } else {
        Payload::Text(serde_json::to_string(samples).unwrap_or_default())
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
    let enc = |v: &[Sample]| -> Vec<Arc<Payload>> {
        v.chunks(o.batch)
            .map(|c| Arc::new(encode(c, o.binary)))
            .collect()
    };
    Frames {
        clean: enc(&clean),
        faulted: enc(&faulted),
        onset_frame: onset_index / o.batch,
    }
}

#[derive(Default)]
struct Totals {
    sent: AtomicU64,
    processed: AtomicU64,
    errors: AtomicU64,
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

/// Registers the vehicles, streams for the duration, and reports.
pub async fn run(o: LoadOptions) -> Result<LoadReport, LoadError> {
    let positive = |x: f64| x.is_finite() && x > 0.0;
    if o.vehicles == 0
        || o.batch == 0
        || o.ack_every == 0
        || !positive(o.rate)
        || !positive(o.duration)
    {
        return Err(LoadError::Options);
    }
    let http = reqwest::Client::new();
    let admin = o.admin_token.as_deref();
    let names: Vec<String> = (1..=o.vehicles).map(|k| format!("load-{k:05}")).collect();
    let mut tokens = Vec::with_capacity(o.vehicles);
    let cfg = VehicleConfig {
        friction: Some(FrictionMode::Fixed(1.2)),
        torque: Some(sim_config(&o).torque_meaning()),
        ..VehicleConfig::default()
    };
    for n in &names {
        tokens.push(super::drive::register(&http, &o.server, admin, n, &cfg).await?);
    }
    let frames = Arc::new(frames(&o));
    let faulty: Vec<bool> = (0..o.vehicles)
        .map(|k| o.fault_every > 0 && k % o.fault_every == 0)
        .collect();
    let onsets: Arc<Mutex<HashMap<String, Instant>>> = Arc::default();
    let alarm_latencies: Arc<Mutex<Vec<f64>>> = Arc::default();

    let mut alarms = AlarmStream::connect(&o.server, admin.unwrap_or(""), None)
        .await
        .map_err(DriveError::Alarms)?;
    let collector = {
        let onsets = onsets.clone();
        let lat = alarm_latencies.clone();
        tokio::spawn(async move {
            while let Ok(m) = alarms.next_alarm().await {
                if m.event != EventKind::Raised {
                    continue;
                }
                let v = m.alarm.vehicle;
                if let Some(t0) = onsets.lock().unwrap_or_else(|e| e.into_inner()).remove(&v) {
                    lat.lock()
                        .unwrap_or_else(|e| e.into_inner())
                        .push(t0.elapsed().as_secs_f64());
                }
            }
        })
    };

    let totals = Arc::new(Totals::default());
    let interval = Duration::from_secs_f64(o.batch as f64 / o.rate);
    let start = Instant::now() + Duration::from_millis(200);
    let end = start + Duration::from_secs_f64(o.duration);
    let mut tasks = Vec::with_capacity(o.vehicles);
    for (k, (name, token)) in names.iter().zip(tokens).enumerate() {
        let frames = frames.clone();
        let totals = totals.clone();
        let onsets = onsets.clone();
        let (server, name, binary, batch) = (o.server.clone(), name.clone(), o.binary, o.batch);
        let ack_every = o.ack_every;
        let faulted = faulty[k];
        // Spread the vehicles over one frame interval, so that frames do not arrive in bursts.
        let offset = interval.mul_f64(k as f64 / o.vehicles as f64);
        tasks.push(tokio::spawn(async move {
            let mut lat = Vec::new();
            let connected =
                VehicleStream::connect_acking(&server, &name, &token, binary, ack_every).await;
            let mut ws = match connected {
                Ok(ws) => ws,
                Err(e) => {
                    totals.error(format!("{name}: {e}"));
                    return lat;
                }
            };
            let list = if faulted {
                &frames.faulted
            } else {
                &frames.clean
            };
            // The vehicle streams on its own clock with at most `ack_every` frames waiting for
            // an ack: one at a time when the server acks each frame, so that a slow server
            // slows its vehicles rather than queueing without bound. Each ack answers the
            // oldest frames still waiting.
            let mut waiting: VecDeque<Instant> = VecDeque::new();
            let mut on_ack = |ack: Ack, waiting: &mut VecDeque<Instant>| {
                let answered = waiting.drain(..ack.frames.min(waiting.len())).next_back();
                if let Some(sent_at) = answered {
                    lat.push(sent_at.elapsed().as_secs_f64());
                }
                totals.processed.fetch_add(ack.accepted as u64, Relaxed);
                if ack.rejected_count > 0 {
                    totals.error(format!("{name}: {} samples rejected", ack.rejected_count));
                }
            };
            let due = |i: usize| start + offset + interval.mul_f64(i as f64);
            let mut i = 0;
            while i < list.len() && due(i) < end {
                if waiting.len() >= ack_every as usize {
                    match ws.next_ack().await {
                        Ok(ack) => on_ack(ack, &mut waiting),
                        Err(e) => {
                            totals.error(format!("{name}: {e}"));
                            return lat;
                        }
                    }
                    continue;
                }
                tokio::select! {
                    biased;
                    ack = ws.next_ack() => match ack {
                        Ok(ack) => on_ack(ack, &mut waiting),
                        Err(e) => {
                            totals.error(format!("{name}: {e}"));
                            return lat;
                        }
                    },
                    () = tokio::time::sleep_until(due(i).into()) => {
                        let sent_at = Instant::now();
                        if faulted && i == frames.onset_frame {
                            onsets
                                .lock()
                                .unwrap_or_else(|e| e.into_inner())
                                .insert(name.clone(), sent_at);
                        }
                        let msg = match list[i].as_ref() {
                            Payload::Text(t) => Message::Text(t.clone().into()),
                            Payload::Binary(b) => Message::Binary(b.clone().into()),
                        };
                        totals.sent.fetch_add(batch as u64, Relaxed);
                        if let Err(e) = ws.push_raw(msg).await {
                            totals.error(format!("{name}: {e}"));
                            return lat;
                        }
                        waiting.push_back(sent_at);
                        i += 1;
                    }
                }
            }
            // The last acks: the server acks what is left once no frame follows.
            while !waiting.is_empty() {
                match tokio::time::timeout(DRAIN, ws.next_ack()).await {
                    Ok(Ok(ack)) => on_ack(ack, &mut waiting),
                    Ok(Err(e)) => {
                        totals.error(format!("{name}: {e}"));
                        break;
                    }
                    Err(_) => {
                        totals.error(format!(
                            "{name}: {} frames never acknowledged",
                            waiting.len()
                        ));
                        break;
                    }
                }
            }
            ws.close().await;
            lat
        }));
    }
    let mut latencies = Vec::new();
    for t in tasks {
        if let Ok(l) = t.await {
            latencies.extend(l);
        }
    }
    let elapsed = start.elapsed().as_secs_f64().max(1e-9);
    // Give the last alarms a moment to arrive.
    tokio::time::sleep(Duration::from_millis(500)).await;
    collector.abort();
    let faults_injected = if frames.onset_frame * o.batch < (o.duration * o.rate) as usize {
        faulty.iter().filter(|f| **f).count()
    } else {
        0
    };
    let alarm_lat = alarm_latencies
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .clone();
    let sent = totals.sent.load(Relaxed);
    let processed = totals.processed.load(Relaxed);
    Ok(LoadReport {
        vehicles: o.vehicles,
        rate_hz: o.rate,
        batch: o.batch,
        ack_every: o.ack_every,
        binary: o.binary,
        duration_s: elapsed,
        target_samples_per_s: o.vehicles as f64 * o.rate,
        sent_samples_per_s: sent as f64 / elapsed,
        processed_samples_per_s: processed as f64 / elapsed,
        samples_sent: sent,
        samples_processed: processed,
        latency: Percentiles::of(latencies),
        alarms_received: alarm_lat.len(),
        fault_to_alarm: Percentiles::of(alarm_lat),
        faults_injected,
        errors: totals.errors.load(Relaxed),
        first_error: totals
            .first_error
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone(),
    })
}
