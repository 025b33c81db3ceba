#!/usr/bin/python3
"""Photometric judge of tag corners on real images without truth (docs/BENCHMARKS.md "## Detection").

For each tag, the straight-edged quad whose blurred model (levels varying linearly across the tag,
a Gaussian edge of fitted sigma) best explains the pixels in a band of +-0.7 bit around the black
border's outer edge is found by least squares over its 8 corner coordinates, starting from raw
AprilTag's corners. Each corner set (raw, and every other method written by
`bench_refine --real DIR --write-corners OUT`) is then scored by its distance from that optimum and
by the model's RMS with its corners. Straight edges are right for near-pinhole images with small
tags; through a fisheye they are not (this judge then prefers straight quads: checked on renders).

  /usr/bin/python3 bench/judge_tag_corners.py IMAGE_DIR CORNERS_DIR [methods, default 0 1 2]
Needs numpy, scipy and OpenCV's Python (Debian: python3-scipy, python3-opencv).
"""
import glob
import os
import sys

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.special import erf


def read(path):
    out = []
    for line in open(path):
        v = line.split()
        if len(v) == 9:
            out.append(np.array([float(x) for x in v[1:]]).reshape(4, 2))
    return out


def signed_dist(P, Q):
    """Distance of points P (n, 2) from the convex quad Q's boundary, positive outside."""
    d = np.full(len(P), np.inf)
    inside = np.ones(len(P), bool)
    c = Q.mean(0)
    for i in range(4):
        a, b = Q[i], Q[(i + 1) % 4]
        u = b - a
        L = np.linalg.norm(u)
        u /= L
        n = np.array([u[1], -u[0]])
        if np.dot(c - a, n) > 0:
            n = -n
        inside &= (P - a) @ n < 0
        t = np.clip((P - a) @ u, 0, L)
        d = np.minimum(d, np.linalg.norm(P - (a + t[:, None] * u), axis=1))
    return np.where(inside, -d, d)


def residual(x, P, I):
    Q = x[:8].reshape(4, 2)
    sig = abs(x[8]) + 0.3
    m = 0.5 * (1 + erf(signed_dist(P, Q) / (np.sqrt(2) * sig)))
    X = (P - P.mean(0)) / 8.0
    A = np.stack([np.ones_like(m), X[:, 0], X[:, 1], m, m * X[:, 0], m * X[:, 1]], 1)
    coef, *_ = np.linalg.lstsq(A, I, rcond=None)
    return A @ coef - I


def judge(image, sets):
    im = cv2.imread(image, 0).astype(float)
    rows = []
    for R in sets[0]:
        match = [min(s, key=lambda f: np.abs(f - R).max()) if s else None for s in sets]
        if any(f is None or np.abs(f - R).max() > 3 for f in match):
            continue
        bit = np.mean([np.linalg.norm(R[i] - R[(i + 1) % 4]) for i in range(4)]) / 8
        x0, y0 = np.floor(R.min(0) - 2 * bit).astype(int)
        x1, y1 = np.ceil(R.max(0) + 2 * bit).astype(int)
        if x0 < 0 or y0 < 0 or x1 >= im.shape[1] or y1 >= im.shape[0]:
            continue
        ys, xs = np.mgrid[y0:y1 + 1, x0:x1 + 1]
        P = np.stack([xs.ravel(), ys.ravel()], 1).astype(float)  # pixel centres: our convention
        d = signed_dist(P, R)
        P = P[(d > -0.7 * bit) & (d < 0.7 * bit)]
        I = im[P[:, 1].astype(int), P[:, 0].astype(int)]
        sol = least_squares(residual, np.r_[R.ravel(), 0.8], args=(P, I), diff_step=1e-3)
        O = sol.x[:8].reshape(4, 2)
        rms = [np.sqrt(np.mean(residual(np.r_[f.ravel(), sol.x[8]], P, I) ** 2)) for f in match]
        for k in range(4):
            rows.append([np.linalg.norm(f[k] - O[k]) for f in match] +
                        [np.linalg.norm(f[k] - R[k]) > 1e-6 for f in match] + rms)
    return np.array(rows, dtype=float)


def main():
    images, corners = sys.argv[1], sys.argv[2]
    methods = [int(m) for m in sys.argv[3:]] or [0, 1, 2]
    n = len(methods)
    for image in sorted(glob.glob(os.path.join(images, "*.jpg"))):
        stem = os.path.splitext(os.path.basename(image))[0]
        sets = [read(os.path.join(corners, f"{stem}.method{m}.txt")) for m in methods]
        r = judge(image, sets)
        line = f"{stem}: {len(r)} corners; distance to the photometric optimum, median (of corners moved from raw)"
        for j, m in enumerate(methods):
            moved = r[:, n + j] > 0 if j else np.ones(len(r), bool)
            line += f" | method {m}: {np.median(r[:, j]):.3f}"
            if j:
                line += f" ({int(moved.sum())} moved: raw {np.median(r[moved, 0]) if moved.any() else np.nan:.3f}" \
                        f" -> {np.median(r[moved, j]) if moved.any() else np.nan:.3f})"
            line += f", model rms {np.median(r[::4, 2 * n + j]):.2f}"
        print(line)


if __name__ == "__main__":
    main()
