"""Per-time-step cost of the sound map with 11 streams (issue 6, acceptance 5).

soundmap: SoundMapper.run over a synthetic 11-source scene (C++: eq. 2-3 association for every
frame, then Table I for every live stream with its covariance) -> microseconds per 32-ms step.
Peer, measured in the same run: the same pair-cross-point RANSAC + refinement written in plain
numpy (tools/mapping_peer.py), on the same 11 windows per step; and soundmap's C++ triangulator
on those windows called one by one from Python, for a like-for-like ratio.

    PYTHONPATH=python python tools/bench_mapping.py [--steps 200]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from mapping_peer import triangulate as peer_triangulate  # noqa: E402
from soundmap import _core  # noqa: E402
from soundmap.config import TriangulationConfig  # noqa: E402
from soundmap.mapping import SoundMapper, triangulation_params  # noqa: E402
from soundmap.mapping_scenes import Path as RobotPath  # noqa: E402
from soundmap.mapping_scenes import Source, make_scene  # noqa: E402

# 11 loudspeakers spread over the paper's 18 x 10 m room (x in [-9, 9], y in [-5, 5]).
SPEAKERS = [
    Source(-7.5, -3.5, "classical"), Source(-5.0, 3.8, "female"), Source(-2.5, -4.0, "male"),
    Source(0.0, 4.2, "birdsong_a"), Source(2.0, -3.2, "duck"), Source(4.0, 3.5, "birdsong_b"),
    Source(6.0, -4.2, "boiling_water"), Source(7.8, 2.0, "cicada"), Source(-8.0, 1.5, "pour"),
    Source(3.0, 0.8, "running_water"), Source(-3.5, -0.9, "dog"),
]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=200, help="steps timed for the peer (slow)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    path = RobotPath(-8.0, 0.0, 8.0, wobble=0.5)
    scene = make_scene(SPEAKERS, path, seed=args.seed, miss_rate=0.0)
    n_frames = len(scene.t)

    # soundmap: the whole map (association + triangulation of every live stream), C++ loop.
    mapper = SoundMapper()
    t0 = time.perf_counter()
    mapper.run(scene.t, scene.poses, scene.frame, scene.azimuth_deg, scene.labels)
    sm_step = (time.perf_counter() - t0) / n_frames
    live = len(mapper.snapshot().sources)

    # The same 11 windows per step (true association), for the peer and the one-by-one core.
    tri = _core.RansacTriangulator(triangulation_params(TriangulationConfig()))
    window = int(round(2.0 / 0.032)) + 1
    steps = np.linspace(window, n_frames - 1, min(args.steps, n_frames - window)).astype(int)
    windows = []
    for f in steps:
        for k, s in enumerate(SPEAKERS):
            sel = (scene.truth == k) & (scene.frame > f - window) & (scene.frame <= f)
            fr = scene.frame[sel]
            x, y, th = scene.poses[fr, 0], scene.poses[fr, 1], scene.poses[fr, 2]
            phi = np.angle(np.exp(1j * (th + np.radians(scene.azimuth_deg[sel]))))
            windows.append((x, y, phi, np.array([s.x, s.y])))
    t0 = time.perf_counter()
    core_est = [tri.estimate(x, y, p, 1) for x, y, p, _ in windows]
    core_step = (time.perf_counter() - t0) / len(steps)
    t0 = time.perf_counter()
    peer_est = [peer_triangulate(x, y, p) for x, y, p, _ in windows]
    peer_step = (time.perf_counter() - t0) / len(steps)

    agree = [
        np.hypot(*(c.position - p[0]))
        for c, p in zip(core_est, peer_est, strict=True)
        if c.kind == "position" and p is not None
    ]
    n_pos = sum(c.kind == "position" for c in core_est)
    print(f"scene: 11 sources, {n_frames} frames of 32 ms, {len(scene.frame)} observations; "
          f"live sources on the map at the end: {live}")
    print(f"soundmap SoundMapper.run (association + Table I for every stream): "
          f"{sm_step * 1e6:8.1f} us/step")
    print(f"soundmap RansacTriangulator, 11 windows/step called from Python: "
          f"{core_step * 1e6:8.1f} us/step")
    print(f"peer (numpy, same algorithm), 11 windows/step:                  "
          f"{peer_step * 1e6:8.1f} us/step")
    print(f"ratio peer / soundmap triangulator: {peer_step / core_step:6.1f}x ; "
          f"peer / soundmap full step: {peer_step / sm_step:6.1f}x")
    print(f"positions: {n_pos}/{len(core_est)} windows; soundmap vs peer position difference "
          f"median {np.median(agree) * 1000:.1f} mm (same algorithm, different random starts)")


if __name__ == "__main__":
    main()
