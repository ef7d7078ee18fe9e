//! The wire protocol between vehicles, operators and the server, used by the API and the
//! clients alike: the sample codec (JSON and 72-byte binary records), the vehicle stream's
//! hello and acks, and the alarm stream's messages. No I/O here, only encoding.
//!
//! Binary frames carry records of nine little-endian f64:
//! `t, x, y, theta, theta_dot, tau1, tau2, tau3, tau4`.

#![warn(missing_docs)]

#[cfg(feature = "fast-parse")]
pub(crate) mod fast_json;
mod ros2;
mod vehicle_id;

pub use ros2::{DEFAULT_JOINTS, InvalidBinding, MAX_DOMAIN, Ros2Binding};
pub use vehicle_id::{InvalidVehicleId, VEHICLE_ID_PATTERN, VehicleId};

use crate::alarm::Entry;
use crate::detector::{Detector, DetectorConfig, FrictionMode, POSITION_BOUND};
use crate::dynamics::{NoiseModel, Sample, TorqueMeaning, VehicleParams};
use crate::parameters::{InvalidParameter, Parameter, Ranged};
use serde::{Deserialize, Serialize};
use serde_json::Value;
use serde_json::value::RawValue;

/// Vehicle physical parameters without friction (friction is its own field of the
/// registration).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "server", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct BodyParams {
    /// m, kg
    pub mass: Option<f64>,
    /// I, kg·m²
    pub inertia: Option<f64>,
    /// R, m
    pub wheel_radius: Option<f64>,
    /// a, m
    pub half_width: Option<f64>,
    /// b, m
    pub half_length: Option<f64>,
}

impl Ranged for BodyParams {
    const PARAMETERS: &'static [Parameter<Self>] = &[
        Parameter {
            name: "mass",
            value: |b| b.mass,
            range: VehicleParams::MASS,
        },
        Parameter {
            name: "inertia",
            value: |b| b.inertia,
            range: VehicleParams::INERTIA,
        },
        Parameter {
            name: "wheel_radius",
            value: |b| b.wheel_radius,
            range: VehicleParams::WHEEL_RADIUS,
        },
        Parameter {
            name: "half_width",
            value: |b| b.half_width,
            range: VehicleParams::HALF_SIZE,
        },
        Parameter {
            name: "half_length",
            value: |b| b.half_length,
            range: VehicleParams::HALF_SIZE,
        },
    ];
}

/// A vehicle's registration (`PUT /vehicles/{id}`); every field is optional and missing ones
/// take the paper's values.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[cfg_attr(feature = "server", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct VehicleConfig {
    /// The body.
    #[serde(default)]
    pub params: Option<BodyParams>,
    /// β̄, or `"auto"` to estimate it.
    #[serde(default)]
    pub friction: Option<FrictionMode>,
    /// Detector settings.
    #[serde(default)]
    pub detector: Option<DetectorConfig>,
    /// The sensor noise (overrides `detector.threshold_model.noise`).
    #[serde(default)]
    pub noise: Option<NoiseModel>,
    /// What the samples' torques are: `point` (the command at the sample's time, the
    /// default) or `interval_mean` (the mean command over the interval the sample closes, for
    /// robots that control faster than they stream). Overrides `detector.torque`.
    #[serde(default)]
    pub torque: Option<TorqueMeaning>,
    /// The path the vehicle is meant to follow, `[x, y]` in m, for the map (at most
    /// [`MAX_REFERENCE_POINTS`]). The detector does not use it.
    #[serde(default)]
    pub reference_path: Option<Vec<[f64; 2]>>,
    /// The robot's ROS 2 topics, for a server that takes them from Zenoh (`serve --zenoh`):
    /// its samples then come from its Odometry and JointState, and its verdict goes back as
    /// a `diagnostic_msgs/msg/DiagnosticArray` on `<namespace>/diagnostics`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ros2: Option<Ros2Binding>,
}

/// Points of a reference path, at most.
pub const MAX_REFERENCE_POINTS: usize = 4096;

impl VehicleConfig {
    /// The registration that builds exactly this detector's configuration.
    pub fn of(params: VehicleParams, friction: FrictionMode, detector: DetectorConfig) -> Self {
        VehicleConfig {
            params: Some(BodyParams {
                mass: Some(params.mass),
                inertia: Some(params.inertia),
                wheel_radius: Some(params.wheel_radius),
                half_width: Some(params.half_width),
                half_length: Some(params.half_length),
            }),
            friction: Some(friction),
            detector: Some(detector),
            noise: None,
            torque: None,
            reference_path: None,
            ros2: None,
        }
    }

