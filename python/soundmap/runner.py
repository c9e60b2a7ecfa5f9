"""Shared steps of `soundmap run` and `soundmap demo`: models, poses, the chain, the outputs."""

from __future__ import annotations

import time
from pathlib import Path

from soundmap.config import Config
from soundmap.errors import InputError
from soundmap.io.audio import Audio, AudioLevels, StreamedAudio
from soundmap.pipeline import LocalizedPoses, Pipeline, PoseProvider, SensorStep
from soundmap.progress import progress_bar
from soundmap.results import RunRecord, read_run

# [pcms] keys a run applies to the loaded models' decision; every other [pcms] key says how
# models are trained (soundmap pcms train --config) and must agree with the models' own.
DECISION_KEYS = ("unknown_scale", "min_margin")


def load_models(path: Path | None, cfg: Config):
    """The PCMs models of a run, with the decision keys of cfg's [pcms] section applied (only
    those the config file set). A [pcms] training key that the config file set to another value
    than the models were trained with is refused: it would otherwise be silently ignored."""
    return configured_models(_load_model_file(path), cfg)


def configured_models(models, cfg: Config):
    """Models (loaded or just trained) with cfg's [pcms] decision keys applied, refusing [pcms]
    training keys that differ from the models' (load_models)."""
    from soundmap.pcms import PcmsModelSet

    if not isinstance(models, PcmsModelSet):  # another classifier: [pcms] does not describe it
        return models
    given = sorted(k.split(".", 1)[1] for k in cfg.given_keys if k.startswith("pcms."))
    clash = [k for k in given if k not in DECISION_KEYS
             and getattr(cfg.pcms, k) != getattr(models.config, k)]
    if clash:
        which = "; ".join(f"pcms.{k} = {getattr(cfg.pcms, k)!r} but the models have "
                          f"{getattr(models.config, k)!r}" for k in clash)
        raise InputError(f"{which}: these keys say how PCMs models are trained, so they take "
                         "effect in `soundmap pcms train --config FILE`; give the models trained "
                         "so with --models, or drop the keys (a run applies only pcms."
                         f"{' and pcms.'.join(DECISION_KEYS)})")
    decision = {k: getattr(cfg.pcms, k) for k in given if k in DECISION_KEYS}
    return models.with_decision(**decision) if decision else models


def _load_model_file(path: Path | None):
    from soundmap.classify import load_classifier

    if path is None:
        # The pipeline identifies FBS-separated spectra of a reverberant room: the models
        # trained with room + noise copies of the clips make far fewer wrong labels there.
        from soundmap.library import room_models_path

        path = room_models_path()
        if not Path(path).exists():
            raise InputError(f"no default PCMs models at {path}: run `soundmap data prepare` "
                             "(tools/setup.sh does) or pass --models")
    return load_classifier(path)


