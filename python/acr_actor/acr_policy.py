"""Load a policy exported by ``learner export`` and act with it: numpy and safetensors only.

    from acr_policy import load
    policy = load("policy.safetensors")
    chunk = policy.act(obs)          # [k, act_dim]: run these k actions open-loop
    chunks = policy.act(obs_batch)   # [n, k, act_dim]

The file's layout is ``protocol/src/policy_file.rs``'s (the same forward as the Rust actor's):
``z = b * tanh(pi(s))`` (a squashed Gaussian head: its mean), ``latent = mu + sigma * z``,
``c = D(latent)`` (or ``D([s, latent])``) with the decoder's output ``mid + half * tanh(.)`` inside
the action bounds (or, for the identity decoder, ``latent`` clamped into them). Hidden layers use
the activation the metadata name (ReLU, SeLU, ELU, tanh; a layer norm where written ``ln+``);
every weight is ``[d_in, d_out]`` (``y = x W + b``). Computed in float32 like the actor.
"""

from __future__ import annotations

import numpy as np
from safetensors import safe_open

FORMAT = "acr-policy"
FORMAT_VERSION = "1"
SELU_SCALE = np.float32(1.0507009873554805)
SELU_ALPHA = np.float32(1.6732632423543772)


def _activations(text: str, default: str) -> list:
    """The activation of each hidden layer from ``policy_hidden``'s spelling (``256,256``,
    ``400:selu,300:selu``, ``64:ln+relu``): ``(activation, layer_norm)`` per layer."""
    out = []
    for item in filter(None, (x.strip() for x in text.split(","))):
        _, _, spec = item.partition(":")
        norm = spec.startswith("ln+")
        out.append((spec[3:] if norm else (spec or default), norm))
    return out


def _mlp(tensors: dict, prefix: str, hidden: list) -> list:
    """``(W, b, norm, activation)`` per layer; the last layer's activation is None."""
    layers = []
    i = 0
    while f"{prefix}.{i}.weight" in tensors:
        act, norm = hidden[i] if i < len(hidden) else (None, False)
        ln = (tensors[f"{prefix}.{i}.norm.weight"], tensors[f"{prefix}.{i}.norm.bias"]) if norm else None
        layers.append((tensors[f"{prefix}.{i}.weight"], tensors[f"{prefix}.{i}.bias"], ln, act))
        i += 1
    if not layers:
        raise ValueError(f"no layers named {prefix}.0.weight, ... in the file")
    if len(layers) != len(hidden) + 1:
        raise ValueError(f"{prefix}: {len(layers)} layers in the file, its metadata names {len(hidden)} hidden ones")
    return layers


def _activate(x: np.ndarray, act: str) -> np.ndarray:
    zero = np.float32(0.0)
    if act == "relu":
        return np.maximum(x, zero)
    if act == "tanh":
        return np.tanh(x)
    neg = np.expm1(np.minimum(x, zero))
    if act == "elu":
        return np.where(x > zero, x, neg).astype(np.float32)
    if act == "selu":
        return np.where(x > zero, SELU_SCALE * x, SELU_SCALE * (SELU_ALPHA * neg)).astype(np.float32)
    raise ValueError(f"unknown activation {act!r}")


def _forward(layers: list, x: np.ndarray) -> np.ndarray:
    for w, b, norm, act in layers:
        x = x @ w + b
        if norm is not None:
            mean = x.mean(axis=-1, keepdims=True, dtype=np.float32)
            var = ((x - mean) ** 2).mean(axis=-1, keepdims=True, dtype=np.float32)
            x = ((x - mean) / np.sqrt(var + np.float32(1e-5)) * norm[0] + norm[1]).astype(np.float32)
        if act is not None:
            x = _activate(x, act)
    return x


