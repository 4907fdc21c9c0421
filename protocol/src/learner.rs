//! The learner's endpoint: it creates the run's services with their QoS, owns dead-node
//! cleanup, receives chunks and episode reports, and publishes weights and control.
//!
//! ```text
//!            chunks   [f32]+ChunkHeader   no overflow, backpressure ─┐
//!  actors ── reports  EpisodeReportMessage no overflow, backpressure ─┼─▶ learner
//!            to_learner (event: CHUNK, REPORT, NOTIFIER_DEAD) ───────┘
//!
//!         ┌─ weights  [f32]+WeightsHeader  history 1, safe overflow
//!  learner┼─ control  ControlMessage       history 1, safe overflow ───▶ actors
//!         └─ to_actors (event: WEIGHTS, CONTROL, NOTIFIER_DEAD)
//! ```
//!
//! The learner never blocks on a slow actor (its outgoing services overwrite), and an actor
//! blocks when the learner is slow (backpressure), so nothing is ever dropped.
//!
//! # Deviations and decisions
//! - Liveness is checked on a timer inside [`LearnerEndpoint::wait`] (every
//!   `liveness_interval`, default 100 ms): `Node::list` over the run's nodes, clean-up of every
//!   dead node, and a [`Membership`] event per actor that joined, left or died. An actor whose
//!   node is gone without being seen dead (clean exit, or cleaned up by another process) is
//!   reported as [`Membership::Left`].
//! - The same timer calls `update_connections` on the weights and control publishers, which
//!   hands their history (the newest snapshot and control) to actors that joined since.

use std::collections::{BTreeMap, BTreeSet};
use std::time::{Duration, Instant};

use iceoryx2::config::Config;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::sample_mut::SampleMut;
use iceoryx2::service::port_factory::{event as event_factory, publish_subscribe};

use crate::PROTOCOL_VERSION;
use crate::chunk::{ChunkHeader, ChunkRef, Dims, validate_chunk};
use crate::error::ProtocolError;
use crate::ids::{ActorId, RunId, WeightsVersion};
use crate::describe::DescriptionPublisher;
use crate::messages::{Control, ControlMessage, EpisodeReport, EpisodeReportMessage, Phase};
use crate::names::{self, LEARNER_NODE_NAME, ServiceNames, Side};
use crate::validate::{MessageKind, RejectionCounts};
use crate::wake::{self, Svc, event_id};
use crate::weights::{WeightsHeader, WeightsMeta};

/// The learner side's settings. [`LearnerConfig::new`] gives the defaults.
#[derive(Debug, Clone, PartialEq)]
pub struct LearnerConfig {
    pub run_id: RunId,
    /// The dims every chunk must have.
    pub dims: Dims,
    /// Most actor processes at once (publishers of chunks and reports, subscribers of weights
    /// and control). Default 16.
    pub max_actors: usize,
    /// Chunks buffered per actor before the actor blocks (backpressure). Default 4096.
    pub chunk_buffer: usize,
    /// Chunks the learner may hold at once ([`ReceivedChunk`]s alive). Default 64.
    pub max_borrowed_chunks: usize,
    /// Episode reports buffered per actor before the actor blocks. Default 256.
    pub report_buffer: usize,
    /// The longest weights snapshot, in floats, fixed when the service is created.
    /// Default 1 << 20 (4 MiB).
    pub max_weights_len: usize,
    /// How often node liveness is checked while waiting. Default 100 ms.
    pub liveness_interval: Duration,
    /// The run description published on `acr/<run>/describe` for hand-started actors
    /// ([`crate::describe::RunDescription::to_bytes`]); `None` publishes none.
    pub description: Option<Vec<u8>>,
}

impl LearnerConfig {
    pub fn new(run_id: RunId, dims: Dims) -> Self {
        Self {
            run_id,
            dims,
            max_actors: 16,
            chunk_buffer: 4096,
            max_borrowed_chunks: 64,
            report_buffer: 256,
            max_weights_len: 1 << 20,
            liveness_interval: Duration::from_millis(100),
            description: None,
        }
    }

