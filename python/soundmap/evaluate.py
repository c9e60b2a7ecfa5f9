"""Table II metrics of a run against the truth: per speaker, mean position error and the
correct / wrong / unknown rates of the frame-level identification of its detections
(``recognition``), and of the labels the map gives its estimates (``map_recognition``: every
time step's position or direction estimate carries its stream's voted label, Table I-3; the
paper's Fig. 13 / Table II text counts "estimated sound positions ... had the correct label").

Association rules (stated so the numbers can be checked):
- a detection belongs to the active speaker whose true map-frame bearing (from the frame's pose)
  is nearest, if within ``bearing_gate_deg``; detections near two speakers (both within the gate)
  are ambiguous and counted apart, detections near none are spurious;
- a stream belongs to the speaker nearest on average to its position estimates; a stream whose
  mean distance exceeds ``stream_gate_m`` is spurious. Every position estimate of a speaker's
  streams counts toward its distance error (paper Fig. 13: all estimates during the run);
- for the map labels, a position estimate belongs to its stream's speaker, a direction estimate
  to the one active speaker within ``bearing_gate_deg`` of its ray (none or two: left out);
- the source map (``map_sources``, map.json ``sources``) is scored by a one-to-one assignment
  (Hungarian, least total normalized error) of map sources to the loudspeakers that played
  during the run: a position source may match a speaker within ``source_gate_m`` (0.5 m), a
  direction-only source one whose bearing from the source's vantage point (``from``) is within
  ``bearing_gate_deg``. An unmatched source within those gates of some speaker is a duplicate,
  any other unmatched source is false; unmatched speakers are missed. mean_error_mm averages the
  matched position sources; labels counts the matched sources' labels.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from soundmap.errors import InputError
from soundmap.results import RunRecord, frame_pose_array


@dataclass
class Speaker:
    id: int
    label: str
    x: float
    y: float
    active: list[tuple[float, float]]

    def is_active(self, t: float) -> bool:
        return not self.active or any(a <= t <= b for a, b in self.active)


@dataclass
class SpeakerMetrics:
    id: int
    label: str
    distance_error_mm: float | None
    correct: float
    wrong: float
    unknown: float
    mapped: bool
    detections: int
    position_estimates: int
    map_correct: float = 0.0
    map_wrong: float = 0.0
    map_unknown: float = 0.0
    map_estimates: int = 0


@dataclass
class Metrics:
    mean_distance_error_mm: float | None
    recognition: dict[str, float]
    speakers: list[SpeakerMetrics]
    counts: dict[str, int] = field(default_factory=dict)
    map_recognition: dict[str, float] = field(default_factory=dict)
    # {matched, missed, false, duplicates, mean_error_mm, labels: {correct, wrong, unknown},
    #  positioned, assignment: [{source, speaker, error_mm | bearing_error_deg, label}]}
    map_sources: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        d = asdict(self)
        return d

    def table(self) -> str:
        """A table like the paper's Table II."""
        def rates(c: float, w: float, u: float) -> str:
            return f"{100 * c:5.1f} {100 * w:5.1f} {100 * u:5.1f}"

        lines = ["                            distance     correct / wrong / unknown %",
                 "speaker  label              error mm     frame labels        map labels",
                 "-" * 78]
        for s in self.speakers:
            err = f"{s.distance_error_mm:8.0f}" if s.distance_error_mm is not None else "  (none)"
            lines.append(f"{s.id:>7}  {s.label:<18} {err:>8}     "
                         f"{rates(s.correct, s.wrong, s.unknown)}   "
                         f"{rates(s.map_correct, s.map_wrong, s.map_unknown)}")
        lines.append("-" * 78)
        err = (f"{self.mean_distance_error_mm:8.0f}" if self.mean_distance_error_mm is not None
               else "  (none)")
        r, m = self.recognition, self.map_recognition or {"correct": 0.0, "wrong": 0.0,
                                                          "unknown": 0.0}
        lines.append(f"{'average':>7}  {'':<18} {err:>8}     "
                     f"{rates(r['correct'], r['wrong'], r['unknown'])}   "
                     f"{rates(m['correct'], m['wrong'], m['unknown'])}")
        lines.append("(frame labels: PCMs on each detection; map labels: each time step's "
                     "estimate, labelled by its sound's source-map entry)")
        lines.append("(paper, Table II: 282 mm; 70.7 % correct, 8.8 % wrong, 20.4 % unknown)")
        ms = self.map_sources
        if ms:
            err = (f"{ms['mean_error_mm']:.0f} mm" if ms["mean_error_mm"] is not None
                   else "no position")
            lab = ms["labels"]
            lines.append(
                f"source map: {ms['matched']} of {ms['matched'] + ms['missed']} speakers matched "
                f"({ms['positioned']} with a position, mean error {err}), {ms['false']} false, "
                f"{ms['duplicates']} duplicates; labels {lab['correct']} correct, "
                f"{lab['wrong']} wrong, {lab['unknown']} unknown")
        return "\n".join(lines)