class Policy:
    """The policy of one exported checkpoint, acting with its mode (the deterministic head's
    output, a squashed Gaussian head's mean)."""

    def __init__(self, tensors: dict, metadata: dict):
        if metadata.get("format") != FORMAT:
            raise ValueError(f"not an acr-policy file (format = {metadata.get('format')!r})")
        if metadata.get("format_version") != FORMAT_VERSION:
            raise ValueError(
                f"format_version {metadata.get('format_version')!r}: this module reads {FORMAT_VERSION}"
            )
        self.metadata = metadata
        self.obs_dim = int(metadata["obs_dim"])
        self.act_dim = int(metadata["act_dim"])
        self.k = int(metadata["k"])
        self.latent_dim = int(metadata["latent_dim"])
        self.task = metadata.get("task")
        # Files written before these keys existed have a deterministic head and a latent-only decoder.
        self.head = metadata.get("policy_head", "deterministic")
        self.reads_state = metadata.get("decoder_input", "latent") == "state_latent"
        self.policy = _mlp(tensors, "policy", _activations(metadata["policy_hidden"], "relu"))
        kind = metadata["decoder"]
        self.decoder = None
        if kind in ("mlp", "selu_mlp"):
            default = "selu" if kind == "selu_mlp" else "relu"
            self.decoder = _mlp(tensors, "decoder", _activations(metadata["decoder_hidden"], default))
        self.mu = tensors["mu"]
        self.sigma = tensors["sigma"]
        self.b = np.float32(tensors["b"][0])
        self.act_low = tensors["act_low"]
        self.act_high = tensors["act_high"]
        self.tensors = tensors
        outputs = 2 * self.latent_dim if self.head == "squashed_gaussian" else self.latent_dim
        if self.policy[0][0].shape[0] != self.obs_dim or self.policy[-1][0].shape[1] != outputs:
            raise ValueError("the policy's layer shapes do not match obs_dim and latent_dim")

    def latent_action(self, obs) -> np.ndarray:
        """``z = b * tanh(pi(s))`` (a Gaussian head's mean): ``[n, latent_dim]`` for ``obs`` of
        ``[n, obs_dim]``."""
        x = np.asarray(obs, dtype=np.float32).reshape(-1, self.obs_dim)
        return self.b * np.tanh(_forward(self.policy, x)[:, : self.latent_dim])

    def decode(self, z, obs=None) -> np.ndarray:
        """``c = D(mu + sigma * z)`` (``D(s, .)`` for a decoder of the state ``obs``):
        ``[n, k, act_dim]`` for ``z`` of ``[n, latent_dim]``."""
        latent = self.mu + self.sigma * np.asarray(z, dtype=np.float32).reshape(-1, self.latent_dim)
        n = latent.shape[0]
        if self.decoder is None:
            chunk = latent.reshape(n, self.k, self.act_dim)
            return np.clip(chunk, self.act_low, self.act_high)
        if self.reads_state:
            if obs is None:
                raise ValueError("this policy's decoder reads the state: pass obs")
            latent = np.concatenate([np.asarray(obs, dtype=np.float32).reshape(n, self.obs_dim), latent], axis=1)
        y = np.tanh(_forward(self.decoder, latent)).reshape(n, self.k, self.act_dim)
        mid = np.float32(0.5) * (self.act_high + self.act_low)
        half = np.float32(0.5) * (self.act_high - self.act_low)
        return np.clip(mid + half * y, self.act_low, self.act_high)

    def act(self, obs) -> np.ndarray:
        """The chunk to run from ``obs``: ``[k, act_dim]`` for one state, ``[n, k, act_dim]``
        for a batch ``[n, obs_dim]``."""
        obs = np.asarray(obs, dtype=np.float32)
        chunks = self.decode(self.latent_action(obs), obs.reshape(-1, self.obs_dim))
        return chunks[0] if obs.ndim == 1 else chunks


def load(path: str) -> Policy:
    """Reads a ``learner export`` file."""
    with safe_open(path, framework="numpy") as f:
        metadata = f.metadata() or {}
        tensors = {name: f.get_tensor(name) for name in f.keys()}
    return Policy(tensors, metadata)


if __name__ == "__main__":
    # python3 acr_policy.py POLICY OBS.f32 OUT.f32: the chunks of a batch of states, both files
    # raw little-endian float32 ([n, obs_dim] in, [n, k, act_dim] out); what the tests compare
    # with the Rust forward.
    import sys

    p = load(sys.argv[1])
    obs = np.fromfile(sys.argv[2], dtype="<f4").reshape(-1, p.obs_dim)
    p.act(obs).astype("<f4").tofile(sys.argv[3])
