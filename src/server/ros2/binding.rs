//! One bound vehicle's watch: subscribers to its Odometry and JointState in both key layouts,
//! the pairing of the two into samples (submitted as any source's), what arrived counted, and
//! its verdict published at 1 Hz and at once when a level or an alarm changes.
//!
//! Bad input is counted, never fatal: a payload that does not decode, is of the wrong type or
//! lacks a joint is counted and logged (at most once a minute a vehicle), and the watch goes
//! on. Messages are queued from Zenoh's threads without waiting; past [`QUEUE`] they are
//! dropped and counted, so that a flood costs bounded memory and never stalls Zenoh.

use super::super::dispatch::{Dispatch, Frame, FrameFailure};
use super::super::metrics::{Metrics, TOPIC_OUTCOMES, TopicLabel};
use super::super::registry::VehicleHandle;
use super::super::store::{AlarmQuery, Store};
use super::super::vehicle::TopicCounts;
use super::diagnostics::Verdict;
use crate::alarm::StatusFilter;
use crate::alarm::{Alarm, Entry};
use crate::dynamics::Sample;
use crate::ros2::keys::{self, Layout};
use crate::ros2::messages::{
    DIAGNOSTIC_ARRAY, JOINT_STATE, Level, ODOMETRY, decode_joint_state, decode_odometry, seconds,
};
use crate::ros2::pairing::{Decided, Offered, Pairing, Window};
use crate::wire::Ros2Binding;
use prometheus_client::metrics::counter::Counter;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering::Relaxed};
use std::time::{Duration, Instant, SystemTime};
use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;

/// Messages queued from Zenoh a vehicle, at most.
const QUEUE: usize = 1024;
/// A payload larger than this is refused unread: an Odometry is 700 bytes, a JointState of
/// a few wheels a few hundred.
pub const MAX_PAYLOAD: usize = 64 * 1024;
/// How often the verdict is published when nothing changes.
const EVERY: Duration = Duration::from_secs(1);
/// Odometry waiting for their JointState are decided after this long without a message.
const IDLE: Duration = Duration::from_millis(500);
/// The least time between two log lines of one vehicle's bad input.
const LOG_EVERY: Duration = Duration::from_secs(60);
/// Active alarms are read again from the store this often, in case an event was missed.
const RESYNC_EVERY: u32 = 10;

/// What every binding shares.
pub(super) struct Shared {
    pub session: zenoh::Session,
    pub dispatch: Arc<Dispatch>,
    pub store: Store,
    pub metrics: Arc<Metrics>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Topic {
    Odom,
    Joint,
}

/// A message as Zenoh delivered it.
struct Incoming {
    layout: Layout,
    topic: Topic,
    key: String,
    /// `None`: larger than [`MAX_PAYLOAD`], not copied.
    payload: Option<Vec<u8>>,
}

/// Indices of [`TOPIC_OUTCOMES`].
#[derive(Clone, Copy)]
enum Outcome {
    Received = 0,
    Paired = 1,
    Unpaired = 2,
    Dropped = 3,
    DecodeError = 4,
}

/// One vehicle's watch.
struct Watch {
    shared: Arc<Shared>,
    handle: Arc<VehicleHandle>,
    binding: Ros2Binding,
    pairing: Pairing,
    counts: TopicCounts,
    counters: [Counter; 5],
    /// Layouts its data has arrived in.
    seen: Vec<Layout>,
    active: Vec<Alarm>,
    published: Option<([Level; 5], Vec<i64>)>,
    publishers: Vec<(Layout, zenoh::pubsub::Publisher<'static>)>,
    /// rmw_zenoh's attachment: a sequence number and a publisher id.
    sequence: i64,
    gid: [u8; 16],
    logged: Option<Instant>,
    last_message: Instant,
    decided: Vec<Decided>,
}

/// Watches `handle`'s topics until `stop`, or until the vehicle is gone. `alarms` brings
/// the committed events of this vehicle.
pub(super) async fn run(
    shared: Arc<Shared>,
    handle: Arc<VehicleHandle>,
    binding: Ros2Binding,
    mut alarms: mpsc::Receiver<Arc<Entry>>,
    stop: CancellationToken,
) {
    let (tx, mut rx) = mpsc::channel(QUEUE);
    let overflow = Arc::new(AtomicU64::new(0));
    let mut w = Watch::new(shared, handle, binding);
    let Some(_subscribers) = w.subscribe(&tx, &overflow).await else {
        return;
    };
    w.resync().await;
    let mut tick = tokio::time::interval(EVERY);
    let mut ticks = 0u32;
    loop {
        tokio::select! {
            _ = stop.cancelled() => break,
            Some(m) = rx.recv() => {
                w.take(m);
                // What else has arrived, as one batch.
                for _ in 0..256 {
                    let Ok(m) = rx.try_recv() else { break };
                    w.take(m);
                }
                w.pairing.decide(&mut w.decided);
                if !w.submit().await {
                    break;
                }
                w.handle.set_topic_counts(Some(w.counts.clone()));
                w.publish_if_changed().await;
            }
            Some(e) = alarms.recv() => {
                w.apply(&e.alarm);
                w.publish_if_changed().await;
            }
            _ = tick.tick() => {
                ticks = ticks.wrapping_add(1);
                if ticks.is_multiple_of(RESYNC_EVERY) {
                    w.resync().await;
                }
                w.count(Outcome::Dropped, overflow.swap(0, Relaxed));
                if w.last_message.elapsed() >= IDLE && w.pairing.waiting() > 0 {
                    w.pairing.flush(&mut w.decided);
                    if !w.submit().await {
                        break;
                    }
                }
                w.publish().await;
            }
        }
    }
}

impl Watch {
    fn new(shared: Arc<Shared>, handle: Arc<VehicleHandle>, binding: Ros2Binding) -> Self {
        let counters = TOPIC_OUTCOMES.map(|outcome| {
            let label = TopicLabel {
                vehicle: handle.id.clone(),
                outcome,
            };
            shared.metrics.topic_messages.get_or_create(&label).clone()
        });
        let mut gid = [0u8; 16];
        let _ = getrandom::fill(&mut gid);
        Self {
            shared,
            handle,
            binding,
            pairing: Pairing::new(Window::Learned),
            counts: TopicCounts::default(),
            counters,
            seen: Vec::new(),
            active: Vec::new(),
            published: None,
            publishers: Vec::new(),
            sequence: 0,
            gid,
            logged: None,
            last_message: Instant::now(),
            decided: Vec::new(),
        }
    }

