"""The stepping core and the process loop of a Python actor: the Rust actor's contract
(``actors/src/actor/mod.rs``), over gymnasium environments.

- Nothing is stepped before the first control message. ``paused`` stops stepping at the next
  chunk boundary; ``shutdown`` (or SIGINT/SIGTERM) ends the loop at the next chunk boundary.
- **Random**: each env draws ``k`` uniform actions (shrunk towards the box's centre by a
  log-uniform factor in ``[random_scale_min, 1]`` when that is below 1); ``z = 0``; flag
  random_phase; policy version 0.
- **Policy**: batched over the ``n`` envs, ``z = pi(s) + eps`` clipped to ``[-b, b]`` with
  ``eps ~ N(0, (sigma_expl * unit)^2)``, ``c = D(mu + sigma * z)``; the ``k`` actions run
  open-loop; the chunk carries ``z``, ``c`` and the weights version.
- **Evaluate**: the training envs wait; separate evaluation envs run noise-free episodes, each
  finished one reported with ``evaluation = True``; a newer snapshot restarts unfinished ones.
- Lockstep rounds: all envs reach a chunk boundary together, weights and control are read
  between rounds only, and the learner is woken once per round.
- Random streams are numpy's (``SeedSequence((seed, actor, env, stream, incarnation))``), not
  the Rust actor's ChaCha8 streams: a Python actor is reproducible with itself.
"""

from __future__ import annotations

import logging
import signal
import time

import numpy as np

from acr_actor import wire
from acr_actor.endpoint import Endpoint, LearnerGone, read_run_description
from acr_actor.snapshot import Layout, Snapshot

log = logging.getLogger("acr_actor")

STREAM_TRAIN_ENV, STREAM_TRAIN_NOISE, STREAM_EVAL_ENV = 0, 1, 2


def gym_id(env: str) -> str:
    """``gym:Pusher-v5`` -> ``Pusher-v5``; a bare id stays as it is."""
    return env[4:] if env.startswith("gym:") else env


def make_env(env_id: str, max_episode_steps: int = 0, **make_kwargs):
    """``gymnasium.make`` of the id; an id gymnasium cannot make (unknown, a version it does not
    have, a missing extra such as mujoco) raises :class:`ValueError` with gymnasium's reason in
    one line, the bad input it is."""
    import gymnasium

    kwargs = {"max_episode_steps": int(max_episode_steps)} if max_episode_steps else {}
    kwargs.update(make_kwargs)
    try:
        return gymnasium.make(gym_id(env_id), **kwargs)
    except (gymnasium.error.Error, ImportError) as e:
        reason = " ".join(str(e).split()) or type(e).__name__
        raise ValueError(f"cannot make the gymnasium env `{gym_id(env_id)}`: {reason}") from None


def env_spec(env) -> dict:
    """The sizes a learner needs of a gymnasium env (its ``[gym]`` section)."""
    import gymnasium

    obs, act = env.observation_space, env.action_space
    if not isinstance(act, gymnasium.spaces.Box) or len(act.shape) != 1:
        raise ValueError(f"only a flat Box action space can be an actor's, found {act}")
    if not isinstance(obs, gymnasium.spaces.Box):
        raise ValueError(f"only a Box observation space can be an actor's, found {obs}")
    low = np.asarray(act.low, dtype=np.float32)
    high = np.asarray(act.high, dtype=np.float32)
    if not (np.isfinite(low).all() and np.isfinite(high).all()):
        raise ValueError(f"the action space must be bounded, found low {low}, high {high}")
    spec = env.spec
    steps = spec.max_episode_steps if spec is not None and spec.max_episode_steps else 0
    dt = float(getattr(env.unwrapped, "dt", 0.0) or 0.0)
    return {
        "obs_dim": int(np.prod(obs.shape)),
        "act_low": [float(x) for x in low],
        "act_high": [float(x) for x in high],
        "max_episode_steps": int(steps),
        "dt": dt,
    }


