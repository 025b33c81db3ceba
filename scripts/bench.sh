#!/usr/bin/env bash
# Builds Release and runs every benchmark; the tables in docs/BENCHMARKS.md come from this.
set -euo pipefail
cd "$(dirname "$0")/.."
bash cmake/install-deps.sh >/dev/null
cmake -S . -B build/release -G Ninja -DCMAKE_BUILD_TYPE=Release -DSKYSHADE_BUILD_TESTS=OFF >/dev/null
cmake --build build/release >/dev/null
for b in bench_sun bench_camera_model bench_dome; do
  echo "== $b"
  build/release/bench/$b "$@"
done
# The end-to-end benchmark replays the demo session through the CLI (docs/BENCHMARKS.md "Session").
echo "== bench_session"
build/release/bench/bench_session build/release/cli/skyshade fixtures/demo-session
