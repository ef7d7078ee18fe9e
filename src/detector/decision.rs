//! Isolation logic (paper eq. 12 and Table 2) and the alarm state machine.
//!
//! `γ_j > δ_j` gives a 4-bit signature. Exactly one residual below its threshold and three above
//! isolates a fault on that actuator (Table 2); all four above is a fault that cannot be isolated
//! (several faults, or a model mismatch); all below is healthy; any other pattern is
//! inconsistent, which neither raises nor clears. A raw comparison chatters under noise, so a
//! pattern must hold for `raise_hold` seconds of vehicle time to raise and "healthy" must hold
//! for `clear_hold` to clear; interruptions shorter than `grace` do not restart either timer.

use crate::alarm::{AlarmKind, EventKind};
use crate::parameters::{Parameter, Range, Ranged};
use serde::{Deserialize, Serialize};

/// What the 4-bit signature says.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Isolation {
    /// All residuals below their thresholds.
    Healthy,
    /// Fault on this actuator (1..4).
    Actuator(u8),
    /// All four above.
    Unisolated,
    /// Two above: no Table 2 signature.
    Inconsistent,
}

/// Classifies a signature `bits[j] = γ_j > δ_j` by Table 2.
#[inline]
pub fn classify(bits: [bool; 4]) -> Isolation {
    classify_mask(bits.iter().rev().fold(0, |m, &b| m << 1 | u8::from(b)))
}

/// [`classify`] for the signature as a mask: bit j is `γ_j > δ_j`.
#[inline(always)]
pub fn classify_mask(high: u8) -> Isolation {
    match high.count_ones() {
        0 => Isolation::Healthy,
        4 => Isolation::Unisolated,
        3 => Isolation::Actuator((!high & 0xf).trailing_zeros() as u8 + 1),
        _ => Isolation::Inconsistent,
    }
}

/// The alarm a classification calls for, if any.
fn alarm_for(i: Isolation) -> Option<AlarmKind> {
    match i {
        Isolation::Actuator(j) => Some(AlarmKind::Actuator(j)),
        Isolation::Unisolated => Some(AlarmKind::Unisolated),
        Isolation::Healthy | Isolation::Inconsistent => None,
    }
}

/// Which way an alarm goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Transition {
    /// The alarm starts.
    Raised,
    /// The alarm ends.
    Cleared,
}

impl From<Transition> for EventKind {
    fn from(t: Transition) -> Self {
        match t {
            Transition::Raised => EventKind::Raised,
            Transition::Cleared => EventKind::Cleared,
        }
    }
}

/// One alarm event, stamped with the vehicle time of the sample that caused it. The wire
/// form (`detect`'s output) is `{"event", "kind", "actuator", "t", "residuals", "thresholds"}`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct AlarmEvent {
    /// Raised or cleared.
    #[serde(rename = "event")]
    pub transition: Transition,
    /// What the alarm is about.
    #[serde(flatten)]
    pub kind: AlarmKind,
    /// Vehicle time of the sample, s.
    pub t: f64,
    /// The residuals r_j at that sample.
    pub residuals: [f64; 4],
    /// The thresholds δ_j at that sample.
    pub thresholds: [f64; 4],
}

impl AlarmEvent {
    /// How sure the isolation is, in [0, 1] ([`confidence`]); `None` for the kinds that
    /// isolate nothing.
    pub fn confidence(&self) -> Option<f64> {
        margin(self.kind, &self.residuals, &self.thresholds).map(confidence)
    }
}

/// The isolation's margin, in [0, 1]: how far ahead of the second the best hypothesis is. With
/// `q_k = r_k / δ_k`, a fault on actuator j is the hypothesis that observer j alone is quiet
/// (Table 2), and the margin is `1 - q_j / q_2nd`, where `q_2nd` is the least of the other
/// three: 0 when another observer is as quiet as j, 1 when j's residual is nil. `None` for the
/// kinds that isolate nothing, or for residuals that do not say.
pub fn margin(kind: AlarmKind, residuals: &[f64; 4], thresholds: &[f64; 4]) -> Option<f64> {
    let AlarmKind::Actuator(j @ 1..=4) = kind else {
        return None;
    };
    let i = usize::from(j - 1);
    let q = |k: usize| residuals[k] / thresholds[k];
    let second = (0..4)
        .filter(|&k| k != i)
        .map(q)
        .fold(f64::INFINITY, f64::min);
    let m = 1.0 - q(i) / second;
    m.is_finite().then(|| m.clamp(0.0, 1.0))
}

