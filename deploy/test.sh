#!/usr/bin/env bash
# The README's test command: set up MuJoCo if needed, build the binaries that the integration
# tests start, and run every test of the workspace. Needs nothing done first on a fresh machine.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

deploy/setup.sh
# OSMesa for the video test (`learner eval --video`); that test says what is missing otherwise.
deploy/render-deps.sh || true
# The end-to-end tests in tests/ start the real `learner` and `actor` binaries.
cargo build --workspace --bins
if cargo nextest --version >/dev/null 2>&1; then
  cargo nextest run --workspace --no-fail-fast "$@"
else
  cargo test --workspace --no-fail-fast "$@"
fi
cargo test --workspace --doc
