"""The chain's inputs from a ROS bag (issue #17): audio, the array geometry in its mounting
frame, and the pose provider (/tf, or the MRPT filter on /odom + /scan + /map), for
``soundmap run --bag`` and ``soundmap live --bag-poses``."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from soundmap.config import Config
from soundmap.errors import InputError
from soundmap.io.arrays import ArrayGeometry
from soundmap.io.audio import Audio, StreamedAudio, resample_to
from soundmap.io.rosbag import (
    Bag,
    BagInput,
    BagOptions,
    BagPlan,
    array_geometry,
    audio_input,
    load_bag_input,
    plan_bag,
)
from soundmap.pipeline import GivenPoses, LocalizedPoses, PoseProvider, SensorStep


class MountedPoses(PoseProvider):
    """The pose of a frame fixed on another one: ``inner`` (e.g. the laser frame the particle
    filter localizes) times a constant planar offset (e.g. laser -> array)."""

    def __init__(self, inner: PoseProvider, offset: tuple[float, float, float]):
        self.inner = inner
        self.offset = offset

    def pose_at(self, t: float) -> tuple[float, float, float]:
        x, y, th = self.inner.pose_at(t)
        ox, oy, oth = self.offset
        c, s = math.cos(th), math.sin(th)
        return (x + c * ox - s * oy, y + s * ox + c * oy, math.remainder(th + oth, 2 * math.pi))


@dataclass
class BagRun:
    """Everything ``run --bag`` hands the pipeline, plus what it read (for the report). The audio
    is streamed from the bag as the chain reads it (a bag of any length in bounded memory), so
    the bag stays open until close(): use it as a context manager."""

    plan: BagPlan
    input: BagInput
    geometry: ArrayGeometry
    audio: Audio | StreamedAudio
    poses: PoseProvider
    occupancy: object | None = None
    bag: Bag | None = None

    def close(self) -> None:
        if self.bag is not None:
            self.bag.close()
            self.bag = None

    def __enter__(self) -> BagRun:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_bag_run(path: Path, geo: ArrayGeometry, cfg: Config, opts: BagOptions, *,
                 resample: bool = False, start: tuple[float, float, float] | None = None,
                 poses_file: Path | None = None) -> BagRun:
    """Validate the bag for this array and config, then read its poses and scan its audio
    (errors name the topic, frame or field to fix). ``poses_file`` (t,x,y,theta CSV) replaces
    the bag's poses. The audio is streamed, except audio of another rate (``resample``), which
    is read whole and resampled."""
    bag = Bag(path)
    try:
        return _open(bag, path, geo, cfg, opts, resample, start, poses_file)
    except BaseException:
        bag.close()
        raise


def _open(bag: Bag, path: Path, geo: ArrayGeometry, cfg: Config, opts: BagOptions,
          resample: bool, start: tuple[float, float, float] | None,
          poses_file: Path | None) -> BagRun:
    fe = cfg.frontend
    plan = plan_bag(bag, opts, channels=geo.size, sample_rate=fe.sample_rate, resample=resample)
    whole = plan.audio.sample_rate != fe.sample_rate  # plan_bag let it through: --resample
    if poses_file is not None:
        plan.poses_from = "file"
        plan.notes.append(f"poses from {poses_file} (t from the first audio sample)")
        binput = audio_input(bag, plan, opts, whole=whole)
    else:
        binput = load_bag_input(bag, plan, opts, frame_length=fe.frame_length, start=start,
                                whole=whole)
    audio: Audio | StreamedAudio
    if whole:
        assert binput.samples is not None
        audio = Audio(resample_to(binput.samples, binput.sample_rate, fe.sample_rate),
                      fe.sample_rate)
    else:
        assert binput.stream is not None
        audio = binput.stream
    if audio.frames < fe.frame_length:
        raise InputError(f"bag {path}: the audio is {audio.duration:.3f} s long; one frame "
                         f"needs {fe.frame_length / fe.sample_rate:.3f} s")
    occupancy = None
    provider: PoseProvider
    if poses_file is not None:
        from soundmap.io.poses import read_poses

        given = read_poses(poses_file)
        first = fe.frame_length / 2 / fe.sample_rate
        last = (audio.frames - fe.frame_length / 2) / fe.sample_rate
        if given.t[0] > first or given.t[-1] < last:
            raise InputError(f"{poses_file} covers t = {given.t[0]:.3f}..{given.t[-1]:.3f} s but "
                             f"the bag's audio frames need t = {first:.3f}..{last:.3f} s (t "
                             "counts from the first audio sample's header stamp)")
        provider = GivenPoses(given)
    elif plan.poses_from == "tf":
        provider = GivenPoses(binput.poses)  # type: ignore[arg-type]
    else:
        from soundmap.robot import ParticleFilterLocalizer

        occupancy = binput.occupancy
        loc = ParticleFilterLocalizer(occupancy, cfg.localization)  # type: ignore[arg-type]
        if binput.start is not None:
            loc.init_pose(binput.start)
        else:
            loc.init_global()
        steps = [SensorStep(t, inc, r) for t, inc, r in binput.steps or []]
        provider = LocalizedPoses(loc, steps)
        if any(binput.laser_to_array):
            provider = MountedPoses(provider, binput.laser_to_array)
    return BagRun(plan, binput, array_geometry(geo, plan), audio, provider, occupancy, bag)


def run_with_snapshots(geometry: ArrayGeometry, models, poses: PoseProvider,
                       audio: Audio | StreamedAudio, cfg: Config, markers, *,
                       out: Path | None = None, every_s: float = 1.0, occupancy=None):
    """``soundmap.runner.run_pipeline`` (same hops, same map, same files with ``out``), with
    the source map handed to ``markers`` (soundmap.io.markers.MarkerBagWriter) every ``every_s``
    seconds and at the end, as the run goes: nothing accumulates with the run's length."""
    from soundmap.io.markers import MapSnapshot, PathTrace
    from soundmap.pipeline import Pipeline, map_source_json
    from soundmap.runner import run_pipeline

    pipe = Pipeline(geometry, models, poses, cfg, occupancy)
    path = PathTrace()
    next_t = every_s
    last_t: float | None = None

    def snapshot(t: float) -> None:
        markers.add(MapSnapshot(t, [map_source_json(s) for s in pipe.map_sources()],
                                path.points()))

    def frame(fo) -> None:
        nonlocal next_t, last_t
        path.add(fo.pose)
        last_t = fo.t
        if fo.t >= next_t:
            snapshot(fo.t)
            next_t += every_s

    rec = run_pipeline(geometry, models, poses, audio, cfg, out=out, on_frame=frame,
                       pipeline=pipe)
    if last_t is not None:
        snapshot(last_t)
    print(f"{markers.count} map snapshots")
    return rec
