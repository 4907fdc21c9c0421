#!/usr/bin/env bash
# Our one-thread update steps against PyTorch's at the same shapes, alternating in one session
# (the speed targets of ARCHITECTURE.md are these ratios; the machine is shared, so only ratios
# measured minutes apart mean anything).
#
#   deploy/bench-vs-torch.sh [ROUNDS]
#
# Each round runs, in turn: `td3_update` (our b100 on-CPU ms) and `torch_bench.py td3 1 100`
# (the official TD3 update's pair median: the mean of a critic-only and a critic+actor step,
# which is what our figure averages too); then `acr_update` (our k 4 encoder + model step) and
# `torch_bench.py tf 1 100` (PyTorch's Transformer encoder step, k 4, width 128, FF 512, 2
# layers, 1 head, L1 pairwise loss). Prints each round and the median ratio ours / PyTorch.
# The peers' venv comes from ../shared/peers/setup.sh (PEERS_VENV overrides where it goes).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
rounds=${1:-3}
peers=${PEERS_DIR:-../shared/peers}
venv=$(bash "$peers/setup.sh" ${PEERS_VENV:-} | tail -1)
cargo bench -p learner --bench td3_update --bench acr_update --no-run 2>/dev/null
bin() { ls -t target/release/deps/"$1"-* | grep -v '\.d$' | head -1; }
td3=$(bin td3_update); acr=$(bin acr_update)
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
field() { python3 -c "import json,sys; print(json.loads(sys.stdin.read().strip().splitlines()[-1])['$1'])"; }
torch_ms() { grep -o "$1=[0-9.]*" | head -1 | cut -d= -f2; }
: > /tmp/bench-vs-torch.$$
for r in $(seq 1 "$rounds"); do
  ours_td3=$("$td3" --bench | grep '^{' | field b100_cpu_ms)
  torch_td3=$("$venv/bin/python" "$peers/torch_bench.py" td3 1 100 1000 | torch_ms pair_median_ms)
  ours_acr=$("$acr" --bench | grep '^{' | field k4_b100_ms)
  torch_tf=$("$venv/bin/python" "$peers/torch_bench.py" tf 1 100 500 | torch_ms median_ms)
  echo "round $r: td3 b100 ours $ours_td3 ms, torch $torch_td3 ms; acr k4 b100 ours $ours_acr ms, torch transformer $torch_tf ms"
  echo "$ours_td3 $torch_td3 $ours_acr $torch_tf" >> /tmp/bench-vs-torch.$$
done
python3 - /tmp/bench-vs-torch.$$ <<'PY'
import json, statistics, sys
rows = [list(map(float, l.split())) for l in open(sys.argv[1]) if l.strip()]
td3 = statistics.median(r[0] / r[1] for r in rows)
acr = statistics.median(r[2] / r[3] for r in rows)
print(f"median ours / PyTorch: td3 update b100 {td3:.3f}, acr encoder + model step k4 b100 {acr:.3f} ({len(rows)} rounds)")
print(json.dumps({"bench": "vs_torch", "td3_b100_ratio": round(td3, 3), "acr_k4_b100_ratio": round(acr, 3), "rounds": len(rows)}))
PY
rm -f /tmp/bench-vs-torch.$$
