#!/usr/bin/env bash
# README command 1: set up a fresh Debian 12 machine and run the main job on the bundled data.
#   1. the sun's track over a day at Asuka through the dome and the 200 deg sky camera;
#   2. a sky bracket simulated with exact truth for 10:00 that day (CIE type 12, the SPA sun);
#   3. skyshade luminance on that bracket: S_i per dome cell, the sun as its own light, SH9,
#      checked against the truth;
#   4. the demo session under fixtures/demo-session replayed end to end: sky brackets -> S_i and
#      the sun -> the procedural pagoda's shadow on a ground and a wall plane; HMD frames -> pose
#      from surveyed tags -> shading -> composited frames; a report with plots.
set -euo pipefail
cd "$(dirname "$0")/.."
bash cmake/install-deps.sh
cmake -S . -B build/release -G Ninja -DCMAKE_BUILD_TYPE=Release -DSKYSHADE_BUILD_TESTS=OFF >/dev/null
cmake --build build/release --target skyshade
out=${1:-out/demo}
sky=build/release/cli/skyshade
lens=fixtures/camera-models/fisheye200-splined.cameramodel
echo "== 1. sun track over the dome, seen by the sky camera"
$sky demo --model "$lens" --date 2026-06-21 --utc-offset 9 --dome geodesic:8 --out "$out"
$sky dome geodesic:8 --svg "$out/dome.svg" >/dev/null
echo "== 2. a simulated sky bracket at 10:00 (exact truth alongside)"
$sky sky simulate --model "$lens" --cie-type 12 --lat 34.47 --lon 135.81 --height 140 \
  --time 2026-06-21T10:00:00+09:00 --exposures-us 2,40,800,16000,320000 --scale 1 \
  --dome geodesic:8 --out "$out/sky"
echo "== 3. S_i, the sun and SH9 from the bracket"
$sky luminance --model "$lens" --R-enu-cam 1,0,0,0,1,0,0,0,1 --bracket "$out/sky/bracket.csv" \
  --radiometry "$out/sky/radiometry.json" --dome geodesic:8 --json "$out/sky.json" \
  --svg "$out/sky_S.svg" --truth "$out/sky/truth.json"
echo "== 4. the demo session (fixtures/demo-session): sky brackets + HMD frames replayed through the loop"
# A recorded session at Asuka (docs/SESSION.md "The demo session"): the sky camera's raw brackets
# over a clear-to-overcast time-lapse and the HMD camera's MJPEG frames walking past surveyed
# tags. Per HMD frame: pose from the tags -> S_i and the sun -> the pagoda's shadow on the ground
# and the wall -> shading -> composite. Deterministic: the same frames every run.
demo=fixtures/demo-session
session="$out/session"
rm -rf "$session"
mkdir -p "$session"
$sky bake --scene "$demo/scene.json" --dome geodesic:8 --samples 4 --out "$session/pagoda.basis"
$sky replay "$demo/recording" --site "$demo/site.json" --scene "$demo/scene.json" --basis "$session/pagoda.basis" \
  --max-sky-age-s 3600 --out "$session"
echo "demo: open $out/sky_camera.svg, $out/dome.svg, $out/sky_S.svg and $session/report.md;"
echo "      composited HMD frames in $session/frames/, per-frame records in $session/hmd.jsonl"