def load_truth(path: str | Path) -> list[Speaker]:
    from soundmap.io.text import read_text

    p = Path(path)
    text = read_text(p, "truth file")
    try:
        data = json.loads(text)
        speakers = [Speaker(int(s["id"]), str(s["label"]), float(s["x"]), float(s["y"]),
                            [(float(a), float(b)) for a, b in s.get("active", [])])
                    for s in data["speakers"]]
    except (KeyError, TypeError, ValueError, json.JSONDecodeError, RecursionError,
            OverflowError) as e:
        raise InputError(f"{p}: expected {{\"speakers\": [{{\"id\", \"label\", \"x\", \"y\", "
                         f"\"active\"}}...]}} ({e})") from e
    if not speakers:
        raise InputError(f"{p} lists no speakers")
    for s in speakers:
        if not (math.isfinite(s.x) and math.isfinite(s.y)):
            raise InputError(f"{p}: speaker {s.id} has a non-finite position")
        for a, b in s.active:
            if not (math.isfinite(a) and math.isfinite(b) and a <= b):
                raise InputError(f"{p}: speaker {s.id}: active span [{a}, {b}] must be "
                                 "[start, end] seconds with start <= end")
    ids = [s.id for s in speakers]
    if len(set(ids)) != len(ids):
        dup = next(i for i in ids if ids.count(i) > 1)
        raise InputError(f"{p}: speaker id {dup} is used twice; ids must be unique")
    return speakers


def speakers_near_bearing(origin: tuple[float, float], bearing: float, speakers_xy: np.ndarray,
                          gate: float, active: np.ndarray | None = None) -> np.ndarray:
    """Indices of the (active) speakers whose map-frame bearing from origin is within gate
    (radians) of bearing: the detection-to-speaker rule of the module docstring."""
    true_b = np.arctan2(speakers_xy[:, 1] - origin[1], speakers_xy[:, 0] - origin[0])
    diff = np.abs(np.angle(np.exp(1j * (true_b - bearing))))
    if active is not None:
        diff[~active] = np.inf
    return np.flatnonzero(diff < gate)


def evaluate(rec: RunRecord, speakers: list[Speaker], *, bearing_gate_deg: float = 8.0,
             stream_gate_m: float = 2.0, source_gate_m: float = 0.5) -> Metrics:
    times, poses = frame_pose_array(rec)
    if len(times) == 0:
        raise InputError("the run has no frames")
    spk_xy = np.array([[s.x, s.y] for s in speakers])
    counts = {"detections": 0, "ambiguous": 0, "spurious_detections": 0,
              "streams": 0, "spurious_streams": 0}
    rec_counts = {s.id: {"correct": 0, "wrong": 0, "unknown": 0} for s in speakers}

    # Frame-level recognition, by bearing association.
    gate = math.radians(bearing_gate_deg)
    for o in rec.observations:
        counts["detections"] += 1
        k = min(int(np.searchsorted(times, o.t)), len(times) - 1)
        x, y, th = poses[k]
        near = speakers_near_bearing((x, y), th + math.radians(o.azimuth_deg), spk_xy, gate,
                                     _active(speakers, o.t))
        if len(near) == 0:
            counts["spurious_detections"] += 1
            continue
        if len(near) > 1:
            counts["ambiguous"] += 1
            continue
        s = speakers[int(near[0])]
        rec_counts[s.id][_outcome(o.label, s.label)] += 1

    # Stream-level position error.
    by_stream: dict[int, list[tuple[float, float]]] = {}
    for e in rec.estimates:
        if e.kind == "position":
            by_stream.setdefault(e.stream_id, []).append((e.x, e.y))
    errors: dict[int, list[float]] = {s.id: [] for s in speakers}
    stream_speaker: dict[int, int] = {}
    for sid, pts in by_stream.items():
        counts["streams"] += 1
        p = np.asarray(pts)
        d = np.linalg.norm(p[:, None, :] - spk_xy[None, :, :], axis=-1)  # (n, speakers)
        best = int(np.argmin(d.mean(axis=0)))
        if d[:, best].mean() > stream_gate_m:
            counts["spurious_streams"] += 1
            continue
        stream_speaker[sid] = best
        errors[speakers[best].id].extend(d[:, best].tolist())

    # Map labels: every time step's estimate with its stream's voted label.
    map_counts = {s.id: {"correct": 0, "wrong": 0, "unknown": 0} for s in speakers}
    counts["map_estimates_unassigned"] = 0
    for e in rec.estimates:
        if e.kind == "position":
            k = stream_speaker.get(e.stream_id)
        else:
            near = speakers_near_bearing((e.x, e.y), e.bearing, spk_xy, gate,
                                         _active(speakers, e.t))
            k = int(near[0]) if len(near) == 1 else None
        if k is None:
            counts["map_estimates_unassigned"] += 1
            continue
        map_counts[speakers[k].id][_outcome(e.label, speakers[k].label)] += 1

    out: list[SpeakerMetrics] = []
    tot = {"correct": 0, "wrong": 0, "unknown": 0}
    map_tot = dict.fromkeys(tot, 0)
    for s in speakers:
        c, mc = rec_counts[s.id], map_counts[s.id]
        for k in tot:
            tot[k] += c[k]
            map_tot[k] += mc[k]
        r, mr = _rates(c), _rates(mc)
        err = errors[s.id]
        out.append(SpeakerMetrics(
            id=s.id, label=s.label,
            distance_error_mm=1000.0 * float(np.mean(err)) if err else None,
            correct=r["correct"], wrong=r["wrong"], unknown=r["unknown"], mapped=bool(err),
            detections=sum(c.values()), position_estimates=len(err),
            map_correct=mr["correct"], map_wrong=mr["wrong"], map_unknown=mr["unknown"],
            map_estimates=sum(mc.values())))
    mapped = [m.distance_error_mm for m in out if m.distance_error_mm is not None]
    played = [s for s in speakers if any(s.is_active(t) for t in times)]
    return Metrics(float(np.mean(mapped)) if mapped else None, _rates(tot), out, counts,
                   _rates(map_tot),
                   score_map_sources(rec.final_map.get("sources", []), played,
                                     source_gate_m=source_gate_m,
                                     bearing_gate_deg=bearing_gate_deg))


