"""``soundmap explore``: the robot changes its motion to localize what it hears (issue #18)."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

DESCRIPTION = """\
Close the loop the paper leaves as its next challenge (VII): a simulated robot that starts with
the occupancy map and knows nothing of the sounds drives, listens and decides where to go next
so as to position what it hears.

Every second the simulator renders the segment the robot is driving (causal: nothing after t
is used at t), the MRPT particle filter localizes it from simulated odometry and laser, and the
audition chain updates the source map. At a goal, when a new sound appears on the map, or every
--replan-s seconds, it samples candidate goals in free space and drives to the one with the most
expected information gain on the source map per second of travel: the log-det reduction of each
positioned sound's covariance from the bearings it would take on the way (bearing Fisher
information with the source map's bearing noise), the expected conversion of direction-only
sounds into positions, and the free space it would hear for the first time. Paths and travel
come from the A*/OMPL planner and curvature-polynomial trajectories; a candidate in an obstacle,
unreachable, refused by the planner or far slower to drive than it was scored on is skipped with
its reason in explore.json. A sound whose bearings fit a wall's image of another only because it
was heard from one place stays on the map as a direction-only sound to investigate (the
source_map.reflection_needs_parallax setting, which this command turns on).

--policy route plans and commits to a whole route instead: a travelling-salesman path through
neighbourhoods of what is unfinished (the disc of a sound not yet approached within 3 m, the
crossing views of a loose position, the viewpoints that would convert a direction-only sound,
and the space not heard yet), re-solved when the map changes and kept while the route through
the goal being driven to costs little more than the best one (docs/explore.md). On the dev
rooms it drives longer than the default policy (docs/explore.md): it is experimental.

--policy tour drives the scenario's fixed tour (the paper's path, as `soundmap demo`) through
the same loop, for comparison. --interest LABEL weights up sounds whose label posterior favours
LABEL (1 + 9 p(LABEL)), e.g. --interest female_voice.

Scenarios: the built-ins (paper-mapping, ...), intermittent-SEED, randroom-SEED (a random room
with furniture and 6-10 loudspeakers), or a scenario TOML with a map.

Writes to DIR: map.json, estimates.csv, observations.csv, poses.csv, map.png, tracks.png,
metrics.json (Table II metrics plus "exploration": policy, path_length_m, time_s, positioned,
sources, all_positioned_at_s, all_positioned_at_m - the last two null when the budget ran out
first; "positioned" = within 200 mm with a 2-sigma radius <= 0.3 m), explore.json (every
decision: time, reason, pose, candidates with their path, travel time, gain, conversions,
coverage, score and status, the chosen goal), explore.png (path, decision points, source map,
speakers heard and positioned over time), sim/truth.json and sim/poses.csv (sim/audio.wav with
--save-audio).
"""


def register(sub: argparse._SubParsersAction) -> None:
    from soundmap.outputs import add_output_arguments

    p = sub.add_parser("explore", help="the robot drives to localize what it hears (closed loop)",
                       description=DESCRIPTION,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="paper-mapping",
                   help="built-in scenario, family member (randroom-3) or TOML (default "
                   "paper-mapping)")
    p.add_argument("--budget-s", type=float, default=120.0,
                   help="seconds of driving (default 120)")
    p.add_argument("--interest", metavar="LABEL",
                   help="weight up sounds whose label posterior favours LABEL")
    p.add_argument("--policy", choices=("explore", "route", "tour"), default="explore",
                   help="explore (default: information gain per travel time), route (a "
                   "travelling-salesman route through the neighbourhoods of what is unfinished, "
                   "committed to) or tour: the scenario's fixed path, same loop")
    p.add_argument("--seed", type=int, default=0, help="seed of the candidate draws (default 0)")
    p.add_argument("--replan-s", type=float, default=4.0,
                   help="a decision at least every this many seconds (default 4)")
    p.add_argument("--true-poses", action="store_true",
                   help="the simulator's poses instead of the particle filter")
    p.add_argument("--save-audio", action="store_true",
                   help="also write sim/audio.wav (32 channels, ~2 MB per second)")
    p.add_argument("--config", type=Path, help="TOML/YAML/JSON overriding the paper defaults")
    p.add_argument("--models", type=Path, help="PCMs models (default: room-condition models)")
    add_output_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # soundmap.explore's submodules, not the package: an editable install made before the
    # package existed sees it as a namespace package (its __init__ is not run)
    from soundmap.commands.sim import scenario_inputs
    from soundmap.config import Config
    from soundmap.errors import InputError
    from soundmap.explore.loop import ExploreSettings, run_exploration
    from soundmap.explore.outputs import OUTPUTS, write_exploration
    from soundmap.outputs import OutputFolder
    from soundmap.progress import progress_bar
    from soundmap.runner import load_models
    from soundmap.sim import Scenario

    t0 = time.perf_counter()
    if args.replan_s <= 0:
        raise InputError(f"--replan-s must be > 0, got {args.replan_s}")
    from soundmap.limits import MAX_EXPLORE_SECONDS

    if not 1.0 < args.budget_s <= MAX_EXPLORE_SECONDS:
        raise InputError(f"--budget-s must be > 1 s and at most {MAX_EXPLORE_SECONDS:g} s (the "
                         f"limit: the loop renders every second of it), got {args.budget_s}")
    scenario = Scenario.load(args.scenario)
    cfg = Config.load(args.config) if args.config else Config()
    models = load_models(args.models, cfg)
    settings = ExploreSettings(policy=args.policy, budget_s=args.budget_s,
                               interest=args.interest, seed=args.seed, replan_s=args.replan_s,
                               true_poses=args.true_poses, keep_audio=args.save_audio)
    will = list(OUTPUTS) + (["sim/audio.wav"] if args.save_audio else [])
    folder = OutputFolder(args.out, force=args.force,
                          inputs=[*scenario_inputs(scenario), args.config, args.models],
                          will_write=will, command="soundmap explore")
    with folder as tmp:
        bar = progress_bar(desc=f"explore ({args.policy})", total=int(round(args.budget_s)),
                           unit="s")
        try:
            res = run_exploration(scenario, settings, cfg, models,
                                  on_segment=lambda t, _b: bar.update(int(round(t)) - bar.n))
        finally:
            bar.close()
        metrics = write_exploration(res, tmp, audio=args.save_audio)
    e = res.exploration_metrics()
    print(metrics.table())
    ms = [d.wall_ms for d in res.decisions]
    cpu = sorted(d.cpu_ms for d in res.decisions)
    print(f"\nexploration ({e['policy']}): {e['positioned']} of {e['sources']} loudspeakers "
          f"positioned (<= 200 mm, 2-sigma <= 0.3 m), {e['path_length_m']:.1f} m in "
          f"{e['time_s']:.0f} s; all positioned at "
          + (f"{e['all_positioned_at_s']:.0f} s / {e['all_positioned_at_m']:.1f} m"
             if e["all_positioned_at_s"] is not None else "- (budget ran out first)"))
    if ms:
        print(f"{len(ms)} decisions ({sum(d.kept for d in res.decisions)} kept the plan "
              f"being driven), median {sorted(ms)[len(ms) // 2]:.0f} ms, max {max(ms):.0f} ms "
              f"wall; CPU median {cpu[len(cpu) // 2]:.0f} ms, max {cpu[-1]:.0f} ms")
    w = res.wall
    print(f"wall {time.perf_counter() - t0:.0f} s (render {w['render']:.0f} s, sensors "
          f"{w['sensors']:.0f} s, chain + filter {w['chain']:.0f} s, decisions "
          f"{w['decide']:.1f} s); wrote {args.out}/")
    return 0
