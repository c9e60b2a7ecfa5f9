"""Issue #18 acceptance 1, the ceiling: how short can a path be that positions every loudspeaker?

The source map positions a loudspeaker within 200 mm once the robot has heard it from close
enough: its error grows with the closest approach (the bearings of one side of a source carry the
same reflection bias). Two measurements, no policy involved:

1. **The approach a position needs.** On the dev rooms (randroom-6, -9..-12: never in the
   acceptance table) the fixed tour's trajectory is known in advance, so for every loudspeaker
   the tour positioned, its closest approach until that moment is exact. Their distribution
   gives R, the approach a position needs (printed: median, 75th and 90th percentile).
2. **The shortest path that comes within R of every loudspeaker** (a travelling-salesman path
   with neighbourhoods), on the explorer's own grid (the occupancy map inflated by the robot
   radius plus the path clearance), from the start pose, open-ended: exact over the order
   (Held-Karp over subsets) with the entry points sampled every --spacing m on each circle of
   radius R (a path from outside a disc enters it across its circle). Sampling can only lengthen
   the path, by at most --spacing per loudspeaker, so L_min - n x spacing is a lower bound.

Against the tour's path length L_tour until it positioned every loudspeaker the explorer heard
(the acceptance table's out/explore_scenes summaries), L_min / L_tour is the best ratio any
policy could reach if positioning needs an approach within R; the target is <= 0.6.

    .venv/bin/python tools/explore_ceiling.py [--radius 3 4 5] [--spacing 0.4]
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import statistics
from pathlib import Path

import numpy as np

DEV = [f"randroom-{s}" for s in (6, 9, 10, 11, 12)]
SCENES = ["paper-mapping"] + [f"randroom-{s}" for s in range(1, 6)]


def tour_approach(scene: str, summary: dict) -> list[float]:
    """Per loudspeaker the tour positioned: its closest approach (m) until that moment."""
    from soundmap.sim import Scenario
    from soundmap.sim.render import build_trajectory

    scn = Scenario.load(scene)
    tour = build_trajectory(scn.with_duration(float(summary["budget_s"])))
    out = []
    for s in summary["speakers"]:
        t = s.get("positioned_at_s")
        if t is None:
            continue
        p = tour.at(np.arange(0.0, t + 1e-9, 0.05))
        out.append(float(np.min(np.hypot(p[:, 0] - s["x"], p[:, 1] - s["y"]))))
    return out


@functools.cache
def scene_grid(scene: str):
    """(the explorer's grid of the scene, the start position, grid distances from it), built
    once per scene for all radii."""
    from scipy.sparse.csgraph import dijkstra

    from soundmap.config import Config
    from soundmap.explore.policy import GridPaths
    from soundmap.robot import OccupancyMap
    from soundmap.sim import Scenario
    from soundmap.sim.render import build_trajectory

    cfg = Config().planning
    scn = Scenario.load(scene)
    g = GridPaths(OccupancyMap.load(scn.map or "paper_room"),
                  cfg.robot_radius + cfg.path_clearance)
    start_xy = build_trajectory(scn.with_duration(10.0)).at(np.array([0.0]))[0, :2]
    return g, start_xy, dijkstra(g.graph, indices=g.nearest_node(*start_xy))


def shortest_visit(scene: str, speakers: list[tuple[float, float]], radius: float,
                   spacing: float) -> tuple[float, int]:
    """(length of the shortest open path from the start that enters every speaker's disc of
    the radius, number of speakers that needed a visit) on the explorer's grid."""
    from scipy.sparse.csgraph import dijkstra

    g, start_xy, d0 = scene_grid(scene)
    groups: list[np.ndarray] = []
    for sx, sy in speakers:
        if math.hypot(start_xy[0] - sx, start_xy[1] - sy) <= radius:
            continue  # heard from the start: no visit needed
        n = max(8, int(math.ceil(2 * math.pi * radius / spacing)))
        a = np.arange(n) * 2 * math.pi / n
        nodes = {g.node(sx + radius * math.cos(v), sy + radius * math.sin(v)) for v in a}
        nodes = np.array(sorted(k for k in nodes if k >= 0 and np.isfinite(d0[k])), int)
        if len(nodes) == 0:  # no free point on the circle: any free node inside
            pts = g.xy(np.arange(len(g.ix)))
            inside = np.flatnonzero(np.hypot(pts[:, 0] - sx, pts[:, 1] - sy) <= radius)
            inside = inside[np.isfinite(d0[inside])]
            if len(inside) == 0:
                raise SystemExit(f"{scene}: no reachable free point within {radius} m of "
                                 f"({sx}, {sy})")
            nodes = inside[np.argsort(d0[inside])[:1]]
        groups.append(nodes)
    if not groups:
        return 0.0, 0
    allp = np.concatenate(groups)
    owner = np.concatenate([np.full(len(gr), i) for i, gr in enumerate(groups)])
    dm = dijkstra(g.graph, indices=allp)[:, allp]  # (P, P) grid path lengths
    k = len(groups)
    best = np.full((1 << k, len(allp)), np.inf)
    for i in range(k):
        sel = owner == i
        best[1 << i, sel] = d0[allp[sel]]
    for mask in range(1, 1 << k):
        live = np.flatnonzero(np.isfinite(best[mask]))
        if len(live) == 0:
            continue
        row = best[mask, live]
        for j in range(k):
            if mask & (1 << j):
                continue
            sel = owner == j
            cand = np.min(row[:, None] + dm[np.ix_(live, np.flatnonzero(sel))], axis=0)
            nm = mask | (1 << j)
            best[nm, sel] = np.minimum(best[nm, sel], cand)
    return float(best[(1 << k) - 1].min()), k


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--radius", type=float, nargs="*", default=[3.0, 4.0, 5.0])
    ap.add_argument("--spacing", type=float, default=0.4)
    ap.add_argument("--tables", type=Path, default=Path("out/explore_scenes"),
                    help="explore_scenes.py summaries of the acceptance scenes")
    ap.add_argument("--dev", type=Path, default=Path("out/explore_dev"),
                    help="tour summaries of the dev rooms (explore_scenes.py --scenes "
                         + " ".join(DEV) + " --no-interest --out DIR)")
    args = ap.parse_args()
    approach = []
    for scene in DEV:
        f = args.dev / f"{scene}.tour.json"
        if f.is_file():
            approach += tour_approach(scene, json.loads(f.read_text())["exploration"])
    if approach:
        q = np.quantile(approach, [0.5, 0.75, 0.9])
        print(f"dev rooms ({len(approach)} loudspeakers the tour positioned): closest approach "
              f"until positioned: median {q[0]:.1f} m, 75th percentile {q[1]:.1f} m, 90th "
              f"{q[2]:.1f} m, max {max(approach):.1f} m")
    print(f"\nshortest path entering every loudspeaker's disc of radius R (entry points every "
          f"{args.spacing} m; lower bound = L_min - n x spacing) against the tour's L")
    head = f"{'scene':<14} {'L tour m':>8}" + "".join(
        f"  {'R=' + format(r, 'g') + ' L_min':>10} {'bound':>6} {'ratio':>6}" for r in args.radius)
    print(head)
    print("-" * len(head))
    ratios: dict[float, list[float]] = {r: [] for r in args.radius}
    for scene in SCENES:
        tf, ef = args.tables / f"{scene}.tour.json", args.tables / f"{scene}.explore.json"
        if not (tf.is_file() and ef.is_file()):
            continue
        tour = json.loads(tf.read_text())["exploration"]
        expl = json.loads(ef.read_text())["exploration"]
        heard = {s["id"] for s in expl["speakers"] if s["heard_at_s"] is not None}
        lt = [s["positioned_at_m"] for s in tour["speakers"] if s["id"] in heard]
        l_tour = None if any(v is None for v in lt) else max(lt)
        spk = [(s["x"], s["y"]) for s in expl["speakers"] if s["id"] in heard]
        line = f"{scene:<14} {('-' if l_tour is None else format(l_tour, '.1f')):>8}"
        for r in args.radius:
            lm, n = shortest_visit(scene, spk, r, args.spacing)
            bound = max(lm - n * args.spacing, 0.0)
            ratio = None if l_tour is None else bound / l_tour
            if ratio is not None:
                ratios[r].append(ratio)
            shown = "-" if ratio is None else format(ratio, ".2f")
            line += f"  {lm:>10.1f} {bound:>6.1f} {shown:>6}"
        print(line, flush=True)
    for r, v in ratios.items():
        if v:
            print(f"R = {r:g} m: lower-bound ratio over the scenes the tour completes: median "
                  f"{statistics.median(v):.2f} ({', '.join(f'{x:.2f}' for x in v)}); "
                  "target <= 0.60")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
