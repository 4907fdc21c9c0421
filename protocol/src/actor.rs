//! The actor's endpoint: it opens the run's services (created by the learner), writes chunk
//! transitions in place in shared memory, reads the newest weights snapshot, receives control
//! and publishes episode reports.
//!
//! # Backpressure and the learner's death
//! Chunks and reports are sent with `RetryUntilDelivered` and no overflow: when the learner's
//! buffer for this actor is full, `send` waits (iceoryx2's adaptive wait: yield, then sleeps
//! of 100 µs rising to 10 ms) until the learner has consumed. While blocked, a backpressure
//! handler checks every 50 ms whether the learner's node is alive; once it has been missing
//! for `learner_grace`, the send fails with [`ProtocolError::LearnerGone`]. The same grace
//! applies in [`ActorEndpoint::wait`], which checks the learner every `liveness_interval`.
//!
//! # Not yet connected
//! A publisher's connection to the learner's subscriber counts as established only once the
//! learner's side has opened it too (on its next receive or liveness tick). Until then
//! iceoryx2 queues up to the buffer size and silently drops what does not fit (the send
//! reports 0 receivers). So that nothing is dropped, the actor keeps a copy of each chunk
//! until `send` reports a receiver, and sends it again (after 1 ms, doubling to 10 ms,
//! checking the learner is alive) when it reports none.
//!
//! # Waking the learner once per batch
//! [`ChunkLoan::send`] and [`ActorEndpoint::send_report`] publish and then notify the learner.
//! An actor that sends several messages at once (one chunk per env at each chunk boundary) uses
//! [`ChunkLoan::send_batched`] and [`ActorEndpoint::send_report_batched`] instead, which publish
//! only, and then [`ActorEndpoint::wake_learner`], which notifies once for all of them: one
//! event (a `sendto` when the learner is asleep) and one wake-up of the learner per batch
//! instead of per message. So that the learner never sleeps on a buffer it was not told about,
//! a batched send also notifies once the messages published since the last notification reach
//! the subscriber's buffer size (read from the service), and dropping the endpoint notifies
//! for what is left.
//!
//! # Deviations and decisions
//! - Opening waits for the learner's services for up to `connect_timeout`, polling every
//!   20 ms: the only poll in this crate, bounded, before any service exists to wait on.
//! - Actors do not clean up dead actor nodes (the learner does, to report them); an actor does
//!   clean up a dead learner node so that its shared memory is freed.
//! - A snapshot that joins late is handed over by the learner's next liveness tick; the
//!   actor's wait checks its subscribers on each of its own ticks as well, so a late joiner
//!   gets the current weights and control within about two ticks.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use iceoryx2::config::Config;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::{BackpressureAction, BackpressureInfo, SendError};
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::sample_mut::SampleMut;
use iceoryx2::service::port_factory::{event as event_factory, publish_subscribe};

use crate::chunk::{ChunkHeader, ChunkMeta, ChunkMut, Dims, outgoing_header};
use crate::downlink::{Downlink, event_missing, open_with_retry, pubsub_missing};
use crate::error::ProtocolError;
use crate::ids::{ActorId, RunId, WeightsVersion};
use crate::messages::{Control, EpisodeReport, EpisodeReportMessage};
use crate::names::{self, LEARNER_NODE_NAME, ServiceNames, Side};
use crate::validate::RejectionCounts;
use crate::wake::{self, Svc, event_id};
use crate::weights::{WeightsHeader, WeightsMeta, WeightsSpec};

/// Pauses between sends of a message nobody received (module docs, "Not yet connected").
const RESEND_PAUSE_MIN: Duration = Duration::from_millis(1);
const RESEND_PAUSE_MAX: Duration = Duration::from_millis(10);

