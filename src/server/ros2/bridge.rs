//! The bridge: one task that keeps one watch ([`super::binding`]) running for every vehicle
//! registered with `ros2` whose actor is on this node. It follows the fleet: a registration
//! binds at once, a new `ros2` rebinds, a deletion unbinds, and in a cluster a vehicle's watch
//! moves with its actor (so each robot's topics are consumed by one node at a time). It hands
//! each watch the committed alarm events of its vehicle.

use super::super::dispatch::Dispatch;
use super::super::metrics::{Metrics, TOPIC_OUTCOMES, TopicLabel};
use super::super::registry::VehicleHandle;
use super::super::store::Store;
use super::binding::{self, Shared};
use crate::alarm::Entry;
use crate::wire::Ros2Binding;
use std::collections::HashMap;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::{broadcast, mpsc};
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

/// How often the fleet is looked over even when nothing said it changed.
const EVERY: Duration = Duration::from_secs(1);
/// Alarm events queued for one watch, at most (it re-reads the store every few seconds).
const ALARM_QUEUE: usize = 64;

/// A watch that runs.
struct Running {
    handle: Arc<VehicleHandle>,
    binding: Ros2Binding,
    alarms: mpsc::Sender<Arc<Entry>>,
    stop: CancellationToken,
}

/// The ROS 2 side of a server.
pub struct Bridge {
    shared: Arc<Shared>,
    tasks: TaskTracker,
    cancel: CancellationToken,
}

impl Bridge {
    /// A bridge on `session` for the vehicles of `dispatch`.
    pub fn new(
        session: zenoh::Session,
        dispatch: Arc<Dispatch>,
        store: Store,
        metrics: Arc<Metrics>,
        tasks: TaskTracker,
        cancel: CancellationToken,
    ) -> Self {
        let shared = Arc::new(Shared {
            session,
            dispatch,
            store,
            metrics,
        });
        Self {
            shared,
            tasks,
            cancel,
        }
    }

    /// Runs until the server shuts down; then stops every watch and closes the session.
    pub async fn run(self, mut hub: broadcast::Receiver<Arc<Entry>>) {
        let fleet = self.shared.dispatch.fleet().clone();
        let mut changes = fleet.changes();
        let mut running: HashMap<String, Running> = HashMap::new();
        let mut tick = tokio::time::interval(EVERY);
        loop {
            self.reconcile(&mut running);
            tokio::select! {
                _ = self.cancel.cancelled() => break,
                changed = changes.changed() => if changed.is_err() { break },
                _ = tick.tick() => {}
                entry = hub.recv() => match entry {
                    Ok(e) => {
                        if let Some(r) = running.get(&e.alarm.vehicle) {
                            // A full queue loses nothing for good: the watch re-reads the store.
                            let _ = r.alarms.try_send(e);
                        }
                    }
                    Err(broadcast::error::RecvError::Lagged(_)) => {}
                    Err(broadcast::error::RecvError::Closed) => break,
                },
            }
        }
        for (_, r) in running.drain() {
            r.stop.cancel();
        }
        if let Err(e) = self.shared.session.close().await {
            tracing::debug!("closing the Zenoh session: {e}");
        }
    }

    /// Starts, restarts and stops watches so that exactly the bound vehicles whose actors are
    /// here have one, each with its current handle and binding.
    fn reconcile(&self, running: &mut HashMap<String, Running>) {
        let fleet = self.shared.dispatch.fleet();
        let mut wanted: HashMap<String, (Arc<VehicleHandle>, Ros2Binding)> = HashMap::new();
        for h in fleet.filtered(|_| true) {
            if !h.is_local() {
                continue;
            }
            if let Some(b) = h.with_status(|s| s.config.ros2.clone()) {
                wanted.insert(h.id.clone(), (h, b));
            }
        }
        running.retain(|id, r| {
            let keep = wanted
                .get(id)
                .is_some_and(|(h, b)| Arc::ptr_eq(h, &r.handle) && *b == r.binding);
            if !keep {
                r.stop.cancel();
                if !wanted.contains_key(id) {
                    self.unbind(id, &r.handle);
                }
            }
            keep
        });
        for (id, (handle, binding)) in wanted {
            if running.contains_key(&id) {
                continue;
            }
            tracing::info!(
                "vehicle {id}: watching {} and {} (domain {})",
                binding.odom(),
                binding.joint(),
                binding.domain
            );
            let (alarms, rx) = mpsc::channel(ALARM_QUEUE);
            let stop = self.cancel.child_token();
            let task = binding::run(
                self.shared.clone(),
                handle.clone(),
                binding.clone(),
                rx,
                stop.clone(),
            );
            self.tasks.spawn(task);
            running.insert(
                id,
                Running {
                    handle,
                    binding,
                    alarms,
                    stop,
                },
            );
        }
    }

    /// A vehicle no longer bound here: its counts leave its status (when it is still here
    /// and unbound) and its series leave `/metrics`.
    fn unbind(&self, id: &str, old: &VehicleHandle) {
        let fleet = self.shared.dispatch.fleet();
        match fleet.get(id) {
            Some(h) if h.with_status(|s| s.config.ros2.is_none()) => h.set_topic_counts(None),
            Some(_) => {}
            None => old.set_topic_counts(None),
        }
        if fleet
            .get(id)
            .is_none_or(|h| h.with_status(|s| s.config.ros2.is_none()))
        {
            for outcome in TOPIC_OUTCOMES {
                let label = TopicLabel {
                    vehicle: id.to_string(),
                    outcome,
                };
                self.shared.metrics.topic_messages.remove(&label);
            }
        }
    }
}
