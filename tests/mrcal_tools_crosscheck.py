#!/usr/bin/python3
"""skyshade's calibrated models, checked by mrcal's own Python and tools (issue 27, part 1).

A synthetic corners.vnl (mrcal's own projection through a wide OPENCV4 lens, 0.3 px noise, a gross
error every tenth view) is solved by `skyshade calibrate --cross-validate` with a splined model
(regularization, the core-held and core-free final stages, outlier rejection). Then:
- the model carries optimization_inputs mrcal reads: the archive is a ZIP of deflated .npy files,
  with the keys, dtypes and shapes mrcal-calibrate-cameras writes, and mrcal's own serializer
  gives back the same arrays;
- mrcal.optimizer_callback on them reproduces skyshade's final residuals (inlier RMS and mrcal's
  statistic within 1e-6 px, the same outliers);
- mrcal.projection_uncertainty agrees with skyshade's at the centre and the corners (5 %);
- mrcal.optimize from them stays at the minimum (a re-solve: cost and projection unchanged);
- mrcal's command-line tools run headless (--hardcopy) and write their plots;
- skyshade's cross-validation difference agrees with mrcal.projection_diff on the two half models.

usage: mrcal_tools_crosscheck.py SKYSHADE_EXE WORKDIR
"""
import base64
import copy
import io
import json
import os
import subprocess
import sys
import zipfile

import numpy as np
import mrcal

exe, work = sys.argv[1], sys.argv[2]
os.makedirs(work, exist_ok=True)
W, H = 800, 600
Nw, Nh, spacing = 10, 8, 0.04
LENSMODEL = "LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx=10_Ny=8_fov_x_deg=120"


def make_corners(path, nviews, seed):
    rng = np.random.default_rng(seed)
    truth = mrcal.cameramodel(intrinsics=("LENSMODEL_OPENCV4",
                                          np.array([420.0, 421.5, 401.25, 297.5, -0.08, 0.012, 0.0004, -0.0003])),
                              imagersize=(W, H))
    board = mrcal.ref_calibration_object(Nw, Nh, spacing).reshape(-1, 3)
    centre = np.array([(Nw - 1) * spacing / 2, (Nh - 1) * spacing / 2, 0])
    rows = ["# filename x y level"]
    n = 0
    while n < nviews:
        d = rng.normal(size=3)
        d[2] = abs(d[2]) + 1.2
        d /= np.linalg.norm(d)
        R = mrcal.R_from_r(rng.uniform(-0.9, 0.9, size=3))
        t = d * rng.uniform(0.25, 0.8) - R @ centre
        p = board @ R.T + t
        if np.any(p[:, 2] <= 0.05) or (R[:, 2] @ (R @ centre + t)) <= 0:
            continue
        q = mrcal.project(p, *truth.intrinsics()) + rng.normal(scale=0.3, size=(len(p), 2))
        ok = (q[:, 0] >= 0) & (q[:, 1] >= 0) & (q[:, 0] <= W - 1) & (q[:, 1] <= H - 1)
        if ok.sum() < 20:
            continue
        if n % 10 == 3:  # a gross error on one corner: outlier rejection must mark it
            i = np.flatnonzero(ok)[0]
            q[i] += 6.0
            ok[i] = 0 <= q[i, 0] <= W - 1 and 0 <= q[i, 1] <= H - 1
        for i in range(len(q)):
            rows.append(f"view{n:03d}.png {q[i,0]:.6f} {q[i,1]:.6f} 0" if ok[i] else f"view{n:03d}.png - - -")
        n += 1
    with open(path, "w") as f:
        f.write("\n".join(rows) + "\n")


vnl = os.path.join(work, "corners.vnl")
make_corners(vnl, 60, 5)
model_path = os.path.join(work, "solved.cameramodel")
report = os.path.join(work, "report")


