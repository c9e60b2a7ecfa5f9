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
from soundmap.io.audio import Audio, resample_to
from soundmap.io.rosbag import (
    Bag,
    BagInput,
    BagOptions,
    BagPlan,
    array_geometry,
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
    """Everything ``run --bag`` hands the pipeline, plus what it read (for the report)."""

    plan: BagPlan
    input: BagInput
    geometry: ArrayGeometry
    audio: Audio
    poses: PoseProvider
    occupancy: object | None = None


def open_bag_run(path: Path, geo: ArrayGeometry, cfg: Config, opts: BagOptions, *,
                 resample: bool = False, start: tuple[float, float, float] | None = None,
                 poses_file: Path | None = None) -> BagRun:
    """Validate the bag for this array and config, then read it (errors name the topic, frame
    or field to fix). ``poses_file`` (t,x,y,theta CSV) replaces the bag's poses."""
    fe = cfg.frontend
    with Bag(path) as bag:
        plan = plan_bag(bag, opts, channels=geo.size, sample_rate=fe.sample_rate,
                        resample=resample)
        if poses_file is not None:
            plan.poses_from = "file"
            plan.notes.append(f"poses from {poses_file} (t from the first audio sample)")
        binput = load_bag_input(bag, plan, opts, frame_length=fe.frame_length, start=start) \
            if poses_file is None else _audio_only(bag, plan, opts)
    samples = binput.samples
    if binput.sample_rate != fe.sample_rate:
        samples = resample_to(samples, binput.sample_rate, fe.sample_rate)
    audio = Audio(samples, fe.sample_rate)
    if samples.shape[1] < fe.frame_length:
        raise InputError(f"bag {path}: the audio is {audio.duration:.3f} s long; one frame "
                         f"needs {fe.frame_length / fe.sample_rate:.3f} s")
    occupancy = None
    provider: PoseProvider
    if poses_file is not None:
        from soundmap.io.poses import read_poses

        given = read_poses(poses_file)
        first = fe.frame_length / 2 / fe.sample_rate
        last = (samples.shape[1] - fe.frame_length / 2) / fe.sample_rate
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
    return BagRun(plan, binput, array_geometry(geo, plan), audio, provider, occupancy)


def _audio_only(bag: Bag, plan: BagPlan, opts: BagOptions) -> BagInput:
    samples, t0, rep = bag.read_audio(plan.audio, opts.audio_stamp)
    if opts.strict and (rep.gaps or rep.duplicates):
        raise InputError(f"bag {bag.path}, {plan.audio.topic}: --strict refuses the recording: "
                         + "; ".join(rep.lines()[1:]))
    return BagInput(plan, samples, plan.audio.sample_rate, t0, rep)



def run_with_snapshots(geometry: ArrayGeometry, models, poses: PoseProvider, audio: Audio,
                       cfg: Config, every_s: float = 1.0):
    """The offline run of ``soundmap.runner.run_pipeline`` (same hops, same map), keeping the
    source map every ``every_s`` seconds and at the end (soundmap.io.markers.MapSnapshot)."""
    import time

    import numpy as np

    from soundmap.io.markers import MapSnapshot
    from soundmap.pipeline import Pipeline, map_source_json
    from soundmap.progress import progress_bar

    pipe = Pipeline(geometry, models, poses, cfg)
    hop = cfg.frontend.hop_length
    n_hops = audio.samples.shape[1] // hop
    bar = progress_bar(desc="audition chain", total=pipe.frame_count(audio.samples.shape[1]),
                       unit="frame")
    snaps: list[MapSnapshot] = []
    next_t = every_s
    t0 = time.perf_counter()
    samples = np.asarray(audio.samples, np.float32)

    def snapshot(t: float) -> MapSnapshot:
        return MapSnapshot(t, [map_source_json(s) for s in pipe.map_sources()],
                           np.array(pipe.record.frame_poses, float).reshape(-1, 3))

    try:
        for k in range(n_hops):
            fo = pipe.push(samples[:, k * hop:(k + 1) * hop])
            if fo is None:
                continue
            bar.update(1)
            if fo.t >= next_t:
                snaps.append(snapshot(fo.t))
                next_t += every_s
    finally:
        bar.close()
    pipe.finish()
    rec = pipe.record
    if rec.frame_times:
        snaps.append(snapshot(rec.frame_times[-1]))
    wall = time.perf_counter() - t0
    print(f"audition chain: {len(rec.frame_times)} frames, {audio.duration:.1f} s of audio in "
          f"{wall:.1f} s ({audio.duration / max(wall, 1e-9):.1f}x real time), "
          f"{len(snaps)} map snapshots")
    return rec, snaps
