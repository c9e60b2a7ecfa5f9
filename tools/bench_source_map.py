"""Per-frame cost of the source map with 100 sources on the map (issue 13, acceptance 5).

soundmap: the C++ SourceMap fed one frame at a time (as SoundMap feeds it) from a robot driving
a lawn-mower path through a 40 x 30 m hall with 100 static sounds on a grid; every frame the
front-end's 6 nearest audible sounds (within 12 m) are detected with 1-deg noise, and every
sound's stream breaks every 5 s (a new stream id), so streams keep joining existing sources.
The 100 sources are put on the map first; then frames are timed (the thread's own CPU time, so
other jobs on the machine do not move the figures). Then the same with the
reflection test on (SourceMap.set_walls): the hall's 4 outer walls, and a stress case with 40
walls (plus 9 interior 2-m wall pieces facing each way, as an office floor's occupancy map gives).
Peer, measured in the same run: the whole SoundMap of today (eq. 2-3 streams + Table I +
the source map) on the 11-loudspeaker scene of tools/bench_mapping.py, per frame.

    .venv/bin/python tools/bench_source_map.py [--frames 3000]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_mapping import SPEAKERS  # noqa: E402
from soundmap import _core  # noqa: E402
from soundmap.mapping import SoundMapper  # noqa: E402
from soundmap.mapping_scenes import Path as RobotPath  # noqa: E402
from soundmap.mapping_scenes import make_scene  # noqa: E402

FRAME = 0.032


def hall_frames(n_frames: int, seed: int):
    """(t, robot xy, detections [(stream, bearing)], ended streams) per frame."""
    rng = np.random.default_rng(seed)
    gx, gy = np.meshgrid(np.linspace(-18, 18, 10), np.linspace(-13, 13, 10))
    src = np.stack([gx.ravel(), gy.ravel()], 1) + rng.normal(0, 0.3, (100, 2))
    # lawn-mower path: rows at y = -12 .. 12 every 4 m, 0.4 m/s
    rows = np.arange(-12.0, 12.1, 4.0)
    pts = []
    for i, y in enumerate(rows):
        xs = (-19.0, 19.0) if i % 2 == 0 else (19.0, -19.0)
        pts += [(xs[0], y), (xs[1], y)]
    pts = np.asarray(pts)
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    cum = np.concatenate([[0], np.cumsum(seg)])
    stream_of = np.arange(100)
    next_id = 100
    out = []
    for f in range(n_frames):
        t = f * FRAME
        s = (0.4 * t) % cum[-1]
        k = min(int(np.searchsorted(cum, s, side="right") - 1), len(seg) - 1)
        xy = pts[k] + (pts[k + 1] - pts[k]) * (s - cum[k]) / seg[k]
        ended = []
        if f and f % int(5.0 / FRAME) == 0:  # every stream breaks
            ended = stream_of.tolist()
            stream_of = np.arange(next_id, next_id + 100)
            next_id += 100
        d = np.linalg.norm(src - xy, axis=1)
        near = np.argsort(d)[:6]
        near = near[d[near] < 12.0]
        b = np.arctan2(src[near, 1] - xy[1], src[near, 0] - xy[0]) + np.radians(
            rng.normal(0, 1.0, len(near)))
        out.append((t, xy, stream_of[near], b, ended))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=3000, help="frames timed (default 3000)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    rows = []
    for walls in (None, hall_walls(False), hall_walls(True)):
        rows.append(run_map(args, walls))
    for (per, call, on_map, after, warm, timed), name in zip(rows, ("no walls", "4 walls",
                                                                    "40 walls"), strict=True):
        print(f"source map ({name}): {on_map} sources on the map after {warm} warm-up frames "
              f"({warm * FRAME:.0f} s), {after} after the timed {timed} frames")
        print(f"soundmap source map ({name}), 100 sources, 6 detections/frame: "
              f"{per * 1e3:.3f} ms/frame (of which {call * 1e3:.3f} ms is the Python call)")
    per = rows[0][0]

    scene = make_scene(SPEAKERS, RobotPath(-8.0, 0.0, 8.0, wobble=0.5), seed=args.seed,
                       miss_rate=0.0)
    mapper = SoundMapper()
    t0 = time.thread_time()
    mapper.run(scene.t, scene.poses, scene.frame, scene.azimuth_deg, scene.labels)
    peer = (time.thread_time() - t0) / len(scene.t)
    print(f"peer, same run: today's SoundMap (streams + Table I + source map), 11 loudspeakers: "
          f"{peer * 1e3:.3f} ms/frame; source map / SoundMap = {per / peer:.2f} (no walls), "
          f"{rows[1][0] / peer:.2f} (4 walls), {rows[2][0] / peer:.2f} (40 walls)")


def hall_walls(interior: bool) -> np.ndarray:
    """(n, 6) wall rows ax, ay, bx, by, nx, ny (normal into the free side) of the 40 x 30 m hall:
    its 4 outer walls, and with `interior` 36 more: 9 pieces 2 m long, each with its 4 faces."""
    w = [(-20, -15, 20, -15, 0, 1), (20, -15, 20, 15, -1, 0), (20, 15, -20, 15, 0, -1),
         (-20, 15, -20, -15, 1, 0)]
    if interior:
        for cx in (-10.0, 0.0, 10.0):
            for cy in (-8.0, 0.0, 8.0):
                w += [(cx - 1, cy - 0.1, cx + 1, cy - 0.1, 0, -1),
                      (cx - 1, cy + 0.1, cx + 1, cy + 0.1, 0, 1),
                      (cx - 1, cy - 0.1, cx - 1, cy + 0.1, -1, 0),
                      (cx + 1, cy - 0.1, cx + 1, cy + 0.1, 1, 0)]
    return np.asarray(w, float)


def run_map(args: argparse.Namespace, walls: np.ndarray | None):
    """(s per frame, s per empty call, sources before, after, warm-up frames, timed frames)."""
    sm = _core.SourceMap(_core.SourceMapParams(), ["a"])
    if walls is not None:
        sm.set_walls(walls)
    warm = 0
    frames = hall_frames(60000, args.seed)
    it = iter(frames)

    def step(fr) -> None:
        t, xy, streams, b, ended = fr
        n = len(streams)
        sm.update(t, np.asarray(streams, np.int32), np.full(n, xy[0]), np.full(n, xy[1]), b,
                  ["a"] * n, ended)

    while len(sm.sources) < 100 and warm < len(frames) - args.frames:
        step(next(it))
        warm += 1
    on_map = len(sm.sources)
    timed = [next(it) for _ in range(args.frames)]
    t0 = time.thread_time()
    for fr in timed:
        step(fr)
    per = (time.thread_time() - t0) / len(timed)
    # the binding's own cost of a call, to separate it from the C++ work
    t0 = time.thread_time()
    empty = np.zeros(0)
    for fr in timed[:1000]:
        sm.update(fr[0] + 1e6, np.zeros(0, np.int32), empty, empty, empty, [], [])
    call = (time.thread_time() - t0) / 1000
    return per, call, on_map, len(sm.sources), warm, len(timed)

if __name__ == "__main__":
    main()
