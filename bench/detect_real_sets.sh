#!/usr/bin/env bash
# Detection time per frame against accuracy on the real sets (issue 26 item 4), each refinement
# and decimation in one run: the Kalibr D435i frames against yac's corners, the BoofCV fisheye
# chessboard frames (found frames; no reference corners), on one thread. Median and range of
# the per-run wall time per frame over RUNS runs. Not run by CI.
#   bench/detect_real_sets.sh SKYSHADE EXTERNAL_DIR OUT_DIR [RUNS (3)]
set -euo pipefail
S=$1 X=$2 O=$3 RUNS=${4:-3}
root=$(cd "$(dirname "$0")/.." && pwd)
mkdir -p "$O"
K=$X/kalibr-aprilgrid-d435i B=$X/fisheye-chessboard-boofcv
"$S" board --kalibr "$K/aprilgrid.yaml" --out "$O/kb" >/dev/null
"$S" board --layout chessboard --cols 7 --rows 5 --square-mm 30 --out "$O/cb" >/dev/null
nk=$(ls "$K"/cam0/data/*.jpg | wc -l) nb=$(ls "$B"/*.jpg | wc -l)
run() {  # name board glob nframes refine decimate
  local times=() t0 t1
  for r in $(seq "$RUNS"); do
    t0=$(date +%s.%N)
    "$S" detect --board "$2" --images "$3" --refine "$5" --decimate "$6" --threads 1 --quiet --out "$O/$1.vnl" >/dev/null 2>&1
    t1=$(date +%s.%N)
    times+=("$(echo "($t1 - $t0) * 1000 / $4" | bc -l)")
  done
  printf '%s\n' "${times[@]}" | sort -g | awk -v n="$1" '{a[NR]=$1} END {printf "%-34s ms/frame median %7.1f [%7.1f - %7.1f]", n, a[int((NR+1)/2)], a[1], a[NR]}'
}
echo "Kalibr AprilGrid, D435i, $nk frames (distance to yac's corners):"
for refine in none edgefit; do
  for dec in 1 2; do
    run "kalibr-$refine-dec$dec" "$O/kb/board.json" "$K/cam0/data/*.jpg" "$nk" "$refine" "$dec"
    echo "   $(/usr/bin/python3 "$root/scripts/yac_corners.py" "$O/kb/board.json" "$K/grid0/cam0/data" --compare "$O/kalibr-$refine-dec$dec.vnl" 2>&1 | tail -2 | tr "\n" " ")"
  done
done
echo "Chessboard 7 x 5, BoofCV fisheye, $nb frames (frames found):"
for refine in none cornersubpix; do
  run "chessboard-$refine" "$O/cb/board.json" "$B/*.jpg" "$nb" "$refine" 1
  echo "   found in $(awk '$2 != "-" {print $1}' "$O/chessboard-$refine.vnl" | grep -v '^#' | sort -u | wc -l) of $nb frames"
done