def read_sensor_log(odometry: Path, scans: Path) -> list[SensorStep]:
    """ODOM.csv: header t,dx,dy,dtheta (robot-frame increment since the previous row; the
    first row's increment is ignored: the filter starts at that row's time, from the start pose
    or the uniform prior, and its step there weighs the first scan with no motion).
    SCANS.npz: arrays t (N,) and ranges (N, rays), metres, NaN = no return, ray i at
    -fov/2 + i * fov / (rays - 1) in the robot frame (anticlockwise, both ends included); its t
    must equal the odometry times. Times count in seconds from the first audio sample."""
    import csv
    import io

    import numpy as np

    from soundmap.io.poses import MAX_SPEED, MAX_YAW_RATE
    from soundmap.io.text import read_text

    try:
        rows = list(csv.reader(io.StringIO(read_text(odometry, "odometry file"), newline="")))
    except csv.Error as e:
        raise InputError(f"{odometry}: not a CSV file ({e})") from e
    if not rows or [h.strip() for h in rows[0][:4]] != ["t", "dx", "dy", "dtheta"]:
        raise InputError(f"{odometry}: header must be t,dx,dy,dtheta")
    body = [r for r in rows[1:] if r and any(c.strip() for c in r)]
    if any(len(r) < 4 for r in body):
        k = next(i for i, r in enumerate(body) if len(r) < 4)
        raise InputError(f"{odometry}: row {k + 2} has {len(body[k])} values; every row needs "
                         "t,dx,dy,dtheta")
    try:
        odo = np.array([[float(c) for c in r[:4]] for r in body], float).reshape(-1, 4)
    except ValueError as e:
        raise InputError(f"{odometry}: non-numeric value ({e})") from e
    if len(odo) < 2:
        raise InputError(f"{odometry}: needs at least two rows")
    if not np.all(np.isfinite(odo)):
        k = int(np.argwhere(~np.isfinite(odo))[0][0])
        raise InputError(f"{odometry}: row {k + 2} has a NaN or Inf value")
    if np.any(np.diff(odo[:, 0]) <= 0):
        k = int(np.argmax(np.diff(odo[:, 0]) <= 0))
        raise InputError(f"{odometry}: times must increase strictly (row {k + 3})")
    dt = np.diff(odo[:, 0])
    with np.errstate(over="ignore"):  # 1e308 m increments: inf, refused just below
        v = np.hypot(odo[1:, 1], odo[1:, 2]) / dt
        w = np.abs(odo[1:, 3]) / dt
    if v.max() > MAX_SPEED or w.max() > MAX_YAW_RATE:
        k = int(np.argmax(np.maximum(v / MAX_SPEED, w / MAX_YAW_RATE)))
        raise InputError(
            f"{odometry}: row {k + 3} moves {v[k]:.3g} m/s, turns {w[k]:.3g} rad/s (limits "
            f"{MAX_SPEED:g} m/s, {MAX_YAW_RATE:g} rad/s): increments in mm or degrees, times in "
            "ms, or an encoder glitch? dx, dy are metres, dtheta radians, t seconds")
    from soundmap.io.npz import load_npz

    z = load_npz(scans, "scans file")
    try:
        st, ranges = np.asarray(z["t"], float), np.asarray(z["ranges"], float)
    except (KeyError, ValueError, TypeError) as e:
        raise InputError(f"{scans}: expected an .npz with numeric arrays t and ranges "
                         f"({type(e).__name__}: {e})") from e
    if (st.ndim != 1 or ranges.ndim != 2 or ranges.shape[1] < 1 or len(st) != len(odo)
            or len(ranges) != len(odo) or not np.allclose(st, odo[:, 0], atol=1e-6)):
        raise InputError(f"{scans}: t must equal the odometry times and ranges be (N, rays); "
                         f"got {st.size} scan times, ranges of shape {ranges.shape}, for "
                         f"{len(odo)} odometry rows")
    if np.any(ranges[np.isfinite(ranges)] < 0):
        raise InputError(f"{scans}: negative ranges; ranges are metres >= 0, NaN for no return")
    odo[0, 1:] = 0.0  # no motion before the first row: the filter starts there
    return [SensorStep(float(odo[k, 0]), tuple(odo[k, 1:]), ranges[k]) for k in range(len(odo))]


def localized_poses(map_path: Path, odometry: Path, scans: Path, cfg: Config,
                    start: tuple[float, float, float] | None = None) -> LocalizedPoses:
    """The particle filter on a user's sensor log: tracking from ``start``, else global."""
    from soundmap.robot import OccupancyMap, ParticleFilterLocalizer

    occ = OccupancyMap.load(map_path)
    steps = read_sensor_log(odometry, scans)
    loc = ParticleFilterLocalizer(occ, cfg.localization)
    if start is not None:
        loc.init_pose(start)
    else:
        loc.init_global()
    return LocalizedPoses(loc, steps)


# The odometry glitch of `soundmap demo --odometry-glitch T` (issue #20): one bogus encoder
# increment, robot frame.
GLITCH = (2.0, 0.0, -60.0)  # m, m, deg


def localize_simulated(scenario, true_poses, cfg: Config, glitch_t: float | None = None):
    """Simulated odometry + laser along the true path, then the MRPT filter tracking from the
    known start pose (paper IV-A). Returns the pose provider and the occupancy map. With
    ``glitch_t`` the odometry step at that time reports the bogus GLITCH increment on top of the
    true motion (the filter must notice it is lost and recover)."""
    import numpy as np

    from soundmap.robot import OccupancyMap, ParticleFilterLocalizer, simulate_sensors

    occ = OccupancyMap.load(scenario.map or "paper_room")
    data = simulate_sensors(occ, true_poses, cfg.localization, seed=scenario.seed)
    if glitch_t is not None:
        if not data.t[1] <= glitch_t <= data.t[-1]:
            raise InputError(f"--odometry-glitch {glitch_t:g}: the drive lasts "
                             f"{data.t[1]:.1f}..{data.t[-1]:.1f} s")
        k = int(np.argmin(np.abs(data.t - glitch_t)))
        data.odometry[k] += (GLITCH[0], GLITCH[1], np.radians(GLITCH[2]))
    loc = ParticleFilterLocalizer(occ, cfg.localization)
    loc.init_pose(data.truth[0])
    steps = [SensorStep(float(data.t[k]), tuple(data.odometry[k]), data.scans[k])
             for k in range(1, len(data.t))]
    provider = LocalizedPoses(loc, steps, start=(float(data.t[0]), np.asarray(data.truth[0])))
    return provider, occ


