"""Triangulation accuracy and reliability on synthetic bearings (issue 6, acceptance 2-4).

Prints the position error against the angle between the travel direction and the sound
direction (paper Fig. 8), for the refined estimate and for the paper's plain cross-point mean;
the 95 %- and 2-sigma-ellipse coverage of the predicted covariance; the shift caused by 20 %
gross outliers; and the stream swap rate of the exp4/exp5 crossings. Saves the error curve as
a PNG.

    PYTHONPATH=python python tools/mapping_accuracy.py [--seeds 100] [--distance 2.0] \
        [--out mapping_error_curve.png]
"""

from __future__ import annotations

import argparse
import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from soundmap.mapping import CHI2_2_95, triangulate  # noqa: E402
from soundmap.mapping_scenes import (  # noqa: E402
    EXP4,
    EXP5,
    make_scene,
    run_scene,
    score_tracking,
    window_bearings,
)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=100, help="seeds per angle / scene")
    ap.add_argument("--distance", type=float, default=2.0, help="m, source to window centre")
    ap.add_argument("--noise", type=float, default=3.0, help="deg bearing noise")
    ap.add_argument("--out", default="mapping_error_curve.png")
    args = ap.parse_args()

    angles = np.arange(0, 181, 5)
    mean_err, mean_err_paper, pos_frac = [], [], []
    d2 = []
    for a in angles:
        errs, errs_paper, n_pos = [], [], 0
        for seed in range(args.seeds):
            x, y, phi, src, _ = window_bearings(float(a), args.distance, seed, args.noise)
            e = triangulate(x, y, phi)
            if e.kind != "position":
                continue
            n_pos += 1
            r = e.position - src
            errs.append(np.hypot(*r))
            errs_paper.append(np.hypot(*(e.cross_point_mean - src)))
            d2.append(float(r @ np.linalg.solve(e.covariance, r)))
        mean_err.append(np.mean(errs) if errs else math.nan)
        mean_err_paper.append(np.mean(errs_paper) if errs else math.nan)
        pos_frac.append(n_pos / args.seeds)
    print(f"source at {args.distance} m, 0.4 m/s, 2-s window, {args.noise} deg noise, "
          f"{args.seeds} seeds per angle")
    print("angle_deg  mean_err_mm  paper_cross_mean_mm  position_fraction")
    for a, e, ep, fr in zip(angles, mean_err, mean_err_paper, pos_frac, strict=True):
        print(f"{a:9d}  {e * 1000:11.0f}  {ep * 1000:19.0f}  {fr:17.2f}")
    d2 = np.array(d2)
    print(f"coverage over all positions (n = {len(d2)}): 95% ellipse {np.mean(d2 <= CHI2_2_95):.3f}"
          f", 2-sigma ellipse {np.mean(d2 <= 4.0):.3f} (Gaussian: 0.950 / 0.865)")

    shift = []
    for seed in range(args.seeds):
        x, y, phi, _, _ = window_bearings(90.0, args.distance, seed, args.noise, 0.2)
        xc, yc, pc, _, _ = window_bearings(90.0, args.distance, seed, args.noise, 0.0)
        a, b = triangulate(x, y, phi), triangulate(xc, yc, pc)
        if a.kind == "position" and b.kind == "position":
            shift.append(np.hypot(*(a.position - b.position)))
    shift = np.array(shift)
    print(f"20% gross outliers, 90 deg: shift median {np.median(shift) * 1000:.0f} mm, mean "
          f"{shift.mean() * 1000:.0f} mm, p90 {np.percentile(shift, 90) * 1000:.0f} mm")

    for name, scene_def in (("exp4", EXP4), ("exp5", EXP5)):
        clean = 0
        for seed in range(args.seeds):
            scene = make_scene(*scene_def, seed=seed)
            clean += score_tracking(scene, run_scene(scene)).clean
        print(f"{name}: {clean}/{args.seeds} seeds without swap or split "
              f"(swap/split rate {(args.seeds - clean) / args.seeds:.1%})")

    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(angles, np.array(mean_err) * 1000, "o-", label="soundmap (RANSAC + refinement)")
    ax.plot(angles, np.array(mean_err_paper) * 1000, "s--", label="paper: mean of RANSAC points")
    ax.axhline(400, color="grey", lw=0.8, ls=":")
    ax.axhline(300, color="grey", lw=0.8, ls=":")
    ax.set_xlabel("angle between travel and sound direction (deg)")
    ax.set_ylabel("mean position error (mm)")
    ax.set_ylim(0, 1000)
    ax.set_title(f"{args.distance} m source, 0.4 m/s, 2 s window, {args.noise} deg noise")
    ax.legend()
    fig.tight_layout()
    fig.savefig(args.out, dpi=120)
    print(f"saved {args.out}")


if __name__ == "__main__":
    main()