/// The margin as a calibrated probability that the isolation is right: the least share of
/// right isolations over the study's alarms of that margin or more (`onset confidence`), so
/// that among alarms at confidence c at least a fraction c are right.
pub fn confidence(margin: f64) -> f64 {
    margin.clamp(0.0, 1.0)
}

/// Up to two events per sample (a kind change clears the old alarm and raises the new one),
/// held inline so that producing them never allocates. Both come from the same sample, so the
/// time, residuals and thresholds are stored once.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Events {
    len: u8,
    which: [(Transition, AlarmKind); 2],
    t: f64,
    residuals: [f64; 4],
    thresholds: [f64; 4],
}

impl Events {
    /// No event.
    pub fn none() -> Self {
        Self::at(0.0, [0.0; 4], [0.0; 4])
    }

    /// No event at the sample of time `t`, residuals and thresholds.
    fn at(t: f64, residuals: [f64; 4], thresholds: [f64; 4]) -> Self {
        Self {
            len: 0,
            which: [(Transition::Raised, AlarmKind::Unisolated); 2],
            t,
            residuals,
            thresholds,
        }
    }

    /// Adds an event (a third one in one sample is impossible by construction).
    pub(super) fn push(&mut self, transition: Transition, kind: AlarmKind) {
        if let Some(slot) = self.which.get_mut(usize::from(self.len)) {
            *slot = (transition, kind);
            self.len += 1;
        }
    }

    /// The events, in order.
    pub fn iter(&self) -> impl Iterator<Item = AlarmEvent> + '_ {
        self.which[..usize::from(self.len)]
            .iter()
            .map(|&(transition, kind)| AlarmEvent {
                transition,
                kind,
                t: self.t,
                residuals: self.residuals,
                thresholds: self.thresholds,
            })
    }

    /// Whether one of the events raises a fault (isolated or not).
    #[inline(always)]
    pub fn raises_a_fault(&self) -> bool {
        self.len > 0
            && self.which[..usize::from(self.len)]
                .iter()
                .any(|(t, k)| *t == Transition::Raised && k.is_fault())
    }

    /// No event.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The count (bits 0-1) and each event's transition and kind (bits 8-15 and 16-23: bit 7
    /// of each is `Cleared`), for [`super::Step`]'s word. The time, residuals and thresholds are
    /// the step's.
    #[inline(always)]
    pub(super) fn packed(&self) -> u32 {
        // Nearly every sample has none: its word is 0 without coding the two slots.
        if self.len == 0 {
            return 0;
        }
        let code = |(transition, kind): (Transition, AlarmKind)| {
            let kind = match kind {
                AlarmKind::Unisolated => 0,
                AlarmKind::Stale => 1,
                AlarmKind::Actuator(n) => 2 + u32::from(n.min(125)),
            };
            kind | u32::from(transition == Transition::Cleared) << 7
        };
        u32::from(self.len) | code(self.which[0]) << 8 | code(self.which[1]) << 16
    }

    /// The events [`Self::packed`] gave `bits`, at the sample of time `t`, residuals and
    /// thresholds.
    pub(super) fn unpacked(bits: u32, t: f64, residuals: [f64; 4], thresholds: [f64; 4]) -> Self {
        let event = |code: u32| {
            let transition = if code >> 7 & 1 == 1 {
                Transition::Cleared
            } else {
                Transition::Raised
            };
            let kind = match code & 0x7f {
                0 => AlarmKind::Unisolated,
                1 => AlarmKind::Stale,
                n => AlarmKind::Actuator((n - 2) as u8),
            };
            (transition, kind)
        };
        let mut events = Self::at(t, residuals, thresholds);
        for k in 0..(bits & 3).min(2) {
            let (transition, kind) = event(bits >> (8 + 8 * k) & 0xff);
            events.push(transition, kind);
        }
        events
    }
}

