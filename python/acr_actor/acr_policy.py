"""Load a policy exported by ``learner export`` and act with it: numpy and safetensors only.

    from acr_policy import load
    policy = load("policy.safetensors")
    chunk = policy.act(obs)          # [k, act_dim]: run these k actions open-loop
    chunks = policy.act(obs_batch)   # [n, k, act_dim]

The file's layout is ``protocol/src/policy_file.rs``'s (the same forward as the Rust actor's):
``z = b * tanh(pi(s))``, ``latent = mu + sigma * z``, ``c = D(latent)`` with the decoder's output
``mid + half * tanh(.)`` inside the action bounds (or, for the identity decoder, ``latent``
clamped into them). Hidden layers use ReLU; every weight is ``[d_in, d_out]`` (``y = x W + b``).
Computed in float32 like the actor.
"""

from __future__ import annotations

import numpy as np
from safetensors import safe_open

FORMAT = "acr-policy"
FORMAT_VERSION = "1"


def _mlp(tensors: dict, prefix: str) -> list:
    layers = []
    i = 0
    while f"{prefix}.{i}.weight" in tensors:
        layers.append((tensors[f"{prefix}.{i}.weight"], tensors[f"{prefix}.{i}.bias"]))
        i += 1
    if not layers:
        raise ValueError(f"no layers named {prefix}.0.weight, ... in the file")
    return layers


def _forward(layers: list, x: np.ndarray) -> np.ndarray:
    for j, (w, b) in enumerate(layers):
        x = x @ w + b
        if j + 1 < len(layers):
            x = np.maximum(x, np.float32(0.0))
    return x


class Policy:
    """The deterministic policy of one exported checkpoint."""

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
        self.policy = _mlp(tensors, "policy")
        self.decoder = _mlp(tensors, "decoder") if metadata["decoder"] == "mlp" else None
        self.mu = tensors["mu"]
        self.sigma = tensors["sigma"]
        self.b = np.float32(tensors["b"][0])
        self.act_low = tensors["act_low"]
        self.act_high = tensors["act_high"]
        self.tensors = tensors
        if self.policy[0][0].shape[0] != self.obs_dim or self.policy[-1][0].shape[1] != self.latent_dim:
            raise ValueError("the policy's layer shapes do not match obs_dim and latent_dim")

    def latent_action(self, obs) -> np.ndarray:
        """``z = b * tanh(pi(s))``: ``[n, latent_dim]`` for ``obs`` of ``[n, obs_dim]``."""
        x = np.asarray(obs, dtype=np.float32).reshape(-1, self.obs_dim)
        return self.b * np.tanh(_forward(self.policy, x))

    def decode(self, z) -> np.ndarray:
        """``c = D(mu + sigma * z)``: ``[n, k, act_dim]`` for ``z`` of ``[n, latent_dim]``."""
        latent = self.mu + self.sigma * np.asarray(z, dtype=np.float32).reshape(-1, self.latent_dim)
        n = latent.shape[0]
        if self.decoder is None:
            chunk = latent.reshape(n, self.k, self.act_dim)
            return np.clip(chunk, self.act_low, self.act_high)
        y = np.tanh(_forward(self.decoder, latent)).reshape(n, self.k, self.act_dim)
        mid = np.float32(0.5) * (self.act_high + self.act_low)
        half = np.float32(0.5) * (self.act_high - self.act_low)
        return np.clip(mid + half * y, self.act_low, self.act_high)

    def act(self, obs) -> np.ndarray:
        """The chunk to run from ``obs``: ``[k, act_dim]`` for one state, ``[n, k, act_dim]``
        for a batch ``[n, obs_dim]``."""
        obs = np.asarray(obs, dtype=np.float32)
        chunks = self.decode(self.latent_action(obs))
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
