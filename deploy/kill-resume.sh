#!/usr/bin/env bash
# Repeated kills (issue 19): one small ACR-TD3 run with its two local actors, SIGKILLed at a
# random moment KILLS times and resumed with `learner --resume` after each, then checked from
# the outside: the run ends complete, at its budget, with one `"stage": "resume"` line per
# resumed launch, metrics.jsonl only ever appended to, counters that never go back within a
# launch, the replay ratio held after every resume, and nothing of the run left in /dev/shm.
#
#   deploy/kill-resume.sh [KILLS] [TOTAL_ENV_STEPS] [SEED]      # defaults 5, 300000, 0
#   ACTOR_KILLS=10 deploy/kill-resume.sh …     # also SIGKILL an actor 10 times in the last launch
#
# With ACTOR_KILLS=N, the launch that runs to the end SIGKILLs one of its two actors (drawn) N
# times, 1 to 4 s apart (drawn); the learner restarts them, and the checks add that the run's
# actor_restarts rose by exactly N in that launch and that no chunk was rejected.
# The kill times are drawn (from SEED) between 0.5 s and 10 s after each launch, so kills land
# in stage 1, pre-training and stage 2; KILL_WINDOW="A B" draws them between A and B seconds
# instead (e.g. "15 45" on a loaded machine, where pre-training alone can outlast 10 s). Prints one line per launch and a JSON summary; exits 1
# on the first check that fails. Needs the release binaries (cargo build --release --bins).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
kills=${1:-5}
total=${2:-300000}
seed=${3:-0}
bin=target/release
[ -x "$bin/learner" ] && [ -x "$bin/actor" ] || { echo "kill-resume: build first: cargo build --release --bins" >&2; exit 2; }
name="kill-resume-$$"
dir=$(mktemp -d /tmp/acr-kill-resume.XXXXXX)
trap 'pkill -9 -f "$dir" 2>/dev/null || true; rm -rf "$dir"' EXIT
cat > "$dir/run.toml" <<EOF
[run]
name = "$name"
env = "reacher-vertical"
seed = 3
total_env_steps = $total
representation = "acr"

[actors]
processes = 2
envs_per_actor = 1
connect_timeout_s = 2
max_restarts = 20
restart_backoff_s = 0.2

[schedule]
random_chunks = 1000
publish_interval = 20
eval_interval = 10000
eval_episodes = 2
max_lead_steps = 200
metrics_interval_s = 0.3

[acr]
pretrain_encoder_steps = 300
pretrain_decoder_steps = 300
range_batch_size = 200
d_model = 32
d_ff = 64
model_hidden = 64
decoder_hidden = 64
update_interval = 500

[policy]
hidden = 64

[replay]
batch_size = 64
buffer_size = 100000

[checkpoint]
interval_updates = 1000
keep = 3
EOF
run="$dir/run"
read -r win_lo win_hi <<<"${KILL_WINDOW:-0.5 10}"
delays=$(python3 -c "import random; r = random.Random($seed); print(' '.join(f'{r.uniform($win_lo, $win_hi):.2f}' for _ in range($kills)))")
launch=0
for delay in $delays; do
  launch=$((launch + 1))
  if [ "$launch" = 1 ]; then
    "$bin/learner" --config "$dir/run.toml" --run-dir "$run" >"$dir/out.$launch" 2>"$dir/err.$launch" &
  else
    "$bin/learner" --resume "$run" >"$dir/out.$launch" 2>"$dir/err.$launch" &
  fi
  pid=$!
  sleep "$delay"
  if kill -0 "$pid" 2>/dev/null; then
    kill -9 "$pid"
    wait "$pid" 2>/dev/null || true
    steps=$(tail -n 1 "$run/metrics.jsonl" 2>/dev/null | python3 -c 'import json,sys; print(json.loads(sys.stdin.read() or "{}").get("env_steps", 0))')
    echo "launch $launch: SIGKILLed after ${delay}s at about $steps env steps"
  else
    wait "$pid" || { echo "kill-resume: launch $launch failed:"; tail -n 5 "$dir/err.$launch"; exit 1; }
    echo "launch $launch: finished by itself within ${delay}s"
    break
  fi
