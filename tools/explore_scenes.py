"""Issue #18 acceptance 1 and 2: the exploring robot against the paper's fixed tour.

Scenes: paper-mapping and randroom-1..5 (random rooms, 6-10 loudspeakers, furniture; seeds
fixed). Per scene three runs of the same closed loop (``soundmap.explore.run_exploration``, MRPT
poses, causal rendering), each for --budget-s seconds:
  tour      the scenario's fixed path (the demo's tour);
  explore   the information-gain policy;
  interest  the same with --interest LABEL, LABEL by a fixed rule applied to the explore run
            (never to the interest run's outcome): --interest-rule last (default) takes the
            loudspeaker the explorer heard and positioned last (never positioned counts as
            last; ties: the lowest id), the one the robot would reach latest without being
            told, so there is time to gain; --interest-rule first takes loudspeaker 1.

Printed per scene: loudspeakers; heard / positioned (within 200 mm, 2-sigma <= 0.3 m) by tour and
explorer; path length until every loudspeaker the explorer heard was positioned, for each
policy (- = never within the budget); their ratio; the loudspeakers the explorer positioned and
the tour never did; the interest loudspeaker's first positioned time without / with the interest
term. Acceptance 1: median ratio <= 0.6 over the scenes, or sources positioned the tour never
positions; acceptance 2: interest sooner in >= 5 of 6.

Each run's summary is kept in --out (default out/explore_scenes/) and reused on the next call
with the same --config (a summary of other settings is run again and replaced; delete a file
to re-run it). About 2-3 min wall per run on this machine: run it with nice.

    nice .venv/bin/python tools/explore_scenes.py [--budget-s 120] [--scenes paper-mapping ...]
        [--seed 0 1 ...]

One run per scene moves a single table's median by far more than most policy changes; with
several --seed values each seed prints its table and the acceptance-1 reading is pooled over
every scene-seed run (median ratio, runs that positioned every loudspeaker heard).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import statistics
import time
from pathlib import Path

SCENES = ["paper-mapping"] + [f"randroom-{s}" for s in range(1, 6)]


def run_one(scene: str, policy: str, interest: str | None, budget: float, out: Path,
            models, seed: int = 0, config: Path | None = None) -> dict:
    from soundmap.config import Config
    from soundmap.explore.loop import ExploreSettings, run_exploration
    from soundmap.sim import Scenario

    # the explorer's files are named "explore" whatever its policy (one table per --out), with
    # the seed of its draws when it is not 0; the tour has no draws
    tag = "interest" if interest else ("tour" if policy == "tour" else "explore")
    if seed and policy != "tour":
        tag += f"-s{seed}"
    f = out / (f"{scene}.{tag}.json" if not interest else f"{scene}.{tag}-{interest}.json")
    # a kept summary is reused only for the same settings (--config file's content, or none)
    given = None if config is None else hashlib.sha256(Path(config).read_bytes()).hexdigest()[:16]
    if f.is_file():
        kept = json.loads(f.read_text())
        if kept.get("config") == given:
            return kept
    t0 = time.perf_counter()
    res = run_exploration(Scenario.load(scene),
                          ExploreSettings(policy=policy, budget_s=budget, interest=interest,
                                          seed=seed),
                          Config.load(config) if config else None, models=models)
    ms = sorted(d.wall_ms for d in res.decisions)
    summary = {"scene": scene, "run": tag, "policy": policy, "seed": seed, "interest": interest,
               "config": given, "exploration": res.exploration_metrics(),
               "wall_s": round(time.perf_counter() - t0, 1),
               "wall_parts_s": {k: round(v, 2) for k, v in res.wall.items()},
               "decision_ms": ms, "decision_cpu_ms": sorted(d.cpu_ms for d in res.decisions),
               "kept": sum(d.kept for d in res.decisions)}
    f.write_text(json.dumps(summary, indent=1) + "\n")
    print(f"  {scene} {tag}: {summary['exploration']['positioned']} of "
          f"{summary['exploration']['sources']} positioned, "
          f"{summary['exploration']['path_length_m']:.1f} m, wall {summary['wall_s']:.0f} s",
          flush=True)
    return summary


def first(run: dict) -> dict[int, dict]:
    return {s["id"]: s for s in run["exploration"]["speakers"]}


def interest_speaker(expl: dict, rule: str) -> int:
    """The loudspeaker whose label the interest run asks for (module docstring)."""
    sp = expl["exploration"]["speakers"]
    if rule == "first":
        return sp[0]["id"]
    heard = [s for s in sp if s["heard_at_s"] is not None] or sp
    return min(heard, key=lambda s: (-(s["positioned_at_s"] if s["positioned_at_s"] is not None
                                       else math.inf), s["id"]))["id"]


def length_to_position(run: dict, ids: set[int]) -> float | None:
    """Path length (m) when the last of ``ids`` was first positioned by this run, or None."""
    sp = first(run)
    vals = [sp[i]["positioned_at_m"] for i in ids]
    if not ids or any(v is None for v in vals):
        return None
    return max(vals)


def compare(tour: dict, expl: dict) -> tuple[float | None, float | None, float, list[int]]:
    """The explorer against the tour on what the explorer heard: (L tour, L expl, their ratio,
    the loudspeakers the explorer positioned and the tour never did). The ratio is 0.0 when
    the tour never positions them all, inf when the explorer does not."""
    ft, fe = first(tour), first(expl)
    heard = {i for i, s in fe.items() if s["heard_at_s"] is not None}
    lt, le = length_to_position(tour, heard), length_to_position(expl, heard)
    if le is not None and lt is not None:
        ratio = le / lt
    elif le is not None:
        ratio = 0.0
    else:
        ratio = math.inf
    only = [i for i in fe if fe[i]["positioned_at_s"] is not None
            and ft[i]["positioned_at_s"] is None]
    return lt, le, ratio, only


def heard_positioned(run: dict) -> str:
    """'heard/positioned' loudspeakers of a run at its end."""
    sp = run["exploration"]["speakers"]
    return f"{sum(s['heard_at_s'] is not None for s in sp)}/{run['exploration']['positioned']}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--budget-s", type=float, default=120.0)
    ap.add_argument("--scenes", nargs="*", default=SCENES)
    ap.add_argument("--out", type=Path, default=Path("out/explore_scenes"))
    ap.add_argument("--no-interest", action="store_true", help="skip the interest runs")
    ap.add_argument("--config", type=Path, default=None,
                    help="TOML/YAML/JSON overriding the defaults in every run")
    ap.add_argument("--policy", choices=("explore", "route"), default="explore",
                    help="the explorer's policy (explore and interest runs; default explore)")
    ap.add_argument("--seed", type=int, nargs="+", default=[0],
                    help="seed(s) of the explorer's draws (files of seed s != 0 end in -sS); "
                         "several seeds print a table each and the acceptance-1 reading pooled "
                         "over every scene-seed run")
    ap.add_argument("--interest-rule", choices=("last", "first"), default="last",
                    help="which loudspeaker's label the interest run asks for (see above)")
    args = ap.parse_args()
    from soundmap.config import Config
    from soundmap.runner import load_models

    args.out.mkdir(parents=True, exist_ok=True)
    models = load_models(None, Config())
    pooled: list[float] = []
    for seed in args.seed:
        pooled += seed_table(args, seed, models)
    if len(args.seed) > 1:
        med = statistics.median(pooled) if pooled else math.nan
        done = sum(not math.isinf(r) for r in pooled)
        print(f"\npooled over seeds {' '.join(map(str, args.seed))}: acceptance 1 median ratio "
              f"{med:.2f} over {len(pooled)} scene-seed runs (target <= 0.60); runs that "
              f"positioned every loudspeaker the explorer heard: {done} of {len(pooled)}")
    return 0


def seed_table(args, seed: int, models) -> list[float]:
    """Run (or reuse) one seed's tour / explore / interest runs and print its table; returns
    its acceptance-1 ratios, one per scene."""
    from soundmap.sim import Scenario

    rows = []
    for scene in args.scenes:
        scn = Scenario.load(scene)
        tour = run_one(scene, "tour", None, args.budget_s, args.out, models,
                       config=args.config)
        expl = run_one(scene, args.policy, None, args.budget_s, args.out, models, seed,
                       args.config)
        sid = interest_speaker(expl, args.interest_rule)
        label = next(sp.label for sp in scn.speakers if sp.id == sid)
        intr = (None if args.no_interest else
                run_one(scene, args.policy, label, args.budget_s, args.out, models, seed,
                        args.config))
        rows.append((scene, scn, sid, label, tour, expl, intr))

    def fmt(v, unit=""):
        return "-" if v is None else f"{v:.1f}{unit}"

    print(f"\nexplorer policy {args.policy}, seed {seed}; budget {args.budget_s:.0f} s per "
          "run; positioned = within 200 mm with 2-sigma "
          "<= 0.3 m; L = path length until every loudspeaker the explorer heard was positioned")
    head = (f"{'scene':<14} {'spk':>3} {'tour h/p':>8} {'expl h/p':>8} {'L tour m':>8} "
            f"{'L expl m':>8} {'ratio':>6} {'only expl':>9}  {'interest (spk)':<19} "
            f"{'t without':>9} {'t with':>7} {'sooner':>6}")
    print(head)
    print("-" * len(head))
    ratios, wins, sooner_n, n_int = [], 0, 0, 0
    for scene, scn, sid, label, tour, expl, intr in rows:
        fe = first(expl)
        lt, le, ratio, only = compare(tour, expl)
        ratios.append(ratio)
        wins += bool(only)
        tw = fe[sid]["positioned_at_s"]
        ti = first(intr)[sid]["positioned_at_s"] if intr else None
        soon = None
        if intr is not None:
            n_int += 1
            soon = (ti is not None) and (tw is None or ti < tw)
            sooner_n += bool(soon)
        h = heard_positioned
        print(f"{scene:<14} {len(scn.speakers):>3} {h(tour):>8} {h(expl):>8} {fmt(lt):>8} "
              f"{fmt(le):>8} {('inf' if math.isinf(ratio) else f'{ratio:.2f}'):>6} "
              f"{len(only):>9}  {f'{label} ({sid})':<19} {fmt(tw, ' s'):>9} {fmt(ti, ' s'):>7} "
              f"{'-' if soon is None else ('yes' if soon else 'no'):>6}")
    med = statistics.median(ratios) if ratios else math.nan
    print(f"\nacceptance 1: median ratio {med:.2f} (target <= 0.60); scenes where the explorer "
          f"positions loudspeakers the tour never does: {wins} of {len(rows)}")
    if n_int:
        print(f"acceptance 2: interest loudspeaker positioned sooner in {sooner_n} of {n_int} "
              "scenes (target >= 5 of 6)")
    walls = [r["wall_s"] for *_, t, e, i in rows for r in (t, e, i) if r is not None]
    runs = [r for *_, t, e, i in rows for r in (e, i) if r is not None]
    ms = sorted(m for r in runs for m in r["decision_ms"])
    cpu = sorted(m for r in runs for m in r.get("decision_cpu_ms", []))
    if ms:
        print(f"decisions: {len(ms)} ({sum(r.get('kept', 0) for r in runs)} kept the plan "
              f"being driven); wall median {ms[len(ms) // 2]:.0f} ms, 90th percentile "
              f"{ms[int(0.9 * (len(ms) - 1))]:.0f} ms, max {ms[-1]:.0f} ms; run wall "
              f"{min(walls):.0f}-{max(walls):.0f} s for {args.budget_s:.0f} s budgets")
    if cpu:
        print(f"decision CPU (the thread's own time; other jobs on the machine do not move it):"
              f" median {cpu[len(cpu) // 2]:.1f} ms, 90th percentile "
              f"{cpu[int(0.9 * (len(cpu) - 1))]:.1f} ms, max {cpu[-1]:.1f} ms (target <= 50 ms)")
    return ratios


if __name__ == "__main__":
    raise SystemExit(main())
