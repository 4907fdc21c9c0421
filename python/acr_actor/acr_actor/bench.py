"""The Python half of the actor-cost benchmark (``tests/benches/python_actor.rs`` runs it as
``python -m acr_actor.bench``): one process that takes turns, slice by slice, between being an
actor of the benchmark's learner and stepping a bare gymnasium environment.

- **Actor slices** repeat :meth:`acr_actor.actor.Session.tick`, the loop ``python -m acr_actor``
  runs: control and weights reads, the batched forward, noise, decoding, the ``n`` envs' steps,
  each chunk written into shared memory, the learner's wake-ups.
- **Bare slices** step one more environment of the same id, reset with the seed the actor's env 0
  got, replaying (cyclically) the actions an actor's env 0 executed (``--actions``, recorded by
  the Rust side), resetting at each episode's end: the same physics and nothing else.

Taking turns in one process gives both the same machine at the same time (this host's speed
drifts by 2x over seconds), and the same interpreter, libraries and caches; the slices alternate
their order (ABBA) so that a drift inside a pair cancels too. Prints one JSON line:
``{"n": N, "actor": [[steps, wall_s, cpu_s], ...], "bare": [[steps, wall_s, cpu_s], ...]}``, one
entry per slice, then goes on acting until the learner's shutdown.

``--profile`` also times, during the actor slices only, each call of the actor's parts (the
endpoint's sends and reads, the forward and the decoding, the env steps at the outermost wrapper,
the round) and prints to stderr, after the JSON line, the microseconds each takes per round; what
the round takes beyond its timed parts is the round's own Python. The timers (~0.5 us a call) slow
the actor, so a profiled run's ratios are not the benchmark's.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # as `python -m acr_actor` (its __main__), before numpy loads

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from acr_actor.actor import STREAM_TRAIN_ENV, Core, Session, _Stop, make_env  # noqa: E402
from acr_actor.endpoint import read_run_description  # noqa: E402


class _Profile:
    """Per-call timers on methods of the actor's classes (this process only), counting only while
    :attr:`on`."""

    def __init__(self):
        self.on = False
        self.secs, self.calls = {}, {}

    def wrap(self, cls, name: str, key: str | None = None) -> None:
        f, key = getattr(cls, name), key or f"{cls.__name__}.{name}"
        self.secs[key], self.calls[key] = 0.0, 0
        clock = time.perf_counter

        def timed(*args, **kwargs):
            if not self.on:
                return f(*args, **kwargs)
            t0 = clock()
            try:
                return f(*args, **kwargs)
            finally:
                self.secs[key] += clock() - t0
                self.calls[key] += 1

        setattr(cls, name, timed)

    def install(self, env) -> None:
        from acr_actor import endpoint, snapshot
        from acr_actor.actor import Core

        for name in ("begin_round", "send_chunk", "end_round", "try_recv_control", "try_recv_weights", "check_learner"):
            self.wrap(endpoint.Endpoint, name)
        self.wrap(snapshot.Snapshot, "policy_into")
        self.wrap(snapshot.Snapshot, "decode1")
        self.wrap(Core, "train_round")
        self.wrap(type(env), "step", "env.step (all wrappers)")

    def report(self) -> str:
        rounds = max(self.calls["Core.train_round"], 1)
        lines = [f"acr_actor.bench --profile: {rounds} rounds; per round:"]
        for key in sorted(self.secs, key=lambda k: -self.secs[k]):
            lines.append(f"  {key:28s} {self.secs[key] / rounds * 1e6:9.1f} us  {self.calls[key] / rounds:6.2f} calls")
        nested = sum(v for k, v in self.secs.items() if k != "Core.train_round" and not k.startswith("Endpoint.try_recv")
                      and k != "Endpoint.check_learner")
        own = (self.secs["Core.train_round"] - nested) / rounds * 1e6
        lines.append(f"  {'round, own Python':28s} {own:9.1f} us")
        return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m acr_actor.bench")
    p.add_argument("--run-id", required=True)
    p.add_argument("-n", "--envs", type=int, default=1)
    p.add_argument("--actions", required=True, help="little-endian float32 actions, act_dim per step")
    p.add_argument("--pairs", type=int, default=16, help="actor/bare slice pairs measured")
    p.add_argument("--slice-s", type=float, default=0.25)
    p.add_argument("--warm-up-s", type=float, default=1.5)
    p.add_argument("--profile", action="store_true", help="time the actor's parts (stderr)")
    a = p.parse_args(argv)

    stop = _Stop()
    desc = read_run_description(a.run_id, 30.0)
    core = Core(desc, a.envs, 0, int(desc["seed"]))
    actions = np.fromfile(a.actions, dtype="<f4").reshape(-1, core.act_dim)
    if len(actions) == 0:
        raise SystemExit(f"{a.actions}: no actions")
    bare = make_env(desc["env"], core.max_episode_steps)
    bare.reset(seed=core._seed(0, STREAM_TRAIN_ENV))
    at = 0
    profile = _Profile() if a.profile else None
    if profile is not None:
        profile.install(core.envs[0])
    session = Session(desc, core, a.run_id, 0, 30.0)

    def actor_slice(seconds: float):
        if profile is not None:
            profile.on = True
        s0, t0, c0 = core.stats["train_steps"], time.perf_counter(), time.process_time()
        while time.perf_counter() - t0 < seconds:
            if session.tick(stop) is not None:
                raise SystemExit("the session ended during the measurement")
        if profile is not None:
            profile.on = False
        return [core.stats["train_steps"] - s0, time.perf_counter() - t0, time.process_time() - c0]

    def bare_slice(seconds: float):
        nonlocal at
        steps, t0, c0 = 0, time.perf_counter(), time.process_time()
        while time.perf_counter() - t0 < seconds:
            _, _, term, trunc, _ = bare.step(actions[at])
            at = (at + 1) % len(actions)
            steps += 1
            if term or trunc:
                bare.reset()
        return [steps, time.perf_counter() - t0, time.process_time() - c0]

    try:
        # Warm-up: until the learner's policy phase has produced chunks for warm_up_s, then
        # one bare slice (imports, first-step checks).
        started = None
        deadline = time.monotonic() + 60.0
        while started is None or time.monotonic() - started < a.warm_up_s:
            if session.tick(stop) is not None:
                raise SystemExit("the session ended during the warm-up")
            if started is None and core.stats["chunks"] > 0:
                started = time.monotonic()
            if time.monotonic() > deadline:
                raise SystemExit("no chunk sent within 60 s")
        bare_slice(a.slice_s)
        out = {"n": a.envs, "actor": [], "bare": []}
        for i in range(a.pairs):
            if i % 2 == 0:
                out["actor"].append(actor_slice(a.slice_s))
                out["bare"].append(bare_slice(a.slice_s))
            else:
                out["bare"].append(bare_slice(a.slice_s))
                out["actor"].append(actor_slice(a.slice_s))
        print(json.dumps(out), flush=True)
        if profile is not None:
            print(profile.report(), file=sys.stderr, flush=True)
        while session.tick(stop) is None:
            pass
    finally:
        session.close()
        core.close()
        bare.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