    fn check(&self) -> Result<(), ProtocolError> {
        self.dims.check()?;
        let ranges: [(&'static str, usize, usize, usize); 5] = [
            ("max_actors", self.max_actors, 1, 1024),
            ("chunk_buffer", self.chunk_buffer, 1, 1 << 20),
            ("max_borrowed_chunks", self.max_borrowed_chunks, 1, 1 << 16),
            ("report_buffer", self.report_buffer, 1, 1 << 16),
            ("max_weights_len", self.max_weights_len, 1, 1 << 28),
        ];
        for (field, value, min, max) in ranges {
            if value < min || value > max {
                return Err(ProtocolError::InvalidConfig {
                    field,
                    expected: format!("{min}..={max}"),
                    found: value.to_string(),
                });
            }
        }
        if self.liveness_interval.is_zero() {
            return Err(ProtocolError::InvalidConfig {
                field: "liveness_interval",
                expected: "more than 0".into(),
                found: "0".into(),
            });
        }
        Ok(())
    }
}

/// A change in the set of actors, seen by the learner's liveness check.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Membership {
    /// An actor's node appeared.
    Joined(ActorId),
    /// An actor's node disappeared without being seen dead (a clean exit).
    Left(ActorId),
    /// An actor's node was found dead (the process crashed or was killed); its resources were
    /// cleaned up.
    Died(ActorId),
}

/// What [`LearnerEndpoint::wait`] saw.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct LearnerWake {
    /// A chunk or report was announced: drain with [`LearnerEndpoint::try_recv_chunk`] and
    /// [`LearnerEndpoint::try_recv_report`].
    pub notified: bool,
    /// Actors that joined, left or died since the last wait.
    pub membership: Vec<Membership>,
}

/// Counters of the learner endpoint.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct LearnerStats {
    /// Valid chunks handed on.
    pub chunks: u64,
    /// Valid reports handed on.
    pub reports: u64,
    /// Chunks missing from an actor's sequence (must stay 0: the chunk service never drops).
    pub seq_gaps: u64,
    /// Weights snapshots published.
    pub weights_published: u64,
    /// Control messages published.
    pub controls_published: u64,
    /// Dead nodes cleaned up.
    pub dead_nodes_cleaned: u64,
}

/// A valid chunk, still in shared memory (zero-copy). Dropping it returns the memory to the
/// actor; hold at most `max_borrowed_chunks` at once.
#[derive(Debug)]
pub struct ReceivedChunk {
    sample: Sample<Svc, [f32], ChunkHeader>,
}

impl ReceivedChunk {
    /// The chunk, split along its dims.
    pub fn view(&self) -> ChunkRef<'_> {
        ChunkRef::new(self.sample.user_header(), self.sample.payload())
    }
}

/// The learner's endpoint of one run.
pub struct LearnerEndpoint {
    run_id: RunId,
    run_tag: u64,
    dims: Dims,
    names: ServiceNames,
    iox_config: Config,
    max_weights_len: usize,
    liveness_interval: Duration,

    // Ports first: they are dropped before the services and the node.
    chunk_sub: Subscriber<Svc, [f32], ChunkHeader>,
    report_sub: Subscriber<Svc, EpisodeReportMessage, ()>,
    weights_pub: Publisher<Svc, [f32], WeightsHeader>,
    control_pub: Publisher<Svc, ControlMessage, ()>,
    /// Dropped before the node (fields drop in order).
    describe: Option<DescriptionPublisher>,
    waiter: wake::Waiter,
    notifier: Notifier<Svc>,
    _services: LearnerServices,
    node: Node<Svc>,
    // After the node: dropped after it (see `RunDomainGuard`).
    _domain: wake::RunDomainGuard,

