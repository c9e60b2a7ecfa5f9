"""``soundmap pcms``: train, run and score Pitch-Cluster-Maps sound models (paper III-B)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

FORMATS = """\
DATA_DIR layout: one sub-folder per class, named by its label, holding WAV/FLAC/OGG files of any
sample rate and channel count (mixed to mono and resampled to 16 kHz), e.g.
  DATA_DIR/dog/bark1.wav  DATA_DIR/bell/ring.flac ...
or library:train / library:test for the built-in library's splits (`soundmap data prepare`).
Frames: 1024 samples (64 ms), hop 512; frames below the silence floor (pcms.silence_floor_db,
default -40 dBFS) are not identified and are counted apart.
MODELS: a .pcms file (versioned NumPy .npz: labels, K=15 codebooks per model, thresholds,
analysis settings; see README 'PCMs model file'). The default models trained by
`soundmap data prepare` are python/soundmap/data/models/default.pcms ("default" names them).
"""

BENCHMARK_HELP = """\
Benchmark: a versioned manifest shipped with soundmap (data/benchmark/v1.json, ...) of
held-out library clips with their SHA-256; `soundmap data prepare` keeps exactly those in
the test split however the library grows (new recordings train). --benchmark refuses a
library whose clips differ (re-run `soundmap data prepare`). See docs/benchmark.md.
"""


TRAIN_HELP = """Train one K-codeword model per class folder.

With pcms.calibrate_max_wrong > 0 (default 0.04) the unknown decision is calibrated
first: every third file of each class (by length) is held out, models are fit on the
rest, and the threshold scale and margin with the most correct held-out frames at
wrong <= calibrate_max_wrong (and, for frames whose own class is struck out, unknown
>= calibrate_min_open_unknown) are kept. Each file counts as one source recording:
do not put pieces of one recording in several files.

