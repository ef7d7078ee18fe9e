//! The fleet: one actor task per vehicle owning its detector, reached through a handle with a
//! bounded channel (Alice Ryhl's "Actors with Tokio"). Both ingestion paths send batches to it.

use crate::alarms::{self, Command};
use crate::detector::{Detector, DetectorConfig, DetectorState, FrictionMode, NoiseModel, Sample};
use crate::dynamics::VehicleParams;
use crate::metrics::Metrics;
use crate::store::Change;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::sync::atomic::Ordering::Relaxed;
use std::sync::{Arc, Mutex, RwLock};
use std::time::{Duration, Instant};
use tokio::sync::{mpsc, oneshot};

/// Vehicle physical parameters without friction (friction is its own field of the request).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BodyParams {
    pub mass: Option<f64>,
    pub inertia: Option<f64>,
    pub wheel_radius: Option<f64>,
    pub half_width: Option<f64>,
    pub half_length: Option<f64>,
}

/// A vehicle's configuration as registered (`PUT /vehicles/{id}`); everything optional.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct VehicleConfig {
    #[serde(default)]
    pub params: Option<BodyParams>,
    #[serde(default)]
    pub friction: Option<FrictionMode>,
    #[serde(default)]
    pub detector: Option<DetectorConfig>,
    #[serde(default)]
    pub noise: Option<NoiseModel>,
}

impl VehicleConfig {
    /// The detector this configuration describes, or why it cannot be built.
    pub fn detector(&self) -> Result<Detector, String> {
        let mut p = VehicleParams::default();
        if let Some(b) = self.params {
            p.mass = b.mass.unwrap_or(p.mass);
            p.inertia = b.inertia.unwrap_or(p.inertia);
            p.wheel_radius = b.wheel_radius.unwrap_or(p.wheel_radius);
            p.half_width = b.half_width.unwrap_or(p.half_width);
            p.half_length = b.half_length.unwrap_or(p.half_length);
        }
        let mut d = self.detector.unwrap_or_default();
        if let Some(n) = self.noise {
            d.threshold_model.noise = n;
        }
        let mode = self.friction.unwrap_or(FrictionMode::Fixed(p.friction));
        Detector::with_friction(p, d, mode)
    }
}

/// One sample the detector refused.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Rejection {
    pub index: usize,
    pub t: Option<f64>,
    pub reason: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct BatchResult {
    pub accepted: usize,
    pub rejected: Vec<Rejection>,
    /// Vehicle time of the latest sample processed (the resume point).
    pub last_t: Option<f64>,
}

/// Live status, updated by the actor after each batch.
#[derive(Debug, Clone, Serialize)]
pub struct VehicleStatus {
    pub id: String,
    pub state: &'static str,
    pub isolated_actuator: Option<u8>,
    pub residuals: [f64; 4],
    pub thresholds: [f64; 4],
    pub friction_estimate: Option<f64>,
    pub friction_nominal: f64,
    pub last_t: Option<f64>,
    pub last_seen_at: Option<String>,
    pub samples_processed: u64,
    pub samples_rejected: u64,
    pub position: Option<[f64; 3]>,
    #[serde(skip)]
    pub last_seen: Instant,
    #[serde(skip)]
    pub stale: bool,
    #[serde(skip)]
    pub detector_state: DetectorState,
}

impl VehicleStatus {
    fn new(id: &str, det: &Detector) -> Self {
        Self {
            id: id.to_string(),
            state: "initializing",
            isolated_actuator: None,
            residuals: det.residuals(),
            thresholds: det.thresholds(),
            friction_estimate: det.friction_estimate(),
            friction_nominal: det.friction_nominal(),
            last_t: None,
            last_seen_at: None,
            samples_processed: 0,
            samples_rejected: 0,
            position: None,
            last_seen: Instant::now(),
            stale: false,
            detector_state: DetectorState::Initializing,
        }
    }

    fn refresh_state(&mut self) {
        self.state = if self.stale {
            "stale"
        } else {
            match self.detector_state {
                DetectorState::Initializing => "initializing",
                DetectorState::Healthy => "healthy",
                DetectorState::Fault(_) => "fault",
                DetectorState::Unisolated => "unisolated",
            }
        };
        self.isolated_actuator = match self.detector_state {
            DetectorState::Fault(j) => Some(j),
            _ => None,
        };
    }
}

struct Batch {
    samples: Vec<Sample>,
    reply: oneshot::Sender<BatchResult>,
}

/// A registered vehicle: its configuration, token hash, status and the handle of its actor.
pub struct Vehicle {
    pub id: String,
    pub config: VehicleConfig,
    pub token_hash: String,
    pub created_at: String,
    pub status: Arc<Mutex<VehicleStatus>>,
    tx: mpsc::Sender<Batch>,
}

impl Vehicle {
    /// Sends a batch to the actor and waits for what it made of it. `None`: the actor is gone
    /// (the vehicle was deleted or replaced).
    pub async fn process(&self, samples: Vec<Sample>) -> Option<BatchResult> {
        let (reply, rx) = oneshot::channel();
        self.tx.send(Batch { samples, reply }).await.ok()?;
        rx.await.ok()
    }

    pub fn status(&self) -> VehicleStatus {
        self.status
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }
}

/// Registry of vehicles. The lock is held only to look up or swap an entry, never while a
/// sample is processed.
pub struct Fleet {
    vehicles: RwLock<HashMap<String, Arc<Vehicle>>>,
    alarms: mpsc::Sender<Command>,
    metrics: Arc<Metrics>,
    queue: usize,
}

