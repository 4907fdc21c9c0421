"""The messages of the learner's protocol, as ctypes structures with the Rust types' names.

Every structure here has the same fields, order, sizes and alignment as its ``#[repr(C)]``
twin in ``protocol/src`` and the same iceoryx2 type name (``type_name()``), so that iceoryx2
connects a Python port to a Rust one only when both declare the same layout (a
``.v1`` that differs means a different layout, and the service refuses to open).
``protocol/CONTRACT.md`` is the language-neutral description; ``tests/tests/python_actor.rs``
holds the sizes to the Rust ones.
"""

from __future__ import annotations

import ctypes
import math
import os
import stat

import numpy as np

PROTOCOL_VERSION = 1

LEARNER_NODE_NAME = "learner"

# Event ids on the two event services (protocol/src/wake.rs).
EVENT_CHUNK = 1
EVENT_REPORT = 2
EVENT_WEIGHTS = 3
EVENT_CONTROL = 4
EVENT_NOTIFIER_DEAD = 5

# Chunk flags (protocol/src/chunk.rs).
FLAG_TERMINATED = 1
FLAG_TRUNCATED = 1 << 1
FLAG_RANDOM_PHASE = 1 << 2
FLAG_EVALUATION = 1 << 3

# Phases of the control message.
PHASE_RANDOM = 0
PHASE_POLICY = 1
PHASE_EVALUATE = 2
PHASE_NAMES = {PHASE_RANDOM: "random", PHASE_POLICY: "policy", PHASE_EVALUATE: "evaluate"}

MAX_OBS_DIM = 4096
MAX_ACT_DIM = 256
MAX_LATENT_DIM = 256
MAX_K = 64


