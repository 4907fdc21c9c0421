//! Blocking waits and node liveness, shared by both endpoints.
//!
//! Each side has one event service it listens on (`to_learner`, `to_actors`). A sender
//! publishes its sample, then notifies with the event id of the kind it sent. iceoryx2 folds
//! notifications the listener has not drained yet into one, so a stream of chunks costs one
//! wake-up per drain, not one per chunk. The listener is attached once to a `WaitSet`
//! ([`Waiter`]).

use std::time::{Duration, Instant};

use iceoryx2::config::Config;
use iceoryx2::node::{DeadNodeView, NodeView};
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::*;

use crate::error::ProtocolError;
use crate::ids::RunId;

pub(crate) type Svc = ipc::Service;

/// Event ids on the two event services.
pub(crate) mod event_id {
    /// A chunk was published (to_learner).
    pub const CHUNK: usize = 1;
    /// An episode report was published (to_learner).
    pub const REPORT: usize = 2;
    /// A weights snapshot was published (to_actors).
    pub const WEIGHTS: usize = 3;
    /// A control message was published (to_actors).
    pub const CONTROL: usize = 4;
    /// A notifier's node was found dead and cleaned up (both services).
    pub const NOTIFIER_DEAD: usize = 5;
    /// The largest id used.
    pub const MAX: usize = 7;
}

/// What a wait saw.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(crate) struct Woken {
    /// A data notification (chunk, report, weights or control) arrived.
    pub notified: bool,
    /// A peer's notifier was cleaned up as dead.
    pub notifier_died: bool,
}

/// A listener attached once to its own `WaitSet`.
///
/// The attachment guard borrows both the wait-set and the listener, so the three live together
/// here: the two are boxed (their addresses never change, even when the `Waiter` moves) and
/// the guard is declared first, so it is dropped (detached) before either. Attaching once
/// rather than per wait saves two `epoll_ctl` calls per wait (measured: see the bench).
pub(crate) struct Waiter {
    // Drop order is declaration order: the guard goes first.
    guard: WaitSetGuard<'static, 'static, Svc>,
    waitset: Box<WaitSet<Svc>>,
    listener: Box<Listener<Svc>>,
    service: String,
}

impl Waiter {
    pub fn new(listener: Listener<Svc>, service: &str) -> Result<Self, ProtocolError> {
        let waitset = Box::new(
            WaitSetBuilder::new()
                .signal_handling_mode(SignalHandlingMode::Disabled)
                .create::<Svc>()
                .map_err(|e| ProtocolError::ipc(service, "waitset create", e))?,
        );
        let listener = Box::new(listener);
        // SAFETY: the references point into the two boxes, which are owned by the returned
        // `Waiter`, never replaced and never handed out mutably; the guard is dropped before
        // them (field order), so it never outlives what it borrows.
        let (waitset_ref, listener_ref): (&'static WaitSet<Svc>, &'static Listener<Svc>) = unsafe {
            (
                &*(waitset.as_ref() as *const WaitSet<Svc>),
                &*(listener.as_ref() as *const Listener<Svc>),
            )
        };
        let guard = waitset_ref
            .attach_notification(listener_ref)
            .map_err(|e| ProtocolError::ipc(service, "waitset attach", e))?;
        Ok(Self {
            guard,
            waitset,
            listener,
            service: service.to_string(),
        })
    }

    /// Blocks for at most `timeout` until the listener is notified, then drains its events.
    pub fn wait(&self, timeout: Duration) -> Result<Woken, ProtocolError> {
        let mut fired = false;
        let result = self.waitset.wait_and_process_once_with_timeout(
            |attachment| {
                if attachment.has_event_from(&self.guard) {
                    fired = true;
                }
                CallbackProgression::Continue
            },
            timeout,
        );
        // An interrupted wait (a signal such as SIGCHLD) comes back as `Ok(Interrupt)`: a
        // spurious wake-up that the callers' loops absorb.
        if let Err(e) = result {
            return Err(ProtocolError::ipc(&self.service, "waitset wait", e));
        }
        let mut woken = Woken::default();
        if fired {
            self.listener
                .try_wait(|event| {
                    if event.id.as_value() == event_id::NOTIFIER_DEAD {
                        woken.notifier_died = true;
                    } else {
                        woken.notified = true;
                    }
                })
                .map_err(|e| ProtocolError::ipc(&self.service, "listener drain", e))?;
        }
        Ok(woken)
    }
}

/// The nodes of a run, by name.
pub(crate) struct NodeScan {
    /// Names of the alive nodes (a node without readable details has no name and is skipped).
    pub alive: Vec<String>,
    /// Dead nodes, with their names if readable.
    pub dead: Vec<(Option<String>, DeadNodeView<Svc>)>,
}

