#!/usr/bin/env bash
# Seed corpora for the fuzz targets: real files from fixtures/ and ../shared/external, and files
# the skyshade tool writes (a board, a sky, a basis). Usage: make_seeds.sh SKYSHADE OUT_DIR
set -euo pipefail
skyshade=$1 out=$2
root=$(cd "$(dirname "$0")/.." && pwd)
fx=$root/fixtures ext=$root/../shared/external
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
mkdir -p "$out"/{cameramodel,corners_vnl,board,site,sun_track,image,sky_json,radiometry,bracket_csv,obj,gltf,scene,basis,recording}

cp "$fx"/camera-models/*.cameramodel "$out/cameramodel/"
[ -d "$ext/mrcal-figueroa" ] && head -c 4000 "$ext/mrcal-figueroa/cam0-corners.vnl" >"$out/corners_vnl/figueroa-head.vnl"
printf '\0# filename x y level\na.png 1.5 2.5 0\na.png - - -\nb.png 3 4 1\n' >"$out/corners_vnl/levels.vnl"
printf '\2# filename x y weight\na.png 1.5 2.5 1\nb.png nan 4 0.5\n' >"$out/corners_vnl/weights.vnl"

# Boards: skyshade's own JSON (first byte even) and Kalibr's YAML (odd).
for layout in aprilgrid chessboard charuco; do
  "$skyshade" board --layout "$layout" --out "$tmp/board-$layout" >/dev/null
  { printf '\0'; cat "$tmp/board-$layout/board.json"; } >"$out/board/$layout.json"
done
[ -f "$ext/kalibr-aprilgrid-d435i/aprilgrid.yaml" ] && { printf '\1'; cat "$ext/kalibr-aprilgrid-d435i/aprilgrid.yaml"; } >"$out/board/kalibr.yaml"

cp "$fx/site/asuka-site.json" "$out/site/asuka.json"
cp "$fx/demo-session/site.json" "$out/site/demo.json"
head -c 4000 "$fx/site/sun-track.csv" >"$out/sun_track/sun-track.csv"
printf 'wall_time_iso8601,u_px,v_px,sigma_px\n2026-06-21T12:00:00+09:00,100,200,0.5\n' >"$out/sun_track/pixels.csv"

# A small sky: simulated bracket -> luminance (its images and CSV seed the image and bracket targets).
"$skyshade" sky simulate --model "$fx/camera-models/allsky768-stereographic.cameramodel" --cie-type 12 \
  --sun-azimuth-deg 135 --sun-elevation-deg 40 --dome geodesic:2 --exposures-us 2,800,320000 --scale 1 \
  --out "$tmp/sky" >/dev/null 2>&1
"$skyshade" luminance --model "$fx/camera-models/allsky768-stereographic.cameramodel" --R-enu-cam 1,0,0,0,1,0,0,0,1 \
  --bracket "$tmp/sky/bracket.csv" --radiometry "$tmp/sky/radiometry.json" --dome geodesic:2 \
  --json "$tmp/sky.json" --quiet >/dev/null 2>&1
cp "$tmp/sky.json" "$out/sky_json/"
cp "$tmp/sky/radiometry.json" "$out/radiometry/simulated.json"
cp "$fx/demo-session/recording/radiometry.json" "$out/radiometry/demo.json"
printf 'path,exposure_s\na.png,0.001\na.png,0.01\n' >"$out/bracket_csv/two.csv"
printf 'path,exposure_s,gain\na.png,0.001,1\n' >"$out/bracket_csv/gain.csv"
# Images: small ones only (the target caps pixels; big seeds only slow it down).
python3 - "$out/image" <<'PY'
import struct, sys, zlib
def png(w, h, depth, color):
    raw = b"".join(b"\0" + bytes(((x * 7 + y * 3) % 256 for x in range(w * (2 if depth == 16 else 1) * (3 if color == 2 else 1)))) for y in range(h))
    chunk = lambda t, d: struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d) & 0xffffffff)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, depth, color, 0, 0, 0)) + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b"")
for name, args in {"g8.png": (16, 12, 8, 0), "g16.png": (8, 8, 16, 0), "rgb8.png": (8, 6, 8, 2)}.items():
    open(f"{sys.argv[1]}/{name}", "wb").write(png(*args))
open(f"{sys.argv[1]}/p5.pgm", "wb").write(b"P5\n4 3\n255\n" + bytes(range(12)))
PY

# Models, a scene and its basis (a coarse bake of the demo's wall).
cp "$fx/demo-session/wall.obj" "$out/obj/"
printf 'v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 1\nvt 0 0\nf 1/1/1 2/1/1 3/1/1\n# comment\n' >"$out/obj/tri.obj"
cat >"$tmp/scene.json" <<'JSON'
{"format": "skyshade-scene", "format_version": 1, "model": "wall.obj",
 "T_enu_model": [1,0,0,0, 0,1,0,0, 0,0,1,0, 0,0,0,1],
 "planes": [{"name": "ground", "origin_enu": [-2, -2, 0], "u_axis": [1, 0, 0], "v_axis": [0, 1, 0],
             "size_m": [4, 4], "texel_m": 0.5}]}
JSON
printf 'v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nv 1 0 1\nv 1 1 1\nv 0 1 1\nf 1 2 6\nf 1 6 5\nf 2 3 7\nf 2 7 6\nf 5 6 7\nf 5 7 8\n' >"$tmp/wall.obj"
cp "$tmp/scene.json" "$out/scene/box-scene.json"
cp "$fx/demo-session/scene.json" "$out/scene/demo-scene.json"
"$skyshade" bake --scene "$tmp/scene.json" --dome geodesic:1 --samples 4 --tile 8 --out "$tmp/wall.basis" --quiet >/dev/null
cp "$tmp/wall.basis" "$out/basis/"

# glTF: the fixture building as .gltf (its .bin renamed to the scratch folder's model.bin is not
# needed: the seed's buffer URI is rewritten to it) and as .glb.
g=$fx/gltf-building
if [ -d "$g" ]; then
  for f in "$g"/*.gltf; do { printf '\0'; sed -E 's#"uri" *: *"[^"]*\.bin"#"uri": "model.bin"#' "$f"; } >"$out/gltf/$(basename "$f")"; done
  for f in "$g"/*.glb; do { printf '\1'; cat "$f"; } >"$out/gltf/$(basename "$f")"; done
fi

# A recording: session.json, the cut line, the first lines of a camera's index.
rec=$fx/demo-session/recording
{ cat "$rec/session.json"; printf '\n--8<--\n'; head -4 "$rec/cam0/data.csv"; } >"$out/recording/demo.txt"
echo "make_seeds: $(find "$out" -type f | wc -l) seeds in $out"
