//! A vehicle's verdict as ROS 2 reads health: a `diagnostic_msgs/msg/DiagnosticArray` with
//! one status per wheel and one for the detector. A wheel is ERROR when a fault on its
//! actuator is active, WARN while a fault no wheel explains is, STALE while the detector has
//! no data or is not armed, and OK otherwise. A faulted wheel stays ERROR when its data stops:
//! the verdict never turns a fault into "nothing known".

use super::super::vehicle::{VehicleState, VehicleStatus};
use crate::alarm::{Alarm, AlarmKind};
use crate::ros2::messages::{DiagnosticArray, DiagnosticStatus, Header, KeyValue, Level, Time};
use crate::wire::Ros2Binding;

/// What the verdict is made of.
pub(super) struct Verdict<'a> {
    /// The vehicle's id: every status's `hardware_id`.
    pub vehicle: &'a str,
    /// Its topics and joint names.
    pub binding: &'a Ros2Binding,
    /// Its live status.
    pub status: &'a VehicleStatus,
    /// Its active alarms.
    pub active: &'a [Alarm],
}

/// The prefix of every status's name, as diagnostic_aggregator's analyzers match it.
pub const NAME: &str = "ugv_fdi";

impl Verdict<'_> {
    /// Each wheel's level, then the detector's: what, when it changes, is published at once.
    pub fn levels(&self) -> [Level; 5] {
        let wheel = |k: u8| self.wheel(k).0;
        [wheel(1), wheel(2), wheel(3), wheel(4), self.detector().0]
    }

    /// The array, stamped `now_ns` (ns since the Unix epoch, the robot's ROS time).
    pub fn array(&self, now_ns: i64) -> DiagnosticArray {
        let mut status = Vec::with_capacity(5);
        for k in 1..=4u8 {
            let (level, message) = self.wheel(k);
            status.push(DiagnosticStatus {
                level: level as u8,
                name: format!("{NAME}: {}", self.binding.joints[k as usize - 1]),
                message,
                hardware_id: self.vehicle.to_string(),
                values: self.wheel_values(k),
            });
        }
        let (level, message) = self.detector();
        status.push(DiagnosticStatus {
            level: level as u8,
            name: format!("{NAME}: detector"),
            message,
            hardware_id: self.vehicle.to_string(),
            values: self.detector_values(),
        });
        DiagnosticArray {
            header: Header {
                stamp: Time::of_nanos(now_ns),
                frame_id: String::new(),
            },
            status,
        }
    }

    fn alarm_on(&self, k: u8) -> Option<&Alarm> {
        self.active
            .iter()
            .find(|a| a.kind == AlarmKind::Actuator(k) && a.status.is_active())
    }

    fn armed(&self) -> bool {
        matches!(
            self.status.state,
            VehicleState::Healthy | VehicleState::Fault | VehicleState::Unisolated
        )
    }

    fn wheel(&self, k: u8) -> (Level, String) {
        if let Some(a) = self.alarm_on(k) {
            let size = a.magnitude.map_or(String::new(), |m| format!(": {m}"));
            return (Level::Error, format!("actuator fault{size}"));
        }
        if self.status.isolated_actuator == Some(k) {
            return (Level::Error, "actuator fault".into());
        }
        let unisolated = self.status.state == VehicleState::Unisolated
            || self
                .active
                .iter()
                .any(|a| a.kind == AlarmKind::Unisolated && a.status.is_active());
        match self.status.state {
            _ if self.status.last_t.is_none() => (Level::Stale, "no data".into()),
            VehicleState::Stale => (Level::Stale, "no data: stale".into()),
            VehicleState::OutOfService => (Level::Stale, "out of service".into()),
            VehicleState::Initializing => (Level::Stale, "not armed: initializing".into()),
            _ if unisolated => (Level::Warn, "a fault not isolated to a wheel".into()),
            _ => (Level::Ok, "healthy".into()),
        }
    }

    fn detector(&self) -> (Level, String) {
        let s = self.status;
        match s.state {
            VehicleState::OutOfService => (
                Level::Error,
                format!("out of service: {}", s.problem.as_deref().unwrap_or("")),
            ),
            _ if s.last_t.is_none() => (Level::Stale, "no data".into()),
            VehicleState::Stale => (Level::Stale, "no data: stale".into()),
            VehicleState::Initializing => (Level::Stale, "not armed: initializing".into()),
            state => (Level::Ok, format!("armed: {}", state.as_str())),
        }
    }

    fn wheel_values(&self, k: u8) -> Vec<KeyValue> {
        let j = k as usize - 1;
        let mut v = vec![
            kv("actuator", k),
            kv("residual", self.status.residuals[j]),
            kv("threshold", self.status.thresholds[j]),
        ];
        if let Some(a) = self.alarm_on(k) {
            v.push(kv("alarm_id", a.id));
            if let Some(m) = a.magnitude {
                v.push(kv("fault_torque", m.torque));
                v.push(kv("fault_torque_std", m.std));
            }
            if let Some(c) = a.confidence {
                v.push(kv("confidence", c));
            }
        }
        v
    }

    fn detector_values(&self) -> Vec<KeyValue> {
        let s = self.status;
        let mut v = vec![
            kv("state", s.state.as_str()),
            kv("armed", self.armed()),
            kv("friction_nominal", s.friction_nominal),
        ];
        if let Some(f) = &s.friction {
            let source = serde_json::to_value(f.source).unwrap_or_default();
            v.push(kv("friction_source", source.as_str().unwrap_or_default()));
        }
        if let Some(b) = s.friction_estimate {
            v.push(kv("friction_estimate", b));
        }
        if let Some(t) = s.last_t {
            v.push(kv("last_t", t));
        }
        v.push(kv("samples_processed", s.samples_processed));
        v.push(kv("samples_rejected", s.samples_rejected));
        v
    }
}

