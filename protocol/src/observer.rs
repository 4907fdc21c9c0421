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
//! - Snapshots are checked like an actor checks them (protocol version, run tag, latent size,
//!   layout id and length of the run description's layout), but against no held version: an
//!   observer hands on every new one.

use std::collections::BTreeSet;
use std::time::Duration;

use iceoryx2::config::Config;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;

use crate::error::ProtocolError;
use crate::ids::{ActorId, RunId, WeightsVersion};
use crate::messages::ControlMessage;
use crate::names::{self, LEARNER_NODE_NAME, ServiceNames, Side};
use crate::validate::{MessageKind, RejectionCounts};
use crate::wake::{self, Svc};
use crate::weights::{WeightsHeader, WeightsSpec, validate_weights};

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
    run_tag: u64,
    latent_dim: u32,
    spec: WeightsSpec,
    names: ServiceNames,
    iox_config: Config,
    // Ports before services and the node (fields drop in order).
    weights_sub: Subscriber<Svc, [f32], WeightsHeader>,
    control_sub: Subscriber<Svc, ControlMessage, ()>,
    waiter: wake::Waiter,
    _weights: iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, [f32], WeightsHeader>,
    _control: iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, ControlMessage, ()>,
    _to_actors: iceoryx2::service::port_factory::event::PortFactory<Svc>,
    _node: Node<Svc>,
    _domain: wake::RunDomainGuard,
    rejections: RejectionCounts,
    last_weights: Option<WeightsVersion>,
    last_control_seq: Option<u64>,
}

impl RunObserver {
    /// Opens the run's weights and control services (they must exist: the learner is up).
    /// `spec` and `latent_dim` are the run's (its description's layout).
    pub fn open(run_id: RunId, spec: WeightsSpec, latent_dim: u32) -> Result<Self, ProtocolError> {
        let iox_config = names::iceoryx_config(&run_id, Side::Actor)?;
        let domain = wake::RunDomainGuard { config: iox_config.clone() };
        let names = ServiceNames::new(&run_id);
        let node_name = format!("observer-{}", std::process::id());
        let node = NodeBuilder::new()
            .name(&names::node_name(&node_name)?)
            .config(&iox_config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Svc>()
            .map_err(|e| ProtocolError::ipc(&node_name, "node create", e))?;
        let weights = node
            .service_builder(&names::service_name(&names.weights)?)
            .publish_subscribe::<[f32]>()
            .user_header::<WeightsHeader>()
            .open()
            .map_err(|e| ProtocolError::ipc(&names.weights, "service open", e))?;
        let control = node
            .service_builder(&names::service_name(&names.control)?)
            .publish_subscribe::<ControlMessage>()
            .open()
            .map_err(|e| ProtocolError::ipc(&names.control, "service open", e))?;
        let to_actors = node
            .service_builder(&names::service_name(&names.to_actors)?)
            .event()
            .open()
            .map_err(|e| ProtocolError::ipc(&names.to_actors, "service open", e))?;
        let weights_sub = weights
            .subscriber_builder()
            .create()
            .map_err(|e| ProtocolError::ipc(&names.weights, "subscriber create", e))?;
        let control_sub = control
            .subscriber_builder()
            .create()
            .map_err(|e| ProtocolError::ipc(&names.control, "subscriber create", e))?;
        let listener = to_actors
            .listener_builder()
            .create()
            .map_err(|e| ProtocolError::ipc(&names.to_actors, "listener create", e))?;
        let waiter = wake::Waiter::new(listener, &names.to_actors)?;
        Ok(Self {
            run_tag: run_id.tag(),
            run_id,
            latent_dim,
            spec,
            names,
            iox_config,
            weights_sub,
            control_sub,
            waiter,
            _weights: weights,
            _control: control,
            _to_actors: to_actors,
            _node: node,
            _domain: domain,
            rejections: RejectionCounts::default(),
            last_weights: None,
            last_control_seq: None,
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
        if self.pending()? {
            return Ok(true);
        }
        Ok(self.waiter.wait(timeout)?.notified)
    }

    fn pending(&self) -> Result<bool, ProtocolError> {
        Ok(self
            .weights_sub
            .has_samples()
            .map_err(|e| ProtocolError::ipc(&self.names.weights, "has samples", e))?
            || self
                .control_sub
                .has_samples()
                .map_err(|e| ProtocolError::ipc(&self.names.control, "has samples", e))?)
    }

    /// The newest valid snapshot not handed out before, or `None`.
    pub fn try_recv_weights(&mut self) -> Result<Option<ObservedWeights>, ProtocolError> {
        let mut newest = None;
        while let Some(sample) = self
            .weights_sub
            .receive()
            .map_err(|e| ProtocolError::ipc(&self.names.weights, "receive", e))?
        {
            newest = None;
            match validate_weights(
                sample.user_header(),
                sample.payload(),
                &self.spec,
                self.latent_dim,
                self.run_tag,
                self.last_weights,
            ) {
                Ok(()) => newest = Some(ObservedWeights { sample }),
                Err(rejection) => self.rejections.record(MessageKind::Weights, &rejection, &self.names.weights),
            }
        }
        if let Some(w) = &newest {
            self.last_weights = Some(WeightsVersion(w.header().weights_version));
        }
        Ok(newest)
    }

    /// The newest valid control message not seen before (as sent, with its `seq`), or `None`.
    pub fn try_recv_control(&mut self) -> Result<Option<ControlMessage>, ProtocolError> {
        let mut newest = None;
        while let Some(sample) = self
            .control_sub
            .receive()
            .map_err(|e| ProtocolError::ipc(&self.names.control, "receive", e))?
        {
            let message = *sample.payload();
            drop(sample);
            match message.to_control(self.run_tag) {
                Ok(control) if self.last_control_seq.is_none_or(|s| control.seq > s) => {
                    self.last_control_seq = Some(control.seq);
                    newest = Some(message);
                }
                Ok(_) => {}
                Err(rejection) => self.rejections.record(MessageKind::Control, &rejection, &self.names.control),
            }
        }
        Ok(newest)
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