/// The actor side's settings. [`ActorConfig::new`] gives the defaults.
#[derive(Debug, Clone, PartialEq)]
pub struct ActorConfig {
    pub run_id: RunId,
    pub actor_id: ActorId,
    /// Must equal the learner's dims.
    pub dims: Dims,
    /// The snapshot layout this actor's forward pass reads.
    pub weights: WeightsSpec,
    /// How long to wait for the learner's services when opening. Default 10 s.
    pub connect_timeout: Duration,
    /// How long the learner's node may be missing before the actor gives up. Default 5 s.
    pub learner_grace: Duration,
    /// How often the learner's node is checked while waiting. Default 100 ms.
    pub liveness_interval: Duration,
}

impl ActorConfig {
    pub fn new(run_id: RunId, actor_id: ActorId, dims: Dims, weights: WeightsSpec) -> Self {
        Self {
            run_id,
            actor_id,
            dims,
            weights,
            connect_timeout: Duration::from_secs(10),
            learner_grace: Duration::from_secs(5),
            liveness_interval: Duration::from_millis(100),
        }
    }
}

/// A valid weights snapshot, still in shared memory (zero-copy). Keep it as the current policy
/// for as long as needed; the endpoint holds room for one more while receiving the next.
#[derive(Debug)]
pub struct Weights {
    sample: Sample<Svc, [f32], WeightsHeader>,
}

impl Weights {
    pub fn header(&self) -> &WeightsHeader {
        self.sample.user_header()
    }

    pub fn meta(&self) -> WeightsMeta {
        self.sample.user_header().meta()
    }

    pub fn version(&self) -> WeightsVersion {
        WeightsVersion(self.sample.user_header().weights_version)
    }

    /// The flat floats, laid out as [`crate::snapshot`] defines. Shape `[len]`.
    pub fn values(&self) -> &[f32] {
        self.sample.payload()
    }
}

/// What [`ActorEndpoint::wait`] saw.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ActorWake {
    /// Weights or control may be waiting: call [`ActorEndpoint::try_recv_control`] and
    /// [`ActorEndpoint::try_recv_weights`].
    pub notified: bool,
}

/// Counters of the actor endpoint.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ActorStats {
    pub chunks_sent: u64,
    pub reports_sent: u64,
    /// Snapshots and control states handed on by `try_recv_weights` / `try_recv_control`.
    pub weights_received: u64,
    pub controls_received: u64,
    /// Sends that reached nobody and were repeated (module docs, "Not yet connected").
    pub resends: u64,
    /// Notifications of the learner (events; iceoryx2 makes a `sendto` only when the learner
    /// has drained the previous one).
    pub notifications: u64,
}

/// The actor's endpoint of one run.
pub struct ActorEndpoint {
    run_id: RunId,
    run_tag: u64,
    actor_id: ActorId,
    dims: Dims,
    names: ServiceNames,
    iox_config: Config,
    learner_grace: Duration,
    liveness_interval: Duration,

    chunk_pub: Publisher<Svc, [f32], ChunkHeader>,
    report_pub: Publisher<Svc, EpisodeReportMessage, ()>,
    downlink: Downlink,
    notifier: Notifier<Svc>,
    _services: ActorServices,
    _node: Node<Svc>,
    // After the node: dropped after it (see `RunDomainGuard`).
    _domain: wake::RunDomainGuard,

    rejections: RejectionCounts,
    stats: ActorStats,
    next_seq: u64,
    resend_copy: Vec<f32>,
    /// Messages published but not yet announced (module docs, "Waking the learner once per
    /// batch"), and the subscriber buffer sizes at which a batched send announces them anyway.
    unannounced_chunks: usize,
    unannounced_reports: usize,
    chunk_buffer: usize,
    report_buffer: usize,
    last_liveness: Instant,
    learner_missing_since: Option<Instant>,
}

struct ActorServices {
    _chunks: publish_subscribe::PortFactory<Svc, [f32], ChunkHeader>,
    _reports: publish_subscribe::PortFactory<Svc, EpisodeReportMessage, ()>,
    _to_learner: event_factory::PortFactory<Svc>,
}