def _obs(x, obs_dim: int) -> np.ndarray:
    o = np.asarray(x, dtype=np.float32).reshape(-1)
    if o.size != obs_dim:
        raise ValueError(f"the env gave an observation of {o.size} values, the run expects obs_dim {obs_dim}")
    return o


class Core:
    """The ``n`` training envs (and the evaluation envs), their episodes and the chunk
    assembly: no IPC, no clock."""

    def __init__(self, desc: dict, n_envs: int, actor_id: int, seed: int, incarnation: int = 0):
        self.layout = Layout.from_description(desc)
        self.layout.validate()
        if self.layout.layout_id() != int(desc["layout_id"]):
            raise ValueError(
                f"the run's snapshots have layout id {int(desc['layout_id']):#018x}, this actor computes {self.layout.layout_id():#018x} for the same layout: it cannot run them (use the acr_actor of the learner's checkout)"
            )
        lay = self.layout
        self.env_name = desc["env"]
        self.max_episode_steps = int(desc.get("max_episode_steps", 0))
        self.n = int(n_envs)
        self.actor_id = int(actor_id)
        self.seed = int(seed)
        self.incarnation = int(incarnation)
        self.expl_noise = float(desc["expl_noise"])
        self.noise_unit = desc["expl_noise_unit"]
        self.random_scale_min = float(desc["random_scale_min"])
        self.dims = wire.Dims(lay.obs_dim, lay.act_dim, lay.latent_dim, lay.k)
        self.k, self.act_dim, self.obs_dim, self.latent_dim = lay.k, lay.act_dim, lay.obs_dim, lay.latent_dim
        self.envs = [make_env(self.env_name, self.max_episode_steps) for _ in range(self.n)]
        spec = env_spec(self.envs[0])
        if spec["obs_dim"] != lay.obs_dim or len(spec["act_low"]) != lay.act_dim:
            raise ValueError(
                f"{self.env_name} has obs_dim {spec['obs_dim']} and act_dim {len(spec['act_low'])}, the learner was configured with {lay.obs_dim} and {lay.act_dim} (its [gym] section)"
            )
        self.act_low = np.asarray(spec["act_low"], dtype=np.float32)
        self.act_high = np.asarray(spec["act_high"], dtype=np.float32)
        self.rngs = [np.random.default_rng(self._seq(e, STREAM_TRAIN_NOISE)) for e in range(self.n)]
        # The policy's inputs and the decoder's, each with the trailing 1 its folded biases
        # read (snapshot.Net); `obs` and `z` are views of all but that column.
        self.obs1 = np.ones((self.n, self.obs_dim + 1), dtype=np.float32)
        self.obs = self.obs1[:, : self.obs_dim]
        self.z1 = np.ones((self.n, self.latent_dim + 1), dtype=np.float32)
        self.z = self.z1[:, : self.latent_dim]
        self.noise = np.empty((self.n, self.latent_dim), dtype=np.float32)
        for e, env in enumerate(self.envs):
            o, _ = env.reset(seed=self._seed(e, STREAM_TRAIN_ENV))
            self.obs[e] = _obs(o, self.obs_dim)
        self.episodes = [self._episode(e, 0) for e in range(self.n)]
        self.started = [1] * self.n
        self.eval_envs = []
        self.eval_episodes = []
        self.eval_started = []
        self.eval_obs = None
        self.dl = self.dims.payload_len()
        # One chunk payload per training env (the contract's float32 layout): a round steps every
        # env into its own, then sends them all in a row, so that the sends run back to back
        # rather than each after MuJoCo has evicted them from the caches (measured: 12-18 us a
        # send between env steps, 3.7 us in a tight loop to another process).
        self.staging = np.zeros((self.n, self.dl), dtype=np.float32)
        self.staging_addresses = [self.staging[e].ctypes.data for e in range(self.n)]  # never moves
        obs, lat, act = self.obs_dim, self.latent_dim, self.act_dim
        r_states = slice(0, (self.k + 1) * obs)
        r_latent = slice(r_states.stop, r_states.stop + lat)
        r_actions = slice(r_latent.stop, r_latent.stop + self.k * act)
        r_rewards = slice(r_actions.stop, r_actions.stop + self.k)
        # Per env: (payload, states [k + 1, obs], rewards), views of `staging`.
        self.payloads = [(st, st[r_states].reshape(self.k + 1, obs), st[r_rewards]) for st in self.staging]
        # The same fields over all envs at once ([n, ...] views, row stride one payload), so
        # that what is per round rather than per step is one numpy call, not one per env.
        self.all_first = self.staging[:, :obs]
        self.all_last = self.staging[:, self.k * obs : (self.k + 1) * obs]
        self.all_latent = self.staging[:, r_latent]
        self.all_actions = self.staging[:, r_actions]
        self.all_rewards = self.staging[:, r_rewards]
        self.stats = {"train_steps": 0, "eval_steps": 0, "chunks": 0, "train_episodes": 0, "eval_episodes": 0}

    def _seq(self, e: int, stream: int):
        return np.random.SeedSequence((self.seed, self.actor_id, e, stream, self.incarnation))

    def _seed(self, e: int, stream: int) -> int:
        return int(self._seq(e, stream).generate_state(1, np.uint32)[0])

    def _episode(self, e: int, j: int) -> dict:
        return {"id": j * self.n + e, "chunk_idx": 0, "ret": 0.0, "length": 0, "version": 0}

    def check_snapshot(self, snap: Snapshot) -> None:
        """The checks the header cannot make: the body's bounds against the env's."""
        if not (np.array_equal(snap.act_low, self.act_low) and np.array_equal(snap.act_high, self.act_high)):
            raise ValueError(
                f"expected the action bounds of {self.env_name} (low {self.act_low.tolist()}, high {self.act_high.tolist()}), found low {snap.act_low.tolist()}, high {snap.act_high.tolist()}"
            )

    def random_chunks(self) -> np.ndarray:
        out = np.empty((self.n, self.k, self.act_dim), dtype=np.float32)
        for e, rng in enumerate(self.rngs):
            c = rng.uniform(self.act_low, self.act_high, size=(self.k, self.act_dim)).astype(np.float32)
            if self.random_scale_min < 1.0:
                f = np.float32(np.exp(rng.uniform(np.log(self.random_scale_min), 0.0)))
                mid = np.float32(0.5) * (self.act_low + self.act_high)
                c = np.clip(mid + f * (c - mid), self.act_low, self.act_high)
            out[e] = c
        return out

    def train_round(self, endpoint, snap: Snapshot | None) -> None:
        """One chunk per training env (random when ``snap`` is None), sent, reported, reset."""
        if snap is None:
            chunks = self.random_chunks()
            zs = np.zeros((self.n, self.latent_dim), dtype=np.float32)
            flags, version = wire.FLAG_RANDOM_PHASE, 0
        else:
            z, noise = self.z, self.noise
            snap.policy_into(self.obs1, z)
            for e, rng in enumerate(self.rngs):
                rng.standard_normal(dtype=np.float32, out=noise[e])
            if self.layout.stochastic:
                # A squashed Gaussian head explores by its own draw (no noise of the actor's).
                snap.sample_into(z, noise)
            else:
                noise *= np.float32(self.expl_noise * (float(snap.b) if self.noise_unit == "b" else 1.0))
                z += noise
                np.maximum(z, snap.neg_b, out=z)
                np.minimum(z, snap.b, out=z)
            zs = z
            chunks = snap.decode1(self.z1, self.obs)
            flags, version = 0, snap.version
        endpoint.begin_round()
        k = self.k
        self.all_first[:] = self.obs
        self.all_latent[:] = zs
        self.all_actions[:] = chunks.reshape(self.n, -1)
        outcomes = []
        for e, env in enumerate(self.envs):
            _, states, rewards = self.payloads[e]
            chunk = chunks[e]
            k_exec, terminated, truncated = k, False, False
            for i in range(k):
                o, r, term, trunc, _ = env.step(chunk[i])
                states[i + 1] = o  # a wrong size fails here (checked against obs_dim at reset)
                rewards[i] = r
                if term or trunc:
                    terminated, truncated = bool(term), bool(trunc) and not term
                    k_exec = i + 1
                    break
            if k_exec < k:
                # The contract's padding of a chunk cut short: zero states and rewards after it.
                states[k_exec + 1 :] = 0.0
                rewards[k_exec:] = 0.0
            outcomes.append((k_exec, terminated, truncated))
        # The next observations (an env whose episode ended is reset below); the f32 rewards as
        # sent (zeros past k_exec), summed in f64 as the Rust actor does (numpy adds fewer than
        # 8 values in order; from 8 on, pairwise: the last bits of an f64 may differ).
        self.obs[:] = self.all_last
        returns = self.all_rewards.sum(axis=1, dtype=np.float64).tolist()
        for e, (k_exec, terminated, truncated) in enumerate(outcomes):
            payload = self.payloads[e][0]
            f = flags | (wire.FLAG_TERMINATED if terminated else 0) | (wire.FLAG_TRUNCATED if truncated else 0)
            ep = self.episodes[e]
            endpoint.send_chunk(payload, env_idx=e, episode_id=ep["id"], chunk_idx=ep["chunk_idx"], policy_version=version,
                                k_executed=k_exec, flags=f, payload_address=self.staging_addresses[e])
            ep["ret"] += returns[e]
            ep["length"] += k_exec
            ep["chunk_idx"] += 1
            ep["version"] = version
            self.stats["chunks"] += 1
            self.stats["train_steps"] += k_exec
        for e, (k_exec, terminated, truncated) in enumerate(outcomes):
            if not (terminated or truncated):
                continue
            ep = self.episodes[e]
            endpoint.send_report(env_idx=e, episode_id=ep["id"], policy_version=ep["version"],
                                 episode_return=ep["ret"], length=ep["length"], evaluation=False)
            self.stats["train_episodes"] += 1
            o, _ = self.envs[e].reset()
            self.obs[e] = _obs(o, self.obs_dim)
            self.episodes[e] = self._episode(e, self.started[e])
            self.episodes[e]["version"] = version
            self.started[e] += 1
        endpoint.end_round()

    def drop_eval_episodes(self) -> None:
        self.eval_episodes = [None] * len(self.eval_envs)

    def eval_round(self, endpoint, snap: Snapshot) -> None:
        """One noise-free chunk per evaluation env; a report for each episode that ends."""
        if not self.eval_envs:
            self.eval_envs = [make_env(self.env_name, self.max_episode_steps) for _ in range(self.n)]
            self.eval_episodes = [None] * self.n
            self.eval_started = [0] * self.n
            self.eval_seeded = [False] * self.n
            self.eval_obs1 = np.ones((self.n, self.obs_dim + 1), dtype=np.float32)
            self.eval_obs = self.eval_obs1[:, : self.obs_dim]
            self.eval_z1 = np.ones((self.n, self.latent_dim + 1), dtype=np.float32)
        for e, env in enumerate(self.eval_envs):
            ep = self.eval_episodes[e]
            if ep is not None and ep["version"] != snap.version:
                ep = None
            if ep is None:
                seed = None if self.eval_seeded[e] else self._seed(e, STREAM_EVAL_ENV)
                self.eval_seeded[e] = True
                o, _ = env.reset(seed=seed)
                self.eval_obs[e] = _obs(o, self.obs_dim)
                ep = {"id": self.eval_started[e] * self.n + e, "chunk_idx": 0, "ret": 0.0, "length": 0, "version": snap.version}
                self.eval_started[e] += 1
                self.eval_episodes[e] = ep
        snap.policy_into(self.eval_obs1, self.eval_z1[:, : self.latent_dim])
        chunks = snap.decode1(self.eval_z1, self.eval_obs)
        endpoint.begin_round()
        for e, env in enumerate(self.eval_envs):
            ep = self.eval_episodes[e]
            ended = False
            for i in range(self.k):
                o, r, term, trunc, _ = env.step(chunks[e, i])
                self.eval_obs[e] = _obs(o, self.obs_dim)
                ep["ret"] += float(r)
                ep["length"] += 1
                self.stats["eval_steps"] += 1
                if term or trunc:
                    ended = True
                    break
            ep["chunk_idx"] += 1
            if ended:
                endpoint.send_report(env_idx=e, episode_id=ep["id"], policy_version=ep["version"],
                                     episode_return=ep["ret"], length=ep["length"], evaluation=True)
                self.stats["eval_episodes"] += 1
                self.eval_episodes[e] = None
        endpoint.end_round()

    def close(self) -> None:
        for env in self.envs + self.eval_envs:
            env.close()


