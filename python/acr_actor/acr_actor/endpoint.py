"""The actor's side of the run's iceoryx2 services, as ``protocol/src/actor.rs`` does it.

- The learner creates every service; the actor opens them, waiting (20 ms polls) up to the
  connect timeout. Its node is named ``actor-<id>``; an id a live actor already has is refused.
- Chunks and reports are published with ``RetryUntilDelivered`` (backpressure: a full learner
  buffer blocks the send until the learner has consumed). A send that reached nobody (the
  learner has not connected to this publisher yet) is repeated after 1 ms, doubling to 10 ms,
  so nothing is dropped.
- The learner is woken once per round (one event after the round's messages, at most one per
  20 ms), and at once when the messages published since the last event reach its buffer
  size; a wait or a close announces what is left.
- The learner's node is checked every 100 ms while waiting and every 500 ms while stepping;
  once it has been missing for the grace period the actor fails with :class:`LearnerGone`.
  iceoryx2's Python binding has no backpressure handler, so a send blocked on a learner that
  died is ended by a watchdog: ``faulthandler``'s timer (a C thread that needs no interpreter
  lock), armed while the actor steps and disarmed while it waits, dumps the stack and exits
  the process with status 1 once a round has made no progress for the grace period + 5 s.
- Weights snapshots are copied out of shared memory (one copy per snapshot, ~0.1 ms for 100k
  floats) so the sample goes back at once; chunks are written in place into the loan.
"""

from __future__ import annotations

import ctypes
import faulthandler
import json
import logging
import os
import sys
import time

import numpy as np
import iceoryx2 as iox2

from acr_actor import wire

log = logging.getLogger("acr_actor")

SVC = iox2.ServiceType.Ipc
F32 = iox2.Slice[ctypes.c_float]
U8 = iox2.Slice[ctypes.c_uint8]


# The longest a round's messages wait before the learner is told of them (see `end_round`).
NOTIFY_EVERY_S = 0.02


class LearnerGone(Exception):
    """The learner's node has been missing for the grace period."""


class ActorIdTaken(Exception):
    """A live actor of the run already has this id."""


def remove_run_mgmt_segment(cfg, run_id: str) -> None:
    """Removes the run's global management segment once no node of the run is left, as the Rust
    endpoints do (``wake::RunDomainGuard``): iceoryx2 keeps that one small file
    (``<prefix><hash>_node.<version>.global_mgmt`` in /dev/shm) per file prefix for ever, and the
    Python binding has no call for it, so it goes by its name."""
    try:
        if list(iox2.Node.list(SVC, cfg)):
            return
    except Exception:  # a listing that fails proves nothing: keep the file
        return
    prefix = wire.file_prefix(run_id)
    try:
        names = os.listdir("/dev/shm")
    except OSError:
        return
    for name in names:
        if name.startswith(prefix) and "_node." in name and name.endswith("global_mgmt"):
            try:
                os.unlink(os.path.join("/dev/shm", name))
            except OSError:
                pass


def iceoryx_config(run_id: str):
    """The run's iceoryx2 configuration: this user's root folder, the run's file prefix, and
    dead-node clean-up left to the learner (``names::iceoryx_config`` for the actor side)."""
    cfg = iox2.config.default()
    cfg.global_cfg.root_path = iox2.Path.new(wire.ensure_ipc_root())
    cfg.global_cfg.prefix = iox2.FileName.new(wire.file_prefix(run_id))
    cfg.global_cfg.node.cleanup_dead_nodes_on_creation = False
    cfg.global_cfg.service.cleanup_dead_nodes_on_open = False
    return cfg


def scan_nodes(cfg):
    """(names of alive nodes, [(name or None, dead view)]) of the run."""
    alive, dead = [], []
    for state in iox2.Node.list(SVC, cfg):
        view = state._0
        details = view.details
        name = details.name.as_str() if details is not None else None
        if isinstance(state, iox2.NodeState.Alive):
            if name is not None:
                alive.append(name)
        elif isinstance(state, iox2.NodeState.Dead):
            dead.append((name, view))
    return alive, dead