    rejections: RejectionCounts,
    stats: LearnerStats,
    last_seq: BTreeMap<ActorId, u64>,
    alive_actors: BTreeSet<ActorId>,
    last_liveness: Instant,
    last_weights_version: Option<WeightsVersion>,
    control_seq: u64,
}

struct LearnerServices {
    _chunks: publish_subscribe::PortFactory<Svc, [f32], ChunkHeader>,
    _reports: publish_subscribe::PortFactory<Svc, EpisodeReportMessage, ()>,
    _weights: publish_subscribe::PortFactory<Svc, [f32], WeightsHeader>,
    _control: publish_subscribe::PortFactory<Svc, ControlMessage, ()>,
    _to_learner: event_factory::PortFactory<Svc>,
    _to_actors: event_factory::PortFactory<Svc>,
}

impl LearnerEndpoint {
    /// Creates the run's services (it is an error if they exist: one learner per run).
    pub fn create(config: LearnerConfig) -> Result<Self, ProtocolError> {
        config.check()?;
        let iox_config = names::iceoryx_config(&config.run_id, Side::Learner)?;
        // Declared before the node so that it is dropped after it, also on an error below.
        let domain = wake::RunDomainGuard {
            config: iox_config.clone(),
        };
        let names = ServiceNames::new(&config.run_id);
        let node = NodeBuilder::new()
            .name(&names::node_name(LEARNER_NODE_NAME)?)
            .config(&iox_config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Svc>()
            .map_err(|e| ProtocolError::ipc(LEARNER_NODE_NAME, "node create", e))?;

        let max_actors = config.max_actors;
        let chunks = node
            .service_builder(&names::service_name(&names.chunks)?)
            .publish_subscribe::<[f32]>()
            .user_header::<ChunkHeader>()
            .enable_safe_overflow(false)
            .history_size(0)
            .subscriber_max_buffer_size(config.chunk_buffer)
            .subscriber_max_borrowed_samples(config.max_borrowed_chunks)
            .max_publishers(max_actors)
            .max_subscribers(1)
            .max_nodes(max_actors + 1)
            .create()
            .map_err(|e| ProtocolError::ipc(&names.chunks, "service create", e))?;
        let reports = node
            .service_builder(&names::service_name(&names.reports)?)
            .publish_subscribe::<EpisodeReportMessage>()
            .enable_safe_overflow(false)
            .history_size(0)
            .subscriber_max_buffer_size(config.report_buffer)
            .subscriber_max_borrowed_samples(1)
            .max_publishers(max_actors)
            .max_subscribers(1)
            .max_nodes(max_actors + 1)
            .create()
            .map_err(|e| ProtocolError::ipc(&names.reports, "service create", e))?;
        let weights = node
            .service_builder(&names::service_name(&names.weights)?)
            .publish_subscribe::<[f32]>()
            .user_header::<WeightsHeader>()
            .enable_safe_overflow(true)
            .history_size(1)
            .subscriber_max_buffer_size(1)
            // One held by the actor's policy and one being received.
            .subscriber_max_borrowed_samples(2)
            .max_publishers(1)
            .max_subscribers(max_actors)
            .max_nodes(max_actors + 1)
            .create()
            .map_err(|e| ProtocolError::ipc(&names.weights, "service create", e))?;
        let control = node
            .service_builder(&names::service_name(&names.control)?)
            .publish_subscribe::<ControlMessage>()
            .enable_safe_overflow(true)
            .history_size(1)
            .subscriber_max_buffer_size(1)
            .subscriber_max_borrowed_samples(1)
            .max_publishers(1)
            .max_subscribers(max_actors)
            .max_nodes(max_actors + 1)
            .create()
            .map_err(|e| ProtocolError::ipc(&names.control, "service create", e))?;
        let to_learner = node
            .service_builder(&names::service_name(&names.to_learner)?)
            .event()
            .max_notifiers(max_actors)
            .max_listeners(1)
            .max_nodes(max_actors + 1)
            .event_id_max_value(event_id::MAX)
            .notifier_dead_event(EventId::new(event_id::NOTIFIER_DEAD))
            .create()
            .map_err(|e| ProtocolError::ipc(&names.to_learner, "service create", e))?;
        let to_actors = node
            .service_builder(&names::service_name(&names.to_actors)?)
            .event()
            .max_notifiers(1)
            .max_listeners(max_actors)
            .max_nodes(max_actors + 1)
            .event_id_max_value(event_id::MAX)
            .notifier_dead_event(EventId::new(event_id::NOTIFIER_DEAD))
            .create()
            .map_err(|e| ProtocolError::ipc(&names.to_actors, "service create", e))?;

        let chunk_sub = chunks
            .subscriber_builder()
            .buffer_size(config.chunk_buffer)
            .create()
            .map_err(|e| ProtocolError::ipc(&names.chunks, "subscriber create", e))?;
        let report_sub = reports
            .subscriber_builder()
            .buffer_size(config.report_buffer)
            .create()
            .map_err(|e| ProtocolError::ipc(&names.reports, "subscriber create", e))?;
        let weights_pub = weights
            .publisher_builder()
            .initial_max_slice_len(config.max_weights_len)
            .allocation_strategy(AllocationStrategy::Static)
            .max_loaned_samples(1)
            .create()
            .map_err(|e| ProtocolError::ipc(&names.weights, "publisher create", e))?;
        let control_pub = control
            .publisher_builder()
            .max_loaned_samples(1)
            .create()
            .map_err(|e| ProtocolError::ipc(&names.control, "publisher create", e))?;
        let listener = to_learner
            .listener_builder()
            .create()
            .map_err(|e| ProtocolError::ipc(&names.to_learner, "listener create", e))?;
        let notifier = to_actors
            .notifier_builder()
            .create()
            .map_err(|e| ProtocolError::ipc(&names.to_actors, "notifier create", e))?;
        let waiter = wake::Waiter::new(listener, &names.to_learner)?;
        let describe = match &config.description {
            Some(bytes) => Some(DescriptionPublisher::create(&node, &names, max_actors, bytes)?),
            None => None,
        };

        tracing::info!(run_id = %config.run_id, dims = %config.dims, "learner endpoint created");
        Ok(Self {
            run_tag: config.run_id.tag(),
            run_id: config.run_id,
            dims: config.dims,
            names,
            iox_config: iox_config.clone(),
            max_weights_len: config.max_weights_len,
            liveness_interval: config.liveness_interval,
            chunk_sub,
            report_sub,
            weights_pub,
            control_pub,
            describe,
            waiter,
            notifier,
            _services: LearnerServices {
                _chunks: chunks,
                _reports: reports,
                _weights: weights,
                _control: control,
                _to_learner: to_learner,
                _to_actors: to_actors,
            },
            node,
            _domain: domain,
            rejections: RejectionCounts::default(),
            stats: LearnerStats::default(),
            last_seq: BTreeMap::new(),
            alive_actors: BTreeSet::new(),
            // Check liveness on the first wait.
            last_liveness: Instant::now() - config.liveness_interval,
            last_weights_version: None,
            control_seq: 0,
        })
    }

    pub fn run_id(&self) -> &RunId {
        &self.run_id
    }

    /// Removes what the dead nodes of run `run_id` left behind (a killed learner, killed
    /// actors), so that a new learner of the run (a resumed one) can create its services.
    /// Returns how many dead nodes were cleaned up. When no node of the run is left, the run's
    /// global management segment goes too (see `RunDomainGuard`).
    pub fn clean_dead_nodes(run_id: &RunId) -> Result<usize, ProtocolError> {
        let iox_config = names::iceoryx_config(run_id, Side::Learner)?;
        let _domain = wake::RunDomainGuard { config: iox_config.clone() };
        let scan = wake::scan_nodes(&iox_config)?;
        let mut cleaned = 0;
        for (name, view) in scan.dead {
            match view.try_remove_stale_resources() {
                Ok(_) => {
                    cleaned += 1;
                    tracing::warn!(node = ?name, run_id = %run_id, "dead node of an earlier process; its resources were cleaned up");
                }
                Err(e) => tracing::warn!(node = ?name, run_id = %run_id, error = ?e, "dead node of an earlier process; clean-up failed"),
            }
        }
        Ok(cleaned)
    }

    pub fn dims(&self) -> Dims {
        self.dims
    }

    /// The run's service names.
    pub fn service_names(&self) -> &ServiceNames {
        &self.names
    }

    /// Rejections so far, per kind and reason.
    pub fn rejections(&self) -> &RejectionCounts {
        &self.rejections
    }

    pub fn stats(&self) -> &LearnerStats {
        &self.stats
    }

    /// The actors whose nodes are alive, as of the last liveness check.
    pub fn alive_actors(&self) -> &BTreeSet<ActorId> {
        &self.alive_actors
    }

    /// Blocks until a chunk or report is announced, the set of actors changes, or `timeout`
    /// passes, whichever is first. Does not spin: the thread sleeps in `epoll_wait`, waking
    /// every `liveness_interval` to check nodes.
    pub fn wait(&mut self, timeout: Duration) -> Result<LearnerWake, ProtocolError> {
        let start = Instant::now();
        let mut wake = LearnerWake::default();
        loop {
            let now = Instant::now();
            if now.duration_since(self.last_liveness) >= self.liveness_interval {
                wake.membership.extend(self.check_liveness()?);
            }
            let elapsed = now.duration_since(start);
            if wake.notified || !wake.membership.is_empty() || elapsed >= timeout {
                return Ok(wake);
            }
            // Data already waiting: return without touching the event. Its pending
            // notification stays pending, so actors' notifies stay cheap (no syscall) while
            // the learner keeps up; the event is drained only when the learner goes to sleep.
            if self.data_pending()? {
                wake.notified = true;
                return Ok(wake);
            }
            let until_liveness = self
                .liveness_interval
                .saturating_sub(now.duration_since(self.last_liveness));
            let slice = (timeout - elapsed)
                .min(until_liveness)
                .max(Duration::from_micros(1));
            let woken = self.waiter.wait(slice)?;
            wake.notified |= woken.notified;
            if woken.notifier_died {
                // Somebody cleaned up a dead actor: look now rather than at the next tick.
                wake.membership.extend(self.check_liveness()?);
            }
        }
    }

    fn data_pending(&self) -> Result<bool, ProtocolError> {
        Ok(self
            .chunk_sub
            .has_samples()
            .map_err(|e| ProtocolError::ipc(&self.names.chunks, "has samples", e))?
            || self
                .report_sub
                .has_samples()
                .map_err(|e| ProtocolError::ipc(&self.names.reports, "has samples", e))?)
    }

    /// The next valid chunk, or `None` when none is waiting. Invalid chunks are counted in
    /// [`LearnerEndpoint::rejections`], logged, and skipped.
    pub fn try_recv_chunk(&mut self) -> Result<Option<ReceivedChunk>, ProtocolError> {
        loop {
            let Some(sample) = self
                .chunk_sub
                .receive()
                .map_err(|e| ProtocolError::ipc(&self.names.chunks, "receive", e))?
            else {
                return Ok(None);
            };
            let header = *sample.user_header();
            match validate_chunk(&header, sample.payload(), &self.dims, self.run_tag) {
                Ok(()) => {
                    self.track_seq(ActorId(header.actor_id), header.seq);
                    self.stats.chunks += 1;
                    return Ok(Some(ReceivedChunk { sample }));
                }
                Err(rejection) => {
                    let source = format!("actor {} on {}", header.actor_id, self.names.chunks);
                    self.rejections
                        .record(MessageKind::Chunk, &rejection, &source);
                }
            }
        }
    }

    /// The next valid episode report, or `None` when none is waiting.
    pub fn try_recv_report(&mut self) -> Result<Option<EpisodeReport>, ProtocolError> {
        loop {
            let Some(sample) = self
                .report_sub
                .receive()
                .map_err(|e| ProtocolError::ipc(&self.names.reports, "receive", e))?
            else {
                return Ok(None);
            };
            let message = *sample.payload();
            drop(sample);
            match message.to_report(self.run_tag) {
                Ok(report) => {
                    self.stats.reports += 1;
                    return Ok(Some(report));
                }
                Err(rejection) => {
                    let source = format!("actor {} on {}", message.actor_id, self.names.reports);
                    self.rejections
                        .record(MessageKind::EpisodeReport, &rejection, &source);
                }
            }
        }
    }

    /// Publishes a snapshot by copying `values` into shared memory once.
    pub fn publish_weights(
        &mut self,
        meta: &WeightsMeta,
        values: &[f32],
    ) -> Result<(), ProtocolError> {
        let header = self.outgoing_weights_header(meta, values.len())?;
        let mut sample = self
            .weights_pub
            .loan_slice_uninit(values.len())
            .map_err(|e| ProtocolError::ipc(&self.names.weights, "loan", e))?;
        *sample.user_header_mut() = header;
        let sample = sample.write_from_slice(values);
        self.send_weights(sample, meta.weights_version)
    }

    /// Loans a zeroed snapshot of `len` floats to be written in place (zero-copy from the
    /// flattening code), then [`WeightsLoan::send`].
    pub fn loan_weights(
        &mut self,
        meta: &WeightsMeta,
        len: usize,
    ) -> Result<WeightsLoan<'_>, ProtocolError> {
        let header = self.outgoing_weights_header(meta, len)?;
        let mut sample = self
            .weights_pub
            .loan_slice(len)
            .map_err(|e| ProtocolError::ipc(&self.names.weights, "loan", e))?;
        *sample.user_header_mut() = header;
        Ok(WeightsLoan {
            sample,
            version: meta.weights_version,
            endpoint: self,
        })
    }

