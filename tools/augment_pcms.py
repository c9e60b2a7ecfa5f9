"""Issue #16 check 3: each training augmentation (soundmap.augment) measured for the clean
PCMs models (`data prepare`'s default.pcms settings plus that augmentation).

- ``select`` (the choice): on the library's *train* split only, a k-fold over its source
  files (per class, sources longest first, round-robin into --folds folds; a class with too
  little audio in the other folds is left out of that fold, as in tools/kfold_pcms.py): each
  variant trains on the other folds (its decision calibrated inside training, as always) and
  scores the fold's clean 64-ms frames. The benchmark is never read.
- ``benchmark`` (measured once, after the choice): each variant trains on the whole train
  split and is scored on the frozen benchmark version(s) (soundmap.benchmark, checksums
  checked first).

Per variant: top-1 (nearest model, no rejection), correct / wrong / unknown with the
calibrated decision, clip majority (top-1 votes over a clip's frames).

    .venv/bin/python tools/augment_pcms.py select [--folds 3] [--json out.json]
    .venv/bin/python tools/augment_pcms.py benchmark --version v1 --version v2 [--only NAME ...]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

COPIES = 2  # perturbed copies of every training signal per variant (unless it says)
# name -> PcmsConfig fields (besides augment_copies); the ranges of issue #16
VARIANTS: dict[str, dict[str, float]] = {
    "none": {},
    "gain +-6 dB": {"augment_gain_db": 6.0},
    "tilt +-6 dB/oct": {"augment_tilt_db_per_octave": 6.0},
    "random EQ +-6 dB": {"augment_eq_db": 6.0},
    "pitch +-2 st": {"augment_pitch_semitones": 2.0},
    "stretch +-15 %": {"augment_stretch": 0.15},
    "noise 0-20 dB SNR": {"augment_noise_min_snr_db": 0.0, "augment_noise_max_snr_db": 20.0},
    # second round, around the first round's only candidate (stretch: more correct frames)
    "stretch +-15 %, 1 copy": {"augment_stretch": 0.15, "augment_copies": 1},
    "stretch +-8 %": {"augment_stretch": 0.08},
    "stretch +-15 % + gain": {"augment_stretch": 0.15, "augment_gain_db": 6.0},
    # the room simulation that exists today (pcms.room_noise_copy: a decaying-noise reverb,
    # RT60 0.15-0.4 s, and 10-25 dB SNR white noise), one copy of every training signal
    "room copy (multi_condition 1)": {"multi_condition": 1, "augment_copies": 0},
}


@dataclass
class Score:
    """Frame and clip counts of one variant (pooled over folds or clips)."""

    frames: int = 0
    top1: int = 0
    correct: int = 0
    wrong: int = 0
    clips: int = 0
    clip_top1: int = 0

    def add(self, ev, models) -> None:
        truth = ev._truth_model()  # each frame's class as a model index (-2: no model)
        self.frames += len(truth)
        self.top1 += int((ev.nearest == truth).sum())
        self.correct += int((ev.predicted == truth).sum())
        self.wrong += int(((ev.predicted >= 0) & (ev.predicted != truth)).sum())
        for k in range(len(ev.clip_class)):
            sel = ev.clip == k
            self.clips += 1
            if sel.any():
                votes = np.bincount(ev.nearest[sel], minlength=len(models.labels))
                self.clip_top1 += int(np.argmax(votes) == truth[sel][0])

    def row(self) -> dict[str, float]:
        n, m = max(self.frames, 1), max(self.clips, 1)
        return {"top1": self.top1 / n, "correct": self.correct / n, "wrong": self.wrong / n,
                "unknown": 1 - (self.correct + self.wrong) / n, "clip_majority": self.clip_top1 / m,
                "frames": self.frames, "clips": self.clips}


def config(name: str):
    from soundmap.config import PcmsConfig

    fields = {"augment_copies": COPIES if VARIANTS[name] else 0, **VARIANTS[name]}
    return dataclasses.replace(PcmsConfig(), **fields)


def _train_clips() -> tuple[dict[str, list[tuple[str, np.ndarray]]], dict[str, dict[str, int]]]:
    """{class: [(source, samples)]} of the train split, and the source lengths (samples)."""
    import soundfile as sf

    from soundmap import library

    root = library.library_root()
    clips: dict[str, list[tuple[str, np.ndarray]]] = {c: [] for c in library.classes()}
    length: dict[str, dict[str, int]] = {c: {} for c in library.classes()}
    for c in library.manifest()["clips"]:
        if c["split"] != "train":
            continue
        x, _ = sf.read(str(root / c["file"]), dtype="float32")
        clips[c["class"]].append((c["source"], x))
        length[c["class"]][c["source"]] = length[c["class"]].get(c["source"], 0) + len(x)
    return clips, length


def select(folds: int) -> dict[str, dict]:
    from soundmap.config import PcmsConfig
    from soundmap.pcms import PcmsModelSet, evaluate, frame_spectra, spectrum_level_db

    clips, length = _train_clips()
    fold = {c: {s: i % folds for i, s in enumerate(sorted(v, key=lambda s: (-v[s], s)))}
            for c, v in length.items()}
    floor = PcmsConfig().silence_floor_db
    min_frames = 2 * PcmsConfig().clusters

    def loud(x: np.ndarray) -> int:
        sp = frame_spectra(x)
        return int(np.sum(spectrum_level_db(sp) > floor)) if len(sp) else 0

    out = {}
    for name in VARIANTS:
        cfg, score, left_out, t0 = config(name), Score(), [], time.perf_counter()
        for f in range(folds):
            train = {c: [x for s, x in v if fold[c][s] != f] for c, v in clips.items()}
            groups = {c: [s for s, _ in v if fold[c][s] != f] for c, v in clips.items()}
            test = {c: [x for s, x in v if fold[c][s] == f] for c, v in clips.items()}
            for c in [c for c, v in train.items() if sum(loud(x) for x in v) < min_frames]:
                left_out.append(f"{c} ({f + 1})")
                train.pop(c), groups.pop(c), test.pop(c)
            models = PcmsModelSet.train(train, cfg, groups=groups)
            score.add(evaluate(models, {c: v for c, v in test.items() if v}), models)
        out[name] = {**score.row(), "left_out": left_out}
        print(f"{name:<20} {_fmt(out[name])}  ({time.perf_counter() - t0:.0f} s)", flush=True)
    return out


def measure(versions: list[str], names: list[str]) -> dict[str, dict]:
    import soundfile as sf

    from soundmap import benchmark, library
    from soundmap.pcms import PcmsModelSet, evaluate

    # exactly what `data prepare` trains on, in its order (so "none" is default.pcms)
    train = {c: [sf.read(str(f), dtype="float32")[0] for f in library.clips(c, "train")]
             for c in library.classes()}
    groups = {c: library.sources(c, "train") for c in library.classes()}
    sets = {v: benchmark.load_clips(benchmark.load(v)) for v in versions}
    out: dict[str, dict] = {}
    for name in names:
        models = PcmsModelSet.train(train, config(name), groups=groups)
        for v, data in sets.items():
            score = Score()
            score.add(evaluate(models, data), models)
            out.setdefault(v, {})[name] = score.row()
            print(f"{v} {name:<20} {_fmt(out[v][name])}", flush=True)
    return out


def _fmt(r: dict) -> str:
    return (f"top-1 {100 * r['top1']:5.1f} %  correct {100 * r['correct']:5.1f}  wrong "
            f"{100 * r['wrong']:4.1f}  unknown {100 * r['unknown']:5.1f}  clip "
            f"{100 * r['clip_majority']:5.1f} %  ({r['frames']} frames, {r['clips']} clips)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("mode", choices=("select", "benchmark"))
    ap.add_argument("--folds", type=int, default=3)
    ap.add_argument("--version", action="append", default=[],
                    help="benchmark version(s) to score (benchmark mode; default: the newest)")
    ap.add_argument("--only", action="append", default=[], choices=list(VARIANTS),
                    help="variants to run (default: all)")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    from soundmap import library

    library.prepare(verbose=False)
    if args.only:
        for k in list(VARIANTS):
            if k not in args.only and k != "none":
                VARIANTS.pop(k)
    if args.mode == "select":
        if args.folds < 2:
            raise SystemExit("--folds must be >= 2")
        res = select(args.folds)
    else:
        res = measure(args.version or ["latest"], list(VARIANTS))
    if args.json:
        args.json.write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
