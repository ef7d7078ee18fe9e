//! A node's ingest in a cluster: a vehicle's frames go to its subject of the samples stream,
//! and the vehicle's ack is the stream's (the samples are durable when the vehicle hears of
//! them).
//!
//! Each node keeps a cursor per vehicle: the last sequence on the vehicle's subject and the
//! last sample taken. It answers each sample as the owner's detector will ([`admit`]), and
//! publishes only what is taken, expecting the subject's last sequence to be its cursor's: a
//! frame another node appended in between (the vehicle reconnected there) makes the publish
//! fail, and the cursor is read again from the stream. So the subject holds each vehicle's
//! samples once and in order, whichever nodes it streams through, and `hello.last_t` read
//! from the stream is exact on every node.

use super::names::partition_of;
use super::{Cluster, GENERATION_HEADER};
use crate::detector::{DetectorConfig, admit};
use crate::dynamics::Sample;
use crate::server::registry::VehicleHandle;
use crate::server::vehicle::{ConfigProblem, Refused};
use crate::wire::{self, Ack, RECORD_BYTES, Rejection};
use async_nats::jetstream::context::PublishErrorKind;
use async_nats::jetstream::stream::LastRawMessageErrorKind;
use std::sync::Arc;

/// Samples in one stream message at most: well under NATS's default 1 MiB payload.
const MESSAGE_SAMPLES: usize = 4096;
/// Publishes tried for one frame before the vehicle is told to reconnect.
const ATTEMPTS: usize = 4;

/// Why a frame was not published.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PublishError {
    /// The vehicle takes no samples.
    #[error(transparent)]
    Refused(#[from] Refused),
    /// The stream did not take the frame: nothing of it was acknowledged.
    #[error("the cluster's stream is unavailable: {0}")]
    Nats(String),
}

/// Where the ingest stands on a vehicle's subject.
#[derive(Debug, Clone)]
pub(super) struct Cursor {
    /// The registration the samples are taken for.
    generation: u64,
    /// The last sequence on the subject (0: none).
    seq: u64,
    /// Time and position of the last sample taken under this registration.
    last: Option<(f64, [f64; 2])>,
    /// The records of the subject's last message, as read from the stream before a publish
    /// (none after a resume point is read, none once this node appends): what a vehicle may
    /// send again without knowing it is held. One message at most, 295 kB at most.
    held: Vec<u8>,
    /// What the owner's detector checks samples against.
    config: Box<DetectorConfig>,
}

/// The time and position of the last record of a frame.
fn last_record(payload: &[u8]) -> Option<(f64, [f64; 2])> {
    let start = payload.len().checked_sub(RECORD_BYTES)?;
    let f = |i: usize| {
        let at = start + 8 * i;
        f64::from_le_bytes(payload[at..at + 8].try_into().unwrap_or_default())
    };
    Some((f(0), [f(1), f(2)]))
}

impl Cluster {
    fn cursor_cell(&self, id: &str) -> Arc<tokio::sync::Mutex<Option<Cursor>>> {
        let mut cursors = self.cursors.lock().unwrap_or_else(|e| e.into_inner());
        cursors.entry(id.to_string()).or_default().clone()
    }

    /// Drops a vehicle's cursor (it was deleted).
    pub(super) fn forget_cursor(&self, id: &str) {
        let mut cursors = self.cursors.lock().unwrap_or_else(|e| e.into_inner());
        cursors.remove(id);
    }

