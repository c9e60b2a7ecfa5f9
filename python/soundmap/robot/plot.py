"""Pictures of the robot's world: map, planned path, true and estimated poses (PNG)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from soundmap.robot.maps import FREE, OCCUPIED, OccupancyMap


def plot_drive(path: str | Path, map: OccupancyMap, *, trajectory=None, truth=None,
               estimate=None, title: str = "") -> Path:
    """Write a PNG: map (black occupied, grey unknown), global path and subgoals, true poses and
    estimated poses. Any of the overlays may be None."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    img = np.full(map.cells.shape, 0.75)
    img[map.cells == FREE] = 1.0
    img[map.cells == OCCUPIED] = 0.0
    x0, x1, y0, y1 = map.extent
    fig, ax = plt.subplots(figsize=(10, 6.4), dpi=120)
    ax.imshow(img, cmap="gray", vmin=0, vmax=1, origin="lower", extent=(x0, x1, y0, y1))
    if trajectory is not None:
        ax.plot(trajectory.grid_path[:, 0], trajectory.grid_path[:, 1], ":", color="tab:gray",
                lw=1, label=f"A* grid path {trajectory.grid_path_length:.1f} m")
        ax.plot(trajectory.x, trajectory.y, "-", color="tab:blue", lw=1.5,
                label=f"planned trajectory {trajectory.length:.1f} m, "
                      f"{trajectory.mean_speed:.2f} m/s avg")
        ax.plot(trajectory.subgoals[:, 0], trajectory.subgoals[:, 1], "o", color="tab:blue",
                ms=4, label="subgoals")
    if truth is not None:
        ax.plot(truth[:, 0], truth[:, 1], "-", color="tab:green", lw=2.5, alpha=0.6,
                label="true pose")
    if estimate is not None:
        ok = np.all(np.isfinite(estimate), axis=1)
        ax.plot(estimate[ok, 0], estimate[ok, 1], "--", color="tab:red", lw=1,
                label="particle-filter estimate")
        k = np.flatnonzero(ok)[:: max(1, ok.sum() // 25)]
        ax.quiver(estimate[k, 0], estimate[k, 1], np.cos(estimate[k, 2]), np.sin(estimate[k, 2]),
                  color="tab:red", scale=40, width=0.003)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal")
    ax.set_title(title or "soundmap robot")
    ax.legend(loc="upper left", fontsize=7, framealpha=0.85)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out
