"""Expected information gain of bearings on the source map (issue #18).

A bearing to a source at distance r, taken from c, carries the Fisher information
J = n n^T / (sigma^2 r^2) (n the unit normal of the line of sight, sigma the source map's bearing
noise, ``SourceMapConfig.bearing_sigma_deg``). The source map counts the bearings of one chunk
(``chunk_duration``) as ``independent_per_chunk`` independent ones, so a path that sees a source
for dt seconds adds dt * independent_per_chunk / chunk_duration such bearings, times the fraction
of the time the source was heard so far.

- A **positioned** source (covariance P) gains logdet(P + F) - logdet((P^-1 + dI)^-1 + F):
  the log-det reduction of its covariance, floored by F = (target sigma)^2 I so that
  information beyond the 2-sigma <= 0.3 m target is worth little.
- A **direction-only** source (bearing from a vantage point) is a set of hypotheses along its
  ray (the ray inside the map, evenly spaced): each has the information of the bearings heard so
  far across the ray and a uniform prior along it (variance L^2 / 12). Its gain is the mean
  log-det reduction over the hypotheses; its expected conversion is the fraction of hypotheses
  that the path would bring to a position by the source map's own rule (1-sigma major axis
  <= max_position_std and <= max_relative_std x range, vantage points >= min_spread_deg apart).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

TARGET_SIGMA = 0.15  # m: 2-sigma radius 0.3 m, the "positioned" target of issue #18
HYPOTHESES = 8  # ranges tried along a direction-only source's ray


@dataclass
class BearingModel:
    """The source map's bearing-noise model (from SourceMapConfig)."""

    sigma: float  # rad
    rate: float  # independent bearings per second of hearing
    max_range: float  # m
    max_position_std: float  # m
    max_relative_std: float
    min_spread: float  # rad

    @classmethod
    def from_config(cls, cfg) -> BearingModel:
        return cls(math.radians(cfg.bearing_sigma_deg),
                   cfg.independent_per_chunk / cfg.chunk_duration, cfg.max_range,
                   cfg.max_position_std, cfg.max_relative_std, math.radians(cfg.min_spread_deg))


@dataclass
class Target:
    """One map source as the gain sees it. Positioned: ``xy`` (1, 2), ``info`` (1, 2, 2) its
    inverse covariance. Direction-only: ``xy`` (H, 2) the hypotheses along the ray, ``info``
    (H, 2, 2) their current information; ``origin`` the vantage point."""

    id: int
    positioned: bool
    xy: np.ndarray
    info: np.ndarray
    heard: float  # fraction of the time it was heard (detection probability per second)
    weight: float
    origin: np.ndarray
    label: str = "unknown"
    interest: float = 0.0  # p(the interest label | a library class); 0 without an interest


def logdet2(a: np.ndarray) -> np.ndarray:
    """log det of (..., 2, 2) symmetric positive matrices."""
    d = a[..., 0, 0] * a[..., 1, 1] - a[..., 0, 1] * a[..., 1, 0]
    return np.log(np.maximum(d, 1e-300))


def inv2(a: np.ndarray) -> np.ndarray:
    d = a[..., 0, 0] * a[..., 1, 1] - a[..., 0, 1] * a[..., 1, 0]
    d = np.where(np.abs(d) < 1e-300, 1e-300, d)
    out = np.empty_like(a)
    out[..., 0, 0] = a[..., 1, 1] / d
    out[..., 1, 1] = a[..., 0, 0] / d
    out[..., 0, 1] = -a[..., 0, 1] / d
    out[..., 1, 0] = -a[..., 1, 0] / d
    return out


def major_std(cov: np.ndarray) -> np.ndarray:
    """sqrt of the largest eigenvalue of (..., 2, 2) covariances."""
    a, b, c = cov[..., 0, 0], cov[..., 0, 1], cov[..., 1, 1]
    return np.sqrt(np.maximum(0.5 * (a + c) + np.sqrt(0.25 * (a - c) ** 2 + b * b), 0.0))