    /// Declares the four subscribers (two topics, two layouts); `None` when the session
    /// refuses (it is closing).
    async fn subscribe(
        &self,
        tx: &mpsc::Sender<Incoming>,
        overflow: &Arc<AtomicU64>,
    ) -> Option<Vec<zenoh::pubsub::Subscriber<()>>> {
        let b = &self.binding;
        let mut subscribers = Vec::with_capacity(4);
        for layout in Layout::ALL {
            for (topic, name) in [(Topic::Odom, b.odom()), (Topic::Joint, b.joint())] {
                let key = keys::subscription(layout, b.domain, &name);
                let (tx, overflow) = (tx.clone(), overflow.clone());
                let declared = self
                    .shared
                    .session
                    .declare_subscriber(&key)
                    .callback(move |sample| {
                        let bytes = sample.payload();
                        let payload =
                            (bytes.len() <= MAX_PAYLOAD).then(|| bytes.to_bytes().into_owned());
                        let m = Incoming {
                            layout,
                            topic,
                            key: sample.key_expr().as_str().to_string(),
                            payload,
                        };
                        if tx.try_send(m).is_err() {
                            overflow.fetch_add(1, Relaxed);
                        }
                    })
                    .await;
                match declared {
                    Ok(s) => subscribers.push(s),
                    Err(e) => {
                        tracing::error!("vehicle {}: subscribing to {key}: {e}", self.handle.id);
                        return None;
                    }
                }
            }
        }
        Some(subscribers)
    }

    fn count(&mut self, outcome: Outcome, n: u64) {
        if n == 0 {
            return;
        }
        let c = &mut self.counts;
        let field = match outcome {
            Outcome::Received => &mut c.received,
            Outcome::Paired => &mut c.paired,
            Outcome::Unpaired => &mut c.unpaired,
            Outcome::Dropped => &mut c.dropped,
            Outcome::DecodeError => &mut c.decode_errors,
        };
        *field += n;
        self.counters[outcome as usize].inc_by(n);
    }

    /// A message refused: counted, kept as the latest error, logged at most once a minute.
    fn refuse(&mut self, why: String) {
        self.count(Outcome::DecodeError, 1);
        if self.logged.is_none_or(|t| t.elapsed() >= LOG_EVERY) {
            tracing::warn!("vehicle {}: {why}", self.handle.id);
            self.logged = Some(Instant::now());
        }
        self.counts.last_error = Some(why);
    }

    fn take(&mut self, m: Incoming) {
        self.count(Outcome::Received, 1);
        self.last_message = Instant::now();
        let ty = match m.topic {
            Topic::Odom => &ODOMETRY,
            Topic::Joint => &JOINT_STATE,
        };
        if m.layout == Layout::RmwZenoh
            && let Err(why) = keys::is_of_type(&m.key, ty)
        {
            return self.refuse(format!("{}: {why}", m.key));
        }
        let Some(payload) = m.payload else {
            return self.refuse(format!("{}: a payload over {MAX_PAYLOAD} bytes", m.key));
        };
        if !self.seen.contains(&m.layout) {
            self.seen.push(m.layout);
            self.counts.layout = Some(m.layout.as_str().to_string());
        }
        let offered = match m.topic {
            Topic::Odom => decode_odometry(&payload).map(|p| self.pairing.offer_pose(p)),
            Topic::Joint => decode_joint_state(&payload, &self.binding.joints)
                .map(|t| self.pairing.offer_torques(t)),
        };
        match offered {
            Ok(Offered::Held) => {}
            Ok(Offered::Duplicate | Offered::Late) => self.count(Outcome::Dropped, 1),
            Err(e) => self.refuse(format!("{}: {e}", m.key)),
        }
    }

