#!/usr/bin/env bash
# A training run with every actor behind the Zenoh bridge against the same run with the same
# actors local (issue 17: at least 90 % of the env steps/s). Not a test: run it by hand.
#
#   deploy/bridge-train-bench.sh OUT_DIR [REPEATS]          # default 2 repeats of each, alternating
#
# The run: deploy/configs/quickstart.toml (ACR-TD3 on ReacherVertical, the paper's network sizes)
# shortened to 40k env steps (10k random, 500 pre-training steps each, no evaluation before the
# end), with no actor of its own (actors.processes 0) and two hand-started actors of one env
# each: `local`, both on the learner's host; `bridge`, both in iceoryx2 namespace "far"
# (ACR_IOX_NAMESPACE) behind `bridge actor-host`, joined over loopback TCP to `bridge
# learner-host`. The figure is the median of the learner's SPS (env steps per second) over stage 2's
# metrics lines (env_steps > 12000). Writes OUT_DIR/<mode>-<i>/ (run folder and logs) and
# OUT_DIR/report.md; prints the report.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
out=${1:?usage: deploy/bridge-train-bench.sh OUT_DIR [REPEATS]}
repeats=${2:-2}
mkdir -p "$out"
bin=target/release
for b in learner actor bridge; do
  [ -x "$bin/$b" ] || { echo "error: $bin/$b is missing: cargo build --release --workspace --bins" >&2; exit 2; }
done

one() { # mode index
  local mode=$1 i=$2 dir="$out/$1-$2" name="bbench-$$-$1-$2" port
  rm -rf "$dir"; mkdir -p "$dir"
  port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')
  "$bin/learner" --config deploy/configs/quickstart.toml --run-dir "$dir/run" --set run.name="\"$name\"" \
    --set actors.processes=0 --set run.total_env_steps=40000 --set schedule.random_chunks=2500 \
    --set acr.pretrain_encoder_steps=500 --set acr.pretrain_decoder_steps=500 \
    --set schedule.eval_interval=1000000 --set schedule.eval_episodes=1 \
    > "$dir/summary.json" 2> "$dir/learner.log" &
  local learner=$! pids=()
  if [ "$mode" = bridge ]; then
    "$bin/bridge" learner-host --run-id "$name" --listen "tcp/127.0.0.1:$port" > "$dir/bridge-a.json" 2> "$dir/bridge-a.log" &
    pids+=($!)
    ACR_IOX_NAMESPACE=far "$bin/bridge" actor-host --run-id "$name" --host far --connect "tcp/127.0.0.1:$port" \
      > "$dir/bridge-b.json" 2> "$dir/bridge-b.log" &
    pids+=($!)
    for a in 0 1; do
      ACR_IOX_NAMESPACE=far "$bin/actor" --env reacher-vertical -n 1 --run-id "$name" --actor-id $a 2> "$dir/actor-$a.log" &
      pids+=($!)
    done
  else
    for a in 0 1; do
      "$bin/actor" --env reacher-vertical -n 1 --run-id "$name" --actor-id $a 2> "$dir/actor-$a.log" &
      pids+=($!)
    done
  fi
  wait "$learner" || { echo "error: the $mode learner failed; see $dir/learner.log" >&2; kill "${pids[@]}" 2>/dev/null; exit 1; }
  for p in "${pids[@]}"; do wait "$p" || echo "warning: a process of the $mode run ended with $?" >&2; done
  python3 - "$dir/run/metrics.jsonl" <<'EOF'
import json, statistics, sys
rates = [r["SPS"] for r in map(json.loads, open(sys.argv[1]))
         if r.get("env_steps", 0) > 12000 and r.get("SPS")]
print(f"{statistics.median(rates):.1f}")
EOF
}

declare -A rates
for i in $(seq 1 "$repeats"); do
  for mode in local bridge; do
    r=$(one "$mode" "$i")
    rates[$mode]+="$r "
    echo "$mode #$i: $r env steps/s" >&2
  done
done
python3 - "$out/report.md" "${rates[local]}" "${rates[bridge]}" "$repeats" <<'EOF'
import statistics, sys
path, local, bridge, n = sys.argv[1], list(map(float, sys.argv[2].split())), list(map(float, sys.argv[3].split())), sys.argv[4]
ml, mb = statistics.median(local), statistics.median(bridge)
text = f"""# Training through the Zenoh bridge (deploy/bridge-train-bench.sh)

ACR-TD3 on ReacherVertical (quickstart config, 40k env steps, 2 actors of 1 env each), {n} runs
of each mode, alternating; median over stage 2 of the learner's SPS (env steps per second).

| mode | runs (env steps/s) | median |
|---|---|---|
| local actors | {', '.join(f'{r:.0f}' for r in local)} | {ml:.0f} |
| actors behind the bridge | {', '.join(f'{r:.0f}' for r in bridge)} | {mb:.0f} |

bridge / local: **{mb / ml:.3f}** (target ≥ 0.90)
"""
open(path, "w").write(text)
print(text)
EOF