/// Lists the nodes of the run whose configuration is `config` (the file prefix selects the run).
pub(crate) fn scan_nodes(config: &Config) -> Result<NodeScan, ProtocolError> {
    let mut scan = NodeScan {
        alive: Vec::new(),
        dead: Vec::new(),
    };
    Node::<Svc>::list(config, |state| {
        match state {
            NodeState::Alive(view) => {
                if let Some(details) = view.details() {
                    scan.alive.push(details.name().as_str().to_string());
                }
            }
            NodeState::Dead(view) => {
                let name = view
                    .details()
                    .as_ref()
                    .map(|d| d.name().as_str().to_string());
                scan.dead.push((name, view));
            }
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => {}
        }
        CallbackProgression::Continue
    })
    .map_err(|e| ProtocolError::ipc("node list", "Node::list", e))?;
    Ok(scan)
}

/// True if a node named `name`, created before the node `mine` (by the creation time in the
/// node ids; equal times by the id's value), is alive in the run of `config`: how the later of
/// two actors that took one id in the same instant finds out that it must yield. A listing
/// that fails says `false` (the check before creating the node stands).
pub(crate) fn older_node_alive(config: &Config, name: &str, mine: &iceoryx2::identifiers::UniqueNodeId) -> bool {
    let key = |id: &iceoryx2::identifiers::UniqueNodeId| {
        let t = id.creation_time::<Svc>().map(|t| t.as_duration()).unwrap_or(Duration::MAX);
        (t, id.value())
    };
    let mine_key = key(mine);
    let mut older = false;
    let _ = Node::<Svc>::list(config, |state| {
        if let NodeState::Alive(view) = state
            && view.id() != mine
            && key(view.id()) < mine_key
            && view.details().as_ref().is_some_and(|d| d.name().as_str() == name)
        {
            older = true;
            return CallbackProgression::Stop;
        }
        CallbackProgression::Continue
    });
    older
}

/// True if a node named `name` is alive in the run of `config`. Used inside backpressure
/// handlers, so it allocates nothing per alive node beyond the name comparison.
pub(crate) fn node_alive(config: &Config, name: &str) -> bool {
    let mut alive = false;
    let listed = Node::<Svc>::list(config, |state| {
        if let NodeState::Alive(view) = state
            && let Some(details) = view.details()
            && details.name().as_str() == name
        {
            alive = true;
            return CallbackProgression::Stop;
        }
        CallbackProgression::Continue
    });
    // If the listing itself fails, do not declare the peer dead on that alone.
    listed.is_err() || alive
}

/// The last field of each endpoint, so it is dropped after the node: when no node of the run
/// is left, it removes the run's global management segment. iceoryx2 keeps that one small file
/// (`<prefix><hash>_node.<version>.global_mgmt` in /dev/shm) per file prefix for ever; with a
/// prefix per run it would otherwise leak one file per run.
pub(crate) struct RunDomainGuard {
    pub config: Config,
}

impl Drop for RunDomainGuard {
    fn drop(&mut self) {
        let mut any_node = false;
        let listed = Node::<Svc>::list(&self.config, |_| {
            any_node = true;
            CallbackProgression::Stop
        });
        if listed.is_ok() && !any_node {
            // SAFETY: no node of this run (this file prefix) exists any more, so no process
            // uses the segment; a node created from now on creates a new one.
            let removed =
                unsafe { iceoryx2::testing::remove_global_mgmt_segment::<Svc>(&self.config) };
            if let Err(e) = removed {
                tracing::debug!(error = ?e, "could not remove the run's global management segment");
            }
        }
    }
}

/// Says, every [`LearnerWait::EVERY`], that a wait for run `run_id`'s learner goes on (how long
/// of how long), so that a wait of more than a moment does not read as a hang. Shared by every
/// wait for the learner's services (the run description, the endpoints' services).
pub(crate) struct LearnerWait<'a> {
    run_id: &'a RunId,
    timeout: Duration,
    start: Instant,
    noticed: Instant,
}

impl<'a> LearnerWait<'a> {
    const EVERY: Duration = Duration::from_secs(5);

    pub(crate) fn new(run_id: &'a RunId, timeout: Duration) -> Self {
        let now = Instant::now();
        Self { run_id, timeout, start: now, noticed: now }
    }

    /// Time waited so far.
    pub(crate) fn waited(&self) -> Duration {
        self.start.elapsed()
    }

    /// Whether the wait is over its timeout, after saying so if a notice is due (so that even a
    /// starved process that wakes past its deadline says what it waited for).
    pub(crate) fn over(&mut self) -> bool {
        if self.noticed.elapsed() >= Self::EVERY {
            self.noticed = Instant::now();
            tracing::info!(
                "waiting for the learner of run {} ({:.0} s of {:.0} s)",
                self.run_id,
                self.start.elapsed().as_secs_f64(),
                self.timeout.as_secs_f64()
            );
        }
        self.start.elapsed() >= self.timeout
    }
}

