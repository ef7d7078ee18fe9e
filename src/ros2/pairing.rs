//! Odometry and JointState paired by stamp: one pairing for a bag read whole and for topics
//! that arrive live, in either order.
//!
//! Each Odometry pairs with the JointState of the same stamp, or else the newest one before it
//! within the window: half a sample period (a bag's median interval between Odometry stamps;
//! live, the median of the last [`INTERVALS`] intervals). An Odometry is decided once a
//! JointState at or after its stamp has arrived (so none closer can come, each topic being in
//! order), once [`HOLD`] newer Odometry wait behind it, or when the caller flushes (a bag's
//! end, a silent robot). Decided Odometry leave in stamp order; one at or before the last
//! decided stamp, or a second of one stamp, is dropped.

use super::messages::{Planar, Torques};
use std::collections::VecDeque;

/// Odometry held for their JointState at most: a tenth of a second at 100 Hz.
pub const HOLD: usize = 16;
/// Pose intervals a live window is the median of.
pub const INTERVALS: usize = 15;
/// JointState kept at most (a robot that publishes them alone cannot grow the buffer).
const MAX_TORQUES: usize = 1024;

/// How wide the window is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Window {
    /// A fixed half period, ns (a bag's, known before its first pose is paired).
    Fixed(i64),
    /// Half the median of the recent intervals between Odometry stamps.
    Learned,
}

/// An Odometry decided.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Decided {
    /// With its torques: a sample at `stamp`.
    Paired {
        /// The Odometry's stamp, ns.
        stamp: i64,
        /// `[x, y, θ, θ̇]`.
        y: [f64; 4],
        /// The paired JointState's efforts.
        tau: [f64; 4],
    },
    /// No JointState of its stamp or within the window before it.
    Unpaired {
        /// The Odometry's stamp, ns.
        stamp: i64,
    },
}

/// What became of a message offered.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Offered {
    /// Held until its Odometry is decided.
    Held,
    /// A second message of a stamp already held or decided: dropped.
    Duplicate,
    /// Older than what is already decided: dropped.
    Late,
}

/// The pairing of one robot's two topics.
#[derive(Debug, Clone)]
pub struct Pairing {
    window: Window,
    /// Sorted by stamp.
    torques: VecDeque<Torques>,
    /// Waiting, sorted by stamp.
    poses: VecDeque<Planar>,
    /// Recent positive intervals between successive Odometry stamps, ns.
    intervals: VecDeque<i64>,
    newest_pose: Option<i64>,
    decided: Option<i64>,
}

impl Pairing {
    /// An empty pairing.
    pub fn new(window: Window) -> Self {
        Self {
            window,
            torques: VecDeque::new(),
            poses: VecDeque::new(),
            intervals: VecDeque::with_capacity(INTERVALS),
            newest_pose: None,
            decided: None,
        }
    }

    /// Odometry waiting to be decided.
    pub fn waiting(&self) -> usize {
        self.poses.len()
    }

    /// The window, ns; `None` while a live pairing has seen fewer than two Odometry stamps.
    pub fn window(&self) -> Option<i64> {
        match self.window {
            Window::Fixed(w) => Some(w),
            Window::Learned => {
                let mut v: Vec<i64> = self.intervals.iter().copied().collect();
                v.sort_unstable();
                v.get(v.len() / 2).map(|d| d / 2)
            }
        }
    }

    /// Takes an Odometry.
    pub fn offer_pose(&mut self, p: Planar) -> Offered {
        match self.decided {
            Some(d) if p.stamp == d => return Offered::Duplicate,
            Some(d) if p.stamp < d => return Offered::Late,
            _ => {}
        }
        let at = self.poses.partition_point(|q| q.stamp < p.stamp);
        if self.poses.get(at).is_some_and(|q| q.stamp == p.stamp) {
            return Offered::Duplicate;
        }
        self.poses.insert(at, p);
        if let Some(prev) = self.newest_pose.filter(|&n| p.stamp > n) {
            if self.intervals.len() == INTERVALS {
                self.intervals.pop_front();
            }
            self.intervals.push_back(p.stamp - prev);
        }
        self.newest_pose = Some(self.newest_pose.map_or(p.stamp, |n| n.max(p.stamp)));
        Offered::Held
    }

    /// Takes a JointState's torques.
    pub fn offer_torques(&mut self, t: Torques) -> Offered {
        let at = self.torques.partition_point(|q| q.stamp < t.stamp);
        if self.torques.get(at).is_some_and(|q| q.stamp == t.stamp) {
            return Offered::Duplicate;
        }
        if let (Some(d), Some(w)) = (self.decided, self.window())
            && t.stamp < d - w
        {
            return Offered::Late;
        }
        self.torques.insert(at, t);
        if self.torques.len() > MAX_TORQUES {
            self.torques.pop_front();
        }
        Offered::Held
    }

    /// Decides every Odometry that can be, oldest first, into `out`.
    pub fn decide(&mut self, out: &mut Vec<Decided>) {
        let Some(window) = self.window() else {
            return;
        };
        while let Some(p) = self.poses.front() {
            let answered = self.torques.back().is_some_and(|t| t.stamp >= p.stamp);
            if !answered && self.poses.len() <= HOLD {
                break;
            }
            self.decide_front(window, out);
        }
    }

    /// Decides every Odometry waiting, with what has arrived.
    pub fn flush(&mut self, out: &mut Vec<Decided>) {
        let window = self.window().unwrap_or(0);
        while !self.poses.is_empty() {
            self.decide_front(window, out);
        }
    }