For a robot in a room, set pcms.room_scenes (e.g. 24) and pcms.room_validation_scenes
(e.g. 8) with pcms.peak_reference = true, pcms.marginalize_missing = false and
pcms.levels_db below 0 (default-room.pcms: [-15, -10, -5], bands over 300-5000 Hz): the
fit files then also play in that many simulated rooms, the front-end separates them
and its separated frames join the training (the held-out files' rooms calibrate the
decision); about 8 s per room and core. The built-in default-room.pcms is made so."""


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "pcms", help="Pitch-Cluster-Maps sound identification: train, identify, evaluate",
        description="Identify sounds from single 64-ms frames with Pitch-Cluster-Maps (binarized "
        "spectra, one k-means codebook of K=15 codewords per class, nearest codebook; 'unknown' "
        "when too far from every model or too close to two).",
        epilog=FORMATS, formatter_class=argparse.RawDescriptionHelpFormatter)
    s = p.add_subparsers(dest="pcms_command", metavar="ACTION")

    t = s.add_parser("train", help="train models from DATA_DIR/<class>/*.wav",
                     description=TRAIN_HELP,
                     epilog=FORMATS, formatter_class=argparse.RawDescriptionHelpFormatter)
    t.add_argument("data_dir", metavar="DATA_DIR")
    t.add_argument("-o", "--output", required=True, metavar="MODELS", help="model file to write")
    t.add_argument("--config", help="TOML/YAML/JSON config (section [pcms])")
    t.set_defaults(func=run_train)

    i = s.add_parser("identify", help="label every 64-ms frame of an audio file",
                     epilog=FORMATS, formatter_class=argparse.RawDescriptionHelpFormatter)
    i.add_argument("models", metavar="MODELS", help="model file, or 'default'")
    i.add_argument("file", metavar="FILE", help="audio file (WAV/FLAC/OGG, any rate/channels)")
    i.add_argument("--csv", metavar="OUT", help="write per-frame CSV: t,label,distance "
                   "(t = frame centre in s; label 'unknown' when rejected; silent frames omitted)")
    i.set_defaults(func=run_identify)

    e = s.add_parser("evaluate", help="per-class correct/wrong/unknown rates on DATA_DIR or "
                     "the frozen benchmark",
                     epilog=FORMATS + "\nJSON: {\"overall\": {\"correct\", \"wrong\", \"unknown\""
                     " (rates 0-1), \"frames\"}, \"classes\": {NAME: {...}}, \"confusion\": ..., "
                     "\"silent_frames\": ..., \"clips\": ...}; with --benchmark also \"benchmark\":"
                     " {\"version\", \"manifest_sha256\", \"clips\", ...}. Classes not in the "
                     "models count as correct only when 'unknown' (open set).\n\n" + BENCHMARK_HELP,
                     formatter_class=argparse.RawDescriptionHelpFormatter)
    e.add_argument("models", metavar="MODELS", help="model file, or 'default'")
    e.add_argument("data_dir", metavar="DATA_DIR", nargs="?",
                   help="class folders, or library:test; omit it with --benchmark")
    e.add_argument("--benchmark", nargs="?", const="latest", metavar="VERSION",
                   help="score the frozen held-out clips of benchmark VERSION (alone: the newest) "
                   "instead of DATA_DIR, after checking each clip's SHA-256")
    e.add_argument("--json", metavar="OUT", help="write the rates as JSON")
    e.add_argument("--plot", metavar="PNG", help="confusion matrix and accuracy-vs-rejection "
                   "curve picture")
    e.set_defaults(func=run_evaluate)
    p.set_defaults(func=lambda a: p.print_help() or 2)


def _models(name: str):
    from soundmap.library import default_models_path
    from soundmap.pcms import PcmsModelSet

    return PcmsModelSet.load(default_models_path() if name == "default" else Path(name))


def run_train(args: argparse.Namespace) -> int:
    import time

    from soundmap import room_training
    from soundmap.config import Config
    from soundmap.pcms import read_class_folders

    cfg = Config.load(args.config) if args.config else Config()
    data = read_class_folders(args.data_dir)
    t0 = time.perf_counter()
    models = room_training.train_models(data, cfg.pcms)
    models.save(args.output)
    print(f"trained {len(models.labels)} models (K={cfg.pcms.clusters}) in "
          f"{time.perf_counter() - t0:.1f} s -> {args.output}")
    for lab, thr in zip(models.labels, models.thresholds, strict=True):
        print(f"  {lab:18s} threshold {thr:8.2f}")
    cal = models.calibration
    if cal:
        ok, wrong = 100 * cal["validation_correct"], 100 * cal["validation_wrong"]
        print(f"decision calibrated on {cal['validation_frames']} held-out frames: unknown_scale "
              f"{cal['unknown_scale']}, min_margin {cal['min_margin']} nats (held-out correct "
              f"{ok:.1f}%, wrong {wrong:.1f}%)")
    else:
        print(f"decision not calibrated (unknown_scale {models.config.unknown_scale}, min_margin "
              f"{models.config.min_margin}): needs 2+ classes with 2+ files, or it is off")
    return 0


def run_identify(args: argparse.Namespace) -> int:
    from collections import Counter

    import numpy as np

    from soundmap.io.audio import read_audio
    from soundmap.pcms import UNKNOWN, frame_spectra, frame_times, spectrum_level_db

    models = _models(args.models)
    x = read_audio(args.file).samples.mean(axis=0)
    spec = frame_spectra(x)
    if len(spec) == 0:
        print(f"{args.file}: shorter than one 64-ms frame; nothing to identify")
        return 0
    t = frame_times(len(spec))
    loud = spectrum_level_db(spec) > models.config.silence_floor_db
    res = models.identify_batch(spec[loud]) if loud.any() else []
    if args.csv:
        with open(args.csv, "w") as f:
            f.write("t,label,distance\n")
            for ti, r in zip(t[loud], res, strict=True):
                f.write(f"{ti:.3f},{r.label},{r.distance:.3f}\n")
    counts = Counter(r.label for r in res)
    named = [(k, v) for k, v in counts.most_common() if k != UNKNOWN]
    print(f"{args.file}: {len(spec)} frames, {int((~loud).sum())} silent, "
          f"{counts.get(UNKNOWN, 0)} unknown")
    for k, v in counts.most_common():
        print(f"  {k:18s} {v:6d} frames ({100 * v / max(1, len(res)):.1f}%)")
    if named:
        print(f"majority: {named[0][0]}")
    else:
        print("majority: unknown")
    del np
    return 0


def run_evaluate(args: argparse.Namespace) -> int:
    from soundmap.errors import InputError
    from soundmap.pcms import evaluate, format_table, read_class_folders

    if args.data_dir is not None and args.benchmark is not None:
        raise InputError(f"give DATA_DIR ({args.data_dir}) or --benchmark, not both")
    if args.data_dir is None and args.benchmark is None:
        raise InputError("give DATA_DIR (class folders, or library:test) or --benchmark "
                         "[VERSION] (the frozen held-out clips, docs/benchmark.md)")
    models = _models(args.models)
    bench = None
    if args.benchmark is not None:
        from soundmap import benchmark, library

        bench = benchmark.load(args.benchmark)
        data = benchmark.load_clips(bench)
        print(f"benchmark {bench.version}: {len(bench.clips)} clips of {len(data)} classes in "
              f"{library.library_root()}, every SHA-256 as in {bench.path.name} (manifest "
              f"SHA-256 {bench.sha256[:16]})")
    else:
        data = read_class_folders(args.data_dir)
    ev = evaluate(models, data)
    print(format_table(ev))
    if args.json:
        out = ev.to_json()
        if bench is not None:
            out["benchmark"] = bench.summary()
        Path(args.json).write_text(json.dumps(out, indent=1))
    if args.plot:
        plot_evaluation(ev, models, args.plot)
        print(f"picture: {args.plot}")
    return 0


def plot_evaluation(ev, models, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    conf = ev.confusion().astype(float)
    conf /= np.maximum(conf.sum(axis=1, keepdims=True), 1)
    curve = ev.rejection_curve(models)
    fig, ax = plt.subplots(1, 2, figsize=(15, 6.5), gridspec_kw={"width_ratios": [1.4, 1]})
    ax[0].imshow(conf, cmap="viridis", vmin=0, vmax=1)
    ax[0].set_xticks(range(len(ev.labels) + 1), [*ev.labels, "unknown"], rotation=70, fontsize=8)
    ax[0].set_yticks(range(len(ev.classes)), ev.classes, fontsize=8)
    ax[0].set_xlabel("identified as")
    ax[0].set_ylabel("true class")
    ax[0].set_title("confusion (row-normalised, single 64-ms frames)")
    ax[1].plot(100 * curve[:, 0], 100 * curve[:, 1], label="accuracy of accepted frames")
    ax[1].plot(100 * curve[:, 0], 100 * curve[:, 2], label="wrong (of all frames)")
    o = ev.overall()
    ax[1].plot([100 * o.unknown], [100 * o.correct / max(1e-9, 1 - o.unknown)], "o",
               label="operating point")
    ax[1].set_xlabel("rejected as unknown (%)")
    ax[1].set_ylabel("%")
    ax[1].set_title("accuracy vs rejection (margin swept)")
    ax[1].grid(alpha=0.3)
    ax[1].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
