"""Issue #19 acceptance 4: room training at set-up (soundmap.room_training.collect, what
`soundmap data prepare` runs for the room-condition models) serial against 2 local workers of
the executor abstraction (soundmap.executors.LocalExecutor), in the same run, on the library's
fit clips as set-up uses them; checks that every variant gives the same frames.

    nice .venv/bin/python tools/bench_room_training.py [--scenes 4] [--workers 2] [--dask]

--scenes 24 is set-up's count (about 8 s per room and core). --dask adds a LocalCluster of
--workers workers.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", type=int, default=4)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--dask", action="store_true")
    a = ap.parse_args()

    import soundfile as sf

    from soundmap import library, room_training
    from soundmap.executors import DaskExecutor, LocalExecutor
    from soundmap.pcms import split_by_source
    from soundmap.room_training import room_models_config

    cfg = room_models_config()
    clips = {c: [sf.read(str(f), dtype="float32")[0] for f in library.clips(c, "train")]
             for c in library.classes()}
    groups = {c: library.sources(c, "train") for c in library.classes()}
    fit, _ = split_by_source(clips, groups)

    def timed(label: str, **kw):
        t0 = time.perf_counter()
        frames = room_training.collect(fit, a.scenes, cfg.seed, cfg.silence_floor_db, **kw)
        dt = time.perf_counter() - t0
        n = sum(len(v) for v in frames.values())
        print(f"{label:44s} {dt:7.1f} s  ({n} frames, {dt / a.scenes:.1f} s/room)", flush=True)
        return frames, dt

    runs = {}
    runs["serial"] = timed("serial (workers=1)", workers=1)
    with LocalExecutor(a.workers) as ex:
        runs["local"] = timed(f"LocalExecutor, {a.workers} workers", executor=ex)
    runs["fork"] = timed(f"built-in fork pool, workers={a.workers} (default)", workers=a.workers)
    if a.dask:
        with DaskExecutor(None, a.workers) as ex:
            runs["dask"] = timed(f"DaskExecutor LocalCluster, {a.workers} workers", executor=ex)
    ref = runs["serial"][0]
    same = {k: sorted(f) == sorted(ref) and all(np.array_equal(f[c], ref[c]) for c in ref)
            for k, (f, _) in runs.items()}
    base = runs["serial"][1]
    print(f"\n{a.scenes} rooms: serial {base:.1f} s; " + "; ".join(
        f"{k} {dt:.1f} s ({base / dt:.2f}x)" for k, (_, dt) in runs.items() if k != "serial"))
    print("frames identical to serial: " + ", ".join(f"{k} {v}" for k, v in same.items()))
    return 0 if all(same.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