    /// Reads the vehicle's cursor from the stream: its subject's last message.
    async fn load_cursor(&self, v: &VehicleHandle) -> Result<Cursor, PublishError> {
        let config = v.with_status(|s| s.config.detector());
        let config = match config {
            Ok(d) => Box::new(*d.config()),
            Err(e) => {
                return Err(PublishError::Refused(Refused::OutOfService {
                    id: v.id.clone(),
                    reason: ConfigProblem::Invalid(e),
                }));
            }
        };
        let subject = self.subject(&v.id);
        let (seq, last, held) = match self.samples.get_last_raw_message_by_subject(&subject).await {
            Ok(m) => {
                let generation = m
                    .headers
                    .get(GENERATION_HEADER)
                    .and_then(|g| g.as_str().parse::<u64>().ok());
                // Samples of an earlier registration say nothing of this one's clock.
                if generation == Some(v.generation) {
                    (m.sequence, last_record(&m.payload), m.payload.to_vec())
                } else {
                    (m.sequence, None, Vec::new())
                }
            }
            Err(e) if e.kind() == LastRawMessageErrorKind::NoMessageFound => (0, None, Vec::new()),
            Err(e) => return Err(PublishError::Nats(e.to_string())),
        };
        Ok(Cursor {
            generation: v.generation,
            seq,
            last,
            held,
            config,
        })
    }

    fn subject(&self, id: &str) -> String {
        self.names
            .samples_subject(partition_of(id, self.config.partitions), id)
    }

    /// The time of the vehicle's last sample in the stream: where a reconnecting vehicle
    /// resumes (`hello.last_t`), whichever node it streamed through before.
    pub async fn resume_point(&self, v: &VehicleHandle) -> Result<Option<f64>, PublishError> {
        let cell = self.cursor_cell(&v.id);
        let mut cursor = cell.lock().await;
        // Read afresh: another node may have taken samples since this one last did.
        let mut fresh = self.load_cursor(v).await?;
        // The vehicle resumes after this message: it will not send it again, and the cursor
        // of a vehicle that streams elsewhere would hold it for nothing.
        fresh.held = Vec::new();
        let last = fresh.last.map(|(t, _)| t);
        *cursor = Some(fresh);
        Ok(last)
    }

    /// Answers a frame's samples as the owner's detector will, and publishes those it takes;
    /// the ack is sent only once the stream holds them.
    pub async fn publish(
        &self,
        v: &VehicleHandle,
        samples: &[Sample],
    ) -> Result<Ack, PublishError> {
        let cell = self.cursor_cell(&v.id);
        let mut held = cell.lock().await;
        for _ in 0..ATTEMPTS {
            let mut cursor = match held.take() {
                Some(c) if c.generation == v.generation => c,
                _ => self.load_cursor(v).await?,
            };
            let (ack, taken) = answer(&cursor, samples);
            let mut conflict = false;
            let mut failure = None;
            for chunk in taken.chunks(MESSAGE_SAMPLES) {
                match self.append(v, &cursor, chunk).await {
                    Ok(seq) => {
                        cursor.seq = seq;
                        let s = chunk[chunk.len() - 1];
                        cursor.last = Some((s.t, [s.y[0], s.y[1]]));
                        cursor.held.clear();
                    }
                    Err(Appended::Conflict) => {
                        conflict = true;
                        break;
                    }
                    Err(Appended::Failed(e)) => {
                        failure = Some(e);
                        break;
                    }
                }
            }
            if let Some(e) = failure {
                // What was appended before the failure is in the stream: the next frame
                // reads the cursor again and the vehicle resumes after it.
                return Err(e);
            }
            if conflict {
                self.metrics.publish_conflicts.inc();
                continue;
            }
            let mut ack = ack;
            ack.last_t = cursor.last.map(|(t, _)| t);
            ack.rejected_count = ack.rejected.len();
            *held = Some(cursor);
            return Ok(ack);
        }
        Err(PublishError::Nats(
            "the vehicle's subject kept changing under this node: another stream of it is live"
                .into(),
        ))
    }

