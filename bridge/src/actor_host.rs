//! The bridge on an actor host: to the actors there it is the learner.
//!
//! ```text
//!  down ──Kind::Weights/Control──▶ LearnerEndpoint (node `learner`) ──weights, control──▶ actors
//!  up/<host> ◀──Kind::Chunk/Report/Members── LearnerEndpoint ◀──chunks, reports── actors
//! ```
//!
//! It creates the run's services here with the learner's settings (a [`LearnerEndpoint`] built
//! from the run description the learner's host sends), so `actor --env … --run-id …` runs on
//! this host unchanged, zero-copy up to the bridge.
//!
//! # Its life, as [`run`] calls it
//! 1. `Link::connect`: the Zenoh session, the subscriptions (messages down, this host's
//!    acknowledgements, the learner's host's liveliness), the publisher up, and last this
//!    host's liveliness token, which announces it.
//! 2. `wait_for_description`: the learner's run description, the messages down that came
//!    meanwhile kept for later.
//! 3. `hold_remote_ids`: the ids live elsewhere held, before any actor here can take one.
//! 4. `create_services`: the run's services on this host, the ones the actors open.
//! 5. `Host::forward`, the forwarding loop, each round: what the learner's host sent
//!    (liveliness, acknowledgements, weights, control, live ids) handled, what is outstanding
//!    too long sent again, the end if the learner's host has been gone too long; then a wait
//!    on the actors, and their membership changes, chunks (within the window) and reports
//!    sent up; the end once the learner's shutdown has reached the actors; the counters
//!    written every second.
//! 6. `Host::finish`: the counters written, the holds and the services let go, the session
//!    closed. (A failing port or Zenoh call leaves `run` at once, with its error.)
//!
//! # Deviations and decisions
//! - **Flow control by a window**: at most `window` frames may be unacknowledged; while the
//!   window is full the bridge takes no chunk from its actors, whose publishers then block
//!   (backpressure, as with a local learner). Unacknowledged messages are kept and sent again,
//!   in order (go-back-N), when the learner's host comes back after a lost link or when no
//!   acknowledgement has come for 2 s; the learner's host hands frames on in order only and
//!   drops the ones it already has by their `seq`.
//! - The learner's shutdown is handed on, and the bridge ends once its actors have left (or
//!   after 10 s). A learner's host missing for `learner_timeout` ends it with an error, and
//!   its node `learner` goes with it, so the actors here see their learner gone.
//! - Actor ids live on other hosts are held here as [`ActorIdHold`] nodes, so a hand-started
//!   actor takes an id free in the whole run. The holds are not actors: their joins and
//!   leaves are not reported.

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::Context;
use protocol::describe::RunDescription;
use protocol::observer::ActorIdHold;
use protocol::{ActorId, EpisodeReportMessage, LearnerConfig, LearnerEndpoint, LearnerWake, Membership, RunId};
use serde::Serialize;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::sample::SampleKind;
use zenoh::{Session, Wait};

use crate::learner_host::dims_of;
use crate::net::{Keys, NetOptions, incarnation};
use crate::wire::{self, Kind, MemberState, Reader, Writer};