def calibrate_cmd(corners, out):
    return [exe, "calibrate", "--corners", corners, "--lensmodel", LENSMODEL, "--imagersize", str(W), str(H),
            "--object-spacing", str(spacing), "--object-width-n", str(Nw), "--object-height-n", str(Nh),
            "--focal", "420", "--out", out, "--json", "--quiet", "--cross-validate"]


cmd = calibrate_cmd(vnl, model_path) + ["--report", report]
res = subprocess.run(cmd, capture_output=True, text=True)
if res.returncode != 0:
    sys.exit(f"calibrate failed ({res.returncode}):\n{res.stdout}\n{res.stderr}")
summary = json.loads(res.stdout.strip().splitlines()[-1])
with open(os.path.join(report, "report.json")) as f:
    rep = json.load(f)
assert summary["noutliers"] >= 5, summary["noutliers"]  # the gross errors were found

# --- the archive, as mrcal's Python stores it -------------------------------------------------
model = mrcal.cameramodel(model_path)
assert model.icam_intrinsics() == 0
oi = model.optimization_inputs()
assert oi is not None, "no optimization_inputs in the model"
raw = base64.b85decode(model._optimization_inputs_string)
with zipfile.ZipFile(io.BytesIO(raw)) as z:
    assert z.testzip() is None
    assert all(i.compress_type == zipfile.ZIP_DEFLATED for i in z.infolist())
expected = {  # what mrcal-calibrate-cameras 2.2 stores (and imagepaths)
    "intrinsics": ("float64", (1, mrcal.lensmodel_num_params(LENSMODEL))),
    "extrinsics_rt_fromref": ("float64", (0, 6)),
    "observations_board": ("float64", (summary["nviews_used"], Nh, Nw, 3)),
    "frames_rt_toref": ("float64", (summary["nviews_used"], 6)),
    "indices_frame_camintrinsics_camextrinsics": ("int32", (summary["nviews_used"], 3)),
    "imagersizes": ("int32", (1, 2)),
    "calobject_warp": ("float64", (2,)),
    "imagepaths": (None, (summary["nviews_used"],)),
}
for key, (dtype, shape) in expected.items():
    assert isinstance(oi[key], np.ndarray) and oi[key].shape == shape, (key, getattr(oi[key], "shape", oi[key]))
    assert dtype is None or oi[key].dtype == np.dtype(dtype), (key, oi[key].dtype)
for key in ("points", "observations_point", "indices_point_camintrinsics_camextrinsics"):
    assert oi[key] is None, key
for key in ("do_optimize_intrinsics_core", "do_optimize_intrinsics_distortions", "do_optimize_extrinsics",
            "do_optimize_frames", "do_optimize_calobject_warp", "do_apply_outlier_rejection",
            "do_apply_regularization", "verbose"):
    assert type(oi[key]) is bool, (key, type(oi[key]))
assert oi["lensmodel"] == LENSMODEL and oi["calibration_object_spacing"] == spacing
assert oi["do_optimize_extrinsics"] and oi["do_apply_regularization"] and oi["do_apply_outlier_rejection"]
assert list(oi["imagepaths"][:2]) == ["view000.png", "view001.png"], oi["imagepaths"][:2]
assert np.array_equal(oi["intrinsics"][0], np.array(model.intrinsics()[1]))  # the model's own intrinsics
# mrcal's serializer on what it read gives back the same arrays (so mrcal writes what we wrote).
again = mrcal.cameramodel(optimization_inputs=copy.deepcopy(oi), icam_intrinsics=0).optimization_inputs()
assert sorted(again) == sorted(oi)
for key in oi:
    a, b = oi[key], again[key]
    assert (a is None and b is None) or np.array_equal(np.asarray(a), np.asarray(b)), key

