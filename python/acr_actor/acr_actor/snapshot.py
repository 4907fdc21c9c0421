"""The flat weights snapshot (``protocol/src/snapshot.rs``) and its forward, in numpy float32.

| section | length | meaning |
|---|---|---|
| policy | its layers' parameters | latent policy MLP obs_dim -> ... -> latent_dim (2 * latent_dim for a squashed Gaussian head), output b*tanh |
| decoder | same, or 0 for the identity decoder | MLP latent_dim (or obs_dim + latent_dim for a decoder of the state) -> ... -> k*act_dim, output mid + half*tanh |
| mu, sigma | latent_dim each | the adaptive range: latent = mu + sigma * z |
| b | 1 | the policy's bound |
| act_low, act_high | act_dim each | the action bounds |

Every linear layer is its weight ``[d_in, d_out]`` row-major (``y = x W + b``), then its bias,
then, for a hidden layer with a layer norm, its gamma and beta; each hidden layer's output goes
through its layer norm and its activation (relu, selu, elu, tanh). The layout (the policy's head
and hidden layers, the decoder's input and hidden layers) comes from the run description. The
layout id is FNV-1a 64 of a canonical text of the architecture, so a snapshot built for another
network is refused.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from acr_actor.wire import fnv1a64

ACTIVATIONS = ("relu", "selu", "elu", "tanh")
SELU_SCALE = np.float32(1.0507009873554805)
SELU_ALPHA = np.float32(1.6732632423543772)
LAYER_NORM_EPS = np.float32(1e-5)
# The squashed Gaussian head's log-std clamp (protocol::snapshot::PolicyHead).
LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0
HEADS = ("deterministic", "squashed_gaussian")
DECODER_INPUTS = ("latent", "state_latent")


def _rust_list(widths) -> str:
    """A ``Vec<usize>`` as Rust's ``{:?}`` prints it: ``[256, 256]``."""
    return "[" + ", ".join(str(int(w)) for w in widths) + "]"


@dataclass(frozen=True)
class Hidden:
    """One hidden layer: ``Linear(d_in -> width)``, a layer norm if ``layer_norm``, then ``activation``."""

    width: int
    activation: str = "relu"
    layer_norm: bool = False

    @staticmethod
    def from_json(d: dict) -> "Hidden":
        h = Hidden(int(d["width"]), d.get("activation", "relu"), bool(d.get("layer_norm", False)))
        if h.activation not in ACTIVATIONS:
            raise ValueError(f"snapshot layout: unknown activation {h.activation!r}: expected one of {', '.join(ACTIVATIONS)}")
        return h

    def text(self) -> str:
        """``protocol::snapshot::Hidden``'s spelling: ``256``, ``400:selu``, ``64:ln+relu``."""
        if self.layer_norm:
            return f"{self.width}:ln+{self.activation}"
        return str(self.width) if self.activation == "relu" else f"{self.width}:{self.activation}"


def relu_layers(widths) -> tuple:
    return tuple(Hidden(int(w)) for w in widths)


def _hidden_id_text(hidden) -> str:
    """``hidden_id_text`` of ``protocol::snapshot``: ``[256, 256]-relu`` for one activation and no
    norm (the first layouts' text), else ``[64:ln+relu, 64:tanh]``."""
    first = hidden[0].activation if hidden else "relu"
    if all(not h.layer_norm and h.activation == first for h in hidden):
        return f"{_rust_list([h.width for h in hidden])}-{first}"
    return "[" + ", ".join(h.text() for h in hidden) + "]"


