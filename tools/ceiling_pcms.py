"""Issue #16 check 3, its ceiling: what generic learners reach on the frames PCMs is scored on.

Ten scikit-learn learners (5-NN, logistic regression plain and class-balanced, a 256-128 MLP,
gradient-boosted trees; each on 13 MFCCs and on 64 level-free log-mel bands) are trained on
the library's train split and scored on its test split (the newest benchmark version's clips),
every clean 64-ms frame above the PCMs silence floor, as `pcms evaluate --benchmark` scores.
Prints each learner's top-1 per frame and clip majority (and, for those with probabilities,
the correct frames at <= 5 % wrong with the threshold picked on the test frames: an optimistic
bound), and per class the best any of them reached: a class no learner labels is out of
every method's reach with these recordings.

``--separated`` instead compares, on the demo's FBS-separated frames (paper-mapping, 60 s, the
library's test clips; soundmap.room_training.separated_frames), the shipped room-condition
PCMs models with the log-mel MLP trained on the same clean + room-training frames as
default-room.pcms (its 24 rooms, a few minutes; cached in --cache).

    .venv/bin/python tools/ceiling_pcms.py [--separated] [--cache out/ceiling_pcms]
"""

from __future__ import annotations

import argparse
import pickle
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import soundfile as sf

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_pcms import _frames, log_mel, mel_filterbank, mfcc  # noqa: E402


def learners(seed: int = 0) -> dict:
    from sklearn.ensemble import HistGradientBoostingClassifier
    from sklearn.linear_model import LogisticRegression
    from sklearn.neighbors import KNeighborsClassifier
    from sklearn.neural_network import MLPClassifier
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    return {
        "5-NN": make_pipeline(StandardScaler(), KNeighborsClassifier(5)),
        "logistic": make_pipeline(StandardScaler(), LogisticRegression(max_iter=2000)),
        "logistic balanced": make_pipeline(StandardScaler(), LogisticRegression(
            max_iter=2000, class_weight="balanced")),
        "MLP 256-128": make_pipeline(StandardScaler(), MLPClassifier(
            (256, 128), max_iter=200, early_stopping=True, random_state=seed)),
        "boosted trees": HistGradientBoostingClassifier(max_iter=300, random_state=seed),
    }


def features(spec: np.ndarray, kind: str) -> np.ndarray:
    return mfcc(spec, mel_filterbank(40)) if kind == "MFCC" else log_mel(spec, mel_filterbank(64))


def at_five_percent_wrong(proba: np.ndarray, truth: np.ndarray) -> str:
    """Correct frames when the lowest confidence threshold that keeps wrong labels <= 5 % is
    picked on these very frames: an optimistic reading (a real decision is calibrated on
    training data), what check 3's 'at <= 5 % wrong, >= 60 % correct' could at best be."""
    pred, conf = proba.argmax(1), proba.max(1)
    for th in np.linspace(0.0, 1.0, 201):
        kept = conf >= th
        if np.mean(kept & (pred != truth)) <= 0.05:
            return (f"at <= 5 % wrong (threshold {th:.3f} on these frames): correct "
                    f"{100 * np.mean(kept & (pred == truth)):.1f}%")
    return "never <= 5 % wrong"


