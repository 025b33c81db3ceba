#!/usr/bin/python3
"""Would a low-rank form per tile (issue #6, item 3, optional) read fewer bytes than the stored one?

Per (plane, tile, layer) of a bake, the entries' values form a matrix A (cells x texels). A rank-r
form U V^T stores r (texels + cells) values. The alpha of a texel is a weighted mean of its column
of A, so its error is bounded by the largest residual |A - A_r| in that column: the rank needed
for a max residual <= eps is what the error bound asks for. Compared with what the recombination
streams now: the entries' strips of 256 texels that are neither all zero nor one constant value.

    build/release/bench/bench_recombine --dump-tiles /tmp/tiles.bin
    /usr/bin/python3 bench/lowrank_tiles.py /tmp/tiles.bin [--json]

Needs numpy (Debian's python3-numpy, /usr/bin/python3).
"""
import collections
import json
import sys

import numpy as np

EPS = [2e-2, 1e-2, 5e-3, 1.96e-3]  # the last: 0.5/255, issue #6's alpha budget
STRIP = 256


def main(argv):
    if len(argv) < 2:
        print(__doc__, file=sys.stderr)
        return 2
    path, as_json = argv[1], "--json" in argv[2:]
    raw = np.fromfile(path, dtype=np.uint8)
    tile = int(raw[:4].view(np.uint32)[0]) if raw.size >= 4 else 0
    rec = 20 + 4 * tile * tile
    if tile <= 0 or raw.size <= 4 or (raw.size - 4) % rec != 0:
        print(f"lowrank_tiles: {path} is not a --dump-tiles file ({raw.size} bytes, tile size {tile})",
              file=sys.stderr)
        return 1
    raw = raw[4:]
    T2 = tile * tile
    n = raw.size // rec
    rows = raw.reshape(n, rec)
    head = rows[:, :16].copy().view(np.uint32).reshape(n, 4)
    values = rows[:, 20:].copy().view(np.float32).reshape(n, T2)
    groups = collections.defaultdict(list)
    for k in range(n):
        groups[(int(head[k, 0]), int(head[k, 1]), int(head[k, 3]))].append(k)

    streamed_now = 0
    low_rank = {e: 0 for e in EPS}
    rank_sum = {e: 0 for e in EPS}
    smaller = {e: 0 for e in EPS}
    entries = 0
    for i, ks in enumerate(groups.values()):
        A = values[ks].astype(np.float64)
        N = A.shape[0]
        entries += N
        strips = A.reshape(N, T2 // STRIP, STRIP) if T2 % STRIP == 0 else A.reshape(N, T2 // 16, 16)
        general = int((~np.all(strips == strips[:, :, :1], axis=2)).sum()) * strips.shape[2]
        streamed_now += general
        U, s, Vt = np.linalg.svd(A, full_matrices=False)
        residual_max = [np.abs(A).max()]
        approx = np.zeros_like(A)
        for r in range(1, N + 1):
            approx += np.outer(U[:, r - 1] * s[r - 1], Vt[r - 1])
            residual_max.append(np.abs(A - approx).max())
            if residual_max[-1] <= min(EPS):
                break
        residual_max = np.array(residual_max)
        for e in EPS:
            ok = np.nonzero(residual_max <= e)[0]
            r = int(ok[0]) if ok.size else N
            rank_sum[e] += r
            cost = r * (T2 + N)  # values, at the same bytes per value as the stored form
            low_rank[e] += min(cost, general)
            smaller[e] += cost < general
        if not as_json and i % 32 == 0:
            print(f"\r{i + 1} of {len(groups)} tiles", end="", file=sys.stderr)
    if not as_json:
        print(file=sys.stderr)
    tiles = len(groups)
    result = {
        "tiles": tiles,
        "entries_per_tile_mean": entries / tiles,
        "streamed_values_now": streamed_now,
        "rows": [
            {
                "max_residual": e,
                "rank_mean": rank_sum[e] / tiles,
                "tiles_smaller_low_rank": smaller[e],
                "values_low_rank_where_smaller": low_rank[e],
                "of_now": low_rank[e] / streamed_now,
            }
            for e in EPS
        ],
    }
    if as_json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"{tiles} tiles, {entries / tiles:.1f} entries each on average; streamed now: "
          f"{streamed_now / 1e6:.1f} M values (zero and constant strips skipped)")
    print("max residual  mean rank  tiles smaller as low rank  values, low rank where smaller  of now")
    for row in result["rows"]:
        print(f"{row['max_residual']:12.2e}  {row['rank_mean']:9.1f}  {row['tiles_smaller_low_rank']:25d}  "
              f"{row['values_low_rank_where_smaller'] / 1e6:28.1f} M  {row['of_now']:6.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
