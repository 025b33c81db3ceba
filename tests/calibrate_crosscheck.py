#!/usr/bin/python3
"""skyshade calibrate, checked from outside: solve a synthetic corners.vnl made by mrcal's own
Python (known truth, 0.3 px noise) through the CLI, then load the written model with mrcal's
Python and project: it must read our file, and agree with the truth to 0.1 px where corners were.

usage: calibrate_crosscheck.py SKYSHADE_EXE WORKDIR
"""
import json
import os
import subprocess
import sys

import numpy as np
import mrcal

exe, work = sys.argv[1], sys.argv[2]
os.makedirs(work, exist_ok=True)
rng = np.random.default_rng(5)
W, H = 800, 600
truth = mrcal.cameramodel(intrinsics=("LENSMODEL_OPENCV4",
                                      np.array([420.0, 421.5, 401.25, 297.5, -0.08, 0.012, 0.0004, -0.0003])),
                          imagersize=(W, H))
Nw, Nh, spacing = 10, 8, 0.04
board = mrcal.ref_calibration_object(Nw, Nh, spacing)  # (Nh, Nw, 3)
centre = np.array([(Nw - 1) * spacing / 2, (Nh - 1) * spacing / 2, 0])
rows = ["# filename x y level"]
seen = []
nviews = 0
while nviews < 100:
    d = rng.normal(size=3)
    d[2] = abs(d[2]) + 1.2
    d /= np.linalg.norm(d)
    r = rng.uniform(-0.9, 0.9, size=3)
    R = mrcal.R_from_r(r)
    rng_m = rng.uniform(0.25, 0.8)
    t = d * rng_m - R @ centre
    p = board.reshape(-1, 3) @ R.T + t
    if np.any(p[:, 2] <= 0.05):
        continue
    # the board's front must face the camera
    if (R[:, 2] @ (R @ centre + t)) <= 0:
        continue
    q = mrcal.project(p, *truth.intrinsics()) + rng.normal(scale=0.3, size=(len(p), 2))
    ok = (q[:, 0] >= 0) & (q[:, 1] >= 0) & (q[:, 0] <= W - 1) & (q[:, 1] <= H - 1)
    if ok.sum() < 20:
        continue
    name = f"view{nviews:03d}.png"
    for i in range(len(q)):
        if ok[i]:
            rows.append(f"{name} {q[i,0]:.6f} {q[i,1]:.6f} 0")
            seen.append(q[i])
        else:
            rows.append(f"{name} - - -")
    nviews += 1
vnl = os.path.join(work, "corners.vnl")
with open(vnl, "w") as f:
    f.write("\n".join(rows) + "\n")
out = os.path.join(work, "solved.cameramodel")
cmd = [exe, "calibrate", "--corners", vnl, "--lensmodel", "LENSMODEL_OPENCV4", "--imagersize", str(W), str(H),
       "--object-spacing", str(spacing), "--object-width-n", str(Nw), "--object-height-n", str(Nh),
       "--focal", "420", "--out", out, "--report", os.path.join(work, "report"), "--json", "--quiet"]
res = subprocess.run(cmd, capture_output=True, text=True)
if res.returncode != 0:
    sys.exit(f"calibrate failed ({res.returncode}):\n{res.stdout}\n{res.stderr}")
summary = json.loads(res.stdout.strip().splitlines()[-1])
for key in ("rms_px", "worst_px", "noutliers", "nobservations", "wall_s"):
    assert key in summary, key
assert abs(summary["rms_px"] - 0.3) < 0.03, summary["rms_px"]
for f in ("report.md", "report.json", "residuals.svg", "coverage.svg", "view_rms.svg", "uncertainty.svg"):
    assert os.path.exists(os.path.join(work, "report", f)), f
# Both RMS statistics, each named (mrcal's is what a peer prints; it counts every measurement).
assert 0 < summary["rms_mrcal_px"] <= summary["rms_px"] * 1.001, (summary["rms_mrcal_px"], summary["rms_px"])
with open(os.path.join(work, "report", "report.md")) as f:
    md = f.read()
assert "RMS (per coordinate, over the inliers)" in md and "RMS, mrcal's statistic" in md, md[:2000]
assert "## Verdict" in md or "verdict" in md.lower(), md[:2000]

solved = mrcal.cameramodel(out)  # mrcal's own reader must take our file
assert solved.intrinsics()[0] == "LENSMODEL_OPENCV4"
# Projection difference where corners were seen, with the implied rotation fitted (as mrcal does).
seen = np.array(seen)
v_truth = mrcal.unproject(seen, *truth.intrinsics(), normalize=True)
v_solved = mrcal.unproject(seen, *solved.intrinsics(), normalize=True)
U, _, Vt = np.linalg.svd(v_solved.T @ v_truth)
D = np.diag([1, 1, np.sign(np.linalg.det(U @ Vt))])
R = U @ D @ Vt
err = np.linalg.norm(mrcal.project(v_truth @ R.T, *solved.intrinsics()) - seen, axis=-1)
med = float(np.median(err))
print(f"calibrate crosscheck: RMS {summary['rms_px']:.4f} px, projection error vs truth median {med:.4f} px, "
      f"p95 {np.percentile(err, 95):.4f} px over {len(seen)} observed corners")
assert med < 0.1, med

# The same solve with mrcal_optimize doing the final stage (--solver mrcal): the default own solver
# must land on the same model, and an unknown solver is a usage error naming it.
out_ref = os.path.join(work, "solved-mrcal.cameramodel")
res = subprocess.run(cmd[:cmd.index("--out") + 1] + [out_ref, "--json", "--quiet", "--no-uncertainty",
                                                     "--solver", "mrcal"], capture_output=True, text=True)
if res.returncode != 0:
    sys.exit(f"calibrate --solver mrcal failed ({res.returncode}):\n{res.stdout}\n{res.stderr}")
ref = json.loads(res.stdout.strip().splitlines()[-1])
assert ref["stages"][-1]["solver"] == "mrcal", ref["stages"][-1]
assert summary["stages"][-1]["solver"] == "skyshade", summary["stages"][-1]
assert abs(ref["rms_px"] - summary["rms_px"]) < 1e-4, (ref["rms_px"], summary["rms_px"])
assert ref["noutliers"] == summary["noutliers"], (ref["noutliers"], summary["noutliers"])
ref_model = mrcal.cameramodel(out_ref)
d = np.linalg.norm(mrcal.project(v_solved, *solved.intrinsics()) - mrcal.project(v_solved, *ref_model.intrinsics()),
                   axis=-1)
print(f"calibrate crosscheck: own solver vs mrcal_optimize: max projection difference {d.max():.2e} px")
assert d.max() < 1e-3, d.max()
bad = subprocess.run(cmd + ["--solver", "banana"], capture_output=True, text=True)
assert bad.returncode == 2 and "banana" in bad.stderr, (bad.returncode, bad.stderr)
