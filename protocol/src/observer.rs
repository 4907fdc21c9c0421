//! A run's third party: a process on the learner's host that reads what the learner publishes
//! (weights snapshots, control) and sees which actors are alive, without being an actor. The
//! Zenoh bridge (`bridge/`) is its user: it carries these to actors on other hosts.
//!
//! Also [`ActorIdHold`]: an iceoryx2 node named like an actor, which keeps a hand-started actor
//! of this host from taking an id that an actor on another host already has.
//!
//! # Deviations and decisions
//! - The observer's node is named `observer-<pid>`: the learner counts only `actor-<id>` nodes
//!   as actors, so an observer never shows up in the run's membership.
//! - Snapshots and control are received by the rules an actor receives them by
//!   ([`crate::downlink`]): the newest valid snapshot newer than the last one handed on
//!   (protocol version, run tag, latent size, layout id and length of the run description's
//!   layout checked), the newest valid control state with a new `seq`.

use std::collections::BTreeSet;
use std::time::Duration;

use iceoryx2::config::Config;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;

use crate::downlink::Downlink;
use crate::error::ProtocolError;
use crate::ids::{ActorId, RunId};
use crate::messages::ControlMessage;
use crate::names::{self, LEARNER_NODE_NAME, Side};
use crate::validate::RejectionCounts;
use crate::wake::{self, Svc};
use crate::weights::{WeightsHeader, WeightsSpec};

/// A weights snapshot as an observer received it, still in shared memory.
pub struct ObservedWeights {
    sample: Sample<Svc, [f32], WeightsHeader>,
}

impl ObservedWeights {
    pub fn header(&self) -> &WeightsHeader {
        self.sample.user_header()
    }

    pub fn values(&self) -> &[f32] {
        self.sample.payload()
    }
}

/// What a run's learner publishes, read by a non-actor on its host.
pub struct RunObserver {
    run_id: RunId,
    iox_config: Config,
    // Ports and services before the node (fields drop in order).
    downlink: Downlink,
    _node: Node<Svc>,
    _domain: wake::RunDomainGuard,
    rejections: RejectionCounts,
}

impl RunObserver {
    /// Opens the run's weights and control services (they must exist: the learner is up).
    /// `spec` and `latent_dim` are the run's (its description's layout).
    pub fn open(run_id: RunId, spec: WeightsSpec, latent_dim: u32) -> Result<Self, ProtocolError> {
        let iox_config = names::iceoryx_config(&run_id, Side::Actor)?;
        let domain = wake::RunDomainGuard { config: iox_config.clone() };
        let node_name = format!("observer-{}", std::process::id());
        let node = NodeBuilder::new()
            .name(&names::node_name(&node_name)?)
            .config(&iox_config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Svc>()
            .map_err(|e| ProtocolError::ipc(&node_name, "node create", e))?;
        let downlink = Downlink::open(&node, &run_id, Duration::ZERO, spec, latent_dim)?;
        Ok(Self {
            run_id,
            iox_config,
            downlink,
            _node: node,
            _domain: domain,
            rejections: RejectionCounts::default(),
        })
    }

    pub fn run_id(&self) -> &RunId {
        &self.run_id
    }

    pub fn rejections(&self) -> &RejectionCounts {
        &self.rejections
    }

    /// Blocks until the learner announces weights or control, or `timeout` passes.
    pub fn wait(&self, timeout: Duration) -> Result<bool, ProtocolError> {
        if self.downlink.pending()? {
            return Ok(true);
        }
        Ok(self.downlink.waiter().wait(timeout)?.notified)
    }

    /// The newest valid snapshot not handed out before, or `None`.
    pub fn try_recv_weights(&mut self) -> Result<Option<ObservedWeights>, ProtocolError> {
        Ok(self.downlink.try_recv_weights(&mut self.rejections)?.map(|sample| ObservedWeights { sample }))
    }

    /// The newest valid control message not seen before (as sent, with its `seq`), or `None`.
    pub fn try_recv_control(&mut self) -> Result<Option<ControlMessage>, ProtocolError> {
        Ok(self.downlink.try_recv_control(&mut self.rejections)?.map(|(message, _)| message))
    }

    /// The ids of the run's live actor nodes on this host, and whether the learner's node is
    /// alive.
    pub fn scan(&self) -> Result<(BTreeSet<ActorId>, bool), ProtocolError> {
        let scan = wake::scan_nodes(&self.iox_config)?;
        let learner = scan.alive.iter().any(|n| n == LEARNER_NODE_NAME);
        let actors = scan.alive.iter().filter_map(|n| names::parse_actor_node_name(n)).collect();
        Ok((actors, learner))
    }
}

/// An iceoryx2 node named `actor-<id>` that is no actor: while it lives, a hand-started actor
/// of this host does not take `id` ([`crate::actor::free_actor_id`]) and one given `id` is
/// refused. The Zenoh bridge holds one per actor id live on other hosts of the run.
pub struct ActorIdHold {
    id: ActorId,
    _node: Node<Svc>,
    _domain: wake::RunDomainGuard,
}

impl ActorIdHold {
    pub fn new(run_id: &RunId, id: ActorId) -> Result<Self, ProtocolError> {
        let iox_config = names::iceoryx_config(run_id, Side::Actor)?;
        let domain = wake::RunDomainGuard { config: iox_config.clone() };
        let name = names::actor_node_name(id);
        let node = NodeBuilder::new()
            .name(&names::node_name(&name)?)
            .config(&iox_config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Svc>()
            .map_err(|e| ProtocolError::ipc(&name, "node create", e))?;
        Ok(Self { id, _node: node, _domain: domain })
    }

    pub fn id(&self) -> ActorId {
        self.id
    }
}
