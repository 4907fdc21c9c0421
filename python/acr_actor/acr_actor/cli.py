"""``python -m acr_actor``: join a run, print an env's ``[gym]`` section, or evaluate a policy.

    python -m acr_actor --run-id RUN [-n N] [--actor-id I] [--seed S]
    python -m acr_actor spec ENV_ID
    python -m acr_actor eval --env gym:ENV_ID --policy FILE [--episodes N] [--seed S] [--video out.gif]
    python -m acr_actor render REC.json -o out.gif      # what `actor --policy F --record REC.json` recorded

Joining a run: the learner (``run.env = "gym:<id>"``) must be up; the actor reads the run
description (task, layout, acting settings, seed) from it, takes the lowest free actor id unless
given one, and exits by the system's scheme (``protocol::exit``): 0 at the learner's shutdown or
at SIGINT/SIGTERM, 2 on bad input (bad arguments, an unknown env id, a foreign layout or protocol;
a one-line message on stderr), 1 for a failed run (no learner answered within
``--connect-timeout-s``, or the learner was lost for good).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time

import numpy as np

# The system's exit statuses (protocol/src/exit.rs): 0 success or a clean stop, 1 a failed run,
# 2 bad input (argparse's own status for bad arguments, too). An uncaught exception exits 1.
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2


def _join_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m acr_actor",
        description="A gymnasium actor of an ACR learner's run.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="other commands:\n"
        "  python -m acr_actor spec ENV_ID          print the [gym] section of a learner config for ENV_ID\n"
        "  python -m acr_actor eval --env gym:ENV_ID --policy FILE [--episodes N] [--video out.gif]\n"
        "                                           run an exported policy noise-free; one JSON line\n"
        "  python -m acr_actor render REC.json -o out.gif\n"
        "                                           draw what `actor --policy F --record REC.json` recorded\n"
        "each takes --help; python/README.md has the whole front door\n\n"
        "exit status: 0 at the learner's shutdown or SIGINT/SIGTERM (and for a command that succeeded);\n"
        "2 bad input (bad arguments, an unknown env id, a foreign layout; one line on stderr);\n"
        "1 a failed run (no learner within --connect-timeout-s, or the learner gone for good)",
    )
    p.add_argument("--run-id", required=True, help="the learner's run.name")
    p.add_argument("-n", "--envs", type=int, default=1, help="environments stepped in lockstep (default 1)")
    p.add_argument("--actor-id", type=int, default=None, help="default: the lowest free id")
    p.add_argument("--seed", type=int, default=None, help="default: the run's seed")
    p.add_argument("--env", default=None, help="checked against the run's env when given")
    p.add_argument("--incarnation", type=int, default=0, help="a fresh seed stream per restart (the learner sets it)")
    p.add_argument("--connect-timeout-s", type=float, default=30.0)
    p.add_argument("--reconnect-timeout-s", type=float, default=600.0,
                   help="after the learner is lost: how long to wait for a resumed one (default 600, the Rust "
                   "actor's; 0: exit 1 at once)")
    p.add_argument("--log", default="info", help="log level (debug, info, warning, error)")
    return p


def _spec(argv) -> int:
    p = argparse.ArgumentParser(prog="python -m acr_actor spec", description="Print the [gym] section of a learner config for ENV_ID.")
    p.add_argument("env_id")
    p.add_argument("--python", default=sys.executable, help="the interpreter the learner starts actors with")
    a = p.parse_args(argv)
    from acr_actor.actor import env_spec, gym_id, make_env

    env = make_env(a.env_id)
    s = env_spec(env)
    env.close()
    fmt = lambda xs: "[" + ", ".join(repr(float(x)) for x in xs) + "]"  # noqa: E731
    print(f'# run.env = "gym:{gym_id(a.env_id)}"')
    print("[gym]")
    print(f"obs_dim = {s['obs_dim']}")
    print(f"act_low = {fmt(s['act_low'])}")
    print(f"act_high = {fmt(s['act_high'])}")
    print(f"max_episode_steps = {s['max_episode_steps']}")
    print(f"dt = {s['dt']!r}")
    print(f"python = {json.dumps(a.python)}")
    return 0


def _eval(argv) -> int:
    p = argparse.ArgumentParser(prog="python -m acr_actor eval", description="Run a `learner export` policy noise-free on a gymnasium env; one JSON line.")
    p.add_argument("--env", required=True)
    p.add_argument("--policy", required=True)
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--video", default=None, help="also draw the episodes to a .gif, .png (first frame) or .mp4")
    p.add_argument("--width", type=int, default=480)
    p.add_argument("--height", type=int, default=360)
    a = p.parse_args(argv)
    if a.episodes < 1:
        raise ValueError(f"--episodes: expected at least 1, found {a.episodes}")
    frames = []
    if a.video:
        from acr_actor.render import setup_gl

        setup_gl()
    import acr_policy

    from acr_actor.actor import gym_id, make_env

    policy = acr_policy.load(a.policy)
    task = policy.task or ""
    if task and gym_id(task) != gym_id(a.env):
        raise ValueError(f"the policy was trained on {task}, not {a.env}")
    if a.video:
        env = make_env(a.env, render_mode="rgb_array", width=a.width, height=a.height)
    else:
        env = make_env(a.env)
    returns, lengths, steps = [], [], 0
    start = time.monotonic()
    for ep in range(a.episodes):
        obs, _ = env.reset(seed=a.seed if ep == 0 else None)
        if a.video:
            frames.append(env.render())
        ret, length, done = 0.0, 0, False
        while not done:
            for action in policy.act(np.asarray(obs, dtype=np.float32).reshape(-1)):
                obs, r, term, trunc, _ = env.step(action)
                if a.video:
                    frames.append(env.render())
                ret += float(r)
                length += 1
                steps += 1
                if term or trunc:
                    done = True
                    break
        returns.append(ret)
        lengths.append(length)
    secs = max(time.monotonic() - start, 1e-9)
    line = {
        "env": a.env, "policy": a.policy, "episodes": a.episodes, "seed": a.seed,
        "mean_return": float(np.mean(returns)), "std_return": float(np.std(returns)),
        "mean_episode_length": float(np.mean(lengths)), "env_steps_per_second": steps / secs,
        "returns": returns, "lengths": lengths,
    }
    if a.video:
        from acr_actor.render import write_video

        fps = float(env.metadata.get("render_fps") or 25)
        line["video"] = write_video(frames, a.video, fps)
    env.close()
    print(json.dumps(line))
    return 0


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        if argv[:1] == ["spec"]:
            return _spec(argv[1:])
        if argv[:1] == ["eval"]:
            return _eval(argv[1:])
        if argv[:1] == ["render"]:
            from acr_actor.render import render_main

            return render_main(argv[1:])
        a = _join_parser().parse_args(argv)
        logging.basicConfig(level=getattr(logging, a.log.upper(), logging.INFO), stream=sys.stderr,
                            format="%(asctime)s %(levelname)s acr_actor: %(message)s")
        if not 1 <= a.envs <= 1024:
            raise ValueError(f"-n: expected 1..=1024 environments, found {a.envs}")
        if a.connect_timeout_s <= 0:
            raise ValueError("--connect-timeout-s: expected more than 0 seconds")
        from acr_actor.actor import run

        return run(a.run_id, a.envs, actor_id=a.actor_id, seed=a.seed, incarnation=a.incarnation, env=a.env,
                   connect_timeout_s=a.connect_timeout_s, reconnect_timeout_s=a.reconnect_timeout_s)
    except TimeoutError as e:
        # No learner answered in time: the input may be right and the learner not up (yet).
        print(f"acr_actor: {e}", file=sys.stderr)
        return EXIT_FAILED
    except (ValueError, RuntimeError, OSError, KeyError) as e:
        print(f"acr_actor: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except Exception as e:  # noqa: BLE001 - an env's or the binding's own error, said in one line
        if type(e).__name__ in ("ActorIdTaken", "RenderError"):
            print(f"acr_actor: {e}", file=sys.stderr)
            return EXIT_BAD_INPUT
        raise
