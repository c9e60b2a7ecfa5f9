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
    """Robot path, true speakers, the source map (one marker, 2-sigma ellipse and label per
    sound; rays for sounds without range yet), the per-step estimates and stream fragments
    faintly."""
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
    # Stream fragments (Table I, per stream), faintly: the evidence behind the source map.
    for src in rec.final_map.get("history", []) + rec.final_map.get("streams", []):
        if src.get("kind") == "position" and src.get("x") is not None:
            ax.plot(src["x"], src["y"], ".", color="tab:cyan", ms=3, alpha=0.5)
    # The source map: one marker, 2-sigma ellipse and label (with its probability) per sound.
    for src in rec.final_map.get("sources", []):
        probs = src.get("probabilities", {})
        p = probs.get(src["label"])
        text = f"#{src['id']} {src['label']}" + (f" {p:.2f}" if p is not None else "")
        if src["label"] == "unknown" and probs:  # what it is most like, and how sure
            best = max((k for k in probs if k != "unknown"), key=probs.get, default=None)
            if best is not None:
                text = f"#{src['id']} unknown ({best}? {probs[best]:.2f})"
        if src["kind"] == "position":
            ax.plot(src["x"], src["y"], "o", color="tab:blue", ms=6, mec="k", mew=0.5)
            if src.get("covariance"):
                _ellipse(ax, (src["x"], src["y"]), src["covariance"], "tab:blue")
            ax.annotate(text, (src["x"], src["y"]), textcoords="offset points",
                        xytext=(5, -10), color="tab:blue", fontsize=7)
        else:
            fx, fy = src["from"]
            b = src["bearing"]
            tip = (fx + 3 * math.cos(b), fy + 3 * math.sin(b))
            ax.annotate("", xy=tip, xytext=(fx, fy),
                        arrowprops={"arrowstyle": "->", "color": "tab:green"})
            ax.annotate(text, tip, color="tab:green", fontsize=7)
    ax.plot([], [], "o", color="tab:blue", ms=6, mec="k", mew=0.5,
            label="source map: one sound (2-sigma ellipse, label, probability)")
    ax.plot([], [], "-", color="tab:green", label="source map: direction only (no range yet)")
    ax.plot([], [], ".", color="tab:cyan", ms=3, label="stream fragments (Table I, per stream)")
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
    the map source it belongs to (legend: source id, label, streams), long streams tagged with
    their id at their start; with ``speakers``, their true directions as thin grey lines."""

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
        # Each stream takes the colour of the map source it belongs to (fragments of one sound
        # share a colour); streams of no source are grey.
        streams_json = rec.final_map.get("history", []) + rec.final_map.get("streams", [])
        # The source map's own member lists first; a stream's last source_id otherwise.
        source_of = {int(m["id"]): int(m.get("source_id", -1)) for m in streams_json}
        for src in rec.final_map.get("sources", []):
            for st in src.get("streams", []):
                source_of[int(st)] = int(src["id"])
        label_src = {int(src["id"]): src["label"] for src in rec.final_map.get("sources", [])}
        palette = [plt.get_cmap("tab10")(i) for i in range(10) if i != 7] + [
            plt.get_cmap("tab20")(2 * i + 1) for i in range(10) if i != 7]
        srcs = sorted(label_src)
        for k, src_id in enumerate(srcs):
            members = [st for st, so in source_of.items() if so == src_id]
            m = np.isin(sid, members)
            if m.any():
                ax.scatter(t[m], az[m], s=4, color=palette[k % len(palette)],
                           label=f"#{src_id} {label_src[src_id]} ({len(members)} streams)")
        m = (sid >= 0) & ~np.isin(sid, [st for st, so in source_of.items() if so in label_src])
        if m.any():
            ax.scatter(t[m], az[m], s=3, color="0.55", label="streams of no map source")
        m = sid < 0
        if m.any():
            ax.scatter(t[m], az[m], s=3, color="0.8", label="unassigned")
        for s in sorted(set(sid[sid >= 0].tolist())):
            k = np.flatnonzero(sid == s)
            if len(k) >= 30:
                ax.annotate(f"s{s}", (t[k[0]], az[k[0]]), fontsize=5, color="0.3",
                            textcoords="offset points", xytext=(-2, 3))
    ax.set_xlabel("time [s]")
    ax.set_ylabel("azimuth, robot frame [deg]\n(0 front, 90 left)")
    ax.set_ylim(-180, 180)
    ax.set_title(title)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, markerscale=3,
              title="map source", title_fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=130, bbox_inches="tight")
    plt.close(fig)
    return Path(out)
