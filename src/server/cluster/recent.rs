//! A vehicle's flight recorder lives with its actor, on its owner: any node answers
//! `GET /vehicles/{id}/recent` by asking the owner over NATS (request and reply).

use super::{Cluster, NodeContext};
use crate::server::recorder::TracePoint;
use crate::server::registry::VehicleHandle;
use crate::server::vehicle::Refused;
use futures_util::StreamExt;
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use std::time::Duration;

/// How long a node waits for the owner's answer.
const ASK_TIMEOUT: Duration = Duration::from_secs(2);

#[derive(Serialize, Deserialize)]
struct Ask {
    id: String,
    /// `None`: every point (JSON has no −∞).
    since: Option<f64>,
}

impl Cluster {
    fn recent_subject(&self, node: &str) -> String {
        format!("{}.recent.{node}", self.names.cluster)
    }

    /// Answers other nodes' questions about this node's vehicles.
    pub(super) async fn answer_recent(
        self: Arc<Self>,
        ctx: NodeContext,
        mut sub: async_nats::Subscriber,
    ) {
        loop {
            let msg = tokio::select! {
                _ = ctx.cancel.cancelled() => break,
                m = sub.next() => match m { Some(m) => m, None => break },
            };
            let Some(reply) = msg.reply else { continue };
            let points = match serde_json::from_slice::<Ask>(&msg.payload) {
                Ok(ask) => match ctx.fleet.get(&ask.id) {
                    Some(h) if h.is_local() => {
                        h.recent(ask.since.unwrap_or(f64::NEG_INFINITY)).await.ok()
                    }
                    _ => None,
                },
                Err(_) => None,
            };
            // `null`: not processed here (any more).
            let body = serde_json::to_vec(&points).unwrap_or_default();
            let _ = self.client.publish(reply, body.into()).await;
        }
    }

    pub(super) async fn subscribe_recent(&self) -> Result<async_nats::Subscriber, String> {
        self.client
            .subscribe(self.recent_subject(&self.config.node_id))
            .await
            .map_err(|e| e.to_string())
    }

    /// The flight recorder's points after `since` of a vehicle, wherever its actor runs.
    pub async fn recent(&self, v: &VehicleHandle, since: f64) -> Result<Vec<TracePoint>, Refused> {
        if v.is_local() {
            return v.recent(since).await;
        }
        if since == f64::INFINITY {
            return Ok(Vec::new());
        }
        let gone = || Refused::Gone(v.id.clone());
        let owner = v.with_status(|s| s.processed_by.clone()).ok_or_else(gone)?;
        let ask = serde_json::to_vec(&Ask {
            id: v.id.clone(),
            since: since.is_finite().then_some(since),
        })
        .map_err(|_| gone())?;
        let asked = tokio::time::timeout(
            ASK_TIMEOUT,
            self.client.request(self.recent_subject(&owner), ask.into()),
        )
        .await;
        let answer = match asked {
            Ok(Ok(a)) => a,
            Ok(Err(e)) => {
                tracing::warn!(
                    "cluster: asking {owner} for {:?}'s recent points: {e}",
                    v.id
                );
                return Err(gone());
            }
            Err(_) => {
                tracing::warn!(
                    "cluster: {owner} did not answer for {:?}'s recent points",
                    v.id
                );
                return Err(gone());
            }
        };
        serde_json::from_slice::<Option<Vec<TracePoint>>>(&answer.payload)
            .ok()
            .flatten()
            .ok_or_else(gone)
    }
}