def _creation_key(value: int) -> tuple:
    """The order of creation of a node from its id's value: iceoryx2's ``UniqueSystemId`` is
    ``{seconds, nanoseconds, pid, counter}`` (four ``u32``, ``repr(C)``, little-endian) as a
    ``u128``; the counter goes up with every node of the run's prefix."""
    return (value & 0xFFFFFFFF, (value >> 32) & 0xFFFFFFFF, value >> 96)


def older_node_alive(cfg, name: str, mine) -> bool:
    """True if a live node named ``name`` was made before the node id ``mine`` (``names::``'s
    ``older_node_alive``): how the younger of two actors that took one id in the same instant
    finds out that it must yield."""
    key = _creation_key(int(mine.value))
    for state in iox2.Node.list(SVC, cfg):
        if not isinstance(state, iox2.NodeState.Alive):
            continue
        view = state._0
        details = view.details
        if details is None or details.name.as_str() != name:
            continue
        other = int(view.id.value)
        if other != int(mine.value) and _creation_key(other) < key:
            return True
    return False


def free_actor_id(run_id: str) -> int:
    """The lowest actor id no live actor of the run has."""
    alive, _ = scan_nodes(iceoryx_config(run_id))
    taken = {wire.parse_actor_node_name(n) for n in alive}
    i = 0
    while i in taken:
        i += 1
    return i


def _node(cfg, name: str):
    return (
        iox2.NodeBuilder.new()
        .name(iox2.NodeName.new(name))
        .config(cfg)
        .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
        .create(SVC)
    )


def _floats_of(sample) -> np.ndarray:
    """A copy of a received ``[f32]`` payload. The element count is the sample header's: the
    binding's ``payload()`` slice of iceoryx2 0.10 counts bytes, not floats, for a ``c_float``
    slice."""
    n = int(sample.header.number_of_elements)
    if n == 0:
        return np.zeros(0, dtype=np.float32)
    return np.array(np.ctypeslib.as_array((ctypes.c_float * n).from_address(sample.payload_ptr)), dtype=np.float32, copy=True)


def _does_not_exist(e: Exception) -> bool:
    return isinstance(e, (iox2.EventOpenError, iox2.PublishSubscribeOpenError)) and e.args[:1] == ("DoesNotExist",)


def _open_with_retry(what: str, run_id: str, deadline: float, open_fn):
    """Opens a service, polling every 20 ms while it does not exist yet, until ``deadline``."""
    while True:
        try:
            return open_fn()
        except (iox2.EventOpenError, iox2.PublishSubscribeOpenError) as e:
            if not _does_not_exist(e):
                raise RuntimeError(
                    f"cannot open {what}: {e!r} (a learner of another build, or a message type whose layout differs)"
                ) from e
            last = e
        if time.monotonic() >= deadline:
            raise TimeoutError(
                f"no learner of run `{run_id}` created {what} in time ({last!r}): start the learner first (its run.name is the run id)"
            )
        time.sleep(0.02)