    async fn append(
        &self,
        v: &VehicleHandle,
        cursor: &Cursor,
        samples: &[Sample],
    ) -> Result<u64, Appended> {
        let mut body = Vec::with_capacity(samples.len() * RECORD_BYTES);
        wire::encode_binary_into(samples.iter().copied(), &mut body);
        let mut headers = async_nats::HeaderMap::new();
        headers.insert(
            async_nats::header::NATS_EXPECTED_LAST_SUBJECT_SEQUENCE,
            cursor.seq.to_string().as_str(),
        );
        headers.insert(GENERATION_HEADER, v.generation.to_string().as_str());
        let failed =
            |e: &dyn std::fmt::Display| Appended::Failed(PublishError::Nats(e.to_string()));
        let ack = self
            .js
            .publish_with_headers(self.subject(&v.id), headers, body.into())
            .await
            .map_err(|e| failed(&e))?
            .await;
        match ack {
            Ok(a) => {
                self.metrics.frames_published.inc();
                Ok(a.sequence)
            }
            Err(e) if e.kind() == PublishErrorKind::WrongLastSequence => Err(Appended::Conflict),
            Err(e) => Err(failed(&e)),
        }
    }
}

enum Appended {
    /// Another node appended to the subject first.
    Conflict,
    Failed(PublishError),
}

/// What the owner's detector will make of `samples` after the cursor: the ack, and the
/// samples it takes.
///
/// A frame that begins with records the subject's last message holds, bit for bit, is a
/// vehicle sending again what it was never acked for: a publish given up on (NATS was away)
/// can land after the vehicle has reconnected and read where to resume. Those samples are
/// held once already; they count as accepted and are not taken again.
fn answer(cursor: &Cursor, samples: &[Sample]) -> (Ack, Vec<Sample>) {
    let mut ack = Ack::default();
    let mut taken = Vec::with_capacity(samples.len());
    let mut last = cursor.last;
    let repeated = already_held(&cursor.held, samples);
    ack.accepted = repeated;
    for (index, s) in samples.iter().enumerate().skip(repeated) {
        match admit(&cursor.config, last, s) {
            Ok(_) => {
                ack.accepted += 1;
                last = Some((s.t, [s.y[0], s.y[1]]));
                taken.push(*s);
            }
            Err(e) => ack.rejected.push(Rejection::of(index, s, e)),
        }
    }
    (ack, taken)
}

