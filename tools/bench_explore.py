"""Issue #18 acceptance 4: time per decision and the wall time of a whole exploration.

1. A closed-loop exploration of --scenario for --budget-s seconds (default paper-mapping, 180 s:
   the issue's "3-min exploration"), simulation included: wall time split into rendering,
   sensors, audition chain + particle filter, decisions; every decision's time (median, 90th
   percentile, max; target <= 50 ms).
2. On the source map at the end of that run, from its last pose: the decision as shipped (one
   Dijkstra search scores every candidate, the planner runs for the chosen one) against its
   peer, the same decision with every reachable candidate planned by the A*/OMPL planner
   (travel times from real trajectories), 10 times each in the same run. With --policy route
   the decision solves the route (``soundmap.explore.route``) and the peer plans every entry
   point of it.
   The rendering peer is computed, not run: rendering the whole prefix at every 1-s segment
   costs sum_k k seconds of audio, (T/2 + 0.5) times the segmented render.

    nice .venv/bin/python tools/bench_explore.py [--scenario S] [--budget-s 180] [--policy P]
"""

from __future__ import annotations

import argparse
import statistics
import time


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="paper-mapping")
    ap.add_argument("--budget-s", type=float, default=180.0)
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--policy", choices=("explore", "route"), default="explore",
                    help="the explorer's policy (default explore)")
    args = ap.parse_args()

    from soundmap.config import Config
    from soundmap.errors import InputError
    from soundmap.explore.loop import ExploreSettings, run_exploration
    from soundmap.explore.policy import Explorer
    from soundmap.explore.route import RoutePlanner
    from soundmap.robot import plan_trajectory
    from soundmap.runner import load_models
    from soundmap.sim import Scenario

    cfg = Config()
    models = load_models(None, cfg)
    scn = Scenario.load(args.scenario)
    t0 = time.perf_counter()
    res = run_exploration(scn, ExploreSettings(policy=args.policy, budget_s=args.budget_s), cfg,
                          models)
    wall = time.perf_counter() - t0
    w = res.wall
    ms = sorted(d.wall_ms for d in res.decisions)
    cpu = sorted(d.cpu_ms for d in res.decisions)
    print(f"{args.scenario}, {args.budget_s:.0f} s exploration ({args.policy}): wall {wall:.1f} s "
          f"({wall / args.budget_s:.2f}x the driven time; target <= 1.0): render "
          f"{w['render']:.1f} s, sensors {w['sensors']:.1f} s, chain + filter {w['chain']:.1f} "
          f"s, decisions {w['decide']:.1f} s, other "
          f"{wall - w['render'] - w['sensors'] - w['chain'] - w['decide']:.1f} s")
    print(f"  {len(ms)} decisions ({sum(d.kept for d in res.decisions)} kept the plan being "
          f"driven): wall median {ms[len(ms) // 2]:.1f} ms, 90th percentile "
          f"{ms[int(0.9 * (len(ms) - 1))]:.1f} ms, max {ms[-1]:.1f} ms; CPU (the thread's own "
          f"time, what other jobs on the machine do not move) median {cpu[len(cpu) // 2]:.1f}"
          f" ms, 90th percentile {cpu[int(0.9 * (len(cpu) - 1))]:.1f} ms, max {cpu[-1]:.1f} ms"
          " (target <= 50 ms)")
    e = res.exploration_metrics()
    print(f"  {e['positioned']} of {e['sources']} positioned, {e['path_length_m']:.1f} m driven")
    seg = w["render"] / args.budget_s
    print(f"  rendering: {seg:.2f} s per second of audio segmented; rendering the whole prefix "
          f"at every 1-s segment would cost ~{seg * (args.budget_s / 2 + 0.5) * args.budget_s:.0f}"
          f" s ({args.budget_s / 2 + 0.5:.0f}x)")

    # 2. the decision against its peer, on the final map
    sources = _final_sources(res)
    cls = RoutePlanner if args.policy == "route" else Explorer
    ex = cls(res.occupancy, cfg.planning, cfg.source_map, seed=1)
    p = res.true_poses
    pose = (float(p.x[-1]), float(p.y[-1]), float(p.theta[-1]))
    ours, peer, n_plans = [], [], []
    for _ in range(args.repeats):
        d = ex.decide(res.time_s, pose, sources, "bench")
        ours.append(d.wall_ms)
        t = time.perf_counter()
        k = 0
        for c in d.candidates:
            if c.status in ("scored", "chosen"):
                try:
                    plan_trajectory(res.occupancy, pose, [c.xy], cfg.planning)
                except InputError:
                    pass
                k += 1
        peer.append(1000 * (time.perf_counter() - t) + d.wall_ms)
        n_plans.append(k)
    print(f"decision on the final map ({len(sources)} sources, {n_plans[0]} reachable "
          f"candidates): {statistics.median(ours):.1f} ms (median of {args.repeats}); peer "
          f"planning every candidate: {statistics.median(peer):.0f} ms "
          f"({statistics.median(peer) / statistics.median(ours):.0f}x slower)")
    return 0


def _final_sources(res):
    """MapSource objects of the run's final map (re-read from map.json's sources)."""
    import numpy as np

    from soundmap.mapping import MapSource

    out = []
    for s in res.record.final_map["sources"]:
        pos = s["kind"] == "position"
        out.append(MapSource(
            s["id"], s["label"], s["kind"], s.get("x"), s.get("y"),
            np.asarray(s["covariance"]) if pos else None, None if pos else s["bearing"],
            tuple(s.get("from", (s.get("x"), s.get("y")))), s["probabilities"],
            s["first_seen"], s["last_seen"], s["observations"], s["streams"],
            [tuple(v) for v in s["spans"]], s["residual"]))
    return out


if __name__ == "__main__":
    raise SystemExit(main())
