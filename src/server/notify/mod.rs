//! Alarm notifications, each sink its own task reading the event log through a [`Feed`]:
//! Alertmanager ([`alertmanager`]) and signed webhooks ([`webhook`]). Neither can block
//! ingestion or the alarm writer: a sink only reads committed events, and a dead receiver
//! costs a bounded queue and a counter (`ugv_fdi_notifications_*_total{sink}`).

pub mod alertmanager;
pub mod webhook;

use super::alarm_log::Hub;
use super::feed::Feed;
use super::metrics::Metrics;
use super::silences::Silences;
use super::store::Store;
use crate::alarm::{Entry, EventKind};
use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::Duration;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

/// Where alarms are sent.
#[derive(Debug, Clone, Default)]
pub struct NotifyConfig {
    /// Alertmanager's base URL (`POST {url}/api/v2/alerts`).
    pub alertmanager: Option<String>,
    /// How often every active alert is sent again (Alertmanager resolves an alert it has not
    /// heard of for its `resolve_timeout`, 5 min by default).
    pub alertmanager_resend: Duration,
    /// Webhook URLs: every alarm event is POSTed to each, in order.
    pub webhooks: Vec<String>,
    /// The HMAC-SHA256 key of the webhooks' `X-Ugv-Fdi-Signature`.
    pub webhook_secret: Option<String>,
    /// The dashboard's address, for the links in notifications.
    pub public_url: String,
}

/// A notification configuration that cannot work.
#[derive(Debug, thiserror::Error)]
pub enum NotifyError {
    /// Webhooks are signed: a receiver must be able to tell our requests from anyone's.
    #[error("--webhook needs UGV_FDI_WEBHOOK_SECRET: every delivery is signed with it")]
    NoSecret,
    /// A URL that is not http(s).
    #[error("{0:?} is not an http:// or https:// URL")]
    Url(String),
    /// The HTTP client could not be built.
    #[error("the HTTP client: {0}")]
    Client(String),
}

/// Every delivery waits at most this long for an answer.
const REQUEST_TIMEOUT: Duration = Duration::from_secs(5);

impl NotifyConfig {
    /// Checks the configuration before the server starts.
    pub fn validate(&self) -> Result<(), NotifyError> {
        if !self.webhooks.is_empty() && self.webhook_secret.as_deref().is_none_or(str::is_empty) {
            return Err(NotifyError::NoSecret);
        }
        for url in self.alertmanager.iter().chain(&self.webhooks) {
            if !(url.starts_with("http://") || url.starts_with("https://")) {
                return Err(NotifyError::Url(url.clone()));
            }
        }
        Ok(())
    }
}

/// How often a sink looks for alarms whose silence has ended.
pub const RELEASE_EVERY: Duration = Duration::from_secs(1);

/// The events silences hold back from one sink: the latest of each alarm, until its silence
/// ends. At most one an alarm, so bounded by the active alarms.
pub struct Held {
    silences: Arc<Silences>,
    by_alarm: BTreeMap<i64, Entry>,
}

impl Held {
    /// Nothing held yet.
    pub fn new(silences: Arc<Silences>) -> Self {
        Held {
            silences,
            by_alarm: BTreeMap::new(),
        }
    }

    /// Whether `e` goes to the sink now. A silenced event waits here, as the latest state of
    /// its alarm (a held raise stays a raise); the clear of a held alarm goes with it, since
    /// the sink never heard of it. An event of a held alarm whose silence has ended takes
    /// the held one's place and goes at once.
    pub fn admit(&mut self, e: &Entry, now_ms: i64) -> bool {
        let id = e.alarm.id;
        if self.silences.silencing(&e.alarm, now_ms).is_none() {
            let held = self.by_alarm.remove(&id);
            return !(e.event == EventKind::Cleared && held.is_some());
        }
        if e.event == EventKind::Cleared {
            // Heard of before the silence: its clear goes; held: both go unsaid.
            return self.by_alarm.remove(&id).is_none();
        }
        match self.by_alarm.get_mut(&id) {
            Some(h) => h.alarm = e.alarm.clone(),
            None => {
                self.by_alarm.insert(id, e.clone());
            }
        }
        false
    }

    /// The held alarms whose silence has ended by `now_ms`, still active: what the sink is
    /// told now.
    pub fn released(&mut self, now_ms: i64) -> Vec<Entry> {
        let free: Vec<i64> = self
            .by_alarm
            .values()
            .filter(|e| self.silences.silencing(&e.alarm, now_ms).is_none())
            .map(|e| e.alarm.id)
            .collect();
        free.iter()
            .filter_map(|id| self.by_alarm.remove(id))
            .filter(|e| e.alarm.status.is_active())
            .collect()
    }
}

/// Starts a task per sink, each on the task tracker, ending at `cancel`.
pub async fn spawn(
    config: &NotifyConfig,
    hub: &Hub,
    store: &Store,
    silences: &Arc<Silences>,
    metrics: &Arc<Metrics>,
    tasks: &TaskTracker,
    cancel: &CancellationToken,
) -> Result<(), NotifyError> {
    config.validate()?;
    let client = reqwest::Client::builder()
        .timeout(REQUEST_TIMEOUT)
        .build()
        .map_err(|e| NotifyError::Client(e.to_string()))?;
    if let Some(url) = &config.alertmanager {
        let sink = alertmanager::Alertmanager {
            url: format!("{}/api/v2/alerts", url.trim_end_matches('/')),
            resend: config.alertmanager_resend,
            public_url: config.public_url.clone(),
            client: client.clone(),
            metrics: metrics.clone(),
        };
        let (feed, _) = Feed::new(hub, store.clone(), None).await;
        let held = Held::new(silences.clone());
        tasks.spawn(sink.run(feed, store.clone(), held, cancel.clone()));
    }
    for url in &config.webhooks {
        let sink = webhook::Webhook {
            url: url.clone(),
            secret: config.webhook_secret.clone().unwrap_or_default(),
            client: client.clone(),
            metrics: metrics.clone(),
        };
        let (feed, _) = Feed::new(hub, store.clone(), None).await;
        sink.spawn(feed, Held::new(silences.clone()), tasks, cancel.clone());
    }
    Ok(())
}
