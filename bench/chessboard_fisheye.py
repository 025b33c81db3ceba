#!/usr/bin/python3
"""Symmetric chessboard through a > 180 deg fisheye, real photographs (docs/DETECTION.md and
docs/CALIBRATION.md "Symmetric chessboards / real fisheye set"). Not run by CI (about 2 min).

    /usr/bin/python3 bench/chessboard_fisheye.py build/test/cli/skyshade \
        ../shared/external/fisheye-chessboard-boofcv /tmp/cbfish

1. Detection: frames with the full 6 x 4 corners, OpenCV 4.6 variants side by side with
   `skyshade detect`.
2. Calibration, one lens model for all: skyshade (its detection + solve) against the peer, OpenCV
   findChessboardCornersSB (EXHAUSTIVE | ACCURACY) corners as a plain OpenCV user gets them, given
   to mrcal-calibrate-cameras (Debian mrcal 2.2). Also skyshade with SB's raw corners against
   cornerSubPix-refined ones on the same (SB-found) views.
3. Judged on the same measurements: every model's reprojection RMS on the same corners and the
   same inliers (board poses re-fitted with the intrinsics held), the projection difference
   between the solutions, mrcal's projection uncertainty of each.
Needs /usr/bin/python3 with python3-mrcal, numpy and python3-opencv (Debian).
"""
import glob, json, os, subprocess, sys, time
import cv2
import mrcal
import numpy as np

W, H = 6, 4                    # inner corners
SPACING = 0.030                # square 30 (units not stated at the source): metres
MODEL = "LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx=10_Ny=11_fov_x_deg=200"
FOCAL = 147                    # stereographic seed W / (4 tan(190 deg / 4))
SB = cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
RUNS = 3                       # timing runs of each tool's solve


def images(data):
    return sorted(glob.glob(os.path.join(data, "*.jpg")), key=lambda p: int(os.path.basename(p)[:-4]))


def write_vnl(path, views):
    """views: [(image, Nx2 array or None)] -> corners.vnl, level 0 (weight 1) per point."""
    with open(path, "w") as f:
        f.write("# filename x y level\n")
        for img, pts in views:
            if pts is None:
                f.write(f"{img} - - -\n")
                continue
            for x, y in pts:
                f.write(f"{img} {x:.6f} {y:.6f} 0\n")


def read_vnl(path):
    out = {}
    for line in open(path):
        if line.startswith("#"):
            continue
        r = line.split()
        out.setdefault(r[0], []).append(None if r[1] == "-" else (float(r[1]), float(r[2])))
    return {k: (None if v[0] is None else np.array(v)) for k, v in out.items()}


