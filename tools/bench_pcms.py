"""Benchmark: PCMs identification (soundmap, C++) vs the baselines a user would try first
(MFCC + per-class GMM, MFCC + k-NN from scikit-learn) and a generic learner on another
representation (64 level-free log-mel bands + a 256-128 MLP, scikit-learn), on the same
held-out 64-ms frames of the built-in library, measured in the same run. Prints accuracy,
per-frame identification time, training time and the ratios.

    PYTHONPATH=python python tools/bench_pcms.py
"""

from __future__ import annotations

import time

import numpy as np
import soundfile as sf
from scipy.fft import dct

from soundmap import library, pcms


def _frames(split: str, floor: float
            ) -> tuple[np.ndarray, np.ndarray, list[list[np.ndarray]], np.ndarray]:
    """Every 64-ms frame above the silence floor of a library split: (complex spectra, class
    index, the signals per class, clip index) per frame; also tools/ceiling_pcms.py's frames."""
    spec, lab, sigs, clip = [], [], [], []
    for i, c in enumerate(library.classes()):
        xs = [sf.read(str(p), dtype="float32")[0] for p in library.clips(c, split)]
        sigs.append(xs)
        for x in xs:
            s = pcms.frame_spectra(x)
            s = s[pcms.spectrum_level_db(s) > floor]
            clip.append(np.full(len(s), len(clip)))
            spec.append(s)
            lab.append(np.full(len(s), i))
    return np.concatenate(spec), np.concatenate(lab), sigs, np.concatenate(clip)


def mel_filterbank(n_mels: int = 40, fs: int = 16000, n_fft: int = 1024) -> np.ndarray:
    def mel(f):
        return 2595 * np.log10(1 + f / 700)

    def imel(m):
        return 700 * (10 ** (m / 2595) - 1)

    pts = imel(np.linspace(mel(50), mel(fs / 2), n_mels + 2))
    f = np.fft.rfftfreq(n_fft, 1 / fs)
    fb = np.zeros((n_mels, len(f)))
    for i in range(n_mels):
        lo, c, hi = pts[i:i + 3]
        fb[i] = np.clip(np.minimum((f - lo) / (c - lo), (hi - f) / (hi - c)), 0, None)
    return fb


def mfcc(spec: np.ndarray, fb: np.ndarray) -> np.ndarray:
    return dct(np.log(np.abs(spec) ** 2 @ fb.T + 1e-10), type=2, norm="ortho", axis=1)[:, 1:14]


def log_mel(spec: np.ndarray, fb: np.ndarray) -> np.ndarray:
    """Log mel energies with the frame's mean removed (level-free, as PCMs' peak-referenced
    bits are): the generic learner's input."""
    e = np.log(np.abs(spec).astype(np.float64) ** 2 @ fb.T + 1e-10)
    return e - e.mean(axis=1, keepdims=True)


