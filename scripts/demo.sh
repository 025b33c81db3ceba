#!/usr/bin/env bash
# README command 1: set up a fresh Debian 12 machine and run the main job on the bundled data.
#   1. the sun's track over a day at Asuka through the dome and the 200 deg sky camera;
#   2. a sky bracket simulated with exact truth for 10:00 that day (CIE type 12, the SPA sun);
#   3. skyshade luminance on that bracket: S_i per dome cell, the sun as its own light, SH9,
#      checked against the truth;
#   4. a session: a sky time-lapse (clear to overcast, raw RGGB brackets) recorded in the capture
#      format, the procedural pagoda's shadow basis baked for a ground plane, and the recording
#      replayed through the sky loop (S_i and the sun per bracket -> the pagoda's shadow on the
#      ground), with repeated skies skipped and a report.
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
echo "== 4. a recorded sky time-lapse replayed through the session loop over the pagoda"
session="$out/session"
rm -rf "$session/recording"
mkdir -p "$session"
$sky sky record --model "$lens" --lat 34.47 --lon 135.81 --height 140 --time 2026-06-21T09:00:00+09:00 \
  --interval-s 900 --brackets 6 --repeat-every 3 --cie-types 12,12,12,7,1,1 --dome geodesic:6 \
  --out "$session/recording"
cat > "$session/scene.json" <<'SCENE'
{ "format": "skyshade-scene", "format_version": 1, "model": "procedural:pagoda",
  "planes": [{"name": "ground", "origin_enu": [-24, -24, 0], "u_axis": [1, 0, 0], "v_axis": [0, 1, 0],
              "size_m": [48, 48], "texel_m": 0.25}] }
SCENE
$sky bake --scene "$session/scene.json" --dome geodesic:6 --samples 4 --out "$session/pagoda.basis"
$sky replay "$session/recording" --sky-model "$lens" --basis "$session/pagoda.basis" --out "$session" \
  --max-sky-age-s 3600
echo "demo: open $out/sky_camera.svg, $out/dome.svg, $out/sky_S.svg and $session/report.md;"
echo "      data in $out/sun_track.json, $out/sky.json, $session/frames.jsonl and $session/ground.exr"
