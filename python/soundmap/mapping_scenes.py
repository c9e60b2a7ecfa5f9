"""Synthetic bearing observations for the mapping stage (independent of audio).

A robot drives a smooth path at ~0.4 m/s; every 32-ms frame each static source is detected with
probability 1 - miss_rate, at its true robot-frame azimuth plus Gaussian bearing noise, with its
true label with probability label_correct (else another source's label or "unknown"); a fraction
of detections can be replaced by gross outliers. Used by tests/python/test_mapping.py and
tools/mapping_accuracy.py. Also the scorer of stream swaps/splits.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from soundmap.mapping import Observation, SoundMapper

FRAME_PERIOD = 0.032  # s, one 512-sample hop at 16 kHz


@dataclass
class Source:
    x: float
    y: float
    label: str


@dataclass
class Path:
    """x = x0 + speed * t, y = y0 + wobble * sin(2 pi t / period); heading = path tangent (the
    robot also rotates while it drives)."""

    x0: float
    y0: float
    x1: float
    speed: float = 0.4
    wobble: float = 0.3
    period: float = 8.0

    def duration(self) -> float:
        return abs(self.x1 - self.x0) / self.speed

    def pose(self, t: np.ndarray) -> np.ndarray:
        sgn = np.sign(self.x1 - self.x0)
        w = 2 * np.pi / self.period
        x = self.x0 + sgn * self.speed * t
        y = self.y0 + self.wobble * np.sin(w * t)
        th = np.arctan2(self.wobble * w * np.cos(w * t), sgn * self.speed)
        return np.stack([x, y, th], axis=-1)


# The paper's VI-C geometries, with paths that make the two directions cross.
EXP4 = ([Source(-5.0, 0.0, "female"), Source(-5.0, -1.5, "male")], Path(-8.5, 2.5, -1.5))
EXP5 = ([Source(-3.0, 0.0, "female"), Source(-1.5, -3.5, "male")], Path(-7.5, 3.0, -1.0))


@dataclass
class Frame:
    t: float
    pose: np.ndarray
    observations: list[Observation]
    truth: list[int]  # source index of each observation (-1 = gross outlier)
    true_azimuth: np.ndarray  # rad, robot frame, one per source


@dataclass
class Scene:
    """Observations as flat arrays (one row per observation, sorted by frame)."""

    sources: list[Source]
    t: np.ndarray  # (F,) s
    poses: np.ndarray  # (F, 3) x, y, theta
    true_azimuth: np.ndarray  # (F, S) rad, robot frame
    frame: np.ndarray  # (K,) frame index of each observation
    azimuth_deg: np.ndarray  # (K,) observed, robot frame, 0..360
    labels: list[str]  # (K,)
    truth: np.ndarray  # (K,) source index, -1 = gross outlier

    @property
    def frames(self) -> list[Frame]:
        out = []
        starts = np.searchsorted(self.frame, np.arange(len(self.t) + 1))
        for f in range(len(self.t)):
            sl = range(starts[f], starts[f + 1])
            out.append(Frame(
                float(self.t[f]), self.poses[f],
                [Observation(float(self.azimuth_deg[k]), self.labels[k]) for k in sl],
                [int(self.truth[k]) for k in sl], self.true_azimuth[f],
            ))
        return out


def make_scene(
    sources: list[Source], path: Path, seed: int, noise_deg: float = 3.0,
    miss_rate: float = 0.1, label_correct: float = 0.8, outlier_rate: float = 0.0,
    resolution_deg: float = 0.0,
) -> Scene:
    """resolution_deg > 0 mimics a front end that cannot separate two sounds closer than that:
    of two sources within it, only the louder (the one listed first) is detected."""
    rng = np.random.default_rng(seed)
    n = int(path.duration() / FRAME_PERIOD)
    t = (np.arange(n) + 1) * FRAME_PERIOD
    poses = path.pose(t)
    sx = np.array([s.x for s in sources])
    sy = np.array([s.y for s in sources])
    true_az = np.arctan2(sy[None, :] - poses[:, 1:2], sx[None, :] - poses[:, 0:1]) - poses[:, 2:3]
    n_src = len(sources)
    detected = rng.random((n, n_src)) >= miss_rate
    if resolution_deg > 0:
        for i in range(n_src):
            for j in range(i + 1, n_src):
                close = np.abs(np.angle(np.exp(1j * (true_az[:, i] - true_az[:, j])))) < (
                    np.radians(resolution_deg))
                detected[:, j] &= ~close
    az = true_az + np.radians(noise_deg) * rng.standard_normal((n, n_src))
    outlier = rng.random((n, n_src)) < outlier_rate
    az = np.where(outlier, rng.uniform(-np.pi, np.pi, (n, n_src)), az)
    truth = np.where(outlier, -1, np.arange(n_src)[None, :])
    u = rng.random((n, n_src))
    other = (np.arange(n_src)[None, :] + 1 + rng.integers(0, max(n_src - 1, 1), (n, n_src))) % n_src
    names = np.array([s.label for s in sources] + ["unknown"], dtype=object)
    lab_idx = np.where(u < label_correct, np.arange(n_src)[None, :],
                       np.where((u < label_correct + (1 - label_correct) / 2) & (n_src > 1),
                                other, n_src))
    # The front end's order carries no identity: shuffle the sources within each frame.
    order = np.argsort(rng.random((n, n_src)), axis=1)
    rows = np.repeat(np.arange(n), n_src)
    cols = order.ravel()
    keep = detected[rows, cols]
    rows, cols = rows[keep], cols[keep]
    return Scene(
        sources=sources, t=t, poses=poses, true_azimuth=true_az, frame=rows,
        azimuth_deg=np.degrees(az[rows, cols]) % 360.0,
        labels=list(names[lab_idx[rows, cols]]), truth=truth[rows, cols],
    )


@dataclass
class TrackScore:
    swaps: int = 0  # streams that followed another source for >= run observations in a row
    splits: int = 0  # sources that were followed by another stream for >= run in a row
    wrong: int = 0  # unambiguous observations outside their source's main stream
    unambiguous: int = 0
    dropped: int = 0  # unambiguous observations the tracker dropped (id -1)
    main_stream: dict[int, int] = field(default_factory=dict)  # source -> its main stream id
    sources: int = 0  # sources in the scene

    # At most this share of the unambiguous observations may be dropped (measured <= 0.0019
    # over exp5 seeds 0-99 with the shipped tracker).
    MAX_DROPPED = 0.02

    @property
    def clean(self) -> bool:
        """No swap, no split, and neither of the two failures those cannot see: a tracker
        that drops (nearly) everything, or one that puts several sources in one stream (each
        source's sequence is then all one id): every source needs its own main stream."""
        own = len(self.main_stream) == self.sources and \
            len(set(self.main_stream.values())) == self.sources
        return (self.swaps == 0 and self.splits == 0 and own
                and self.dropped <= self.MAX_DROPPED * max(self.unambiguous, 1))


def run_scene(scene: Scene, mapper: SoundMapper | None = None) -> np.ndarray:
    """Feed every frame (one core call); returns each observation's stream id, resolved through
    the merges made up to the end (a merged stream continues under its new id), -1 = dropped."""
    mapper = mapper or SoundMapper()
    ids = mapper.run(scene.t, scene.poses, scene.frame, scene.azimuth_deg, scene.labels)
    return np.array([mapper.resolve(int(i)) if i >= 0 else -1 for i in ids])


def _longest_foreign_run(seq: list[int], own: int) -> int:
    best = cur = 0
    for v in seq:
        cur = cur + 1 if v != own else 0
        best = max(best, cur)
    return best


def score_tracking(scene: Scene, ids: np.ndarray, ambiguous_deg: float = 10.0,
                   run: int = 5) -> TrackScore:
    """Swaps and splits, on the observations made while every pair of sources is more than
    ambiguous_deg apart (closer than that, 3-deg-noise observations cannot be told apart by
    direction, and which stream takes which is immaterial to the map).

    A swap: a stream's sequence of observations holds `run` or more in a row from a source other
    than its main one (the stream changed identity); a split: a source's sequence holds `run`
    or more in a row in a stream other than its main one (a second stream took it over). Single
    stray mis-associations are counted in `wrong`, not as swaps."""
    n_src = len(scene.sources)
    az = scene.true_azimuth
    sep = np.full(len(scene.t), np.pi)
    for i in range(n_src):
        for j in range(i + 1, n_src):
            sep = np.minimum(sep, np.abs(np.angle(np.exp(1j * (az[:, i] - az[:, j])))))
    use = (np.degrees(sep[scene.frame]) > ambiguous_deg) & (scene.truth >= 0)
    score = TrackScore(sources=n_src)
    score.unambiguous = int(use.sum())
    score.dropped = int((use & (ids < 0)).sum())
    use &= ids >= 0
    src_seq, sid_seq = scene.truth[use], ids[use]
    for src in range(n_src):
        seq = list(sid_seq[src_seq == src])
        if not seq:
            continue
        main = max(set(seq), key=seq.count)
        score.main_stream[src] = int(main)
        score.wrong += sum(1 for v in seq if v != main)
        score.splits += _longest_foreign_run(seq, main) >= run
    for sid in set(sid_seq.tolist()):
        seq = list(src_seq[sid_seq == sid])
        main = max(set(seq), key=seq.count)
        score.swaps += _longest_foreign_run(seq, main) >= run
    return score


def window_bearings(
    angle_deg: float, distance: float, seed: int, noise_deg: float = 3.0,
    outlier_rate: float = 0.0, speed: float = 0.4, window: float = 2.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One stream's 2-s window for a robot driving straight along +x at `speed`: the source is
    at `distance` from the window-centre position, `angle_deg` from the travel direction (the
    paper's Fig. 8 angle). Returns (x, y, bearing, source (2,), outlier mask)."""
    rng = np.random.default_rng(seed)
    n = int(round(window / FRAME_PERIOD)) + 1
    tc = np.arange(n) * FRAME_PERIOD
    tc = tc - tc.mean()
    x, y = speed * tc, np.zeros(n)
    a = np.radians(angle_deg)
    src = np.array([distance * np.cos(a), distance * np.sin(a)])
    phi = np.arctan2(src[1] - y, src[0] - x) + np.radians(noise_deg) * rng.standard_normal(n)
    out = rng.random(n) < outlier_rate
    phi = np.where(out, rng.uniform(-np.pi, np.pi, n), phi)
    return x, y, np.angle(np.exp(1j * phi)), src, out
