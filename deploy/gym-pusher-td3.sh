#!/usr/bin/env bash
# TD3 through the service on gymnasium's Pusher-v5 (one Python actor, the learner in
# Rust) against the official-style PyTorch TD3 loop (shared/peers/td3_gym.py) on the same env at
# the same budget, seed by seed: issue 20's learning check.
#
#   deploy/gym-pusher-td3.sh OUT_DIR [SEEDS...]        # default seeds 0 1 2
#
# Both: 30 000 env steps, the first 5 000 uniformly random, one update per env step after them,
# batch 100, 256-unit MLPs, exploration noise 0.1, the final return the mean of 10 noise-free
# episodes. Ours evaluates every 5 000 steps (the last at 30 000); the peer once, at the end.
# Environment: ACR_GYM_PYTHON (an interpreter with iceoryx2, numpy and gymnasium[mujoco]; default
# deploy/python-env.sh's), ACR_PEERS_PYTHON (one with torch and gymnasium[mujoco]; default
# shared/peers/setup.sh's), ACR_PEERS_DIR (default ../shared/peers beside this checkout).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
out=${1:?usage: deploy/gym-pusher-td3.sh OUT_DIR [SEEDS...]}
shift
seeds=("$@")
[ ${#seeds[@]} -gt 0 ] || seeds=(0 1 2)
peers=${ACR_PEERS_DIR:-$PWD/../shared/peers}
gym_python=${ACR_GYM_PYTHON:-$(bash deploy/python-env.sh)/bin/python}
peers_python=${ACR_PEERS_PYTHON:-$(bash "$peers/setup.sh")/bin/python}
mkdir -p "$out"
for seed in "${seeds[@]}"; do
  if [ ! -f "$out/ours-seed$seed/summary.json" ]; then
    rm -rf "$out/ours-seed$seed"
    PYTHONPATH=$PWD/python/acr_actor target/release/learner --config deploy/configs/gym-pusher.toml \
      --run-dir "$out/ours-seed$seed" \
      --set run.name="gym-pusher-td3-$seed" --set run.seed=$seed --set run.representation='"identity"' \
      --set run.total_env_steps=30000 --set schedule.random_chunks=5000 --set schedule.eval_interval=5000 \
      --set actors.processes=1 --set gym.python="\"$gym_python\"" 2> "$out/ours-seed$seed.log"
  fi
  if [ ! -s "$out/peer-seed$seed.json" ]; then
    OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 "$peers_python" "$peers/td3_gym.py" Pusher-v5 30000 5000 1 "$seed" 100 \
      > "$out/peer-seed$seed.json.tmp"
    mv "$out/peer-seed$seed.json.tmp" "$out/peer-seed$seed.json"
  fi
done
python3 - "$out" "${seeds[@]}" <<'PY'
import json, statistics, sys
out, seeds = sys.argv[1], sys.argv[2:]
rows = []
for s in seeds:
    ours = json.load(open(f"{out}/ours-seed{s}/summary.json"))
    peer = json.loads(open(f"{out}/peer-seed{s}.json").read().strip().splitlines()[-1])
    rows.append((s, ours["eval_returns"][-1], ours["env_steps"], ours["wall_s"], peer["eval_return"], peer["learn_steps_per_s"]))
ours = [r[1] for r in rows]; peer = [r[4] for r in rows]
sd = lambda xs: statistics.pstdev(xs) if len(xs) > 1 else 0.0
summary = {"seeds": [int(s) for s in seeds], "ours_final": ours, "peer_final": peer,
           "ours_mean": statistics.mean(ours), "ours_std": sd(ours), "peer_mean": statistics.mean(peer), "peer_std": sd(peer),
           "ours_wall_s": [r[3] for r in rows], "peer_learn_steps_per_s": [r[5] for r in rows]}
json.dump(summary, open(f"{out}/summary.json", "w"), indent=1)
print(json.dumps(summary))
PY