#[derive(Debug, Clone)]
pub struct ActorHostOptions {
    pub run_id: RunId,
    /// This host's name in the run (its key expressions and sender id).
    pub host: String,
    pub net: NetOptions,
    /// Most frames sent and not yet acknowledged.
    pub window: usize,
    /// How long to wait for the learner's host at start, and how long it may be missing later.
    pub learner_timeout: Duration,
    pub stats_file: Option<PathBuf>,
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct ActorHostStats {
    pub side: &'static str,
    pub run_id: String,
    pub host: String,
    pub chunks_sent: u64,
    pub reports_sent: u64,
    pub weights_received: u64,
    pub controls_received: u64,
    pub frames_sent: u64,
    pub bytes_sent: u64,
    /// Messages sent again after the learner's host came back.
    pub messages_resent: u64,
    /// Times the window was full (the actors here were held back).
    pub window_full: u64,
    pub frames_rejected: u64,
    pub learner_host_lost: u64,
    pub actors_joined: u64,
    pub actors_left: u64,
    pub actors_died: u64,
    pub ids_held: usize,
    /// The run's services exist on this host: actors started from now on can join (the stats
    /// file is first written at that moment, so a script or test waits for this instead of
    /// racing the bridge's start-up with an actor's connect timeout).
    pub services_up: bool,
}

/// Most bytes of frames gathered into one message up before it is sent.
const MESSAGE_BYTES: usize = 48 * 1024;
/// Outstanding frames with no acknowledgement for this long are sent again.
const RESEND_AFTER: Duration = Duration::from_secs(2);
/// After the learner's shutdown: how long at least to wait before ending once this host's
/// actors have left, and how long at most to wait for them.
const SHUTDOWN_SETTLE: Duration = Duration::from_millis(500);
const SHUTDOWN_LIMIT: Duration = Duration::from_secs(10);
/// How often the counters are written while the bridge runs.
const STATS_EVERY: Duration = Duration::from_secs(1);

/// Runs until the learner's shutdown has reached this host's actors, the learner's host is
/// gone for `learner_timeout`, or `stop` is raised.
pub fn run(opts: &ActorHostOptions, stop: &AtomicBool) -> anyhow::Result<ActorHostStats> {
    crate::net::check_host_name(&opts.host)?;
    anyhow::ensure!(opts.window >= 1, "--window must be at least 1");
    protocol::names::namespace()?;
    let link = Link::connect(opts)?;
    let mut stats = ActorHostStats { side: "actor-host", run_id: opts.run_id.to_string(), host: opts.host.clone(), ..Default::default() };
    let Some(Described { description, early }) = wait_for_description(opts, &link, stop)? else {
        return Ok(stats);
    };
    // The ids live elsewhere are held before the services exist, so that no actor here can
    // take one of them in between.
    let holds = hold_remote_ids(&opts.run_id, &early)?;
    let endpoint = create_services(opts, &description, stop)?;
    stats.services_up = true;
    crate::write_stats(opts.stats_file.as_deref(), &stats);
    let mut host = Host::new(opts, link, endpoint, holds, stats, early);
    let end = host.forward(stop)?;
    host.finish(end)
}

/// What Zenoh's callbacks hand the bridge's thread.
enum Inbound {
    Down(Vec<u8>),
    Ack(Vec<u8>),
    LearnerAlive,
    LearnerGone,
}

/// This host's side of the Zenoh session: what comes from the learner's host arrives on `rx`
/// (the callbacks only push bytes), what goes up leaves by `up`.
///
/// The fields drop in their order: the token and the declarations first, the session last.
struct Link {
    _token: LivelinessToken,
    up: Publisher<'static>,
    _learner: Subscriber<()>,
    _acks: Subscriber<()>,
    _down: Subscriber<()>,
    rx: mpsc::Receiver<Inbound>,
    session: Session,
}

impl Link {
    /// Step 1: opens the session, subscribes to the run's messages down, this host's
    /// acknowledgements and the learner's host's liveliness, declares the publisher up, and
    /// last announces this host (its liveliness token), on which the learner's host sends it
    /// the run's state.
    fn connect(opts: &ActorHostOptions) -> anyhow::Result<Self> {
        let session = opts.net.open()?;
        let keys = Keys::new(&opts.run_id);
        let (tx, rx) = mpsc::channel::<Inbound>();
        let down_tx = tx.clone();
        let down = session
            .declare_subscriber(keys.down())
            .callback(move |s| {
                let _ = down_tx.send(Inbound::Down(s.payload().to_bytes().into_owned()));
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("zenoh subscribe {}: {e}", keys.down()))?;
        let ack_tx = tx.clone();
        let acks = session
            .declare_subscriber(keys.ack(&opts.host))
            .callback(move |s| {
                let _ = ack_tx.send(Inbound::Ack(s.payload().to_bytes().into_owned()));
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("zenoh subscribe (acks): {e}"))?;
        let learner = session
            .liveliness()
            .declare_subscriber(keys.alive_learner())
            .history(true)
            .callback(move |s| {
                let _ = tx.send(match s.kind() {
                    SampleKind::Put => Inbound::LearnerAlive,
                    SampleKind::Delete => Inbound::LearnerGone,
                });
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("zenoh liveliness subscribe: {e}"))?;
        let up = session
            .declare_publisher(keys.up(&opts.host))
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(|e| anyhow::anyhow!("zenoh publisher: {e}"))?;
        // Declared last: the learner's host sends the run's state when it sees it.
        let token = session
            .liveliness()
            .declare_token(keys.alive_host(&opts.host))
            .wait()
            .map_err(|e| anyhow::anyhow!("zenoh liveliness token: {e}"))?;
        tracing::info!(run_id = %opts.run_id, host = opts.host, connect = ?opts.net.connect, "actor-host bridge up; waiting for the learner's host");
        Ok(Link { _token: token, up, _learner: learner, _acks: acks, _down: down, rx, session })
    }
}

/// The learner's run description, and every message down that came up to and with it.
struct Described {
    description: RunDescription,
    early: Vec<Vec<u8>>,
}

/// Step 2: waits up to `learner_timeout` for the run description the learner's host sends.
/// The messages down that come meanwhile are kept, to be handled once the services exist;
/// acknowledgements and liveliness news are not. `None` when `stop` is raised.
fn wait_for_description(opts: &ActorHostOptions, link: &Link, stop: &AtomicBool) -> anyhow::Result<Option<Described>> {
    let run = &opts.run_id;
    let run_tag = run.tag();
    let deadline = Instant::now() + opts.learner_timeout;
    let mut early = Vec::new();
    loop {
        if stop.load(Ordering::SeqCst) {
            return Ok(None);
        }
        let left = deadline.saturating_duration_since(Instant::now());
        anyhow::ensure!(
            !left.is_zero(),
            "no learner's host of run `{run}` answered within {:.0} s (endpoints {:?}){}",
            opts.learner_timeout.as_secs_f64(),
            opts.net.connect,
            if opts.net.uses_tls() {
                // The learner's host ends a refused handshake inside the transport: from here a
                // certificate of another CA looks like no answer.
                "; over tls/ and quic/ the learner's host also refuses a host whose certificate is not signed \
                 by the run's CA: check that this host's certificate and --tls-root-ca are the ones `bridge certs` \
                 made for this run"
            } else {
                ""
            }
        );
        if let Ok(Inbound::Down(bytes)) = link.rx.recv_timeout(left.min(Duration::from_millis(100))) {
            for frame in Reader::new(run_tag, &bytes).flatten() {
                if frame.header.kind == Kind::Describe {
                    let description = RunDescription::from_bytes(frame.body).map_err(|e| anyhow::anyhow!("{e}"))?;
                    early.push(bytes.clone());
                    return Ok(Some(Described { description, early }));
                }
            }
            early.push(bytes);
        }
    }
}

/// Step 3: holds the ids that the `Members` frames among `early` name (no actor runs here
/// yet).
fn hold_remote_ids(run: &RunId, early: &[Vec<u8>]) -> anyhow::Result<BTreeMap<ActorId, ActorIdHold>> {
    let run_tag = run.tag();
    let mut holds = BTreeMap::new();
    for bytes in early {
        for frame in Reader::new(run_tag, bytes).flatten() {
            if frame.header.kind == Kind::Members {
                update_holds(run, &frame, &BTreeSet::new(), &mut holds)?;
            }
        }
    }
    Ok(holds)
}

/// Step 4: creates the run's services on this host with the learner's settings, the ones
/// the actors here open. A bridge restarted after a crash finds the services its predecessor
/// made, held by the actors that wait for it: they let go once their learner has been missing
/// for their connect timeout, so this keeps trying (as a resumed learner does), for up to
/// `learner_timeout`.
fn create_services(opts: &ActorHostOptions, description: &RunDescription, stop: &AtomicBool) -> anyhow::Result<LearnerEndpoint> {
    let dims = dims_of(description)?;
    let mut config = LearnerConfig::new(opts.run_id.clone(), dims);
    config.max_weights_len = description.layout().len();
    config.description = Some(description.to_bytes());
    let started = Instant::now();
    let endpoint = loop {
        if let Err(e) = LearnerEndpoint::clean_dead_nodes(&opts.run_id) {
            tracing::warn!(error = %e, "cannot clean up the run's dead nodes on this host");
        }
        match LearnerEndpoint::create(config.clone()) {
            Ok(endpoint) => break endpoint,
            Err(e) if started.elapsed() < opts.learner_timeout && !stop.load(Ordering::SeqCst) => {
                tracing::warn!(error = %e, "cannot create the run's services yet (the actors of an earlier bridge may still hold them); retrying");
                std::thread::sleep(Duration::from_secs(1));
            }
            Err(e) => return Err(e).context("creating the run's services on this host"),
        }
    };
    tracing::info!(env = description.env, dims = %dims, "the run's services are up on this host");
    Ok(endpoint)
}

/// A message sent up and not yet acknowledged.
struct Unacked {
    /// The seq of its last frame.
    last_seq: u64,
    frames: usize,
    bytes: Vec<u8>,
}

/// How the forwarding loop ended by itself. (A failing port or Zenoh call leaves [`run`] at
/// once, with its error.)
enum End {
    Stopped,
    /// The learner shut the run down and this host's actors are done.
    ShutDown,
    /// The learner's host has been missing for `learner_timeout`: this long.
    LearnerLost(Duration),
}

/// The bridge's state from the moment the run's services exist: the one thread that owns
/// every iceoryx2 port runs [`Host::forward`].
///
/// The fields drop in their order: the services before the holds, Zenoh last.
struct Host<'a> {
    opts: &'a ActorHostOptions,
    run_tag: u64,
    stats: ActorHostStats,
    /// Messages down received before the services existed, handled first.
    pending: VecDeque<Inbound>,
    writer: Writer,
    /// Sent and not acknowledged, oldest first; `in_flight` counts their frames.
    unacked: VecDeque<Unacked>,
    in_flight: usize,
    last_ack_progress: Instant,
    /// The actors of this host.
    local: BTreeSet<ActorId>,
    last_weights: u64,
    last_control_seq: Option<u64>,
    /// The snapshot's floats, decoded into this one buffer.
    floats: Vec<f32>,
    learner_gone_since: Option<Instant>,
    learner_seen: bool,
    shutdown_since: Option<Instant>,
    /// Rounds in a row in which nothing was sent and no actor notified.
    idle_rounds: u32,
    last_stats_write: Instant,
    endpoint: LearnerEndpoint,
    /// The ids live on other hosts.
    holds: BTreeMap<ActorId, ActorIdHold>,
    link: Link,
}

impl<'a> Host<'a> {
    fn new(
        opts: &'a ActorHostOptions,
        link: Link,
        endpoint: LearnerEndpoint,
        holds: BTreeMap<ActorId, ActorIdHold>,
        stats: ActorHostStats,
        early: Vec<Vec<u8>>,
    ) -> Self {
        let run_tag = opts.run_id.tag();
        Host {
            opts,
            run_tag,
            stats,
            pending: early.into_iter().map(Inbound::Down).collect(),
            writer: Writer::new(run_tag, wire::host_id(&opts.host), incarnation()),
            unacked: VecDeque::new(),
            in_flight: 0,
            last_ack_progress: Instant::now(),
            local: BTreeSet::new(),
            last_weights: 0,
            last_control_seq: None,
            floats: Vec::new(),
            learner_gone_since: None,
            learner_seen: false,
            shutdown_since: None,
            idle_rounds: 0,
            last_stats_write: Instant::now(),
            endpoint,
            holds,
            link,
        }
    }

    /// Step 5, the forwarding loop: what came from the learner's host goes to the actors,
    /// what is outstanding too long goes again, then the thread waits on the actors here and
    /// sends up their membership, chunks and reports.
    fn forward(&mut self, stop: &AtomicBool) -> anyhow::Result<End> {
        loop {
            if stop.load(Ordering::SeqCst) {
                return Ok(End::Stopped);
            }
            self.take_from_learner_host()?;
            self.resend_if_unacknowledged()?;
            if let Some(since) = self.learner_gone_since
                && since.elapsed() >= self.opts.learner_timeout
            {
                return Ok(End::LearnerLost(since.elapsed()));
            }

            let wake = self.wait_on_actors()?;
            self.send_membership(wake.membership);
            self.send_chunks()?;
            self.send_reports()?;
            let sent_before = self.stats.frames_sent;
            self.flush()?;
            self.idle_rounds = if self.stats.frames_sent > sent_before || wake.notified { 0 } else { self.idle_rounds + 1 };

            if self.actors_done_after_shutdown() {
                tracing::info!("the learner shut the run down; this host's actors are done");
                return Ok(End::ShutDown);
            }
            if self.last_stats_write.elapsed() >= STATS_EVERY {
                self.last_stats_write = Instant::now();
                crate::write_stats(self.opts.stats_file.as_deref(), &self.stats);
            }
        }
    }

    /// Handles everything the learner's host has sent so far (the early messages first).
    fn take_from_learner_host(&mut self) -> anyhow::Result<()> {
        while let Some(inbound) = self.pending.pop_front().or_else(|| self.link.rx.try_recv().ok()) {
            match inbound {
                Inbound::LearnerAlive => self.learner_alive()?,
                Inbound::LearnerGone => {
                    self.stats.learner_host_lost += 1;
                    tracing::warn!("the learner's host is gone; waiting for it");
                    self.learner_gone_since.get_or_insert_with(Instant::now);
                }
                Inbound::Ack(bytes) => self.acknowledged(&bytes),
                Inbound::Down(bytes) => self.hand_down(&bytes)?,
            }
        }
        Ok(())
    }

    /// The learner's host is there. Seen again (back after a lost link, or a new one): it is
    /// sent again what it has not acknowledged, and told this host's actors.
    fn learner_alive(&mut self) -> anyhow::Result<()> {
        if self.learner_gone_since.take().is_some() || self.learner_seen {
            tracing::info!(resend = self.unacked.len(), "the learner's host is back; sending again what it has not acknowledged");
            self.resend_outstanding()?;
            let ids: Vec<(u32, MemberState)> = self.local.iter().map(|id| (id.0, MemberState::Joined)).collect();
            self.writer.members(&ids);
        }
        self.learner_seen = true;
        Ok(())
    }

    /// Lets go of the messages an acknowledgement (of this incarnation) covers.
    fn acknowledged(&mut self, bytes: &[u8]) {
        for frame in Reader::new(self.run_tag, bytes) {
            match frame {
                Ok(f) if f.header.kind == Kind::Ack => {
                    let (inc, seq) = f.ack();
                    if inc != self.writer.incarnation() {
                        continue;
                    }
                    while self.unacked.front().is_some_and(|m| m.last_seq <= seq) {
                        let message = self.unacked.pop_front().unwrap();
                        self.in_flight -= message.frames;
                        self.last_ack_progress = Instant::now();
                    }
                }
                Ok(_) => self.stats.frames_rejected += 1,
                Err(e) => {
                    self.stats.frames_rejected += 1;
                    tracing::warn!(error = %e, "malformed acknowledgement");
                    break;
                }
            }
        }
    }

    /// Hands a message down to the actors here: newer weights and control are published on
    /// the run's services, the live ids update the holds.
    fn hand_down(&mut self, bytes: &[u8]) -> anyhow::Result<()> {
        for frame in Reader::new(self.run_tag, bytes) {
            let frame = match frame {
                Ok(f) => f,
                Err(e) => {
                    self.stats.frames_rejected += 1;
                    tracing::warn!(error = %e, "malformed frame from the learner's host; the rest of its message is dropped");
                    break;
                }
            };
            match frame.header.kind {
                Kind::Weights => self.publish_weights(&frame),
                Kind::Control => self.publish_control(&frame)?,
                Kind::Members => {
                    update_holds(&self.opts.run_id, &frame, &self.local, &mut self.holds)?;
                    self.stats.ids_held = self.holds.len();
                }
                Kind::Describe => {}
                kind => {
                    self.stats.frames_rejected += 1;
                    tracing::warn!(?kind, "a frame the learner's host does not send; refused");
                }
            }
        }
        Ok(())
    }

    fn publish_weights(&mut self, frame: &wire::Frame<'_>) {
        let header = frame.weights(&mut self.floats);
        if header.weights_version > self.last_weights {
            let meta = header.meta();
            match self.endpoint.publish_weights(&meta, &self.floats) {
                Ok(()) => {
                    self.last_weights = header.weights_version;
                    self.stats.weights_received += 1;
                }
                Err(e) => {
                    self.stats.frames_rejected += 1;
                    tracing::warn!(error = %e, "weights snapshot refused");
                }
            }
        }
    }

    fn publish_control(&mut self, frame: &wire::Frame<'_>) -> anyhow::Result<()> {
        let message = frame.control();
        match message.to_control(self.run_tag) {
            Ok(c) if self.last_control_seq.is_none_or(|s| c.seq > s) => {
                self.last_control_seq = Some(c.seq);
                self.endpoint.publish_control(c.phase, c.paused, c.shutdown)?;
                self.stats.controls_received += 1;
                if c.shutdown {
                    self.shutdown_since.get_or_insert_with(Instant::now);
                }
            }
            Ok(_) => {}
            Err(r) => {
                self.stats.frames_rejected += 1;
                tracing::warn!(reason = r.reason.name(), detail = r.detail, "control refused");
            }
        }
        Ok(())
    }

    /// No acknowledgement for a while with frames outstanding: something was lost on the way
    /// (a link that dropped and came back within the lease): send it all again.
    fn resend_if_unacknowledged(&mut self) -> anyhow::Result<()> {
        if !self.unacked.is_empty() && self.last_ack_progress.elapsed() >= RESEND_AFTER && self.learner_gone_since.is_none() {
            tracing::warn!(messages = self.unacked.len(), "no acknowledgement for {RESEND_AFTER:?}; sending again what is outstanding");
            self.resend_outstanding()?;
        }
        Ok(())
    }

    /// Sends every unacknowledged message again, in order (go-back-N).
    fn resend_outstanding(&mut self) -> anyhow::Result<()> {
        for message in &self.unacked {
            self.link.up.put(message.bytes.clone()).wait().map_err(|e| anyhow::anyhow!("zenoh put (resend): {e}"))?;
            self.stats.messages_resent += 1;
        }
        self.last_ack_progress = Instant::now();
        Ok(())
    }

    /// The thread sleeps here, on the actors; what comes from the learner's host is looked at
    /// between waits: short ones while messages flow, 1 ms when idle (the latency of a control
    /// message or snapshot on its way to the actors, at about 2000 wake-ups/s).
    fn wait_on_actors(&mut self) -> anyhow::Result<LearnerWake> {
        let timeout = if self.idle_rounds > 100 { Duration::from_millis(1) } else { Duration::from_micros(200) };
        Ok(self.endpoint.wait(timeout)?)
    }

    /// Counts the joins, leaves and deaths of this host's actors and puts them in the next
    /// message up (the holds' own joins and leaves are not reported).
    fn send_membership(&mut self, membership: Vec<Membership>) {
        let mut changes = Vec::new();
        for change in membership {
            let (id, state) = match change {
                Membership::Joined(id) => (id, MemberState::Joined),
                Membership::Left(id) => (id, MemberState::Left),
                Membership::Died(id) => (id, MemberState::Died),
            };
            if self.holds.contains_key(&id) && state == MemberState::Joined {
                continue; // our own hold
            }
            match state {
                MemberState::Joined => {
                    if !self.local.insert(id) {
                        continue;
                    }
                    self.stats.actors_joined += 1;
                }
                MemberState::Left | MemberState::Died => {
                    if !self.local.remove(&id) {
                        continue; // a hold dropped
                    }
                    if state == MemberState::Died {
                        self.stats.actors_died += 1;
                        tracing::warn!(actor = id.0, "actor died");
                    } else {
                        self.stats.actors_left += 1;
                    }
                }
            }
            changes.push((id.0, state));
        }
        if !changes.is_empty() {
            self.writer.members(&changes);
        }
    }

    /// Takes the actors' chunks while the window has room (a full window counts once per
    /// round), their headers as written, sending a message whenever it reaches
    /// `MESSAGE_BYTES`.
    fn send_chunks(&mut self) -> anyhow::Result<()> {
        let window_before = self.stats.window_full;
        loop {
            if self.in_flight + self.writer.frames() >= self.opts.window {
                if self.stats.window_full == window_before {
                    self.stats.window_full += 1;
                }
                return Ok(());
            }
            let Some(chunk) = self.endpoint.try_recv_chunk()? else { return Ok(()) };
            let view = chunk.view();
            self.writer.chunk(view.header(), view.payload());
            drop(chunk);
            self.stats.chunks_sent += 1;
            if self.writer.len() >= MESSAGE_BYTES {
                self.flush()?;
            }
        }
    }

    fn send_reports(&mut self) -> anyhow::Result<()> {
        while let Some(report) = self.endpoint.try_recv_report()? {
            let message = EpisodeReportMessage::from_report(&report, self.run_tag)?;
            self.writer.report(&message);
            self.stats.reports_sent += 1;
        }
        Ok(())
    }

    /// Sends the frames written so far up as one message, kept until acknowledged.
    fn flush(&mut self) -> anyhow::Result<()> {
        if self.writer.is_empty() {
            return Ok(());
        }
        let frames = self.writer.frames();
        let last_seq = self.writer.next_seq() - 1;
        let bytes = self.writer.take();
        self.stats.frames_sent += frames as u64;
        self.stats.bytes_sent += bytes.len() as u64;
        self.link.up.put(bytes.clone()).wait().map_err(|e| anyhow::anyhow!("zenoh put (up): {e}"))?;
        self.unacked.push_back(Unacked { last_seq, frames, bytes });
        self.in_flight += frames;
        Ok(())
    }

    /// After the learner's shutdown: this host's actors have left (and `SHUTDOWN_SETTLE` has
    /// passed), or `SHUTDOWN_LIMIT` has.
    fn actors_done_after_shutdown(&self) -> bool {
        let Some(since) = self.shutdown_since else { return false };
        let actors_left = self.local.is_empty() && self.endpoint.alive_actors().iter().all(|id| self.holds.contains_key(id));
        (actors_left && since.elapsed() >= SHUTDOWN_SETTLE) || since.elapsed() >= SHUTDOWN_LIMIT
    }

    /// Step 6, the end: writes the counters, lets go of the holds, then of the run's services
    /// (the actors here see their learner gone), and closes the session.
    fn finish(self, end: End) -> anyhow::Result<ActorHostStats> {
        crate::write_stats(self.opts.stats_file.as_deref(), &self.stats);
        drop(self.holds);
        drop(self.endpoint);
        let _ = self.link.session.close().wait();
        match end {
            End::Stopped | End::ShutDown => Ok(self.stats),
            End::LearnerLost(gone_for) => Err(anyhow::anyhow!(
                "the learner's host of run `{}` has been gone for {:.0} s",
                self.opts.run_id,
                gone_for.as_secs_f64()
            )),
        }
    }
}

/// Holds the ids of a learner's `Members` frame that no actor of this host has, and lets go
/// of the others.
fn update_holds(
    run: &RunId,
    frame: &wire::Frame<'_>,
    local: &BTreeSet<ActorId>,
    holds: &mut BTreeMap<ActorId, ActorIdHold>,
) -> anyhow::Result<()> {
    let live: BTreeSet<ActorId> = frame.members()?.into_iter().map(|(id, _)| ActorId(id)).collect();
    holds.retain(|id, _| live.contains(id) && !local.contains(id));
    for id in live {
        if local.contains(&id) || holds.contains_key(&id) {
            continue;
        }
        match ActorIdHold::new(run, id) {
            Ok(h) => {
                holds.insert(id, h);
            }
            Err(e) => tracing::warn!(actor = id.0, error = %e, "cannot hold an actor id"),
        }
    }
    Ok(())
}
