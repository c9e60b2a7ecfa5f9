"""Room-condition PCMs training data: the front-end's own separated output in simulated rooms.

Models trained on clean clips meet something else on the robot: a reverberant, noisy room, and
spectra that FBS cut out of DSBF-enhanced signals (bins of louder sources zeroed, leakage of the
others). This module renders random rooms (soundmap.sim: shoebox, RT20 0.10-0.35 s, pink
diffuse noise at 10-20 dB SNR) in which 3-8 loudspeakers play the library's TRAINING clips of
distinct classes while the robot drives a loop, runs the real front-end (DSBF > MLF > FBS) and
keeps each detection's separated spectrum with the label of the one loudspeaker within
``GATE_DEG`` of its map-frame bearing (as soundmap.evaluate associates detections), when that
loudspeaker's dry signal is above the PCMs silence floor in the frame.

Rooms, positions and clip orders are drawn from a seed: the frames are the same on every
machine. The built-in scenarios (paper-*) play the library's TEST clips, so models trained on
these frames never heard the sounds they are scored on.
"""

from __future__ import annotations

import math
import shutil
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

GATE_DEG = 8.0
# Bump when the frames this module makes change: `soundmap data prepare` then retrains models
# whose record (calibration["room_training"]["version"]) is older.
VERSION = 2
SCENE_SECONDS = 30.0


def scene(index: int, seed: int, sound_files: Mapping[str, Path],
          seconds: float = SCENE_SECONDS) -> dict:
    """Scenario dict (soundmap.sim.Scenario.from_dict) of training room `index`, `seconds`
    long: classes are the keys of sound_files, each loudspeaker plays one class's file."""
    rng = np.random.default_rng([seed, 7001, index])
    labels = sorted(sound_files)
    length, width = rng.uniform(8.0, 18.0), rng.uniform(6.0, 10.0)
    n = int(rng.integers(min(3, len(labels)), min(8, len(labels)) + 1))
    # Every class gets its turn: the scene's first class cycles through the list.
    first = labels[index % len(labels)]
    rest = [c for c in labels if c != first]
    chosen = [first, *rng.choice(rest, n - 1, replace=False).tolist()]
    speakers = []
    for j, label in enumerate(chosen):
        while True:  # away from the robot's lane (|y| < 1 m)
            p = [rng.uniform(-length / 2 + 0.5, length / 2 - 0.5),
                 rng.uniform(-width / 2 + 0.5, width / 2 - 0.5), rng.uniform(0.8, 1.2)]
            if abs(p[1]) > 1.0:
                break
        speakers.append({"id": j + 1, "position": p, "label": label,
                         "sound": str(sound_files[label]), "gain_db": float(rng.uniform(-4, 4))})
    y0 = rng.uniform(-0.5, 0.5)
    lx, ly = length / 2, y0
    return {
        "name": f"room-training-{index}", "seed": int(seed * 1000 + index),
        "duration": seconds,
        "room": {"size": [length, width, 3.0], "origin": [-length / 2, -width / 2, 0.0],
                 "rt20": float(rng.uniform(0.10, 0.35))},
        "array": {"name": "soundmap32", "height": 0.8},
        "noise": {"snr_db": float(rng.uniform(10.0, 20.0)), "color": "pink",
                  "sensor_snr_db": 40.0},
        "speakers": speakers,
        "trajectory": {"kind": "polyline", "speed": 0.4, "loop": True,
                       "waypoints": [[-lx + 1.0, ly - 0.8], [lx - 1.0, ly - 0.8],
                                     [lx - 1.5, ly + 0.8], [-lx + 1.5, ly + 0.8]]},
    }


