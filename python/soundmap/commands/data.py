"""``soundmap data``: the built-in sound library (fetch from Debian packages, prepare, train)."""

from __future__ import annotations

import argparse
import time


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "data",
        help="prepare the built-in sound library and the default PCMs models",
        description="The built-in 16-class sound library (see README 'Sound library'). Real "
        "recordings come from the Debian packages gcompris-qt-data, asterisk-core-sounds-en-wav, "
        "asterisk-core-sounds-it-wav, sound-theme-freedesktop and oxygen-sounds (tools/setup.sh "
        "installs them); classes with no such recording are synthesized (seeded). Clips are "
        "16 kHz mono WAV under python/soundmap/data/library/<class>/<train|test>/, split by "
        "source file, with manifest.json recording each clip's package, file and licence.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    s = p.add_subparsers(dest="data_command", metavar="ACTION")
    prep = s.add_parser(
        "prepare",
        help="build the library and train the default models (skipped when already done)",
        description="Idempotent: when manifest.json matches this soundmap and every clip's "
        "SHA-256 checks out, nothing is rebuilt; the default models "
        "(python/soundmap/data/models/default.pcms, clean training) and the room-condition "
        "models (default-room.pcms, trained with the front-end's separated frames of "
        "simulated rooms; the demo's default) are retrained only when missing, older than "
        "the library or made with other settings.")
    prep.add_argument("--force", action="store_true", help="rebuild everything")
    prep.set_defaults(func=run_prepare)
    ls = s.add_parser("list", help="print the classes with their clip counts and sources")
    ls.set_defaults(func=run_list)
    p.set_defaults(func=lambda a: p.print_help() or 2)


# Level planes of the peak-referenced room models: dB below the frame's strongest band (a
# finer grid, -30..-3 dB in 8 steps, made more wrong labels after calibration).
ROOM_LEVELS_DB = (-15.0, -10.0, -5.0)


def room_models_config():
    """The room-condition recipe of `data prepare` (see _model_sets), for tools that train
    models the same way on other clips (tools/calibration_rooms.py)."""
    return _model_sets()[1][1]


def _model_sets():
    """(path, config) of the models `data prepare` trains: the defaults (clean training) and the
    room-condition set for separated, reverberant input (soundmap.room_training: 24 simulated
    rooms of the front-end's separated frames join the clean frames, 8 more rooms playing the
    held-out source files calibrate the decision; peak-referenced binarization, 32 bands over
    300-5000 Hz, with FBS-emptied bands read as zero bits). README 'PCMs' says what else was
    measured (40 bands over 200-6000 Hz: better top-1 on the validation rooms, but its
    calibrated decision made more wrong labels on the demo and two-source scenes)."""
    import dataclasses

    from soundmap import library
    from soundmap.config import PcmsConfig

    clean = PcmsConfig()
    return [(library.default_models_path(), clean),
            (library.room_models_path(), dataclasses.replace(
                clean, peak_reference=True, marginalize_missing=False, f_min=300.0, f_max=5000.0,
                levels_db=ROOM_LEVELS_DB, room_scenes=24, room_validation_scenes=8,
                calibrate_max_wrong=0.05))]


def _up_to_date(loaded, want) -> bool:
    """Whether loaded models (PcmsModelSet) were made with the settings `want` and, for
    room-trained ones, by this soundmap.room_training (its VERSION in the calibration record)."""
    import dataclasses

    have = loaded.config
    if want.calibrate_max_wrong > 0:  # the decision was calibrated at training
        have = dataclasses.replace(have, unknown_scale=want.unknown_scale,
                                   min_margin=want.min_margin)
    if want.room_scenes > 0:
        from soundmap import room_training

        made = (loaded.calibration or {}).get("room_training", {}).get("version")
        if made != room_training.VERSION:
            return False
    return have == want


def train_default(force: bool = False) -> bool:
    """Train the default (and room-condition) models from the library's train split, each only
    when missing, older than the library or made with other settings; True when any was."""

    import soundfile as sf

    from soundmap import library
    from soundmap.errors import InputError
    from soundmap.pcms import PcmsModelSet

    stamp = library.library_root() / "manifest.json"
    todo = []
    for out, want in _model_sets():
        if not force and out.is_file() and out.stat().st_mtime >= stamp.stat().st_mtime:
            try:
                loaded = PcmsModelSet.load(out)
            except InputError:
                loaded = None  # a corrupt or old-format file is simply retrained
            if loaded is not None and _up_to_date(loaded, want):
                continue  # same library, same settings (and room-training code): up to date
        todo.append((out, want))
    if not todo:
        return False
    data = {c: [sf.read(str(f), dtype="float32")[0] for f in library.clips(c, "train")]
            for c in library.classes()}
    groups = {c: library.sources(c, "train") for c in library.classes()}
    for out, cfg in todo:
        if cfg.room_scenes > 0:
            print(f"training {out.name}: simulating {cfg.room_scenes} + "
                  f"{cfg.room_validation_scenes} rooms of separated frames (about 8 s per room "
                  "and core)", flush=True)
        PcmsModelSet.train(data, cfg, groups=groups).save(out)
    return True


def run_prepare(args: argparse.Namespace) -> int:
    from soundmap import library

    t0 = time.perf_counter()
    was = library.is_prepared() and not args.force
    m = library.prepare(force=args.force)
    n = len(m["clips"])
    print(f"sound library: {n} clips, {len(m['classes'])} classes in {library.library_root()} "
          f"({'already prepared' if was else 'prepared'}; synthesized: "
          f"{', '.join(m['synthesized_classes'])})")
    trained = train_default(force=args.force or not was)
    print(f"default PCMs models: {library.default_models_path()}, room-condition models: "
          f"{library.room_models_path()} ({'trained' if trained else 'up to date'}); "
          f"{time.perf_counter() - t0:.1f} s")
    return 0


def run_list(args: argparse.Namespace) -> int:
    from collections import defaultdict

    from soundmap import library

    m = library.manifest()
    info: dict = defaultdict(lambda: {"train": 0, "test": 0, "sources": set()})
    for c in m["clips"]:
        info[c["class"]][c["split"]] += 1
        info[c["class"]]["sources"].add(c.get("package") or "synthesized")
    for c in m["classes"]:
        i = info[c]
        src = ", ".join(sorted(i["sources"]))
        print(f"{c:16s} train {i['train']:3d}  test {i['test']:3d}  {src}")
    return 0