fn kv(key: &str, value: impl ToString) -> KeyValue {
    KeyValue {
        key: key.to_string(),
        value: value.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::alarm::{AlarmStatus, Magnitude};
    use crate::detector::Detector;
    use crate::wire::VehicleConfig;

    fn status(state: VehicleState, isolated: Option<u8>) -> VehicleStatus {
        let config = VehicleConfig::default();
        let det = Detector::new(Default::default(), Default::default()).unwrap();
        let mut s = VehicleStatus::new("ugv-7", config, String::new(), Ok(&det));
        s.state = state;
        s.isolated_actuator = isolated;
        s.last_t = Some(31.0);
        s.residuals = [0.1, 0.9, 0.2, 0.3];
        s.thresholds = [0.5; 4];
        s
    }

    fn alarm(kind: AlarmKind) -> Alarm {
        Alarm {
            id: 17,
            seq: 3,
            vehicle: "ugv-7".into(),
            kind,
            status: AlarmStatus::ActiveUnack,
            raised_t: Some(30.5),
            raised_at: String::new(),
            cleared_t: None,
            cleared_at: None,
            acked_at: None,
            acked_by: None,
            comment: None,
            residuals: None,
            thresholds: None,
            magnitude: Some(Magnitude {
                torque: 0.4,
                std: 0.02,
            }),
            confidence: None,
            assignee: None,
            silenced_by: None,
        }
    }

    fn levels(s: &VehicleStatus, active: &[Alarm]) -> [Level; 5] {
        let b = Ros2Binding::default();
        Verdict {
            vehicle: "ugv-7",
            binding: &b,
            status: s,
            active,
        }
        .levels()
    }

    #[test]
    fn each_wheel_is_judged_on_its_own() {
        use Level::*;
        let healthy = status(VehicleState::Healthy, None);
        assert_eq!(levels(&healthy, &[]), [Ok, Ok, Ok, Ok, Ok]);
        let fault = status(VehicleState::Fault, Some(2));
        let on2 = [alarm(AlarmKind::Actuator(2))];
        assert_eq!(levels(&fault, &on2), [Ok, Error, Ok, Ok, Ok]);
        // A second fault does not hide the first.
        let both = [alarm(AlarmKind::Actuator(2)), alarm(AlarmKind::Actuator(4))];
        assert_eq!(levels(&fault, &both), [Ok, Error, Ok, Error, Ok]);
        let unisolated = status(VehicleState::Unisolated, None);
        let u = [alarm(AlarmKind::Unisolated)];
        assert_eq!(levels(&unisolated, &u), [Warn, Warn, Warn, Warn, Ok]);
        let initializing = status(VehicleState::Initializing, None);
        assert_eq!(levels(&initializing, &[]), [Stale; 5]);
        // Data stopped: nothing is known of the healthy wheels, the faulted one stays ERROR.
        let stale = status(VehicleState::Stale, None);
        assert_eq!(levels(&stale, &on2), [Stale, Error, Stale, Stale, Stale]);
        let mut never = status(VehicleState::Healthy, None);
        never.last_t = None;
        assert_eq!(levels(&never, &[]), [Stale; 5]);
    }

    #[test]
    fn a_faulted_wheel_carries_its_alarm_and_size() {
        let s = status(VehicleState::Fault, Some(2));
        let b = Ros2Binding {
            joints: ["fl", "fr", "rl", "rr"].map(String::from),
            ..Ros2Binding::default()
        };
        let active = [alarm(AlarmKind::Actuator(2))];
        let a = Verdict {
            vehicle: "ugv-7",
            binding: &b,
            status: &s,
            active: &active,
        }
        .array(1_798_000_000_500_000_000);
        assert_eq!(a.status.len(), 5);
        let fr = &a.status[1];
        assert_eq!((fr.name.as_str(), fr.level), ("ugv_fdi: fr", 2));
        assert_eq!(fr.hardware_id, "ugv-7");
        assert_eq!(fr.message, "actuator fault: +0.40 ± 0.02 N·m");
        let value = |k: &str| {
            fr.values
                .iter()
                .find(|v| v.key == k)
                .map(|v| v.value.clone())
        };
        assert_eq!(value("residual").as_deref(), Some("0.9"));
        assert_eq!(value("threshold").as_deref(), Some("0.5"));
        assert_eq!(value("alarm_id").as_deref(), Some("17"));
        assert_eq!(value("fault_torque").as_deref(), Some("0.4"));
        let det = &a.status[4];
        assert_eq!((det.name.as_str(), det.level), ("ugv_fdi: detector", 0));
        assert!(det.values.iter().any(|v| v.key == "friction_source"));
        assert_eq!(
            (a.header.stamp.sec, a.header.stamp.nanosec),
            (1_798_000_000, 500_000_000)
        );
    }
}