def read_run_description(run_id: str, timeout_s: float) -> dict:
    """Waits up to ``timeout_s`` for the run's learner and reads its description (JSON, history
    1) from a node of its own that is gone when this returns."""
    cfg = iceoryx_config(run_id)
    names = wire.service_names(run_id)
    deadline = time.monotonic() + timeout_s
    node = _node(cfg, f"describe-{os.getpid()}")
    service = sub = None
    try:
        service_name = iox2.ServiceName.new(names["describe"])
        while service is None:
            try:
                service = node.service_builder(service_name).publish_subscribe(U8).open()
            except iox2.PublishSubscribeOpenError as e:
                if not _does_not_exist(e):
                    raise RuntimeError(f"cannot open {names['describe']}: {e!r}") from e
                if time.monotonic() >= deadline:
                    raise TimeoutError(
                        f"no learner of run `{run_id}` answered within {timeout_s:g} s ({e!r}): start it first (its run.name is the run id)"
                    ) from None
                time.sleep(0.02)
        sub = service.subscriber_builder().create()
        while True:
            sample = sub.receive()
            if sample is not None:
                payload = sample.payload()
                text = bytes(payload.as_memory_view())
                sample.delete()
                break
            if time.monotonic() >= deadline:
                raise TimeoutError(f"the learner of run `{run_id}` published no run description within {timeout_s:g} s")
            time.sleep(0.02)
    finally:
        # The node goes whatever happened, so that a timed-out or refused actor leaves no
        # iceoryx2 file (`…_node…global_mgmt`) behind in /dev/shm.
        if sub is not None:
            sub.delete()
        del service
        node_del = getattr(node, "delete", None)
        if node_del is not None:
            node_del()
        del node
        remove_run_mgmt_segment(cfg, run_id)
    d = json.loads(text)
    if d.get("protocol_version") != wire.PROTOCOL_VERSION:
        raise ValueError(
            f"the learner speaks protocol version {d.get('protocol_version')}, this actor {wire.PROTOCOL_VERSION}: use the acr_actor of the learner's checkout"
        )
    return d


