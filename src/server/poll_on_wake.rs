//! A future in a hot `select!` loop that is polled only once its own wake-up has come.
//!
//! A `select!` polls its branches every time the task wakes, whatever woke it. tokio-util's
//! `cancelled()` takes the token's mutex, and its `Notify`'s, on every poll: a vehicle stream's
//! loop and its actor's polled theirs four times a frame, 5 % of the server's CPU at 5,000
//! streaming vehicles. Wrapped, the future is polled once to register its waker, then only
//! after that waker fired: a poll that finds no wake-up of its own costs two atomic operations.

use futures_util::task::AtomicWaker;
use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::sync::atomic::Ordering::AcqRel;
use std::task::{Context, Poll, Wake, Waker};

/// `inner`, polled only when it has woken the task (and on the first poll).
pub struct PollOnWake<F> {
    inner: F,
    relay: Arc<Relay>,
}

/// The waker `inner` is given: it notes the wake-up, then wakes the task.
struct Relay {
    woken: AtomicBool,
    task: AtomicWaker,
}

impl Wake for Relay {
    fn wake(self: Arc<Self>) {
        self.wake_by_ref();
    }

    fn wake_by_ref(self: &Arc<Self>) {
        self.woken.store(true, std::sync::atomic::Ordering::Release);
        self.task.wake();
    }
}

impl<F: Future + Unpin> PollOnWake<F> {
    /// Pin a `!Unpin` future first (`tokio::pin!`) and wrap the pinned reference.
    pub fn new(inner: F) -> Self {
        let relay = Arc::new(Relay {
            // The first poll polls `inner`, so that it registers.
            woken: AtomicBool::new(true),
            task: AtomicWaker::new(),
        });
        Self { inner, relay }
    }
}

impl<F: Future + Unpin> Future for PollOnWake<F> {
    type Output = F::Output;

    fn poll(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<F::Output> {
        let this = &mut *self;
        // Before the check: a wake-up between the two finds the task's current waker.
        this.relay.task.register(cx.waker());
        if !this.relay.woken.swap(false, AcqRel) {
            return Poll::Pending;
        }
        // Made only here, where it is rare; `inner` keeps a clone while it waits.
        let waker = Waker::from(this.relay.clone());
        Pin::new(&mut this.inner).poll(&mut Context::from_waker(&waker))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Mutex;
    use std::sync::atomic::AtomicUsize;
    use std::sync::atomic::Ordering::SeqCst;
    use tokio_util::sync::CancellationToken;

    /// Counts its polls, keeps the last waker, and is ready once told.
    #[derive(Default)]
    struct Probe {
        polls: AtomicUsize,
        ready: AtomicBool,
        waker: Mutex<Option<Waker>>,
    }

    struct Polled<'a>(&'a Probe);

    impl Future for Polled<'_> {
        type Output = ();
        fn poll(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<()> {
            self.0.polls.fetch_add(1, SeqCst);
            *self.0.waker.lock().unwrap() = Some(cx.waker().clone());
            if self.0.ready.load(SeqCst) {
                Poll::Ready(())
            } else {
                Poll::Pending
            }
        }
    }

    /// A task's waker that counts its wake-ups.
    #[derive(Default)]
    struct Task(AtomicUsize);

    impl Wake for Task {
        fn wake(self: Arc<Self>) {
            self.0.fetch_add(1, SeqCst);
        }
    }

    #[test]
    fn the_inner_future_is_polled_first_and_then_only_after_its_own_wake_up() {
        let probe = Probe::default();
        let task = Arc::new(Task::default());
        let task_waker = Waker::from(task.clone());
        let mut cx = Context::from_waker(&task_waker);
        let mut f = PollOnWake::new(Polled(&probe));
        for _ in 0..5 {
            assert!(Pin::new(&mut f).poll(&mut cx).is_pending());
        }
        assert_eq!(probe.polls.load(SeqCst), 1, "woken by others, not polled");

        probe.ready.store(true, SeqCst);
        assert!(Pin::new(&mut f).poll(&mut cx).is_pending());
        assert_eq!(probe.polls.load(SeqCst), 1, "ready, but it has not woken");

        let inner_waker = probe.waker.lock().unwrap().take().unwrap();
        inner_waker.wake();
        assert_eq!(task.0.load(SeqCst), 1, "its wake-up wakes the task");
        assert!(Pin::new(&mut f).poll(&mut cx).is_ready());
        assert_eq!(probe.polls.load(SeqCst), 2);
    }

    #[test]
    fn a_wake_up_reaches_the_task_that_polled_last() {
        let probe = Probe::default();
        let (first, second) = (Arc::new(Task::default()), Arc::new(Task::default()));
        let mut f = PollOnWake::new(Polled(&probe));
        let w1 = Waker::from(first.clone());
        let w2 = Waker::from(second.clone());
        assert!(
            Pin::new(&mut f)
                .poll(&mut Context::from_waker(&w1))
                .is_pending()
        );
        assert!(
            Pin::new(&mut f)
                .poll(&mut Context::from_waker(&w2))
                .is_pending()
        );
        probe.waker.lock().unwrap().take().unwrap().wake();
        assert_eq!((first.0.load(SeqCst), second.0.load(SeqCst)), (0, 1));
    }

    #[tokio::test]
    async fn a_cancellation_ends_the_wait_in_a_select_that_other_branches_wake() {
        let token = CancellationToken::new();
        let cancelled = token.clone().cancelled_owned();
        tokio::pin!(cancelled);
        let mut cancelled = PollOnWake::new(cancelled);
        let (tx, mut rx) = tokio::sync::mpsc::channel::<u32>(4);
        let sender = tokio::spawn(async move {
            for i in 0..100 {
                tx.send(i).await.unwrap();
                tokio::task::yield_now().await;
            }
            token.cancel();
            // Keeps the channel open: only the cancellation can end the loop.
            std::future::pending::<()>().await;
        });
        let mut received = 0;
        let ended = tokio::time::timeout(std::time::Duration::from_secs(10), async {
            loop {
                tokio::select! {
                    biased;
                    () = &mut cancelled => break,
                    Some(_) = rx.recv() => received += 1,
                }
            }
        })
        .await;
        sender.abort();
        assert!(ended.is_ok(), "the cancellation was missed");
        // The mailbox holds four: the rest were taken while the cancellation was skipped.
        assert!(received >= 96, "{received} received");
    }
}
