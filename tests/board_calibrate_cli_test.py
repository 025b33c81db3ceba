#!/usr/bin/python3
"""The technician's path through the CLI, end to end on images: `skyshade board` writes a board,
views of it are rendered here through a known lens (mrcal's projection, 2x2 supersampled),
`skyshade detect --tags` finds the board's tags in the printed PNG where the board's geometry
puts them, `skyshade detect --board` writes a corners.vnl that mrcal's own reader takes, and
`skyshade calibrate --images` recovers the lens from the images.

usage: board_calibrate_cli_test.py SKYSHADE_EXE WORKDIR
"""
import glob
import json
import math
import os
import subprocess
import sys

import numpy as np
import mrcal

exe, work = sys.argv[1], sys.argv[2]
os.makedirs(work, exist_ok=True)


def run(*args):
    res = subprocess.run([exe, *args], capture_output=True, text=True)
    if res.returncode != 0:
        sys.exit(f"skyshade {' '.join(args)} failed ({res.returncode}):\n{res.stdout}\n{res.stderr}")
    return res.stdout


# ---- The board: 5 x 4 tag36h11, 40 mm tags, gap = tag size, 10 mm margin, at 150 dpi.
board_dir = os.path.join(work, "board")
dpi = 150
meta = json.loads(run("board", "--cols", "5", "--rows", "4", "--tag-size-mm", "40", "--margin-mm", "10",
                      "--dpi", str(dpi), "--out", board_dir, "--json").strip().splitlines()[-1])
texture = mrcal.load_image(meta["files"]["png"], bits_per_pixel=8, channels=1).astype(float)
ppm = dpi / 0.0254
tag, margin, pitch = 0.040, 0.010, 0.080
origin_px = math.floor(-margin * ppm + 1e-6)  # the raster's first pixel edge, in board pixels

# ---- detect --tags on the flat board: every tag, where the geometry puts it, AprilTag's order.
det = json.loads(run("detect", "--tags", "tag36h11", meta["files"]["png"], "--json").strip().splitlines()[-1])
ids = sorted(d["id"] for d in det["detections"])
assert ids == list(range(20)), ids
worst = 0.0
for d in det["detections"]:
    col, row = d["id"] % 5, d["id"] // 5
    # The raster colours a pixel by the pattern at its centre, so an edge at e (board pixels from
    # the raster's first edge) falls on the pixel boundary ceil(e - 0.5); pixel (0,0) is the
    # centre of the top-left pixel, so that boundary is at ceil(e - 0.5) - 0.5.
    def edge(e_m):
        return math.ceil(e_m * ppm - origin_px - 0.5) - 0.5
    x0, y0 = edge(col * pitch), edge(row * pitch)
    x1, y1 = edge(col * pitch + tag), edge(row * pitch + tag)
    # AprilTag's order for an upright tag: bottom-left, bottom-right, top-right, top-left.
    expected = np.array([[x0, y1], [x1, y1], [x1, y0], [x0, y0]])
    c = np.array(d["corners"])
    assert c.shape == (4, 2), c
    worst = max(worst, float(np.abs(c - expected).max()))
print(f"board_calibrate_cli: detect --tags on the printed board: 20 of 20 tags, worst corner {worst:.3f} px")
assert worst < 0.05, worst

# ---- Views of the board through a known lens (OPENCV4, 800x600), rendered by ray casting.
W, H = 800, 600
truth = mrcal.cameramodel(intrinsics=("LENSMODEL_OPENCV4",
                                      np.array([420.0, 421.5, 401.25, 297.5, -0.08, 0.012, 0.0004, -0.0003])),
                          imagersize=(W, H))
xs, ys = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
sub = [(-0.25, -0.25), (0.25, -0.25), (-0.25, 0.25), (0.25, 0.25)]
rays = [mrcal.unproject(np.stack([xs + dx, ys + dy], axis=-1), *truth.intrinsics()) for dx, dy in sub]
board_w = texture.shape[1] / ppm
board_h = texture.shape[0] / ppm
centre_board = np.array([board_w / 2, board_h / 2, 0.0])  # in the texture's frame (metres)
rng = np.random.default_rng(7)
views = []
while len(views) < 14:
    d = rng.normal(size=3)
    d[2] = abs(d[2]) + 2.0
    d /= np.linalg.norm(d)
    R = mrcal.R_from_r(rng.uniform(-0.7, 0.7, size=3))
    t = d * rng.uniform(0.35, 0.6) - R @ centre_board
    # The printed side faces the camera: the board's z (x right, y down on the print) points away.
    if (R[:, 2] @ (R @ centre_board + t)) <= 0:
        continue
    corners = np.array([[0, 0, 0], [board_w, 0, 0], [0, board_h, 0], [board_w, board_h, 0]]) @ R.T + t
    q = mrcal.project(corners, *truth.intrinsics())
    if np.any(corners[:, 2] < 0.1) or np.any(q < 10) or np.any(q[:, 0] > W - 11) or np.any(q[:, 1] > H - 11):
        continue
    n = R[:, 2]
    image = np.zeros((H, W))
    for v in rays:
        s = (n @ t) / (v @ n)
        b = (s[..., None] * v - t) @ R  # board-frame points (x, y, ~0)
        u, w = b[..., 0] * ppm - 0.5, b[..., 1] * ppm - 0.5
        inside = (u >= 0) & (w >= 0) & (u < texture.shape[1] - 1) & (w < texture.shape[0] - 1) & (s > 0)
        u0 = np.clip(np.floor(u).astype(int), 0, texture.shape[1] - 2)
        w0 = np.clip(np.floor(w).astype(int), 0, texture.shape[0] - 2)
        fu, fw = np.clip(u - u0, 0, 1), np.clip(w - w0, 0, 1)
        val = (texture[w0, u0] * (1 - fu) * (1 - fw) + texture[w0, u0 + 1] * fu * (1 - fw) +
               texture[w0 + 1, u0] * (1 - fu) * fw + texture[w0 + 1, u0 + 1] * fu * fw)
        image += np.where(inside, val, 110.0) / len(rays)
    image += rng.normal(scale=1.5, size=image.shape)
    path = os.path.join(work, f"view{len(views):02d}.png")
    mrcal.save_image(path, np.clip(np.round(image), 0, 255).astype(np.uint8))
    views.append(path)