    /// Submits the decided samples; false when the vehicle is gone (or the server going).
    async fn submit(&mut self) -> bool {
        let mut samples = Vec::with_capacity(self.decided.len());
        let mut unpaired = 0;
        for d in self.decided.drain(..) {
            match d {
                Decided::Paired { stamp, y, tau } => samples.push(Sample {
                    t: seconds(stamp),
                    y,
                    tau,
                }),
                Decided::Unpaired { .. } => unpaired += 1,
            }
        }
        self.count(Outcome::Unpaired, unpaired);
        self.count(Outcome::Paired, samples.len() as u64);
        if samples.is_empty() {
            return true;
        }
        let dispatch = self.shared.dispatch.clone();
        match dispatch
            .submit(&self.handle, Frame::Samples(&samples))
            .await
        {
            Ok(_) => true,
            Err(FrameFailure::Unavailable(why)) => {
                self.count(Outcome::Dropped, samples.len() as u64);
                self.refuse(format!("samples not taken: {why}"));
                true
            }
            Err(e) => {
                tracing::info!("vehicle {}: its watch ends: {e}", self.handle.id);
                false
            }
        }
    }

    fn apply(&mut self, alarm: &Alarm) {
        self.active.retain(|a| a.id != alarm.id);
        if alarm.status.is_active() {
            self.active.push(alarm.clone());
        }
    }

    async fn resync(&mut self) {
        let q = AlarmQuery {
            vehicle: Some(self.handle.id.clone()),
            status: Some(StatusFilter::Active),
            limit: 64,
            ..AlarmQuery::default()
        };
        match self.shared.store.alarms(&q).await {
            Ok(active) => self.active = active,
            Err(e) => tracing::warn!("vehicle {}: reading its alarms: {e}", self.handle.id),
        }
    }

    /// The levels and alarm ids now, and the array they make.
    fn verdict(&self) -> ([Level; 5], Vec<i64>, Vec<u8>) {
        let now = SystemTime::now()
            .duration_since(SystemTime::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as i64);
        let ids = self.active.iter().map(|a| a.id).collect();
        self.handle.with_status(|status| {
            let v = Verdict {
                vehicle: &self.handle.id,
                binding: &self.binding,
                status,
                active: &self.active,
            };
            (v.levels(), ids, v.array(now).encode())
        })
    }

    async fn publish_if_changed(&mut self) {
        let levels = self.handle.with_status(|status| {
            Verdict {
                vehicle: &self.handle.id,
                binding: &self.binding,
                status,
                active: &self.active,
            }
            .levels()
        });
        let ids: Vec<i64> = self.active.iter().map(|a| a.id).collect();
        if self.published.as_ref() != Some(&(levels, ids)) {
            self.publish().await;
        }
    }

    /// Publishes the verdict in the layouts its data arrives in (both, before any has), and
    /// shows the counts in the vehicle's status.
    async fn publish(&mut self) {
        self.handle.set_topic_counts(Some(self.counts.clone()));
        let (levels, ids, bytes) = self.verdict();
        self.published = Some((levels, ids));
        let layouts = if self.seen.is_empty() {
            Layout::ALL.to_vec()
        } else {
            self.seen.clone()
        };
        self.sequence += 1;
        let attachment = keys::attachment(self.sequence, &self.gid);
        for layout in layouts {
            let Some(publisher) = self.publisher(layout).await else {
                continue;
            };
            let mut put = publisher.put(bytes.clone());
            if layout == Layout::RmwZenoh {
                put = put.attachment(attachment.clone());
            }
            if let Err(e) = put.await {
                tracing::debug!("vehicle {}: publishing diagnostics: {e}", self.handle.id);
            }
        }
    }

    async fn publisher(&mut self, layout: Layout) -> Option<&zenoh::pubsub::Publisher<'static>> {
        if let Some(i) = self.publishers.iter().position(|(l, _)| *l == layout) {
            return Some(&self.publishers[i].1);
        }
        let b = &self.binding;
        let key = keys::publication(layout, b.domain, &b.diagnostics(), &DIAGNOSTIC_ARRAY);
        match self.shared.session.declare_publisher(key).await {
            Ok(p) => {
                self.publishers.push((layout, p));
                self.publishers.last().map(|(_, p)| p)
            }
            Err(e) => {
                tracing::warn!("vehicle {}: declaring its diagnostics: {e}", self.handle.id);
                None
            }
        }
    }
}