/// The backpressure handler of the chunk and report publishers (module docs).
fn learner_watch(
    config: Config,
    grace: Duration,
) -> impl Fn(&BackpressureInfo) -> BackpressureAction + Send + 'static {
    const CHECK_EVERY_MS: u64 = 50;
    const NEVER: u64 = u64::MAX;
    let last_check_ms = Arc::new(AtomicU64::new(0));
    let missing_since_ms = Arc::new(AtomicU64::new(NEVER));
    let grace_ms = grace.as_millis() as u64;
    move |info: &BackpressureInfo| {
        let elapsed_ms = info.elapsed_time.as_millis() as u64;
        if info.retries == 0 {
            // A new blocked delivery: forget the previous one.
            last_check_ms.store(0, Ordering::Relaxed);
            missing_since_ms.store(NEVER, Ordering::Relaxed);
        }
        if elapsed_ms >= last_check_ms.load(Ordering::Relaxed) + CHECK_EVERY_MS {
            last_check_ms.store(elapsed_ms, Ordering::Relaxed);
            if wake::node_alive(&config, LEARNER_NODE_NAME) {
                missing_since_ms.store(NEVER, Ordering::Relaxed);
            } else if missing_since_ms.load(Ordering::Relaxed) == NEVER {
                missing_since_ms.store(elapsed_ms, Ordering::Relaxed);
            }
        }
        let since = missing_since_ms.load(Ordering::Relaxed);
        if since != NEVER && elapsed_ms.saturating_sub(since) >= grace_ms {
            BackpressureAction::DiscardDataAndFail
        } else {
            BackpressureAction::Retry
        }
    }
}

/// The lowest actor id that no live actor of run `run_id` has (what a hand-started actor takes
/// when it is given none). Two actors started at the same instant may pick the same one; the
/// younger is then refused by [`ActorEndpoint::connect`] ([`ProtocolError::ActorIdTaken`]),
/// which checks the run's live nodes before it makes its own and, for two made in the same
/// instant, again after (the younger node, by creation time, yields).
pub fn free_actor_id(run_id: &RunId) -> Result<ActorId, ProtocolError> {
    let iox_config = names::iceoryx_config(run_id, Side::Actor)?;
    let taken: std::collections::BTreeSet<ActorId> =
        wake::scan_nodes(&iox_config)?.alive.iter().filter_map(|n| names::parse_actor_node_name(n)).collect();
    Ok((0..).map(ActorId).find(|id| !taken.contains(id)).expect("fewer than 2^32 actors"))
}