# ---- detect --board -> corners.vnl, read by mrcal's own reader as the peer would.
vnl = os.path.join(work, "corners.vnl")
run("detect", "--board", meta["files"]["json"], "--images", os.path.join(work, "view*.png"), "--out", vnl, "--quiet")
Nw, Nh = meta["lattice"]["width_n"], meta["lattice"]["height_n"]
obs, _, files = mrcal.compute_chessboard_corners(Nw, Nh, globs_per_camera=(os.path.join(work, "view*.png"),),
                                                 corners_cache_vnl=vnl, weight_column_kind="weight")
seen = int((obs[..., 2] > 0).sum())
print(f"board_calibrate_cli: corners.vnl read by mrcal: {len(files)} views, {seen} of {obs[..., 2].size} points")
assert len(files) == len(views), (len(files), len(views))
assert seen >= 0.9 * obs[..., 2].size, seen

# ---- calibrate --images: the lens recovered from the rendered images.
out = os.path.join(work, "solved.cameramodel")
summary = json.loads(run("calibrate", "--images", os.path.join(work, "view*.png"), "--board", meta["files"]["json"],
                         "--lensmodel", "LENSMODEL_OPENCV4", "--focal", "420", "--out", out, "--json",
                         "--quiet").strip().splitlines()[-1])
assert summary["ok"], summary.get("verdict")
solved = mrcal.cameramodel(out)
# Projection difference to the truth over the image's inner 80 % (where the views put corners),
# the implied rotation fitted as mrcal does.
grid = np.stack(np.meshgrid(np.linspace(0.1 * W, 0.9 * W, 20), np.linspace(0.1 * H, 0.9 * H, 15)), axis=-1).reshape(-1, 2)
v_truth = mrcal.unproject(grid, *truth.intrinsics(), normalize=True)
v_solved = mrcal.unproject(grid, *solved.intrinsics(), normalize=True)
U, _, Vt = np.linalg.svd(v_solved.T @ v_truth)
R = U @ np.diag([1, 1, np.sign(np.linalg.det(U @ Vt))]) @ Vt
err = np.linalg.norm(mrcal.project(v_truth @ R.T, *solved.intrinsics()) - grid, axis=-1)
print(f"board_calibrate_cli: calibrate --images: RMS {summary['rms_px']:.4f} px over {summary['nobservations']} "
      f"points, projection error vs truth median {np.median(err):.4f} px, p95 {np.percentile(err, 95):.4f} px")
assert summary["rms_px"] < 0.2, summary["rms_px"]
assert np.median(err) < 0.15, np.median(err)

# ---- board --kalibr: Kalibr's default AprilGrid (tagSpacing 0.3) and a checkerboard, as printed;
# a hostile value is refused naming it.
def kalibr(name, text, ok=True):
    path = os.path.join(work, name + ".yaml")
    with open(path, "w") as f:
        f.write(text)
    res = subprocess.run([exe, "board", "--kalibr", path, "--out", os.path.join(work, name), "--dpi", "30", "--json"],
                         capture_output=True, text=True)
    assert (res.returncode == 0) == ok, (name, res.returncode, res.stdout, res.stderr)
    return json.loads(res.stdout.strip().splitlines()[-1]) if ok else res.stderr


grid = kalibr("kalibr_grid", "target_type: 'aprilgrid'\ntagCols: 6\ntagRows: 6\ntagSize: 0.088\ntagSpacing: 0.3\n")
assert (grid["lattice"]["width_n"], grid["border_bits"], grid["corner_squares"]) == (76, 2, True), grid
cb = kalibr("kalibr_cb", "target_type: checkerboard\ntargetCols: 6\ntargetRows: 7\nrowSpacingMeters: 0.06\n"
            "colSpacingMeters: 0.06\n")
assert (cb["layout"], cb["lattice"]["width_n"], cb["lattice"]["height_n"]) == ("chessboard", 6, 7), cb
err = kalibr("kalibr_bad", "target_type: aprilgrid\ntagCols: 6\ntagRows: 6\ntagSize: 0.088\ntagSpacing: -0.3\n", ok=False)
assert "-0.3" in err, err
print("board_calibrate_cli: board --kalibr: tagSpacing 0.3 -> 76 x 76 lattice, checkerboard 6 x 7, -0.3 refused")