/// Hold times of the alarm state machine, s of vehicle time.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "server", derive(utoipa::ToSchema))]
#[serde(default, deny_unknown_fields)]
pub struct Holds {
    /// A fault pattern must hold this long to raise, s.
    pub raise_hold: f64,
    /// "Healthy" must hold this long to clear, s.
    pub clear_hold: f64,
    /// Interruptions shorter than this restart neither timer, s.
    pub grace: f64,
}

impl Default for Holds {
    fn default() -> Self {
        Self {
            raise_hold: 0.2,
            clear_hold: 1.0,
            grace: 0.05,
        }
    }
}

/// Holds and grace up to an hour.
const HOLD: Range = Range::closed(0.0, 3600.0, "0 to 3600 s");

impl Ranged for Holds {
    const PARAMETERS: &'static [Parameter<Self>] = &[
        Parameter {
            name: "raise_hold",
            value: |h| Some(h.raise_hold),
            range: HOLD,
        },
        Parameter {
            name: "clear_hold",
            value: |h| Some(h.clear_hold),
            range: HOLD,
        },
        Parameter {
            name: "grace",
            value: |h| Some(h.grace),
            range: HOLD,
        },
    ];
}

/// A pattern seen since `since`, last seen at `last`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
struct Run<T> {
    what: T,
    since: f64,
    last: f64,
}

/// Continues `run` if it is the same pattern and was seen at the previous sample (`prev`) or
/// within `grace`, else starts a new one. Consecutive samples never interrupt a run, however
/// far apart the vehicle streams them: the holds are in seconds, not samples. In place: a run
/// that goes on, nearly every sample's, stores only its last time.
fn extend<T: PartialEq>(run: &mut Option<Run<T>>, what: T, t: f64, prev: f64, grace: f64) {
    match run {
        Some(r) if r.what == what && (r.last >= prev || t - r.last <= grace) => r.last = t,
        _ => {
            *run = Some(Run {
                what,
                since: t,
                last: t,
            })
        }
    }
}

/// The alarm state machine: the bank's alarm, raised and cleared with hysteresis, and the
/// actuator alarms the detector holds by their fault's size while it compensates them (so
/// that a second fault is raised beside the first rather than in its place).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AlarmLogic {
    holds: Holds,
    active: Option<AlarmKind>,
    /// Bit j - 1: actuator j's alarm is held (active, compensated, no longer the bank's).
    held: u8,
    /// A held actuator whose own pattern has held for `raise_hold`: its fault has changed.
    revised: Option<u8>,
    candidate: Option<Run<AlarmKind>>,
    healthy: Option<Run<()>>,
    /// Time of the previous update.
    prev: f64,
}

impl AlarmLogic {
    /// No alarm, nothing pending.
    pub fn new(holds: Holds) -> Self {
        Self {
            holds,
            active: None,
            held: 0,
            revised: None,
            candidate: None,
            healthy: None,
            prev: f64::NEG_INFINITY,
        }
    }

    /// The bank's active alarm.
    pub fn active(&self) -> Option<AlarmKind> {
        self.active
    }

    /// No alarm at all, the bank's or held.
    #[inline(always)]
    pub fn quiet(&self) -> bool {
        self.active.is_none() && self.held == 0
    }

    /// The actuators whose alarms are held, as a mask (bit j - 1).
    pub fn held(&self) -> u8 {
        self.held
    }

    /// Takes the bank's active alarm on `actuator` over as held: it stays active, without an
    /// event, whatever the bank's pattern, until [`Self::release`].
    pub fn hold(&mut self, actuator: u8) {
        if self.active == Some(AlarmKind::Actuator(actuator)) {
            self.active = None;
            self.healthy = None;
            self.held |= 1 << (actuator - 1);
        }
    }

    /// Clears a held alarm (its fault has gone): the event, at the sample of `events`.
    pub fn release(&mut self, actuator: u8, events: &mut Events) {
        let bit = 1 << (actuator - 1);
        if self.held & bit != 0 {
            self.held &= !bit;
            events.push(Transition::Cleared, AlarmKind::Actuator(actuator));
            // Its pattern while held was the compensation's, not a new fault's.
            if self
                .candidate
                .is_some_and(|r| r.what == AlarmKind::Actuator(actuator))
            {
                self.candidate = None;
            }
        }
    }

