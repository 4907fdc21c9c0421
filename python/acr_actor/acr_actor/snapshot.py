"""The flat weights snapshot (``protocol/src/snapshot.rs``) and its forward, in numpy float32.

| section | length | meaning |
|---|---|---|
| policy | sum of d_in*d_out + d_out | latent policy MLP obs_dim -> ... -> latent_dim, output b*tanh |
| decoder | same, or 0 for the identity decoder | MLP latent_dim -> ... -> k*act_dim, output mid + half*tanh |
| mu, sigma | latent_dim each | the adaptive range: latent = mu + sigma * z |
| b | 1 | the policy's bound |
| act_low, act_high | act_dim each | the action bounds |

Every linear layer is its weight ``[d_in, d_out]`` row-major (``y = x W + b``), then its bias;
ReLU between layers. The layout id is FNV-1a 64 of a canonical text of the architecture, so a
snapshot built for another network is refused.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from acr_actor.wire import fnv1a64


def _rust_list(widths) -> str:
    """A ``Vec<usize>`` as Rust's ``{:?}`` prints it: ``[256, 256]``."""
    return "[" + ", ".join(str(int(w)) for w in widths) + "]"


@dataclass(frozen=True)
class Layout:
    obs_dim: int
    act_dim: int
    k: int
    latent_dim: int
    policy_hidden: tuple
    # None: the identity decoder (latent_dim = k * act_dim).
    decoder_hidden: Optional[tuple]

    @staticmethod
    def from_description(d: dict) -> "Layout":
        dec = d.get("decoder_hidden")
        return Layout(
            obs_dim=int(d["obs_dim"]),
            act_dim=int(d["act_dim"]),
            k=int(d["k"]),
            latent_dim=int(d["latent_dim"]),
            policy_hidden=tuple(int(w) for w in d["policy_hidden"]),
            decoder_hidden=None if dec is None else tuple(int(w) for w in dec),
        )

    def validate(self) -> None:
        for name in ("obs_dim", "act_dim", "k", "latent_dim"):
            if getattr(self, name) < 1:
                raise ValueError(f"snapshot layout: {name} must be at least 1, found {getattr(self, name)}")
        if any(w < 1 for w in self.policy_hidden):
            raise ValueError("snapshot layout: every policy_hidden width must be at least 1")
        if self.decoder_hidden is None:
            if self.latent_dim != self.k * self.act_dim:
                raise ValueError(
                    f"snapshot layout: an identity decoder needs latent_dim = k * act_dim, found k {self.k}, latent_dim {self.latent_dim}, act_dim {self.act_dim}"
                )
        elif any(w < 1 for w in self.decoder_hidden):
            raise ValueError("snapshot layout: every decoder_hidden width must be at least 1")

    def policy_dims(self) -> list:
        return [self.obs_dim, *self.policy_hidden, self.latent_dim]

    def decoder_dims(self) -> Optional[list]:
        if self.decoder_hidden is None:
            return None
        return [self.latent_dim, *self.decoder_hidden, self.k * self.act_dim]

    def sections(self) -> dict:
        n_policy = _n_params(self.policy_dims())
        dec = self.decoder_dims()
        n_decoder = 0 if dec is None else _n_params(dec)
        at = 0
        out = {}
        for name, n in (
            ("policy", n_policy),
            ("decoder", n_decoder),
            ("mu", self.latent_dim),
            ("sigma", self.latent_dim),
            ("b", 1),
            ("act_low", self.act_dim),
            ("act_high", self.act_dim),
        ):
            out[name] = slice(at, at + n)
            at += n
        out["len"] = at
        return out

    def __len__(self) -> int:
        return self.sections()["len"]

    def layout_id(self) -> int:
        """``SnapshotLayout::layout_id``."""
        if self.decoder_hidden is None:
            decoder = "identity"
        else:
            decoder = f"mlp{_rust_list(self.decoder_hidden)}-relu-tanh_bounds"
        text = (
            "acr-snapshot-v1;wlayout=in_out_rowmajor+bias;"
            f"obs={self.obs_dim};act={self.act_dim};k={self.k};latent={self.latent_dim};"
            f"policy={_rust_list(self.policy_hidden)}-relu-b_tanh;decoder={decoder};"
            "tail=mu,sigma,b,act_low,act_high"
        )
        return fnv1a64(text.encode())


def _n_params(dims) -> int:
    return sum(a * b + b for a, b in zip(dims[:-1], dims[1:]))


