#!/usr/bin/env bash
# Keeps a grid's done cells outside its runs folder, small enough to commit, so that a grid run
# over several sessions (or machines) goes on from them: `acr-grid run` counts a cell as done
# from its metrics.jsonl and summary.json alone.
#
#   deploy/experiments/keep-done.sh save GRID_FILE RUNS_DIR DEST
#       copies every done cell's cell.json, config.toml, summary.json, metrics.jsonl.gz and
#       learner.log.gz (no checkpoints) into DEST/<task>/<method>/seed-<n>/
#   deploy/experiments/keep-done.sh restore GRID_FILE RUNS_DIR DEST
#       puts them back into RUNS_DIR/<grid name>/ (a cell folder already there is left alone)
#   deploy/experiments/keep-done.sh carry FROM_GRID_FILE RUNS_DIR TO_GRID_FILE [METHOD,...]
#       copies every done cell of FROM (of the methods named, or all) into TO's folder under
#       RUNS_DIR where TO has the same cell (task/method/seed) and has not started it: its
#       folder less checkpoints, with a carried_from file naming FROM. `acr-grid run TO` then counts it done if, and only if,
#       its config.toml is the config TO gives that cell (run.name apart); otherwise it refuses
#       the grid, naming the field, and the folder is to be removed.
#
# ACR_GRID names the acr-grid binary (default: target/release/acr-grid).
set -euo pipefail
usage() { echo "usage: $0 save|restore GRID_FILE RUNS_DIR DEST | carry FROM_GRID_FILE RUNS_DIR TO_GRID_FILE [METHOD,...]" >&2; exit 2; }
[ $# -eq 4 ] || { [ $# -eq 5 ] && [ "$1" = carry ]; } || usage
mode=$1 grid_file=$2 runs=$3 dest=$4 methods=${5:-}
name=$(sed -n 's/^name *= *"\(.*\)"/\1/p' "$grid_file" | head -1)
[ -n "$name" ] || { echo "error: $grid_file: no name = \"…\" line" >&2; exit 2; }
n=0
case $mode in
  save)
    acr_grid=${ACR_GRID:-target/release/acr-grid}
    status=$("$acr_grid" status "$grid_file" --runs-dir "$runs" 2>/dev/null) || true
    for cell in $(awk '$2 == "done" { print $1 }' <<<"$status"); do
      src=$runs/$name/$cell out=$dest/$cell
      mkdir -p "$out"
      for f in cell.json config.toml summary.json; do cp "$src/$f" "$out/$f"; done
      [ -f "$src/carried_from" ] && cp "$src/carried_from" "$out/carried_from"
      for f in metrics.jsonl learner.log; do
        [ -f "$src/$f" ] && gzip -9 -n -c "$src/$f" >"$out/$f.gz"
      done
      n=$((n + 1))
    done
    echo "kept $n done cells of $name in $dest"
    ;;
  restore)
    while IFS= read -r summary; do
      cell=${summary#"$dest"/}
      cell=${cell%/summary.json}
      src=$dest/$cell out=$runs/$name/$cell
      [ -e "$out" ] && continue
      mkdir -p "$out"
      for f in cell.json config.toml summary.json; do cp "$src/$f" "$out/$f"; done
      [ -f "$src/carried_from" ] && cp "$src/carried_from" "$out/carried_from"
      for f in metrics.jsonl learner.log; do
        [ -f "$src/$f.gz" ] && gzip -d -c "$src/$f.gz" >"$out/$f"
      done
      n=$((n + 1))
    done < <(find "$dest" -name summary.json | sort)
    echo "restored $n done cells of $name into $runs/$name"
    ;;
  carry)
    to_file=$dest
    to=$(sed -n 's/^name *= *"\(.*\)"/\1/p' "$to_file" | head -1)
    [ -n "$to" ] || { echo "error: $to_file: no name = \"…\" line" >&2; exit 2; }
    acr_grid=${ACR_GRID:-target/release/acr-grid}
    from_status=$("$acr_grid" status "$grid_file" --runs-dir "$runs" 2>/dev/null) || true
    to_status=$("$acr_grid" status "$to_file" --runs-dir "$runs" 2>/dev/null) || true
    for cell in $(awk '$2 == "done" { print $1 }' <<<"$from_status"); do
      method=$(cut -d/ -f2 <<<"$cell")
      [ -z "$methods" ] || [[ ",$methods," == *",$method,"* ]] || continue
      awk -v c="$cell" '$1 == c && $2 == "not" { found = 1 } END { exit !found }' <<<"$to_status" || continue
      src=$runs/$name/$cell out=$runs/$to/$cell
      [ -e "$out" ] && continue
      mkdir -p "$out"
      tar -C "$src" --exclude=./checkpoints --exclude=./learner.lock -cf - . | tar -C "$out" -xf -
      echo "$name" >"$out/carried_from"
      n=$((n + 1))
    done
    echo "carried $n done cells of $name into $runs/$to"
    ;;
  *) usage ;;
esac
