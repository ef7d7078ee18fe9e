//! The flight recorder: each vehicle's recent residuals, thresholds and pose, so that every
//! alarm keeps what led up to it and what followed ([`Trace`]: [`BEFORE`] s before the raise
//! and [`AFTER`] s after), and so that a chart can start full.
//!
//! Points are kept at most [`RATE`] Hz of vehicle time, in `f32`, in a ring allocated to its
//! exact length on the first point: 5.7 kB a streaming vehicle, whatever it streams at (at
//! 10,000 vehicles the ring is the largest part of a vehicle's memory).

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

/// A vehicle's recent points, decimated to [`RATE`].
#[derive(Debug, Clone, Default)]
pub struct Recorder {
    ring: VecDeque<TracePoint>,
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
        }
        if self.ring.len() == CAPACITY {
            self.ring.pop_front();
        } else if self.ring.capacity() == 0 {
            // Exactly the ring: growing by doubling would keep room for 128 points to hold 101.
            self.ring.reserve_exact(CAPACITY);
        }
        self.ring.push_back(p);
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
        self.ring.iter().filter(|p| p.t >= t).copied().collect()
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
    fn a_clock_reset_starts_the_ring_afresh() {
        let mut r = Recorder::default();
        for k in 0..100 {
            r.push(point(100.0 + k as f64 * 0.1));
        }
        r.push(point(0.0));
        assert_eq!(r.since(f64::NEG_INFINITY), vec![point(0.0)]);
    }
}