impl Fleet {
    pub fn new(alarms: mpsc::Sender<Command>, metrics: Arc<Metrics>) -> Self {
        Self {
            vehicles: RwLock::new(HashMap::new()),
            alarms,
            metrics,
            queue: 64,
        }
    }

    pub fn get(&self, id: &str) -> Option<Arc<Vehicle>> {
        self.read().get(id).cloned()
    }

    pub fn len(&self) -> usize {
        self.read().len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn all(&self) -> Vec<Arc<Vehicle>> {
        let mut v: Vec<_> = self.read().values().cloned().collect();
        v.sort_by(|a, b| a.id.cmp(&b.id));
        v
    }

    fn read(&self) -> std::sync::RwLockReadGuard<'_, HashMap<String, Arc<Vehicle>>> {
        self.vehicles.read().unwrap_or_else(|e| e.into_inner())
    }

    /// Starts (or restarts, with a fresh detector) the actor of a vehicle.
    pub fn insert(
        &self,
        id: &str,
        config: VehicleConfig,
        token_hash: String,
        created_at: String,
    ) -> Result<Arc<Vehicle>, String> {
        let det = config.detector()?;
        let status = Arc::new(Mutex::new(VehicleStatus::new(id, &det)));
        let (tx, rx) = mpsc::channel(self.queue);
        tokio::spawn(actor(
            id.to_string(),
            det,
            rx,
            status.clone(),
            self.alarms.clone(),
            self.metrics.clone(),
        ));
        let v = Arc::new(Vehicle {
            id: id.to_string(),
            config,
            token_hash,
            created_at,
            status,
            tx,
        });
        self.vehicles
            .write()
            .unwrap_or_else(|e| e.into_inner())
            .insert(id.to_string(), v.clone());
        Ok(v)
    }

    pub fn remove(&self, id: &str) -> Option<Arc<Vehicle>> {
        self.vehicles
            .write()
            .unwrap_or_else(|e| e.into_inner())
            .remove(id)
    }

    /// Drops every actor handle: the actors finish what is queued, then end.
    pub fn clear(&self) {
        self.vehicles
            .write()
            .unwrap_or_else(|e| e.into_inner())
            .clear();
    }

    /// Marks vehicles silent for longer than `after` as stale, raising a `stale` alarm.
    pub async fn check_stale(&self, after: Duration) {
        for v in self.all() {
            let raise = {
                let mut s = v.status.lock().unwrap_or_else(|e| e.into_inner());
                if !s.stale && s.last_seen.elapsed() > after {
                    s.stale = true;
                    s.refresh_state();
                    Some(s.last_t)
                } else {
                    None
                }
            };
            if let Some(t) = raise {
                let change = Change::Raise {
                    vehicle: v.id.clone(),
                    kind: "stale".into(),
                    actuator: None,
                    t,
                    residuals: None,
                    thresholds: None,
                };
                let _ = self.alarms.send(Command::Change(change)).await;
            }
        }
    }
}

async fn actor(
    id: String,
    mut det: Detector,
    mut rx: mpsc::Receiver<Batch>,
    status: Arc<Mutex<VehicleStatus>>,
    alarms: mpsc::Sender<Command>,
    metrics: Arc<Metrics>,
) {
    while let Some(batch) = rx.recv().await {
        let mut result = BatchResult::default();
        let mut events = Vec::new();
        for (index, s) in batch.samples.iter().enumerate() {
            let start = Instant::now();
            let step = det.push(s);
            metrics.observe_sample_ns(start.elapsed().as_nanos() as u64);
            match step {
                Ok(step) => {
                    result.accepted += 1;
                    events.extend(step.events.iter().copied());
                }
                Err(e) => result.rejected.push(Rejection {
                    index,
                    t: s.t.is_finite().then_some(s.t),
                    reason: e.to_string(),
                }),
            }
        }
        metrics
            .samples_accepted
            .fetch_add(result.accepted as u64, Relaxed);
        metrics
            .samples_rejected
            .fetch_add(result.rejected.len() as u64, Relaxed);
        result.last_t = det.last_time();
        let recovered = {
            let mut s = status.lock().unwrap_or_else(|e| e.into_inner());
            s.samples_processed += result.accepted as u64;
            s.samples_rejected += result.rejected.len() as u64;
            s.last_seen = Instant::now();
            s.last_seen_at = Some(crate::clock::now_rfc3339());
            s.last_t = det.last_time();
            s.residuals = det.residuals();
            s.thresholds = det.thresholds();
            s.friction_estimate = det.friction_estimate();
            s.friction_nominal = det.friction_nominal();
            s.detector_state = det.state();
            s.position = det.last_output().map(|y| [y[0], y[1], y[2]]);
            let was_stale = s.stale && result.accepted > 0;
            if was_stale {
                s.stale = false;
            }
            s.refresh_state();
            was_stale
        };
        if recovered {
            let change = Change::Clear {
                vehicle: id.clone(),
                kind: "stale".into(),
                actuator: None,
                t: det.last_time(),
            };
            let _ = alarms.send(Command::Change(change)).await;
        }
        for e in &events {
            // Awaiting here is the back-pressure: a slow database slows this vehicle only.
            let _ = alarms
                .send(Command::Change(alarms::change_for(&id, e)))
                .await;
        }
        let _ = batch.reply.send(result);
    }
}
