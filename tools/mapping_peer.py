"""A straightforward numpy implementation of the paper's pair-cross-point RANSAC (Table I).

It is the *peer* for tools/bench_mapping.py and a cross-check of soundmap's C++
RansacTriangulator: same steps (all pair cross points of the last N global bearings, dropping
near-parallel pairs, short baselines and points behind a ray; least-trimmed-squares search for
the i points of least mean squared error, growing i; position = mean of those points), written
the way one would in numpy without care for speed.
"""

from __future__ import annotations

import numpy as np


def cross_points(
    px: np.ndarray, py: np.ndarray, phi: np.ndarray, min_pair_angle: float, min_baseline: float,
    max_range: float,
) -> np.ndarray:
    """(K, 2) cross points of all valid pairs of rays (p_k, phi_k)."""
    n = len(phi)
    i, j = np.triu_indices(n, 1)
    ux, uy = np.cos(phi), np.sin(phi)
    det = ux[i] * uy[j] - uy[i] * ux[j]
    dx, dy = px[j] - px[i], py[j] - py[i]
    ri = (dx * uy[j] - dy * ux[j]) / np.where(det == 0, 1e-300, det)
    rj = (dx * uy[i] - dy * ux[i]) / np.where(det == 0, 1e-300, det)
    ok = (
        (np.abs(det) >= np.sin(min_pair_angle))
        & (np.hypot(dx, dy) >= min_baseline)
        & (ri > 0) & (rj > 0) & (ri <= max_range) & (rj <= max_range)
    )
    return np.stack([px[i] + ri * ux[i], py[i] + ri * uy[i]], axis=1)[ok]


def lts_mean(points: np.ndarray, rng: np.random.Generator, starts: int = 20,
             trim: float = 0.5, cutoff: float = 2.5) -> tuple[np.ndarray, np.ndarray]:
    """Least-trimmed-squares location: the h = trim*K points of least mean squared error about
    their mean (random starts + concentration steps), then grow the set with every point within
    cutoff * (robust scale). Returns (mean, inlier mask)."""
    k = len(points)
    h = max(2, int(np.ceil(trim * k)))
    best, best_mse = None, np.inf
    for _ in range(starts):
        c = points[rng.choice(k, size=min(3, k), replace=False)].mean(axis=0)
        for _ in range(10):
            d2 = np.sum((points - c) ** 2, axis=1)
            idx = np.argpartition(d2, h - 1)[:h]
            c_new = points[idx].mean(axis=0)
            if np.allclose(c_new, c):
                break
            c = c_new
        mse = np.sum((points[idx] - c) ** 2, axis=1).mean()
        if mse < best_mse:
            best, best_mse = c, mse
    d2 = np.sum((points - best) ** 2, axis=1)
    scale2 = np.partition(d2, h - 1)[h - 1]  # squared radius holding h points
    inl = d2 <= cutoff**2 * scale2 / 1.386  # chi2_2 median = 1.386
    return points[inl].mean(axis=0), inl


def triangulate(px, py, phi, min_pair_angle=np.radians(3.0), min_baseline=0.15, max_range=15.0,
                rng=None) -> np.ndarray | None:
    """Position (2,) from one stream's bearings, or None when there are too few cross points."""
    rng = rng or np.random.default_rng(0)
    pts = cross_points(px, py, phi, min_pair_angle, min_baseline, max_range)
    if len(pts) < 3:
        return None
    return lts_mean(pts, rng)[0]
