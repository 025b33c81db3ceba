#!/usr/bin/env bash
# README command 1: set up a fresh Debian 12 machine and run the main job on the bundled data.
set -euo pipefail
cd "$(dirname "$0")/.."
bash cmake/install-deps.sh
cmake -S . -B build/release -G Ninja -DCMAKE_BUILD_TYPE=Release -DSKYSHADE_BUILD_TESTS=OFF >/dev/null
cmake --build build/release --target skyshade
out=${1:-out/demo}
build/release/cli/skyshade demo --model fixtures/camera-models/fisheye200-splined.cameramodel \
  --date 2026-06-21 --utc-offset 9 --dome geodesic:8 --out "$out"
build/release/cli/skyshade dome geodesic:8 --svg "$out/dome.svg" >/dev/null
echo "demo: open $out/sky_camera.svg and $out/dome.svg; data in $out/sun_track.json"
