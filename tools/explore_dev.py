"""Issue #18, the dev table: an explorer policy against the fixed tour on the dev rooms.

The dev rooms (randroom-6, -9..-12 by default; never in the acceptance table of
tools/explore_scenes.py), seeds 0 and 1 of the explorer's draws: per run the explorer's path
length until every loudspeaker it heard was positioned (L expl), the tour's path length until
it positioned those same loudspeakers (L tour), their ratio (0.00: the tour never positioned
them all; inf: the explorer did not), heard / positioned loudspeakers by the explorer and the
tour at the end (within 200 mm, 2-sigma <= 0.3 m), the loudspeakers the explorer positioned and
the tour never did (only), and the explorer's decision time: CPU (the thread's own time,
which other jobs on the machine do not move) and wall, median and max.

Runs go through ``explore_scenes.run_one`` (same closed loop, same summaries), one at a time;
each summary is kept in --out (default out/explore_dev/<policy>/) and reused on the next call
(the tour's summaries are shared by the policies: out/explore_dev/tour/).

    nice -n 10 .venv/bin/python tools/explore_dev.py --policy route [--scenes ...] [--seeds 0 1]
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from explore_scenes import compare, first, heard_positioned, run_one  # noqa: E402

DEV = [f"randroom-{s}" for s in (6, 9, 10, 11, 12)]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy", choices=("explore", "route"), default="route")
    ap.add_argument("--scenes", nargs="*", default=DEV)
    ap.add_argument("--seeds", nargs="*", type=int, default=[0, 1])
    ap.add_argument("--budget-s", type=float, default=120.0)
    ap.add_argument("--out", type=Path, default=Path("out/explore_dev"))
    ap.add_argument("--config", type=Path, default=None,
                    help="TOML/YAML/JSON overriding the defaults in every run")
    args = ap.parse_args()
    from soundmap.config import Config
    from soundmap.runner import load_models

    tour_dir, pol_dir = args.out / "tour", args.out / args.policy
    tour_dir.mkdir(parents=True, exist_ok=True)
    pol_dir.mkdir(parents=True, exist_ok=True)
    models = load_models(None, Config())
    rows = []
    for scene in args.scenes:
        tour = run_one(scene, "tour", None, args.budget_s, tour_dir, models, config=args.config)
        for seed in args.seeds:
            expl = run_one(scene, args.policy, None, args.budget_s, pol_dir, models, seed,
                           args.config)
            rows.append((scene, seed, tour, expl))

    def fmt(v):
        return "-" if v is None else f"{v:.1f}"

    print(f"\nexplorer policy {args.policy}; budget {args.budget_s:.0f} s per run; L = path "
          "length until every loudspeaker the explorer heard was positioned")
    head = (f"{'scene':<12} {'seed':>4} {'spk':>3} {'h/p':>5} {'L expl m':>8} {'L tour m':>8} "
            f"{'ratio':>6} {'tour h/p':>8} {'only':>4} {'dec':>4} {'cpu ms med/max':>14} "
            f"{'wall ms med/max':>15} {'run s':>6}")
    print(head)
    print("-" * len(head))
    ratios, cpu_all, wall_all, n_only = [], [], [], 0
    for scene, seed, tour, expl in rows:
        fe = first(expl)
        lt, le, ratio, only_ids = compare(tour, expl)
        only = len(only_ids)
        ratios.append(ratio)
        n_only += bool(only)
        cpu, wall = expl["decision_cpu_ms"], expl["decision_ms"]
        cpu_all += cpu
        wall_all += wall
        hp = heard_positioned
        print(f"{scene:<12} {seed:>4} {len(fe):>3} {hp(expl):>5} {fmt(le):>8} {fmt(lt):>8} "
              f"{('inf' if math.isinf(ratio) else f'{ratio:.2f}'):>6} {hp(tour):>8} "
              f"{only:>4} {len(cpu):>4} {statistics.median(cpu):>6.1f}/{max(cpu):<7.1f} "
              f"{statistics.median(wall):>7.1f}/{max(wall):<7.1f} {expl['wall_s']:>6.0f}")
    print(f"\nmedian ratio {statistics.median(ratios):.2f} over {len(ratios)} runs; runs that "
          f"positioned every loudspeaker heard: {sum(not math.isinf(r) for r in ratios)} of "
          f"{len(ratios)}; runs where the explorer positioned loudspeakers the tour never did: "
          f"{n_only} of {len(ratios)}")
    cpu_all.sort()
    wall_all.sort()
    print(f"decisions: {len(cpu_all)}; CPU median {statistics.median(cpu_all):.1f} ms, 90th "
          f"percentile {cpu_all[int(0.9 * (len(cpu_all) - 1))]:.1f} ms, max {cpu_all[-1]:.1f} "
          f"ms (target <= 50 ms); wall median {statistics.median(wall_all):.1f} ms, max "
          f"{wall_all[-1]:.1f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
