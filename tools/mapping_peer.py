"""A straightforward numpy implementation of soundmap's pair-cross-point RANSAC (Table I).

It is the *peer* for tools/bench_mapping.py and a cross-check of the C++ RansacTriangulator:
the same steps -- an even subsample of N bearings, all pair cross points (dropping near-parallel
pairs, short baselines and points behind a ray), the least-trimmed-squares search for the i
points of least mean squared error (random starts + the median, two concentration steps each,
the best one to convergence), growing i with the points inside the robust radius, then the
bearing-only least-squares refinement and its Fisher covariance -- written the way one would in
numpy without care for speed.
"""

from __future__ import annotations

import numpy as np

MIN_PAIR_ANGLE = np.radians(3.0)
NOISE_FLOOR = np.radians(0.5)


def cross_points(
    px: np.ndarray, py: np.ndarray, phi: np.ndarray, min_pair_angle: float = MIN_PAIR_ANGLE,
    min_baseline: float = 0.3, max_range: float = 15.0,
) -> np.ndarray:
    """(K, 2) cross points of all valid pairs of rays (p_k, phi_k)."""
    n = len(phi)
    i, j = np.triu_indices(n, 1)
    ux, uy = np.cos(phi), np.sin(phi)
    det = ux[i] * uy[j] - uy[i] * ux[j]
    safe = np.where(det == 0, 1e-300, det)
    dx, dy = px[j] - px[i], py[j] - py[i]
    ri = (dx * uy[j] - dy * ux[j]) / safe
    rj = (dx * uy[i] - dy * ux[i]) / safe
    ok = (
        (np.abs(det) >= np.sin(min_pair_angle))
        & (np.hypot(dx, dy) >= min_baseline)
        & (ri > 0) & (rj > 0) & (ri <= max_range) & (rj <= max_range)
    )
    return np.stack([px[i] + ri * ux[i], py[i] + ri * uy[i]], axis=1)[ok]


def lts_mean(points: np.ndarray, rng: np.random.Generator, starts: int = 4,
             trim: float = 0.5, cutoff: float = 2.5) -> np.ndarray:
    """Least-trimmed-squares location, then the mean of the points in the grown inlier set."""
    k = len(points)
    h = max(3, int(np.ceil(trim * k)))

    def concentrate(c: np.ndarray, steps: int) -> tuple[np.ndarray, float]:
        mse = np.inf
        for _ in range(steps):
            d2 = np.sum((points - c) ** 2, axis=1)
            sel = points[np.argpartition(d2, h - 1)[:h]]
            c_new = sel.mean(axis=0)
            mse = float(np.mean(np.sum((sel - c_new) ** 2, axis=1)))
            done = np.sum((c_new - c) ** 2) < 1e-6
            c = c_new
            if done:
                break
        return c, mse

    cands = [np.median(points, axis=0)]
    cands += [points[rng.choice(k, 3, replace=False)].mean(axis=0) for _ in range(starts)]
    ranked = [concentrate(c, 2) for c in cands]
    best = concentrate(min(ranked, key=lambda r: r[1])[0], 12)[0]
    d2 = np.sum((points - best) ** 2, axis=1)
    scale2 = np.partition(d2, h - 1)[h - 1] / (-2.0 * np.log(1.0 - trim))
    return points[d2 <= cutoff**2 * scale2].mean(axis=0)


def refine(px, py, phi, s, sigmas=4.0, floor=NOISE_FLOOR):
    """Gauss-Newton bearing-only least squares on the inlier bearings; returns (s, cov)."""

    def resid(s):
        return np.angle(np.exp(1j * (phi - np.arctan2(s[1] - py, s[0] - px))))

    def robust_sigma(r):
        return max(floor, 1.4826 * np.median(np.abs(r)))

    r = resid(s)
    use = np.abs(r) <= sigmas * robust_sigma(r)
    for _ in range(2):
        for _ in range(8):
            dx, dy = s[0] - px[use], s[1] - py[use]
            r2 = dx * dx + dy * dy
            jac = np.stack([-dy / r2, dx / r2], axis=1)
            step = np.linalg.solve(jac.T @ jac, jac.T @ resid(s)[use])
            s = s + step
            if np.hypot(*step) < 1e-4:
                break
        r = resid(s)
        use = np.abs(r) <= sigmas * robust_sigma(r)
    dx, dy = s[0] - px[use], s[1] - py[use]
    r2 = dx * dx + dy * dy
    jac = np.stack([-dy / r2, dx / r2], axis=1)
    sigma2 = max(floor**2, float(np.sum(r[use] ** 2)) / max(1, use.sum() - 2))
    return s, sigma2 * np.linalg.inv(jac.T @ jac)


def triangulate(px, py, phi, max_bearings: int = 24, seed: int = 0):
    """(position (2,), covariance (2, 2)) of one stream's window, or None."""
    rng = np.random.default_rng(seed)
    n = len(phi)
    idx = np.round(np.linspace(0, n - 1, min(n, max_bearings))).astype(int)
    pts = cross_points(px[idx], py[idx], phi[idx])
    if len(pts) < 6:
        return None
    try:
        return refine(px, py, phi, lts_mean(pts, rng))
    except np.linalg.LinAlgError:  # degenerate geometry: no position
        return None