    fn outgoing_weights_header(
        &self,
        meta: &WeightsMeta,
        len: usize,
    ) -> Result<WeightsHeader, ProtocolError> {
        let invalid =
            |field: &'static str, expected: String, found: String| ProtocolError::InvalidOutgoing {
                message: "weights",
                field,
                expected,
                found,
            };
        if len > self.max_weights_len {
            return Err(ProtocolError::WeightsTooLong {
                len,
                max: self.max_weights_len,
                run_id: self.run_id.to_string(),
            });
        }
        if meta.weights_version.0 == 0
            || self
                .last_weights_version
                .is_some_and(|v| meta.weights_version <= v)
        {
            return Err(invalid(
                "weights_version",
                format!(
                    "above the last published {}",
                    self.last_weights_version.map_or(0, |v| v.0)
                ),
                meta.weights_version.to_string(),
            ));
        }
        if meta.latent_dim != self.dims.latent_dim {
            return Err(invalid(
                "latent_dim",
                self.dims.latent_dim.to_string(),
                meta.latent_dim.to_string(),
            ));
        }
        if !(meta.b.is_finite() && meta.b > 0.0) {
            return Err(invalid("b", "finite and > 0".into(), meta.b.to_string()));
        }
        Ok(WeightsHeader {
            protocol_version: PROTOCOL_VERSION,
            latent_dim: meta.latent_dim,
            run_tag: self.run_tag,
            weights_version: meta.weights_version.0,
            representation_version: meta.representation_version.0,
            layout_id: meta.layout_id.0,
            payload_len: len as u64,
            b: meta.b,
            reserved: 0,
        })
    }

    fn send_weights(
        &mut self,
        sample: SampleMut<Svc, [f32], WeightsHeader>,
        version: WeightsVersion,
    ) -> Result<(), ProtocolError> {
        sample
            .send()
            .map_err(|e| ProtocolError::ipc(&self.names.weights, "send", e))?;
        self.last_weights_version = Some(version);
        self.stats.weights_published += 1;
        self.notifier
            .notify_with_custom_event_id(EventId::new(event_id::WEIGHTS))
            .map_err(|e| ProtocolError::ipc(&self.names.to_actors, "notify", e))?;
        Ok(())
    }

    /// Publishes the control state; returns it with the sequence number it was given.
    pub fn publish_control(
        &mut self,
        phase: Phase,
        paused: bool,
        shutdown: bool,
    ) -> Result<Control, ProtocolError> {
        self.control_seq += 1;
        let control = Control {
            seq: self.control_seq,
            phase,
            paused,
            shutdown,
        };
        self.control_pub
            .send_copy(ControlMessage::from_control(&control, self.run_tag))
            .map_err(|e| ProtocolError::ipc(&self.names.control, "send", e))?;
        self.stats.controls_published += 1;
        self.notifier
            .notify_with_custom_event_id(EventId::new(event_id::CONTROL))
            .map_err(|e| ProtocolError::ipc(&self.names.to_actors, "notify", e))?;
        Ok(control)
    }

    /// Lists the run's nodes, cleans up dead ones and returns the membership changes. Called by
    /// [`LearnerEndpoint::wait`] on its timer; public for callers that want it now.
    pub fn check_liveness(&mut self) -> Result<Vec<Membership>, ProtocolError> {
        self.last_liveness = Instant::now();
        let scan = wake::scan_nodes(&self.iox_config)?;
        let mut events = Vec::new();
        let mut died = BTreeSet::new();
        for (name, view) in scan.dead {
            let actor = name.as_deref().and_then(names::parse_actor_node_name);
            match view.try_remove_stale_resources() {
                Ok(()) => {
                    self.stats.dead_nodes_cleaned += 1;
                    tracing::warn!(node = ?name, run_id = %self.run_id, "node found dead; its resources were cleaned up");
                }
                Err(e) => {
                    tracing::warn!(node = ?name, run_id = %self.run_id, error = ?e, "node found dead; clean-up failed, will retry");
                }
            }
            if let Some(actor) = actor
                && died.insert(actor)
            {
                events.push(Membership::Died(actor));
            }
        }
        let alive: BTreeSet<ActorId> = scan
            .alive
            .iter()
            .filter_map(|name| names::parse_actor_node_name(name))
            .collect();
        for actor in alive.difference(&self.alive_actors) {
            events.push(Membership::Joined(*actor));
        }
        for actor in self.alive_actors.difference(&alive) {
            if !died.contains(actor) {
                events.push(Membership::Left(*actor));
            }
        }
        for event in &events {
            match event {
                Membership::Left(actor) | Membership::Died(actor) => {
                    // A restarted actor counts its chunks from 0 again.
                    self.last_seq.remove(actor);
                }
                Membership::Joined(_) => {}
            }
        }
        self.alive_actors = alive;
        // Drop the connections of publishers that were cleaned up (their files go with them).
        self.chunk_sub
            .update_connections()
            .map_err(|e| ProtocolError::ipc(&self.names.chunks, "update connections", e))?;
        self.report_sub
            .update_connections()
            .map_err(|e| ProtocolError::ipc(&self.names.reports, "update connections", e))?;
        // Hand the newest snapshot and control to subscribers that connected since.
        self.weights_pub
            .update_connections()
            .map_err(|e| ProtocolError::ipc(&self.names.weights, "update connections", e))?;
        self.control_pub
            .update_connections()
            .map_err(|e| ProtocolError::ipc(&self.names.control, "update connections", e))?;
        if let Some(d) = &self.describe {
            d.update_connections()?;
        }
        if events.iter().any(|e| matches!(e, Membership::Joined(_))) {
            self.notifier
                .notify_with_custom_event_id(EventId::new(event_id::CONTROL))
                .map_err(|e| ProtocolError::ipc(&self.names.to_actors, "notify", e))?;
        }
        for event in &events {
            tracing::info!(run_id = %self.run_id, ?event, "actor membership changed");
        }
        Ok(events)
    }

    fn track_seq(&mut self, actor: ActorId, seq: u64) {
        let last = self.last_seq.insert(actor, seq);
        match seq_step(last, seq) {
            SeqStep::Gap(missing) => {
                self.stats.seq_gaps = self.stats.seq_gaps.saturating_add(missing);
                tracing::error!(actor = %actor, ?last, seq, missing, "chunks missing from an actor's sequence");
            }
            SeqStep::Restart => {
                tracing::warn!(actor = %actor, ?last, seq, "an actor's chunk sequence restarted");
            }
            SeqStep::First | SeqStep::Next => {}
        }
    }

    /// The iceoryx2 node (for diagnostics).
    pub fn node_name(&self) -> &str {
        self.node.name().as_str()
    }
}