@dataclass(frozen=True)
class Layout:
    obs_dim: int
    act_dim: int
    k: int
    latent_dim: int
    policy_hidden: tuple
    # None: the identity decoder (latent_dim = k * act_dim).
    decoder_hidden: Optional[tuple]
    policy_head: str = "deterministic"
    decoder_input: str = "latent"

    @staticmethod
    def from_description(d: dict) -> "Layout":
        policy, decoder = d["policy"], d["decoder"]
        head = policy.get("head", "deterministic")
        if head not in HEADS:
            raise ValueError(f"snapshot layout: unknown policy head {head!r}: expected one of {', '.join(HEADS)}")
        if decoder["kind"] == "identity":
            dec, dec_input = None, "latent"
        elif decoder["kind"] == "mlp":
            dec = tuple(Hidden.from_json(h) for h in decoder["hidden"])
            dec_input = decoder.get("input", "latent")
            if dec_input not in DECODER_INPUTS:
                raise ValueError(f"snapshot layout: unknown decoder input {dec_input!r}: expected one of {', '.join(DECODER_INPUTS)}")
        else:
            raise ValueError(f"snapshot layout: unknown decoder kind {decoder['kind']!r}: expected mlp or identity")
        return Layout(
            obs_dim=int(d["obs_dim"]),
            act_dim=int(d["act_dim"]),
            k=int(d["k"]),
            latent_dim=int(d["latent_dim"]),
            policy_hidden=tuple(Hidden.from_json(h) for h in policy["hidden"]),
            decoder_hidden=dec,
            policy_head=head,
            decoder_input=dec_input,
        )

    def __post_init__(self):
        # Bare widths (the tests' and older callers' spelling) are ReLU layers.
        for name in ("policy_hidden", "decoder_hidden"):
            v = getattr(self, name)
            if v is not None and any(not isinstance(h, Hidden) for h in v):
                object.__setattr__(self, name, tuple(h if isinstance(h, Hidden) else Hidden(int(h)) for h in v))

    def validate(self) -> None:
        for name in ("obs_dim", "act_dim", "k", "latent_dim"):
            if getattr(self, name) < 1:
                raise ValueError(f"snapshot layout: {name} must be at least 1, found {getattr(self, name)}")
        if any(h.width < 1 for h in self.policy_hidden):
            raise ValueError("snapshot layout: every policy hidden width must be at least 1")
        if self.decoder_hidden is None:
            if self.latent_dim != self.k * self.act_dim:
                raise ValueError(
                    f"snapshot layout: an identity decoder needs latent_dim = k * act_dim, found k {self.k}, latent_dim {self.latent_dim}, act_dim {self.act_dim}"
                )
        elif any(h.width < 1 for h in self.decoder_hidden):
            raise ValueError("snapshot layout: every decoder hidden width must be at least 1")

    @property
    def stochastic(self) -> bool:
        return self.policy_head == "squashed_gaussian"

    @property
    def reads_state(self) -> bool:
        return self.decoder_hidden is not None and self.decoder_input == "state_latent"

    def policy_outputs(self) -> int:
        return 2 * self.latent_dim if self.stochastic else self.latent_dim

    def policy_mlp(self) -> tuple:
        """``(input, hidden, output)`` of the policy MLP."""
        return self.obs_dim, self.policy_hidden, self.policy_outputs()

    def decoder_mlp(self) -> Optional[tuple]:
        if self.decoder_hidden is None:
            return None
        d_in = self.latent_dim + (self.obs_dim if self.reads_state else 0)
        return d_in, self.decoder_hidden, self.k * self.act_dim

    def sections(self) -> dict:
        n_policy = _n_params(self.policy_mlp())
        dec = self.decoder_mlp()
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
            source = "(state+latent)" if self.reads_state else ""
            decoder = f"mlp{source}{_hidden_id_text(self.decoder_hidden)}-tanh_bounds"
        head = "b_tanh" if not self.stochastic else f"gaussian_mean,log_std_clamp({LOG_STD_MIN:g},{LOG_STD_MAX:g})-b_tanh"
        text = (
            "acr-snapshot-v1;wlayout=in_out_rowmajor+bias;"
            f"obs={self.obs_dim};act={self.act_dim};k={self.k};latent={self.latent_dim};"
            f"policy={_hidden_id_text(self.policy_hidden)}-{head};decoder={decoder};"
            "tail=mu,sigma,b,act_low,act_high"
        )
        return fnv1a64(text.encode())


def _dims(mlp) -> list:
    d_in, hidden, d_out = mlp
    return [d_in, *[h.width for h in hidden], d_out]


def _n_params(mlp) -> int:
    dims = _dims(mlp)
    n = sum(a * b + b for a, b in zip(dims[:-1], dims[1:]))
    return n + sum(2 * h.width for h in mlp[1] if h.layer_norm)