class _Stop:
    """SIGINT/SIGTERM as a flag, looked at between rounds."""

    def __init__(self):
        self.set = False
        signal.signal(signal.SIGINT, self._handler)
        signal.signal(signal.SIGTERM, self._handler)

    def _handler(self, signum, frame):  # noqa: ARG002
        self.set = True


class Session:
    """One connection to the learner: the endpoint, the newest control state and snapshot.
    :meth:`tick` is one pass of the actor's loop; :func:`serve` repeats it (and so does the
    benchmark, between its bare-env slices, so that it measures the loop the actor runs)."""

    def __init__(self, desc: dict, core: Core, run_id: str, actor_id: int, connect_timeout_s: float):
        lay = core.layout
        self.core = core
        self.endpoint = Endpoint(run_id, actor_id, core.dims, lay.layout_id(), len(lay), connect_timeout_s=connect_timeout_s,
                                 learner_grace_s=float(desc.get("connect_timeout_s", 30.0)))
        log.info("actor %d connected to run %s: %s, %d envs, dims %s; waiting for control", actor_id, run_id, core.env_name,
                 core.n, core.dims.as_tuple())
        self.control = None
        self.snap = None
        self.last_liveness = time.monotonic()
        self.waiting_logged = False

    def _receive(self) -> None:
        endpoint, core = self.endpoint, self.core
        c = endpoint.try_recv_control()
        if c is not None:
            old = self.control
            if old is None or (old["phase"], old["paused"]) != (c["phase"], c["paused"]):
                log.info("control: seq %d, phase %s, paused %s, shutdown %s", c["seq"], wire.PHASE_NAMES[c["phase"]],
                         c["paused"], c["shutdown"])
            self.control = c
        w = endpoint.try_recv_weights()
        if w is not None:
            header, values = w
            try:
                candidate = Snapshot(core.layout, values, header.weights_version)
                if candidate.b != np.float32(header.b):
                    raise ValueError(f"expected b in the snapshot body equal to the header's {header.b}, found {candidate.b}")
                core.check_snapshot(candidate)
                self.snap = candidate
                self.waiting_logged = False
            except ValueError as e:
                log.error("refused weights snapshot version %d: %s; keeping version %d", header.weights_version, e,
                          0 if self.snap is None else self.snap.version)

    def tick(self, stop: "_Stop") -> str | None:
        """Reads control and weights, then acts one round (or waits up to 0.1 s when there is
        nothing to do). Returns ``"signal"`` or ``"learner"`` when the session is over, else
        None; raises :class:`LearnerGone`."""
        if stop.set:
            log.info("signal received; stopping at a chunk boundary")
            return "signal"
        self._receive()
        endpoint, core, control, snap = self.endpoint, self.core, self.control, self.snap
        if control is None:
            endpoint.wait(0.1)
            return None
        if control["shutdown"]:
            log.info("shutdown requested by the learner")
            return "learner"
        if control["phase"] != wire.PHASE_EVALUATE:
            core.drop_eval_episodes()
        if control["paused"]:
            endpoint.wait(0.1)
            return None
        phase = control["phase"]
        if phase == wire.PHASE_RANDOM:
            core.train_round(endpoint, None)
        elif snap is None:
            if not self.waiting_logged:
                log.info("phase %s: waiting for a weights snapshot", wire.PHASE_NAMES[phase])
                self.waiting_logged = True
            endpoint.wait(0.1)
            return None
        elif phase == wire.PHASE_POLICY:
            core.train_round(endpoint, snap)
        else:
            core.eval_round(endpoint, snap)
        now = time.monotonic()
        if now - self.last_liveness >= 0.5:
            self.last_liveness = now
            endpoint.check_learner()
        return None

    def close(self) -> None:
        self.endpoint.close()


