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

from soundmap.mapping import MapSnapshot, Observation, SoundMapper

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
    frames: list[Frame]
    sources: list[Source]


def make_scene(
    sources: list[Source], path: Path, seed: int, noise_deg: float = 3.0,
    miss_rate: float = 0.1, label_correct: float = 0.8, outlier_rate: float = 0.0,
) -> Scene:
    rng = np.random.default_rng(seed)
    n = int(path.duration() / FRAME_PERIOD)
    times = (np.arange(n) + 1) * FRAME_PERIOD
    poses = path.pose(times)
    labels = [s.label for s in sources]
    frames = []
    for t, pose in zip(times, poses, strict=True):
        true_az = np.array([np.arctan2(s.y - pose[1], s.x - pose[0]) - pose[2] for s in sources])
        obs, truth = [], []
        for k in range(len(sources)):
            if rng.random() < miss_rate:
                continue
            az = true_az[k] + np.radians(noise_deg) * rng.standard_normal()
            src = k
            if rng.random() < outlier_rate:
                az, src = rng.uniform(-np.pi, np.pi), -1
            u = rng.random()
            if u < label_correct:
                lab = labels[k]
            elif u < label_correct + (1 - label_correct) / 2 and len(labels) > 1:
                lab = labels[(k + 1 + rng.integers(len(labels) - 1)) % len(labels)]
            else:
                lab = "unknown"
            obs.append(Observation(float(np.degrees(az)) % 360.0, lab, 1.0))
            truth.append(src)
        order = rng.permutation(len(obs))  # the front end's order carries no identity
        frames.append(Frame(float(t), pose, [obs[i] for i in order], [truth[i] for i in order],
                            true_az))
    return Scene(frames, sources)


@dataclass
class TrackScore:
    swaps: int = 0  # streams that followed another source for >= run observations in a row
    splits: int = 0  # sources that were followed by another stream for >= run in a row
    wrong: int = 0  # unambiguous observations outside their source's main stream
    unambiguous: int = 0
    dropped: int = 0  # unambiguous observations the tracker dropped (id -1)
    main_stream: dict[int, int] = field(default_factory=dict)  # source -> its main stream id

    @property
    def clean(self) -> bool:
        return self.swaps == 0 and self.splits == 0


def run_scene(scene: Scene, mapper: SoundMapper | None = None) -> tuple[list[MapSnapshot], list]:
    """Feed every frame; returns the snapshots and the per-frame stream ids, resolved through
    the stream merges made up to the end (a merged stream continues under its new id)."""
    mapper = mapper or SoundMapper()
    snaps, ids = [], []
    for f in scene.frames:
        snap = mapper.update(f.t, tuple(f.pose), f.observations)
        snaps.append(snap)
        ids.append(snap.assignments)
    ids = [[mapper.resolve(i) if i >= 0 else -1 for i in fid] for fid in ids]
    return snaps, ids


def _longest_foreign_run(seq: list[int], own: int) -> int:
    best = cur = 0
    for v in seq:
        cur = cur + 1 if v != own else 0
        best = max(best, cur)
    return best


def score_tracking(scene: Scene, ids: list[list[int]], ambiguous_deg: float = 10.0,
                   run: int = 5) -> TrackScore:
    """Swaps and splits, on the observations made while every pair of sources is more than
    ambiguous_deg apart (closer than that, 3-deg-noise observations cannot be told apart by
    direction, and which stream takes which is immaterial to the map).

    A swap: a stream's sequence of observations holds `run` or more in a row from a source other
    than its main one (the stream changed identity); a split: a source's sequence holds `run`
    or more in a row in a stream other than its main one (a second stream took it over). Single
    stray mis-associations are counted in `wrong`, not as swaps."""
    n_src = len(scene.sources)
    by_stream: dict[int, list[int]] = {}
    by_source: dict[int, list[int]] = {k: [] for k in range(n_src)}
    score = TrackScore()
    for f, fid in zip(scene.frames, ids, strict=True):
        az = f.true_azimuth
        sep = min(
            (abs(np.angle(np.exp(1j * (az[i] - az[j])))) for i in range(n_src)
             for j in range(i + 1, n_src)), default=np.pi,
        )
        if np.degrees(sep) <= ambiguous_deg:
            continue
        for src, sid in zip(f.truth, fid, strict=True):
            if src < 0:
                continue
            if sid < 0:
                score.dropped += 1
                continue
            by_stream.setdefault(sid, []).append(src)
            by_source[src].append(sid)
            score.unambiguous += 1
    for src, seq in by_source.items():
        if not seq:
            continue
        main = max(set(seq), key=seq.count)
        score.main_stream[src] = main
        score.wrong += sum(1 for v in seq if v != main)
        score.splits += _longest_foreign_run(seq, main) >= run
    for seq in by_stream.values():
        main = max(set(seq), key=seq.count)
        score.swaps += _longest_foreign_run(seq, main) >= run
    return score