    /// The held actuator whose own pattern has come back since the last call, if any: the
    /// compensation no longer matches its fault.
    pub fn take_revised(&mut self) -> Option<u8> {
        self.revised.take()
    }

    /// Since when the pending fault pattern has been seen, if one is pending.
    #[inline(always)]
    pub fn candidate_since(&self) -> Option<f64> {
        self.candidate.map(|r| r.since)
    }

    /// Whether actuator j's alarm is active, the bank's or held.
    pub fn is_alarmed(&self, actuator: u8) -> bool {
        self.active == Some(AlarmKind::Actuator(actuator))
            || self.is_held(AlarmKind::Actuator(actuator))
    }

    fn is_held(&self, kind: AlarmKind) -> bool {
        matches!(kind, AlarmKind::Actuator(j) if (1..=4).contains(&j) && self.held >> (j - 1) & 1 == 1)
    }

    /// Takes `kind` as seen since `since` and last at `t` (the pattern the bank settled on
    /// before it armed), so that its raise hold counts from then.
    pub fn expect(&mut self, kind: AlarmKind, since: f64, t: f64) {
        if self.active != Some(kind) {
            self.candidate = Some(Run {
                what: kind,
                since,
                last: t,
            });
            self.prev = t;
        }
    }

    /// Forgets pending candidates (after a gap), keeping the active alarm.
    pub fn interrupt(&mut self) {
        self.candidate = None;
        self.healthy = None;
    }