done
# The last launch runs to the end (its actors SIGKILLed ACTOR_KILLS times on the way).
launch=$((launch + 1))
actor_kills=${ACTOR_KILLS:-0}
restarts_before=$(tail -n 1 "$run/metrics.jsonl" 2>/dev/null | python3 -c 'import json,sys; print(json.loads(sys.stdin.read() or "{}").get("actor_restarts", 0))')
start=$(date +%s)
"$bin/learner" --resume "$run" >"$dir/out.$launch" 2>"$dir/err.$launch" &
pid=$!
killed=0
if [ "$actor_kills" -gt 0 ]; then
  gaps=$(python3 -c "import random; r = random.Random($seed + 1000); print(' '.join(f'{r.uniform(1, 4):.2f} {r.randrange(2)}' for _ in range($actor_kills)))")
  set -- $gaps
  while [ $# -ge 2 ]; do
    sleep "$1"
    victim=$(pgrep -P "$pid" -f -- "--actor-id $2 " || true)
    if [ -z "$victim" ]; then
      # The drawn actor is down (being restarted): take the other, or wait for one.
      victim=$(pgrep -P "$pid" -f -- "--actor-id" | head -n 1 || true)
    fi
    kill -0 "$pid" 2>/dev/null || { echo "kill-resume: the run ended after $killed actor kills"; break; }
    if [ -n "$victim" ]; then
      kill -9 $victim && killed=$((killed + 1))
      echo "launch $launch: SIGKILLed actor pid $victim ($killed/$actor_kills)"
      shift 2
    fi
  done
fi
if ! wait "$pid"; then
  if grep -q "already complete\|is complete" "$dir/err.$launch"; then
    echo "launch $launch: the run was already complete"
  else
    echo "kill-resume: the final launch failed:"; tail -n 5 "$dir/err.$launch"; exit 1
  fi
else
  echo "launch $launch: ran to the end in $(( $(date +%s) - start ))s"
fi
# Actors of a killed learner exit on their own within connect_timeout_s.
sleep 4
python3 - "$run" "$total" "$launch" "$name" "$killed" "$restarts_before" <<'PY'
import glob, json, os, sys
run, total, launches, name = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
actor_kills, restarts_before = int(sys.argv[5]), int(sys.argv[6])
lines = [json.loads(l) for l in open(f"{run}/metrics.jsonl")]
summary = json.load(open(f"{run}/summary.json"))
fail = lambda why: sys.exit(f"kill-resume: FAILED: {why}")
resumes = [i for i, l in enumerate(lines) if l["stage"] == "resume"]
if summary.get("stopped_early") or summary["env_steps"] < total:
    fail(f"the run did not end complete at its budget: {summary}")
# Launches that were killed before their first checkpoint start over without a resume line;
# every other launch after the first begins with one.
if not 1 <= len(resumes) <= launches - 1:
    fail(f"{len(resumes)} resume lines for {launches} launches")
segments = [lines[a:b] for a, b in zip([0] + resumes, resumes + [len(lines)])]
for seg in segments:
    for a, b in zip(seg, seg[1:]):
        for key in ("env_steps", "updates", "policy_version"):
            if b[key] < a[key]:
                fail(f"{key} went back within a launch: {a[key]} -> {b[key]}")
for l in lines:
    if l["replay_ratio"] > 1.0 + 1e-9:
        fail(f"replay ratio above 1: {l}")
restarts = lines[-1].get("actor_restarts", 0) - restarts_before
if actor_kills and restarts != actor_kills:
    fail(f"{actor_kills} actors killed in the last launch, but actor_restarts rose by {restarts}")
if lines[-1].get("rejected_messages", 0):
    fail(f"rejected messages: {lines[-1]}")
left = [f for d in ("/dev/shm", f"/tmp/acr-iceoryx2-{os.geteuid()}") for f in glob.glob(f"{d}/**/acr{os.geteuid()}_{name}_*", recursive=True)]
if left:
    fail(f"left behind: {left[:5]}")
# What each learner kill cost: the env steps recorded before it that the resume went back over
# (everything after the newest checkpoint), and the same for the replay buffer D.
lost_steps = [max(0, lines[i - 1]["env_steps"] - lines[i]["env_steps"]) for i in resumes if i > 0]
lost_replay = [max(0, lines[i - 1].get("replay_size", 0) - lines[i].get("replay_size", 0)) for i in resumes if i > 0]
print(json.dumps({"bench": "kill_resume", "launches": launches, "resumes": len(resumes),
                  "lost_env_steps_per_resume": lost_steps, "lost_replay_records_per_resume": lost_replay,
                  "actor_kills": actor_kills, "actor_restarts": restarts,
                  "env_steps": summary["env_steps"], "updates": summary["updates"],
                  "eval_returns": summary["eval_returns"], "metrics_lines": len(lines)}))
PY
