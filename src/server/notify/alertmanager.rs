//! Alertmanager's v2 API (`POST /api/v2/alerts`). An alert per active alarm:
//! labels `alertname` (per kind), `vehicle`, `actuator`, `severity`; annotations with the
//! residuals, the thresholds and a link to the dashboard; `startsAt` at the raise. Every
//! active alert is sent again each resend interval, as Alertmanager expects of a client, and
//! a cleared one once more with `endsAt`. The sink keeps only the active alerts and the
//! resolutions not yet delivered ([`MAX_RESOLVED`] at most).

use super::{Held, RELEASE_EVERY};
use crate::alarm::{Alarm, AlarmKind, Entry, EventKind, StatusFilter};
use crate::server::access::now_ms;
use crate::server::feed::Feed;
use crate::server::metrics::Metrics;
use crate::server::store::{AlarmQuery, Store};
use serde_json::{Value, json};
use std::collections::{BTreeMap, VecDeque};
use std::sync::Arc;
use std::time::Duration;
use tokio_util::sync::CancellationToken;

/// Resolutions kept for a receiver that is down, at most; older ones are dropped and counted.
pub const MAX_RESOLVED: usize = 10_000;

/// The sink.
pub struct Alertmanager {
    /// `…/api/v2/alerts`.
    pub url: String,
    /// How often every active alert is sent again.
    pub resend: Duration,
    /// The dashboard's address.
    pub public_url: String,
    /// The shared HTTP client.
    pub client: reqwest::Client,
    /// Counters (`sink="alertmanager"`).
    pub metrics: Arc<Metrics>,
}

/// `alertname` and `severity` of a kind.
fn name_and_severity(kind: AlarmKind) -> (&'static str, &'static str) {
    match kind {
        AlarmKind::Actuator(_) => ("UgvActuatorFault", "critical"),
        AlarmKind::Unisolated => ("UgvUnisolatedFault", "critical"),
        AlarmKind::Stale => ("UgvStale", "warning"),
    }
}

fn numbers(v: Option<[f64; 4]>) -> String {
    v.map(|v| format!("{v:.4?}")).unwrap_or_else(|| "-".into())
}

/// The alert of an alarm, as Alertmanager's v2 API takes it.
pub fn alert(a: &Alarm, public_url: &str) -> Value {
    let (name, severity) = name_and_severity(a.kind);
    let mut labels = json!({"alertname": name, "vehicle": a.vehicle, "severity": severity});
    if let Some(j) = a.kind.actuator() {
        labels["actuator"] = json!(j.to_string());
    }
    let what = match (a.kind, a.magnitude) {
        (AlarmKind::Actuator(j), Some(m)) => format!("actuator {j} fault, {m}"),
        (AlarmKind::Actuator(j), None) => format!("actuator {j} fault"),
        (AlarmKind::Unisolated, _) => "a fault that cannot be isolated to one actuator".into(),
        (AlarmKind::Stale, _) => "no samples".into(),
    };
    let base = public_url.trim_end_matches('/');
    let mut alert = json!({
        "labels": labels,
        "annotations": {
            "summary": format!("{}: {what}", a.vehicle),
            "description": match a.raised_t {
                Some(t) => format!("raised at vehicle time t = {t:.2} s"),
                None => "raised on the server's clock".into(),
            },
            "residuals": numbers(a.residuals),
            "thresholds": numbers(a.thresholds),
            "dashboard": format!("{base}/"),
        },
        "startsAt": a.raised_at,
        "generatorURL": format!("{base}/api/v1/alarms/{}", a.id),
    });
    if let Some(m) = a.magnitude {
        alert["annotations"]["magnitude"] = json!(m.to_string());
    }
    if let Some(c) = a.confidence {
        alert["annotations"]["confidence"] = json!(format!("{c:.2}"));
    }
    if let Some(end) = &a.cleared_at {
        alert["endsAt"] = json!(end);
    }
    alert
}

impl Alertmanager {
    /// Runs until `cancel`: the active alarms from the store, then the feed's changes.
    /// Alarms a silence covers wait in `held`, and fire once it ends.
    pub async fn run(
        self,
        mut feed: Feed,
        store: Store,
        mut held: Held,
        cancel: CancellationToken,
    ) {
        let mut active: BTreeMap<i64, Alarm> = BTreeMap::new();
        for a in active_alarms(&store).await {
            let e = Entry {
                seq: a.seq,
                event: EventKind::Raised,
                alarm: a,
                remark: None,
            };
            if held.admit(&e, now_ms()) {
                active.insert(e.alarm.id, e.alarm);
            }
        }
        let mut release = tokio::time::interval(RELEASE_EVERY);
        let mut resolved: VecDeque<Alarm> = VecDeque::new();
        let mut tick = tokio::time::interval(self.resend);
        // Whether the last delivery worked: while it does not, changes wait for the next
        // resend instead of each costing a timeout.
        let mut reachable = true;
        loop {
            tokio::select! {
                e = feed.next_event() => {
                    let Some(e) = e else { break };
                    if !held.admit(&e, now_ms()) {
                        continue;
                    }
                    let a = e.alarm;
                    let changed = match e.event {
                        EventKind::Cleared => {
                            active.remove(&a.id);
                            if resolved.len() == MAX_RESOLVED {
                                resolved.pop_front();
                                self.metrics.alertmanager.dropped.inc();
                            }
                            resolved.push_back(a.clone());
                            a
                        }
                        EventKind::Raised
                        | EventKind::Updated
                        | EventKind::Acked
                        | EventKind::Noted
                        | EventKind::Assigned => {
                            if !a.status.is_active() {
                                continue;
                            }
                            active.insert(a.id, a.clone());
                            a
                        }
                    };
                    if reachable {
                        reachable = self.post(&[&changed]).await;
                        if reachable && changed.cleared_at.is_some() {
                            resolved.retain(|r| r.id != changed.id);
                        }
                    }
                }
                _ = release.tick() => {
                    let freed: Vec<Alarm> =
                        held.released(now_ms()).into_iter().map(|e| e.alarm).collect();
                    if freed.is_empty() {
                        continue;
                    }
                    for a in &freed {
                        active.insert(a.id, a.clone());
                    }
                    if reachable {
                        reachable = self.post(&freed.iter().collect::<Vec<_>>()).await;
                    }
                }
                _ = tick.tick() => {
                    let all: Vec<&Alarm> = active.values().chain(&resolved).collect();
                    if all.is_empty() {
                        continue;
                    }
                    reachable = self.post(&all).await;
                    if reachable {
                        resolved.clear();
                    }
                }
                _ = cancel.cancelled() => break,
            }
        }
    }

