//! Timers for "nothing has happened for a while" (an idle ack, a stale vehicle): set once, and
//! moved on only when they fire early, instead of reset on every event, which is a timer-wheel
//! update per frame; how long "a while" is for a stream's idle ack ([`IdleWait`]); and
//! [`every`], the loop of what is read again on a schedule.

use std::pin::Pin;
use std::time::Duration;
use tokio::time::{Instant, Sleep};
use tokio_util::sync::CancellationToken;

/// Called when `timer` has fired: whether `due` (the last event plus the wait) has passed. If
/// it has not, the timer is moved on to `due` and the caller waits again.
pub fn passed_or_rearm(timer: Pin<&mut Sleep>, due: Instant) -> bool {
    if Instant::now() < due {
        timer.reset(due);
        false
    } else {
        true
    }
}

/// How long a stream waits after its last frame before it acks the frames still pending: a
/// base wait, or twice the interval between its last two frames when that is longer, up to a
/// cap; the cap after the first frame, whose interval is not known yet. With the base alone, a
/// vehicle whose frames come about as far apart as the base wait (20-sample frames at 100 Hz:
/// 200 ms) would have the idle ack fire between two frames of steady streaming, every group
/// split and each split ack reported an interval late; and at the base after the first frame,
/// half of 10,000 such vehicles had their first frame acked alone, 200 ms late, which was the
/// run's p99.
#[derive(Debug, Clone, Copy)]
pub struct IdleWait {
    last: Option<Instant>,
    wait: Duration,
}

impl IdleWait {
    /// The shortest wait.
    pub const BASE: Duration = Duration::from_millis(200);
    /// The longest.
    pub const MAX: Duration = Duration::from_secs(1);

    /// No frame yet.
    pub fn new() -> Self {
        Self {
            last: None,
            wait: Self::MAX,
        }
    }

    /// A frame arrived at `now`.
    pub fn frame(&mut self, now: Instant) {
        if let Some(prev) = self.last {
            self.wait = (2 * now.saturating_duration_since(prev)).clamp(Self::BASE, Self::MAX);
        }
        self.last = Some(now);
    }

    /// When the pending frames are acked if no frame follows the last (now, before any).
    pub fn due(&self) -> Instant {
        self.last.map_or_else(Instant::now, |t| t + self.wait)
    }
}

impl Default for IdleWait {
    fn default() -> Self {
        Self::new()
    }
}

/// Runs `round` once every `period` (the first after one period) until `cancel`: what is read
/// again on a schedule (tokens, silences, service states). A slow round delays the next.
pub async fn every<F, Fut>(period: Duration, cancel: &CancellationToken, mut round: F)
where
    F: FnMut() -> Fut,
    Fut: Future<Output = ()>,
{
    let mut tick = tokio::time::interval(period);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    tick.tick().await;
    loop {
        tokio::select! {
            _ = tick.tick() => {}
            _ = cancel.cancelled() => break,
        }
        round().await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_idle_wait_is_twice_the_last_interval_within_its_bounds() {
        let t0 = Instant::now();
        let ms = Duration::from_millis;
        let mut w = IdleWait::new();
        w.frame(t0);
        assert_eq!(w.due(), t0 + IdleWait::MAX, "one frame: the cap");
        // Frames 10 ms apart: still the base wait.
        w.frame(t0 + ms(10));
        assert_eq!(w.due(), t0 + ms(10) + IdleWait::BASE);
        // 300 ms apart: 600 ms.
        w.frame(t0 + ms(310));
        assert_eq!(w.due(), t0 + ms(310) + ms(600));
        // 5 s apart: the cap.
        w.frame(t0 + ms(5310));
        assert_eq!(w.due(), t0 + ms(5310) + IdleWait::MAX);
        // Faster again: down with the next interval.
        w.frame(t0 + ms(5320));
        assert_eq!(w.due(), t0 + ms(5320) + IdleWait::BASE);
    }

    #[tokio::test]
    async fn an_early_timer_moves_on_and_a_late_one_passes() {
        let before = Instant::now();
        let timer = tokio::time::sleep(Duration::ZERO);
        tokio::pin!(timer);
        let due = Instant::now() + Duration::from_secs(60);
        assert!(!passed_or_rearm(timer.as_mut(), due));
        assert_eq!(timer.deadline(), due);
        assert!(passed_or_rearm(timer.as_mut(), before));
        assert_eq!(
            timer.deadline(),
            due,
            "a passed deadline leaves the timer alone"
        );
    }
}
