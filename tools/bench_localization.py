"""Benchmark: soundmap's MRPT particle-filter localizer vs peers on the same simulated drive.

Acceptance 2 of issue 5: >= 50 Hz with >= 1000 particles on one core (the paper's Pentium 4 ran
~6 Hz on the same 190 x 115 px map; that figure is quoted, not measured). Peers measured here,
in the same run, on the same odometry + scans:
  * "mrpt-default": the same MRPT CMonteCarloLocalization2D with MRPT's default likelihood-field
    settings (sigma 0.35 m) and no scan-matching refinement;
  * "numpy-pf": a plain vectorized numpy/scipy particle filter (likelihood field from an exact
    distance transform, 1000 particles, every 5th ray, systematic resampling).

    PYTHONPATH=python python tools/bench_localization.py [--seconds 60] [--particles 1000]
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import time  # noqa: E402
from dataclasses import replace  # noqa: E402

import numpy as np  # noqa: E402

from soundmap.config import LocalizationConfig  # noqa: E402
from soundmap.robot import (  # noqa: E402
    OccupancyMap,
    ParticleFilterLocalizer,
    plan_trajectory,
    pose_errors,
    simulate_sensors,
)
from soundmap.robot.maps import OCCUPIED  # noqa: E402


def run_soundmap(m, data, cfg):
    loc = ParticleFilterLocalizer(m, cfg)
    loc.init_pose(data.truth[0], np.diag([1e-4, 1e-4, 1e-5]))
    est, parts = [], []
    t0 = time.perf_counter()
    for k in range(1, len(data.t)):
        e = loc.step(data.odometry[k], data.scans[k], float(data.t[k]))
        est.append(e)
        parts.append(e.particles)
    dt = time.perf_counter() - t0
    pos, head = pose_errors(est, data.truth[1:])
    return len(est) / dt, np.sqrt((pos**2).mean()), np.degrees(np.sqrt((head**2).mean())), parts


def run_numpy_pf(m: OccupancyMap, data, cfg: LocalizationConfig, n: int, seed: int = 0):
    from scipy.ndimage import distance_transform_edt

    rng = np.random.default_rng(seed)
    occ = m.cells == OCCUPIED
    dist = distance_transform_edt(~occ) * m.resolution  # to occupied cell centres, like MRPT
    sigma, dec = cfg.lf_sigma, cfg.lf_decimation
    ang = np.linspace(-np.radians(cfg.laser_fov_deg) / 2, np.radians(cfg.laser_fov_deg) / 2,
                      cfg.laser_rays)[::dec]
    p = np.tile(data.truth[0], (n, 1)) + rng.normal(0, [0.01, 0.01, 0.003], (n, 3))
    sxy, sth = cfg.odom_std_xy, np.radians(cfg.odom_std_phi_deg)
    x0, y0 = m.origin
    est = []
    t0 = time.perf_counter()
    for k in range(1, len(data.t)):
        dx, dy, dth = data.odometry[k]
        c, s = np.cos(p[:, 2]), np.sin(p[:, 2])
        ndx = dx + rng.normal(0, sxy, n)
        ndy = dy + rng.normal(0, sxy, n)
        p[:, 0] += c * ndx - s * ndy
        p[:, 1] += s * ndx + c * ndy
        p[:, 2] += dth + rng.normal(0, sth, n)
        r = data.scans[k, ::dec]
        ok = np.isfinite(r)
        rr, aa = r[ok], ang[ok]
        px = p[:, 0:1] + rr * np.cos(p[:, 2:3] + aa)
        py = p[:, 1:2] + rr * np.sin(p[:, 2:3] + aa)
        ix = np.clip(((px - x0) / m.resolution).astype(int), 0, m.width - 1)
        iy = np.clip(((py - y0) / m.resolution).astype(int), 0, m.height - 1)
        d = np.minimum(dist[iy, ix], 0.3)
        logw = np.log(0.95 * np.exp(-0.5 * (d / sigma) ** 2) + 0.05).sum(axis=1)
        w = np.exp(logw - logw.max())
        w /= w.sum()
        mean = np.array([w @ p[:, 0], w @ p[:, 1],
                         np.arctan2(w @ np.sin(p[:, 2]), w @ np.cos(p[:, 2]))])
        est.append(mean)
        idx = np.searchsorted(np.cumsum(w), (rng.random() + np.arange(n)) / n)
        p = p[np.minimum(idx, n - 1)]
    dt = time.perf_counter() - t0
    est = np.array(est)
    pos = np.linalg.norm(est[:, :2] - data.truth[1:, :2], axis=1)
    head = np.abs(np.angle(np.exp(1j * (est[:, 2] - data.truth[1:, 2]))))
    return len(est) / dt, np.sqrt((pos**2).mean()), np.degrees(np.sqrt((head**2).mean()))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=60.0, help="drive length (s), default 60")
    ap.add_argument("--particles", type=int, default=1000, help="minimum particle count")
    args = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})  # one core

    m = OccupancyMap.paper_room()
    tr = plan_trajectory(m, (-7.0, -3.5, 0.0), [(-1.5, -2.5), (5.0, 0.5), (0.0, 3.0), (-7.0, 3.0)])
    cfg = replace(LocalizationConfig(), min_particles=args.particles,
                  max_particles=max(3 * args.particles, LocalizationConfig().max_particles))
    data = simulate_sensors(m, tr.poses(), cfg, seed=5)
    n = min(len(data.t), int(args.seconds * cfg.rate_hz) + 1)
    data = type(data)(data.t[:n], data.odometry[:n], data.scans[:n], data.truth[:n])
    print(f"drive: {data.t[-1] - data.t[0]:.1f} s, {n - 1} steps at {cfg.rate_hz:.0f} Hz, "
          f"{data.scans.shape[1]} rays, paper room {m.width} x {m.height} px; one core")

    hz, rmse, hdeg, parts = run_soundmap(m, data, cfg)
    print(f"soundmap (MRPT PF + refinement): {hz:7.1f} steps/s  RMSE {100 * rmse:5.2f} cm "
          f"{hdeg:5.3f} deg  particles {min(parts)}..{max(parts)}")
    mrpt_def = replace(cfg, lf_sigma=0.35, refine=False, refine_feedback=False)
    hz_d, rmse_d, hdeg_d, parts_d = run_soundmap(m, data, mrpt_def)
    print(f"peer mrpt-default (sigma 0.35, no refinement): {hz_d:7.1f} steps/s  RMSE "
          f"{100 * rmse_d:5.2f} cm {hdeg_d:5.3f} deg  particles {min(parts_d)}..{max(parts_d)}")
    hz_n, rmse_n, hdeg_n = run_numpy_pf(m, data, cfg, args.particles)
    print(f"peer numpy-pf ({args.particles} particles): {hz_n:7.1f} steps/s  RMSE "
          f"{100 * rmse_n:5.2f} cm {hdeg_n:5.3f} deg")
    print(f"ratio soundmap / numpy-pf: {hz / hz_n:.2f}x speed, {rmse_n / rmse:.1f}x lower RMSE")
    print(f"ratio soundmap / mrpt-default: {hz / hz_d:.2f}x speed, {rmse_d / rmse:.1f}x lower RMSE")
    ok = hz >= 50 and min(parts) >= 1000
    print(f"acceptance (>= 50 Hz with >= 1000 particles): {'PASS' if ok else 'FAIL'}"
          "  (paper, quoted not measured: ~6 Hz on a Pentium 4)")


if __name__ == "__main__":
    main()
