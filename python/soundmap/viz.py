"""Pictures people would rather look at than read: the sound map (paper Fig. 12-13) and the
tracked directions (Fig. 7, 10)."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Ellipse  # noqa: E402

from soundmap.results import RunRecord, frame_pose_array  # noqa: E402


def _ellipse(ax, mean, cov, color, nsigma=2.0):
    vals, vecs = np.linalg.eigh(np.asarray(cov, float))
    vals = np.clip(vals, 1e-12, None)
    angle = math.degrees(math.atan2(vecs[1, 1], vecs[0, 1]))
    ax.add_patch(Ellipse(mean, 2 * nsigma * math.sqrt(vals[1]), 2 * nsigma * math.sqrt(vals[0]),
                         angle=angle, fill=False, color=color, lw=1.2))


def plot_map(rec: RunRecord, out: Path, *, speakers=None, occupancy=None, true_poses=None,
             title: str = "soundmap") -> Path:
    """Robot path, true speakers, estimated positions (with 2-sigma ellipses and labels) and
    direction rays for sources without range."""
    fig, ax = plt.subplots(figsize=(11, 7))
    if occupancy is not None:  # soundmap.robot.OccupancyMap: free white, occupied black
        cells = np.asarray(occupancy.cells)
        img = np.where(cells == 0, 1.0, np.where(cells > 0, 0.0, 0.7))
        ax.imshow(img, cmap="gray", origin="lower", extent=occupancy.extent, vmin=0, vmax=1,
                  alpha=0.6)
    _, poses = frame_pose_array(rec)
    if true_poses is not None:
        ax.plot(true_poses.x, true_poses.y, "-", color="0.5", lw=1, label="true path")
    if len(poses):
        ax.plot(poses[:, 0], poses[:, 1], "-", color="tab:red", lw=1.5, label="robot path (used)")
    pos = [e for e in rec.estimates if e.kind == "position"]
    if pos:
        ax.scatter([e.x for e in pos], [e.y for e in pos], s=3, color="tab:blue", alpha=0.15,
                   label="position estimates over time")
    if speakers:
        for s in speakers:
            ax.plot(s.x, s.y, "s", color="magenta", ms=9)
            ax.annotate(f"{s.id}:{s.label}", (s.x, s.y), textcoords="offset points",
                        xytext=(6, 6), color="magenta", fontsize=7)
        ax.plot([], [], "s", color="magenta", label="true speakers")
    for src in rec.final_map.get("sources", []) + rec.final_map.get("history", []):
        live = src in rec.final_map.get("sources", [])
        color = "tab:blue" if live else "tab:cyan"
        if src["kind"] == "position":
            ax.plot(src["x"], src["y"], "o", color=color, ms=5)
            if src.get("covariance"):
                _ellipse(ax, (src["x"], src["y"]), src["covariance"], color)
            if live:
                ax.annotate(src["label"], (src["x"], src["y"]), textcoords="offset points",
                            xytext=(5, -10), color=color, fontsize=7)
    last_t = rec.frame_times[-1] if rec.frame_times else 0.0
    for e in rec.estimates:
        if e.kind == "direction" and abs(e.t - last_t) < 1e-6:
            ax.annotate("", xy=(e.x + 3 * math.cos(e.bearing), e.y + 3 * math.sin(e.bearing)),
                        xytext=(e.x, e.y), arrowprops={"arrowstyle": "->", "color": "tab:green"})
            ax.annotate(e.label, (e.x + 3 * math.cos(e.bearing), e.y + 3 * math.sin(e.bearing)),
                        color="tab:green", fontsize=7)
    ax.plot([], [], "-", color="tab:green", label="direction only (bearings near parallel)")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title)
    ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=130)
    plt.close(fig)
    return Path(out)


def plot_tracks(rec: RunRecord, out: Path, title: str = "tracked sound directions") -> Path:
    """Azimuth in the robot frame over time, one colour per stream, labelled by majority."""
    fig, ax = plt.subplots(figsize=(11, 4.5))
    obs = rec.observations
    if obs:
        t = np.array([o.t for o in obs])
        az = np.array([(o.azimuth_deg + 180.0) % 360.0 - 180.0 for o in obs])
        sid = np.array([o.stream_id for o in obs])
        cmap = plt.get_cmap("tab20")
        for k, s in enumerate(sorted(set(sid.tolist()))):
            m = sid == s
            labels = [o.label for o, mm in zip(obs, m, strict=True) if mm]
            top = max(set(labels), key=labels.count)
            ax.scatter(t[m], az[m], s=4, color=cmap(k % 20) if s >= 0 else "0.6",
                       label=f"#{s} {top}" if s >= 0 else "unassigned")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("azimuth, robot frame [deg] (0 front, 90 left)")
    ax.set_ylim(-180, 180)
    ax.set_title(title)
    ax.legend(loc="upper right", fontsize=6, ncol=3, markerscale=3)
    fig.tight_layout()
    fig.savefig(out, dpi=130)
    plt.close(fig)
    return Path(out)