def fnv1a64(data: bytes) -> int:
    """FNV-1a, 64 bits: the run tag and the snapshot layout id."""
    h = 0xCBF29CE484222325
    for byte in data:
        h ^= byte
        h = (h * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
    return h


def run_tag(run_id: str) -> int:
    """The 64-bit tag of a run id that every header carries (``RunId::tag``)."""
    return fnv1a64(run_id.encode())


def check_run_id(run_id: str) -> str:
    """A run id as the learner accepts it: 1 to 40 characters from a-z, 0-9, '-', '_'."""
    ok = 1 <= len(run_id) <= 40 and all(c in "abcdefghijklmnopqrstuvwxyz0123456789-_" for c in run_id)
    if not ok:
        raise ValueError(f"invalid run id {run_id!r}: expected 1 to 40 characters from a-z, 0-9, '-', '_'")
    return run_id


def file_prefix(run_id: str) -> str:
    """The prefix of every file iceoryx2 makes for this user's run (``names::file_prefix``):
    ``acr<uid>_<run_id>_``, the effective user id first."""
    return f"acr{os.geteuid()}_{run_id}_"


def ipc_root() -> str:
    """This user's iceoryx2 root folder (``names::ipc_root``)."""
    return f"/tmp/acr-iceoryx2-{os.geteuid()}/"


def ensure_ipc_root() -> str:
    """Makes :func:`ipc_root` (mode 0700) if it is missing and checks that it is this user's
    alone, as the Rust side does; returns it."""
    root = ipc_root()
    try:
        os.mkdir(root, 0o700)
    except FileExistsError:
        pass
    st = os.lstat(root)
    if not stat.S_ISDIR(st.st_mode) or st.st_uid != os.geteuid() or st.st_mode & 0o077:
        raise ValueError(
            f"iceoryx2 root folder: expected {root} a folder of user {os.geteuid()} with mode 0700 "
            f"(remove it; it is made again), found uid {st.st_uid} mode {st.st_mode & 0o7777:04o}"
        )
    return root


def service_names(run_id: str) -> dict:
    """The run's service names (``names::ServiceNames``)."""
    return {
        what: f"acr/{run_id}/{what}"
        for what in ("chunks", "weights", "reports", "control", "describe", "to_learner", "to_actors")
    }


def actor_node_name(actor_id: int) -> str:
    return f"actor-{actor_id}"


def parse_actor_node_name(name: str):
    if name.startswith("actor-") and name[6:].isdigit():
        return int(name[6:])
    return None


class Dims(ctypes.Structure):
    """``protocol::Dims``: the sizes that fix a chunk's payload. 16 bytes."""

    _fields_ = [
        ("obs_dim", ctypes.c_uint32),
        ("act_dim", ctypes.c_uint32),
        ("latent_dim", ctypes.c_uint32),
        ("k", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name() -> str:
        return "acr.Dims.v1"

    def as_tuple(self) -> tuple:
        return (self.obs_dim, self.act_dim, self.latent_dim, self.k)

    def payload_len(self) -> int:
        """``(k+1)·obs_dim + latent_dim + k·act_dim + k`` floats."""
        return (self.k + 1) * self.obs_dim + self.latent_dim + self.k * self.act_dim + self.k


class ChunkHeader(ctypes.Structure):
    """``protocol::ChunkHeader``: the user header of a chunk transition. 72 bytes."""

    _fields_ = [
        ("protocol_version", ctypes.c_uint32),
        ("flags", ctypes.c_uint32),
        ("run_tag", ctypes.c_uint64),
        ("seq", ctypes.c_uint64),
        ("episode_id", ctypes.c_uint64),
        ("policy_version", ctypes.c_uint64),
        ("actor_id", ctypes.c_uint32),
        ("env_idx", ctypes.c_uint32),
        ("chunk_idx", ctypes.c_uint32),
        ("k_executed", ctypes.c_uint32),
        ("dims", Dims),
    ]

    @staticmethod
    def type_name() -> str:
        return "acr.ChunkHeader.v1"


class WeightsHeader(ctypes.Structure):
    """``protocol::WeightsHeader``: the user header of a weights snapshot. 56 bytes."""

    _fields_ = [
        ("protocol_version", ctypes.c_uint32),
        ("latent_dim", ctypes.c_uint32),
        ("run_tag", ctypes.c_uint64),
        ("weights_version", ctypes.c_uint64),
        ("representation_version", ctypes.c_uint64),
        ("layout_id", ctypes.c_uint64),
        ("payload_len", ctypes.c_uint64),
        ("b", ctypes.c_float),
        ("reserved", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name() -> str:
        return "acr.WeightsHeader.v1"


class ControlMessage(ctypes.Structure):
    """``protocol::ControlMessage``: the whole wanted state of the actors. 32 bytes."""

    _fields_ = [
        ("protocol_version", ctypes.c_uint32),
        ("phase", ctypes.c_uint32),
        ("run_tag", ctypes.c_uint64),
        ("seq", ctypes.c_uint64),
        ("paused", ctypes.c_uint32),
        ("shutdown", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name() -> str:
        return "acr.ControlMessage.v1"


class EpisodeReportMessage(ctypes.Structure):
    """``protocol::EpisodeReportMessage``: the end of one episode. 56 bytes."""

    _fields_ = [
        ("protocol_version", ctypes.c_uint32),
        ("actor_id", ctypes.c_uint32),
        ("run_tag", ctypes.c_uint64),
        ("episode_id", ctypes.c_uint64),
        ("policy_version", ctypes.c_uint64),
        ("episode_return", ctypes.c_double),
        ("length", ctypes.c_uint64),
        ("env_idx", ctypes.c_uint32),
        ("evaluation", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name() -> str:
        return "acr.EpisodeReportMessage.v1"


SIZES = {
    "Dims": (ctypes.sizeof(Dims), ctypes.alignment(Dims)),
    "ChunkHeader": (ctypes.sizeof(ChunkHeader), ctypes.alignment(ChunkHeader)),
    "WeightsHeader": (ctypes.sizeof(WeightsHeader), ctypes.alignment(WeightsHeader)),
    "ControlMessage": (ctypes.sizeof(ControlMessage), ctypes.alignment(ControlMessage)),
    "EpisodeReportMessage": (ctypes.sizeof(EpisodeReportMessage), ctypes.alignment(EpisodeReportMessage)),
}


class Rejected(Exception):
    """A received message that breaks the contract: ``reason`` is the Rust ``RejectReason``'s
    name (``run_id``, ``layout``, ...), the message says what was expected and found."""

    def __init__(self, reason: str, detail: str):
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


def _wire_bool(name: str, value: int) -> bool:
    if value not in (0, 1):
        raise Rejected("value", f"expected {name} 0 or 1, found {value}")
    return value == 1


def check_control(msg: ControlMessage, tag: int) -> dict:
    """Validates a control message (``ControlMessage::to_control``)."""
    if msg.protocol_version != PROTOCOL_VERSION:
        raise Rejected("protocol_version", f"expected protocol_version {PROTOCOL_VERSION}, found {msg.protocol_version}")
    if msg.run_tag != tag:
        raise Rejected("run_id", f"expected run_tag {tag:#x}, found {msg.run_tag:#x}")
    if msg.phase not in PHASE_NAMES:
        raise Rejected("value", f"expected phase 0 (random), 1 (policy) or 2 (evaluate), found {msg.phase}")
    return {
        "seq": int(msg.seq),
        "phase": int(msg.phase),
        "paused": _wire_bool("paused", msg.paused),
        "shutdown": _wire_bool("shutdown", msg.shutdown),
    }


def check_weights(header: WeightsHeader, payload: np.ndarray, layout_id: int, length: int, latent_dim: int, tag: int, held):
    """Validates a weights snapshot against the layout this actor runs (``validate_weights``)."""
    if header.protocol_version != PROTOCOL_VERSION:
        raise Rejected("protocol_version", f"expected protocol_version {PROTOCOL_VERSION}, found {header.protocol_version}")
    if header.run_tag != tag:
        raise Rejected("run_id", f"expected run_tag {tag:#x}, found {header.run_tag:#x}")
    if header.latent_dim != latent_dim:
        raise Rejected("dims", f"expected latent_dim {latent_dim}, found {header.latent_dim}")
    if header.layout_id != layout_id:
        raise Rejected("layout", f"expected layout_id {layout_id:#x}, found {header.layout_id:#x}")
    if header.payload_len != payload.size or payload.size != length:
        raise Rejected(
            "payload_length",
            f"expected {length} floats for layout {layout_id:#x}, found a header saying {header.payload_len} and a slice of {payload.size}",
        )
    if header.reserved != 0:
        raise Rejected("value", f"expected reserved 0, found {header.reserved}")
    if not math.isfinite(header.b):
        raise Rejected("non_finite", f"expected a finite b, found {header.b}")
    if header.b <= 0.0:
        raise Rejected("value", f"expected b > 0, found {header.b}")
    if header.weights_version == 0:
        raise Rejected("value", "expected weights_version ≥ 1, found 0")
    if held is not None and header.weights_version <= held:
        raise Rejected("stale_version", f"expected a weights_version above the held {held}, found {header.weights_version}")
    if not np.isfinite(payload).all():
        idx = int(np.argmin(np.isfinite(payload)))
        raise Rejected("non_finite", f"expected finite weights, found {payload[idx]} at index {idx}")