impl ActorEndpoint {
    /// Opens the run's services, waiting up to `connect_timeout` for the learner to create them.
    pub fn connect(config: ActorConfig) -> Result<Self, ProtocolError> {
        config.dims.check()?;
        let iox_config = names::iceoryx_config(&config.run_id, Side::Actor)?;
        // Declared before the node so that it is dropped after it, also on an error below.
        let domain = wake::RunDomainGuard {
            config: iox_config.clone(),
        };
        let names = ServiceNames::new(&config.run_id);
        let node_name = names::actor_node_name(config.actor_id);
        // Two live actors with one id would share the learner's per-actor sequence check and
        // membership: refuse the second at once.
        if wake::scan_nodes(&iox_config)?.alive.contains(&node_name) {
            return Err(ProtocolError::ActorIdTaken { actor_id: config.actor_id.0, run_id: config.run_id.to_string() });
        }
        let node = NodeBuilder::new()
            .name(&names::node_name(&node_name)?)
            .config(&iox_config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Svc>()
            .map_err(|e| ProtocolError::ipc(&node_name, "node create", e))?;
        // Two actors that ask for one id in the same instant both pass the check above; once
        // both nodes exist, the younger one yields (its node is dropped here).
        if wake::older_node_alive(&iox_config, &node_name, node.id()) {
            return Err(ProtocolError::ActorIdTaken { actor_id: config.actor_id.0, run_id: config.run_id.to_string() });
        }
        let run_id = &config.run_id;
        let timeout = config.connect_timeout;

        // The learner creates the event services last, so once they exist all services do.
        let to_learner_name = names::service_name(&names.to_learner)?;
        let to_learner = open_with_retry(
            &names.to_learner,
            run_id,
            timeout,
            || node.service_builder(&to_learner_name).event().open(),
            event_missing,
        )?;
        let downlink = Downlink::open(&node, run_id, timeout, config.weights, config.dims.latent_dim)?;
        let chunks_name = names::service_name(&names.chunks)?;
        let chunks = open_with_retry(
            &names.chunks,
            run_id,
            timeout,
            || {
                node.service_builder(&chunks_name)
                    .publish_subscribe::<[f32]>()
                    .user_header::<ChunkHeader>()
                    .open()
            },
            pubsub_missing,
        )?;
        let reports_name = names::service_name(&names.reports)?;
        let reports = open_with_retry(
            &names.reports,
            run_id,
            timeout,
            || node.service_builder(&reports_name).publish_subscribe::<EpisodeReportMessage>().open(),
            pubsub_missing,
        )?;

        let chunk_pub = chunks
            .publisher_builder()
            .initial_max_slice_len(config.dims.chunk_payload_len())
            .allocation_strategy(AllocationStrategy::Static)
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
            .set_backpressure_handler(learner_watch(iox_config.clone(), config.learner_grace))
            .create()
            .map_err(|e| ProtocolError::ipc(&names.chunks, "publisher create", e))?;
        let report_pub = reports
            .publisher_builder()
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
            .set_backpressure_handler(learner_watch(iox_config.clone(), config.learner_grace))
            .create()
            .map_err(|e| ProtocolError::ipc(&names.reports, "publisher create", e))?;
        let notifier = to_learner
            .notifier_builder()
            .create()
            .map_err(|e| ProtocolError::ipc(&names.to_learner, "notifier create", e))?;
        let chunk_buffer = chunks.static_config().subscriber_max_buffer_size().max(1);
        let report_buffer = reports.static_config().subscriber_max_buffer_size().max(1);

        // Again, now that any node that was still being made at the first check is listed.
        if wake::older_node_alive(&iox_config, &node_name, node.id()) {
            return Err(ProtocolError::ActorIdTaken { actor_id: config.actor_id.0, run_id: config.run_id.to_string() });
        }
        tracing::info!(run_id = %config.run_id, actor_id = %config.actor_id, "actor endpoint connected");
        Ok(Self {
            run_tag: config.run_id.tag(),
            run_id: config.run_id,
            actor_id: config.actor_id,
            dims: config.dims,
            names,
            iox_config: iox_config.clone(),
            learner_grace: config.learner_grace,
            liveness_interval: config.liveness_interval,
            chunk_pub,
            report_pub,
            downlink,
            notifier,
            _services: ActorServices {
                _chunks: chunks,
                _reports: reports,
                _to_learner: to_learner,
            },
            _node: node,
            _domain: domain,
            rejections: RejectionCounts::default(),
            stats: ActorStats::default(),
            next_seq: 0,
            resend_copy: Vec::with_capacity(config.dims.chunk_payload_len()),
            unannounced_chunks: 0,
            unannounced_reports: 0,
            chunk_buffer,
            report_buffer,
            last_liveness: Instant::now(),
            learner_missing_since: None,
        })
    }

    pub fn actor_id(&self) -> ActorId {
        self.actor_id
    }

    pub fn dims(&self) -> Dims {
        self.dims
    }

    pub fn rejections(&self) -> &RejectionCounts {
        &self.rejections
    }

    pub fn stats(&self) -> &ActorStats {
        &self.stats
    }

    /// Loans a zeroed chunk in shared memory; write it through [`ChunkLoan::writer`] and
    /// [`ChunkLoan::send`] it. One loan at a time.
    pub fn loan_chunk(&mut self, meta: ChunkMeta) -> Result<ChunkLoan<'_>, ProtocolError> {
        let header = outgoing_header(
            &meta,
            &self.dims,
            self.run_tag,
            self.actor_id,
            self.next_seq,
        )?;
        let mut sample = self
            .chunk_pub
            .loan_slice(self.dims.chunk_payload_len())
            .map_err(|e| ProtocolError::ipc(&self.names.chunks, "loan", e))?;
        *sample.user_header_mut() = header;
        Ok(ChunkLoan {
            sample,
            endpoint: self,
        })
    }