    /// Feeds one armed sample's classification at vehicle time `t`.
    // Inlined into both builds of `Detector::push` (`detector::wide`).
    #[inline(always)]
    pub fn update(
        &mut self,
        t: f64,
        isolation: Isolation,
        residuals: [f64; 4],
        thresholds: [f64; 4],
    ) -> Events {
        let mut events = Events::at(t, residuals, thresholds);
        let grace = self.holds.grace;
        let prev = self.prev;
        self.prev = t;

        let target = alarm_for(isolation);
        match target {
            Some(kind) if Some(kind) == self.active => self.candidate = None,
            Some(kind) if self.held != 0 && self.is_held(kind) => {
                extend(&mut self.candidate, kind, t, prev, grace);
                // Once a run: the fault fit starts afresh once per change, not every hold.
                if let Some(run) = self.candidate
                    && t - run.since >= self.holds.raise_hold
                    && prev - run.since < self.holds.raise_hold
                {
                    self.revised = match kind {
                        AlarmKind::Actuator(j) => Some(j),
                        AlarmKind::Unisolated | AlarmKind::Stale => None,
                    };
                }
            }
            Some(kind) => {
                extend(&mut self.candidate, kind, t, prev, grace);
                if let Some(run) = self.candidate
                    && t - run.since >= self.holds.raise_hold
                {
                    if let Some(old) = self.active.take() {
                        events.push(Transition::Cleared, old);
                    }
                    events.push(Transition::Raised, kind);
                    self.active = Some(kind);
                    self.candidate = None;
                }
            }
            None => {
                if self.candidate.is_some_and(|r| t - r.last > grace) {
                    self.candidate = None;
                }
            }
        }
        if isolation == Isolation::Healthy {
            extend(&mut self.healthy, (), t, prev, grace);
            if let (Some(kind), Some(run)) = (self.active, self.healthy)
                && t - run.since >= self.holds.clear_hold
            {
                events.push(Transition::Cleared, kind);
                self.active = None;
                self.healthy = None;
            }
        } else {
            self.healthy = self.healthy.filter(|r| t - r.last <= grace);
        }
        events
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_2_signatures() {
        assert_eq!(classify([false, true, true, true]), Isolation::Actuator(1));
        assert_eq!(classify([true, false, true, true]), Isolation::Actuator(2));
        assert_eq!(classify([true, true, false, true]), Isolation::Actuator(3));
        assert_eq!(classify([true, true, true, false]), Isolation::Actuator(4));
        assert_eq!(classify([true; 4]), Isolation::Unisolated);
        assert_eq!(classify([false; 4]), Isolation::Healthy);
        assert_eq!(
            classify([true, true, false, false]),
            Isolation::Inconsistent
        );
    }

    fn drive(logic: &mut AlarmLogic, from: f64, to: f64, iso: Isolation) -> Vec<AlarmEvent> {
        let mut out = vec![];
        let mut t = from;
        while t < to - 1e-9 {
            out.extend(logic.update(t, iso, [0.0; 4], [1.0; 4]).iter());
            t += 0.01;
        }
        out
    }

    #[test]
    fn the_margin_is_how_far_ahead_the_best_hypothesis_is() {
        let d = [0.5, 0.5, 1.0, 1.0];
        // q = (2, 0.2, 2, 4): observer 2 is at a tenth of the next quietest.
        let m = margin(AlarmKind::Actuator(2), &[1.0, 0.1, 2.0, 4.0], &d).unwrap();
        assert!((m - 0.9).abs() < 1e-12, "{m}");
        // Another observer as quiet: no margin; a wrong actuator named: none either.
        assert_eq!(
            margin(AlarmKind::Actuator(2), &[0.05, 0.1, 2.0, 4.0], &d),
            Some(0.0)
        );
        assert_eq!(
            margin(AlarmKind::Actuator(1), &[1.0, 0.1, 2.0, 4.0], &d),
            Some(0.0)
        );
        assert_eq!(
            margin(AlarmKind::Actuator(3), &[1.0, 1.0, 0.0, 4.0], &d),
            Some(1.0)
        );
        assert_eq!(margin(AlarmKind::Unisolated, &[1.0; 4], &d), None);
        assert_eq!(margin(AlarmKind::Actuator(1), &[f64::NAN; 4], &d), None);
        assert!((0.0..=1.0).contains(&confidence(m)));
    }

    #[test]
    fn hysteresis_raise_and_clear() {
        let mut l = AlarmLogic::new(Holds::default());
        // Shorter than the raise hold: nothing.
        assert!(drive(&mut l, 0.0, 0.15, Isolation::Actuator(3)).is_empty());
        assert!(drive(&mut l, 0.15, 0.5, Isolation::Healthy).is_empty());
        let ev = drive(&mut l, 0.5, 1.0, Isolation::Actuator(3));
        assert_eq!(ev.len(), 1);
        assert_eq!(ev[0].transition, Transition::Raised);
        assert_eq!(ev[0].kind, AlarmKind::Actuator(3));
        assert!((ev[0].t - 0.7).abs() < 0.011, "{}", ev[0].t);
        // A short healthy spell does not clear; a long one does.
        assert!(drive(&mut l, 1.0, 1.5, Isolation::Healthy).is_empty());
        assert!(drive(&mut l, 1.5, 1.6, Isolation::Actuator(3)).is_empty());
        let ev = drive(&mut l, 1.6, 3.0, Isolation::Healthy);
        assert_eq!(ev.len(), 1);
        assert_eq!(ev[0].transition, Transition::Cleared);
        assert!((ev[0].t - 2.6).abs() < 0.011);
    }

    #[test]
    fn kind_change_clears_then_raises() {
        let mut l = AlarmLogic::new(Holds::default());
        drive(&mut l, 0.0, 1.0, Isolation::Actuator(2));
        let ev = drive(&mut l, 1.0, 2.0, Isolation::Unisolated);
        assert_eq!(ev.len(), 2);
        assert_eq!(ev[0].transition, Transition::Cleared);
        assert_eq!(ev[0].kind, AlarmKind::Actuator(2));
        assert_eq!(ev[1].kind, AlarmKind::Unisolated);
    }

    #[test]
    fn brief_interruptions_within_grace_do_not_restart_the_hold() {
        let mut l = AlarmLogic::new(Holds::default());
        let mut raised = None;
        for i in 0..100 {
            let t = i as f64 * 0.01;
            let iso = if i % 5 == 4 {
                Isolation::Inconsistent
            } else {
                Isolation::Actuator(1)
            };
            if !l.update(t, iso, [0.0; 4], [1.0; 4]).is_empty() {
                raised.get_or_insert(t);
            }
        }
        let t = raised.expect("raised despite chatter");
        assert!(t <= 0.21, "{t}");
    }
}