    /// The detector this configuration describes, or the parameter that prevents it.
    pub fn detector(&self) -> Result<Detector, InvalidParameter> {
        self.check_reference_path()?;
        let mut p = VehicleParams::default();
        if let Some(b) = self.params {
            b.check_ranges("params")?;
            p.mass = b.mass.unwrap_or(p.mass);
            p.inertia = b.inertia.unwrap_or(p.inertia);
            p.wheel_radius = b.wheel_radius.unwrap_or(p.wheel_radius);
            p.half_width = b.half_width.unwrap_or(p.half_width);
            p.half_length = b.half_length.unwrap_or(p.half_length);
        }
        let mut d = self.detector.unwrap_or_default();
        if let Some(n) = self.noise {
            n.check_ranges("noise")?;
            d.threshold_model.noise = n;
        }
        if let Some(t) = self.torque {
            d.torque = t;
        }
        d.validate().map_err(|e| e.under("detector"))?;
        let mode = self.friction.unwrap_or(FrictionMode::Fixed(p.friction));
        Detector::with_friction(p, d, mode).map_err(|e| match mode {
            // The friction is validated as the vehicle's; name it as the request spelled it.
            FrictionMode::Fixed(_) if self.friction.is_some() && e.name == "friction" => {
                e.renamed("friction.fixed")
            }
            _ => e,
        })
    }
}

impl VehicleConfig {
    /// A reference path of at most [`MAX_REFERENCE_POINTS`] points on this planet (within
    /// [`POSITION_BOUND`]).
    fn check_reference_path(&self) -> Result<(), InvalidParameter> {
        let Some(path) = &self.reference_path else {
            return Ok(());
        };
        InvalidParameter::check(
            "reference_path",
            path.len() as f64,
            path.len() <= MAX_REFERENCE_POINTS,
            "a path of at most 4096 points",
        )?;
        for (i, p) in path.iter().enumerate() {
            for v in p {
                InvalidParameter::check(
                    format!("reference_path[{i}]"),
                    *v,
                    v.abs() <= POSITION_BOUND,
                    "a position within ±10,000,000 m",
                )?;
            }
        }
        Ok(())
    }
}

/// Bytes of one binary sample record.
pub const RECORD_BYTES: usize = 72;

/// A frame or body that holds no samples at all (a single bad sample is a [`Rejection`]).
#[derive(Debug, thiserror::Error)]
pub enum FrameError {
    /// A text body that is not UTF-8.
    #[error("the body is not UTF-8")]
    NotUtf8,
    /// An array that is not JSON.
    #[error("invalid JSON: {0}")]
    Json(serde_json::Error),
    /// JSON that is neither a sample object nor an array.
    #[error("expected a sample object, an array of samples, or NDJSON")]
    NotSamples,
    /// An NDJSON line that is not JSON.
    #[error("invalid JSON on NDJSON line {line}: {source}")]
    NdjsonLine {
        /// 1-based, counting non-blank lines.
        line: usize,
        /// The parser's complaint.
        source: serde_json::Error,
    },
    /// Nothing but whitespace.
    #[error("the body holds no samples")]
    Empty,
    /// A binary frame whose length is not a whole number of records.
    #[error("binary frames carry {RECORD_BYTES}-byte records; got {0} bytes")]
    RecordLength(usize),
}

/// One sample the server refused, by its position in the frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "server", derive(utoipa::ToSchema))]
pub struct Rejection {
    /// 0-based position in the frame or body.
    pub index: usize,
    /// The sample's time, when it had a finite one.
    pub t: Option<f64>,
    /// Why, in words.
    pub reason: String,
}

impl Rejection {
    /// Sample `s`, at `index` of its frame, refused for `why` (the detector's refusal, from
    /// whichever side answers the vehicle: its actor, or a cluster node's ingest).
    pub fn of(index: usize, s: &Sample, why: impl std::fmt::Display) -> Self {
        Self {
            index,
            t: s.t.is_finite().then_some(s.t),
            reason: why.to_string(),
        }
    }
}

/// The answer to a frame or a batch: how many samples were accepted, which were refused and
/// why, and the latest vehicle time processed (the resume point).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "server", derive(utoipa::ToSchema))]
pub struct Ack {
    /// Vehicle time of the latest sample processed, over the vehicle's whole life.
    pub last_t: Option<f64>,
    /// Samples accepted from this frame.
    pub accepted: usize,
    /// Samples refused from this frame, in order: the first [`MAX_REJECTIONS_LISTED`].
    pub rejected: Vec<Rejection>,
    /// Samples refused from this frame, all of them.
    #[serde(default)]
    pub rejected_count: usize,
    /// Frames this ack answers: 1, or up to the stream's `ack_every`. The counts are their
    /// sum; an ack that lists refusals ends its group, so they are its last frame's, indexed
    /// within it.
    #[serde(default = "one_frame")]
    pub frames: usize,
}