def benchmark() -> int:
    from soundmap import library, pcms

    library.prepare(verbose=False)
    classes = library.classes()
    floor = pcms.PcmsConfig().silence_floor_db
    tr, ytr, _, _ = _frames("train", floor)
    te, yte, _, cte = _frames("test", floor)
    tr, te = np.abs(tr), np.abs(te)
    clips = sorted(set(cte.tolist()))
    from soundmap.io.library import library_root

    print(f"library {library_root()}: {len(ytr)} train frames, {len(yte)} test frames "
          f"in {len(clips)} clips")
    best = {c: 0.0 for c in classes}
    print(f"{'features':8s} {'learner':18s} {'top-1':>6s} {'clips':>6s} {'fit s':>6s}")
    for kind in ("MFCC", "log-mel"):
        ftr, fte = features(tr, kind), features(te, kind)
        for name, model in learners().items():
            t = time.perf_counter()
            pred = model.fit(ftr, ytr).predict(fte)
            fit_s = time.perf_counter() - t
            clip_ok = np.mean([np.bincount(pred[cte == k], minlength=len(classes)).argmax()
                               == yte[cte == k][0] for k in clips])
            line = (f"{kind:8s} {name:18s} {100 * np.mean(pred == yte):5.1f}% "
                    f"{100 * clip_ok:5.1f}% {fit_s:6.1f}")
            if hasattr(model, "predict_proba"):
                line += "  " + at_five_percent_wrong(model.predict_proba(fte), yte)
            print(line, flush=True)
            for i, c in enumerate(classes):
                if np.any(yte == i):
                    best[c] = max(best[c], float(np.mean(pred[yte == i] == i)))
    print("\nper class, the best top-1 of any learner (frames, clips):")
    for i, c in enumerate(classes):
        n_clips = len(set(cte[yte == i].tolist()))
        print(f"  {c:16s} {100 * best[c]:5.1f}%  ({int(np.sum(yte == i))} frames, {n_clips} clips)")
    return 0


def separated(cache: Path) -> int:
    from soundmap import library, room_training
    from soundmap.data import data_dir
    from soundmap.io.library import default_models_path, room_models_path
    from soundmap.pcms import PcmsModelSet

    cfg = room_training.room_models_config()
    classes = library.classes()
    store = cache / "separated_frames.pkl"
    if store.is_file():
        frames = pickle.loads(store.read_bytes())
    else:
        clips = {c: [sf.read(str(p), dtype="float32")[0] for p in library.clips(c, "train")]
                 for c in classes}
        room = room_training.collect(clips, cfg.room_scenes, cfg.seed, cfg.silence_floor_db)
        scene = tomllib.loads((data_dir() / "scenarios" / "paper-mapping.toml").read_text())
        test = room_training.separated_frames(scene)
        frames = {"room": room, "test": test}
        cache.mkdir(parents=True, exist_ok=True)
        store.write_bytes(pickle.dumps(frames))

    def stack(d: dict) -> tuple[np.ndarray, np.ndarray]:
        have = [c for c in classes if c in d]
        return (np.concatenate([d[c] for c in have]).astype(np.float32),
                np.concatenate([np.full(len(d[c]), classes.index(c)) for c in have]))

    xc, yc, _, _ = _frames("train", cfg.silence_floor_db)  # the clean frames
    xc = np.abs(xc)
    xr, yr = stack(frames["room"])
    xt, yt = stack(frames["test"])
    print(f"demo's separated frames: {len(yt)}; training: {len(yc)} clean + {len(yr)} room")

    def report(name: str, pred: np.ndarray) -> None:
        per = {classes[c]: 100 * np.mean(pred[yt == c] == c) for c in sorted(set(yt.tolist()))}
        print(f"  {name:44s} top-1 {100 * np.mean(pred == yt):5.1f}%  "
              + ", ".join(f"{c} {v:.0f}" for c, v in per.items()))

    for f in (room_models_path(), default_models_path()):
        m = PcmsModelSet.load(f)
        lab = list(m.labels)
        nearest = m.distances(xt).argmin(1)
        report(f"PCMs {f.name}", np.array([classes.index(lab[i]) for i in nearest]))
    mlp = learners()["MLP 256-128"]
    for name, x, y in (("clean", xc, yc), ("clean + room", np.concatenate([xc, xr]),
                                           np.concatenate([yc, yr]))):
        report(f"log-mel MLP 256-128 ({name})",
               mlp.fit(features(x, "log-mel"), y).predict(features(xt, "log-mel")))
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--separated", action="store_true",
                    help="the demo's FBS-separated frames instead of the clean benchmark frames")
    ap.add_argument("--cache", type=Path, default=Path("out/ceiling_pcms"),
                    help="where --separated keeps its frames (default out/ceiling_pcms)")
    args = ap.parse_args()
    return separated(args.cache) if args.separated else benchmark()


if __name__ == "__main__":
    sys.exit(main())
