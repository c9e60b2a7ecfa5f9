"""The run folder of an exploration: the usual chain outputs (map.json, estimates.csv,
observations.csv, poses.csv, map.png, tracks.png, metrics.json via ``runner.write_outputs``),
plus ``explore.json``, ``explore.png`` and metrics.json's ``exploration`` key."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from soundmap.explore.loop import ExploreResult

OUTPUTS = ("sim/poses.csv", "sim/truth.json", "map.json", "estimates.csv", "observations.csv",
           "poses.csv", "metrics.json", "map.png", "tracks.png", "explore.json", "explore.png")


def write_exploration(res: ExploreResult, out: Path, *, audio: bool = False):
    """Write the folder (into ``out``, normally an OutputFolder's staging folder); returns the
    chain's Metrics."""
    from soundmap.evaluate import load_truth
    from soundmap.io import write_audio, write_poses
    from soundmap.runner import write_outputs

    out = Path(out)
    (out / "sim").mkdir(parents=True, exist_ok=True)
    (out / "sim" / "truth.json").write_text(json.dumps(_finite(res.truth), indent=1) + "\n")
    write_poses(out / "sim" / "poses.csv", res.true_poses)
    if audio and res.audio is not None:
        write_audio(out / "sim" / "audio.wav", res.audio, 16000)
    speakers = load_truth(out / "sim" / "truth.json")
    title = f"soundmap explore ({res.settings.policy}): {res.scenario.name}"
    metrics = write_outputs(res.record, out, speakers=speakers, occupancy=res.occupancy,
                            true_poses=res.true_poses, title=title)
    m = json.loads((out / "metrics.json").read_text())
    m["exploration"] = res.exploration_metrics()
    (out / "metrics.json").write_text(json.dumps(_finite(m), indent=1) + "\n")
    (out / "explore.json").write_text(json.dumps(_finite(explore_json(res)), indent=1) + "\n")
    plot_exploration(res, out / "explore.png")
    return metrics


def explore_json(res: ExploreResult) -> dict:
    s = res.settings
    return {"scenario": res.scenario.name, "policy": s.policy, "budget_s": s.budget_s,
            "interest": s.interest, "seed": s.seed, "segment_s": s.segment_s,
            "replan_s": s.replan_s, "poses": "true" if s.true_poses else "particle filter",
            "exploration": res.exploration_metrics(),
            "wall_s": {k: round(v, 3) for k, v in res.wall.items()},
            "decisions": [d.to_json() for d in res.decisions],
            "timeline": res.timeline}


def _finite(v):
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_finite(x) for x in v]
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(float(v)) else None
    if isinstance(v, np.integer):
        return int(v)
    return v


def plot_exploration(res: ExploreResult, path: Path) -> Path:
    """Path, decision points and their goals, the final source map and the true speakers
    (left); speakers heard / positioned over time (right)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Ellipse

    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(15, 6.5),
                                  gridspec_kw={"width_ratios": [2.3, 1]})
    occ = res.occupancy
    if occ is not None:
        cells = np.asarray(occ.cells)
        img = np.where(cells == 0, 1.0, np.where(cells > 0, 0.0, 0.7))
        ax.imshow(img, cmap="gray", origin="lower", extent=occ.extent, vmin=0, vmax=1,
                  alpha=0.6)
    p = res.true_poses
    sc = ax.scatter(p.x, p.y, c=p.t, s=2, cmap="viridis", label="robot path (colour: time)")
    fig.colorbar(sc, ax=ax, fraction=0.03, label="t (s)")
    for i, d in enumerate(res.decisions):
        ax.plot(d.pose[0], d.pose[1], "o", color="tab:orange", ms=4,
                label="decision points" if i == 0 else None)
        if d.goal is not None:
            ax.annotate("", xy=d.goal, xytext=d.pose[:2],
                        arrowprops={"arrowstyle": "->", "color": "tab:orange", "alpha": 0.35,
                                    "lw": 0.8})
    sp = res.speakers
    ax.plot([s.x for s in sp], [s.y for s in sp], "kx", ms=8, mew=2, label="loudspeakers")
    for s in sp:
        ax.annotate(s.label + ("" if s.positioned_at_s is None
                               else f" ({s.positioned_at_s:.0f} s)"),
                    (s.x, s.y), textcoords="offset points", xytext=(5, 5), fontsize=7)
    for src in res.record.final_map.get("sources", []):
        if src["kind"] == "position":
            cov = np.asarray(src["covariance"])
            w, v = np.linalg.eigh(cov)
            ang = math.degrees(math.atan2(v[1, 1], v[0, 1]))
            ax.add_patch(Ellipse((src["x"], src["y"]), 4 * math.sqrt(max(w[1], 0)),
                                 4 * math.sqrt(max(w[0], 0)), angle=ang, fill=False,
                                 color="tab:red"))
            ax.plot(src["x"], src["y"], "+", color="tab:red", ms=7)
        else:
            fx, fy = src["from"]
            b = src["bearing"]
            ax.plot([fx, fx + 12 * math.cos(b)], [fy, fy + 12 * math.sin(b)], "--",
                    color="tab:red", lw=0.7, alpha=0.6)
    ax.plot([], [], "+", color="tab:red", label="source map (2-sigma ellipse; rays: direction)")
    ax.set_aspect("equal")
    if occ is not None:
        x0, x1, y0, y1 = occ.extent
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
    e = res.exploration_metrics()
    ax.set_title(f"{res.scenario.name}, policy {res.settings.policy}"
                 + (f", interest {res.settings.interest}" if res.settings.interest else "")
                 + f": {e['positioned']} of {e['sources']} positioned, "
                 f"{res.path_length_m:.1f} m in {res.time_s:.0f} s", fontsize=9)
    ax.legend(loc="lower left", fontsize=7, framealpha=0.85)
    tl = res.timeline
    if tl:
        tt = [r["t"] for r in tl]
        ax2.plot(tt, [r["speakers_heard"] for r in tl], label="loudspeakers heard")
        ax2.plot(tt, [r["speakers_positioned"] for r in tl],
                 label="positioned (<= 200 mm, 2-sigma <= 0.3 m)")
        ax2.plot(tt, [r["sources"] for r in tl], ":", label="map sources")
        for d in res.decisions:
            ax2.axvline(d.t, color="tab:orange", lw=0.4, alpha=0.5)
        ax2.axhline(len(sp), color="k", lw=0.6)
        ax2.set_xlabel("t (s)  (orange: decisions)")
        ax2.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
