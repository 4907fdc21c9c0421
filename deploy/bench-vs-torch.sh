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
# layers, 1 head, L1 pairwise loss); and, from the same `td3_update` run, DDPG's b100 and SAC's
# b100 and b256 on-CPU ms against `torch_bench.py ddpg 1 100`, `sac 1 100` and `sac 1 256`
# (PyTorch's median wall time, one thread). Prints each round and the median ratio ours / PyTorch.
# The peers' venv comes from ../shared/peers/setup.sh (PEERS_VENV overrides where it goes).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
rounds=${1:-3}
peers=${PEERS_DIR:-../shared/peers}
venv=$(bash "$peers/setup.sh" ${PEERS_VENV:-} | tail -1)
cargo bench -p learner --bench td3_update --bench acr_update --no-run 2>/dev/null
bin() { ls -t "${CARGO_TARGET_DIR:-target}"/release/deps/"$1"-* | grep -v '\.d$' | head -1; }
td3=$(bin td3_update); acr=$(bin acr_update)
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
field() { python3 -c "import json,sys; print(json.loads(sys.stdin.read().strip().splitlines()[-1])['$1'])"; }
torch_ms() { grep -o "$1=[0-9.]*" | head -1 | cut -d= -f2; }
: > /tmp/bench-vs-torch.$$
for r in $(seq 1 "$rounds"); do
  ours=$("$td3" --bench | grep '^{')
  ours_td3=$(echo "$ours" | field b100_cpu_ms)
  ours_ddpg=$(echo "$ours" | field ddpg_b100_cpu_ms)
  ours_sac=$(echo "$ours" | field sac_b100_cpu_ms)
  ours_sac256=$(echo "$ours" | field sac_b256_cpu_ms)
  torch_td3=$("$venv/bin/python" "$peers/torch_bench.py" td3 1 100 1000 | torch_ms pair_median_ms)
  torch_ddpg=$("$venv/bin/python" "$peers/torch_bench.py" ddpg 1 100 1000 | torch_ms median_ms)
  torch_sac=$("$venv/bin/python" "$peers/torch_bench.py" sac 1 100 1000 | torch_ms median_ms)
  torch_sac256=$("$venv/bin/python" "$peers/torch_bench.py" sac 1 256 500 | torch_ms median_ms)
  ours_acr=$("$acr" --bench | grep '^{' | field k4_b100_ms)
  torch_tf=$("$venv/bin/python" "$peers/torch_bench.py" tf 1 100 500 | torch_ms median_ms)
  echo "round $r: td3 b100 ours $ours_td3 ms, torch $torch_td3 ms; acr k4 b100 ours $ours_acr ms, torch transformer $torch_tf ms; ddpg b100 ours $ours_ddpg ms, torch $torch_ddpg ms; sac b100 ours $ours_sac ms, torch $torch_sac ms; sac b256 ours $ours_sac256 ms, torch $torch_sac256 ms"
  echo "$ours_td3 $torch_td3 $ours_acr $torch_tf $ours_ddpg $torch_ddpg $ours_sac $torch_sac $ours_sac256 $torch_sac256" >> /tmp/bench-vs-torch.$$
done
python3 - /tmp/bench-vs-torch.$$ <<'PY'
import json, statistics, sys
rows = [list(map(float, l.split())) for l in open(sys.argv[1]) if l.strip()]
td3 = statistics.median(r[0] / r[1] for r in rows)
acr = statistics.median(r[2] / r[3] for r in rows)
ddpg = statistics.median(r[4] / r[5] for r in rows)
sac = statistics.median(r[6] / r[7] for r in rows)
sac256 = statistics.median(r[8] / r[9] for r in rows)
print(f"median ours / PyTorch: td3 update b100 {td3:.3f}, acr encoder + model step k4 b100 {acr:.3f}, "
      f"ddpg b100 {ddpg:.3f}, sac b100 {sac:.3f}, sac b256 {sac256:.3f} ({len(rows)} rounds)")
print(json.dumps({"bench": "vs_torch", "td3_b100_ratio": round(td3, 3), "acr_k4_b100_ratio": round(acr, 3),
                  "ddpg_b100_ratio": round(ddpg, 3), "sac_b100_ratio": round(sac, 3), "sac_b256_ratio": round(sac256, 3),
                  "rounds": len(rows)}))
PY
rm -f /tmp/bench-vs-torch.$$