def detection_table(paths, skyshade, board, out):
    rows = []
    def run(name, fn):
        t = time.time(); found = [p for p in paths if fn(cv2.imread(p, cv2.IMREAD_GRAYSCALE))]
        rows.append((name, len(found), [os.path.basename(p)[:-4] for p in paths if p not in found],
                     (time.time() - t) / len(paths)))
    run("SB EXHAUSTIVE|ACCURACY", lambda g: cv2.findChessboardCornersSB(g, (W, H), SB)[0])
    run("SB + NORMALIZE_IMAGE", lambda g: cv2.findChessboardCornersSB(g, (W, H), SB | cv2.CALIB_CB_NORMALIZE_IMAGE)[0])
    run("SB + LARGER", lambda g: cv2.findChessboardCornersSB(g, (W, H), SB | cv2.CALIB_CB_LARGER)[0])
    run("SB, no flags", lambda g: cv2.findChessboardCornersSB(g, (W, H), 0)[0])
    run("SB on 1/2 scale", lambda g: cv2.findChessboardCornersSB(cv2.resize(g, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA), (W, H), SB)[0])
    run("SB on 1.5x scale", lambda g: cv2.findChessboardCornersSB(cv2.resize(g, None, fx=1.5, fy=1.5), (W, H), SB)[0])
    run("SB on CLAHE", lambda g: cv2.findChessboardCornersSB(cv2.createCLAHE(2.0, (8, 8)).apply(g), (W, H), SB)[0])
    run("classic ADAPTIVE|NORMALIZE", lambda g: cv2.findChessboardCorners(g, (W, H), cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)[0])
    t = time.time()
    j = json.loads(subprocess.run([skyshade, "detect", "--board", board, "--images", os.path.dirname(paths[0]) + "/*.jpg",
                                   "--out", f"{out}/ours.vnl", "--json", "--quiet"], check=True, capture_output=True, text=True).stdout.splitlines()[-1])
    wall = (time.time() - t) / len(paths)
    by = {os.path.basename(p["image"])[:-4]: p for p in j["per_image"]}
    missing = [k for k in by if by[k]["points"] == 0]
    classic = [k for k in by if by[k].get("detector") == "classic"]
    rows.append(("skyshade detect (SB, then classic)", j["images_with_board"], missing, wall))
    print("\n## Detection (%d frames; s/frame; skyshade's wall includes loading, on all cores)" % len(paths))
    print("| detector | frames found | missing | s/frame |\n| --- | --- | --- | --- |")
    for name, n, miss, s in rows:
        print(f"| {name} | {n} | {' '.join(miss) or '-'} | {s:.3f} |")
    print("skyshade: classic fallback on frames", " ".join(sorted(classic, key=int)), "; order rule:", j.get("order_rule"))
    return {k: by[k].get("detector") for k in by}


def skyshade_calibrate(skyshade, vnl, model):
    r = subprocess.run([skyshade, "calibrate", "--corners", vnl, "--lensmodel", MODEL, "--imagersize", "640", "720",
                        "--object-spacing", str(SPACING), "--object-width-n", str(W), "--object-height-n", str(H),
                        "--focal", str(FOCAL), "--out", model, "--cross-validate", "--json", "--quiet"],
                       capture_output=True, text=True)
    return json.loads(r.stdout.splitlines()[-1])


def peer_calibrate(vnl, outdir, data):
    os.makedirs(outdir, exist_ok=True)
    t = time.time()
    r = subprocess.run(["/usr/bin/mrcal-calibrate-cameras", "--corners-cache", vnl, "--lensmodel", MODEL,
                        "--focal", str(FOCAL), "--object-spacing", str(SPACING), "--object-width-n", str(W),
                        "--object-height-n", str(H), "--imagersize", "640", "720", "--outdir", outdir,
                        os.path.join(data, "*.jpg")], capture_output=True, text=True)
    wall = time.time() - t
    path = os.path.join(outdir, "camera-0.cameramodel")
    ok = r.returncode == 0 and os.path.exists(path)
    tail = (r.stdout + r.stderr).strip().splitlines()[-3:]
    return (path if ok else None), wall, tail


def own_stats(model_path):
    """Per-coordinate inlier RMS and rejected points of a solve, from its optimization_inputs
    (skyshade's rms_px convention, for mrcal-calibrate-cameras' model)."""
    oi = mrcal.cameramodel(model_path).optimization_inputs()
    x = mrcal.optimizer_callback(**oi, no_jacobian=True)[1]
    obs = oi["observations_board"]
    w = obs[..., 2].ravel()
    r = x[:w.size * 2].reshape(-1, 2)[w > 0]
    return np.sqrt(np.mean(r ** 2)), int((w <= 0).sum())


def split_vnl(path, out1, out2):
    """The views with a detection, alternately into two halves (as --cross-validate splits)."""
    views = read_vnl(path)
    seen = [k for k in views if views[k] is not None]
    write_vnl(out1, [(k, views[k]) for k in seen[0::2]])
    write_vnl(out2, [(k, views[k]) for k in seen[1::2]])