def score_map_sources(sources: list[dict], speakers: list[Speaker], *,
                      source_gate_m: float = 0.5, bearing_gate_deg: float = 8.0) -> dict:
    """The source map against the loudspeakers (rule in the module docstring)."""
    from scipy.optimize import linear_sum_assignment

    gate = math.radians(bearing_gate_deg)
    n, m = len(sources), len(speakers)
    cost = np.full((n, m), np.inf)
    detail = np.zeros((n, m))
    for i, src in enumerate(sources):
        for j, sp in enumerate(speakers):
            if src.get("kind") == "position":
                d = math.hypot(float(src["x"]) - sp.x, float(src["y"]) - sp.y)
                if d <= source_gate_m:
                    cost[i, j], detail[i, j] = d / source_gate_m, d
            else:
                fx, fy = (float(v) for v in src["from"])
                a = abs(math.remainder(math.atan2(sp.y - fy, sp.x - fx) - float(src["bearing"]),
                                       2 * math.pi))
                if a <= gate:
                    cost[i, j], detail[i, j] = a / gate, a
    matched: list[tuple[int, int]] = []
    if n and m:
        finite = np.where(np.isfinite(cost), cost, 1e6)
        rows, cols = linear_sum_assignment(finite)
        matched = [(int(i), int(j)) for i, j in zip(rows, cols, strict=True)
                   if np.isfinite(cost[i, j])]
    used = {i for i, _ in matched}
    dup = sum(1 for i in range(n) if i not in used and np.isfinite(cost[i]).any())
    labels = {"correct": 0, "wrong": 0, "unknown": 0}
    errors, assignment = [], []
    for i, j in matched:
        src, sp = sources[i], speakers[j]
        labels[_outcome(str(src.get("label", "unknown")), sp.label)] += 1
        row = {"source": int(src.get("id", i)), "speaker": sp.id, "label": src.get("label")}
        if src.get("kind") == "position":
            errors.append(1000.0 * detail[i, j])
            row["error_mm"] = round(1000.0 * detail[i, j], 1)
        else:
            row["bearing_error_deg"] = round(math.degrees(detail[i, j]), 2)
        assignment.append(row)
    return {"matched": len(matched), "missed": m - len(matched),
            "false": n - len(matched) - dup, "duplicates": dup,
            "mean_error_mm": float(np.mean(errors)) if errors else None,
            "labels": labels, "positioned": len(errors), "assignment": assignment}


def _active(speakers: list[Speaker], t: float) -> np.ndarray:
    return np.array([s.is_active(t) for s in speakers])


def _outcome(label: str, truth: str) -> str:
    """correct / wrong / unknown of one label against the speaker's."""
    return "unknown" if label == "unknown" else ("correct" if label == truth else "wrong")


def _rates(counts: dict[str, int]) -> dict[str, float]:
    n = sum(counts.values())
    return {k: (v / n if n else 0.0) for k, v in counts.items()}


def write_metrics(metrics: Metrics, out_dir: Path) -> Path:
    """DIR/metrics.json, written to a temporary sibling and renamed into place."""
    import os

    p = Path(out_dir) / "metrics.json"
    tmp = p.with_name(f".metrics.json.{os.getpid()}.tmp")
    try:
        tmp.write_text(json.dumps(metrics.to_json(), indent=1) + "\n")
        os.replace(tmp, p)
    finally:
        tmp.unlink(missing_ok=True)
    return p
