#!/usr/bin/python3
"""yac's AprilGrid detections (grid0/cam0/data/<ts>.csv) as a corners.vnl in skyshade's lattice
order, and the distance of a skyshade corners.vnl to them (docs/DETECTION.md, Kalibr AprilGrid).

yac's board frame: origin at tag 0's bottom-left corner, x right, y UP (metres, p_x p_y);
skyshade's: origin at the top-left lattice point, y down, pitch board.json's spacing_m. So
col = p_x / spacing, row = (height_n - 1) - p_y / spacing. yac's pixels are OpenCV's (centre of
the first pixel = 0, as skyshade's). Usage:
  yac_corners.py BOARD.json GRID_DIR [--write OUT.vnl] [--compare OURS.vnl]
"""
import argparse, glob, json, math, os, sys


def yac_points(board, grid_dir):
    lat = board["lattice"]
    w, h, s = lat["width_n"], lat["height_n"], lat["spacing_m"]
    out = {}
    for f in sorted(glob.glob(os.path.join(grid_dir, "*.csv"))):
        ts = os.path.basename(f)[:-4]
        pts = {}
        for line in open(f):
            if line.startswith("#") or not line.strip():
                continue
            v = line.strip().split(",")
            kx, ky, px, py = float(v[5]), float(v[6]), float(v[7]), float(v[8])
            col, rfb = px / s, py / s
            if abs(col - round(col)) > 1e-6 or abs(rfb - round(rfb)) > 1e-6:
                sys.exit(f"{f}: board point ({px}, {py}) is not on the lattice of {s} m")
            idx = (h - 1 - round(rfb)) * w + round(col)
            pts[idx] = (kx, ky)
        out[ts] = pts
    return out


def read_vnl(path):
    views = {}
    for line in open(path):
        if line.startswith("#"):
            continue
        f, x, y, wgt = line.split()
        ts = os.path.splitext(os.path.basename(f))[0]
        views.setdefault(ts, []).append(None if x == "-" or float(wgt) < 0 else (float(x), float(y)))
    return views


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("board")
    ap.add_argument("grid_dir")
    ap.add_argument("--write")
    ap.add_argument("--compare")
    ap.add_argument("--image-dir", default="")
    ap.add_argument("--without-outer-corners", action="store_true",
                    help="leave out the board's 4 outermost corners (the real board's screws cover their squares)")
    a = ap.parse_args()
    board = json.load(open(a.board))
    n = board["lattice"]["width_n"] * board["lattice"]["height_n"]
    ref = yac_points(board, a.grid_dir)
    if a.without_outer_corners:
        w = board["lattice"]["width_n"]
        outer = {0, w - 1, n - w, n - 1}
        ref = {ts: {i: p for i, p in pts.items() if i not in outer} for ts, pts in ref.items()}
    if a.write:
        with open(a.write, "w") as o:
            o.write("# filename x y weight\n")
            for ts, pts in ref.items():
                name = os.path.join(a.image_dir, ts + ".jpg")
                for i in range(n):
                    p = pts.get(i)
                    o.write(f"{name} - - -1\n" if p is None else f"{name} {p[0]:.6f} {p[1]:.6f} 1\n")
    if a.compare:
        ours = read_vnl(a.compare)
        nref = found = extra = 0
        d = []
        far = []
        for ts, pts in ref.items():
            v = ours.get(ts, [None] * n)
            nref += len(pts)
            for i, p in enumerate(v):
                if p is None or (a.without_outer_corners and i in outer):
                    continue
                q = pts.get(i)
                if q is None:
                    extra += 1
                    continue
                found += 1
                e = math.hypot(p[0] - q[0], p[1] - q[1])
                d.append(e)
                if e > 2:
                    far.append((ts, i, e))
        d.sort()
        q = lambda f: d[min(len(d) - 1, int(f * len(d)))]
        print(f"reference corners {nref}; found {found} ({100 * found / nref:.1f} %); not in the reference {extra}")
        print(f"distance to the reference px: median {q(0.5):.3f} p90 {q(0.9):.3f} p99 {q(0.99):.3f} max {d[-1]:.3f}; "
              f"> 2 px: {len(far)}")


if __name__ == "__main__":
    main()