/// A weights snapshot loaned from shared memory, written in place, then sent.
pub struct WeightsLoan<'a> {
    sample: SampleMut<Svc, [f32], WeightsHeader>,
    version: WeightsVersion,
    endpoint: &'a mut LearnerEndpoint,
}

impl WeightsLoan<'_> {
    /// The snapshot's floats, zeroed. Shape `[len]`.
    pub fn values_mut(&mut self) -> &mut [f32] {
        self.sample.payload_mut()
    }

    /// Publishes it and wakes the actors.
    pub fn send(self) -> Result<(), ProtocolError> {
        self.endpoint.send_weights(self.sample, self.version)
    }
}

/// How a chunk's sequence number follows the last one seen from its actor.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum SeqStep {
    /// The actor's first chunk.
    First,
    /// `last + 1`.
    Next,
    /// Past `last + 1`: this many chunks never arrived.
    Gap(u64),
    /// At or below `last`: the actor counts again (a restart).
    Restart,
}

/// [`SeqStep`] of `seq` after `last`, for any `u64`s (a sender's `u64::MAX` neither wraps nor
/// panics).
fn seq_step(last: Option<u64>, seq: u64) -> SeqStep {
    match last {
        None => SeqStep::First,
        Some(last) if seq <= last => SeqStep::Restart,
        // seq > last, so seq − last ≥ 1 without overflow.
        Some(last) => match seq - last - 1 {
            0 => SeqStep::Next,
            missing => SeqStep::Gap(missing),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sequence_steps_hold_at_the_ends_of_u64() {
        assert_eq!(seq_step(None, 0), SeqStep::First);
        assert_eq!(seq_step(None, u64::MAX), SeqStep::First);
        assert_eq!(seq_step(Some(4), 5), SeqStep::Next);
        assert_eq!(seq_step(Some(4), 8), SeqStep::Gap(3));
        assert_eq!(seq_step(Some(4), 4), SeqStep::Restart);
        assert_eq!(seq_step(Some(4), 0), SeqStep::Restart);
        // A sender at the top of the range: no wrap into a huge gap, no overflow panic.
        assert_eq!(seq_step(Some(u64::MAX), u64::MAX), SeqStep::Restart);
        assert_eq!(seq_step(Some(u64::MAX), 0), SeqStep::Restart);
        assert_eq!(seq_step(Some(u64::MAX - 1), u64::MAX), SeqStep::Next);
        assert_eq!(seq_step(Some(0), u64::MAX), SeqStep::Gap(u64::MAX - 1));
    }
}