    /// Loans a chunk and sends it with the raw `header` as given: no checks, no sequence
    /// number. For tests and tools that must produce what a buggy or foreign sender would.
    pub fn send_raw_chunk(
        &mut self,
        header: ChunkHeader,
        payload: &[f32],
    ) -> Result<(), ProtocolError> {
        self.raw_chunk(header, payload, Announce::Now)
    }

    /// [`ActorEndpoint::send_raw_chunk`] without waking the learner: call
    /// [`ActorEndpoint::wake_learner`] after the batch. The Zenoh bridge forwards the chunks of
    /// actors on other hosts with it, headers as their actors wrote them.
    pub fn send_raw_chunk_batched(
        &mut self,
        header: ChunkHeader,
        payload: &[f32],
    ) -> Result<(), ProtocolError> {
        self.raw_chunk(header, payload, Announce::Later)
    }

    fn raw_chunk(&mut self, header: ChunkHeader, payload: &[f32], announce: Announce) -> Result<(), ProtocolError> {
        let mut sample = self
            .chunk_pub
            .loan_slice_uninit(payload.len())
            .map_err(|e| ProtocolError::ipc(&self.names.chunks, "loan", e))?;
        *sample.user_header_mut() = header;
        let sample = sample.write_from_slice(payload);
        self.finish_chunk(sample, announce)
    }

    fn finish_chunk(
        &mut self,
        sample: SampleMut<Svc, [f32], ChunkHeader>,
        announce: Announce,
    ) -> Result<(), ProtocolError> {
        // A copy to send again if nobody took it (module docs, "Not yet connected").
        let header = *sample.user_header();
        self.resend_copy.clear();
        self.resend_copy.extend_from_slice(sample.payload());
        let mut sample = Some(sample);
        let mut pause = RESEND_PAUSE_MIN;
        loop {
            let to_send = match sample.take() {
                Some(s) => s,
                None => {
                    let mut s = self
                        .chunk_pub
                        .loan_slice_uninit(self.resend_copy.len())
                        .map_err(|e| ProtocolError::ipc(&self.names.chunks, "loan", e))?;
                    *s.user_header_mut() = header;
                    s.write_from_slice(&self.resend_copy)
                }
            };
            match to_send.send() {
                Ok(0) => {
                    self.stats.resends += 1;
                    self.pause_before_resend(&mut pause)?;
                }
                Ok(_) => break,
                Err(SendError::UnableToDeliver) => {
                    return Err(self.learner_gone_after_backpressure());
                }
                Err(e) => return Err(ProtocolError::ipc(&self.names.chunks, "send", e)),
            }
        }
        self.next_seq += 1;
        self.stats.chunks_sent += 1;
        self.unannounced_chunks += 1;
        if announce == Announce::Now || self.unannounced_chunks >= self.chunk_buffer {
            self.wake_learner()?;
        }
        Ok(())
    }

    /// Publishes an episode report (blocking under backpressure like chunks) and wakes the
    /// learner.
    pub fn send_report(&mut self, report: &EpisodeReport) -> Result<(), ProtocolError> {
        self.publish_report(report, Announce::Now)
    }

    /// Publishes an episode report without waking the learner: call
    /// [`ActorEndpoint::wake_learner`] after the batch (module docs).
    pub fn send_report_batched(&mut self, report: &EpisodeReport) -> Result<(), ProtocolError> {
        self.publish_report(report, Announce::Later)
    }

