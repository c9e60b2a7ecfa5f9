"""A run's output folder and its formats (the interfaces other tools rely on).

DIR/map.json        the source map: {"sources": [...], "history": [...], "streams": [...]}
                    sources: one entry per physical sound heard during the run (the source map,
                    soundmap.mapping.MapSource): id, label, kind ("position" | "direction"),
                    x, y, covariance (2x2 list) or bearing (rad, map frame) and from ([x, y],
                    the vantage point of the bearing), probabilities {class: p} (with
                    "unknown"), first_seen, last_seen, observations, streams (stream ids),
                    spans ([[t0, t1], ...])
                    history: the raw ended streams, streams: the streams live at the end; each
                    stream: id, label, kind, x, y, covariance or bearing, votes, first_seen,
                    last_seen, source_id
DIR/estimates.csv   every time step's estimates (Table I, per stream):
                    t,stream_id,label,kind,x,y,bearing,source_id  (label: the map label of the
                    stream's source at t, from all its evidence so far; the stream's voted label
                    while it has no source; source_id -1 then)
DIR/observations.csv every frame's detections: t,azimuth_deg,power,fit_residual,label,distance,
                    stream_id,pose_health  (azimuth in the robot frame, degrees counter-clockwise
                    from x; pose_health: the localization health of the frame's pose; while it
                    is lost or ambiguous the detection joins no stream: stream_id -1)
DIR/poses.csv       the pose used at each frame: t,x,y,theta,health (map frame; health:
                    tracking, uncertain, lost or ambiguous, soundmap.io.poses.HEALTH_STATES)
                    map.json sources also carry pose_health: {state: observations}, the pose
                    quality of each source's evidence.
Folders written before the health columns existed (no pose_health / health) still read.
DIR/metrics.json    written by `soundmap evaluate` / `soundmap demo`
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from sys import intern  # a long run's rows share a few labels: one string each, not per row

import numpy as np

from soundmap.errors import InputError
from soundmap.io.poses import HEALTH_STATES

ESTIMATE_HEADER = ["t", "stream_id", "label", "kind", "x", "y", "bearing", "source_id"]
OBSERVATION_HEADER = ["t", "azimuth_deg", "power", "fit_residual", "label", "distance",
                      "stream_id", "pose_health"]
POSES_HEADER = ["t", "x", "y", "theta", "health"]


@dataclass(slots=True)
class EstimateRow:
    t: float
    stream_id: int
    label: str
    kind: str  # "position" | "direction"
    x: float  # robot position for "direction" rows (the ray's origin)
    y: float
    bearing: float  # rad, map frame; NaN for "position" rows
    source_id: int = -1  # the source-map entry of the stream at t (-1: none yet)


@dataclass(slots=True)
class ObservationRow:
    t: float
    azimuth_deg: float
    power: float
    fit_residual: float
    label: str
    distance: float
    stream_id: int
    # PCMs distance to every model (in memory only, for the source map's label evidence): a row
    # of the frame's (detections, models) array, not a copy
    distances: np.ndarray | None = field(default=None, compare=False, repr=False)
    pose_health: str = "tracking"  # localization health of the frame's pose


def _estimate_cells(e: EstimateRow) -> list:
    return [f"{e.t:.4f}", e.stream_id, e.label, e.kind, f"{e.x:.4f}", f"{e.y:.4f}",
            "" if math.isnan(e.bearing) else f"{e.bearing:.5f}", e.source_id]


def _observation_cells(o: ObservationRow) -> list:
    return [f"{o.t:.4f}", f"{o.azimuth_deg:.3f}", f"{o.power:.6g}", f"{o.fit_residual:.4f}",
            o.label, f"{o.distance:.4f}", o.stream_id, o.pose_health]


def _pose_cells(t: float, p: tuple[float, float, float], health: str) -> list:
    return [f"{t:.4f}", f"{p[0]:.5f}", f"{p[1]:.5f}", f"{p[2]:.6f}", health]


class RecordWriter:
    """estimates.csv, observations.csv and poses.csv of DIR written as the frames come, so a
    run's memory does not grow with the recording's length (the files are byte-identical to
    RunRecord.write's)."""

    def __init__(self, out: Path):
        self.out = Path(out)
        self.out.mkdir(parents=True, exist_ok=True)
        self._files = [(self.out / n).open("w", newline="")
                       for n in ("estimates.csv", "observations.csv", "poses.csv")]
        self._est, self._obs, self._poses = (csv.writer(f) for f in self._files)
        self._est.writerow(ESTIMATE_HEADER)
        self._obs.writerow(OBSERVATION_HEADER)
        self._poses.writerow(POSES_HEADER)
        self.frames = 0

    def add(self, t: float, pose: tuple[float, float, float], observations: list[ObservationRow],
            estimates: list[EstimateRow], health: str = "tracking") -> None:
        self._est.writerows(_estimate_cells(e) for e in estimates)
        self._obs.writerows(_observation_cells(o) for o in observations)
        self._poses.writerow(_pose_cells(t, pose, health))
        self.frames += 1

    def close(self) -> None:
        for f in self._files:
            f.close()


@dataclass
class RunRecord:
    """Everything a run produced, in memory; `write` puts it in DIR. With a ``writer`` the
    per-frame rows go straight to its folder instead and are not kept (long recordings)."""

    estimates: list[EstimateRow] = field(default_factory=list)
    observations: list[ObservationRow] = field(default_factory=list)
    frame_times: list[float] = field(default_factory=list)
    frame_poses: list[tuple[float, float, float]] = field(default_factory=list)
    # Localization health of each frame's pose (soundmap.io.poses.HEALTH_STATES).
    frame_health: list[str] = field(default_factory=list)
    final_map: dict = field(default_factory=dict)
    # Channel-health events (soundmap.health.HealthEvent.json()), written as health.json.
    health: list[dict] = field(default_factory=list, compare=False)
    writer: RecordWriter | None = field(default=None, compare=False, repr=False)

    def add(self, t: float, pose: tuple[float, float, float], observations: list[ObservationRow],
            estimates: list[EstimateRow], health: str = "tracking") -> None:
        """One frame's rows: kept, or written by the writer."""
        if self.writer is not None:
            self.writer.add(t, pose, observations, estimates, health)
            return
        self.frame_times.append(t)
        self.frame_poses.append(pose)
        self.frame_health.append(health)
        self.observations.extend(observations)
        self.estimates.extend(estimates)

    def write(self, out: Path) -> None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "map.json").write_text(json.dumps(self.final_map, indent=1) + "\n")
        if self.writer is not None:
            if self.writer.out.resolve() != out.resolve():
                raise ValueError(f"this record's rows were written to {self.writer.out}")
            self.writer.close()
            return
        with (out / "estimates.csv").open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(ESTIMATE_HEADER)
            w.writerows(_estimate_cells(e) for e in self.estimates)
        with (out / "observations.csv").open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(OBSERVATION_HEADER)
            w.writerows(_observation_cells(o) for o in self.observations)
        health = self.frame_health or ["tracking"] * len(self.frame_times)
        with (out / "poses.csv").open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(POSES_HEADER)
            w.writerows(_pose_cells(t, p, h)
                        for t, p, h in zip(self.frame_times, self.frame_poses, health,
                                           strict=True))