def _layers(flat: np.ndarray, mlp) -> list:
    """``(W, b, norm, activation)`` per layer: ``norm`` is ``(gamma, beta)`` or None, the last
    layer's activation None."""
    dims, hidden = _dims(mlp), mlp[1]
    layers, at = [], 0
    for j, (d_in, d_out) in enumerate(zip(dims[:-1], dims[1:])):
        w = flat[at : at + d_in * d_out].reshape(d_in, d_out)
        at += d_in * d_out
        b = flat[at : at + d_out]
        at += d_out
        h = hidden[j] if j < len(hidden) else None
        norm = None
        if h is not None and h.layer_norm:
            norm = (flat[at : at + d_out], flat[at + d_out : at + 2 * d_out])
            at += 2 * d_out
        layers.append((w, b, norm, None if h is None else h.activation))
    return layers


def _activate(x: np.ndarray, activation: str) -> np.ndarray:
    """In place where numpy allows; returns the result."""
    if activation == "relu":
        return np.maximum(x, _ZERO, out=x)
    if activation == "tanh":
        return np.tanh(x, out=x)
    neg = np.expm1(np.minimum(x, _ZERO))
    if activation == "elu":
        return np.where(x > _ZERO, x, neg).astype(np.float32)
    return np.where(x > _ZERO, SELU_SCALE * x, SELU_SCALE * (SELU_ALPHA * neg)).astype(np.float32)


def _layer_norm(x: np.ndarray, gamma: np.ndarray, beta: np.ndarray) -> np.ndarray:
    mean = x.mean(axis=-1, keepdims=True, dtype=np.float32)
    var = ((x - mean) ** 2).mean(axis=-1, keepdims=True, dtype=np.float32)
    return ((x - mean) / np.sqrt(var + LAYER_NORM_EPS) * gamma + beta).astype(np.float32)


_ZERO = np.float32(0.0)

# Below this many rows a layer runs as a stack of vector-matrix products (one numpy call, BLAS
# gemv per row) rather than one matrix product: OpenBLAS's gemm packs the whole weight first,
# which at these sizes costs more than the rows. Measured (256x256 float32, one thread): gemm
# 27-29 us at 2 rows and 39 at 3 against 14 and 20 stacked; equal at 4 (23-24 us).
_STACK_BELOW = 4


def mlp_forward(layers, x: np.ndarray) -> np.ndarray:
    """The reference forward: the last layer's pre-activation output, each hidden layer's layer
    norm and activation after it (new arrays; what :class:`Net` computes)."""
    for w, b, norm, activation in layers:
        x = x @ w + b
        if norm is not None:
            x = _layer_norm(x, *norm)
        if activation is not None:
            x = _activate(x, activation)
    return x


def _foldable(layers) -> bool:
    """Whether every hidden layer keeps a trailing 1 (ReLU without a norm), which the folded
    biases of :class:`Net` rely on."""
    return all(norm is None and activation in (None, "relu") for _, _, norm, activation in layers)


class GeneralNet:
    """An MLP for acting whose hidden layers do not all keep a trailing 1 (SeLU, ELU, tanh, a
    layer norm): the first layer's bias folded into its weight (its input carries the trailing
    1, as :class:`Net`'s), every other layer as :func:`mlp_forward` computes it."""

    def __init__(self, layers):
        (w, b, norm, activation), rest = layers[0], layers[1:]
        self.d_in = w.shape[0]
        self.d_out = layers[-1][0].shape[1]
        self.first = (np.vstack([w, b[None, :]]).astype(np.float32), norm, activation)
        self.rest = rest

    def input(self, n: int) -> np.ndarray:
        return np.ones((n, self.d_in + 1), dtype=np.float32)

    def forward(self, x1: np.ndarray) -> np.ndarray:
        w1, norm, activation = self.first
        x = x1 @ w1
        if norm is not None:
            x = _layer_norm(x, *norm)
        if activation is not None:
            x = _activate(x, activation)
        return mlp_forward(self.rest, x)