def bearing_information(points: np.ndarray, views: np.ndarray, dt: np.ndarray,
                        model: BearingModel) -> np.ndarray:
    """Fisher information (C, P, 2, 2) at points (P, 2) of the bearings taken from views
    (C, V, 2) during dt (C, V) seconds each (dt = 0 pads shorter paths)."""
    d = points[None, None, :, :] - views[:, :, None, :]  # (C, V, P, 2)
    r2 = np.maximum(np.sum(d * d, axis=-1), 0.05**2)
    w = dt[:, :, None] * model.rate / (model.sigma**2 * r2 * r2)  # n n^T / r^2 = d_perp^2 / r^4
    w = np.where(r2 <= model.max_range**2, w, 0.0)
    dx, dy = d[..., 0], d[..., 1]
    out = np.empty(d.shape[:1] + d.shape[2:3] + (2, 2))
    out[..., 0, 0] = np.sum(w * dy * dy, axis=1)
    out[..., 1, 1] = np.sum(w * dx * dx, axis=1)
    out[..., 0, 1] = out[..., 1, 0] = -np.sum(w * dx * dy, axis=1)
    return out


def direction_hypotheses(origin: np.ndarray, bearing: float, ray_length: float,
                         observations: int, model: BearingModel,
                         n: int = HYPOTHESES) -> tuple[np.ndarray, np.ndarray]:
    """Hypotheses (n, 2) along a ray of ``ray_length`` m and their information (n, 2, 2): the
    bearings heard so far (observations / 8 independent ones: 16 per chunk count as 2) across
    the ray, plus a uniform prior along it."""
    length = max(ray_length, 1.0)
    r = 0.5 + (np.arange(n) + 0.5) / n * (length - 0.5)
    u = np.array([math.cos(bearing), math.sin(bearing)])
    nrm = np.array([-u[1], u[0]])
    pts = origin[None, :] + r[:, None] * u[None, :]
    eff = max(observations, 1) * model.rate / 16.0
    across = eff / (model.sigma**2 * r**2)
    along = 12.0 / (length - 0.5) ** 2
    info = (across[:, None, None] * np.outer(nrm, nrm)[None] + along * np.outer(u, u)[None])
    return pts, info


def expected_gain(targets: list[Target], views: np.ndarray, dt: np.ndarray,
                  model: BearingModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per candidate path (views (C, V, 2), dt (C, V)): the weighted log-det gain (C,), the
    weighted expected conversions of direction-only sources (C,), and the unweighted gain per
    target (C, T)."""
    c = views.shape[0]
    per = np.zeros((c, len(targets)))
    conv = np.zeros(c)
    floor = TARGET_SIGMA**2 * np.eye(2)
    if not targets:
        return np.zeros(c), conv, per
    pts = np.concatenate([t.xy for t in targets])
    dinfo = bearing_information(pts, views, dt, model)
    k = 0
    moving = dt > 0
    for j, tg in enumerate(targets):
        h = len(tg.xy)
        di = dinfo[:, k:k + h] * tg.heard
        k += h
        before = logdet2(inv2(tg.info) + floor)  # (h,)
        post = inv2(tg.info[None] + di)  # (C, h, 2, 2)
        gain = before[None] - logdet2(post + floor)
        per[:, j] = gain.mean(axis=1)
        if not tg.positioned:
            r = np.linalg.norm(tg.xy - tg.origin[None], axis=1)  # (h,)
            std_ok = major_std(post) <= np.minimum(model.max_position_std,
                                                   model.max_relative_std * r)[None]
            # vantage spread at each hypothesis: the widest angle between the old vantage
            # point and a view of the path
            a = tg.origin[None, None, :] - tg.xy[None, :, :]  # (1, h, 2)
            b = views[:, :, None, :] - tg.xy[None, None, :, :]  # (C, V, h, 2)
            cosang = np.sum(a[:, None] * b, axis=-1) / np.maximum(
                np.linalg.norm(a, axis=-1)[:, None] * np.linalg.norm(b, axis=-1), 1e-9)
            spread = np.where(moving[:, :, None], np.arccos(np.clip(cosang, -1, 1)), 0.0)
            spread_ok = spread.max(axis=1) >= model.min_spread
            conv += tg.weight * np.mean(std_ok & spread_ok, axis=1)
    weights = np.array([t.weight for t in targets])
    return per @ weights, conv, per
