//! Signed webhooks: every alarm event, POSTed as `{"type": "alarm", "seq", "event", "alarm"}`
//! (the alarm stream's message), in seq order, with `X-Ugv-Fdi-Signature: sha256=<hex>`, the
//! HMAC-SHA256 of the body under the shared secret. A delivery is retried with back-off until
//! the receiver takes it (2xx); a refusal for good (4xx other than 408 and 429) is dropped and
//! counted. Behind a dead receiver at most [`QUEUE`] events wait; more are dropped and counted.
//! An alarm a silence covers is delivered when the silence ends, if it is still active: its
//! latest state, with the seq of its event then (so after later seqs of other alarms).

use super::{Held, RELEASE_EVERY};
use crate::alarm::Entry;
use crate::server::access::now_ms;
use crate::server::feed::Feed;
use crate::server::metrics::Metrics;
use crate::wire::AlarmMessage;
use hmac::{Hmac, KeyInit, Mac};
use sha2::Sha256;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

/// Events waiting for one receiver, at most.
pub const QUEUE: usize = 10_000;
/// The first retry's delay; each next one doubles, up to [`MAX_BACKOFF`].
const FIRST_BACKOFF: Duration = Duration::from_millis(200);
const MAX_BACKOFF: Duration = Duration::from_secs(30);

/// The signature header's name.
pub const SIGNATURE: &str = "X-Ugv-Fdi-Signature";

/// `sha256=<hex>` of `body` under `secret`.
pub fn signature(secret: &str, body: &[u8]) -> String {
    let mut mac = <Hmac<Sha256> as KeyInit>::new_from_slice(secret.as_bytes())
        .expect("HMAC takes a key of any length");
    mac.update(body);
    format!("sha256={}", hex::encode(mac.finalize().into_bytes()))
}

/// One receiver.
pub struct Webhook {
    /// Where to POST.
    pub url: String,
    /// The HMAC key.
    pub secret: String,
    /// The shared HTTP client.
    pub client: reqwest::Client,
    /// Counters (`sink="webhook"`).
    pub metrics: Arc<Metrics>,
}

/// What became of one delivery.
enum Outcome {
    Delivered,
    /// Refused for good: retrying would not help.
    Refused(u16),
    /// Stopped: shutdown.
    Cancelled,
}

impl Webhook {
    /// A reader (the feed into the bounded queue) and a sender (the queue to the receiver).
    /// Events a silence holds wait in `held`, and go once it ends.
    pub fn spawn(
        self,
        mut feed: Feed,
        mut held: Held,
        tasks: &TaskTracker,
        cancel: CancellationToken,
    ) {
        let (tx, mut rx) = mpsc::channel::<Entry>(QUEUE);
        let metrics = self.metrics.clone();
        let stop = cancel.clone();
        tasks.spawn(async move {
            let mut release = tokio::time::interval(RELEASE_EVERY);
            loop {
                // Now as each wait ends: a silence made during the wait counts.
                let out = tokio::select! {
                    e = feed.next_event() => match e {
                        Some(e) if held.admit(&e, now_ms()) => vec![e],
                        Some(_) => Vec::new(),
                        None => break,
                    },
                    _ = release.tick() => held.released(now_ms()),
                    _ = stop.cancelled() => break,
                };
                for e in out {
                    if let Err(mpsc::error::TrySendError::Full(e)) = tx.try_send(e) {
                        metrics.webhooks.dropped.inc();
                        tracing::warn!("webhook queue full: alarm event {} dropped", e.seq);
                    }
                }
            }
        });
        tasks.spawn(async move {
            while let Some(e) = tokio::select! {
                e = rx.recv() => e,
                _ = cancel.cancelled() => None,
            } {
                let body =
                    serde_json::to_vec(&AlarmMessage::Alarm(Box::new(e))).unwrap_or_default();
                match self.deliver(&body, &cancel).await {
                    Outcome::Delivered => {}
                    Outcome::Refused(status) => {
                        self.metrics.webhooks.dropped.inc();
                        tracing::warn!("webhook {} refused an alarm event ({status})", self.url);
                    }
                    Outcome::Cancelled => break,
                }
            }
        });
    }

    /// Delivers one body, retrying with back-off until the receiver takes it.
    async fn deliver(&self, body: &[u8], cancel: &CancellationToken) -> Outcome {
        let sig = signature(&self.secret, body);
        let mut backoff = FIRST_BACKOFF;
        loop {
            let sent = self
                .client
                .post(&self.url)
                .header(reqwest::header::CONTENT_TYPE, "application/json")
                .header(SIGNATURE, &sig)
                .body(body.to_vec())
                .send()
                .await;
            match sent {
                Ok(r) if r.status().is_success() => {
                    self.metrics.webhooks.sent.inc();
                    return Outcome::Delivered;
                }
                Ok(r)
                    if r.status().is_client_error()
                        && ![408, 429].contains(&r.status().as_u16()) =>
                {
                    return Outcome::Refused(r.status().as_u16());
                }
                Ok(r) => tracing::info!(
                    "webhook {}: {}; retrying in {backoff:?}",
                    self.url,
                    r.status()
                ),
                Err(e) => tracing::info!("webhook {}: {e}; retrying in {backoff:?}", self.url),
            }
            self.metrics.webhooks.failed.inc();
            tokio::select! {
                _ = tokio::time::sleep(backoff) => {}
                _ = cancel.cancelled() => return Outcome::Cancelled,
            }
            backoff = (backoff * 2).min(MAX_BACKOFF);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_signature_is_rfc_4231_hmac_sha256() {
        // RFC 4231, test case 2.
        assert_eq!(
            signature("Jefe", b"what do ya want for nothing?"),
            "sha256=5bdcc146bf60754e6a042426089575c75a003f089d2739839dec58b964ec3843"
        );
    }
}
