//! The flight recorder: each vehicle's recent residuals, thresholds and pose, so that every
//! alarm keeps what led up to it and what followed ([`Trace`]: [`BEFORE`] s before the raise
//! and [`AFTER`] s after), and so that a chart can start full.
//!
//! Points are kept at most [`RATE`] Hz of vehicle time, in `f32`, in a ring allocated to its
//! exact length on the first point: 4 kB a streaming vehicle, whatever it streams at (at
//! 10,000 vehicles the ring is the largest part of a vehicle's memory). The ring holds one
//! threshold a point: the detector's scheduled thresholds are the same for all four observers,
//! and only configured per-observer ones differ, which are kept beside the ring.

use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// Seconds of vehicle time kept before a raise.
pub const BEFORE: f64 = 10.0;
/// Seconds of vehicle time added after it.
pub const AFTER: f64 = 5.0;
/// Points a second, at most.
pub const RATE: f64 = 10.0;
/// The ring's length: [`BEFORE`] s at [`RATE`] Hz, and one more.
const CAPACITY: usize = (BEFORE * RATE) as usize + 1;

/// One instant of a vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct TracePoint {
    /// Vehicle time, s.
    pub t: f64,
    /// Filtered residuals r_j.
    pub residuals: [f32; 4],
    /// Thresholds δ_j.
    pub thresholds: [f32; 4],
    /// `[x, y, θ]`, m, m, rad.
    pub pose: [f32; 3],
}

/// The residuals around one alarm.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Trace {
    /// Vehicle time of the raise, s.
    pub raised_t: f64,
    /// Whether the [`AFTER`] s after the raise are in: false until they have passed (or when
    /// the vehicle stopped streaming first).
    pub complete: bool,
    /// In time order: from [`BEFORE`] s before the raise to [`AFTER`] s after it.
    pub points: Vec<TracePoint>,
}

/// A raise whose after-part is still being recorded.
#[derive(Debug, Clone, PartialEq)]
pub struct Pending {
    /// What the alarm is about.
    pub kind: crate::alarm::AlarmKind,
    /// The trace so far.
    pub trace: Trace,
}

/// A [`TracePoint`] as the ring keeps it: 40 bytes instead of 56.
#[derive(Debug, Clone, Copy)]
struct Stored {
    t: f64,
    residuals: [f32; 4],
    pose: [f32; 3],
    /// The four thresholds' one value, or NaN when they differ (or are NaN): then they are
    /// the next entry of [`Recorder::distinct`].
    threshold: f32,
}

impl Stored {
    /// `p` as kept, and its four thresholds when they are not one value.
    fn of(p: &TracePoint) -> (Self, Option<[f32; 4]>) {
        let [first, ..] = p.thresholds;
        let uniform =
            !first.is_nan() && p.thresholds.iter().all(|d| d.to_bits() == first.to_bits());
        let stored = Self {
            t: p.t,
            residuals: p.residuals,
            pose: p.pose,
            threshold: if uniform { first } else { f32::NAN },
        };
        (stored, (!uniform).then_some(p.thresholds))
    }

    fn uniform(&self) -> bool {
        !self.threshold.is_nan()
    }

    /// The point again, with its four thresholds (`distinct`'s entry when not uniform).
    fn point(&self, distinct: impl FnOnce() -> [f32; 4]) -> TracePoint {
        TracePoint {
            t: self.t,
            residuals: self.residuals,
            thresholds: if self.uniform() {
                [self.threshold; 4]
            } else {
                distinct()
            },
            pose: self.pose,
        }
    }
}

/// A vehicle's recent points, decimated to [`RATE`].
#[derive(Debug, Clone, Default)]
pub struct Recorder {
    ring: VecDeque<Stored>,
    /// The thresholds of the ring's points whose four differ, in the ring's order: empty
    /// (unallocated) unless the thresholds are configured per observer.
    distinct: VecDeque<[f32; 4]>,
    /// Raises still recording their after-part.
    pending: Vec<Pending>,
}

impl Recorder {
    /// Whether a sample at vehicle time `t` makes a point: at most [`RATE`] a second, so that
    /// the caller builds one for one sample in ten at 100 Hz.
    #[inline]
    pub fn due(&self, t: f64) -> bool {
        self.ring
            .back()
            .is_none_or(|last| t - last.t >= 1.0 / RATE - 1e-9 || t < last.t)
    }

    /// Records one sample's point (if [`RATE`] allows it) and returns the traces whose
    /// after-part is now complete.
    pub fn push(&mut self, p: TracePoint) -> Vec<Pending> {
        if !self.due(p.t) {
            return Vec::new();
        }
        if p.t < self.ring.back().map_or(p.t, |l| l.t) {
            // A clock reset: the old points belong to another time line.
            self.ring.clear();
            self.distinct.clear();
        }
        if self.ring.len() == CAPACITY {
            if self.ring.pop_front().is_some_and(|old| !old.uniform()) {
                self.distinct.pop_front();
            }
        } else if self.ring.capacity() == 0 {
            // Exactly the ring: growing by doubling would keep room for 128 points to hold 101.
            self.ring.reserve_exact(CAPACITY);
        }
        let (stored, distinct) = Stored::of(&p);
        self.distinct.extend(distinct);
        self.ring.push_back(stored);
        for pending in &mut self.pending {
            pending.trace.points.push(p);
        }
        self.pending
            .extract_if(.., |q| p.t >= q.trace.raised_t + AFTER)
            .map(|mut q| {
                q.trace.complete = true;
                q
            })
            .collect()
    }