def read_run(out: Path, max_frames: int | None = None) -> RunRecord:
    """Read a run folder back (for `soundmap evaluate` and plots). max_frames: keep the rows of
    at most this many evenly spaced frames (pictures of long runs in bounded memory). A file
    that is not what soundmap writes raises InputError naming it."""
    out = Path(out)
    if not out.is_dir():
        raise InputError(f"{out} is not a soundmap run folder: no such folder")
    for name in ("map.json", "estimates.csv", "observations.csv", "poses.csv"):
        if not (out / name).is_file():
            raise InputError(f"{out} is not a soundmap run folder: {name} is missing")
    try:
        return _read_run(out, max_frames)
    except InputError:
        raise
    except (KeyError, ValueError, TypeError, AttributeError, IndexError, RecursionError,
            csv.Error, OverflowError) as e:
        raise InputError(f"{out}: a run file is not what soundmap writes ({type(e).__name__}: "
                         f"{e}); re-run the command that made the folder") from e


_HEADERS = {"estimates.csv": ESTIMATE_HEADER, "observations.csv": OBSERVATION_HEADER,
            "poses.csv": POSES_HEADER}
# Headers of folders written before the health columns: read as all tracking.
_OLD_HEADERS = {"observations.csv": OBSERVATION_HEADER[:-1], "poses.csv": POSES_HEADER[:-1]}