    fn decide_front(&mut self, window: i64, out: &mut Vec<Decided>) {
        let Some(p) = self.poses.pop_front() else {
            return;
        };
        // The newest torques at or before this stamp.
        let newest = self.torques.partition_point(|t| t.stamp <= p.stamp);
        let paired = newest
            .checked_sub(1)
            .map(|i| self.torques[i])
            .filter(|t| p.stamp - t.stamp <= window);
        out.push(match paired {
            Some(t) => Decided::Paired {
                stamp: p.stamp,
                y: p.y,
                tau: t.tau,
            },
            None => Decided::Unpaired { stamp: p.stamp },
        });
        self.decided = Some(p.stamp);
        // No later Odometry can pair with torques older than one window before this one.
        while self
            .torques
            .front()
            .is_some_and(|t| t.stamp < p.stamp - window)
        {
            self.torques.pop_front();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: i64 = 1_000_000;

    fn pose(ms: i64) -> Planar {
        Planar {
            stamp: ms * MS,
            y: [ms as f64, 0.0, 0.0, 0.0],
        }
    }

    fn torques(ms: i64, v: f64) -> Torques {
        Torques {
            stamp: ms * MS,
            tau: [v; 4],
        }
    }

    fn stamps(out: &[Decided]) -> Vec<(i64, Option<f64>)> {
        out.iter()
            .map(|d| match d {
                Decided::Paired { stamp, tau, .. } => (stamp / MS, Some(tau[0])),
                Decided::Unpaired { stamp } => (stamp / MS, None),
            })
            .collect()
    }

    #[test]
    fn either_topic_may_arrive_first() {
        // A 10 ms period; the JointState of 20 ms comes before its Odometry, that of 30 ms
        // after it, and that of 40 ms after the Odometry of 50 ms.
        let mut p = Pairing::new(Window::Learned);
        let mut out = Vec::new();
        p.offer_pose(pose(0));
        p.offer_torques(torques(0, 0.0));
        p.offer_pose(pose(10));
        p.offer_torques(torques(10, 1.0));
        p.offer_torques(torques(20, 2.0));
        p.offer_pose(pose(20));
        p.offer_pose(pose(30));
        p.decide(&mut out);
        assert_eq!(
            stamps(&out),
            [(0, Some(0.0)), (10, Some(1.0)), (20, Some(2.0))]
        );
        p.offer_torques(torques(30, 3.0));
        p.offer_pose(pose(40));
        p.offer_pose(pose(50));
        p.decide(&mut out);
        assert_eq!(out.len(), 4, "30 decided, 40 waits for its torques");
        p.offer_torques(torques(40, 4.0));
        p.offer_torques(torques(50, 5.0));
        p.decide(&mut out);
        assert_eq!(
            stamps(&out)[3..],
            [(30, Some(3.0)), (40, Some(4.0)), (50, Some(5.0))]
        );
    }

    #[test]
    fn duplicates_and_late_messages_are_dropped_and_decided_ones_leave_in_order() {
        let mut p = Pairing::new(Window::Fixed(5 * MS));
        let mut out = Vec::new();
        assert_eq!(p.offer_pose(pose(10)), Offered::Held);
        assert_eq!(p.offer_pose(pose(10)), Offered::Duplicate);
        assert_eq!(p.offer_torques(torques(10, 1.0)), Offered::Held);
        assert_eq!(p.offer_torques(torques(10, 9.0)), Offered::Duplicate);
        p.decide(&mut out);
        assert_eq!(stamps(&out), [(10, Some(1.0))]);
        assert_eq!(p.offer_pose(pose(10)), Offered::Duplicate);
        assert_eq!(p.offer_pose(pose(0)), Offered::Late);
        assert_eq!(p.offer_torques(torques(2, 0.0)), Offered::Late);
        assert_eq!(p.waiting(), 0);
    }

    #[test]
    fn an_odometry_without_torques_is_decided_once_the_hold_is_full() {
        let mut p = Pairing::new(Window::Learned);
        let mut out = Vec::new();
        for k in 0..=HOLD as i64 {
            p.offer_pose(pose(10 * k));
            p.decide(&mut out);
        }
        // HOLD + 1 waiting: the oldest is decided, unpaired.
        assert_eq!(stamps(&out), [(0, None)]);
        assert_eq!(p.window(), Some(5 * MS));
        p.flush(&mut out);
        assert_eq!(out.len(), HOLD + 1);
        assert_eq!(p.waiting(), 0);
    }

    #[test]
    fn a_live_window_is_half_the_median_interval() {
        let mut p = Pairing::new(Window::Learned);
        assert_eq!(p.window(), None);
        for ms in [0, 10, 20, 50, 60] {
            p.offer_pose(pose(ms));
        }
        // Intervals 10, 10, 30, 10: the median is 10.
        assert_eq!(p.window(), Some(5 * MS));
        // A torque 6 ms old does not pair; one 5 ms old does.
        let mut out = Vec::new();
        p.offer_torques(torques(54, 1.0));
        p.offer_torques(torques(61, 2.0));
        p.flush(&mut out);
        assert_eq!(
            stamps(&out),
            [(0, None), (10, None), (20, None), (50, None), (60, None)]
        );
        let mut p = Pairing::new(Window::Learned);
        for ms in [0, 10, 20] {
            p.offer_pose(pose(ms));
        }
        p.offer_torques(torques(15, 1.0));
        p.offer_torques(torques(25, 2.0));
        let mut out = Vec::new();
        p.decide(&mut out);
        assert_eq!(stamps(&out), [(0, None), (10, None), (20, Some(1.0))]);
    }
}
