"""The sound map over time as ``visualization_msgs/MarkerArray`` in a ROS 2 MCAP file (issue #17),
for RViz, Foxglove or Lichtblick: ``soundmap run ... --bag-out OUT.mcap``.

One MarkerArray on ``/soundmap/markers`` per snapshot (frame ``map``, stamped with the bag's
clock: the first audio sample's stamp + t), each starting with a DELETEALL so it replaces the
previous one:

* ``path`` LINE_STRIP: the array's path so far (every frame's pose, thinned to at most
  PATH_POINTS evenly spaced ones on long runs, so a message's size does not grow with the
  run); ``robot`` ARROW: its pose now;
* per position source: ``ellipse`` CYLINDER (the 2-sigma covariance ellipse: diameters 4 sigma
  along the principal axes, 2 cm high), ``source`` SPHERE and ``label`` TEXT_VIEW_FACING
  ("label p%"; for an unknown source "unknown (likeliest class? p%)");
* per direction-only source: ``ray`` LINE_STRIP from its vantage point along its bearing (8 m)
  and a ``label`` text on it.

Marker ids are the map's source ids, so a source keeps its id (and colour) over time.
"""

from __future__ import annotations

import math
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

RAY_LENGTH = 8.0  # m
PATH_POINTS = 4096  # at most this many path points per message (2 min of frames: the demo's
# 60-s path is drawn whole)


@dataclass
class MapSnapshot:
    """The source map at time t (s from the first audio sample): map.json ``sources`` entries
    and the array's path (N, 3) up to t."""

    t: float
    sources: list[dict]
    path: np.ndarray


def _colour(w, label: str, alpha: float):
    if label == "unknown":
        rgb = (0.6, 0.6, 0.6)
    else:
        h = (sum(label.encode()) * 0.618034) % 1.0  # a fixed hue per label
        i, f = int(h * 6), h * 6 - int(h * 6)
        q, t_ = 1 - f, f
        rgb = [(1, t_, 0), (q, 1, 0), (0, 1, t_), (0, q, 1), (t_, 0, 1), (1, 0, q)][i % 6]
    return w.msg("std_msgs/msg/ColorRGBA", r=float(rgb[0]), g=float(rgb[1]), b=float(rgb[2]),
                 a=float(alpha))


def _label_text(s: dict) -> str:
    """"label p%"; for an unknown source its likeliest class with a question mark."""
    probs = dict(s.get("probabilities", {}))
    if s["label"] == "unknown":
        known = {k: v for k, v in probs.items() if k != "unknown"}
        if known:
            best = max(known, key=lambda k: known[k])
            return f"unknown ({best}? {100 * known[best]:.0f}%)"
        return "unknown"
    p = probs.get(s["label"])
    return f"{s['label']} {100 * p:.0f}%" if p is not None else s["label"]


def marker_array(w, snap: MapSnapshot, stamp_ns: int, frame: str = "map"):
    """One MarkerArray message of a snapshot (w: a soundmap.io.rosbag.BagWriter)."""
    from soundmap.io.rosbag import Transform

    mk = "visualization_msgs/msg/Marker"
    zero = w.msg("builtin_interfaces/msg/Duration", sec=0, nanosec=0)
    empty_img = w.msg("sensor_msgs/msg/CompressedImage", header=w.header(stamp_ns, frame),
                      format="", data=np.zeros(0, np.uint8))
    mesh = w.msg("visualization_msgs/msg/MeshFile", filename="", data=np.zeros(0, np.uint8))

    def point(x: float, y: float, z: float = 0.0):
        return w.msg("geometry_msgs/msg/Point", x=float(x), y=float(y), z=float(z))

    def marker(ns: str, mid: int, typ: int, pose: Transform, scale: tuple, colour,
               points=(), text: str = "", action: int = 0):
        return w.msg(mk, header=w.header(stamp_ns, frame), ns=ns, id=int(mid), type=typ,
                     action=action, pose=w.pose(pose),
                     scale=w.msg("geometry_msgs/msg/Vector3", x=float(scale[0]),
                                 y=float(scale[1]), z=float(scale[2])),
                     color=colour, lifetime=zero, frame_locked=False, points=list(points),
                     colors=[], texture_resource="", texture=empty_img, uv_coordinates=[],
                     text=text, mesh_resource="", mesh_file=mesh,
                     mesh_use_embedded_materials=False)

    ident = Transform((0.0, 0.0, 0.0))
    grey = _colour(w, "unknown", 1.0)
    out = [marker("", 0, 0, ident, (1, 1, 1), grey, action=3)]  # DELETEALL
    if len(snap.path):
        out.append(marker("path", 0, 4, ident, (0.03, 0, 0), w.msg(
            "std_msgs/msg/ColorRGBA", r=0.1, g=0.3, b=0.9, a=1.0),
            points=[point(x, y) for x, y, _ in snap.path]))
        x, y, th = snap.path[-1]
        out.append(marker("robot", 0, 0, Transform.planar(x, y, th), (0.5, 0.1, 0.1),
                          w.msg("std_msgs/msg/ColorRGBA", r=0.1, g=0.3, b=0.9, a=1.0)))
    for s in snap.sources:
        sid, label = int(s["id"]), str(s["label"])
        text = _label_text(s)
        if s["kind"] == "position":
            cov = np.asarray(s["covariance"], float)
            vals, vecs = np.linalg.eigh(0.5 * (cov + cov.T))
            vals = np.maximum(vals, 1e-8)
            yaw = math.atan2(vecs[1, 1], vecs[0, 1])  # the major axis
            d_major, d_minor = 4 * math.sqrt(vals[1]), 4 * math.sqrt(vals[0])
            out.append(marker("ellipse", sid, 3, Transform.planar(s["x"], s["y"], yaw),
                              (d_major, d_minor, 0.02), _colour(w, label, 0.35)))
            out.append(marker("source", sid, 2, Transform.planar(s["x"], s["y"], 0.0),
                              (0.15, 0.15, 0.15), _colour(w, label, 1.0)))
            out.append(marker("label", sid, 9, Transform.planar(s["x"], s["y"], 0.0, z=0.5),
                              (0, 0, 0.3), _colour(w, label, 1.0), text=text))
        else:
            ox, oy = s["from"]
            b = float(s["bearing"])
            ex, ey = ox + RAY_LENGTH * math.cos(b), oy + RAY_LENGTH * math.sin(b)
            out.append(marker("ray", sid, 4, ident, (0.03, 0, 0), _colour(w, label, 0.9),
                              points=[point(ox, oy), point(ex, ey)]))
            out.append(marker("label", sid, 9,
                              Transform.planar(ox + 2 * math.cos(b), oy + 2 * math.sin(b), 0.0,
                                               z=0.3),
                              (0, 0, 0.3), _colour(w, label, 1.0), text=f"{text} (direction)"))
    return w.msg("visualization_msgs/msg/MarkerArray", markers=out)