def _rows(out: Path, name: str):
    """The rows of a run folder's CSV as dicts, after checking its header."""
    from soundmap.io.text import iter_text_lines

    # line by line: a long run's CSVs are never held whole (issue #12)
    reader = csv.DictReader(iter_text_lines(out / name, "run file"))
    got = [h.strip() for h in reader.fieldnames] if reader.fieldnames is not None else None
    if got != _HEADERS[name] and (got is None or got != _OLD_HEADERS.get(name)):
        raise InputError(f"{out / name}: header must be {','.join(_HEADERS[name])}, got "
                         f"{reader.fieldnames}")
    for row in reader:
        if None in row.values() or None in row:
            raise InputError(f"{out / name}: row {reader.line_num} does not have "
                             f"{len(got)} values")
        yield row


def _finite(out: Path, name: str, *values: float) -> None:
    if not all(math.isfinite(v) for v in values):
        raise InputError(f"{out / name}: a NaN or Inf value where soundmap writes numbers")


def _read_run(out: Path, max_frames: int | None) -> RunRecord:
    from soundmap.io.text import read_text

    data = json.loads(read_text(out / "map.json", "run file"))
    if not isinstance(data, dict) or not isinstance(data.get("sources", []), list) or not all(
            isinstance(s, dict) and s.get("kind") in ("position", "direction")
            and ("x" in s and "y" in s if s.get("kind") == "position" else
                 "bearing" in s and "from" in s)
            for s in data.get("sources", [])):
        raise InputError(f"{out / 'map.json'}: expected {{\"sources\": [{{\"kind\": "
                         "\"position\", \"x\", \"y\", ...} or {\"kind\": \"direction\", "
                         "\"bearing\", \"from\", ...}], ...}: re-run the command that made it")
    rec = RunRecord(final_map=data)
    keep = None
    if max_frames is not None:
        times = [r["t"] for r in _rows(out, "poses.csv")]
        stride = max(1, -(-len(times) // max(max_frames, 1)))
        keep = {float(t) for t in times[::stride]} if stride > 1 else None
    for r in _rows(out, "estimates.csv"):
        if keep is not None and float(r["t"]) not in keep:
            continue
        e = EstimateRow(
            float(r["t"]), int(r["stream_id"]), intern(r["label"]), intern(r["kind"]),
            float(r["x"]),
            float(r["y"]), float(r["bearing"]) if r["bearing"] else math.nan,
            int(r["source_id"]) if r.get("source_id") else -1)
        if e.kind not in ("position", "direction"):
            raise InputError(f"{out / 'estimates.csv'}: kind {e.kind!r} (position or direction)")
        _finite(out, "estimates.csv", e.t, e.x, e.y)
        rec.estimates.append(e)
    for r in _rows(out, "observations.csv"):
        if keep is not None and float(r["t"]) not in keep:
            continue
        o = ObservationRow(
            float(r["t"]), float(r["azimuth_deg"]), float(r["power"]),
            float(r["fit_residual"]), intern(r["label"]), float(r["distance"]),
            int(r["stream_id"]),
            pose_health=_health(out, "observations.csv", r.get("pose_health", "tracking")))
        _finite(out, "observations.csv", o.t, o.azimuth_deg)
        rec.observations.append(o)
    for r in _rows(out, "poses.csv"):
        if keep is not None and float(r["t"]) not in keep:
            continue
        pose = (float(r["x"]), float(r["y"]), float(r["theta"]))
        _finite(out, "poses.csv", float(r["t"]), *pose)
        rec.frame_times.append(float(r["t"]))
        rec.frame_poses.append(pose)
        rec.frame_health.append(_health(out, "poses.csv", r.get("health", "tracking")))
    return rec


def _health(out: Path, name: str, value: str) -> str:
    if value not in HEALTH_STATES:
        raise InputError(f"{out / name}: health {value!r} is not one of "
                         f"{', '.join(HEALTH_STATES)}")
    return intern(value)


def frame_pose_array(rec: RunRecord) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(rec.frame_times, float), np.asarray(rec.frame_poses, float).reshape(-1, 3)