class Net:
    """An MLP for acting: each layer's bias is folded into its weight, ``[x, 1] W' = [x W + b, 1]``
    (``W' = [[W, 0], [b, 1]]``; the last layer drops the trailing 1), so a layer is one matrix
    product and, hidden, one ReLU (which keeps the 1). Inputs carry the trailing 1 themselves
    (:meth:`input`), and every layer computes into a buffer cached per batch size."""

    def __init__(self, layers):
        self.d_in = layers[0][0].shape[0]
        self.d_out = layers[-1][0].shape[1]
        self.weights = []
        last = len(layers) - 1
        for j, (w, b, *_) in enumerate(layers):
            d_in, d_out = w.shape
            extra = 0 if j == last else 1
            a = np.zeros((d_in + 1, d_out + extra), dtype=np.float32)
            a[:d_in, :d_out] = w
            a[d_in, :d_out] = b
            if extra:
                a[d_in, d_out] = 1.0
            self.weights.append(a)
        self._buffers = {}

    def input(self, n: int) -> np.ndarray:
        """A new ``[n, d_in + 1]`` input buffer, its last column 1."""
        return np.ones((n, self.d_in + 1), dtype=np.float32)

    def _outputs(self, n: int):
        bufs = self._buffers.get(n)
        if bufs is None:
            ys = [np.empty((n, w.shape[1]), dtype=np.float32) for w in self.weights]
            stacked = 1 < n < _STACK_BELOW
            bufs = (ys, [y.reshape(n, 1, -1) for y in ys] if stacked else None)
            self._buffers[n] = bufs
        return bufs

    def forward(self, x1: np.ndarray) -> np.ndarray:
        """``x1: [n, d_in + 1]`` (last column 1) -> the last layer's pre-activation ``[n, d_out]``,
        a cached buffer overwritten by the next call with the same ``n``."""
        n = x1.shape[0]
        ys, stacked = self._outputs(n)
        last = len(ys) - 1
        if stacked is None:
            x = x1
            for j, w in enumerate(self.weights):
                y = np.matmul(x, w, out=ys[j])
                if j < last:
                    np.maximum(y, _ZERO, out=y)
                x = y
            return x
        x = x1.reshape(n, 1, -1)
        for j, w in enumerate(self.weights):
            y = np.matmul(x, w, out=stacked[j])
            if j < last:
                np.maximum(y, _ZERO, out=y)
            x = y
        return ys[last]