def halves_diff(a, b):
    """mrcal.projection_diff of two half models, the same settings for every pair: at infinity,
    40 x 45 grid, rotation fitted within 200 px of the centre, no uncertainties; median and p95
    within 280 px of the centre (the observed field)."""
    d, _, q0, _ = mrcal.projection_diff((mrcal.cameramodel(a), mrcal.cameramodel(b)), gridn_width=40,
                                        use_uncertainties=False, focus_radius=200)
    r = np.linalg.norm(q0 - np.array([319.5, 319.5]), axis=-1)
    dd = d[(r < 280) & np.isfinite(d)]
    return np.median(dd), np.percentile(dd, 95)


def lattice_order(ref, pts):
    """pts (OpenCV's order) reordered to the lattice order of ref (skyshade's): the grid symmetry
    that puts each point nearest ref's."""
    g = pts.reshape(H, W, 2)
    best = None
    for cand in (g, g[::-1, ::-1], g[:, ::-1], g[::-1, :]):
        c = cand.reshape(-1, 2)
        d = np.linalg.norm(c - ref, axis=1).max()
        if best is None or d < best[0]:
            best = (d, c)
    return best[1]


def judge(models, corner_sets, views_common, out):
    """models: {name: path}; corner_sets: {name: {image: Nx2}} in lattice order."""
    base = {}
    for name, path in models.items():
        m = mrcal.cameramodel(path)
        oi = m.optimization_inputs()
        base[name] = (m, oi)
    # Common inliers: a point rejected by any solve is out for all.
    inl = np.ones((len(views_common), H, W), bool)
    for name, (m, oi) in base.items():
        paths = [os.path.basename(p) for p in oi["imagepaths"]]
        obs = oi["observations_board"]
        for i, v in enumerate(views_common):
            inl[i] &= obs[paths.index(v), ..., 2] > 0
    print("\n## The same measurements (%d views seen by every solve, %d common inliers)" % (len(views_common), inl.sum()))
    print("| model \\ corners | " + " | ".join(corner_sets) + " |\n| --- |" + " --- |" * len(corner_sets))
    for name, (m, oi) in base.items():
        row = []
        paths = [os.path.basename(p) for p in oi["imagepaths"]]
        for cname, cs in corner_sets.items():
            it = {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in oi.items()}
            idx = [paths.index(v) for v in views_common]
            obs = np.zeros((len(views_common), H, W, 3))
            for i, v in enumerate(views_common):
                obs[i, ..., :2] = cs[v].reshape(H, W, 2)
                obs[i, ..., 2] = np.where(inl[i], 1.0, -1.0)
            it["observations_board"] = obs
            it["frames_rt_toref"] = oi["frames_rt_toref"][idx].copy()
            it["indices_frame_camintrinsics_camextrinsics"] = np.array([[i, 0, -1] for i in range(len(idx))], dtype=np.int32)
            it["imagepaths"] = np.array([oi["imagepaths"][k] for k in idx])
            it["do_optimize_intrinsics_core"] = False
            it["do_optimize_intrinsics_distortions"] = False
            it["do_optimize_calobject_warp"] = False
            it["do_optimize_frames"] = True
            it["do_optimize_extrinsics"] = False
            it["do_apply_outlier_rejection"] = False
            it["do_apply_regularization"] = False
            it["verbose"] = False
            mrcal.optimize(**it)
            x = mrcal.optimizer_callback(**it, no_jacobian=True)[1]
            nmeas = 2 * inl.sum()
            r = x[:len(views_common) * H * W * 2].reshape(len(views_common), H, W, 2)[inl]
            row.append(np.sqrt(np.mean(r ** 2)))
            assert r.size == nmeas
        print(f"| {name} | " + " | ".join(f"{v:.4f}" for v in row) + " |")
    names = list(models)
    print("\n## Projection difference between the solutions (mrcal.projection_diff, at infinity, 40 x 45 grid, within 280 px of the centre)")
    for a in range(len(names)):
        for b in range(a + 1, len(names)):
            med, p95 = halves_diff(models[names[a]], models[names[b]])
            print(f"- {names[a]} vs {names[b]}: median {med:.3f} px, p95 {p95:.3f} px")
    print("\n## Projection uncertainty (mrcal.projection_uncertainty, at infinity, worst direction)")
    print("| model | centre | r = 150 px | r = 250 px |\n| --- | --- | --- | --- |")
    for name, (m, oi) in base.items():
        q = np.array([[319.5, 319.5], [319.5 + 150, 319.5], [319.5 + 250, 319.5]])
        v = mrcal.unproject(q, *m.intrinsics(), normalize=True)
        s = mrcal.projection_uncertainty(v, model=m, atinfinity=True, what="worstdirection-stdev")
        print(f"| {name} | " + " | ".join(f"{x:.3f}" for x in s) + " |")