fn one_frame() -> usize {
    1
}

impl Default for Ack {
    /// The answer to one frame with nothing in it.
    fn default() -> Self {
        Self {
            last_t: None,
            accepted: 0,
            rejected: Vec::new(),
            rejected_count: 0,
            frames: 1,
        }
    }
}

impl Ack {
    /// Adds the answer to the next frame to this one (acks coalesced by `ack_every`).
    pub fn absorb(&mut self, next: Ack) {
        self.last_t = next.last_t.or(self.last_t);
        self.accepted += next.accepted;
        self.rejected_count += next.rejected_count;
        self.rejected.extend(next.rejected);
        self.rejected.truncate(MAX_REJECTIONS_LISTED);
        self.frames += next.frames;
    }
}

/// An ack lists at most this many rejections (and counts them all), so that its size is
/// bounded whatever the frame.
pub const MAX_REJECTIONS_LISTED: usize = 100;

/// What the server sends on a vehicle's stream.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum VehicleMessage {
    /// First message: `last_t` is the latest sample already processed, so a client that
    /// reconnects resumes after it (no gap, no duplicate).
    Hello {
        /// The vehicle's id.
        vehicle: String,
        /// See above.
        last_t: Option<f64>,
    },
    /// The answer to one frame.
    Ack(Ack),
}

/// What the server sends on the alarm stream.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum AlarmMessage {
    /// First message: the last committed seq when the subscription started.
    Hello {
        /// See above.
        last_seq: i64,
    },
    /// One committed event, in seq order: `{"type": "alarm", "seq", "event", "alarm"}`.
    Alarm(Box<Entry>),
    /// The subscriber fell behind: the missed events follow, replayed from the store.
    Resync {
        /// How many live events were skipped.
        missed: u64,
        /// The replay starts after this seq.
        from_seq: i64,
    },
}

/// Samples that parsed, with their positions in the frame, and those that did not.
#[derive(Debug, Default)]
pub struct Parsed {
    /// The samples that parsed, in order.
    pub samples: Vec<Sample>,
    /// The position in the frame of each of `samples`.
    pub index: Vec<usize>,
    /// Items that are not samples.
    pub rejected: Vec<Rejection>,
}

impl Parsed {
    /// One item, parsed from its own text so that a duplicate key is refused (a map would
    /// keep the last one silently).
    fn push(&mut self, i: usize, item: &str) {
        match serde_json::from_str::<Sample>(item) {
            Ok(s) => {
                self.samples.push(s);
                self.index.push(i);
            }
            Err(e) => {
                let t = serde_json::from_str::<Value>(item)
                    .ok()
                    .and_then(|v| v.get("t")?.as_f64());
                self.rejected.push(Rejection {
                    index: i,
                    t,
                    reason: format!("invalid sample: {e}"),
                });
            }
        }
    }

    /// Merges the detector's answer (indexed within `samples`) back into frame positions,
    /// keeping the first [`MAX_REJECTIONS_LISTED`] rejections and the count of all.
    pub fn finish(mut self, ack: Ack) -> Ack {
        let count = self.rejected.len() + ack.rejected_count.max(ack.rejected.len());
        for mut rej in ack.rejected {
            rej.index = self.index[rej.index];
            self.rejected.push(rej);
        }
        self.rejected.sort_by_key(|r| r.index);
        self.rejected.truncate(MAX_REJECTIONS_LISTED);
        Ack {
            rejected: self.rejected,
            rejected_count: count,
            ..ack
        }
    }
}