def _net(layers):
    return Net(layers) if _foldable(layers) else GeneralNet(layers)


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
        self.policy = _layers(v[s["policy"]], layout.policy_mlp())
        dec = layout.decoder_mlp()
        self.decoder = None if dec is None else _layers(v[s["decoder"]], dec)
        self.mu = v[s["mu"]]
        self.sigma = v[s["sigma"]]
        self.b = np.float32(v[s["b"]][0])
        self.neg_b = -self.b
        self.act_low = v[s["act_low"]]
        self.act_high = v[s["act_high"]]
        self._policy = _net(self.policy)
        # The head's outputs of the last policy_into (a squashed Gaussian's mean and raw log-std).
        self._head = None
        # The decoder with `mu + sigma * z` folded into its first layer:
        # (mu + sigma z) W + b = z (sigma W) + (mu W + b); a decoder of the state keeps the
        # state's rows of W as they are ([s, z] W = s W_s + z W_z). With the biases folded too,
        # a decode is three products, two ReLUs and the output map; the result differs from the
        # unfolded forward in the last bits only (~3e-8 at Pusher's sizes), inside the
        # contract's 1e-5.
        self._decoder = None
        if self.decoder is not None:
            (w1, b1, norm1, act1), rest = self.decoder[0], self.decoder[1:]
            o = layout.obs_dim if layout.reads_state else 0
            w_s, w_z = w1[:o], w1[o:]
            w1z = np.vstack([w_s, self.sigma[:, None] * w_z]).astype(np.float32)
            b1z = (self.mu @ w_z + b1).astype(np.float32)
            self._decoder = _net([(w1z, b1z, norm1, act1), *rest])
        # The decoder's output map per action dimension, tiled over the k actions of a chunk.
        k = layout.k
        self._mid_k = np.tile(np.float32(0.5) * (self.act_high + self.act_low), k)
        self._half_k = np.tile(np.float32(0.5) * (self.act_high - self.act_low), k)
        self._low_k = np.tile(self.act_low, k)
        self._high_k = np.tile(self.act_high, k)

    def policy_into(self, obs1: np.ndarray, z: np.ndarray) -> None:
        """``z`` written into ``z: [n, latent_dim]`` for ``obs1: [n, obs_dim + 1]`` (the
        observations with a trailing 1, see :meth:`Net.input`): ``b * tanh(pi(s))``, or the mode
        ``b * tanh(mean)`` of a squashed Gaussian head (then :meth:`sample_into` draws)."""
        out = self._policy.forward(obs1)
        if self.layout.stochastic:
            self._head = out.copy()
            out = out[:, : self.layout.latent_dim]
        np.tanh(out, out=z)
        z *= self.b

    def sample_into(self, z: np.ndarray, eps: np.ndarray) -> None:
        """A squashed Gaussian head's draw over the last :meth:`policy_into`:
        ``z = b * tanh(mean + exp(clip(log_std, -20, 2)) * eps)`` for ``eps: [n, latent_dim]``."""
        lat = self.layout.latent_dim
        mean, log_std = self._head[:, :lat], self._head[:, lat:]
        std = np.exp(np.clip(log_std, np.float32(LOG_STD_MIN), np.float32(LOG_STD_MAX)))
        np.tanh(mean + std * eps, out=z)
        z *= self.b

    def decode1(self, z1: np.ndarray, obs: Optional[np.ndarray] = None) -> np.ndarray:
        """``c = D(mu + sigma * z)`` for ``z1: [n, latent_dim + 1]`` (trailing 1), of the states
        ``obs: [n, obs_dim]`` for a decoder that reads them: ``[n, k, act_dim]``, inside the
        action bounds; a buffer the next decode of ``n`` rows overwrites."""
        lay = self.layout
        n = z1.shape[0]
        if self._decoder is None:
            chunk = (self.mu + self.sigma * z1[:, : lay.latent_dim]).reshape(n, lay.k, lay.act_dim)
            return np.clip(chunk, self.act_low, self.act_high)
        x1 = z1
        if lay.reads_state:
            if obs is None:
                raise ValueError("this run's decoder reads the state: pass the chunks' start states")
            x1 = np.concatenate([np.asarray(obs, dtype=np.float32).reshape(n, lay.obs_dim), z1], axis=1)
        out = self._decoder.forward(x1)
        np.tanh(out, out=out)
        out *= self._half_k
        out += self._mid_k
        # np.clip's Python-level wrapper costs more than the two ufuncs at these sizes.
        np.maximum(out, self._low_k, out=out)
        np.minimum(out, self._high_k, out=out)
        return out.reshape(n, lay.k, lay.act_dim)

    def policy_z(self, obs: np.ndarray, eps: Optional[np.ndarray] = None) -> np.ndarray:
        """``z``: ``[n, latent_dim]`` (a new array) for ``obs`` of ``[n, obs_dim]``: the mode, or
        with ``eps`` a squashed Gaussian head's draw of those standard normals."""
        x = np.asarray(obs, dtype=np.float32).reshape(-1, self.layout.obs_dim)
        x1 = self._policy.input(x.shape[0])
        x1[:, :-1] = x
        z = np.empty((x.shape[0], self.layout.latent_dim), dtype=np.float32)
        self.policy_into(x1, z)
        if eps is not None and self.layout.stochastic:
            self.sample_into(z, np.asarray(eps, dtype=np.float32).reshape(z.shape))
        return z

    def decode(self, z: np.ndarray, obs: Optional[np.ndarray] = None) -> np.ndarray:
        """``c = D(mu + sigma * z)`` (of ``obs`` for a decoder of the state): ``[n, k, act_dim]`` (a
        new array), inside the action bounds."""
        lay = self.layout
        z = np.asarray(z, dtype=np.float32).reshape(-1, lay.latent_dim)
        z1 = np.ones((z.shape[0], lay.latent_dim + 1), dtype=np.float32)
        z1[:, :-1] = z
        return self.decode1(z1, obs).copy()