def main():
    skyshade, data, out = os.path.abspath(sys.argv[1]), os.path.abspath(sys.argv[2]), os.path.abspath(sys.argv[3])
    os.makedirs(out, exist_ok=True)
    paths = images(data)
    board = f"{out}/board/board.json"
    subprocess.run([skyshade, "board", "--layout", "chessboard", "--cols", "7", "--rows", "5", "--square-mm", "30",
                    "--out", f"{out}/board"], check=True, capture_output=True)
    detectors = detection_table(paths, skyshade, board, out)
    # The peer's corners: SB as a plain OpenCV user gets them, OpenCV's order.
    peer, peer_lat = [], {}
    ours = read_vnl(f"{out}/ours.vnl")
    for p in paths:
        ok, c = cv2.findChessboardCornersSB(cv2.imread(p, cv2.IMREAD_GRAYSCALE), (W, H), SB)
        peer.append((p, c.reshape(-1, 2) if ok else None))
        if ok and ours.get(p) is not None:
            peer_lat[os.path.basename(p)] = lattice_order(ours[p], c.reshape(-1, 2))
    write_vnl(f"{out}/peer.vnl", peer)
    subprocess.run([skyshade, "detect", "--board", board, "--images", data + "/*.jpg", "--out", f"{out}/raw.vnl",
                    "--refine", "none", "--quiet"], check=True, capture_output=True)
    raw = read_vnl(f"{out}/raw.vnl")
    # Raw against refined on the views SB found (the classic detector's raw corners are coarse).
    sbv = [p for p in paths if detectors[os.path.basename(p)[:-4]] == "sb"]
    write_vnl(f"{out}/refined_sb.vnl", [(p, ours[p]) for p in sbv])
    write_vnl(f"{out}/raw_sb.vnl", [(p, raw[p]) for p in sbv])
    print(f"\n## Calibrations ({MODEL}, --focal {FOCAL}, spacing {SPACING} m)")
    print("| solve | views | RMS px (own statistic) | rejected | uncertainty centre px | cross-validation median / p95 px (predicted) | wall s |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    models = {}
    for name, vnl in (("skyshade (its detection)", "ours.vnl"), ("skyshade, SB views, cornerSubPix", "refined_sb.vnl"),
                      ("skyshade, SB views, SB raw", "raw_sb.vnl"), ("skyshade on the peer's corners", "peer.vnl")):
        t = time.time()
        j = skyshade_calibrate(skyshade, f"{out}/{vnl}", f"{out}/{vnl[:-4]}.cameramodel")
        cv = j.get("cross_validation", {})
        print(f"| {name} | {j.get('nviews_used')} | {j['rms_px']:.4f} (mrcal's {j['stages'][-1]['rms_px']:.4f}) | {j['noutliers']} | "
              f"{j['uncertainty'].get('centre_px', float('nan')):.3f} | {cv.get('median_px', float('nan')):.3f} / "
              f"{cv.get('p95_px', float('nan')):.3f} ({cv.get('expected_median_px', float('nan')):.3f}) | {time.time() - t:.1f} |")
        models[name] = f"{out}/{vnl[:-4]}.cameramodel"
    peer_model, wall, tail = peer_calibrate(f"{out}/peer.vnl", f"{out}/peer", data)
    if peer_model:
        rms = [l.split(":")[-1].strip() for l in tail if "RMS" in l]
        inl, nout = own_stats(peer_model)
        print(f"| peer: SB corners + mrcal-calibrate-cameras | {sum(c is not None for _, c in peer)} | {inl:.4f} "
              f"(mrcal's {float(rms[0]) if rms else float('nan'):.4f}) | {nout} | see below | see below | {wall:.1f} |")
        models["peer (SB + mrcal-calibrate-cameras)"] = peer_model
    else:
        print(f"| peer: SB corners + mrcal-calibrate-cameras | FAILED after {wall:.1f} s: {' / '.join(tail)} |")
    # Time against error on the same corners (peer.vnl), RUNS runs each: the solve alone.
    walls = {"skyshade calibrate": [], "mrcal-calibrate-cameras": []}
    for _ in range(RUNS):
        t = time.time()
        subprocess.run([skyshade, "calibrate", "--corners", f"{out}/peer.vnl", "--lensmodel", MODEL, "--imagersize", "640",
                        "720", "--object-spacing", str(SPACING), "--object-width-n", str(W), "--object-height-n", str(H),
                        "--focal", str(FOCAL), "--out", f"{out}/timing.cameramodel", "--quiet"], capture_output=True)
        walls["skyshade calibrate"].append(time.time() - t)
        walls["mrcal-calibrate-cameras"].append(peer_calibrate(f"{out}/peer.vnl", f"{out}/peer_t", data)[1])
    print(f"\n## Solve wall time on the peer's corners, {RUNS} runs: median [min, max] s")
    for k, v in walls.items():
        print(f"- {k}: {np.median(v):.2f} [{min(v):.2f}, {max(v):.2f}]")
    # Cross-validation measured the same way for both: each tool solves the two halves alone.
    split_vnl(f"{out}/peer.vnl", f"{out}/peer_h1.vnl", f"{out}/peer_h2.vnl")
    peer_halves = [peer_calibrate(f"{out}/peer_h{h}.vnl", f"{out}/peer_h{h}", data) for h in (1, 2)]
    print("\n## Cross-validation, the same measure for every pair of halves (mrcal.projection_diff, at infinity, "
          "rotation fitted within 200 px of the centre, no uncertainties; within 280 px of the centre)")
    print("| halves | median px | p95 px |\n| --- | --- | --- |")
    for name, a, b in (("skyshade (its detection)", f"{out}/ours.half1.cameramodel", f"{out}/ours.half2.cameramodel"),
                       ("skyshade, SB views, cornerSubPix", f"{out}/refined_sb.half1.cameramodel", f"{out}/refined_sb.half2.cameramodel"),
                       ("skyshade, SB views, SB raw", f"{out}/raw_sb.half1.cameramodel", f"{out}/raw_sb.half2.cameramodel"),
                       ("skyshade on the peer's corners", f"{out}/peer.half1.cameramodel", f"{out}/peer.half2.cameramodel"),
                       ("peer: mrcal-calibrate-cameras on each half", peer_halves[0][0], peer_halves[1][0])):
        if a and b and os.path.exists(a) and os.path.exists(b):
            med, p95 = halves_diff(a, b)
            print(f"| {name} | {med:.3f} | {p95:.3f} |")
        else:
            print(f"| {name} | FAILED: {' / '.join(peer_halves[0][2] + peer_halves[1][2])} | |")
    common = sorted(set(peer_lat) & {os.path.basename(p) for p in paths if ours.get(p) is not None}, key=lambda s: int(s[:-4]))
    sets = {"skyshade's corners (cornerSubPix)": {os.path.basename(k): v for k, v in ours.items() if v is not None},
            "SB corners (the peer's)": peer_lat}
    judge({k: models[k] for k in models if k in ("skyshade (its detection)", "peer (SB + mrcal-calibrate-cameras)",
                                                "skyshade, SB views, SB raw")}, sets, common, out)


if __name__ == "__main__":
    main()
