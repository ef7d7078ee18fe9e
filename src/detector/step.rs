//! What one sample produced, laid out to be cheap to move: two vectors of numbers and one word.
//!
//! A caller that moves a [`Step`] (out of the `Result`, into a message, through
//! `black_box`) reads it back in 8- to 32-byte pieces right after [`super::Detector::push`]
//! wrote it. A piece that spans two of the writer's stores cannot be forwarded from them and
//! waits for both to reach the cache: with the signature, the armed flag, the restart and the
//! events as separate bytes, that wait was an eighth of a sample's time
//! (`cargo bench --bench detector`, perf). So the residuals and the thresholds are each one
//! 32-byte store, and everything else is one 64-bit word.

use super::Restart;
use super::decision::Events;
use std::num::NonZeroU64;

/// What one sample produced.
#[derive(Clone, Copy, PartialEq)]
#[repr(C)]
pub struct Step {
    /// Filtered residuals r_j (γ_j when `residual_filter` is 0); zero on the sample that
    /// (re)starts the bank.
    pub residuals: [f64; 4],
    /// The thresholds δ_j the residuals were compared with.
    pub thresholds: [f64; 4],
    outcome: Outcome,
}

/// The signature (bits 0-3), armed (bit 4), the restart (bits 5-7, 0 for none), the
/// events ([`Events::packed`], bits 8-31) and resized (bit 32); bit 63 is always set, so that the word is never
/// zero and `Result<Step, _>` needs no tag of its own.
#[derive(Clone, Copy, PartialEq, Eq)]
struct Outcome(NonZeroU64);

const SET: NonZeroU64 = NonZeroU64::new(1 << 63).unwrap();
/// In their order of declaration, so that a restart's code is `1 + r as u64`.
const RESTARTS: [Restart; 4] = [
    Restart::Start,
    Restart::Gap,
    Restart::ClockReset,
    Restart::Healed,
];

impl Step {
    /// A step with the signature's bit j `r_j > δ_j`.
    #[inline(always)]
    pub(super) fn new(
        residuals: [f64; 4],
        thresholds: [f64; 4],
        signature: u8,
        armed: bool,
        events: &Events,
        restart: Option<Restart>,
        resized: bool,
    ) -> Self {
        let restart = restart.map_or(0, |r| 1 + r as u64);
        let word = u64::from(signature & 0xf)
            | u64::from(armed) << 4
            | restart << 5
            | u64::from(events.packed()) << 8
            | u64::from(resized) << 32;
        Self {
            residuals,
            thresholds,
            outcome: Outcome(SET | word),
        }
    }

    fn word(&self) -> u64 {
        self.outcome.0.get()
    }

    /// `r_j > δ_j`.
    pub fn signature(&self) -> [bool; 4] {
        let w = self.word();
        std::array::from_fn(|j| w >> j & 1 == 1)
    }

    /// Whether alarms can be raised (the bank has settled since its last start).
    pub fn armed(&self) -> bool {
        self.word() >> 4 & 1 == 1
    }

    /// The bank started afresh on this sample, and why.
    pub fn restart(&self) -> Option<Restart> {
        let code = (self.word() >> 5 & 7) as usize;
        code.checked_sub(1).and_then(|k| RESTARTS.get(k).copied())
    }

    /// The alarm transitions this sample caused, the sample's time `t` theirs.
    pub fn events(&self, t: f64) -> Events {
        Events::unpacked(
            (self.word() >> 8) as u32,
            t,
            self.residuals,
            self.thresholds,
        )
    }

    /// Whether this sample's review changed the size of an active alarm's fault
    /// ([`super::Detector::resized`] says which).
    pub fn resized(&self) -> bool {
        self.word() >> 32 & 1 == 1
    }

    /// Whether this sample caused any alarm transition (the events' count is in their bits
    /// 0-1).
    pub fn has_events(&self) -> bool {
        self.word() >> 8 & 3 != 0
    }
}

impl std::fmt::Debug for Step {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Step")
            .field("residuals", &self.residuals)
            .field("thresholds", &self.thresholds)
            .field("signature", &self.signature())
            .field("armed", &self.armed())
            .field(
                "events",
                &self
                    .events(f64::NAN)
                    .iter()
                    .map(|e| (e.transition, e.kind))
                    .collect::<Vec<_>>(),
            )
            .field("restart", &self.restart())
            .finish()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::alarm::AlarmKind;
    use crate::detector::decision::Transition;

    #[test]
    fn the_word_gives_back_what_went_in() {
        let kinds = [
            AlarmKind::Actuator(1),
            AlarmKind::Actuator(4),
            AlarmKind::Unisolated,
            AlarmKind::Stale,
        ];
        let (r, d) = ([0.1, 0.2, 0.3, 0.4], [0.5; 4]);
        for restart in [
            None,
            Some(Restart::Start),
            Some(Restart::Gap),
            Some(Restart::ClockReset),
            Some(Restart::Healed),
        ] {
            for mask in 0..16u8 {
                for (n, (a, b)) in kinds.iter().zip(kinds.iter().rev()).enumerate() {
                    let mut events = Events::none();
                    if n > 0 {
                        events.push(Transition::Cleared, *a);
                    }
                    if n > 1 {
                        events.push(Transition::Raised, *b);
                    }
                    let armed = mask % 3 == 0;
                    let resized = mask % 5 == 1;
                    let step = Step::new(r, d, mask, armed, &events, restart, resized);
                    assert_eq!(step.resized(), resized);
                    assert_eq!(
                        step.signature(),
                        std::array::from_fn(|j| mask >> j & 1 == 1)
                    );
                    assert_eq!(step.armed(), armed);
                    assert_eq!(step.restart(), restart);
                    let kinds = |e: &Events| -> Vec<_> {
                        e.iter()
                            .map(|e| (e.transition, e.kind, e.t, e.residuals, e.thresholds))
                            .collect()
                    };
                    let got = step.events(2.5);
                    let want: Vec<_> = kinds(&events)
                        .into_iter()
                        .map(|(tr, k, _, _, _)| (tr, k, 2.5, r, d))
                        .collect();
                    assert_eq!(kinds(&got), want);
                    assert_eq!(step.has_events(), !want.is_empty());
                }
            }
        }
    }

    #[test]
    fn a_step_and_its_result_are_two_vectors_and_a_word() {
        assert_eq!(size_of::<Step>(), 72);
        assert_eq!(size_of::<Result<Step, crate::detector::SampleError>>(), 72);
    }
}
