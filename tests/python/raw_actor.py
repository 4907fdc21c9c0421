"""A Python actor that breaks the contract on purpose, for tests/tests/python_actor.rs.

    raw_actor.py RUN_ID OBS ACT LATENT K LAYOUT_ID WEIGHTS_LEN

Through acr_actor's real endpoint it sends one valid chunk, then one with wrong dims, one with a
NaN, one with another run's tag (the learner must reject and count those three), and prints
`sent`. Then it waits for weights: it prints `rejected <reason>` for the first snapshot it
refuses and, once it holds a valid one, one JSON line with its counters, and exits.
"""

import json
import sys
import time

import numpy as np

from acr_actor import wire
from acr_actor.endpoint import Endpoint

run_id = sys.argv[1]
obs, act, latent, k = (int(x) for x in sys.argv[2:6])
layout_id, weights_len = int(sys.argv[6]), int(sys.argv[7])
dims = wire.Dims(obs, act, latent, k)
ep = Endpoint(run_id, 0, dims, layout_id, weights_len, connect_timeout_s=20.0, learner_grace_s=10.0)

payload = np.zeros(dims.payload_len(), dtype=np.float32)
meta = dict(env_idx=0, episode_id=0, policy_version=0, k_executed=k, flags=wire.FLAG_RANDOM_PHASE)
ep.send_chunk(payload, chunk_idx=0, **meta)


def header(chunk_idx, **changes):
    h = wire.ChunkHeader(protocol_version=wire.PROTOCOL_VERSION, flags=wire.FLAG_RANDOM_PHASE, run_tag=ep.tag,
                         seq=ep.next_seq, episode_id=0, policy_version=0, actor_id=0, env_idx=0, chunk_idx=chunk_idx,
                         k_executed=k, dims=dims)
    for name, value in changes.items():
        setattr(h, name, value)
    return h


ep.send_raw_chunk(header(1, dims=wire.Dims(obs + 1, act, latent, k)), payload)
nan = payload.copy()
nan[3] = np.nan
ep.send_raw_chunk(header(2), nan)
ep.send_raw_chunk(header(3, run_tag=ep.tag ^ 1), payload)
print("sent", flush=True)

deadline = time.monotonic() + 30.0
said = False
while ep.held_weights is None and time.monotonic() < deadline:
    ep.wait(0.1)
    ep.try_recv_weights()
    if ep.rejections and not said:
        (kind, reason), = ep.rejections.keys()
        print(f"rejected {kind} {reason}", flush=True)
        said = True
print(json.dumps({
    "held_weights": ep.held_weights,
    "rejections": {f"{kind}/{reason}": n for (kind, reason), n in ep.rejections.items()},
    "stats": ep.stats,
}), flush=True)
ep.close()
