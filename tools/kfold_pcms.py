"""Issue #16 acceptance 4: PCMs across recordings, a k-fold over source files.

Every source recording of the built-in library (train and test splits alike) is held out once:
per class the sources, ordered by length (longest first, ties by key), go round-robin into
--folds folds. Each fold trains models with --recipe (clean: `data prepare`'s default.pcms
settings; the decision is calibrated inside training on held-out *training* sources, as
always) on the other folds' recordings and scores the fold's clean 64-ms frames:

- top-1: the nearest model is the right class (no rejection);
- correct / wrong / unknown: with the calibrated decision;
- clip majority: the most frequent nearest model over a clip's frames.

Printed per class and overall (frames pooled over the folds). Targets: top-1 >= 70 % per frame,
>= 85 % per clip.

    .venv/bin/python tools/kfold_pcms.py [--folds 3] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np


def folds_by_source(k: int) -> dict[str, dict[str, int]]:
    """{class: {source key: fold}}: per class the sources longest first, round-robin."""
    from soundmap import library

    length: dict[tuple[str, str], float] = {}
    for c in library.manifest()["clips"]:
        key = (c["class"], c["source"])
        length[key] = length.get(key, 0.0) + c["seconds"]
    out: dict[str, dict[str, int]] = {}
    for label in library.classes():
        keys = sorted((s for (c, s) in length if c == label),
                      key=lambda s: (-length[(label, s)], s))
        out[label] = {s: i % k for i, s in enumerate(keys)}
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--folds", type=int, default=3)
    ap.add_argument("--json", type=Path, help="write the per-class rates as JSON")
    args = ap.parse_args()
    if args.folds < 2:
        raise SystemExit("--folds must be >= 2")
    import soundfile as sf

    from soundmap import library
    from soundmap.config import PcmsConfig
    from soundmap.pcms import PcmsModelSet, evaluate, frame_spectra, spectrum_level_db

    library.prepare(verbose=False)
    root = library.library_root()
    fold = folds_by_source(args.folds)
    clips: dict[str, list[tuple[str, np.ndarray]]] = {c: [] for c in library.classes()}
    for c in library.manifest()["clips"]:
        x, _ = sf.read(str(root / c["file"]), dtype="float32")
        clips[c["class"]].append((c["source"], x))
    per: dict[str, dict[str, int]] = {c: {"frames": 0, "top1": 0, "correct": 0, "wrong": 0,
                                         "clips": 0, "clip_top1": 0} for c in clips}
    cfg = PcmsConfig()

    def loud_frames(x: np.ndarray) -> int:
        sp = frame_spectra(x)
        return int(np.sum(spectrum_level_db(sp) > cfg.silence_floor_db)) if len(sp) else 0

    skipped: list[str] = []
    t0 = time.perf_counter()
    for f in range(args.folds):
        train = {c: [x for s, x in v if fold[c][s] != f] for c, v in clips.items()}
        groups = {c: [s for s, _ in v if fold[c][s] != f] for c, v in clips.items()}
        test = {c: [x for s, x in v if fold[c][s] == f] for c, v in clips.items()}
        # a class whose training folds hold fewer loud frames than K codewords (a 0.3-s duck
        # left alone) cannot be modelled in this fold: it is neither trained nor scored here
        short = [c for c, v in train.items() if sum(loud_frames(x) for x in v) < 2 * cfg.clusters]
        for c in short:
            skipped.append(f"{c} (fold {f + 1})")
            train.pop(c), groups.pop(c), test.pop(c)
        test = {c: v for c, v in test.items() if v}
        models = PcmsModelSet.train(train, cfg, groups=groups)
        ev = evaluate(models, test)
        idx = {n: i for i, n in enumerate(models.labels)}
        for ci, c in enumerate(ev.classes):
            sel = ev.truth == ci
            want = idx[c]
            p = per[c]
            p["frames"] += int(sel.sum())
            p["top1"] += int((ev.nearest[sel] == want).sum())
            p["correct"] += int((ev.predicted[sel] == want).sum())
            p["wrong"] += int(((ev.predicted[sel] >= 0) & (ev.predicted[sel] != want)).sum())
        for k, ci in enumerate(ev.clip_class):
            sel = ev.clip == k
            c = ev.classes[ci]
            per[c]["clips"] += 1
            if sel.any():
                votes = np.bincount(ev.nearest[sel], minlength=len(models.labels))
                per[c]["clip_top1"] += int(np.argmax(votes) == idx[c])
        print(f"fold {f + 1}/{args.folds}: {sum(len(v) for v in test.values())} clips scored "
              f"({time.perf_counter() - t0:.0f} s)", flush=True)
    print(f"\n{'class':<16} {'frames':>7} {'top-1':>7} {'correct':>8} {'wrong':>7} "
          f"{'clips':>6} {'clip top-1':>10}")
    tot = {k: 0 for k in next(iter(per.values()))}
    for c, p in per.items():
        for k in tot:
            tot[k] += p[k]
        n, m = max(p["frames"], 1), max(p["clips"], 1)
        print(f"{c:<16} {p['frames']:>7} {100 * p['top1'] / n:>6.1f}% "
              f"{100 * p['correct'] / n:>7.1f}% {100 * p['wrong'] / n:>6.1f}% {p['clips']:>6} "
              f"{100 * p['clip_top1'] / m:>9.1f}%")
    n, m = max(tot["frames"], 1), max(tot["clips"], 1)
    print(f"{'all':<16} {tot['frames']:>7} {100 * tot['top1'] / n:>6.1f}% "
          f"{100 * tot['correct'] / n:>7.1f}% {100 * tot['wrong'] / n:>6.1f}% {tot['clips']:>6} "
          f"{100 * tot['clip_top1'] / m:>9.1f}%")
    scored = [p for p in per.values() if p["frames"]]
    macro = 100 * np.mean([p["top1"] / p["frames"] for p in scored])
    macro_clip = 100 * np.mean([p["clip_top1"] / p["clips"] for p in scored])
    print(f"{'class mean':<16} {'':>7} {macro:>6.1f}% {'':>8} {'':>7} {'':>6} {macro_clip:>9.1f}%")
    if skipped:
        print(f"not scored (too little training audio in the other folds): {', '.join(skipped)}")
    print(f"targets: top-1 >= 70 % per frame ({100 * tot['top1'] / n:.1f} % pooled, "
          f"{macro:.1f} % class mean), >= 85 % per clip "
          f"({100 * tot['clip_top1'] / m:.1f} % pooled, {macro_clip:.1f} % class mean)")
    if args.json:
        args.json.write_text(json.dumps({"folds": args.folds, "classes": per, "all": tot,
                                         "skipped": skipped}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