# --- the residuals ----------------------------------------------------------------------------
_, x, _, factorization = mrcal.optimizer_callback(**oi)
assert factorization is not None
obs = oi["observations_board"].reshape(-1, 3)
xb = x[:2 * len(obs)].reshape(-1, 2)
inliers = obs[:, 2] > 0
rms_inliers = float(np.sqrt(np.mean(xb[inliers] ** 2)))
rms_mrcal = float(np.sqrt(np.sum(x ** 2) / len(x)))
print(f"residuals: mrcal's callback on the model's inputs: inlier RMS {rms_inliers:.9f} px (skyshade "
      f"{rep['rms_px']:.9f}), mrcal's statistic {rms_mrcal:.9f} px (skyshade {rep['rms_mrcal_px']:.9f})")
assert abs(rms_inliers - rep["rms_px"]) < 1e-6, (rms_inliers, rep["rms_px"])
assert abs(rms_mrcal - rep["rms_mrcal_px"]) < 1e-6, (rms_mrcal, rep["rms_mrcal_px"])
nmissing = int(np.sum(obs[:, 2] < 0)) - rep["noutliers"]
assert nmissing + rep["noutliers"] + int(inliers.sum()) == len(obs)
assert int(inliers.sum()) == rep["nobservations"] - rep["noutliers"], (int(inliers.sum()), rep["nobservations"])
assert rep["nviews_used"] == rep["nviews"]  # so frame i is view i
for i, vr in enumerate(rep["views"][:10]):  # per view too
    sel = slice(i * Nw * Nh, (i + 1) * Nw * Nh)
    r = float(np.sqrt(np.mean(xb[sel][inliers[sel]] ** 2)))
    assert abs(r - vr["rms_px"]) < 1e-6, (vr["image"], r, vr["rms_px"])

# --- the projection uncertainty ---------------------------------------------------------------
g = rep["uncertainty"]["grid"]
nx, ny = len(g["u_px"]), len(g["v_px"])
q = np.array([[u, v] for v in g["v_px"] for u in g["u_px"]])
ours = np.array(g["sigma_px"], dtype=float).ravel()
theirs = mrcal.projection_uncertainty(mrcal.unproject(q, *model.intrinsics(), normalize=True), model,
                                      atinfinity=True, what="worstdirection-stdev")