    /// An alarm raised at `t`: its trace so far (the [`BEFORE`] s up to now), which goes on
    /// recording until [`AFTER`] s have passed.
    pub fn raised(&mut self, kind: crate::alarm::AlarmKind, t: f64) -> Trace {
        let trace = Trace {
            raised_t: t,
            complete: false,
            points: self.since(t - BEFORE),
        };
        self.pending.push(Pending {
            kind,
            trace: trace.clone(),
        });
        trace
    }

    /// The points after `t`, in time order.
    pub fn since(&self, t: f64) -> Vec<TracePoint> {
        // One entry of `distinct` for each point that is not uniform, in order: the ring and
        // `distinct` are pushed and popped together.
        let mut distinct = self.distinct.iter().copied();
        self.ring
            .iter()
            .map(|p| p.point(|| distinct.next().unwrap_or([f32::NAN; 4])))
            .filter(|p| p.t >= t)
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::alarm::AlarmKind;

    fn point(t: f64) -> TracePoint {
        TracePoint {
            t,
            residuals: [t as f32; 4],
            thresholds: [1.0; 4],
            pose: [0.0; 3],
        }
    }

    #[test]
    fn a_trace_holds_ten_seconds_before_and_five_after_at_ten_hertz() {
        let mut r = Recorder::default();
        let mut done = Vec::new();
        let mut trace = None;
        // 100 Hz for 30 s, an alarm at t = 20 s.
        for k in 0..=3000 {
            let t = k as f64 * 0.01;
            done.extend(r.push(point(t)));
            if k == 2000 {
                trace = Some(r.raised(AlarmKind::Actuator(2), t));
            }
        }
        let before = trace.unwrap();
        assert!(!before.complete);
        assert_eq!(before.points.len(), 101, "10 s at 10 Hz, both ends");
        assert!((before.points[0].t - 10.0).abs() < 1e-9);
        assert_eq!(done.len(), 1);
        let full = &done[0].trace;
        assert!(full.complete && done[0].kind == AlarmKind::Actuator(2));
        assert_eq!(full.points.len(), 151, "10 s before and 5 s after");
        assert!((full.points.last().unwrap().t - 25.0).abs() < 1e-9);
        assert!(full.points.windows(2).all(|w| w[1].t > w[0].t));
        assert_eq!(r.ring.len(), CAPACITY);
        assert_eq!(r.ring.capacity(), CAPACITY, "no room beyond the ring");
    }

    #[test]
    fn thresholds_that_differ_between_observers_come_back_as_recorded() {
        assert_eq!(size_of::<Stored>(), 40);
        let bits = |p: &TracePoint| (p.t.to_bits(), p.thresholds.map(f32::to_bits));
        let mut r = Recorder::default();
        let mut pushed = Vec::new();
        // Uniform and per-observer thresholds interleaved, NaN and signed zeros among them, and
        // the ring wrapping over twice: every point comes back as pushed, bit for bit.
        for k in 0..300 {
            let mut p = point(k as f64 * 0.1);
            p.thresholds = match k % 4 {
                0 => [0.5; 4],
                1 => [0.1, 0.2, 0.3, k as f32],
                2 => [f32::NAN; 4],
                _ => [0.0, 0.0, 0.0, -0.0],
            };
            r.push(p);
            pushed.push(p);
        }
        let kept = &pushed[pushed.len() - CAPACITY..];
        let got = r.since(f64::NEG_INFINITY);
        assert_eq!(
            got.iter().map(bits).collect::<Vec<_>>(),
            kept.iter().map(bits).collect::<Vec<_>>()
        );
        let later: Vec<_> = kept.iter().filter(|p| p.t >= 25.0).map(bits).collect();
        assert_eq!(r.since(25.0).iter().map(bits).collect::<Vec<_>>(), later);
        // Only the points whose four thresholds differ (or are NaN) are kept beside the ring.
        assert_eq!(
            r.distinct.len(),
            kept.iter().filter(|p| p.thresholds != [0.5; 4]).count()
        );
        // A clock reset drops both.
        r.push(point(0.0));
        assert_eq!(r.since(f64::NEG_INFINITY), vec![point(0.0)]);
        assert!(r.distinct.is_empty());
    }

    #[test]
    fn a_clock_reset_starts_the_ring_afresh() {
        let mut r = Recorder::default();
        for k in 0..100 {
            r.push(point(100.0 + k as f64 * 0.1));
        }
        r.push(point(0.0));
        assert_eq!(r.since(f64::NEG_INFINITY), vec![point(0.0)]);
    }
}
