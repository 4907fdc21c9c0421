#!/usr/bin/env bash
# Fuzzing (issue 19): every parser of outside bytes under libFuzzer (cargo fuzz), each for a fixed
# budget, then its corpus minimised in place. Not part of the tests (the build alone takes ~12 min);
# tests/tests/fuzz_corpus.rs replays the committed corpus and fuzz/regressions/ in the tests.
#
#   deploy/fuzz.sh [SECONDS_PER_TARGET] [TARGET...]    # default 600 s, all seven targets
#
# Targets (fuzz/checks.rs says what each asserts): chunk, weights, messages (control, report,
# run description), policy_file, checkpoint (and the TD3 state), replay, config (with --set).
# Prints one line per target (runs, execs/s, coverage, corpus size, crashes) and a JSON line.
# A crash leaves its input in fuzz/artifacts/<target>/: fix it, then copy the input to
# fuzz/regressions/<target>/ so the tests keep it. Needs cargo-fuzz (installed if missing);
# RUSTC_BOOTSTRAP=1 lets the one stable toolchain take libFuzzer's nightly flags.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../fuzz"
secs=${1:-600}
shift || true
targets=("$@")
[ ${#targets[@]} -gt 0 ] || targets=(chunk weights messages policy_file checkpoint replay config)
command -v cargo-fuzz >/dev/null || cargo install cargo-fuzz --locked
export RUSTC_BOOTSTRAP=1
flags=(-O --debug-assertions)
cargo fuzz build "${flags[@]}" >&2
mkdir -p logs
json='{"bench":"fuzz","seconds_per_target":'"$secs"
for t in "${targets[@]}"; do
  case $t in
    checkpoint) max_len=70000 ;;
    policy_file) max_len=16384 ;;
    *) max_len=4096 ;;
  esac
  mkdir -p "corpus/$t" "artifacts/$t"
  status=0
  touch "logs/$t.start"
  cargo fuzz run "${flags[@]}" "$t" "corpus/$t" -- -max_total_time="$secs" -rss_limit_mb=2048 \
    -max_len="$max_len" -print_final_stats=1 -artifact_prefix="artifacts/$t/" > "logs/$t.log" 2>&1 || status=$?
  runs=$(awk '/stat::number_of_executed_units:/ {print $2}' "logs/$t.log")
  rate=$(awk '/stat::average_exec_per_sec:/ {print $2}' "logs/$t.log")
  cov=$(grep -o 'cov: [0-9]*' "logs/$t.log" | tail -1 | grep -o '[0-9]*$' || echo 0)
  # Crashes of this run only (earlier ones stay until fixed and moved to fuzz/regressions/).
  crashes=$(find "artifacts/$t" -type f -newer "logs/$t.start" | wc -l)
  cargo fuzz cmin "${flags[@]}" "$t" "corpus/$t" -- -max_len="$max_len" > "logs/$t.cmin.log" 2>&1 || true
  files=$(find "corpus/$t" -type f | wc -l)
  echo "$t: ${runs} runs, ${rate} execs/s, coverage ${cov}, corpus ${files} files, crashes ${crashes} (libFuzzer status ${status})"
  runs=${runs:-0}; rate=${rate:-0}
  json+=',"'"$t"'":{"runs":'"$runs"',"execs_per_s":'"$rate"',"coverage":'"${cov:-0}"',"corpus":'"$files"',"crashes":'"$crashes"'}'
done
echo "$json}"
