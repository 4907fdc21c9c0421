#!/usr/bin/env bash
# The README's main command: a real ACR-TD3 training run on the default task with its two local
# actor processes (deploy/configs/quickstart.toml), on a fresh machine with nothing done first.
# Extra arguments go to the learner (e.g. `--set run.seed=3`).
#
# At the end it puts the run's final evaluation return next to the zero-action policy's return
# on the same task, measured here by the actor's rollout check mode. Earlier runs are kept: the
# run goes to runs/<name>, or runs/<name>-2, -3, … when that folder is taken.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

deploy/setup.sh
cargo build --release --bins
config=deploy/configs/quickstart.toml
# The resolved config, once (its note on the replay buffers' memory is the learner's to say
# again when it starts; a config it refuses is refused here with the learner's own message).
resolved=$(target/release/learner --config "$config" "$@" --check 2>/dev/null) || target/release/learner --config "$config" "$@" --check >/dev/null
env=$(sed -n 's/^env = "\(.*\)"$/\1/p' <<<"$resolved")
run=$(sed -n 's/^name = "\(.*\)"$/\1/p' <<<"$resolved")
run_dir="runs/$run"
n=2
while [ -e "$run_dir" ]; do run_dir="runs/$run-$n"; n=$((n + 1)); done
[ "$run_dir" = "runs/$run" ] || echo "runs/$run holds an earlier run (kept): this one goes to $run_dir" >&2
status=0
target/release/learner --config "$config" --run-dir "$run_dir" "$@" || status=$?
zero=$(target/release/actor --env "$env" --rollout zero --episodes 10 --seed 12345)
python3 - "$run_dir" "$zero" <<'PY'
import json, sys
run_dir, zero = sys.argv[1], json.loads(sys.argv[2])
baseline = (f"zero-action policy on {zero['env']}: {zero['mean_return']:.2f} ± "
            f"{zero['std_return']:.2f} over {zero['episodes']} episodes")
print(f"\nrun folder: {run_dir} (metrics.jsonl, config.toml, summary.json)")
try:
    summary = json.load(open(f"{run_dir}/summary.json"))
except (OSError, ValueError) as e:
    sys.exit(f"no summary of the run ({e}): it stopped before writing one; {baseline}")
evals = summary.get("eval_returns") or []
if not evals:
    print(f"no evaluation finished: the run stopped at {summary.get('env_steps', 0)} env steps, "
          f"before its first; `learner --resume {run_dir}` continues it. {baseline}")
    sys.exit(0)
print(f"evaluation returns over the run: {', '.join(f'{r:.2f}' for r in evals)}")
print(f"final evaluation return: {evals[-1]:.2f}   {baseline}")
print(f"next: target/release/learner eval {run_dir}   |   target/release/learner export {run_dir} -o policy.safetensors"
      f"   |   tensorboard --logdir {run_dir}/tb")
PY
exit "$status"
