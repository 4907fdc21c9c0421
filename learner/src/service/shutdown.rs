//! The request to end a run, from outside the library: the learner binary's signal handlers
//! (`learner/src/main.rs`), or any program that calls [`super::run`] and wants it to stop.
//!
//! Two levels, raised in order and never lowered: [`Shutdown::stop`] (finish the run: the
//! training thread stops at its next check, the final checkpoint is written, the actors are
//! told to shut down and the summary is marked `stopped_early`) and [`Shutdown::force`] (end at
//! once: the actor processes are killed and [`super::run`] returns [`Forced`] without waiting
//! for the training thread, the checkpoint writer or the services; the next learner of the
//! same run cleans up the services as a dead node's).

use std::sync::Arc;

use tokio::sync::watch;

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Level {
    Running,
    Stop,
    Force,
}

/// A cloneable handle: every clone raises and sees the same request.
#[derive(Debug, Clone)]
pub struct Shutdown {
    level: Arc<watch::Sender<Level>>,
}

impl Default for Shutdown {
    fn default() -> Self {
        Self::new()
    }
}

impl Shutdown {
    /// A handle with nothing requested.
    pub fn new() -> Self {
        Self { level: Arc::new(watch::Sender::new(Level::Running)) }
    }

    /// Asks the run to finish cleanly (what a first Ctrl-C or a SIGTERM does).
    pub fn stop(&self) {
        self.raise(Level::Stop);
    }

    /// Asks the run to end at once, without a clean shutdown (what a second Ctrl-C does).
    pub fn force(&self) {
        self.raise(Level::Force);
    }

    fn raise(&self, to: Level) {
        self.level.send_if_modified(|level| {
            let raised = *level < to;
            if raised {
                *level = to;
            }
            raised
        });
    }

    /// Whether a stop (or a forced end) has been asked for.
    pub fn is_set(&self) -> bool {
        *self.level.borrow() >= Level::Stop
    }

    /// Whether a forced end has been asked for.
    pub fn is_forced(&self) -> bool {
        *self.level.borrow() >= Level::Force
    }

    /// Resolves once a stop (or a forced end) has been asked for.
    pub async fn stopped(&self) {
        self.reached(Level::Stop).await;
    }

    /// Resolves once a forced end has been asked for.
    pub async fn forced(&self) {
        self.reached(Level::Force).await;
    }

    async fn reached(&self, level: Level) {
        let mut rx = self.level.subscribe();
        // The sender lives in `self`, so the channel cannot close while this waits.
        let _ = rx.wait_for(|l| *l >= level).await;
    }
}

/// The error [`super::run`] returns when [`Shutdown::force`] ended it: the run was not shut
/// down cleanly (no final checkpoint, no summary; the newest periodic checkpoint is what
/// `--resume` continues from). The learner binary exits with status 130 on it.
#[derive(Debug, thiserror::Error)]
#[error("interrupted twice: stopped without a clean shutdown")]
pub struct Forced;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn levels_rise_in_order_and_are_seen_by_every_clone() {
        let a = Shutdown::new();
        let b = a.clone();
        assert!(!b.is_set() && !b.is_forced());
        a.stop();
        assert!(b.is_set() && !b.is_forced());
        b.force();
        a.stop();
        assert!(a.is_set() && a.is_forced());
    }

    #[test]
    fn waiters_wake_on_their_level_even_when_raised_before_they_wait() {
        let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
        let s = Shutdown::new();
        rt.block_on(async {
            let waiter = {
                let s = s.clone();
                tokio::spawn(async move { s.stopped().await })
            };
            tokio::task::yield_now().await;
            s.stop();
            waiter.await.unwrap();
            // Already raised: resolves at once.
            s.stopped().await;
            let forced = tokio::time::timeout(std::time::Duration::from_millis(50), s.forced()).await;
            assert!(forced.is_err(), "a stop is not a forced end");
            s.force();
            s.forced().await;
        });
    }
}