def _timed(fn, repeat: int = 3) -> tuple[float, object]:
    best, out = np.inf, None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def main() -> None:
    from sklearn.mixture import GaussianMixture
    from sklearn.neighbors import KNeighborsClassifier
    from sklearn.neural_network import MLPClassifier
    from sklearn.preprocessing import StandardScaler

    library.prepare(verbose=False)
    cfg = pcms.PcmsConfig()
    tr_spec, tr_y, tr_sigs, _ = _frames("train", cfg.silence_floor_db)
    te_spec, te_y, _, _ = _frames("test", cfg.silence_floor_db)
    n = len(te_spec)
    print(f"frames: {len(tr_spec)} train, {n} held-out test (16 classes, 64 ms each)")

    # soundmap PCMs, trained on the same clean frames as the baselines (multi_condition = 0),
    # its decision calibrated on source files held out of the train split (as the defaults)
    import dataclasses

    train_data = dict(zip(library.classes(), tr_sigs, strict=True))
    groups = {c: library.sources(c, "train") for c in library.classes()}
    clean_cfg = dataclasses.replace(cfg, multi_condition=0)
    t_train, models = _timed(lambda: pcms.PcmsModelSet.train(train_data, clean_cfg, groups),
                             repeat=1)
    mags = np.abs(te_spec).astype(np.float32)
    t_id, (model, nearest, _, _) = _timed(lambda: models.identify_arrays(mags))
    pc_raw = float(np.mean(nearest == te_y))
    pc_ok = float(np.mean(model == te_y))
    pc_wrong = float(np.mean((model >= 0) & (model != te_y)))
    one = te_spec[0]
    reps = 2000
    t = time.perf_counter()
    for _ in range(reps):
        models.identify(one)
    t_single = (time.perf_counter() - t) / reps
    t_cpp = min(models._impl.time_identify(mags, 3) for _ in range(3))

    # baselines on MFCC of the same frames
    fb = mel_filterbank()
    t_feat, (ftr, fte) = _timed(lambda: (mfcc(tr_spec, fb), mfcc(te_spec, fb)), repeat=1)
    sc = StandardScaler().fit(ftr)
    ftr_s, fte_s = sc.transform(ftr), sc.transform(fte)

    def fit_gmm():
        return [GaussianMixture(15, covariance_type="diag", random_state=0,
                                max_iter=100).fit(ftr_s[tr_y == c]) for c in range(16)]

    t_gmm_train, gmms = _timed(fit_gmm, repeat=1)
    t_gmm_id, ll = _timed(lambda: np.stack([g.score_samples(fte_s) for g in gmms], 1))
    gmm_acc = float(np.mean(np.argmax(ll, 1) == te_y))
    t_knn_train, knn = _timed(lambda: KNeighborsClassifier(5).fit(ftr_s, tr_y), repeat=1)
    t_knn_id, kp = _timed(lambda: knn.predict(fte_s), repeat=1)
    knn_acc = float(np.mean(kp == te_y))
    feat_per = t_feat / (len(tr_spec) + n)
    # a generic learner on another representation: 64 log-mel bands, two hidden layers
    fb64 = mel_filterbank(64)
    t_lm, (ltr, lte) = _timed(lambda: (log_mel(tr_spec, fb64), log_mel(te_spec, fb64)), repeat=1)
    lsc = StandardScaler().fit(ltr)
    ltr_s, lte_s = lsc.transform(ltr), lsc.transform(lte)
    t_mlp_train, mlp = _timed(lambda: MLPClassifier((256, 128), max_iter=200, early_stopping=True,
                                                    random_state=0).fit(ltr_s, tr_y), repeat=1)
    t_mlp_id, mp = _timed(lambda: mlp.predict(lte_s))
    mlp_acc = float(np.mean(mp == te_y))
    lm_per = t_lm / (len(tr_spec) + n)

    us = 1e6
    rows = [
        ("soundmap PCMs (C++, batch, clean)", pc_raw, t_id / n * us, t_train),
        ("MFCC + GMM (15 diag, sklearn)", gmm_acc, (t_gmm_id / n + feat_per) * us, t_gmm_train),
        ("MFCC + 5-NN (sklearn)", knn_acc, (t_knn_id / n + feat_per) * us, t_knn_train),
        ("log-mel 64 + MLP 256-128 (sklearn)", mlp_acc, (t_mlp_id / n + lm_per) * us,
         t_mlp_train),
    ]
    print(f"\n{'method':36s} {'top-1 acc':>9s} {'us/frame':>9s} {'train s':>8s}")
    for name, acc, per, tr in rows:
        print(f"{name:36s} {100 * acc:8.1f}% {per:9.2f} {tr:8.2f}")
    print(f"\nsoundmap PCMs identify(), one frame at a time, timed in C++: {t_cpp * us:.2f} "
          f"us/frame (target <= 20 us for 16 models x 15 codewords)")
    print(f"soundmap PCMs identify() called from Python per frame: {t_single * us:.2f} us/frame "
          "(numpy checks + binding overhead)")
    print(f"soundmap PCMs (clean-trained) with its unknown decision: correct {100 * pc_ok:.1f}%, "
          f"wrong {100 * pc_wrong:.1f}%, unknown {100 * (1 - pc_ok - pc_wrong):.1f}%")
    mc_cfg = dataclasses.replace(cfg, multi_condition=1)
    t_mc, mc = _timed(lambda: pcms.PcmsModelSet.train(train_data, mc_cfg, groups), repeat=1)
    m2, n2, _, _ = mc.identify_arrays(mags)
    ok2, wr2 = float(np.mean(m2 == te_y)), float(np.mean((m2 >= 0) & (m2 != te_y)))
    print(f"soundmap PCMs multi-condition (1 room/noise copy per clip, not the default; "
          f"trains in {t_mc:.2f} s): top-1 {100 * np.mean(n2 == te_y):.1f}%, correct "
          f"{100 * ok2:.1f}%, wrong {100 * wr2:.1f}%, unknown {100 * (1 - ok2 - wr2):.1f}%")
    print("\nratios (baseline / soundmap):")
    for name, acc, per, tr in rows[1:]:
        print(f"  {name:34s} time/frame x{per / rows[0][2]:.1f}, training time "
              f"x{tr / rows[0][3]:.2f}, accuracy {100 * acc:.1f}% vs {100 * pc_raw:.1f}% "
              f"({acc - pc_raw:+.3f})")


if __name__ == "__main__":
    main()