class Endpoint:
    """The actor's ports on one run."""

    def __init__(self, run_id: str, actor_id: int, dims: wire.Dims, layout_id: int, weights_len: int,
                 connect_timeout_s: float = 10.0, learner_grace_s: float = 5.0):
        self.run_id = wire.check_run_id(run_id)
        self.tag = wire.run_tag(run_id)
        self.actor_id = int(actor_id)
        self.dims = dims
        self.layout_id = int(layout_id)
        self.weights_len = int(weights_len)
        self.learner_grace_s = float(learner_grace_s)
        self.cfg = iceoryx_config(run_id)
        names = wire.service_names(run_id)
        self.names = names
        node_name = wire.actor_node_name(self.actor_id)
        alive, _ = scan_nodes(self.cfg)
        if node_name in alive:
            raise ActorIdTaken(f"actor id {self.actor_id} is taken by a live actor of run {run_id}: pick another --actor-id, or give none")
        self.node = _node(self.cfg, node_name)
        taken = ActorIdTaken(f"actor id {self.actor_id} is taken by a live actor of run {run_id}: pick another --actor-id, or give none")
        # Two actors that ask for one id in the same instant both pass the check above: once
        # both nodes exist, the younger yields (checked now and again once the ports are open).
        if older_node_alive(self.cfg, node_name, self.node.id):
            raise taken
        deadline = time.monotonic() + connect_timeout_s
        sn = iox2.ServiceName.new
        node = self.node
        # The learner creates the event services last: once they exist, all do.
        self._to_learner = _open_with_retry(names["to_learner"], run_id, deadline,
                                            lambda: node.service_builder(sn(names["to_learner"])).event().open())
        self._to_actors = _open_with_retry(names["to_actors"], run_id, deadline,
                                           lambda: node.service_builder(sn(names["to_actors"])).event().open())
        self._chunks = _open_with_retry(
            names["chunks"], run_id, deadline,
            lambda: node.service_builder(sn(names["chunks"])).publish_subscribe(F32).user_header(wire.ChunkHeader).open())
        self._reports = _open_with_retry(
            names["reports"], run_id, deadline,
            lambda: node.service_builder(sn(names["reports"])).publish_subscribe(wire.EpisodeReportMessage).open())
        self._weights = _open_with_retry(
            names["weights"], run_id, deadline,
            lambda: node.service_builder(sn(names["weights"])).publish_subscribe(F32).user_header(wire.WeightsHeader).open())
        self._control = _open_with_retry(
            names["control"], run_id, deadline,
            lambda: node.service_builder(sn(names["control"])).publish_subscribe(wire.ControlMessage).open())
        self.chunk_pub = (
            self._chunks.publisher_builder()
            .initial_max_slice_len(dims.payload_len())
            .allocation_strategy(iox2.AllocationStrategy.Static)
            .backpressure_strategy(iox2.BackpressureStrategy.RetryUntilDelivered)
            .create()
        )
        self.report_pub = (
            self._reports.publisher_builder().backpressure_strategy(iox2.BackpressureStrategy.RetryUntilDelivered).create()
        )
        self.weights_sub = self._weights.subscriber_builder().create()
        self.control_sub = self._control.subscriber_builder().create()
        self.listener = self._to_actors.listener_builder().create()
        self.notifier = self._to_learner.notifier_builder().create()
        if older_node_alive(self.cfg, node_name, self.node.id):
            raise taken
        self.chunk_buffer = max(1, self._chunks.static_config.subscriber_max_buffer_size)
        self.report_buffer = max(1, self._reports.static_config.subscriber_max_buffer_size)
        self.payload_len = dims.payload_len()
        self.next_seq = 0
        self.unannounced_chunks = 0
        self.unannounced_reports = 0
        self.held_weights = None
        self.last_control_seq = None
        self.learner_missing_since = None
        self.last_liveness = time.monotonic()
        self.rejections = {}
        self.stats = {"chunks_sent": 0, "reports_sent": 0, "weights_received": 0, "controls_received": 0, "resends": 0}
        self._watchdog_armed = False
        self._watchdog_at = 0.0
        self._last_notify = 0.0
        self._header = wire.ChunkHeader(protocol_version=wire.PROTOCOL_VERSION, run_tag=self.tag, actor_id=self.actor_id,
                                        dims=dims)
        log.info("actor endpoint connected: run %s, actor %d", run_id, self.actor_id)

    # -- sending ---------------------------------------------------------------------------

    def send_chunk(self, payload: np.ndarray, *, env_idx: int, episode_id: int, chunk_idx: int,
                   policy_version: int, k_executed: int, flags: int, payload_address: int | None = None) -> None:
        """Publishes one chunk (``payload``: the dims' float32 layout, contiguous) without waking
        the learner; :meth:`end_round` wakes it. Blocks under backpressure. ``payload_address``:
        ``payload.ctypes.data``, for a caller that sends from one buffer (looking it up costs
        ~3 µs per chunk)."""
        if payload.size != self.payload_len or payload.dtype != np.float32 or not payload.flags.c_contiguous:
            raise ValueError(f"a chunk payload is {self.payload_len} contiguous float32 values, found {payload.dtype} {payload.shape}")
        h = self._header  # one header object, refilled per chunk
        h.flags = flags
        h.seq = self.next_seq
        h.episode_id = episode_id
        h.policy_version = policy_version
        h.env_idx = env_idx
        h.chunk_idx = chunk_idx
        h.k_executed = k_executed
        self.send_raw_chunk(h, payload, announce=False, payload_address=payload_address)

    def send_raw_chunk(self, header: wire.ChunkHeader, payload: np.ndarray, announce: bool = True,
                       payload_address: int | None = None) -> None:
        """Sends ``header`` and ``payload`` as given, no checks (also what tests use to act as a
        buggy sender)."""
        pause = 0.001
        n, nbytes = int(payload.size), payload.nbytes
        address = payload.ctypes.data if payload_address is None else payload_address
        while True:
            sample = self.chunk_pub.loan_slice_uninit(n)
            ctypes.memmove(sample.user_header_ptr, ctypes.addressof(header), ctypes.sizeof(header))
            if n:
                ctypes.memmove(sample.payload_ptr, address, nbytes)
            receivers = sample.assume_init().send()
            if receivers > 0:
                break
            self.stats["resends"] += 1
            pause = self._pause_before_resend(pause)
        self.next_seq += 1
        self.stats["chunks_sent"] += 1
        self.unannounced_chunks += 1
        if announce or self.unannounced_chunks >= self.chunk_buffer:
            self.wake_learner()

    def send_report(self, *, env_idx: int, episode_id: int, policy_version: int, episode_return: float,
                    length: int, evaluation: bool) -> None:
        """Publishes an episode report without waking the learner (see :meth:`end_round`)."""
        if not np.isfinite(episode_return) or length < 1:
            raise ValueError(f"an episode report needs a finite return and a length ≥ 1, found {episode_return}, {length}")
        msg = wire.EpisodeReportMessage(
            protocol_version=wire.PROTOCOL_VERSION, actor_id=self.actor_id, run_tag=self.tag, episode_id=episode_id,
            policy_version=policy_version, episode_return=float(episode_return), length=length, env_idx=env_idx,
            evaluation=1 if evaluation else 0,
        )
        pause = 0.001
        while True:
            sample = self.report_pub.loan_uninit()
            ctypes.memmove(sample.payload_ptr, ctypes.byref(msg), ctypes.sizeof(msg))
            if sample.assume_init().send() > 0:
                break
            self.stats["resends"] += 1
            pause = self._pause_before_resend(pause)
        self.stats["reports_sent"] += 1
        self.unannounced_reports += 1
        if self.unannounced_reports >= self.report_buffer:
            self.wake_learner()

    def wake_learner(self) -> None:
        """One event for every message published since the last one."""
        self._last_notify = time.monotonic()
        if self.unannounced_chunks > 0:
            self.notifier.notify_with_custom_event_id(iox2.EventId.new(wire.EVENT_CHUNK))
        elif self.unannounced_reports > 0:
            self.notifier.notify_with_custom_event_id(iox2.EventId.new(wire.EVENT_REPORT))
        self.unannounced_chunks = 0
        self.unannounced_reports = 0

    def begin_round(self) -> None:
        """Arms the watchdog for a round of sends (module docs). Re-armed at most once a second
        (arming starts a timer thread), so it costs nothing per round; :meth:`wait` disarms it,
        since a legitimate wait (a pause, stage 1's pre-training) may last longer."""
        now = time.monotonic()
        if self._watchdog_armed and now - self._watchdog_at < 1.0:
            return
        faulthandler.dump_traceback_later(self.learner_grace_s + 5.0, repeat=False, file=sys.stderr, exit=True)
        self._watchdog_armed = True
        self._watchdog_at = now

    def _disarm(self) -> None:
        if self._watchdog_armed:
            faulthandler.cancel_dump_traceback_later()
            self._watchdog_armed = False

    def end_round(self) -> None:
        """Wakes the learner for the round's messages, at most once per :data:`NOTIFY_EVERY_S`
        (a notification is a system call that also wakes the learner's thread: 50-80 µs of this
        process's time, measured, against ~300 µs for a round of four Pusher steps): a round that
        ends sooner leaves them to a later round, or to :meth:`wait` and :meth:`close`, which
        announce what is left. The learner also finds them on its own liveness tick."""
        now = time.monotonic()
        if now - self._last_notify >= NOTIFY_EVERY_S:
            self.wake_learner()

    def _pause_before_resend(self, pause: float) -> float:
        self.notifier.notify_with_custom_event_id(iox2.EventId.new(wire.EVENT_CHUNK))
        time.sleep(pause)
        self.check_learner()
        return min(pause * 2, 0.010)

    # -- receiving ---------------------------------------------------------------------------

    def _reject(self, kind: str, e: wire.Rejected) -> None:
        key = (kind, e.reason)
        self.rejections[key] = self.rejections.get(key, 0) + 1
        log.warning("rejected a %s message (%s): %s", kind, e.reason, e.detail)

    def try_recv_control(self):
        """The newest valid control state not seen before, or None."""
        newest = None
        while True:
            sample = self.control_sub.receive()
            if sample is None:
                break
            msg = wire.ControlMessage.from_buffer_copy(sample.payload().contents)
            sample.delete()
            try:
                c = wire.check_control(msg, self.tag)
            except wire.Rejected as e:
                self._reject("control", e)
                continue
            if self.last_control_seq is None or c["seq"] > self.last_control_seq:
                self.last_control_seq = c["seq"]
                self.stats["controls_received"] += 1
                newest = c
        return newest

    def try_recv_weights(self):
        """(header, values copied out) of the newest valid snapshot newer than the last one, or
        None."""
        newest = None
        while self.weights_sub.has_samples():
            sample = self.weights_sub.receive()
            if sample is None:
                break
            newest = None
            header = wire.WeightsHeader.from_buffer_copy(sample.user_header().contents)
            values = _floats_of(sample)
            sample.delete()
            try:
                wire.check_weights(header, values, self.layout_id, self.weights_len, self.dims.latent_dim, self.tag,
                                   self.held_weights)
            except wire.Rejected as e:
                self._reject("weights", e)
                continue
            newest = (header, values)
        if newest is not None:
            self.held_weights = int(newest[0].weights_version)
            self.stats["weights_received"] += 1
        return newest

    def wait(self, timeout_s: float) -> bool:
        """Blocks until the learner announces weights or control, or ``timeout_s`` passes;
        checks the learner every 100 ms. True when something may be waiting."""
        self._disarm()
        self.wake_learner()
        end = time.monotonic() + timeout_s
        while True:
            now = time.monotonic()
            if now - self.last_liveness >= 0.1:
                self.check_learner()
                if self.weights_sub.has_samples() or self.control_sub.has_samples():
                    return True
            if now >= end:
                return False
            slice_s = max(1e-6, min(end - now, 0.1 - (now - self.last_liveness)))
            try:
                events = self.listener.timed_wait(iox2.Duration.from_secs_f64(slice_s))
            except iox2.ListenerWaitError as e:
                # A signal (SIGTERM, SIGCHLD, ...) interrupted the wait: a spurious wake-up; the
                # caller's loop looks at its stop flag next.
                if "Interrupt" not in repr(e):
                    raise
                return False
            notified = False
            for ev in events:
                if ev.id.as_value == wire.EVENT_NOTIFIER_DEAD:
                    self.check_learner()
                else:
                    notified = True
            if notified:
                return True

    def check_learner(self) -> None:
        """Cleans up a dead learner node; raises :class:`LearnerGone` once the learner has been
        missing for the grace period."""
        now = time.monotonic()
        self.last_liveness = now
        alive, dead = scan_nodes(self.cfg)
        for name, view in dead:
            if name == wire.LEARNER_NODE_NAME:
                try:
                    view.try_remove_stale_resources()
                    log.warning("the learner's node is dead; its resources were cleaned up")
                except Exception as e:  # noqa: BLE001 - best effort
                    log.warning("the learner's node is dead; clean-up failed: %r", e)
        if wire.LEARNER_NODE_NAME in alive:
            if self.learner_missing_since is not None:
                log.info("the learner's node is back")
            self.learner_missing_since = None
            return
        if self.learner_missing_since is None:
            log.warning("the learner's node is missing; waiting %.0f s for it", self.learner_grace_s)
            self.learner_missing_since = now
        waited = now - self.learner_missing_since
        if waited >= self.learner_grace_s:
            raise LearnerGone(f"the learner of run {self.run_id} has been gone for {waited:.1f} s")

    def close(self) -> None:
        """Wakes the learner for what is left and lets go of every port and the node."""
        try:
            self.wake_learner()
        except Exception:  # noqa: BLE001 - the learner may be gone
            pass
        self._disarm()
        for port in ("chunk_pub", "report_pub", "weights_sub", "control_sub", "listener", "notifier"):
            p = getattr(self, port, None)
            if p is not None:
                p.delete()
                setattr(self, port, None)
        for svc in ("_chunks", "_reports", "_weights", "_control", "_to_learner", "_to_actors"):
            setattr(self, svc, None)
        self.node = None
