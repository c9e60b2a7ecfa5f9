"""Sound streams and RANSAC triangulation: the labelled sound map (paper IV-C, Table I).

Thin Python face of the C++ core (``soundmap._core.SoundMap``). Each time step the robot's pose
and the frame's observations (direction in the robot frame + PCMs label) go in; out comes the map:
one entry per live sound stream with its majority label, its label votes and either a 2-D
position with a 2x2 covariance (the reliability the paper lists as future work) or, when the
global bearings have not changed enough, the mean global direction and a reason.

Example::

    mapper = SoundMapper()
    snap = mapper.update(t, (x, y, theta), [Observation(azimuth_deg=30.0, label="female")])
    for s in snap.sources:
        print(s.id, s.label, s.kind, s.x, s.y, s.covariance, s.bearing, s.reason)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from sys import intern  # thousands of history entries share a few labels

import numpy as np

from soundmap import _core
from soundmap.config import (
    SourceMapConfig,
    TrackingConfig,
    TriangulationConfig,
    core_params,
    core_structs,
)
from soundmap.errors import InputError

CHI2_2_95 = 5.991464547107979  # 95 % quantile of chi-square with 2 degrees of freedom


@dataclass
class Observation:
    """s_m(t) of eq. (1): a localized direction (deg, robot frame, counter-clockwise from
    forward) and its PCMs label ("unknown" when not identified)."""

    azimuth_deg: float
    label: str = "unknown"
    power: float = 1.0
    distances: np.ndarray | None = None  # PCMs distance (nats) to every model, if known


@dataclass(slots=True)  # a long run keeps thousands in its history: no per-instance dict
class MappedSource:
    """One sound on the map.

    kind "position": x, y (m, map frame) and covariance (2, 2) in m^2 are set.
    kind "direction": x, y, covariance are None; ``reason`` says why no position was computed
    ("bearings_parallel", "too_few_bearings", "too_few_cross_points", "unreliable_position",
    "out_of_range"). ``bearing`` (rad, map frame) is the window's robust mean global direction,
    seen from ``origin`` (the robot position of the stream's newest observation); it is set for
    both kinds.
    """

    id: int
    label: str
    votes: dict[str, int]
    kind: str
    x: float | None
    y: float | None
    covariance: np.ndarray | None
    bearing: float | None
    first_seen: float
    last_seen: float
    reason: str
    observations: int = 0
    origin: tuple[float, float] = (0.0, 0.0)
    bearing_noise_deg: float | None = None  # estimated from the inlier residuals
    cross_points: int = 0  # valid pair cross points (K <= N(N-1)/2)
    inlier_cross_points: int = 0  # the i of Table I-6
    fused_x: float | None = None  # fusion of the stream's estimates over disjoint windows
    fused_y: float | None = None
    fused_covariance: np.ndarray | None = None
    source_id: int = -1  # the source-map entry of this stream (-1: none yet)
    map_label: str = "unknown"  # that entry's label (all its evidence), else `label`

    def ellipse(self, probability: float = 0.95) -> tuple[float, float, float] | None:
        """(semi-major m, semi-minor m, angle rad) of the confidence ellipse holding the true
        position with `probability`; None without a position. Note: in 2-D the '2-sigma'
        ellipse holds 86.5 %; the 95 % ellipse is the 2.45-sigma one."""
        if self.covariance is None:
            return None
        k2 = -2.0 * math.log(1.0 - probability)  # chi-square(2) quantile
        w, v = np.linalg.eigh(self.covariance)
        return (
            math.sqrt(k2 * max(w[1], 0.0)),
            math.sqrt(k2 * max(w[0], 0.0)),
            math.atan2(v[1, 1], v[0, 1]),
        )

    def mahalanobis2(self, x: float, y: float) -> float | None:
        """Squared Mahalanobis distance of (x, y) from the estimate under its covariance."""
        if self.covariance is None or self.x is None or self.y is None:
            return None
        d = np.array([x - self.x, y - self.y])
        return float(d @ np.linalg.solve(self.covariance, d))


@dataclass
class MapSource:
    """One entry of the source map: one physical sound, fused over the whole run.

    kind "position": x, y (m, map frame) and covariance (2, 2) m^2. kind "direction": bearing
    (rad, map frame) seen from ``origin`` (the vantage point), no position yet. ``probabilities``
    is the label posterior over the models and "unknown" (the open-set hypothesis); ``label``
    its decision. ``streams`` are the stream ids that support it, ``spans`` the time spans.
    """

    id: int
    label: str
    kind: str
    x: float | None
    y: float | None
    covariance: np.ndarray | None
    bearing: float | None
    origin: tuple[float, float]
    probabilities: dict[str, float]
    first_seen: float
    last_seen: float
    observations: int
    streams: list[int]
    spans: list[tuple[float, float]]
    residual: float = 0.0  # median |bearing residual| / bearing sigma (0.67 = nominal noise)


def _convert_map_source(e) -> MapSource:
    pos = bool(e.positioned)
    p = e.position.tolist()
    o = e.origin.tolist()
    return MapSource(
        id=int(e.id), label=e.label, kind="position" if pos else "direction",
        x=p[0] if pos else None, y=p[1] if pos else None,
        covariance=np.array(e.covariance) if pos else None,
        bearing=None if pos else float(e.bearing), origin=(o[0], o[1]),
        probabilities={k: float(v) for k, v in e.probabilities},
        first_seen=float(e.first_seen), last_seen=float(e.last_seen),
        observations=int(e.observations), streams=[int(v) for v in e.streams],
        spans=[(float(a), float(b)) for a, b in e.spans], residual=float(e.residual))


class HistoryPrefix(Sequence):
    """The first n entries of a growing history list, without copying it: a snapshot of the
    map at t shows the streams ended by t, and costs O(1) per frame however long the run."""

    def __init__(self, items: list, n: int | None = None):
        self._items = items
        self._n = len(items) if n is None else n

    def __len__(self) -> int:
        return self._n

    def __getitem__(self, k):
        if isinstance(k, slice):
            return self._items[:self._n][k]
        if not -self._n <= k < self._n:
            raise IndexError(k)
        return self._items[k % self._n]

    def __iter__(self):
        return iter(self._items[:self._n])

    def __eq__(self, other) -> bool:
        return list(self) == list(other)

    def __repr__(self) -> str:
        return f"HistoryPrefix({self._n} ended streams)"


@dataclass
class MapSnapshot:
    """The map at time t: live sources (by id), ended sources (history, in the order they
    ended) and, for each input observation, the id of the stream it joined (-1: dropped as a
    second detection inside a tracked sound's gate)."""

    t: float
    sources: list[MappedSource]
    history: Sequence[MappedSource] = field(default_factory=list)
    assignments: list[int] = field(default_factory=list)


def tracking_params(cfg: TrackingConfig) -> _core.TrackingParams:  # type: ignore[valid-type]
    return core_params(cfg)


def triangulation_params(
    cfg: TriangulationConfig,  # type: ignore[valid-type]
) -> _core.TriangulationParams:
    return core_params(cfg, "TriangulationParams")


def _convert(s: _core.MappedSource) -> MappedSource:
    # Every Eigen property read is a conversion to a new numpy array: read each one once
    # (this runs for every live source every frame).
    e = s.estimate
    kind = e.kind
    pos = kind == "position"
    p = e.position.tolist() if pos else None
    o = s.origin.tolist()
    f = s.fused_position.tolist() if s.has_fused else None
    return MappedSource(
        id=s.id,
        label=intern(s.label),
        votes=dict(s.votes),
        kind="position" if pos else "direction",
        x=p[0] if p else None,
        y=p[1] if p else None,
        covariance=np.array(e.covariance) if pos else None,
        bearing=e.bearing if kind != "none" else None,
        first_seen=s.first_seen,
        last_seen=s.last_seen,
        reason=intern(e.reason),
        observations=s.observations,
        origin=(o[0], o[1]),
        bearing_noise_deg=math.degrees(e.bearing_noise) if pos else None,
        cross_points=e.cross_points,
        inlier_cross_points=e.inlier_cross_points,
        fused_x=f[0] if f else None,
        fused_y=f[1] if f else None,
        fused_covariance=np.array(s.fused_covariance) if f else None,
        source_id=s.source_id,
        map_label=intern(s.map_label),
    )


def map_params(
    tracking: TrackingConfig,  # type: ignore[valid-type]
    triangulation: TriangulationConfig,  # type: ignore[valid-type]
    source_map: SourceMapConfig,  # type: ignore[valid-type]
) -> tuple:
    """The C++ structs of the sound map (TrackingParams, TriangulationParams, FusionParams,
    LabelVoteParams, SourceMapParams) from its config sections, checked."""
    tri = triangulation
    if int(tri.label_min_votes) != tri.label_min_votes or tri.label_min_votes < 1:
        raise InputError("triangulation.label_min_votes must be a whole number >= 1 "
                         f"(got {tri.label_min_votes})")
    if not tri.label_vote_ratio >= 1.0:
        raise InputError(f"triangulation.label_vote_ratio must be >= 1 (got "
                         f"{tri.label_vote_ratio}); 1 lets the plain majority win")
    t = core_structs(tri)
    return (core_params(tracking), t["TriangulationParams"], t["FusionParams"],
            t["LabelVoteParams"], core_params(source_map))


def convert_sources(core_map) -> list[MappedSource]:
    """The live streams of a _core.SoundMap (or an AuditionChain's map), by id."""
    return [_convert(s) for s in core_map.sources]


def convert_history(core_map, history: list[MappedSource]) -> None:
    """Append the streams that ended since ``history`` was last brought up to date (the core's
    history only grows): each ended stream is converted once."""
    history.extend(_convert(s) for s in core_map.history_since(len(history)))


def convert_map_sources(core_map) -> list[MapSource]:
    """The source map of a _core.SoundMap: every sound heard so far, by id."""
    return [_convert_map_source(e) for e in core_map.map_sources]


# A reflector (wall face) must be at least this long (m) to be tested for images.
WALL_MIN_LENGTH = 2.0


def walls_of(occupancy, min_length: float = WALL_MIN_LENGTH) -> np.ndarray:
    """The reflectors of an occupancy map (soundmap.robot.OccupancyMap.walls), (n, 6);
    none (0, 6) without a map: then there is no reflection test."""
    if occupancy is None:
        return np.zeros((0, 6))
    return np.asarray(occupancy.walls(min_length), float).reshape(-1, 6)


def map_reflections_json(core_map) -> list[dict]:
    """The map sources the source map explains as wall reflections of a real one (map.json
    ``reflections``): {id, of (the real source's id), wall {a, b, normal}, image [x, y] (the
    real source mirrored in that wall), residual (median normalized bearing residual against
    the image), observations, first_seen, last_seen, streams}."""
    walls = np.asarray(core_map.walls, float).reshape(-1, 6)
    out = []
    for r in core_map.map_reflections:
        w = walls[r.wall]
        out.append({"id": int(r.id), "of": int(r.of),
                    "wall": {"a": [float(w[0]), float(w[1])], "b": [float(w[2]), float(w[3])],
                             "normal": [float(w[4]), float(w[5])]},
                    "image": [float(r.image[0]), float(r.image[1])],
                    "residual": round(float(r.residual), 4),
                    "observations": int(r.observations), "first_seen": float(r.first_seen),
                    "last_seen": float(r.last_seen), "streams": [int(x) for x in r.streams]})
    return out


class SoundMapper:
    """Streams (eq. 2-3) + RANSAC triangulation (Table I) + reliability, every time step, and
    the source map above them (one entry per physical sound; ``map_sources()``).

    ``models``: the PCMs model names in the order of each Observation's ``distances``."""

    def __init__(
        self,
        tracking: TrackingConfig | None = None,
        triangulation: TriangulationConfig | None = None,
        source_map: SourceMapConfig | None = None,  # type: ignore[valid-type]
        models: Sequence[str] = (),
        walls: np.ndarray | None = None,
    ) -> None:
        """``walls``: the room's reflectors, (n, 6) rows ax, ay, bx, by, nx, ny (``walls_of``
        an occupancy map); a source explained as a wall image of another is a reflection."""
        self.tracking = tracking or TrackingConfig()
        self.triangulation = triangulation or TriangulationConfig()
        self.source_map = source_map or SourceMapConfig()
        self.models = list(models)
        try:
            self._map = _core.SoundMap(*map_params(self.tracking, self.triangulation,
                                                   self.source_map), self.models)
            if walls is not None and len(walls):
                self._map.set_walls(np.asarray(walls, float).reshape(-1, 6))
        except ValueError as e:
            raise InputError(f"mapping config: {e}") from e
        self._history: list[MappedSource] = []
        self._t: float | None = None

    def update(
        self, t: float, pose: Sequence[float], observations: Sequence[Observation]
    ) -> MapSnapshot:
        """One time step. t in s (non-decreasing), pose = (x, y, theta) of the array centre in
        the map frame (m, m, rad), observations of this frame (any order)."""
        if not math.isfinite(t):
            raise InputError(f"mapping: time {t} is not finite")
        if self._t is not None and t < self._t:
            raise InputError(
                f"mapping: time went backwards ({t} s after {self._t} s); feed frames in order"
            )
        if len(pose) != 3 or not all(math.isfinite(float(v)) for v in pose):
            raise InputError(
                f"mapping: pose must be three finite numbers (x, y, theta), got {pose}"
            )
        az = np.radians(np.array([o.azimuth_deg for o in observations], dtype=float))
        if not np.all(np.isfinite(az)):
            raise InputError("mapping: an observation has a non-finite azimuth")
        power = np.array([o.power for o in observations], dtype=float)
        labels = [o.label for o in observations]
        dist = None
        if self.models and observations and all(o.distances is not None for o in observations):
            dist = np.asarray([o.distances for o in observations], dtype=np.float32)
            if dist.shape != (len(observations), len(self.models)):
                raise InputError(f"mapping: distances must be ({len(observations)}, "
                                 f"{len(self.models)}), one per model; got {dist.shape}")
        self._t = t
        ids = self._map.update(t, float(pose[0]), float(pose[1]), float(pose[2]), az, labels,
                               power, dist)
        convert_history(self._map, self._history)
        return MapSnapshot(
            t=t,
            sources=convert_sources(self._map),
            history=HistoryPrefix(self._history),
            assignments=list(ids),
        )

    def run(
        self, t: np.ndarray, poses: np.ndarray, frame: np.ndarray, azimuth_deg: np.ndarray,
        labels: Sequence[str], power: np.ndarray | None = None,
    ) -> np.ndarray:
        """Offline: every frame in one core call. t (F,) s increasing, poses (F, 3); per
        observation its frame index (sorted), azimuth (deg, robot frame), label, power.
        Returns each observation's stream id (-1 = dropped). The map state afterwards is that of
        the last frame (``snapshot()``)."""
        t = np.asarray(t, dtype=float)
        poses = np.asarray(poses, dtype=float)
        frame = np.asarray(frame, dtype=np.int32)
        az = np.radians(np.asarray(azimuth_deg, dtype=float))
        power = np.ones(len(az)) if power is None else np.asarray(power, dtype=float)
        if poses.shape != (len(t), 3):
            raise InputError(f"mapping: poses must be ({len(t)}, 3), got {poses.shape}")
        if len(t) > 1 and np.any(np.diff(t) < 0):
            raise InputError("mapping: frame times must not decrease")
        if self._t is not None and len(t) and t[0] < self._t:
            raise InputError("mapping: frame times go back before the previous update")
        if not (len(frame) == len(az) == len(labels) == len(power)):
            raise InputError("mapping: frame, azimuth, labels and power need one length")
        if len(frame) and (np.any(np.diff(frame) < 0) or frame[0] < 0 or frame[-1] >= len(t)):
            raise InputError("mapping: observation frame indices must be sorted and in range")
        if not (np.all(np.isfinite(az)) and np.all(np.isfinite(poses)) and np.all(np.isfinite(t))):
            raise InputError("mapping: non-finite time, pose or azimuth")
        ids = self._map.run(t, poses, frame, az, list(labels), power)
        if len(t):
            self._t = float(t[-1])
        convert_history(self._map, self._history)
        return np.asarray(ids)

    def snapshot(self) -> MapSnapshot:
        """The current map (after the last update or run)."""
        return MapSnapshot(t=self._t if self._t is not None else 0.0,
                           sources=convert_sources(self._map), history=list(self._history))

    def map_sources(self) -> list[MapSource]:
        """The source map now: every sound heard so far (with enough bearings), by id."""
        return convert_map_sources(self._map)

    def map_reflections(self) -> list[dict]:
        """The map's wall reflections now (map.json ``reflections``)."""
        return map_reflections_json(self._map)

    @property
    def merges(self) -> list[tuple[int, int]]:
        """(from, into) of every stream merge so far (two streams found to be one sound)."""
        return [tuple(m) for m in self._map.merges]

    def resolve(self, stream_id: int) -> int:
        """The id a stream continues under after any merges."""
        into = dict(self._map.merges)
        while stream_id in into:
            stream_id = into[stream_id]
        return stream_id

    @property
    def history(self) -> list[MappedSource]:
        """Ended sources so far."""
        return list(self._history)


def triangulate(
    x: np.ndarray, y: np.ndarray, bearing: np.ndarray,
    config: TriangulationConfig | None = None, salt: int = 0,
) -> _core.SourceEstimate:
    """Table I for one stream's window: robot positions x, y (m) and global bearings (rad),
    oldest first. Returns the core SourceEstimate (kind, reason, position, covariance, ...)."""
    x, y, bearing = (np.asarray(a, dtype=float) for a in (x, y, bearing))
    if not (x.shape == y.shape == bearing.shape) or x.ndim != 1:
        raise InputError("triangulate: x, y and bearing must be 1-D arrays of the same length")
    tri = _core.RansacTriangulator(triangulation_params(config or TriangulationConfig()))
    return tri.estimate(x, y, bearing, salt)
