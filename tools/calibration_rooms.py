"""The calibration rooms of tools/calibrate_*.py: random shoebox rooms of soundmap.room_training
that play the library's TRAINING clips (never the demo's test clips) under a seed that model
training does not use, each run once through the whole chain (simulator, DSBF > MLF > FBS, the
room PCMs models, streams, triangulation, source map) on the true poses."""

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


def run_room(job: tuple[int, int, float, dict[str, Path], Path]):
    """(RunRecord with every frame's per-model distances, speakers, model labels) of one room."""
    from soundmap.evaluate import load_truth
    from soundmap.io.arrays import ArrayGeometry
    from soundmap.pipeline import GivenPoses, Pipeline
    from soundmap.room_training import scene
    from soundmap.runner import load_models
    from soundmap.sim import Scenario, render

    index, seed, seconds, files, work = job
    scn = Scenario.from_dict(scene(index, seed, files, seconds), base_dir=".")
    sim = render(scn, out_dir=work / f"room{index}", cache=False, show_progress=False)
    cfg = Config()
    models = load_models(None, cfg)
    pipe = Pipeline(ArrayGeometry.load(scn.array), models, GivenPoses(sim.poses), cfg)
    rec = pipe.run(sim.audio)
    speakers = load_truth(sim.out_dir / "truth.json")
    shutil.rmtree(sim.out_dir, ignore_errors=True)
    return rec, speakers, list(models.labels)


def run_rooms(rooms: int, seed: int, seconds: float, workers: int = 2) -> list:
    """run_room for rooms 0 .. rooms-1, in a process pool, with a progress bar."""
    from soundmap.pcms import read_class_folders
    from soundmap.progress import progress_bar
    from soundmap.room_training import class_files

    work = Path(tempfile.mkdtemp(prefix="soundmap-calibration-rooms-"))
    try:
        files = class_files(read_class_folders("library:train"), work)
        jobs = [(i, seed, seconds, files, work) for i in range(rooms)]
        out = []
        with progress_bar(total=rooms, desc="rooms (whole chain)", unit="room") as bar, \
                mp.get_context("fork").Pool(workers) as pool:
            for r in pool.imap(run_room, jobs):
                out.append(r)
                bar.update(1)
        return out
    finally:
        shutil.rmtree(work, ignore_errors=True)
