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
    fig, ax = plt.subplots(figsize=(13, 7))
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
    named: list[tuple[str, float, float]] = []  # one text per label and place
    for src in rec.final_map.get("sources", []) + rec.final_map.get("history", []):
        live = src in rec.final_map.get("sources", [])
        color = "tab:blue" if live else "tab:cyan"
        if src["kind"] == "position":
            ax.plot(src["x"], src["y"], "o", color=color, ms=5)
            if src.get("covariance"):
                _ellipse(ax, (src["x"], src["y"]), src["covariance"], color)
            if not any(lab == src["label"] and math.hypot(x - src["x"], y - src["y"]) < 0.8
                       for lab, x, y in named):
                named.append((src["label"], src["x"], src["y"]))
                ax.annotate(src["label"], (src["x"], src["y"]), textcoords="offset points",
                            xytext=(5, -10), color=color, fontsize=7)
    last_t = rec.frame_times[-1] if rec.frame_times else 0.0
    for e in rec.estimates:
        if e.kind == "direction" and abs(e.t - last_t) < 1e-6:
            ax.annotate("", xy=(e.x + 3 * math.cos(e.bearing), e.y + 3 * math.sin(e.bearing)),
                        xytext=(e.x, e.y), arrowprops={"arrowstyle": "->", "color": "tab:green"})
            ax.annotate(e.label, (e.x + 3 * math.cos(e.bearing), e.y + 3 * math.sin(e.bearing)),
                        color="tab:green", fontsize=7)
    ax.plot([], [], "o", color="tab:blue", ms=5, label="sound now (2-sigma ellipse, map label)")
    ax.plot([], [], "o", color="tab:cyan", ms=5, label="sound heard earlier (ended stream)")
    ax.plot([], [], "-", color="tab:green", label="direction only (bearings near parallel)")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=130, bbox_inches="tight")
    plt.close(fig)
    return Path(out)


def plot_tracks(rec: RunRecord, out: Path, title: str = "tracked sound directions",
                speakers=None) -> Path:
    """Azimuth in the robot frame over time (Fig. 7, 10): each stream's detections coloured by
    its label on the map (one colour per class, grey = unknown), long streams tagged with their
    id at their start; with ``speakers``, their true directions as thin grey lines."""
    from collections import Counter

    from soundmap import _core

    fig, ax = plt.subplots(figsize=(13, 4.8))
    times, poses = frame_pose_array(rec)
    if speakers and len(times):
        for sp in speakers:
            az = np.degrees(np.arctan2(sp.y - poses[:, 1], sp.x - poses[:, 0]) - poses[:, 2])
            az = (az + 180.0) % 360.0 - 180.0
            az[np.abs(np.diff(az, prepend=az[0])) > 180] = np.nan  # no line across +-180
            ax.plot(times, az, "-", color="0.75", lw=0.8, zorder=0)
            ax.annotate(f"{sp.id}:{sp.label}", (times[0], az[0]), fontsize=6, color="0.5")
        ax.plot([], [], "-", color="0.75", lw=0.8, label="true directions")
    obs = rec.observations
    if obs:
        t = np.array([o.t for o in obs])
        az = np.array([(o.azimuth_deg + 180.0) % 360.0 - 180.0 for o in obs])
        sid = np.array([o.stream_id for o in obs])
        on_map = {int(m["id"]): m["label"] for m in
                  rec.final_map.get("history", []) + rec.final_map.get("sources", [])}
        votes: dict[int, Counter] = {}
        for o in obs:
            if o.stream_id >= 0:
                votes.setdefault(o.stream_id, Counter())[o.label] += 1
        label_of = {s: on_map.get(s) or _core.vote_label(dict(v))
                    for s, v in sorted(votes.items())}
        classes = sorted({v for v in label_of.values() if v != "unknown"})
        # tab10's distinct colours first, then tab20's light shades; greys mean unknown
        palette = [plt.get_cmap("tab10")(i) for i in range(10) if i != 7] + [
            plt.get_cmap("tab20")(2 * i + 1) for i in range(10) if i != 7]
        color = {c: palette[i % len(palette)] for i, c in enumerate(classes)} | {
            "unknown": "0.55"}
        streams = Counter(label_of.values())
        for c in [*classes, "unknown"]:
            m = np.isin(sid, [s for s, v in label_of.items() if v == c])
            if m.any():
                ax.scatter(t[m], az[m], s=4, color=color[c],
                           label=f"{c} ({streams[c]} stream{'s' if streams[c] > 1 else ''})")
        m = sid < 0
        if m.any():
            ax.scatter(t[m], az[m], s=3, color="0.8", label="unassigned")
        for s in label_of:
            k = np.flatnonzero(sid == s)
            if len(k) >= 30:
                ax.annotate(f"#{s}", (t[k[0]], az[k[0]]), fontsize=5, color="0.3",
                            textcoords="offset points", xytext=(-2, 3))
    ax.set_xlabel("time [s]")
    ax.set_ylabel("azimuth, robot frame [deg]\n(0 front, 90 left)")
    ax.set_ylim(-180, 180)
    ax.set_title(title)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, markerscale=3,
              title="map label", title_fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=130, bbox_inches="tight")
    plt.close(fig)
    return Path(out)