def run_pipeline(geometry, models, poses: PoseProvider, audio: Audio | StreamedAudio,
                 cfg: Config, out: Path | None = None, on_frame=None,
                 pipeline: Pipeline | None = None, occupancy=None) -> RunRecord:
    """Offline run with a progress bar; prints the real-time factor. A StreamedAudio (files,
    a bag's audio topic) is read in blocks; with ``out`` the per-frame rows go straight to
    out's CSV files (RecordWriter), so memory does not grow with the recording's length. Audio
    level problems (clipping, scale) are warned about; an all-zero recording is refused.
    ``pipeline``: a Pipeline of these inputs made by the caller (to read its map as it runs).
    ``occupancy``: the run's map, if it has one (its walls: the source map's reflection test)."""
    from soundmap.errors import warn
    from soundmap.results import RecordWriter

    pipe = pipeline if pipeline is not None else Pipeline(geometry, models, poses, cfg,
                                                          occupancy)
    pipe.on_health = lambda e: warn(e.message())
    pipe.on_frame = on_frame  # e.g. soundmap.view.LiveRecording.frame (run --view)
    if out is not None:
        pipe.record.writer = RecordWriter(out)
    n = audio.frames
    bar = progress_bar(desc="audition chain", total=pipe.frame_count(n), unit="frame")
    t0 = time.perf_counter()
    try:
        if isinstance(audio, StreamedAudio):
            levels = audio.levels
            rec = pipe.run_blocks(audio.blocks(), pipe.frame_count(n),
                                  on_frame=lambda _done, _total: bar.update(1))
        else:
            levels = AudioLevels()
            levels.add(audio.samples)
            rec = pipe.run(audio.samples, on_frame=lambda _done, _total: bar.update(1))
    finally:
        bar.close()
        if pipe.record.writer is not None and out is None:
            pipe.record.writer.close()
    for problem in levels.check("the recording"):
        warn(problem)
    wall = time.perf_counter() - t0
    what = "audition chain + particle filter" if isinstance(poses, LocalizedPoses) else \
        "audition chain"
    print(f"{what}: {pipe.frame_count(n)} frames, {audio.duration:.1f} s of audio in "
          f"{wall:.1f} s ({audio.duration / max(wall, 1e-9):.1f}x real time)")
    if isinstance(poses, LocalizedPoses):
        print(localization_summary(poses.health_seconds()))
    return rec


def localization_summary(seconds: dict[str, float]) -> str:
    """One line: how long the robot was not `tracking`, per health state."""
    total = sum(seconds.values())
    off = {k: v for k, v in seconds.items() if k != "tracking" and v > 0}
    if not off:
        return f"localization: tracking the whole {total:.1f} s"
    parts = ", ".join(f"{k} {v:.1f} s" for k, v in off.items())
    note = (" (bearings heard while lost or ambiguous are kept in observations.csv but not "
            "triangulated)") if any(k in off for k in ("lost", "ambiguous")) else ""
    return (f"localization: not tracking for {sum(off.values()):.1f} of {total:.1f} s "
            f"({parts}){note}")


# Pictures of long runs draw the rows of at most this many evenly spaced frames (about 10 min
# of audio): memory stays bounded and a plot of more points shows nothing more.
PLOT_FRAMES = 20000


def write_outputs(rec: RunRecord, out: Path, *, truth: Path | None = None, speakers=None,
                  occupancy=None, true_poses=None, title: str = "soundmap"):
    """map.json, estimates.csv, observations.csv, poses.csv, map.png, tracks.png (+ metrics)."""
    from soundmap.viz import plot_map, plot_tracks

    rec.write(out)
    if rec.health:
        write_health(rec.health, out / "health.json")
    streamed = rec.writer is not None
    metrics = None
    if truth is not None and speakers is None:
        from soundmap.evaluate import load_truth

        speakers = load_truth(truth)
    if speakers is not None:
        from soundmap.evaluate import evaluate, write_metrics

        # Score what was written, so `soundmap evaluate DIR` later gives the same numbers.
        metrics = evaluate(read_run(out), speakers)
        write_metrics(metrics, out)
    if streamed:  # the rows are in the files only: read back what the pictures draw
        rec = read_run(out, max_frames=PLOT_FRAMES)
    plot_map(rec, out / "map.png", speakers=speakers, occupancy=occupancy,
             true_poses=true_poses, title=title)
    plot_tracks(rec, out / "tracks.png", speakers=speakers)
    return metrics


def write_health(events: list[dict], path: Path) -> None:
    """health.json: the channel-health events of a run (soundmap.health) and, per channel that
    had any, its state at the end."""
    import json

    last: dict[int, str] = {}
    for e in events:
        last[e["channel"]] = "ok" if e["event"] == "restored" else e["event"]
    path.write_text(json.dumps({
        "events": events,
        "at_end": {str(c): st for c, st in sorted(last.items())},
        "excluded_at_end": sorted(c for c, st in last.items()
                                  if st in ("dead", "noisy", "delayed"))}, indent=1) + "\n")