    /// Wakes the learner for every message published since the last notification: one event,
    /// whatever their number and kind. Does nothing if there are none.
    pub fn wake_learner(&mut self) -> Result<(), ProtocolError> {
        if self.unannounced_chunks > 0 {
            self.notify_learner(event_id::CHUNK)?;
        } else if self.unannounced_reports > 0 {
            self.notify_learner(event_id::REPORT)?;
        }
        self.unannounced_chunks = 0;
        self.unannounced_reports = 0;
        Ok(())
    }

    fn publish_report(
        &mut self,
        report: &EpisodeReport,
        announce: Announce,
    ) -> Result<(), ProtocolError> {
        let message = EpisodeReportMessage::from_report(report, self.run_tag)?;
        let mut pause = RESEND_PAUSE_MIN;
        loop {
            match self.report_pub.send_copy(message) {
                Ok(0) => {
                    self.stats.resends += 1;
                    self.pause_before_resend(&mut pause)?;
                }
                Ok(_) => break,
                Err(SendError::UnableToDeliver) => {
                    return Err(self.learner_gone_after_backpressure());
                }
                Err(e) => return Err(ProtocolError::ipc(&self.names.reports, "send", e)),
            }
        }
        self.stats.reports_sent += 1;
        self.unannounced_reports += 1;
        if announce == Announce::Now || self.unannounced_reports >= self.report_buffer {
            self.wake_learner()?;
        }
        Ok(())
    }

    /// Nobody received the last send: the learner has not connected to this actor's publisher
    /// yet (or is gone). Wake it, wait a little (1 ms doubling to 10 ms), and check it is alive.
    fn pause_before_resend(&mut self, pause: &mut Duration) -> Result<(), ProtocolError> {
        self.notify_learner(event_id::CHUNK)?;
        std::thread::sleep(*pause);
        *pause = (*pause * 2).min(RESEND_PAUSE_MAX);
        self.check_learner()
    }

    fn notify_learner(&mut self, id: usize) -> Result<(), ProtocolError> {
        self.notifier
            .notify_with_custom_event_id(EventId::new(id))
            .map_err(|e| ProtocolError::ipc(&self.names.to_learner, "notify", e))?;
        self.stats.notifications += 1;
        Ok(())
    }

    fn learner_gone_after_backpressure(&mut self) -> ProtocolError {
        // The handler gave up after the grace period: clean up a dead learner, then report.
        let _ = self.check_learner();
        ProtocolError::LearnerGone {
            run_id: self.run_id.to_string(),
            node: LEARNER_NODE_NAME.to_string(),
            waited: self.learner_grace,
            grace: self.learner_grace,
        }
    }

    /// Blocks until the learner announces weights or control, or `timeout` passes. Checks the
    /// learner's node every `liveness_interval` and fails with [`ProtocolError::LearnerGone`]
    /// once it has been missing for `learner_grace`. Does not spin.
    pub fn wait(&mut self, timeout: Duration) -> Result<ActorWake, ProtocolError> {
        let start = Instant::now();
        loop {
            let now = Instant::now();
            if now.duration_since(self.last_liveness) >= self.liveness_interval {
                self.check_learner()?;
                if self.downlink.pending()? {
                    return Ok(ActorWake { notified: true });
                }
            }
            let elapsed = now.duration_since(start);
            if elapsed >= timeout {
                return Ok(ActorWake { notified: false });
            }
            let until_liveness = self
                .liveness_interval
                .saturating_sub(now.duration_since(self.last_liveness));
            let slice = (timeout - elapsed)
                .min(until_liveness)
                .max(Duration::from_micros(1));
            let woken = self.downlink.waiter().wait(slice)?;
            if woken.notifier_died {
                self.check_learner()?;
            }
            if woken.notified {
                return Ok(ActorWake { notified: true });
            }
        }
    }