def serve(desc: dict, core: Core, run_id: str, actor_id: int, stop: _Stop, connect_timeout_s: float) -> str:
    """One connection to the learner: acts as its control says until shutdown or a signal.
    Returns ``"learner"`` or ``"signal"``; raises :class:`LearnerGone`."""
    session = Session(desc, core, run_id, actor_id, connect_timeout_s)
    start = time.monotonic()
    try:
        while True:
            why = session.tick(stop)
            if why is not None:
                break
    finally:
        session.close()
    secs = max(time.monotonic() - start, 1e-9)
    s = core.stats
    log.info("actor stopped: %d chunks, %d train steps, %d eval steps, %d train episodes, %d eval episodes, %.2f s, %.0f train steps/s",
             s["chunks"], s["train_steps"], s["eval_steps"], s["train_episodes"], s["eval_episodes"], secs, s["train_steps"] / secs)
    return why


def run(run_id: str, n_envs: int, actor_id=None, seed=None, incarnation: int = 0, env=None,
        connect_timeout_s: float = 30.0, reconnect_timeout_s: float = 0.0) -> int:
    """The process: reads the run description, builds the envs, serves the learner. Returns the
    exit status (0 shutdown or signal, 1 the learner lost for good: a failed run)."""
    from acr_actor.endpoint import free_actor_id

    wire.check_run_id(run_id)
    stop = _Stop()
    desc = read_run_description(run_id, connect_timeout_s)
    if env is not None and gym_id(env) != gym_id(desc["env"]):
        raise ValueError(f"--env {env}: the learner of run {run_id} trains {desc['env']}")
    if not desc["env"].startswith("gym:"):
        raise ValueError(
            f"run {run_id} trains the built-in task {desc['env']}: start Rust actors for it (`actor --env {desc['env']} -n N`); Python actors serve runs with run.env = \"gym:<id>\""
        )
    if actor_id is None:
        actor_id = free_actor_id(run_id)
    seed = int(desc["seed"]) if seed is None else int(seed)
    core = Core(desc, n_envs, actor_id, seed, incarnation)
    timeout = connect_timeout_s
    reconnects = 0
    try:
        while True:
            try:
                serve(desc, core, run_id, actor_id, stop, timeout)
                return 0
            except LearnerGone as e:
                if reconnect_timeout_s <= 0:
                    log.error("%s", e)
                    return 1
                log.warning("%s; waiting up to %.0f s for a learner of run %s to come back", e, reconnect_timeout_s, run_id)
                reconnects += 1
                core.close()
                core = Core(desc, n_envs, actor_id, seed, (1 << 62) | (incarnation << 20) | reconnects)
                timeout = reconnect_timeout_s
    finally:
        core.close()
