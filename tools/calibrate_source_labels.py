"""Choose the source map's label posterior (SourceMapParams temperature, unknown_margin,
excess_cap, min_probability) on rooms that play the library's TRAINING clips, never the demo's
test clips.

Each room is a random shoebox of soundmap.room_training (3-8 loudspeakers of distinct classes,
reverberation, pink noise, the robot driving a loop) under a seed that model training does not
use. The whole chain runs once per room (true poses); soundmap.pipeline.remap then re-maps the
recorded detections, with every frame's distances to every PCMs model, under each setting of the
grid. Two readings per setting:
- closed set: the labels of the map sources matched to loudspeakers (soundmap.evaluate's
  map_sources rule) and of every time step's estimate (map_recognition);
- open set: the same rooms with the model of one loudspeaker's class struck out (its distances
  removed), so "unknown" is the right answer for that loudspeaker and any class is wrong.
The chosen setting has the most correct closed-set estimate labels with closed-set wrong <=
--max-wrong and open-set wrong <= --max-open-wrong. The script says whether the shipped defaults
are that setting.

    .venv/bin/python tools/calibrate_source_labels.py [--rooms 8] [--seconds 60]
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import multiprocessing as mp
import pickle
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from calibration_rooms import add_room_arguments, run_rooms  # noqa: E402
from soundmap.config import Config  # noqa: E402

TEMPERATURES = (16.0, 32.0, 64.0)
MARGINS = (2.0, 3.0, 4.0)  # unknown_margin, nats above each frame's nearest model
CAPS = (4.0, 6.0, 8.0)  # excess_cap, nats
PROBABILITIES = (0.6, 0.9)
_RUNS: list = []  # the rooms, shared with the pool's workers by fork


def _strike(rec, labels: list[str], gone: str):
    """The run as if the model `gone` did not exist: its distance column removed, frame labels
    of that class read 'unknown'."""
    k = labels.index(gone)
    out = dataclasses.replace(rec, observations=[
        dataclasses.replace(o, label="unknown" if o.label == gone else o.label,
                            distances=None if o.distances is None else
                            np.delete(np.asarray(o.distances), k))
        for o in rec.observations])
    return out, [c for c in labels if c != gone]


def _setting(values: tuple[float, float, float, float]) -> Config:
    cfg = Config()
    sm = cfg.source_map
    sm.temperature, sm.unknown_margin, sm.excess_cap, sm.min_probability = values
    return cfg


def _score_setting(values):
    return values, _score(_RUNS, _setting(values))


def _score(runs, cfg: Config) -> dict[str, np.ndarray]:
    from soundmap.evaluate import evaluate
    from soundmap.pipeline import remap

    est = np.zeros(3)
    src = np.zeros(3)
    open_est = np.zeros(3)
    for rec, speakers, labels, struck in runs:
        m = evaluate(remap(rec, cfg, labels), speakers)
        for s in m.speakers:
            est += np.array([s.map_correct, s.map_wrong, s.map_unknown]) * s.map_estimates
        lab = m.map_sources["labels"]
        src += [lab["correct"], lab["wrong"], lab["unknown"]]
        # Open set: the struck speaker's estimates are right only as 'unknown'.
        srec, slabels, gone_id = struck
        ms = evaluate(remap(srec, cfg, slabels), speakers)
        for s in ms.speakers:
            if s.id == gone_id:
                open_est += np.array([s.map_unknown, s.map_wrong + s.map_correct, 0.0]) * \
                    s.map_estimates
    return {"estimates": est / max(est.sum(), 1), "sources": src,
            "open": open_est / max(open_est.sum(), 1)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    add_room_arguments(ap)
    ap.add_argument("--max-wrong", type=float, default=0.05,
                    help="wrong-label bound of the chosen setting, 0-1 (default 0.05)")
    ap.add_argument("--max-open-wrong", type=float, default=0.25,
                    help="open-set wrong bound, 0-1 (default 0.25: PCMs often finds a consistent "
                    "nearest other class, e.g. another bird, for a class it has no model of)")
    ap.add_argument("--cache", type=Path, help="pickle of the rooms' runs (made if missing)")
    args = ap.parse_args()

    from soundmap import library

    if args.cache and args.cache.is_file():
        raw = pickle.loads(args.cache.read_bytes())
    else:
        raw = run_rooms(args.rooms, args.seed, args.seconds, args.workers, args.protocol,
                        args.cache.with_suffix('.pcms') if getattr(args, 'cache', None) else None)
        if args.cache:
            args.cache.write_bytes(pickle.dumps(raw))
    runs = []
    for rec, speakers, labels in raw:
        gone = speakers[0]
        srec, slabels = _strike(rec, labels, gone.label)
        runs.append((rec, speakers, labels, (srec, slabels, gone.id)))
    n_spk = sum(len(s) for _, s, _ in raw)
    print(f"\n{len(raw)} rooms of {args.seconds:.0f} s, {n_spk} loudspeakers of "
          f"{len(library.classes())} classes (training clips), seed {args.seed}")
    print(" temp  margin  cap  p_min   estimates c/w/u %      open-set c/w %   sources c/w/u")
    _RUNS[:] = runs
    grid = list(itertools.product(TEMPERATURES, MARGINS, CAPS, PROBABILITIES))
    best = None
    with mp.get_context("fork").Pool(args.workers) as pool:
        for values, r in pool.imap(_score_setting, grid):
            e, o, s = r["estimates"], r["open"], r["sources"]
            ok = e[1] <= args.max_wrong and o[1] <= args.max_open_wrong
            print(f"{values[0]:5.0f}  {values[1]:6.1f} {values[2]:4.1f}  {values[3]:5.2f}   "
                  + " ".join(f"{100 * v:5.1f}" for v in e) + "    "
                  + " ".join(f"{100 * v:5.1f}" for v in o[:2]) + "     "
                  + " ".join(f"{int(v):3d}" for v in s) + ("" if ok else "   (wrong)"),
                  flush=True)
            if ok and (best is None or e[0] > best[0]):
                best = (e[0], *values)
    sm = Config().source_map
    shipped = (sm.temperature, sm.unknown_margin, sm.excess_cap, sm.min_probability)
    if best is None:
        print(f"\nno setting keeps wrong <= {100 * args.max_wrong:.0f} %")
        return 1
    print(f"\nchosen: temperature = {best[1]}, unknown_margin = {best[2]}, excess_cap = "
          f"{best[3]}, min_probability = {best[4]}; shipped defaults {shipped}: "
          f"{'the same' if shipped == best[1:] else 'DIFFERENT'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
