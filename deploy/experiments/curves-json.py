#!/usr/bin/env python3
"""Every kept cell's evaluation curve in one JSON file.

    deploy/experiments/curves-json.py GRID_NAME CELLS_DIR OUT.json

CELLS_DIR is what `keep-done.sh save` wrote (CELLS_DIR/<task>/<method>/seed-<n>/ with
summary.json and metrics.jsonl.gz). For each cell: its path, env steps, wall seconds, the
summary's evaluation returns, and the curve `[env_steps, eval_return, eval_std]` from the
metrics lines that carry an evaluation.
"""
import gzip
import json
import os
import sys


def main():
    if len(sys.argv) != 4:
        sys.exit(__doc__)
    grid, cells_dir, out = sys.argv[1:]
    cells = []
    for root, _dirs, files in sorted(os.walk(cells_dir)):
        if "summary.json" not in files or "metrics.jsonl.gz" not in files:
            continue
        summary = json.load(open(os.path.join(root, "summary.json")))
        curve = []
        with gzip.open(os.path.join(root, "metrics.jsonl.gz"), "rt") as f:
            for line in f:
                m = json.loads(line)
                if m.get("eval_return") is not None:
                    curve.append([m["env_steps"], m["eval_return"], m.get("eval_return_std")])
        cells.append({
            "cell": os.path.relpath(root, cells_dir),
            "env_steps": summary["env_steps"],
            "wall_s": summary["wall_s"],
            "eval_returns": summary["eval_returns"],
            "curve [env_steps, eval_return, eval_std]": curve,
        })
    cells.sort(key=lambda c: c["cell"])
    with open(out, "w") as f:
        json.dump({"grid": grid, "done_cells": cells}, f, indent=1)
    print(f"{out}: {len(cells)} cells")


if __name__ == "__main__":
    main()
