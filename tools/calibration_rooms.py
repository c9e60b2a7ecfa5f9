"""The calibration rooms of tools/calibrate_*.py: random shoebox rooms of soundmap.room_training
that play the library's TRAINING clips (never the demo's test clips) under a seed that model
training does not use, each run once through the whole chain (simulator, DSBF > MLF > FBS, PCMs
models, streams, triangulation, source map) on the true poses.

Two protocols (--protocol):
- held-out-sources (default): the training clips are cut by source file the way PCMs training
  cuts them (soundmap.pcms.split_by_source); PCMs models are trained with the shipped room
  recipe on the fit part only, and the rooms play the held-out source files. The label
  posterior is then calibrated on recordings its models never heard, as the robot meets them
  (the demo plays the library's test files). Classes with a single source file cannot be held
  out and do not play.
- in-sample: the shipped room models, and rooms playing every training clip (sounds the models
  were trained on: an optimistic reading, kept for comparison)."""

from __future__ import annotations

import argparse
import multiprocessing as mp
import shutil
import tempfile
from pathlib import Path

from soundmap.config import Config


def add_room_arguments(ap: argparse.ArgumentParser) -> None:
    """--rooms, --seconds, --seed, --workers: which calibration rooms run_rooms makes."""
    ap.add_argument("--rooms", type=int, default=8, help="rooms to simulate (default 8)")
    ap.add_argument("--seconds", type=float, default=60.0, help="seconds per room (default 60)")
    ap.add_argument("--seed", type=int, default=4242,
                    help="room seed (default 4242; model training uses others)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--protocol", choices=("held-out-sources", "in-sample"),
                    default="held-out-sources",
                    help="held-out-sources (default): models trained on part of the training "
                    "source files, rooms play the others; in-sample: the shipped models, rooms "
                    "play every training clip")


def run_room(job: tuple[int, int, float, dict[str, Path], Path, Path | None]):
    """(RunRecord with every frame's per-model distances, speakers, model labels) of one room;
    models: a PCMs model file, or None for the shipped room models."""
    from soundmap.evaluate import load_truth
    from soundmap.io.arrays import ArrayGeometry
    from soundmap.pipeline import GivenPoses, Pipeline
    from soundmap.room_training import scene
    from soundmap.runner import load_models
    from soundmap.sim import Scenario, render

    index, seed, seconds, files, work, model_file = job
    scn = Scenario.from_dict(scene(index, seed, files, seconds), base_dir=".")
    sim = render(scn, out_dir=work / f"room{index}", cache=False, show_progress=False)
    cfg = Config()
    models = load_models(model_file, cfg)
    pipe = Pipeline(ArrayGeometry.load(scn.array), models, GivenPoses(sim.poses), cfg)
    rec = pipe.run(sim.audio)
    speakers = load_truth(sim.out_dir / "truth.json")
    shutil.rmtree(sim.out_dir, ignore_errors=True)
    return rec, speakers, list(models.labels)


def held_out_models(fit: dict, groups: dict, path: Path) -> Path:
    """PCMs models trained with the shipped room recipe (soundmap data prepare's) on `fit`
    ({label: [signals]}, source keys in `groups`), saved at path (reused when it exists)."""
    from soundmap import room_training
    from soundmap.room_training import room_models_config

    if not path.is_file():
        print(f"training the calibration models on {sum(map(len, fit.values()))} clips of the "
              "fit source files (the shipped room recipe)", flush=True)
        room_training.train_models(fit, room_models_config(), groups=groups).save(path)
    return path


def run_rooms(rooms: int, seed: int, seconds: float, workers: int = 2,
              protocol: str = "held-out-sources", model_cache: Path | None = None) -> list:
    """run_room for rooms 0 .. rooms-1, in a process pool, with a progress bar. protocol: see
    the module docstring; model_cache: where the held-out protocol keeps its trained models."""
    from soundmap import library
    from soundmap.pcms import read_class_folders, split_by_source
    from soundmap.progress import progress_bar
    from soundmap.room_training import class_files

    work = Path(tempfile.mkdtemp(prefix="soundmap-calibration-rooms-"))
    try:
        clips = read_class_folders("library:train")
        model_file = None
        if protocol == "held-out-sources":
            groups = {c: library.sources(c, "train") for c in clips}
            fit, val = split_by_source(clips, groups)
            # split_by_source hands back the clips themselves: keep each fit clip's source key.
            kept = {c: {id(s) for s in fit[c]} for c in fit}
            fit_groups = {c: [k for s, k in zip(clips[c], groups[c], strict=True)
                              if id(s) in kept[c]] for c in fit}
            model_file = held_out_models(fit, fit_groups,
                                         model_cache or work / "held-out.pcms")
            clips = val
        files = class_files(clips, work)
        jobs = [(i, seed, seconds, files, work, model_file) for i in range(rooms)]
        out = []
        with progress_bar(total=rooms, desc="rooms (whole chain)", unit="room") as bar, \
                mp.get_context("fork").Pool(workers) as pool:
            for r in pool.imap(run_room, jobs):
                out.append(r)
                bar.update(1)
        return out
    finally:
        shutil.rmtree(work, ignore_errors=True)
