"""The whole chain of Fig. 1 plus Section IV, frame by frame:

    pose(t) ─┐
    audio hop ─► Frontend (DSBF ► MLF ► FBS) ─► PCMs ─► observations ─► SoundMapper
                                                        (streams eq. 2-3, RANSAC Table I)

Offline and online are the same loop: ``Pipeline.run`` only pushes a file's hops through
``Pipeline.push``, so both give identical maps.
"""

from __future__ import annotations

import dataclasses
import math
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from sys import intern  # a long run's rows share a few labels: one string each

import numpy as np

from soundmap import _core
from soundmap.config import Config
from soundmap.errors import InputError
from soundmap.frontend import core_params as frontend_params
from soundmap.health import ChannelHealth
from soundmap.io.arrays import ArrayGeometry
from soundmap.io.poses import HEALTH_STATES, UNTRUSTED, Poses
from soundmap.mapping import (
    HistoryPrefix,
    MapSnapshot,
    Observation,
    SoundMapper,
    convert_history,
    convert_map_sources,
    convert_sources,
    map_params,
    map_reflections_json,
    walls_of,
)
from soundmap.results import EstimateRow, ObservationRow, RunRecord


class PoseProvider(ABC):
    """Where the array was at time t (map frame). Causal: uses nothing after t."""

    @abstractmethod
    def pose_at(self, t: float) -> tuple[float, float, float]:
        """(x, y, theta) of the array centre at time t."""

    def health_at(self, t: float) -> str:
        """Localization health of pose_at(t) (soundmap.io.poses.HEALTH_STATES), after pose_at."""
        return "tracking"


class GivenPoses(PoseProvider):
    """Poses from a file (t,x,y,theta), interpolated to frame times."""

    def __init__(self, poses: Poses):
        self.poses = poses
        # The interpolation is the C++ core's (pose_track.hpp), shared with map_recording.
        health = [] if poses.health is None else [str(h) for h in poses.health]
        self._track = _core.PoseTrack(poses.t.tolist(), poses.x.tolist(), poses.y.tolist(),
                                      poses.theta.tolist(), health)

    def health_at(self, t: float) -> str:
        """The health column of the latest pose at or before t (a file without one: tracking);
        a frame between two poses takes the worse of the two."""
        return self._track.health_at(t)

    def pose_at(self, t: float) -> tuple[float, float, float]:
        try:
            return self._track.at(t)
        except IndexError as e:
            raise InputError(str(e)) from None


@dataclass
class SensorStep:
    """One odometry increment (robot frame, since the previous step) and laser scan at t."""

    t: float
    odometry: tuple[float, float, float]
    ranges: np.ndarray


class LocalizedPoses(PoseProvider):
    """Poses from the MRPT particle filter (paper IV-A), fed odometry + laser steps.

    Between filter steps the pose is extrapolated at the last estimated velocity, so a frame's
    pose never depends on later sensor data (online == offline)."""

    def __init__(self, localizer, steps: list[SensorStep] | None = None,
                 start: tuple[float, np.ndarray] | None = None):
        self.localizer = localizer
        self._pending: deque[SensorStep] = deque(steps or [])
        # (t, pose) pairs the filter produced, starting with the known start pose if given.
        self.estimates: list[tuple[float, np.ndarray]] = (
            [(float(start[0]), np.asarray(start[1], float))] if start is not None else [])
        self.covariances: list[np.ndarray] = []
        # Localization health of each estimate (the known start pose: tracking).
        self.health: list[str] = ["tracking"] * len(self.estimates)

    def add(self, step: SensorStep) -> None:
        if self._pending and step.t <= self._pending[-1].t:
            raise InputError(f"sensor steps must come in time order (t = {step.t})")
        self._pending.append(step)

    def _advance(self, t: float) -> None:
        while self._pending and self._pending[0].t <= t + 1e-9:
            s = self._pending.popleft()
            est = self.localizer.step(np.asarray(s.odometry, float), np.asarray(s.ranges, float),
                                      s.t)
            self.estimates.append((s.t, np.asarray(est.mean, float)))
            self.covariances.append(np.asarray(est.cov, float))
            self.health.append(est.health)

    def health_at(self, t: float) -> str:
        self._advance(t)
        return self.health[-1] if self.health else "lost"

    def health_seconds(self) -> dict[str, float]:
        """Seconds spent in each health state so far (each estimate holds until the next)."""
        out = dict.fromkeys(HEALTH_STATES, 0.0)
        times = [t for t, _ in self.estimates]
        for k in range(len(times) - 1):
            out[self.health[k]] += times[k + 1] - times[k]
        return out

    def pose_at(self, t: float) -> tuple[float, float, float]:
        self._advance(t)
        if not self.estimates:
            raise InputError(f"no localization estimate at t = {t:.3f} s: the first sensor "
                             "step must not come after the first audio frame")
        t1, p1 = self.estimates[-1]
        if len(self.estimates) >= 2 and t > t1:
            t0, p0 = self.estimates[-2]
            d = p1 - p0
            d[2] = math.remainder(d[2], 2 * math.pi)
            p = p1 + d * min((t - t1) / (t1 - t0), 1.0)
        else:
            p = p1
        return float(p[0]), float(p[1]), float(math.remainder(p[2], 2 * math.pi))


