#!/usr/bin/env bash
# Builds Release and runs the benchmarks from the repository root, each with its default
# arguments plus the inputs it needs (the peer's data for bench_calibrate, the demo session, an
# output folder: the cases below). Several docs/BENCHMARKS.md sections were made with other
# arguments (bench_detect --quick, bench_capture_record --quick, bench_luminance --floor or
# --speed-only, bench_recombine --decompose 5, bench_long_session --runs 2, ...), and some with
# build/test's binaries: each section names its own command. usage: bash scripts/bench.sh [NAME...]
# (no names: every benchmark, ~30-40 min on 2 cores; e.g. `bash scripts/bench.sh bench_calibrate`).
set -euo pipefail
cd "$(dirname "$0")/.."
bash cmake/install-deps.sh >/dev/null
cmake -S . -B build/release -G Ninja -DCMAKE_BUILD_TYPE=Release -DSKYSHADE_BUILD_TESTS=OFF >/dev/null
cmake --build build/release >/dev/null
external=../shared/external
all=(bench_sun bench_camera_model bench_dome bench_detect bench_calibrate bench_registration bench_hdr
     bench_luminance bench_shadows bench_shading bench_recombine bench_capture_record bench_capture_aravis
     bench_session bench_pose_track bench_long_session)
names=("$@")
[ ${#names[@]} -eq 0 ] && names=("${all[@]}")
for b in "${names[@]}"; do
  echo "== $b"
  case "$b" in
    bench_calibrate) build/release/bench/bench_calibrate --with-peer "$external" ;;
    # The end-to-end benchmark replays the demo session through the CLI (BENCHMARKS "Session").
    bench_session) build/release/bench/bench_session build/release/cli/skyshade fixtures/demo-session ;;
    bench_shadows) build/release/bench/bench_shadows --out out/shadows ;;
    # The long session is made once into build/ (a scratch folder, ~3 min), then replayed live.
    bench_long_session) build/release/bench/bench_long_session build/release/cli/skyshade build/long-session ;;
    bench_pose_track) build/release/bench/bench_pose_track --demo fixtures/demo-session ;;
    # Not a stage's benchmark (so not in `all`): how much work hides under a memory stream here.
    probe_overlap) build/release/bench/probe_overlap ;;
    bench_*) [ -x "build/release/bench/$b" ] || { echo "no benchmark '$b' (have: ${all[*]})" >&2; exit 2; }
             "build/release/bench/$b" ;;
    *) echo "no benchmark '$b' (have: ${all[*]})" >&2; exit 2 ;;
  esac
done
