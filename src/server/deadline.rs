//! Timers for "nothing has happened for a while" (an idle ack, a stale vehicle): set once, and
//! moved on only when they fire early, instead of reset on every event, which is a timer-wheel
//! update per frame.

use std::pin::Pin;
use tokio::time::{Instant, Sleep};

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

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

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