@dataclass
class FrameOutput:
    """What one frame produced (online callers get this from ``push``)."""

    t: float
    pose: tuple[float, float, float]
    observations: list[ObservationRow]
    estimates: list[EstimateRow] = field(default_factory=list)  # estimates.csv rows of t
    spectrum: np.ndarray | None = None  # the frame's spatial spectrum (power per azimuth)
    pose_health: str = "tracking"
    _snapshot: Callable[[], MapSnapshot] | None = field(default=None, repr=False, compare=False)

    @property
    def snapshot(self) -> MapSnapshot:
        """The map at t (live streams, ended ones, each observation's stream), converted from
        the chain when asked: until the next push (an on_frame callback, the caller of push);
        later, ``Pipeline.snapshot()`` is the map then."""
        if self._snapshot is None:
            raise InputError("this frame output carries no map snapshot")
        return self._snapshot()


def chain_params(config: Config):  # -> soundmap._core.ChainParams
    """The C++ parameters of the whole chain from a config (checked, errors naming the key)."""
    p = _core.ChainParams()
    p.frontend = frontend_params(config.frontend)
    (p.tracking, p.triangulation, p.fusion, p.labels,
     p.source_map) = map_params(config.tracking, config.triangulation, config.source_map)
    return p


@dataclass
class Pipeline:
    """Runs the chain on one array's audio; see the module docstring. The chain itself
    (front-end, PCMs, sound map) is one C++ object, soundmap._core.AuditionChain, pushed once
    per hop; this class keeps the pose provider, channel health and the run record."""

    geometry: ArrayGeometry
    models: object  # soundmap.pcms.PcmsModelSet
    poses: PoseProvider
    config: Config = field(default_factory=Config)
    # The run's occupancy map (soundmap.robot.OccupancyMap), if it has one: its walls are the
    # source map's reflectors (a map source that is a wall image of another is a reflection,
    # map.json ``reflections``). None: no reflection test.
    occupancy: object | None = None

    def __post_init__(self) -> None:
        fe = self.config.frontend
        if not isinstance(getattr(self.models, "_impl", None), _core.PcmsModelSet):
            raise InputError(f"the audition chain identifies with PCMs models (C++); got "
                             f"{type(self.models).__name__}")
        try:
            self.chain = _core.AuditionChain(self.geometry.to_core(), chain_params(self.config),
                                             self.models._impl)
            self.walls = walls_of(self.occupancy)
            if len(self.walls):
                self.chain.set_walls(self.walls)
        except ValueError as e:
            raise InputError(f"chain config: {e}") from e
        # Channel health (soundmap.health): bad mics are left out of the chain's front-end.
        self.health = None
        if self.config.health.enabled:
            self.health = ChannelHealth(self.geometry, fe.sample_rate, fe.hop_length,
                                        self.config.health)
        self.on_health: Callable[[object], None] | None = None  # called with each event
        # Called with every frame's output (e.g. soundmap.view.LiveRecording: run --view).
        self.on_frame: Callable[[FrameOutput], None] | None = None
        self._n = fe.frame_length
        self._hop = fe.hop_length
        self.record = RunRecord()
        self._history: list = []  # the chain's ended streams, converted (soundmap.mapping)
        # Observations per stream and pose health: the pose quality of each map source's evidence.
        self._stream_pose_health: dict[int, dict[str, int]] = {}

    def push(self, hop: np.ndarray) -> FrameOutput | None:
        """Online: give one hop (M x hop_length) of audio; returns the frame it completes."""
        hop = np.asarray(hop, np.float32)
        if hop.shape != (self.geometry.size, self._hop):
            raise InputError(f"push expects {self.geometry.size} x {self._hop} samples, got "
                             f"{hop.shape[0]} x {hop.shape[1] if hop.ndim > 1 else 1}")
        t = self.chain.next_time
        if math.isnan(t):
            return self._push(hop)
        # The frame's pose first: a pose provider is causal, it may advance the filter to t.
        pose = self.poses.pose_at(t)
        pose_health = self.poses.health_at(t)
        # A pose that is lost or ambiguous would put the bearings anywhere: the chain keeps
        # them in observations.csv (stream -1, marked) but out of streams and triangulation.
        fr = self._push(hop, *pose, pose_health not in UNTRUSTED)
        detections = fr.detections  # converted once (each read of the field converts it)
        if self.health is not None:
            self._check_health(t, detections)
        dist = np.array(fr.distances, np.float32)
        rows = [ObservationRow(t, d.azimuth_deg, d.power, d.fit_residual, intern(lab),
                               i.distance, sid, dk, pose_health)
                for d, lab, i, sid, dk in zip(detections, fr.labels, fr.identifications,
                                              fr.stream_ids, dist, strict=True)]
        count_pose_health(self._stream_pose_health, rows)
        # A position's bearing is math.nan itself (rows compare equal, as remap's do).
        est = [EstimateRow(t, e.stream_id, intern(e.label), "position", e.x, e.y, math.nan,
                           e.source_id) if e.position else
               EstimateRow(t, e.stream_id, intern(e.label), "direction", e.x, e.y, e.bearing,
                           e.source_id) for e in fr.estimates]
        self.record.add(t, pose, rows, est, pose_health)
        frame, ids = self.chain.frames, [r.stream_id for r in rows]

        def snapshot() -> MapSnapshot:
            if self.chain.frames != frame:
                raise InputError(f"the map snapshot of t = {t:.4f} s is gone: the chain has "
                                 "moved on (Pipeline.snapshot() is the map now)")
            return dataclasses.replace(self.snapshot(), assignments=ids)

        out = FrameOutput(t, pose, rows, est, np.array(fr.spectrum.power), pose_health, snapshot)
        if self.on_frame is not None:
            self.on_frame(out)
        return out

    def _push(self, hop: np.ndarray, *pose_trusted):
        try:
            return self.chain.push(hop, *pose_trusted)
        except ValueError as e:  # NaN / Inf in the hop (the chain checks it)
            raise InputError(str(e)) from e

    def _check_health(self, t: float, detections: list) -> None:
        """Feed the channel-health monitor the frame and its detections; when the set of bad
        mics changes, the chain's front-end is rebuilt for the others (DSBF steering, MLF's
        main-lobe model) from the next frame on."""
        strongest = max(detections, key=lambda d: d.power).azimuth_deg if detections else None
        events = self.health.update(self.chain.frame, t, strongest)
        if not events:
            return
        self.record.health.extend(e.json() for e in events)
        for e in events:
            if self.on_health is not None:
                self.on_health(e)
        out = sorted(set(self.health.excluded))
        keep = [i for i in range(self.geometry.size) if i not in out]
        if keep == list(self.chain.mics):
            return  # a clipping warning, or a change that leaves the same mics in use
        if len(keep) < 3:
            raise InputError(f"t = {t:.1f} s: only {len(keep)} healthy mics left (channels "
                             f"{out} are bad): check the array's wiring")
        self.chain.exclude(out)

    @property
    def mics_in_use(self) -> list[int]:
        """The mics the chain's front-end uses now (channel health may leave some out)."""
        return list(self.chain.mics)

    def snapshot(self):  # -> soundmap.mapping.MapSnapshot
        """The map now: live streams (by id) and ended ones (in the order they ended)."""
        m = self.chain.map
        convert_history(m, self._history)
        return MapSnapshot(m.time, convert_sources(m), HistoryPrefix(self._history))

    def map_sources(self) -> list:  # -> list[soundmap.mapping.MapSource]
        """The source map now: every sound heard so far (with enough bearings), by id."""
        return convert_map_sources(self.chain.map)

    def frame_count(self, n_samples: int) -> int:
        """Full frames in a recording of n_samples (frame i covers [hop i, hop i + n))."""
        return max((n_samples - self._n) // self._hop + 1, 0)

    def run(self, samples: np.ndarray,
            on_frame: Callable[[int, int], None] | None = None) -> RunRecord:
        """Offline: push a whole (M, N) recording hop by hop; returns the run record."""
        samples = np.asarray(samples, np.float32)
        return self.run_blocks([samples], self.frame_count(samples.shape[1]), on_frame)

    def run_blocks(self, blocks: Iterable[np.ndarray], total: int = 0,
                   on_frame: Callable[[int, int], None] | None = None) -> RunRecord:
        """Offline, in bounded memory: push consecutive (M, n) blocks of any length hop by hop
        (a trailing part hop is dropped, as run does); total is for on_frame's progress."""
        carry = np.zeros((self.geometry.size, 0), np.float32)
        done = 0
        for block in blocks:
            data = np.concatenate([carry, np.asarray(block, np.float32)], axis=1) \
                if carry.shape[1] else np.asarray(block, np.float32)
            n_hops = data.shape[1] // self._hop
            for k in range(n_hops):
                if self.push(data[:, k * self._hop:(k + 1) * self._hop]) is not None:
                    done += 1
                    if on_frame:
                        on_frame(done, total)
            carry = data[:, n_hops * self._hop:]
        self.finish()
        return self.record

    def finish(self) -> dict:
        """The final map (the source map, ended and live streams) as written to map.json."""
        snap = self.snapshot() if self.chain.frames else None
        self.record.final_map = final_map_json(snap, self.map_sources(), self._stream_pose_health,
                                               map_reflections_json(self.chain.map))
        return self.record.final_map


def _estimate_rows(t: float, snap) -> list[EstimateRow]:
    """estimates.csv rows of one time step's map."""
    rows = []
    for s in snap.sources:
        # The label of the sound this stream belongs to, from all the map's evidence up to t.
        label = s.map_label if s.source_id >= 0 else s.label
        if s.kind == "position":
            x, y, _ = _map_position(s)
            rows.append(EstimateRow(t, s.id, label, "position", x, y, math.nan, s.source_id))
        else:
            ox, oy = s.origin  # robot position of the stream's newest observation
            rows.append(EstimateRow(t, s.id, label, "direction", ox, oy, s.bearing,
                                    s.source_id))
    return rows


def remap(rec: RunRecord, config: Config | None = None,
          models: list[str] | None = None, walls: np.ndarray | None = None) -> RunRecord:
    """Streams, triangulation and the map again from a run's recorded detections and labels
    (observations, frame times and poses), under another mapping config: tracking and map
    parameters can be tried without the front-end and PCMs. With the run's own config the
    result equals the run (tested). ``models``: the PCMs model names, for the per-model
    distances the run's observations carry in memory (label evidence of the source map).
    ``walls``: the run's reflectors (Pipeline.walls), for the same reflection test."""
    cfg = config or Config()
    models = list(models or [])
    mapper = SoundMapper(cfg.tracking, cfg.triangulation, cfg.source_map, models, walls)
    out = RunRecord()
    by_t: dict[float, list[ObservationRow]] = {}
    for o in rec.observations:
        by_t.setdefault(o.t, []).append(o)
    snap = None
    health = rec.frame_health or ["tracking"] * len(rec.frame_times)
    counts: dict[int, dict[str, int]] = {}
    for t, pose, ph in zip(rec.frame_times, rec.frame_poses, health, strict=True):
        obs = by_t.get(t, [])
        trusted = ph not in UNTRUSTED
        snap = mapper.update(t, pose, [
            Observation(o.azimuth_deg, o.label, o.power,
                        o.distances if models and o.distances is not None else None)
            for o in obs] if trusted else [])
        out.frame_times.append(t)
        out.frame_poses.append(pose)
        out.frame_health.append(ph)
        sids = snap.assignments if trusted else [-1] * len(obs)
        rows = [dataclasses.replace(o, stream_id=int(sid))
                for o, sid in zip(obs, sids, strict=True)]
        out.observations.extend(rows)
        count_pose_health(counts, rows)
        out.estimates.extend(_estimate_rows(t, snap))
    out.final_map = final_map_json(snap, mapper.map_sources(), counts, mapper.map_reflections())
    return out


def _map_position(s) -> tuple[float, float, np.ndarray | None]:
    """The map's position of a source: the fusion of its stream's consistent window estimates
    (soundmap.mapping, consensus_chi2) when there is one, else the current window's."""
    if getattr(s, "fused_x", None) is not None:
        return s.fused_x, s.fused_y, s.fused_covariance
    return s.x, s.y, s.covariance


def _source_json(s) -> dict:
    """A stream's entry (history / streams of map.json)."""
    d = {"id": int(s.id), "label": s.label, "kind": s.kind,
         "votes": {k: int(v) for k, v in dict(s.votes).items()},
         "first_seen": float(s.first_seen), "last_seen": float(s.last_seen),
         "source_id": int(getattr(s, "source_id", -1))}
    if s.kind == "position":
        x, y, cov = _map_position(s)
        d.update(x=float(x), y=float(y),
                 covariance=np.asarray(cov, float).tolist() if cov is not None else None)
    else:
        d.update(bearing=float(s.bearing), reason=getattr(s, "reason", ""))
    return d


def map_source_json(s) -> dict:
    """One source-map entry of map.json ``sources`` (soundmap.mapping.MapSource)."""
    d = {"id": s.id, "label": s.label, "kind": s.kind}
    if s.kind == "position":
        d.update(x=float(s.x), y=float(s.y),
                 covariance=np.asarray(s.covariance, float).tolist())
    else:
        d.update(bearing=float(s.bearing), **{"from": [float(s.origin[0]), float(s.origin[1])]})
    d.update(probabilities={k: round(float(v), 6) for k, v in s.probabilities.items()},
             first_seen=float(s.first_seen), last_seen=float(s.last_seen),
             observations=int(s.observations), residual=round(float(s.residual), 4),
             streams=list(s.streams),
             spans=[[float(a), float(b)] for a, b in s.spans])
    return d


def snapshot_to_json(snap) -> dict:
    """The streams of one time step: live (``sources``) and ended (``history``)."""
    return {"sources": [_source_json(s) for s in snap.sources],
            "history": [_source_json(s) for s in getattr(snap, "history", [])]}


def count_pose_health(counts: dict[int, dict[str, int]], rows: list[ObservationRow]) -> None:
    """Add a frame's observations to counts {stream id: {pose health: observations}} (those that
    joined a stream): the pose quality of each map source's evidence (final_map_json)."""
    for o in rows:
        if o.stream_id >= 0:
            c = counts.setdefault(o.stream_id, {})
            c[o.pose_health] = c.get(o.pose_health, 0) + 1


def final_map_json(snap, map_sources,
                   stream_pose_health: dict[int, dict[str, int]] | None = None,
                   reflections: list[dict] | None = None) -> dict:
    """map.json: the source map (``sources``), the ended streams (``history``), the streams
    live at the end (``streams``) and the map sources found to be wall reflections of another
    (``reflections``, soundmap.mapping.map_reflections_json; not in ``sources``). With
    ``stream_pose_health`` (observations per stream and localization health) each source gets
    ``pose_health``: its evidence's pose quality."""
    streams = snapshot_to_json(snap) if snap is not None else {"sources": [], "history": []}
    sources = [map_source_json(s) for s in map_sources]
    if stream_pose_health is not None:
        for d in sources:
            counts: dict[str, int] = {}
            for sid in d["streams"]:
                for k, v in stream_pose_health.get(int(sid), {}).items():
                    counts[k] = counts.get(k, 0) + v
            d["pose_health"] = {k: counts[k] for k in HEALTH_STATES if k in counts}
    return {"sources": sources, "history": streams["history"], "streams": streams["sources"],
            "reflections": list(reflections or [])}
