#!/usr/bin/python3
"""Cross-checks `skyshade model project/unproject` against mrcal's own Python (the reference).

usage: mrcal_crosscheck.py SKYSHADE MODEL [MODEL ...]

For every model: a grid of pixels over the whole imager is unprojected by both, and the unit
vectors compared where skyshade gives a value (<= 1e-9 rad); those vectors and random rays in the
field of view are projected by both and compared (<= 1e-6 px). Also checks that skyshade marks
as invalid what mrcal cannot represent (no silent values behind an OPENCV camera).
"""
import subprocess
import sys

import numpy as np
import mrcal

TOL_RAD = 1e-9
TOL_PX = 1e-6


def run(skyshade, action, model, rows):
    text = "\n".join(" ".join(repr(float(x)) for x in r) for r in rows) + "\n"
    out = subprocess.run([skyshade, "model", action, model, "--status"], input=text,
                         capture_output=True, text=True, check=True).stdout.split("\n")
    values, status = [], []
    for line in out:
        if not line:
            continue
        fields = line.split()
        values.append([float(x) for x in fields[:-1]])
        status.append(fields[-1])
    return np.array(values), np.array(status)


def check_model(skyshade, path, rng):
    model = mrcal.cameramodel(path)
    lensmodel, intrinsics = model.intrinsics()
    W, H = model.imagersize()
    failures = []

    # Unproject a grid over the whole imager, edges included.
    u, v = np.meshgrid(np.linspace(0, W - 1, 61), np.linspace(0, H - 1, 41))
    q = np.stack((u.ravel(), v.ravel()), axis=-1)
    v_sky, st = run(skyshade, "unproject", path, q)
    ok = (st == "ok")
    v_ref = mrcal.unproject(q[ok], lensmodel, intrinsics, normalize=True)
    cosang = np.clip(np.sum(v_sky[ok] * v_ref, axis=-1), -1, 1)
    err_rad = np.arctan2(np.linalg.norm(np.cross(v_sky[ok], v_ref), axis=-1), cosang)
    worst_rad = float(np.max(err_rad)) if err_rad.size else float("nan")
    if not (err_rad.size > 0.5 * len(q)):
        failures.append(f"only {err_rad.size} of {len(q)} grid pixels unprojected")
    if not worst_rad <= TOL_RAD:
        failures.append(f"unproject differs from mrcal by {worst_rad:.3g} rad")
    bad = st[~ok]
    if np.any(np.isfinite(v_sky[~ok])):
        failures.append("a point flagged invalid still carries a value")

    # Project: the grid's rays plus random rays within 80 deg of the axis (95 % of the half
    # field of view for splined models, past 90 deg for the >180 deg lenses).
    max_deg = 80.0
    meta = mrcal.lensmodel_metadata_and_config(lensmodel)
    if "fov_x_deg" in meta:
        max_deg = 0.95 * meta["fov_x_deg"] / 2
    n = 2000
    th = np.radians(max_deg) * np.sqrt(rng.random(n))
    ph = rng.random(n) * 2 * np.pi
    p = np.stack((np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)), axis=-1)
    p = np.concatenate((p * rng.uniform(0.1, 100, (n, 1)), v_ref))
    q_sky, st_p = run(skyshade, "project", path, p)
    okp = (st_p == "ok")
    q_ref = mrcal.project(p[okp], lensmodel, intrinsics)
    err_px = np.linalg.norm(q_sky[okp] - q_ref, axis=-1)
    worst_px = float(np.max(err_px)) if err_px.size else float("nan")
    if not worst_px <= TOL_PX:
        failures.append(f"project differs from mrcal by {worst_px:.3g} px")
    if not okp.sum() > 0.5 * len(p):
        failures.append(f"only {okp.sum()} of {len(p)} rays projected")

    # Rays behind the camera: OPENCV models must refuse them (mrcal would put them on the image).
    behind = np.array([[0.3, 0.1, -1.0], [1.0, 0.0, -0.01], [0, 0, -1]])
    _, st_b = run(skyshade, "project", path, behind)
    if "OPENCV" in lensmodel and not np.all(st_b == "behind_camera"):
        failures.append(f"rays behind an OPENCV camera not refused: {st_b}")

    # A model skyshade writes must load in mrcal's Python with every digit intact.
    import os, tempfile
    with tempfile.TemporaryDirectory() as d:
        copy = os.path.join(d, "copy.cameramodel")
        subprocess.run([skyshade, "model", "copy", path, copy], check=True)
        lens2, intrinsics2 = mrcal.cameramodel(copy).intrinsics()
        if lens2 != lensmodel or not np.array_equal(intrinsics2, intrinsics):
            failures.append("a model skyshade wrote does not load in mrcal's Python unchanged")
        if not np.array_equal(mrcal.cameramodel(copy).extrinsics_rt_fromref(), model.extrinsics_rt_fromref()):
            failures.append("extrinsics changed in a model skyshade wrote")

    print(f"{path}: {lensmodel}")
    print(f"  unproject {err_rad.size}/{len(q)} grid pixels, worst {worst_rad:.3g} rad "
          f"(tolerance {TOL_RAD:g}); invalid: {dict(zip(*np.unique(bad, return_counts=True)))}")
    beyond = int(np.sum(okp & (p[:, 2] < 0)))
    print(f"  project   {okp.sum()}/{len(p)} rays up to {max_deg:.1f} deg off-axis "
          f"({beyond} beyond 90 deg), worst {worst_px:.3g} px (tolerance {TOL_PX:g})")
    if max_deg > 90 and beyond == 0:
        failures.append("no ray beyond 90 deg was projected by a > 180 deg model")
    return failures


def main():
    if len(sys.argv) < 3:
        print(__doc__)
        return 2
    rng = np.random.default_rng(20261212)
    failures = []
    for path in sys.argv[2:]:
        failures += [f"{path}: {f}" for f in check_model(sys.argv[1], path, rng)]
    for f in failures:
        print("FAIL", f)
    print(f"{len(sys.argv) - 2 - len(set(f.split(':')[0] for f in failures))} passed, "
          f"{len(set(f.split(':')[0] for f in failures))} failed")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
