#!/usr/bin/env bash
# A soak (issue 19): one training run with its actors for DURATION seconds, sampled every
# INTERVAL seconds: the learner's and each actor's RSS and open file descriptors, the run's
# /dev/shm files (count and bytes) and env steps/s; then the run is stopped with SIGINT (final
# checkpoint) and a report is written. Not a test: run it by hand and commit the report.
#
#   deploy/soak.sh OUT_DIR [DURATION_S [INTERVAL_S]]        # default 3600 s, every 60 s
#
# The run: deploy/configs/reacher-vertical.toml (ACR-TD3, 2 actors) with a replay buffer small
# enough to fill within the first minutes (replay.buffer_size 50000, so memory must level off once
# it is full), a short stage 1 (2500 random chunks, 1000 pre-training steps each) so that most
# of the soak is stage 2, and no step limit (it is stopped by time). Environment: SOAK_CONFIG (another
# config), SOAK_SET (more --set overrides, space-separated). Writes OUT_DIR/samples.jsonl (one
# line per sample), OUT_DIR/report.md (first, last, max and the change over the second half, per
# series) and keeps the run folder in OUT_DIR/run.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
out=${1:?usage: deploy/soak.sh OUT_DIR [DURATION_S [INTERVAL_S]]}
duration=${2:-3600}
interval=${3:-60}
config=${SOAK_CONFIG:-deploy/configs/reacher-vertical.toml}
name="soak-$$"
mkdir -p "$out"
rm -rf "$out/run"
# shellcheck disable=SC2086
target/release/learner --config "$config" --run-dir "$out/run" --set run.name="\"$name\"" \
  --set run.total_env_steps=1000000000 --set replay.buffer_size=50000 --set schedule.random_chunks=2500 \
  --set acr.pretrain_encoder_steps=1000 --set acr.pretrain_decoder_steps=1000 --set acr.range_batch_size=2500 \
  ${SOAK_SET:-} 2> "$out/learner.log" &
learner=$!
start=$(date +%s)
: > "$out/samples.jsonl"
sample() {
  local now pids fds rss shm_n shm_b metrics
  now=$(( $(date +%s) - start ))
  pids="$learner $(pgrep -P "$learner" -d ' ' || true)"
  local parts=()
  for p in $pids; do
    [ -r "/proc/$p/status" ] || continue
    rss=$(awk '/^VmRSS:/ {print $2}' "/proc/$p/status")
    fds=$(ls "/proc/$p/fd" 2>/dev/null | wc -l)
    comm=$(cat "/proc/$p/comm")
    parts+=("{\"pid\":$p,\"comm\":\"$comm\",\"rss_kib\":${rss:-0},\"fds\":$fds}")
  done
  shm_n=$(find /dev/shm -maxdepth 1 -name "acr$(id -u)_${name}_*" | wc -l)
  shm_b=$(find /dev/shm -maxdepth 1 -name "acr$(id -u)_${name}_*" -printf '%s\n' | awk '{s+=$1} END {print s+0}')
  metrics=$(tail -n 1 "$out/run/metrics.jsonl" 2>/dev/null || echo '{}')
  local joined
  joined=$(IFS=,; echo "${parts[*]}")
  python3 - "$now" "$shm_n" "$shm_b" "$metrics" "[$joined]" >> "$out/samples.jsonl" <<'PY'
import json, sys
now, shm_n, shm_b, metrics, procs = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), sys.argv[4], sys.argv[5]
m = json.loads(metrics or "{}")
print(json.dumps({"t_s": now, "env_steps": m.get("env_steps"), "SPS": m.get("SPS"),
                  "updates": m.get("updates"), "stage": m.get("stage"), "actor_restarts": m.get("actor_restarts"),
                  "shm_files": shm_n, "shm_bytes": shm_b, "procs": json.loads(procs)}))
PY
}
while [ $(( $(date +%s) - start )) -lt "$duration" ]; do
  kill -0 "$learner" 2>/dev/null || { echo "soak: the learner ended early (see $out/learner.log)" >&2; exit 1; }
  sample
  sleep "$interval"
done
sample
kill -INT "$learner"
wait "$learner" || true
left=$(find /dev/shm -maxdepth 1 -name "acr$(id -u)_${name}_*" | wc -l)
python3 - "$out" "$duration" "$interval" "$left" <<'PY'
import json, sys
out, duration, interval, left = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
rows = [json.loads(l) for l in open(f"{out}/samples.jsonl")]
def series(name, f):
    xs = [(r["t_s"], f(r)) for r in rows if f(r) is not None]
    return name, xs
def learner_of(r, key):
    p = [p for p in r["procs"] if p["comm"] == "learner"]
    return p[0][key] if p else None
def actors_of(r, key):
    p = [p[key] for p in r["procs"] if p["comm"] != "learner"]
    return max(p) if p else None
table = [
    series("learner RSS (MiB)", lambda r: (learner_of(r, "rss_kib") or 0) / 1024 if learner_of(r, "rss_kib") else None),
    series("largest actor RSS (MiB)", lambda r: actors_of(r, "rss_kib") / 1024 if actors_of(r, "rss_kib") else None),
    series("learner open fds", lambda r: learner_of(r, "fds")),
    series("largest actor open fds", lambda r: actors_of(r, "fds")),
    series("/dev/shm files of the run", lambda r: r["shm_files"]),
    series("/dev/shm MiB of the run", lambda r: r["shm_bytes"] / 2**20),
]
# Env steps/s between consecutive samples (the metrics line's own rate is an instant's, 0 while
# the learner holds the actors back for the replay ratio).
rate = [(b["t_s"], (b["env_steps"] - a["env_steps"]) / max(1, b["t_s"] - a["t_s"]))
        for a, b in zip(rows, rows[1:]) if a["env_steps"] is not None and b["env_steps"] is not None]
table.append(("env steps/s (between samples)", rate))
lines = [f"# Soak: {duration} s, a sample every {interval} s", "",
         f"Run: `deploy/soak.sh` (config in `run/config.toml`); samples in `samples.jsonl`. After SIGINT, "
         f"/dev/shm files of the run left: {left}.", "",
         "| series | first | last | max | second half: first → last |", "|---|---|---|---|---|"]
for name, xs in table:
    if not xs:
        continue
    vals = [v for _, v in xs]
    half = [v for t, v in xs if t >= duration / 2]
    h = f"{half[0]:.1f} → {half[-1]:.1f}" if half else "-"
    lines.append(f"| {name} | {vals[0]:.1f} | {vals[-1]:.1f} | {max(vals):.1f} | {h} |")
steps = [r["env_steps"] for r in rows if r["env_steps"] is not None]
restarts = [r["actor_restarts"] for r in rows if r["actor_restarts"] is not None]
lines += ["", f"Env steps: {steps[0] if steps else 0} → {steps[-1] if steps else 0}; actor restarts at the end: "
          f"{restarts[-1] if restarts else 0}."]
open(f"{out}/report.md", "w").write("\n".join(lines) + "\n")
print("\n".join(lines))
PY