/// A JSON array of samples, one sample object, or NDJSON (one object per line).
pub fn parse_json(body: &[u8]) -> Result<Parsed, FrameError> {
    let text = std::str::from_utf8(body).map_err(|_| FrameError::NotUtf8)?;
    let trimmed = text.trim_start();
    let mut p = Parsed::default();
    if trimmed.starts_with('[') {
        // Fast paths: a batch as clients spell it, then any well-formed batch, parse straight
        // into samples.
        #[cfg(feature = "fast-parse")]
        let fast = fast_json::batch(body);
        #[cfg(not(feature = "fast-parse"))]
        let fast = None;
        if let Some(samples) = fast.or_else(|| serde_json::from_str::<Vec<Sample>>(text).ok()) {
            p.index = (0..samples.len()).collect();
            p.samples = samples;
            return Ok(p);
        }
        let items: Vec<&RawValue> = serde_json::from_str(text).map_err(FrameError::Json)?;
        for (i, item) in items.into_iter().enumerate() {
            p.push(i, item.get());
        }
        return Ok(p);
    }
    if let Ok(v) = serde_json::from_str::<&RawValue>(text) {
        if !v.get().starts_with('{') {
            return Err(FrameError::NotSamples);
        }
        p.push(0, v.get());
        return Ok(p);
    }
    for (i, line) in text.lines().filter(|l| !l.trim().is_empty()).enumerate() {
        let item: &RawValue =
            serde_json::from_str(line).map_err(|source| FrameError::NdjsonLine {
                line: i + 1,
                source,
            })?;
        p.push(i, item.get());
    }
    if p.samples.is_empty() && p.rejected.is_empty() {
        return Err(FrameError::Empty);
    }
    Ok(p)
}

/// Records of nine little-endian f64.
pub fn parse_binary(frame: &[u8]) -> Result<Parsed, FrameError> {
    if !frame.len().is_multiple_of(RECORD_BYTES) {
        return Err(FrameError::RecordLength(frame.len()));
    }
    // Sized once: grown push by push, a 10-sample frame cost six allocations.
    let n = frame.len() / RECORD_BYTES;
    let mut p = Parsed {
        samples: Vec::with_capacity(n),
        index: Vec::with_capacity(n),
        rejected: Vec::new(),
    };
    for (i, rec) in frame.chunks_exact(RECORD_BYTES).enumerate() {
        let f = |k: usize| {
            let mut b = [0u8; 8];
            b.copy_from_slice(&rec[8 * k..8 * k + 8]);
            f64::from_le_bytes(b)
        };
        p.samples.push(Sample {
            t: f(0),
            y: [f(1), f(2), f(3), f(4)],
            tau: [f(5), f(6), f(7), f(8)],
        });
        p.index.push(i);
    }
    Ok(p)
}

/// Encodes samples in the binary frame layout.
pub fn encode_binary(samples: &[Sample]) -> Vec<u8> {
    let mut out = Vec::with_capacity(samples.len() * RECORD_BYTES);
    encode_binary_into(samples.iter().copied(), &mut out);
    out
}