/// How many of the first `samples` repeat consecutive records of `held`.
fn already_held(held: &[u8], samples: &[Sample]) -> usize {
    if held.is_empty() || samples.is_empty() {
        return 0;
    }
    // The frame encoded once, as the stream holds it: one allocation, on this rare path only.
    let mut ours = Vec::with_capacity(samples.len() * RECORD_BYTES);
    wire::encode_binary_into(samples.iter().copied(), &mut ours);
    let first = &ours[..RECORD_BYTES];
    let mut records = held.chunks_exact(RECORD_BYTES);
    if records.by_ref().all(|r| r != first) {
        return 0;
    }
    1 + ours
        .chunks_exact(RECORD_BYTES)
        .skip(1)
        .zip(records)
        .take_while(|(a, b)| a == b)
        .count()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::trajectory::Trajectory;
    use crate::sim::{SimConfig, Simulator};
    use crate::wire::VehicleConfig;

    /// The ingest acks for the detector of another node: every sample it takes, the detector
    /// takes, and every one it refuses, the detector refuses, for the same reason.
    #[test]
    fn the_ingest_answers_as_the_owners_detector_will() {
        let sim = SimConfig::new(Trajectory::turning_circle(2.0, 1.0));
        let mut samples: Vec<Sample> = Simulator::new(sim).take(600).map(|r| r.sample).collect();
        samples[10].t = f64::NAN;
        samples[20].t = samples[19].t;
        samples[30].y[0] += 100.0;
        for s in &mut samples[200..] {
            s.t += 5.0;
        }
        for s in &mut samples[400..] {
            s.t -= 1000.0;
        }
        samples[450].tau[1] = f64::INFINITY;
        let mut detector = VehicleConfig::default().detector().unwrap();
        let cursor = Cursor {
            generation: 0,
            seq: 0,
            last: None,
            held: Vec::new(),
            config: Box::new(*detector.config()),
        };
        // In two frames, the second after the cursor the first left.
        let (first, taken) = answer(&cursor, &samples[..300]);
        let mut after = cursor;
        after.last = taken.last().map(|s| (s.t, [s.y[0], s.y[1]]));
        let (second, rest) = answer(&after, &samples[300..]);
        let mut expected = Vec::new();
        let mut reasons = Vec::new();
        for (i, s) in samples.iter().enumerate() {
            match detector.push(s) {
                Ok(_) => expected.push(*s),
                Err(e) => reasons.push((i, e.to_string())),
            }
        }
        let ours: Vec<Sample> = taken.into_iter().chain(rest).collect();
        assert_eq!(ours.len(), expected.len());
        assert!(
            ours.iter()
                .zip(&expected)
                .all(|(a, b)| a.t.to_bits() == b.t.to_bits())
        );
        let refused: Vec<(usize, String)> = first
            .rejected
            .iter()
            .map(|r| (r.index, r.reason.clone()))
            .chain(
                second
                    .rejected
                    .iter()
                    .map(|r| (r.index + 300, r.reason.clone())),
            )
            .collect();
        assert_eq!(refused, reasons);
        assert_eq!(refused.len(), 4, "{refused:?}");
        assert_eq!(first.accepted + second.accepted, 596);
    }

    /// A publish given up on landed after the vehicle read where to resume: the vehicle sends
    /// those samples again. They are accepted and not taken twice; what follows them is
    /// taken; a sample at a held time that differs from the one held is still refused.
    #[test]
    fn samples_the_subject_already_holds_are_accepted_once() {
        let sim = SimConfig::new(Trajectory::turning_circle(2.0, 1.0));
        let samples: Vec<Sample> = Simulator::new(sim).take(40).map(|r| r.sample).collect();
        let config = Box::new(*VehicleConfig::default().detector().unwrap().config());
        let mut held = Vec::new();
        wire::encode_binary_into(samples[10..20].iter().copied(), &mut held);
        let cursor = Cursor {
            generation: 0,
            seq: 2,
            last: last_record(&held),
            held,
            config,
        };
        // The vehicle resumed after sample 9 and sends 10..30.
        let (ack, taken) = answer(&cursor, &samples[10..30]);
        assert_eq!((ack.accepted, ack.rejected.len()), (20, 0));
        assert_eq!(taken.len(), 10);
        assert_eq!(taken[0].t.to_bits(), samples[20].t.to_bits());
        // Part of the held message, then on.
        let (ack, taken) = answer(&cursor, &samples[15..25]);
        assert_eq!((ack.accepted, taken.len()), (10, 5));
        // Not the same sample: refused as a time that does not move on.
        let mut changed = samples[10..30].to_vec();
        changed[0].tau[2] += 0.5;
        let (ack, taken) = answer(&cursor, &changed);
        assert_eq!(ack.accepted, 10);
        assert_eq!(taken.len(), 10);
        assert_eq!(
            ack.rejected.iter().map(|r| r.index).collect::<Vec<_>>(),
            (0..10).collect::<Vec<_>>()
        );
        // Nothing held: every repeat refused.
        let bare = Cursor {
            held: Vec::new(),
            ..cursor
        };
        let (ack, _) = answer(&bare, &samples[10..30]);
        assert_eq!((ack.accepted, ack.rejected.len()), (10, 10));
    }

    #[test]
    fn the_last_record_of_a_frame_is_its_resume_point() {
        let at = |t, x, y| Sample {
            t,
            y: [x, y, 0.1, 0.0],
            tau: [0.0; 4],
        };
        let mut body = Vec::new();
        wire::encode_binary_into([at(12.4, 0.0, 0.0), at(12.5, 3.0, -4.0)], &mut body);
        assert_eq!(last_record(&body), Some((12.5, [3.0, -4.0])));
        assert_eq!(last_record(&[]), None);
    }
}
