//! The bridge on the learner's host.
//!
//! ```text
//!  learner ──weights, control──▶ RunObserver ──Kind::Weights/Control──▶ down ──▶ actor hosts
//!  learner ◀──chunks, reports── proxy `actor-<id>` ◀──Kind::Chunk/Report── up/<host> ◀──
//! ```
//!
//! Every remote actor gets a **proxy**: an [`ActorEndpoint`] with the remote actor's id, so
//! the learner sees it as one of its own (membership, per-actor sequence check, backpressure)
//! and nothing in the learner knows about hosts. Chunks go through with the headers their
//! actors wrote.
//!
//! # Deviations and decisions
//! - One thread owns every iceoryx2 port (they are `!Send`); Zenoh's callbacks only push the
//!   received bytes into a channel, so Zenoh's receive task never blocks on a slow learner.
//!   Flow control is the actor host's window of unacknowledged frames instead: this side
//!   acknowledges a frame once it is in the learner's queue, so a learner that falls behind
//!   holds the remote actors back exactly as it holds back local ones.
//! - When an actor host appears (its liveliness token), it is sent the run's state: the run
//!   description, the newest control and the newest weights snapshot; from then on every new
//!   one. Newer-than checks on the actor host make the repeats harmless.
//! - A host whose token disappears (bridge killed, link lost beyond the lease) loses its
//!   proxies at once: the learner sees its actors leave. When it comes back its actors come
//!   back as new joins.
//! - The run's live actor ids (local actors and proxies, all `actor-<id>` nodes here) go down
//!   every second, so that each actor host keeps hand-started actors off ids in use elsewhere.

use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::Context;
use protocol::describe::{RunDescription, read_run_description};
use protocol::observer::RunObserver;
use protocol::{ActorConfig, ActorEndpoint, ActorId, ControlMessage, Dims, ProtocolError, RunId, WeightsHeader, WeightsSpec};
use serde::Serialize;
use zenoh::Wait;
use zenoh::qos::CongestionControl;
use zenoh::sample::SampleKind;

use crate::net::{Keys, NetOptions, incarnation};
use crate::wire::{self, Kind, MemberState, Reader, SeqCheck, Seen, Writer};

#[derive(Debug, Clone)]
pub struct LearnerHostOptions {
    pub run_id: RunId,
    pub net: NetOptions,
    /// How long to wait for the learner at start, and how long it may be missing later.
    pub learner_timeout: Duration,
    /// Where to keep the counters (JSON, rewritten every second), if anywhere.
    pub stats_file: Option<PathBuf>,
}

/// What the learner-host bridge counted. Printed as one JSON line when it ends.
#[derive(Debug, Clone, Default, Serialize)]
pub struct LearnerHostStats {
    pub side: &'static str,
    pub run_id: String,
    pub chunks_forwarded: u64,
    pub reports_forwarded: u64,
    pub weights_sent: u64,
    pub controls_sent: u64,
    pub bytes_received: u64,
    pub bytes_sent: u64,
    /// Frames received after a gap and dropped: they come again, in order (go-back-N).
    pub frames_early: u64,
    /// Frames received twice (sent again) and dropped.
    pub frames_duplicate: u64,
    /// Frames refused as malformed or from another run.
    pub frames_rejected: u64,
    /// Actor-host appearances (a host that comes back counts again), and disappearances.
    pub hosts_joined: u64,
    pub hosts_lost: u64,
    pub remote_actors_joined: u64,
    pub remote_actors_left: u64,
    /// Remote actors whose process died (seen dead by their host's bridge).
    pub remote_actors_died: u64,
    /// Remote actors dropped because their host disappeared.
    pub remote_actors_lost_with_host: u64,
    /// Chunks such an actor sent while its host's bridge was dead (in flight when it died),
    /// seen from its sequence when it came back.
    pub chunks_lost_with_host: u64,
    /// Remote actors refused because their id was live here already.
    pub remote_ids_refused: u64,
    /// Mutual TLS: connections refused in the handshake (a host whose certificate is not
    /// signed by the run's CA, or that has none; each logged as a warning, "refused a TLS
    /// connection from …" over `tls/…`, "refused a QUIC connection: …" over `quic/…`). Zenoh
    /// retries such a host's connection, so one host counts many.
    pub tls_handshakes_refused: u64,
    /// The newest policy version seen in each remote actor's chunks (did new weights reach it).
    pub remote_policy_versions: BTreeMap<u32, u64>,
    pub hosts: Vec<String>,
}