/// Appends samples to `out` in the binary frame layout (for a sender that makes its samples
/// as it encodes them).
pub fn encode_binary_into(samples: impl IntoIterator<Item = Sample>, out: &mut Vec<u8>) {
    for s in samples {
        for v in [
            s.t, s.y[0], s.y[1], s.y[2], s.y[3], s.tau[0], s.tau[1], s.tau[2], s.tau[3],
        ] {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn sample(t: f64) -> Sample {
        Sample {
            t,
            y: [1.0, -2.0, 0.5, 0.1],
            tau: [0.1, 0.2, -0.3, 0.4],
        }
    }

    /// `hello.last_t` is where a vehicle resumes: read one ulp low, the vehicle sends the last
    /// processed sample again and has it refused (time not after the previous). The same for
    /// a sample's own JSON: it must mean the f64 the vehicle printed. Simulated times, which
    /// print with 17 digits, all come back bit for bit.
    #[test]
    fn json_times_come_back_bit_for_bit() {
        let mut t = 0.0_f64;
        let mut misread = Vec::new();
        for k in 0..200_000 {
            t += 0.01 + 1e-4 * ((k % 7) as f64);
            let hello = VehicleMessage::Hello {
                vehicle: "ugv1".into(),
                last_t: Some(t),
            };
            let back: VehicleMessage =
                serde_json::from_str(&serde_json::to_string(&hello).unwrap()).unwrap();
            let VehicleMessage::Hello { last_t, .. } = back else {
                unreachable!()
            };
            let sample: Sample =
                serde_json::from_str(&serde_json::to_string(&sample(t)).unwrap()).unwrap();
            if last_t.map(f64::to_bits) != Some(t.to_bits()) || sample.t.to_bits() != t.to_bits() {
                misread.push(t);
            }
        }
        assert!(
            misread.is_empty(),
            "{} misread, first {:?}",
            misread.len(),
            &misread[..misread.len().min(3)]
        );
    }

    #[test]
    fn binary_round_trip() {
        let s = [sample(0.0), sample(0.01)];
        let p = parse_binary(&encode_binary(&s)).unwrap();
        assert_eq!(p.samples, s);
        assert!(matches!(
            parse_binary(&[0; 71]),
            Err(FrameError::RecordLength(71))
        ));
    }

    #[test]
    fn json_forms_and_per_sample_rejections() {
        let one = serde_json::to_vec(&sample(1.0)).unwrap();
        assert_eq!(parse_json(&one).unwrap().samples, [sample(1.0)]);
        let nd = b"{\"t\":0,\"y\":[0,0,0,0],\"tau\":[0,0,0,0]}\n\n{\"t\":1}\n";
        let p = parse_json(nd).unwrap();
        assert_eq!((p.samples.len(), p.rejected.len()), (1, 1));
        assert_eq!(p.rejected[0].index, 1);
        assert_eq!(p.rejected[0].t, Some(1.0));
        assert!(matches!(parse_json(b"42"), Err(FrameError::NotSamples)));
        assert!(matches!(parse_json(b"  \n"), Err(FrameError::Empty)));
        assert!(matches!(
            parse_json(&[0xff, 0xfe]),
            Err(FrameError::NotUtf8)
        ));
    }

    #[test]
    fn detector_rejections_map_back_to_frame_positions() {
        let body = json!([{"t": 0}, sample(1.0), sample(0.5)]).to_string();
        let p = parse_json(body.as_bytes()).unwrap();
        let ack = Ack {
            last_t: Some(1.0),
            accepted: 1,
            rejected: vec![Rejection {
                index: 1,
                t: Some(0.5),
                reason: "late".into(),
            }],
            rejected_count: 1,
            frames: 1,
        };
        let merged = p.finish(ack);
        let idx: Vec<usize> = merged.rejected.iter().map(|r| r.index).collect();
        assert_eq!(idx, [0, 2]);
        assert_eq!(merged.rejected_count, 2);
    }

    #[test]
    fn a_duplicate_key_refuses_the_sample() {
        let body = br#"[{"t": 0, "t": 5, "y": [0,0,0,0], "tau": [0,0,0,0]}, {"t": 1, "y": [0,0,0,0], "tau": [0,0,0,0]}]"#;
        let p = parse_json(body).unwrap();
        assert_eq!(p.samples.len(), 1);
        assert_eq!(p.samples[0].t, 1.0);
        assert_eq!(p.rejected[0].index, 0);
        assert!(
            p.rejected[0].reason.contains("duplicate field"),
            "{}",
            p.rejected[0].reason
        );
        let nd = b"{\"t\":0,\"y\":[0,0,0,0],\"y\":[1,1,1,1],\"tau\":[0,0,0,0]}\n";
        assert_eq!(parse_json(nd).unwrap().rejected.len(), 1);
    }

    #[test]
    fn an_ack_lists_the_first_rejections_and_counts_them_all() {
        let items: Vec<Value> = (0..1000).map(|_| json!({"t": "x"})).collect();
        let p = parse_json(Value::from(items).to_string().as_bytes()).unwrap();
        let ack = p.finish(Ack::default());
        assert_eq!(ack.rejected.len(), MAX_REJECTIONS_LISTED);
        assert_eq!(ack.rejected_count, 1000);
        assert_eq!(ack.rejected[99].index, 99);
    }

    #[test]
    fn coalesced_acks_sum_their_frames() {
        let frame = |t: f64, accepted, refused: usize| Ack {
            last_t: Some(t),
            accepted,
            rejected: (0..refused)
                .map(|index| Rejection {
                    index,
                    t: None,
                    reason: "bad".into(),
                })
                .collect(),
            rejected_count: refused,
            frames: 1,
        };
        let mut ack = frame(1.0, 10, 0);
        ack.absorb(frame(2.0, 10, 0));
        ack.absorb(frame(3.0, 8, 2));
        assert_eq!((ack.frames, ack.accepted, ack.rejected_count), (3, 28, 2));
        assert_eq!(ack.last_t, Some(3.0));
        assert_eq!(ack.rejected.len(), 2);
        // A frame with nothing accepted keeps the resume point.
        ack.absorb(Ack {
            last_t: None,
            ..Ack::default()
        });
        assert_eq!((ack.frames, ack.last_t), (4, Some(3.0)));
        // An ack from before `frames` existed answers one frame.
        let old: Ack =
            serde_json::from_value(json!({"last_t": 1.0, "accepted": 1, "rejected": []})).unwrap();
        assert_eq!(old.frames, 1);
    }

    #[test]
    fn messages_are_tagged_by_type() {
        let m = VehicleMessage::Ack(Ack::default());
        assert_eq!(serde_json::to_value(&m).unwrap()["type"], "ack");
        let h: AlarmMessage =
            serde_json::from_value(json!({"type": "hello", "last_seq": 7})).unwrap();
        assert_eq!(h, AlarmMessage::Hello { last_seq: 7 });
    }
}