def _layers(flat: np.ndarray, dims) -> list:
    layers, at = [], 0
    for d_in, d_out in zip(dims[:-1], dims[1:]):
        w = flat[at : at + d_in * d_out].reshape(d_in, d_out)
        at += d_in * d_out
        b = flat[at : at + d_out]
        at += d_out
        layers.append((w, b))
    return layers


_ZERO = np.float32(0.0)


def mlp_forward(layers, x: np.ndarray, buffers=None) -> np.ndarray:
    """The last layer's pre-activation output; ReLU after every hidden layer. ``buffers``: one
    preallocated ``[n, d_out]`` array per layer to compute into (the actor's per-batch-size
    cache), else new arrays."""
    last = len(layers) - 1
    for j, (w, b) in enumerate(layers):
        if buffers is None:
            y = x @ w
        else:
            y = np.matmul(x, w, out=buffers[j])
        y += b
        if j < last:
            np.maximum(y, _ZERO, out=y)
        x = y
    return x


class Snapshot:
    """One weights snapshot, copied out of shared memory, ready to act with."""

    def __init__(self, layout: Layout, values: np.ndarray, version: int):
        s = layout.sections()
        if values.size != s["len"]:
            raise ValueError(f"weights snapshot: expected {s['len']} floats for this layout, found {values.size}")
        self.layout = layout
        self.version = int(version)
        self.values = np.ascontiguousarray(values, dtype=np.float32)
        v = self.values
        self.policy = _layers(v[s["policy"]], layout.policy_dims())
        dec = layout.decoder_dims()
        self.decoder = None if dec is None else _layers(v[s["decoder"]], dec)
        self.mu = v[s["mu"]]
        self.sigma = v[s["sigma"]]
        # The decoder with `mu + sigma * z` folded into its first layer:
        # (mu + sigma z) W + b = z (sigma W) + (mu W + b). Two fewer array operations per
        # decode (~8 us a chunk at batch 1); the result differs from the unfolded one in the
        # last bits only (~3e-8 at Pusher's sizes), inside the contract's 1e-5.
        self._decoder_z = None
        if self.decoder is not None:
            (w1, b1), rest = self.decoder[0], self.decoder[1:]
            w1z = (self.sigma[:, None] * w1).astype(np.float32)
            b1z = (self.mu @ w1 + b1).astype(np.float32)
            self._decoder_z = [(w1z, b1z), *rest]
        self.b = np.float32(v[s["b"]][0])
        self.act_low = v[s["act_low"]]
        self.act_high = v[s["act_high"]]
        # The decoder's output map per action dimension, tiled over the k actions of a chunk.
        k = layout.k
        self._mid_k = np.tile(np.float32(0.5) * (self.act_high + self.act_low), k)
        self._half_k = np.tile(np.float32(0.5) * (self.act_high - self.act_low), k)
        self._low_k = np.tile(self.act_low, k)
        self._high_k = np.tile(self.act_high, k)
        self._cache = {}

    def _buffers(self, which: str, layers, n: int):
        key = (which, n)
        bufs = self._cache.get(key)
        if bufs is None:
            bufs = [np.empty((n, w.shape[1]), dtype=np.float32) for w, _ in layers]
            self._cache[key] = bufs
        return bufs

    def policy_z(self, obs: np.ndarray) -> np.ndarray:
        """``z = b * tanh(pi(s))``: ``[n, latent_dim]`` (a new array) for ``obs`` of
        ``[n, obs_dim]``."""
        x = np.asarray(obs, dtype=np.float32).reshape(-1, self.layout.obs_dim)
        y = mlp_forward(self.policy, x, self._buffers("policy", self.policy, x.shape[0]))
        z = np.tanh(y)
        z *= self.b
        return z

    def decode(self, z: np.ndarray) -> np.ndarray:
        """``c = D(mu + sigma * z)``: ``[n, k, act_dim]``, inside the action bounds."""
        lay = self.layout
        z = np.asarray(z, dtype=np.float32).reshape(-1, lay.latent_dim)
        n = z.shape[0]
        if self.decoder is None:
            chunk = (self.mu + self.sigma * z).reshape(n, lay.k, lay.act_dim)
            return np.clip(chunk, self.act_low, self.act_high)
        out = np.tanh(mlp_forward(self._decoder_z, z, self._buffers("decoder", self._decoder_z, n)))
        out *= self._half_k
        out += self._mid_k
        # np.clip's Python-level wrapper costs more than the two ufuncs at these sizes.
        np.maximum(out, self._low_k, out=out)
        np.minimum(out, self._high_k, out=out)
        return out.reshape(n, lay.k, lay.act_dim)