    /// Checks that the learner's node is alive; cleans up a dead learner node. Fails once the
    /// learner has been missing for `learner_grace`.
    pub fn check_learner(&mut self) -> Result<(), ProtocolError> {
        let now = Instant::now();
        self.last_liveness = now;
        let scan = wake::scan_nodes(&self.iox_config)?;
        for (name, view) in scan.dead {
            if name.as_deref() == Some(LEARNER_NODE_NAME) {
                match view.try_remove_stale_resources() {
                    Ok(()) => {
                        tracing::warn!(run_id = %self.run_id, "the learner's node is dead; its resources were cleaned up")
                    }
                    Err(e) => {
                        tracing::warn!(run_id = %self.run_id, error = ?e, "the learner's node is dead; clean-up failed")
                    }
                }
            }
        }
        if scan.alive.iter().any(|n| n == LEARNER_NODE_NAME) {
            if self.learner_missing_since.take().is_some() {
                tracing::info!(run_id = %self.run_id, "the learner's node is back");
            }
            return Ok(());
        }
        let since = *self.learner_missing_since.get_or_insert_with(|| {
            tracing::warn!(run_id = %self.run_id, grace = ?self.learner_grace, "the learner's node is missing; waiting for it");
            now
        });
        let waited = now.duration_since(since);
        if waited >= self.learner_grace {
            return Err(ProtocolError::LearnerGone {
                run_id: self.run_id.to_string(),
                node: LEARNER_NODE_NAME.to_string(),
                waited,
                grace: self.learner_grace,
            });
        }
        Ok(())
    }

    /// The newest valid control state not seen before, or `None`.
    pub fn try_recv_control(&mut self) -> Result<Option<Control>, ProtocolError> {
        let newest = self.downlink.try_recv_control(&mut self.rejections)?;
        if newest.is_some() {
            self.stats.controls_received += 1;
        }
        Ok(newest.map(|(_, control)| control))
    }

    /// The newest valid weights snapshot newer than the last one returned, or `None`.
    ///
    /// If a newer but invalid snapshot arrives after a valid one in the same call, the valid
    /// one is already released (two borrows at most: the one the caller holds and the one
    /// being received), and this returns `None`: the actor keeps its current weights.
    pub fn try_recv_weights(&mut self) -> Result<Option<Weights>, ProtocolError> {
        let newest = self.downlink.try_recv_weights(&mut self.rejections)?;
        if newest.is_some() {
            self.stats.weights_received += 1;
        }
        Ok(newest.map(|sample| Weights { sample }))
    }
}

/// A chunk loaned from shared memory: write it in place, then send.
pub struct ChunkLoan<'a> {
    sample: SampleMut<Svc, [f32], ChunkHeader>,
    endpoint: &'a mut ActorEndpoint,
}

impl ChunkLoan<'_> {
    /// A writer over the payload (zeroed when loaned).
    pub fn writer(&mut self) -> ChunkMut<'_> {
        let dims = self.endpoint.dims;
        ChunkMut::new(dims, self.sample.payload_mut())
            .expect("the loan has the dims' payload length")
    }

    /// The header the endpoint filled in (sequence number, run, dims, version).
    pub fn header(&self) -> &ChunkHeader {
        self.sample.user_header()
    }

    /// Publishes the chunk and wakes the learner; blocks under backpressure (module docs).
    pub fn send(self) -> Result<(), ProtocolError> {
        self.endpoint.finish_chunk(self.sample, Announce::Now)
    }

    /// Publishes the chunk without waking the learner: call [`ActorEndpoint::wake_learner`]
    /// after the batch (module docs, "Waking the learner once per batch"). Blocks under
    /// backpressure like [`ChunkLoan::send`].
    pub fn send_batched(self) -> Result<(), ProtocolError> {
        self.endpoint.finish_chunk(self.sample, Announce::Later)
    }
}

/// Whether a send notifies the learner at once or leaves it to [`ActorEndpoint::wake_learner`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Announce {
    Now,
    Later,
}

impl Drop for ActorEndpoint {
    fn drop(&mut self) {
        // Best effort: the learner's liveness tick would find the messages anyway.
        let _ = self.wake_learner();
    }
}