def separated_frames(scenario_dict: dict, silence_floor_db: float = -40.0
                     ) -> dict[str, np.ndarray]:
    """Render one scenario, run the front-end, return {label: (n, 513) float32 magnitudes} of
    the detections associated with a loudspeaker (module docstring)."""
    from soundmap.config import Config
    from soundmap.evaluate import speakers_near_bearing
    from soundmap.frontend import Frontend
    from soundmap.io.arrays import ArrayGeometry
    from soundmap.sim import Scenario, render
    from soundmap.sim.acoustics import C_SOUND

    scn = Scenario.from_dict(scenario_dict, base_dir=".")
    sim = render(scn, cache=False, show_progress=False)  # a fresh render keeps the dry signals
    geo = ArrayGeometry.load(scn.array)
    cfg = Config().frontend
    results = Frontend(geo, cfg).process_recording(sim.audio)
    spk = sim.truth["speakers"]
    xy = np.array([[s["x"], s["y"]] for s in spk])
    dry = sim.sources
    # On the library's scale (clips peak at 0.9), so the floor gates these frames as it gates
    # the clean training frames: the simulator scales every loudspeaker to one RMS, which would
    # lift the quiet tails of sparse sounds (doors) far above it.
    scale = 0.9 / np.maximum(np.max(np.abs(dry), axis=1), 1e-12)
    n, fs = cfg.frame_length, cfg.sample_rate
    out: dict[str, list[np.ndarray]] = {}
    gate = math.radians(GATE_DEG)
    for fr in results:
        if not fr.detections:
            continue
        x, y, th = sim.poses.interpolate(np.array([fr.t]))[0]
        for d, sp in zip(fr.detections, fr.separated, strict=True):
            near = speakers_near_bearing((x, y), th + math.radians(d.azimuth_deg), xy, gate)
            if len(near) != 1 or not np.any(sp):
                continue
            k = int(near[0])
            # the loudspeaker's own signal in this frame, delayed by the propagation time
            delay = int(np.hypot(xy[k, 0] - x, xy[k, 1] - y) / C_SOUND * fs)
            a = max(int(round(fr.t * fs)) - n // 2 - delay, 0)
            seg = dry[k, a:a + n].astype(np.float64) * scale[k]
            if not len(seg) or 10 * np.log10(np.mean(seg**2) + 1e-20) <= silence_floor_db:
                continue
            out.setdefault(spk[k]["label"], []).append(np.abs(sp).astype(np.float32))
    return {k: np.stack(v) for k, v in out.items()}


def _job(args: tuple[dict, float]) -> dict[str, np.ndarray]:
    return separated_frames(*args)


def class_files(clips: Mapping[str, Sequence[np.ndarray]], folder: Path) -> dict[str, Path]:
    """One WAV per class in folder: its clips ({label: [mono 16 kHz signals]}) one after the
    other with 0.25 s gaps, what a scene's loudspeaker of that class plays."""
    import soundfile as sf

    files = {}
    gap = np.zeros(4000, np.float32)
    for label, sigs in clips.items():
        parts = [p for s in sigs if len(s) for p in (np.asarray(s, np.float32), gap)]
        if parts:
            files[label] = Path(folder) / f"{label}.wav"
            sf.write(str(files[label]), np.concatenate(parts), 16000, subtype="FLOAT")
    return files


def collect(clips: Mapping[str, Sequence[np.ndarray]], scenes: int, seed: int,
            silence_floor_db: float = -40.0, workers: int = 2, desc: str = "room training",
            seconds: float = SCENE_SECONDS, executor=None) -> dict[str, np.ndarray]:
    """Separated frames of `scenes` random rooms of `seconds` whose loudspeakers play `clips`
    ({label: [mono 16 kHz signals]}, concatenated per class with 0.25 s gaps). Uses `workers`
    processes, or the rooms run on `executor` (a soundmap.executors.Executor: a local pool or
    a Dask cluster; it must see this machine's temporary folder) and `workers` is ignored. The
    frames are the same either way: the rooms' results are joined in room order."""
    import contextlib
    import multiprocessing as mp

    from soundmap.progress import progress_bar

    work = Path(tempfile.mkdtemp(prefix="soundmap-room-training-"))
    found: dict[str, list[np.ndarray]] = {}
    try:
        files = class_files(clips, work)
        jobs = [(scene(i, seed, files, seconds), silence_floor_db) for i in range(scenes)]
        with contextlib.ExitStack() as stack:
            bar = stack.enter_context(progress_bar(total=scenes, desc=desc, unit="room"))
            if executor is not None:
                results = executor.map(_job, jobs)  # in room order, whatever finishes first
            elif workers > 1:
                pool = stack.enter_context(mp.get_context("fork").Pool(workers))
                results = pool.imap(_job, jobs)  # in order: the frames do not depend on timing
            else:
                results = map(_job, jobs)
            for r in results:
                for k, v in r.items():
                    found.setdefault(k, []).append(v)
                bar.update(1)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return {k: np.concatenate(v) for k, v in found.items()}


def train_models(clips: Mapping[str, Sequence[np.ndarray]], config,
                 groups: Mapping[str, Sequence[str]] | None = None, executor=None,
                 seconds: float | None = None):
    """PCMs models with room-condition training (the recipe of `data prepare`'s
    default-room.pcms when config is its settings): config.room_scenes rooms of this module
    play the source files soundmap.pcms.split_by_source keeps for fitting and their separated
    frames join the clean ones; config.room_validation_scenes more rooms play the held-out
    source files and calibrate the decision. With room_scenes = 0 it is plain
    PcmsModelSet.train. executor: where the rooms run (a soundmap.executors.Executor; None: a
    fork pool of 2); the rooms' frames are joined in room order, so the models are the same on
    any executor. seconds: each room's length (default SCENE_SECONDS), for quick trials and
    tests. The models' calibration records which room-training code made the frames."""
    from soundmap.pcms import PcmsModelSet, split_by_source

    if config.room_scenes <= 0:
        return PcmsModelSet.train(clips, config, groups=groups)
    fit, val = split_by_source(clips, groups)
    where = {"executor": executor, "seconds": seconds or SCENE_SECONDS}
    frames = collect(fit, config.room_scenes, config.seed, config.silence_floor_db,
                     desc="rooms (fit)", **where)
    validation = None
    if config.room_validation_scenes > 0 and len(val) >= 2:
        validation = collect(val, config.room_validation_scenes, config.seed + 1,
                             config.silence_floor_db, desc="rooms (validation)", **where)
    models = PcmsModelSet.train(clips, config, groups=groups, frames=frames,
                                validation_frames=validation)
    record = {"version": VERSION, "fit_frames": {k: len(v) for k, v in frames.items()},
              "validation_frames": {k: len(v) for k, v in (validation or {}).items()}}
    models.calibration = {**(models.calibration or {}), "room_training": record}
    return models


# ----------------------------------------------------------------------------------------------
# The shipped recipes (`soundmap data prepare` trains them)

# Level planes of the peak-referenced room models: dB below the frame's strongest band (a
# finer grid, -30..-3 dB in 8 steps, made more wrong labels after calibration).
ROOM_LEVELS_DB = (-15.0, -10.0, -5.0)


def room_models_config():
    """The room-condition recipe of `data prepare` (see shipped_model_sets), for tools that train
    models the same way on other clips (tools/calibration_rooms.py)."""
    return shipped_model_sets()[1][1]


def shipped_model_sets():
    """(path, config) of the models `data prepare` trains: the defaults (clean training) and the
    room-condition set for separated, reverberant input (soundmap.room_training: 24 simulated
    rooms of the front-end's separated frames join the clean frames, 8 more rooms playing the
    held-out source files calibrate the decision; peak-referenced binarization, 32 bands over
    300-5000 Hz, with FBS-emptied bands read as zero bits). README 'PCMs' says what else was
    measured (40 bands over 200-6000 Hz: better top-1 on the validation rooms, but its
    calibrated decision made more wrong labels on the demo and two-source scenes)."""
    import dataclasses

    from soundmap import library
    from soundmap.config import PcmsConfig

    clean = PcmsConfig()
    return [(library.default_models_path(), clean),
            (library.room_models_path(), dataclasses.replace(
                clean, peak_reference=True, marginalize_missing=False, f_min=300.0, f_max=5000.0,
                levels_db=ROOM_LEVELS_DB, room_scenes=24, room_validation_scenes=8,
                calibrate_max_wrong=0.05))]
