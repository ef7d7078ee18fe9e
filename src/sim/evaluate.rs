//! Offline evaluation: a simulated run through a detector, and the one verdict on what was
//! raised ([`Verdict`]), shared by the tests, `scenario`, the studies and the fleet driver's
//! judge of a server's alarms.

use crate::alarm::AlarmKind;
use crate::detector::{AlarmEvent, Detector, Step, Transition};
use crate::sim::{Record, SimConfig, Simulator};

/// What a detector made of one run.
#[derive(Debug, Clone, Default)]
pub struct Outcome {
    pub events: Vec<AlarmEvent>,
    /// Vehicle time at which the bank first armed.
    pub armed_at: Option<f64>,
    pub samples: usize,
    /// Largest residuals while armed and before the first fault's onset.
    pub max_healthy_residuals: [f64; 4],
    pub friction_estimate: Option<f64>,
    pub friction_nominal: f64,
}

/// What [`Outcome`] accumulates, sample by sample, for one detector.
struct Tally {
    onset: f64,
    out: Outcome,
}

impl Tally {
    fn new(cfg: &SimConfig) -> Self {
        let onset = cfg
            .faults
            .iter()
            .map(|f| f.onset + cfg.start_time)
            .fold(f64::INFINITY, f64::min);
        Self {
            onset,
            out: Outcome::default(),
        }
    }

    fn push(&mut self, det: &mut Detector, rec: &Record) -> Step {
        let step = det
            .push(&rec.sample)
            .expect("the simulator produces valid, increasing samples");
        let out = &mut self.out;
        out.samples += 1;
        if step.armed() {
            out.armed_at.get_or_insert(rec.sample.t);
            if rec.sample.t < self.onset {
                for (m, r) in out.max_healthy_residuals.iter_mut().zip(step.residuals) {
                    *m = m.max(r);
                }
            }
        }
        out.events.extend(step.events(rec.sample.t).iter());
        step
    }

    fn finish(mut self, det: &Detector) -> Outcome {
        self.out.friction_estimate = det.friction_estimate();
        self.out.friction_nominal = det.friction_nominal();
        self.out
    }
}

/// Runs `cfg` through `det`, calling `each` with every record and what the detector made of it
/// (`None` for a dropped sample).
pub fn run_with(
    cfg: SimConfig,
    det: &mut Detector,
    mut each: impl FnMut(&Record, Option<&Step>, &Detector),
) -> Outcome {
    let mut tally = Tally::new(&cfg);
    for rec in Simulator::new(cfg) {
        if rec.dropped {
            each(&rec, None, det);
            continue;
        }
        let step = tally.push(det, &rec);
        each(&rec, Some(&step), det);
    }
    tally.finish(det)
}

pub fn run(cfg: SimConfig, det: &mut Detector) -> Outcome {
    run_with(cfg, det, |_, _, _| {})
}

/// One simulated run through several detectors at once (the plant is simulated once), calling
/// `each` with every record the detectors saw.
pub fn run_many(
    cfg: SimConfig,
    dets: &mut [Detector],
    mut each: impl FnMut(&Record),
) -> Vec<Outcome> {
    let mut tallies: Vec<Tally> = dets.iter().map(|_| Tally::new(&cfg)).collect();
    for rec in Simulator::new(cfg).filter(|r| !r.dropped) {
        for (t, det) in tallies.iter_mut().zip(dets.iter_mut()) {
            t.push(det, &rec);
        }
        each(&rec);
    }
    tallies
        .into_iter()
        .zip(dets.iter())
        .map(|(t, d)| t.finish(d))
        .collect()
}

/// The verdict on a run with at most one injected fault.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Verdict {
    /// Nothing raised, and nothing was injected.
    Quiet,
    /// The right actuator raised, `delay` s after the onset, and nothing else at any time.
    Isolated { delay: f64 },
    /// Something was raised that should not have been (before the onset, or another kind).
    FalseAlarm { kind: AlarmKind, t: f64 },
    /// A fault was injected and not isolated within the allowed delay.
    Missed,
}

impl Verdict {
    /// Judges what was raised on a run (each alarm's kind and vehicle time) against the
    /// injected fault `(actuator, onset)`, or none, allowing `within` s for the isolation.
    /// Alarms that say nothing about the wheels (`stale`) are not counted.
    pub fn judge(raised: &[(AlarmKind, f64)], fault: Option<(u8, f64)>, within: f64) -> Verdict {
        let faults = raised.iter().filter(|(k, _)| k.is_fault());
        for &(kind, t) in faults.clone() {
            match fault {
                Some((j, onset)) if kind == AlarmKind::Actuator(j) && t >= onset => {}
                _ => return Verdict::FalseAlarm { kind, t },
            }
        }
        match fault {
            None => Verdict::Quiet,
            Some((j, onset)) => match faults.clone().find(|(k, _)| *k == AlarmKind::Actuator(j)) {
                Some(&(_, t)) if t - onset <= within => Verdict::Isolated { delay: t - onset },
                _ => Verdict::Missed,
            },
        }
    }

    /// The right actuator was raised in time, or nothing was injected and nothing raised.
    pub fn is_correct(self) -> bool {
        matches!(self, Verdict::Quiet | Verdict::Isolated { .. })
    }
}

impl Outcome {
    /// The raise events, in order.
    pub fn raised(&self) -> impl Iterator<Item = &AlarmEvent> {
        self.events
            .iter()
            .filter(|e| e.transition == Transition::Raised)
    }

    /// Judges against an injected fault `(actuator, onset)` (or none), allowing `within` s.
    pub fn verdict(&self, fault: Option<(u8, f64)>, within: f64) -> Verdict {
        let raised: Vec<(AlarmKind, f64)> = self.raised().map(|e| (e.kind, e.t)).collect();
        Verdict::judge(&raised, fault, within)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn verdicts() {
        let a3 = AlarmKind::Actuator(3);
        assert_eq!(Verdict::judge(&[], None, 2.0), Verdict::Quiet);
        assert_eq!(
            Verdict::judge(&[(a3, 51.0)], Some((3, 50.0)), 2.0),
            Verdict::Isolated { delay: 1.0 }
        );
        assert_eq!(
            Verdict::judge(&[(a3, 53.0)], Some((3, 50.0)), 2.0),
            Verdict::Missed
        );
        assert_eq!(Verdict::judge(&[], Some((3, 50.0)), 2.0), Verdict::Missed);
        assert_eq!(
            Verdict::judge(&[(a3, 49.0)], Some((3, 50.0)), 2.0),
            Verdict::FalseAlarm { kind: a3, t: 49.0 }
        );
        assert_eq!(
            Verdict::judge(
                &[(a3, 51.0), (AlarmKind::Unisolated, 52.0)],
                Some((3, 50.0)),
                2.0
            ),
            Verdict::FalseAlarm {
                kind: AlarmKind::Unisolated,
                t: 52.0
            }
        );
        // A stale alarm says nothing about the wheels.
        assert_eq!(
            Verdict::judge(&[(AlarmKind::Stale, 10.0)], None, 2.0),
            Verdict::Quiet
        );
    }
}
