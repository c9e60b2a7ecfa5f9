"""``soundmap demo``: simulate one of the paper's scenes, map it, score it (the main job)."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

DESCRIPTION = """\
Simulate a built-in scenario of the paper (a moving robot with the 32-mic array in a
reverberant room, loudspeakers playing sounds from the built-in library), localize the robot
with the MRPT particle filter from simulated odometry and laser scans, run the audition chain
(DSBF > MLF > FBS > PCMs > streams > RANSAC triangulation) and score the map like the paper's
Table II.

Scenarios: paper-mapping (11 loudspeakers, default), paper-triangulation, paper-exp4,
paper-exp5; `soundmap sim list` shows them all.

Writes to DIR: sim/ (audio.wav, poses.csv, truth.json), map.json, estimates.csv,
observations.csv, poses.csv, metrics.json, map.png (map, path, speakers, estimates with 2-sigma
ellipses, direction rays) and tracks.png (directions over time), only when the whole demo
succeeded. The default DIR, out/demo, is soundmap's own folder: a demo without --out replaces
its earlier outputs there as with --force. An explicit --out DIR must be new or empty; --force
replaces only soundmap's own files in it (the ones the demo writes and the ones listed in
DIR/.soundmap-output.json) and keeps everything else.
"""

DEFAULT_OUT = Path("out/demo")
OUTPUTS = ("sim/audio.wav", "sim/poses.csv", "sim/truth.json", "map.json", "estimates.csv",
           "observations.csv", "poses.csv", "metrics.json", "map.png", "tracks.png",
           "health.json")  # health.json: only when a channel went bad (soundmap.health)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="simulate a paper scenario, map it and score it",
                       description=DESCRIPTION,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="paper-mapping",
                   help="built-in scenario name or a scenario TOML file (default paper-mapping)")
    p.add_argument("--duration", type=float, help="seconds of motion (default: the scenario's)")
    p.add_argument("--out", type=Path, metavar="DIR",
                   help=f"output folder (default {DEFAULT_OUT}, soundmap's own: replaced as with "
                   "--force); an explicit DIR must be new or empty unless --force")
    p.add_argument("--force", action="store_true",
                   help="write into a non-empty DIR, replacing only soundmap's own output files "
                   "there (every other file is kept)")
    p.add_argument("--config", type=Path, help="TOML/YAML/JSON overriding the paper defaults")
    p.add_argument("--models", type=Path,
                   help="PCMs models (default: the built-in library's room-condition models, "
                   "trained for separated reverberant input)")
    p.add_argument("--odometry-glitch", type=float, metavar="T",
                   help="inject one bogus odometry increment (2 m, -60 deg) at T seconds: the "
                        "particle filter must notice it is lost and recover (poses.csv says "
                        "when it was not tracking)")
    p.add_argument("--true-poses", action="store_true",
                   help="use the simulator's true poses instead of the particle filter")
    p.add_argument("--protocol", choices=("heldout", "paper"), default="heldout",
                   help="heldout (default): the PCMs models come from some recordings of each "
                   "class and the loudspeakers play others (the library's held-out files); "
                   "paper: the paper's VI-C protocol, every recording cut in half in time, the "
                   "first half trains room-condition models (trained once, a few minutes, then "
                   "cached) and the second half plays, so Table II compares like for like")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from soundmap.commands.sim import scenario_inputs
    from soundmap.outputs import OutputFolder
    from soundmap.sim import Scenario

    t_start = time.perf_counter()
    if args.true_poses and args.odometry_glitch is not None:
        from soundmap.errors import InputError

        raise InputError("--odometry-glitch disturbs the particle filter's odometry; with "
                         "--true-poses there is no filter: drop one of them")
    if args.protocol == "paper" and args.models is not None:
        from soundmap.errors import InputError

        raise InputError("--protocol paper trains its own models on the first half of every "
                         "recording: drop --models (or use --protocol heldout)")
    scenario = Scenario.load(args.scenario)
    if args.protocol == "paper":
        from soundmap.protocols import paper_scenario

        scenario = paper_scenario(scenario)  # before the output folder: a refusal writes nothing
    out: Path = DEFAULT_OUT if args.out is None else args.out
    folder = OutputFolder(out, force=args.force or args.out is None,
                          inputs=[*scenario_inputs(scenario), args.config, args.models],
                          will_write=OUTPUTS, command="soundmap demo")
    with folder as tmp:
        metrics = _demo(args, scenario, tmp)
    print()
    print(metrics.table())
    print(f"\nwrote {out}/ (map.png, tracks.png, metrics.json, map.json, estimates.csv, sim/) "
          f"in {time.perf_counter() - t_start:.0f} s")
    return 0


def _demo(args: argparse.Namespace, scenario, out: Path):
    """The demo proper, writing into ``out`` (the staging folder); returns the metrics."""
    from soundmap.config import Config
    from soundmap.io.arrays import ArrayGeometry
    from soundmap.io.audio import Audio
    from soundmap.pipeline import GivenPoses
    from soundmap.runner import configured_models, load_models, run_pipeline, write_outputs
    from soundmap.sim import render

    cfg = Config.load(args.config) if args.config else Config()
    if args.protocol == "paper":
        from soundmap.protocols import paper_models
        from soundmap.room_training import room_models_config

        models = configured_models(paper_models(room_models_config()), cfg)
    else:
        models = load_models(args.models, cfg)
    t0 = time.perf_counter()
    sim = render(scenario, out_dir=out / "sim", duration=args.duration)
    print(f"simulation: {sim.audio.shape[1] / sim.sample_rate:.1f} s of "
          f"{sim.audio.shape[0]}-channel audio in {time.perf_counter() - t0:.1f} s "
          f"(RT20 {sim.truth.get('rt20_s', float('nan')) * 1000:.0f} ms)")
    geo = ArrayGeometry.load(scenario.array)
    occupancy = None
    provider = GivenPoses(sim.poses)
    if not args.true_poses:
        from soundmap.runner import localize_simulated

        provider, occ = localize_simulated(scenario, sim.poses, cfg, args.odometry_glitch)
        occupancy = occ
    # The scene's map: its walls are the source map's reflectors (also with --true-poses).
    from soundmap.robot import OccupancyMap

    walls_map = occupancy if occupancy is not None else \
        OccupancyMap.load(scenario.map or "paper_room")
    rec = run_pipeline(geo, models, provider, Audio(sim.audio, sim.sample_rate), cfg,
                       occupancy=walls_map)
    if not args.true_poses:
        est = np.array([p for _, p in provider.estimates])
        tt = np.array([t for t, _ in provider.estimates])
        err = np.linalg.norm(est[:, :2] - sim.poses.interpolate(tt)[:, :2], axis=1)
        print(f"localization (MRPT particle filter, {len(tt)} steps): position RMSE "
              f"{100 * np.sqrt(np.mean(err**2)):.1f} cm, max {100 * err.max():.1f} cm")
    from soundmap.evaluate import load_truth

    speakers = load_truth(sim.out_dir / "truth.json")
    return write_outputs(rec, out, speakers=speakers, occupancy=occupancy,
                         true_poses=sim.poses, title=f"soundmap demo: {scenario.name}")
