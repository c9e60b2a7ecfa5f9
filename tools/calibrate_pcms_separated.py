"""Calibrate the room-condition PCMs models' decision for FBS-separated input (issue 3,
acceptance 3), using the TRAIN split only.

The library's train split is cut by source file (soundmap.pcms.split_by_source) into a fit part
and a validation part. Models with the room-condition settings (multi_condition = 1) are fit on
the fit part; two-source scenes made of validation clips are simulated in the paper room
(tools/eval_pcms_separated.simulate: pyroomacoustics, 15 dB SNR) and separated by
soundmap.frontend; on those separated frames the (unknown_scale, min_margin) pair with the most
correct frames subject to wrong <= --max-wrong is chosen (soundmap.pcms.calibrate_decision_frames)
and set on the room-condition models trained on the whole train split, which are written to -o.
The test split is never touched; evaluate the result with

    PYTHONPATH=python python tools/calibrate_pcms_separated.py
    PYTHONPATH=python python tools/eval_pcms_separated.py --models \\
        python/soundmap/data/models/default-separated.pcms
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import sys
from pathlib import Path

import numpy as np
import soundfile as sf

sys.path.insert(0, str(Path(__file__).resolve().parent))
import eval_pcms_separated as ev  # noqa: E402
from soundmap import library, pcms  # noqa: E402


def separated_frames(val: dict[str, list[np.ndarray]], pairs: int, seconds: float, snr: float,
                     seed: int) -> tuple[np.ndarray, list[str]]:
    """FBS spectra of the detections matching a true source (within ev.TOL_DEG), and their
    class, over `pairs` two-source scenes of validation clips."""
    from soundmap.frontend import Frontend, FrontendConfig
    from soundmap.io.arrays import ArrayGeometry

    geo = ArrayGeometry.load("soundmap32")
    rng = np.random.default_rng(seed)
    classes = list(val)
    combos = list(itertools.combinations(range(len(classes)), 2))
    rng.shuffle(combos)
    n = int(seconds * ev.FS)
    spectra, truth = [], []
    for a, b in combos[:pairs]:
        labs = [classes[a], classes[b]]
        sigs = []
        for c in labs:
            x = val[c][int(rng.integers(len(val[c])))]
            x = np.tile(x, int(np.ceil(n / len(x))))[:n]
            sigs.append(x / (np.std(x) + 1e-9) * 0.1)
        az = [float(rng.uniform(0, 360))]
        az.append((az[0] + rng.uniform(60, 300)) % 360)
        y = ev.simulate(geo, sigs, az, snr, rng)
        active = [pcms.spectrum_level_db(pcms.frame_spectra(s / np.max(np.abs(s)) * 0.9))
                  > pcms.PcmsConfig().silence_floor_db for s in sigs]
        for i, fr in enumerate(Frontend(geo, FrontendConfig()).process_recording(y)):
            for k, det in enumerate(fr.detections):
                err = [abs((det.azimuth_deg - t + 180) % 360 - 180) for t in az]
                j = int(np.argmin(err))
                if err[j] <= ev.TOL_DEG and i < len(active[j]) and active[j][i]:
                    spectra.append(fr.separated[k])
                    truth.append(labs[j])
        print(f"validation scene {labs[0]} + {labs[1]}", flush=True)
    return np.array(spectra), truth


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-o", "--output", default=None,
                    help="model file to write (default: default-separated.pcms next to the "
                    "default models)")
    ap.add_argument("--max-wrong", type=float, default=0.06,
                    help="wrong-rate bound on the validation frames (acceptance 3: <= 0.08)")
    ap.add_argument("--pairs", type=int, default=12)
    ap.add_argument("--seconds", type=float, default=4.0)
    ap.add_argument("--snr", type=float, default=15.0)
    args = ap.parse_args()
    library.prepare(verbose=False)
    train = {c: [sf.read(str(p), dtype="float32")[0] for p in library.clips(c, "train")]
             for c in library.classes()}
    groups = {c: library.sources(c, "train") for c in library.classes()}
    cfg = dataclasses.replace(pcms.PcmsConfig(), multi_condition=1)
    fit, val = pcms.split_by_source(train, groups)
    trial = pcms.PcmsModelSet.train(fit, dataclasses.replace(cfg, calibrate_max_wrong=0.0))
    spectra, truth = separated_frames(val, args.pairs, args.seconds, args.snr, seed=1)
    idx = {n: i for i, n in enumerate(trial.labels)}
    us, margin, record = pcms.calibrate_decision_frames(
        trial, spectra, np.array([idx[t] for t in truth]), args.max_wrong)
    record["validation"] = f"{args.pairs} FBS-separated two-source scenes of held-out train sources"
    models = pcms.PcmsModelSet.train(train, dataclasses.replace(cfg, calibrate_max_wrong=0.0))
    models = models.with_decision(unknown_scale=us, min_margin=margin)
    models.calibration = record
    out = Path(args.output) if args.output else \
        library.default_models_path().with_name("default-separated.pcms")
    models.save(out)
    ok, wrong = record["validation_correct"], record["validation_wrong"]
    print(f"validation: {record['validation_frames']} separated frames, correct "
          f"{100 * ok:.1f}%, wrong {100 * wrong:.1f}% at unknown_scale {us}, min_margin "
          f"{margin} -> {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