class PathTrace:
    """The array's path so far in bounded memory: every frame's pose until there are
    2 x max_points, then every 2nd, 4th, ... (a stride that doubles), plus the latest pose."""

    def __init__(self, max_points: int = PATH_POINTS):
        self.max_points = max_points
        self._kept: list[tuple[float, float, float]] = []
        self._stride = 1
        self._count = 0
        self._last: tuple[float, float, float] | None = None

    def add(self, pose: tuple[float, float, float]) -> None:
        if self._count % self._stride == 0:
            self._kept.append(pose)
            if len(self._kept) > 2 * self.max_points:
                self._kept = self._kept[::2]
                self._stride *= 2
        self._count += 1
        self._last = pose

    def points(self) -> np.ndarray:
        """(N, 3) poses, N <= max_points + 1 once thinned: the kept ones, then the latest."""
        pts = self._kept
        if len(pts) > self.max_points:
            pts = pts[::2]  # between two doublings: show the next stride already
        if self._last is not None and (not pts or pts[-1] is not self._last):
            pts = [*pts, self._last]
        return np.array(pts, float).reshape(-1, 3)


class MarkerBagWriter:
    """Snapshots written to ``out`` one by one as the run makes them (nothing kept): a single
    ROS 2 MCAP file, moved out of the bag folder rosbags writes (as Foxglove and `ros2 bag`
    read it) on close; a failed run leaves no file."""

    def __init__(self, out: str | Path, *, t0_ns: int, topic: str = "/soundmap/markers"):
        from soundmap.io.rosbag import MARKER_ARRAY, BagWriter

        self.out, self.t0_ns, self.topic = Path(out), t0_ns, topic
        self._work = Path(tempfile.mkdtemp(prefix=".markers-", dir=self.out.parent))
        self._w = BagWriter(self._work / "bag", ros=2, storage="mcap")
        self._w.add(topic, MARKER_ARRAY)
        self.count = 0

    def add(self, snap: MapSnapshot) -> None:
        st = self.t0_ns + int(round(snap.t * 1e9))
        self._w.write(self.topic, st, marker_array(self._w, snap, st))
        self.count += 1

    def close(self, keep: bool = True) -> None:
        try:
            self._w.close()
            if keep:
                (mcap,) = (self._work / "bag").glob("*.mcap")
                shutil.move(str(mcap), self.out)
        finally:
            shutil.rmtree(self._work, ignore_errors=True)

    def __enter__(self) -> MarkerBagWriter:
        return self

    def __exit__(self, exc_type, *exc) -> None:
        self.close(keep=exc_type is None)


def write_marker_bag(out: str | Path, snapshots: list[MapSnapshot], *, t0_ns: int,
                     topic: str = "/soundmap/markers") -> int:
    """Write the snapshots to ``out`` (MarkerBagWriter). Returns the message count."""
    with MarkerBagWriter(out, t0_ns=t0_ns, topic=topic) as w:
        for snap in snapshots:
            w.add(snap)
    return len(snapshots)
