"""The source map on the intermittent scenario family (soundmap.sim.families): 6-8 loudspeakers
with 30-70 % duty cycles and pauses up to 5 s, the robot circling twice, the MRPT particle filter
localizing it (as `soundmap demo`). Prints one row per seed: loudspeakers, map sources, matched,
missed, false, duplicates, mean error of the matched position sources, labels; then the
acceptance reading (map sources == loudspeakers, mean error, false).

    .venv/bin/python tools/intermittent_mapping.py [--seeds 10] [--first 0] [--workers 2]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import shutil
import tempfile
from pathlib import Path


def _run(job: tuple[int, Path, bool, Path | None]) -> dict:
    from soundmap.config import Config
    from soundmap.evaluate import evaluate, load_truth
    from soundmap.io.arrays import ArrayGeometry
    from soundmap.io.audio import Audio
    from soundmap.pipeline import GivenPoses, Pipeline
    from soundmap.runner import load_models, localize_simulated
    from soundmap.sim import Scenario, render

    seed, work, true_poses, config = job
    scn = Scenario.load(f"intermittent-{seed}")
    sim = render(scn, out_dir=work / f"seed{seed}", show_progress=False)
    cfg = Config.load(config) if config else Config()
    if true_poses:
        from soundmap.robot import OccupancyMap

        provider, occ = GivenPoses(sim.poses), OccupancyMap.load(scn.map or "paper_room")
    else:
        provider, occ = localize_simulated(scn, sim.poses, cfg)
    # The scene's map: its walls are the source map's reflectors.
    pipe = Pipeline(ArrayGeometry.load(scn.array), load_models(None, cfg), provider, cfg, occ)
    audio = Audio(sim.audio, sim.sample_rate)
    rec = pipe.run(audio.samples)
    speakers = load_truth(sim.out_dir / "truth.json")
    m = evaluate(rec, speakers)
    shutil.rmtree(sim.out_dir, ignore_errors=True)
    return {"seed": seed, "speakers": len(speakers), "sources": len(rec.final_map["sources"]),
            "reflections": len(rec.final_map.get("reflections", [])),
            **{k: m.map_sources[k] for k in ("matched", "missed", "false", "duplicates",
                                            "mean_error_mm", "labels", "positioned")},
            "map_recognition": m.map_recognition}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=10, help="how many seeds (default 10)")
    ap.add_argument("--first", type=int, default=0, help="first seed (default 0)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--true-poses", action="store_true",
                    help="the simulator's poses instead of the particle filter")
    ap.add_argument("--config", type=Path, default=None,
                    help="TOML/YAML/JSON overriding the defaults (e.g. a source_map setting)")
    args = ap.parse_args()
    from soundmap.progress import progress_bar

    work = Path(tempfile.mkdtemp(prefix="soundmap-intermittent-"))
    rows = []
    try:
        jobs = [(s, work, args.true_poses, args.config)
                for s in range(args.first, args.first + args.seeds)]
        with progress_bar(total=len(jobs), desc="seeds (simulate, localize, map)",
                          unit="seed") as bar, mp.get_context("fork").Pool(args.workers) as pool:
            for r in pool.imap(_run, jobs):
                rows.append(r)
                bar.update(1)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print("\nseed  speakers  sources  matched  missed  false  dup  positioned  error mm  "
          "labels c/w/u   estimate labels c/w/u %  reflections")
    for r in rows:
        lab, mr = r["labels"], r["map_recognition"]
        err = f"{r['mean_error_mm']:8.0f}" if r["mean_error_mm"] is not None else "       -"
        print(f"{r['seed']:4d}  {r['speakers']:8d}  {r['sources']:7d}  {r['matched']:7d}  "
              f"{r['missed']:6d}  {r['false']:5d}  {r['duplicates']:3d}  {r['positioned']:10d}  "
              f"{err}  {lab['correct']:3d} {lab['wrong']:2d} {lab['unknown']:2d}     "
              f"{100 * mr['correct']:5.1f} {100 * mr['wrong']:5.1f} {100 * mr['unknown']:5.1f}"
              f"  {r['reflections']:11d}")
    equal = sum(r["sources"] == r["speakers"] == r["matched"] for r in rows)
    errs = [r["mean_error_mm"] for r in rows if r["mean_error_mm"] is not None]
    false = sum(r["false"] for r in rows)
    print(f"\nmap sources == loudspeakers (all matched, nothing extra) in {equal} of {len(rows)} "
          f"seeds; mean error {sum(errs) / max(len(errs), 1):.0f} mm; {false} false sources")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
