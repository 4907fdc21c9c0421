#!/usr/bin/env python3
"""Side-by-side figures of two builds of one bench, alternating in one session.

    deploy/bench-ab.py [--rounds N] BENCH_A BENCH_B

BENCH_A and BENCH_B are two built bench binaries (e.g. `target/release/deps/td3_update-*` of
two checkouts, copied aside). Each round runs both, in an order that swaps every round, with
`--bench`, and reads the one JSON line each prints last. At the end, for every numeric field
both lines share: the median of A, the median of B, and the median over rounds of B / A (the
figure to quote on a shared, noisy machine: both halves of a ratio saw the same minute).
"""
import argparse
import json
import statistics
import subprocess
import sys


def last_json(binary):
    out = subprocess.run([binary, "--bench"], check=True, capture_output=True, text=True).stdout
    lines = [l for l in out.splitlines() if l.startswith("{")]
    if not lines:
        sys.exit(f"{binary} printed no JSON line")
    return json.loads(lines[-1])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("a")
    ap.add_argument("b")
    args = ap.parse_args()
    runs = {"a": [], "b": []}
    for r in range(args.rounds):
        order = ["a", "b"] if r % 2 == 0 else ["b", "a"]
        for side in order:
            runs[side].append(last_json(getattr(args, side)))
        print(f"round {r + 1}/{args.rounds}: " + json.dumps({s: runs[s][-1] for s in "ab"}), flush=True)
    fields = [k for k, v in runs["a"][0].items() if isinstance(v, (int, float)) and k in runs["b"][0]]
    print(f"A = {args.a}\nB = {args.b}\n{args.rounds} rounds, alternating")
    print("| field | median A | median B | median of B/A per round |")
    print("|---|---|---|---|")
    summary = {}
    for k in fields:
        a = [x[k] for x in runs["a"]]
        b = [x[k] for x in runs["b"]]
        ratio = statistics.median(y / x for x, y in zip(a, b) if x)
        summary[k] = {"a": statistics.median(a), "b": statistics.median(b), "b_over_a": ratio}
        print(f"| {k} | {summary[k]['a']:.3f} | {summary[k]['b']:.3f} | {ratio:.3f} |")
    print(json.dumps({"bench_ab": summary, "rounds": args.rounds}))


if __name__ == "__main__":
    main()
