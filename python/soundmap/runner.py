"""Shared steps of `soundmap run` and `soundmap demo`: models, poses, the chain, the outputs."""

from __future__ import annotations

import time
from pathlib import Path

from soundmap.config import Config
from soundmap.errors import InputError
from soundmap.io.audio import Audio
from soundmap.pipeline import LocalizedPoses, Pipeline, PoseProvider
from soundmap.progress import progress
from soundmap.results import RunRecord


def load_models(path: Path | None, cfg: Config):
    from soundmap.pcms import PcmsModelSet

    if path is None:
        from soundmap.library import default_models_path

        path = default_models_path()
        if not Path(path).exists():
            raise InputError(f"no default PCMs models at {path}: run `soundmap data prepare` "
                             "(tools/setup.sh does) or pass --models")
    return PcmsModelSet.load(path)


def localized_poses(map_path: Path, odometry: Path, scans: Path, cfg: Config) -> PoseProvider:
    from soundmap.robot import OccupancyMap, ParticleFilterLocalizer, read_sensor_log

    occ = OccupancyMap.load(map_path)
    steps, start = read_sensor_log(odometry, scans)
    loc = ParticleFilterLocalizer(occ, cfg.localization, initial_pose=start)
    return LocalizedPoses(loc, steps)


def run_pipeline(geometry, models, poses: PoseProvider, audio: Audio, cfg: Config) -> RunRecord:
    """Offline run with a progress bar; prints the real-time factor."""
    pipe = Pipeline(geometry, models, poses, cfg)
    hop, n = cfg.frontend.hop_length, cfg.frontend.frame_length
    total = max((audio.samples.shape[1] - n) // hop + 1, 0)
    bar = progress(range(total), desc="audition chain", total=total, unit="frame")
    it = iter(bar)
    t0 = time.perf_counter()

    def tick(done: int, _total: int) -> None:
        next(it, None)

    rec = pipe.run(audio.samples, on_frame=tick)
    wall = time.perf_counter() - t0
    print(f"audition chain: {len(rec.frame_times)} frames, {audio.duration:.1f} s of audio in "
          f"{wall:.1f} s ({audio.duration / max(wall, 1e-9):.1f}x real time)")
    return rec


def write_outputs(rec: RunRecord, out: Path, *, truth: Path | None = None, speakers=None,
                  occupancy=None, true_poses=None, title: str = "soundmap"):
    """map.json, estimates.csv, observations.csv, poses.csv, map.png, tracks.png (+ metrics)."""
    from soundmap.viz import plot_map, plot_tracks

    rec.write(out)
    metrics = None
    if truth is not None and speakers is None:
        from soundmap.evaluate import load_truth

        speakers = load_truth(truth)
    if speakers is not None:
        from soundmap.evaluate import evaluate, write_metrics

        metrics = evaluate(rec, speakers)
        write_metrics(metrics, out)
    plot_map(rec, out / "map.png", speakers=speakers, occupancy=occupancy,
             true_poses=true_poses, title=title)
    plot_tracks(rec, out / "tracks.png")
    return metrics