enum Inbound {
    Up { host: String, bytes: Vec<u8> },
    HostAlive(String),
    HostGone(String),
}

struct Proxy {
    host: String,
    endpoint: ActorEndpoint,
    unannounced: bool,
    /// The seq of the last chunk handed on.
    last_seq: Option<u64>,
}

struct Host {
    incarnation: Option<u32>,
    /// Newest seq handed on, and newest acknowledged.
    delivered: Option<u64>,
    acked: Option<u64>,
}

/// Runs until the learner ends (its node gone after a shutdown, or missing for
/// `learner_timeout`) or `stop` is raised.
pub fn run(opts: &LearnerHostOptions, stop: &AtomicBool) -> anyhow::Result<LearnerHostStats> {
    protocol::names::namespace()?;
    let run = opts.run_id.clone();
    let run_tag = run.tag();
    let description = read_run_description(&run, opts.learner_timeout)
        .map_err(|e| anyhow::anyhow!("{e}"))
        .context("reading the learner's run description")?;
    let describe_bytes = description.to_bytes();
    let layout = description.layout();
    let spec = WeightsSpec { layout_id: protocol::LayoutId(layout.layout_id()), len: layout.len() };
    let dims = dims_of(&description)?;
    let mut observer = RunObserver::open(run.clone(), spec, dims.latent_dim).context("opening the learner's services")?;

    let session = opts.net.open()?;
    let keys = Keys::new(&run);
    let (tx, rx) = mpsc::channel::<Inbound>();
    let up_keys = keys.clone();
    let up_tx = tx.clone();
    let _up = session
        .declare_subscriber(keys.up_all())
        .callback(move |sample| {
            let key = sample.key_expr().as_str().to_string();
            let Some(host) = up_keys.host_of(&key) else { return };
            let bytes = sample.payload().to_bytes().into_owned();
            let _ = up_tx.send(Inbound::Up { host: host.to_string(), bytes });
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("zenoh subscribe {}: {e}", keys.up_all()))?;
    let alive_keys = keys.clone();
    let _hosts = session
        .liveliness()
        .declare_subscriber(keys.alive_hosts())
        .history(true)
        .callback(move |sample| {
            let key = sample.key_expr().as_str().to_string();
            let Some(host) = alive_keys.host_of(&key) else { return };
            let event = match sample.kind() {
                SampleKind::Put => Inbound::HostAlive(host.to_string()),
                SampleKind::Delete => Inbound::HostGone(host.to_string()),
            };
            let _ = tx.send(event);
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("zenoh liveliness subscribe: {e}"))?;
    let down_pub = session
        .declare_publisher(keys.down())
        .congestion_control(CongestionControl::Block)
        .wait()
        .map_err(|e| anyhow::anyhow!("zenoh publisher {}: {e}", keys.down()))?;
    let _token = session
        .liveliness()
        .declare_token(keys.alive_learner())
        .wait()
        .map_err(|e| anyhow::anyhow!("zenoh liveliness token: {e}"))?;
    tracing::info!(run_id = %run, listen = ?opts.net.listen, connect = ?opts.net.connect, "learner-host bridge up");

    let mut stats = LearnerHostStats { side: "learner-host", run_id: run.to_string(), ..Default::default() };
    let mut down = Writer::new(run_tag, wire::host_id("learner"), incarnation());
    let mut acks = Writer::new(run_tag, wire::host_id("learner"), incarnation());
    let mut last_control: Option<ControlMessage> = None;
    let mut last_weights: Option<(WeightsHeader, Vec<f32>)> = None;
    let mut proxies =
        Proxies { run: run.clone(), dims, spec, map: BTreeMap::new(), refused: BTreeSet::new(), lost_with_host: BTreeMap::new() };
    let mut hosts: BTreeMap<String, Host> = BTreeMap::new();
    let mut seqs = SeqCheck::default();
    let mut floats = Vec::new();
    let mut last_scan = Instant::now() - Duration::from_secs(10);
    let mut learner_missing_since: Option<Instant> = None;
    let mut members: BTreeSet<ActorId> = BTreeSet::new();
    let mut last_stats_write = Instant::now();

    let put = |w: &mut Writer, stats: &mut LearnerHostStats| -> anyhow::Result<()> {
        if w.is_empty() {
            return Ok(());
        }
        let bytes = w.take();
        stats.bytes_sent += bytes.len() as u64;
        down_pub.put(bytes).wait().map_err(|e| anyhow::anyhow!("zenoh put (down): {e}"))
    };

    let result = loop {
        if stop.load(Ordering::SeqCst) {
            break Ok(());
        }
        // Learner → actor hosts (polled: the thread sleeps on the actor hosts' channel below).
        if let Some(control) = observer.try_recv_control()? {
            down.control(&control);
            last_control = Some(control);
            stats.controls_sent += 1;
        }
        if let Some(w) = observer.try_recv_weights()? {
            down.weights(w.header(), w.values());
            last_weights = Some((*w.header(), w.values().to_vec()));
            stats.weights_sent += 1;
        }
        put(&mut down, &mut stats)?;

        // Actor hosts → learner, at most a bounded round before looking at the learner again.
        let round = Instant::now();
        // The thread sleeps here, on the actor hosts; the learner's side is polled between
        // waits (at most 0.5 ms late).
        let mut next = rx.recv_timeout(Duration::from_micros(500)).ok();
        while let Some(inbound) = next.take() {
            match inbound {
                Inbound::HostAlive(host) => {
                    tracing::info!(host, "actor host joined");
                    stats.hosts_joined += 1;
                    hosts.insert(host, Host { incarnation: None, delivered: None, acked: None });
                    // The run's state, for the newcomer (the others drop what they hold).
                    down.describe(&describe_bytes);
                    if let Some(c) = &last_control {
                        down.control(c);
                    }
                    if let Some((h, v)) = &last_weights {
                        down.weights(h, v);
                    }
                    let ids: Vec<(u32, MemberState)> = members.iter().map(|id| (id.0, MemberState::Joined)).collect();
                    down.members(&ids);
                    put(&mut down, &mut stats)?;
                }
                Inbound::HostGone(host) => {
                    tracing::warn!(host, "actor host gone; its actors leave the run");
                    stats.hosts_lost += 1;
                    hosts.remove(&host);
                    let gone: Vec<ActorId> = proxies.map.iter().filter(|(_, p)| p.host == host).map(|(id, _)| *id).collect();
                    for id in gone {
                        if let Some(p) = proxies.map.remove(&id)
                            && let Some(seq) = p.last_seq
                        {
                            proxies.lost_with_host.insert((host.clone(), id.0), seq);
                        }
                        stats.remote_actors_lost_with_host += 1;
                    }
                }
                Inbound::Up { host, bytes } => {
                    stats.bytes_received += bytes.len() as u64;
                    let sender = wire::host_id(&host);
                    for frame in Reader::new(run_tag, &bytes) {
                        let frame = match frame {
                            Ok(f) if f.header.sender == sender => f,
                            Ok(f) => {
                                stats.frames_rejected += 1;
                                tracing::warn!(host, sender = f.header.sender, "frame with another host's sender id; refused");
                                continue;
                            }
                            Err(e) => {
                                stats.frames_rejected += 1;
                                tracing::warn!(host, error = %e, "malformed frame; the rest of its message is dropped");
                                break;
                            }
                        };
                        let state = hosts.entry(host.clone()).or_insert(Host { incarnation: None, delivered: None, acked: None });
                        if state.incarnation != Some(frame.header.incarnation) {
                            // A (re)started bridge on that host: a sequence of its own.
                            seqs.keep_only(sender, frame.header.incarnation);
                            state.incarnation = Some(frame.header.incarnation);
                            state.delivered = None;
                            state.acked = None;
                        }
                        match seqs.see(sender, frame.header.incarnation, frame.header.seq) {
                            Seen::Next => {}
                            Seen::Duplicate => {
                                stats.frames_duplicate += 1;
                                continue;
                            }
                            Seen::Early => {
                                if stats.frames_early == 0 {
                                    tracing::warn!(host, seq = frame.header.seq, "frames after a gap; waiting for the actor host to send the missing ones again");
                                }
                                stats.frames_early += 1;
                                continue;
                            }
                        }
                        state.delivered = Some(frame.header.seq);
                        handle_up(&host, &frame, &mut proxies, &mut floats, &mut stats)?;
                    }
                }
            }
            // A bounded round, then the learner's side again.
            if round.elapsed() < Duration::from_millis(20) {
                next = rx.try_recv().ok();
            }
        }
        for proxy in proxies.map.values_mut() {
            if std::mem::take(&mut proxy.unannounced) {
                proxy.endpoint.wake_learner()?;
            }
        }
        for (host, state) in hosts.iter_mut() {
            if let (Some(inc), Some(d)) = (state.incarnation, state.delivered)
                && state.acked != Some(d)
            {
                acks.ack(inc, d);
                let bytes = acks.take();
                stats.bytes_sent += bytes.len() as u64;
                session
                    .put(keys.ack(host), bytes)
                    .congestion_control(CongestionControl::Block)
                    .wait()
                    .map_err(|e| anyhow::anyhow!("zenoh put (ack): {e}"))?;
                state.acked = Some(d);
            }
        }

        // Membership, the learner's liveness, the counters.
        if last_scan.elapsed() >= Duration::from_secs(1) {
            last_scan = Instant::now();
            let (actors, learner_alive) = observer.scan()?;
            let ids: Vec<(u32, MemberState)> = actors.iter().map(|id| (id.0, MemberState::Joined)).collect();
            down.members(&ids);
            put(&mut down, &mut stats)?;
            members = actors;
            if learner_alive {
                learner_missing_since = None;
            } else {
                let since = *learner_missing_since.get_or_insert_with(Instant::now);
                let shut_down = last_control.is_some_and(|c| c.shutdown == 1);
                if shut_down {
                    tracing::info!("the learner shut the run down and is gone; the bridge ends");
                    break Ok(());
                }
                if since.elapsed() >= opts.learner_timeout {
                    break Err(anyhow::anyhow!(
                        "the learner of run `{run}` has been gone for {:.0} s",
                        since.elapsed().as_secs_f64()
                    ));
                }
            }
        }
        if last_stats_write.elapsed() >= Duration::from_secs(1) {
            last_stats_write = Instant::now();
            stats.hosts = hosts.keys().cloned().collect();
            stats.tls_handshakes_refused = crate::net::tls_handshakes_refused();
            crate::write_stats(opts.stats_file.as_deref(), &stats);
        }
    };
    stats.hosts = hosts.keys().cloned().collect();
    stats.tls_handshakes_refused = crate::net::tls_handshakes_refused();
    crate::write_stats(opts.stats_file.as_deref(), &stats);
    drop(proxies);
    let _ = session.close().wait();
    result.map(|()| stats)
}

pub(crate) fn dims_of(d: &RunDescription) -> anyhow::Result<Dims> {
    Dims::new(d.obs_dim as u32, d.act_dim as u32, d.latent_dim as u32, d.k as u32)
        .map_err(|e| anyhow::anyhow!("the run description's dims: {e}"))
}

/// The proxies of the remote actors, by id.
struct Proxies {
    run: RunId,
    dims: Dims,
    spec: WeightsSpec,
    map: BTreeMap<ActorId, Proxy>,
    /// (host, id) pairs refused because the id was live elsewhere.
    refused: BTreeSet<(String, u32)>,
    /// The last chunk seq of actors whose host was lost: if one comes back, the chunks it sent
    /// in between (in flight when its host's bridge died) are counted as lost.
    lost_with_host: BTreeMap<(String, u32), u64>,
}

impl Proxies {
    /// The proxy of actor `id` of `host`, created on first use; `None` if the id is live
    /// elsewhere (refused, counted and logged once).
    fn get(&mut self, host: &str, id: u32, stats: &mut LearnerHostStats) -> anyhow::Result<Option<&mut Proxy>> {
        let actor = ActorId(id);
        if let Some(other) = self.map.get(&actor).map(|p| p.host.clone())
            && other != host
        {
            if self.refused.insert((host.to_string(), id)) {
                stats.remote_ids_refused += 1;
                tracing::error!(host, actor = id, other, "actor id already live on another host; its messages are dropped");
            }
            return Ok(None);
        }
        if !self.map.contains_key(&actor) {
            if self.refused.contains(&(host.to_string(), id)) {
                return Ok(None);
            }
            let mut config = ActorConfig::new(self.run.clone(), actor, self.dims, self.spec);
            config.connect_timeout = Duration::from_secs(5);
            match ActorEndpoint::connect(config) {
                Ok(endpoint) => {
                    stats.remote_actors_joined += 1;
                    tracing::info!(host, actor = id, "remote actor joined");
                    self.map.insert(actor, Proxy { host: host.to_string(), endpoint, unannounced: false, last_seq: None });
                }
                Err(ProtocolError::ActorIdTaken { .. }) => {
                    self.refused.insert((host.to_string(), id));
                    stats.remote_ids_refused += 1;
                    tracing::error!(host, actor = id, "actor id already live on the learner's host; this remote actor's messages are dropped");
                    return Ok(None);
                }
                Err(e) => return Err(e).context(format!("a proxy for remote actor {id} of host {host}")),
            }
        }
        Ok(self.map.get_mut(&actor))
    }
}

fn handle_up(
    host: &str,
    frame: &wire::Frame<'_>,
    proxies: &mut Proxies,
    floats: &mut Vec<f32>,
    stats: &mut LearnerHostStats,
) -> anyhow::Result<()> {
    let run_tag = proxies.run.tag();
    match frame.header.kind {
        Kind::Chunk => {
            let header = frame.chunk(floats);
            if let Some(last) = proxies.lost_with_host.remove(&(host.to_string(), header.actor_id))
                && header.seq > last + 1
            {
                // The same actor process, back after its host's bridge died: what it sent in
                // between never arrived (a restarted actor counts from 0 again).
                stats.chunks_lost_with_host += header.seq - last - 1;
                tracing::warn!(host, actor = header.actor_id, lost = header.seq - last - 1, "chunks lost with the actor host's bridge");
            }
            if let Some(proxy) = proxies.get(host, header.actor_id, stats)? {
                proxy.endpoint.send_raw_chunk_batched(header, floats)?;
                proxy.unannounced = true;
                proxy.last_seq = Some(header.seq);
                stats.chunks_forwarded += 1;
                let v = stats.remote_policy_versions.entry(header.actor_id).or_insert(0);
                *v = (*v).max(header.policy_version);
            }
        }
        Kind::Report => {
            let message = frame.report();
            match message.to_report(run_tag) {
                Ok(report) => {
                    if let Some(proxy) = proxies.get(host, message.actor_id, stats)? {
                        proxy.endpoint.send_report_batched(&report)?;
                        proxy.unannounced = true;
                        stats.reports_forwarded += 1;
                    }
                }
                Err(r) => {
                    stats.frames_rejected += 1;
                    tracing::warn!(host, reason = r.reason.name(), detail = r.detail, "episode report refused");
                }
            }
        }
        Kind::Members => {
            for (id, state) in frame.members()? {
                match state {
                    MemberState::Joined => {
                        proxies.get(host, id, stats)?;
                    }
                    MemberState::Left | MemberState::Died => {
                        proxies.refused.remove(&(host.to_string(), id));
                        if proxies.map.get(&ActorId(id)).is_some_and(|p| p.host == host) {
                            proxies.map.remove(&ActorId(id));
                            if state == MemberState::Died {
                                stats.remote_actors_died += 1;
                                tracing::warn!(host, actor = id, "remote actor died");
                            } else {
                                stats.remote_actors_left += 1;
                                tracing::info!(host, actor = id, "remote actor left");
                            }
                        }
                    }
                }
            }
        }
        kind => {
            stats.frames_rejected += 1;
            tracing::warn!(host, ?kind, "a frame an actor host does not send; refused");
        }
    }
    Ok(())
}
