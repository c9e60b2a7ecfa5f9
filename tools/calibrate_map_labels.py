"""Choose the map's label rule (Table I-3; TriangulationConfig.label_min_votes and
label_vote_ratio) on rooms that play the library's TRAINING clips, never the demo's test clips.

Each room is a random shoebox of soundmap.room_training (3-8 loudspeakers of distinct classes,
reverberation, pink noise, the robot driving a loop) under a seed that model training does not
use. The whole chain runs once per room (simulator, DSBF > MLF > FBS, the room PCMs models,
streams, triangulation, true poses); then soundmap.pipeline.remap re-maps the recorded detections
under every rule of the grid and soundmap.evaluate scores the labels of the map's estimates
(``map_recognition``). The chosen rule has the most correct labels with the wrong rate, pooled
and averaged over speakers, at most --max-wrong. The script says whether the shipped defaults
are that rule.

    PYTHONPATH=python python tools/calibrate_map_labels.py [--rooms 8] [--seconds 60]
"""

from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from calibration_rooms import add_room_arguments, run_rooms  # noqa: E402
from soundmap.config import Config  # noqa: E402

VOTES = (1, 2, 3, 4)
RATIOS = (1.0, 1.5, 2.0, 2.5, 3.0)


def _score(runs, votes: int, ratio: float) -> tuple[np.ndarray, np.ndarray]:
    """Pooled and per-speaker-mean (correct, wrong, unknown) of the map labels."""
    from soundmap.evaluate import evaluate
    from soundmap.pipeline import remap

    cfg = Config()
    cfg.triangulation.label_min_votes, cfg.triangulation.label_vote_ratio = votes, ratio
    per_speaker = []
    for rec, speakers, _ in runs:
        m = evaluate(remap(rec, cfg), speakers)
        per_speaker += [(s.map_correct * s.map_estimates, s.map_wrong * s.map_estimates,
                         s.map_unknown * s.map_estimates) for s in m.speakers if s.map_estimates]
    c = np.asarray(per_speaker)
    return c.sum(0) / c.sum(), (c / c.sum(1, keepdims=True)).mean(0)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    add_room_arguments(ap)
    ap.add_argument("--max-wrong", type=float, default=0.05,
                    help="wrong-label bound of the chosen rule, 0-1 (default 0.05)")
    args = ap.parse_args()

    from soundmap import library

    runs = run_rooms(args.rooms, args.seed, args.seconds, args.workers, args.protocol,
                        args.cache.with_suffix('.pcms') if getattr(args, 'cache', None) else None)
    n_spk = sum(len(s) for _, s, _ in runs)
    print(f"\n{args.rooms} rooms of {args.seconds:.0f} s, {n_spk} loudspeakers of "
          f"{len(library.classes())} classes (training clips), seed {args.seed}")
    print("map labels correct / wrong / unknown %:")
    print(" min_votes  ratio      pooled               speaker mean")
    best = None
    for votes, ratio in itertools.product(VOTES, RATIOS):
        pooled, mean = _score(runs, votes, ratio)
        ok = pooled[1] <= args.max_wrong and mean[1] <= args.max_wrong
        print(f"{votes:>10}  {ratio:5.1f}   " + " ".join(f"{100 * v:5.1f}" for v in pooled)
              + "   " + " ".join(f"{100 * v:5.1f}" for v in mean) + ("" if ok else "   (wrong)"))
        if ok and (best is None or pooled[0] > best[0]):
            best = (pooled[0], votes, ratio)
    tri = Config().triangulation
    shipped = (tri.label_min_votes, tri.label_vote_ratio)
    if best is None:
        print(f"\nno rule keeps wrong <= {100 * args.max_wrong:.0f} %")
        return 1
    print(f"\nchosen: label_min_votes = {best[1]}, label_vote_ratio = {best[2]} "
          f"(most correct with wrong <= {100 * args.max_wrong:.0f} %); shipped defaults "
          f"{shipped[0]}, {shipped[1]}: {'the same' if shipped == best[1:] else 'DIFFERENT'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