    /// One POST of these alarms' alerts; whether Alertmanager took them.
    async fn post(&self, alarms: &[&Alarm]) -> bool {
        let body: Vec<Value> = alarms.iter().map(|a| alert(a, &self.public_url)).collect();
        match self.client.post(&self.url).json(&body).send().await {
            Ok(r) if r.status().is_success() => {
                self.metrics.alertmanager.sent.inc_by(body.len() as u64);
                true
            }
            Ok(r) => {
                tracing::warn!("alertmanager {}: {}", self.url, r.status());
                self.metrics.alertmanager.failed.inc();
                false
            }
            Err(e) => {
                tracing::warn!("alertmanager {}: {e}", self.url);
                self.metrics.alertmanager.failed.inc();
                false
            }
        }
    }
}

/// Every active alarm in the history, page by page.
async fn active_alarms(store: &Store) -> Vec<Alarm> {
    let mut all = Vec::new();
    let mut before_id = None;
    loop {
        let q = AlarmQuery {
            status: Some(StatusFilter::Active),
            before_id,
            limit: 500,
            ..AlarmQuery::default()
        };
        match store.alarms(&q).await {
            Ok(page) => {
                let last = page.last().map(|a| a.id);
                let n = page.len();
                all.extend(page);
                match last {
                    Some(id) if n == 500 => before_id = Some(id),
                    _ => return all,
                }
            }
            Err(e) => {
                tracing::error!("alertmanager: reading the active alarms failed: {e}");
                return all;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::alarm::AlarmStatus;

    #[test]
    fn an_actuator_fault_is_a_critical_alert_with_its_labels() {
        let a = Alarm {
            id: 7,
            seq: 9,
            vehicle: "ugv2".into(),
            kind: AlarmKind::Actuator(2),
            status: AlarmStatus::ClearedUnack,
            raised_t: Some(30.49),
            raised_at: "2026-12-14T04:00:00.000Z".into(),
            cleared_t: Some(40.0),
            cleared_at: Some("2026-12-14T04:00:10.000Z".into()),
            acked_at: None,
            acked_by: None,
            comment: None,
            residuals: Some([0.06, 0.001, 0.058, 0.084]),
            thresholds: Some([0.02; 4]),
            magnitude: Some(crate::alarm::Magnitude {
                torque: -0.351,
                std: 0.028,
            }),
            confidence: Some(0.934),
            assignee: None,
            silenced_by: None,
        };
        let v = alert(&a, "http://fleet.example:8080/");
        assert_eq!(v["annotations"]["magnitude"], "\u{2212}0.35 ± 0.03 N·m");
        assert_eq!(v["annotations"]["confidence"], "0.93");
        assert_eq!(
            v["annotations"]["summary"],
            "ugv2: actuator 2 fault, \u{2212}0.35 ± 0.03 N·m"
        );
        assert_eq!(
            v["labels"],
            json!({"alertname": "UgvActuatorFault", "vehicle": "ugv2", "actuator": "2", "severity": "critical"})
        );
        assert_eq!(v["startsAt"], "2026-12-14T04:00:00.000Z");
        assert_eq!(v["endsAt"], "2026-12-14T04:00:10.000Z");
        assert_eq!(v["annotations"]["dashboard"], "http://fleet.example:8080/");
        assert_eq!(
            v["generatorURL"],
            "http://fleet.example:8080/api/v1/alarms/7"
        );
        assert!(
            v["annotations"]["residuals"]
                .as_str()
                .unwrap()
                .contains("0.0840")
        );
        let stale = Alarm {
            kind: AlarmKind::Stale,
            cleared_at: None,
            residuals: None,
            magnitude: None,
            confidence: None,
            assignee: None,
            silenced_by: None,
            ..a
        };
        let v = alert(&stale, "http://x");
        assert_eq!(v["labels"]["severity"], "warning");
        assert!(v["labels"].get("actuator").is_none() && v.get("endsAt").is_none());
    }
}