ratio = theirs / ours
centre = (ny // 2) * nx + nx // 2
corners = [0, nx - 1, (ny - 1) * nx, ny * nx - 1]
print(f"uncertainty: mrcal/skyshade at the centre {ratio[centre]:.6f} ({theirs[centre]:.4f} px), corners "
      f"{', '.join(f'{ratio[k]:.6f}' for k in corners)}, whole grid {np.nanmin(ratio):.6f} .. {np.nanmax(ratio):.6f}")
for k in [centre] + corners:
    assert abs(ratio[k] - 1) < 0.05, (k, theirs[k], ours[k])

# --- a re-solve from the inputs stays at the minimum --------------------------------------------
resolved = copy.deepcopy(oi)
stats = mrcal.optimize(**resolved)
cost0, cost1 = float(np.sum(x ** 2)), float(np.sum(stats["x"] ** 2))
assert stats["Noutliers"] == int(np.sum(obs[:, 2] < 0)), (stats["Noutliers"], int(np.sum(obs[:, 2] < 0)))
resolved_model = mrcal.cameramodel(optimization_inputs=resolved, icam_intrinsics=0)
d = mrcal.projection_diff([model, resolved_model], gridn_width=30, use_uncertainties=False,
                          focus_radius=10 * W)[0]
print(f"re-solve by mrcal.optimize: cost {cost0:.9g} -> {cost1:.9g} ({(cost0 - cost1) / cost0:.2e} of it), "
      f"projection difference median {np.nanmedian(d):.2e} px, max {np.nanmax(d):.2e} px")
assert (cost0 - cost1) / cost0 < 1e-5, (cost0, cost1)
assert np.nanmedian(d) < 0.005, np.nanmedian(d)

# --- mrcal's tools, headless --------------------------------------------------------------------
halves = [h["model"] for h in rep["cross_validation"]["halves"]]
tools = [
    ["mrcal-show-projection-uncertainty", "--gridn", "16", "12", model_path],
    ["mrcal-show-residuals", "--vectorfield", model_path],
    ["mrcal-show-residuals", "--histogram", model_path],
    ["mrcal-show-residuals-board-observation", "--from-worst", model_path, "0"],
    ["mrcal-show-projection-diff", "--gridn", "16", "12"] + halves,
    ["mrcal-show-geometry", "--show-calobjects", model_path],
]
for k, tool in enumerate(tools):
    plot = os.path.join(work, f"tool{k}.png")
    if os.path.exists(plot):
        os.remove(plot)
    r = subprocess.run(tool + ["--hardcopy", plot], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, (tool, r.returncode, r.stderr[-2000:])
    assert os.path.getsize(plot) > 1000, (tool, plot)
    print(f"ran {' '.join(os.path.basename(t) if t.startswith(work) else t for t in tool)} --hardcopy: ok")

# --- cross-validation against mrcal.projection_diff -------------------------------------------
cv = rep["cross_validation"]
assert cv["ok"] and cv["weighted_by_uncertainty"], cv["failure"]
assert os.path.exists(os.path.join(report, "cross_validation.svg"))
assert "## Cross-validation" in open(os.path.join(report, "report.md")).read()
half_models = [mrcal.cameramodel(h) for h in halves]
cg = cv["grid"]
difflen, _, q0, Rt = mrcal.projection_diff(half_models, gridn_width=len(cg["u_px"]))
assert np.allclose(q0[0, :, 0], cg["u_px"]) and np.allclose(q0[:, 0, 1], cg["v_px"])
observed = np.array(cg["observed"], dtype=bool)
ours = np.array(cg["diff_px"], dtype=float)
m_med, s_med = float(np.nanmedian(difflen[observed])), cv["median_px"]
print(f"cross-validation where both halves saw the board ({cv['nobserved']} points): median skyshade "
      f"{s_med:.5f} px, mrcal.projection_diff {m_med:.5f} px; p95 {cv['p95_px']:.4f} / "
      f"{np.nanpercentile(difflen[observed], 95):.4f} px; largest point difference "
      f"{np.nanmax(np.abs(difflen[observed] - ours[observed])):.2e} px; uncertainty predicts "
      f"{cv['expected_median_px']:.4f} px")
assert abs(m_med - s_med) < max(0.02, 0.1 * m_med), (m_med, s_med)
assert np.nanmax(np.abs(difflen[observed] - ours[observed])) < 0.02

# Image names are bytes: UTF-8 comes through as it is, an invalid byte as U+FFFD.
named = os.path.join(work, "named.vnl")
make_corners(named, 12, 7)
with open(named, "rb") as f:
    text = f.read().replace(b"view000.png", "vüe-é.png".encode()).replace(b"view001.png", b"bad\xff.png")
with open(named, "wb") as f:
    f.write(text)
named_model = os.path.join(work, "named.cameramodel")
r = subprocess.run(calibrate_cmd(named, named_model)[:-1] + ["--no-uncertainty"], capture_output=True)
assert r.returncode == 0, (r.returncode, r.stderr[-1000:])
paths = list(mrcal.cameramodel(named_model).optimization_inputs()["imagepaths"][:2])
assert paths == ["vüe-é.png", "bad\ufffd.png"], paths

# A half without enough views is refused by name, not a crash.
few = os.path.join(work, "few.vnl")
make_corners(few, 8, 6)
bad = subprocess.run(calibrate_cmd(few, os.path.join(work, "few.cameramodel")), capture_output=True, text=True)
assert bad.returncode != 0 and "cross-validation half" in bad.stderr, (bad.returncode, bad.stderr[-500:])
print("mrcal tools crosscheck: ok")
