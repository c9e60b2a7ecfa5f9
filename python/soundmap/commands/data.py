"""``soundmap data``: the built-in sound library (fetch from Debian packages, prepare, train)."""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import TYPE_CHECKING

from soundmap.commands.executor_args import add_executor_arguments

# The shipped model recipes live with room training (datasets layer); data prepare trains them.
from soundmap.room_training import shipped_model_sets as _model_sets

if TYPE_CHECKING:
    from soundmap.config import PcmsConfig
    from soundmap.executors import Executor


PREPARE_DESCRIPTION = """\
Build the sound library and train the default PCMs models. Idempotent: when manifest.json
matches this soundmap and every clip's SHA-256 checks out, nothing is rebuilt; the models are
retrained only when missing, older than the library or made with other settings (then no
worker is started either).

What it makes
  python/soundmap/data/library/     16 classes of 16 kHz mono clips + manifest.json (about 15 s,
                                    in this process: decoding the packages' files in a pool
                                    measured slower than serially)
  data/models/default.pcms          clean training (a few seconds, in this process)
  data/models/default-room.pcms     room-condition models: the front-end's separated frames of
                                    24 + 8 simulated rooms (soundmap.room_training; about 8 s
                                    per room and core): the rooms run on the executor
  (override the places with SOUNDMAP_LIBRARY_DIR, SOUNDMAP_MODELS, SOUNDMAP_ROOM_MODELS)

Executors (as `soundmap batch`)
  local (default)   a pool of --workers spawned processes on this machine; --workers 1 runs
                    the rooms one after the other in this process
  dask              dask.distributed: a LocalCluster of --workers one-thread workers, or the
                    scheduler at --address (or DASK_SCHEDULER_ADDRESS), e.g. tcp://host:8786.
                    A room's job names its loudspeakers' WAV files in this machine's
                    temporary folder (TMPDIR): workers elsewhere must see it (shared file
                    system) and have soundmap installed. Needs the batch extra:
                    pip install 'soundmap[batch]'
  Each worker pins BLAS/OpenMP to one thread. The rooms' frames are joined in room order, so
  the models are byte-identical on any executor and any number of workers.

Examples
  soundmap data prepare                              local pool of 2
  soundmap data prepare --force --workers 1          serial, everything rebuilt
  soundmap data prepare --force --executor dask --address tcp://10.0.0.5:8786
"""


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "data",
        help="prepare the built-in sound library and the default PCMs models",
        description="The built-in 16-class sound library (see README 'Sound library'). Real "
        "recordings come from the Debian packages gcompris-qt-data, asterisk-core-sounds-en-wav, "
        "asterisk-core-sounds-it-wav, sound-theme-freedesktop and oxygen-sounds (tools/setup.sh "
        "installs them); classes with no such recording are synthesized (seeded). Clips are "
        "16 kHz mono WAV under python/soundmap/data/library/<class>/<train|test>/, split by "
        "source file, with manifest.json recording each clip's package, file and licence. The "
        "test split is frozen: the sources the benchmark manifests (data/benchmark/v1.json, ...) "
        "hold out, whatever recordings are added (they train); see docs/benchmark.md.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    s = p.add_subparsers(dest="data_command", metavar="ACTION")
    prep = s.add_parser(
        "prepare",
        help="build the library and train the default models (skipped when already done)",
        description=PREPARE_DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    prep.add_argument("--force", action="store_true", help="rebuild everything")
    add_executor_arguments(prep, "the simulated rooms of the room-condition training",
                           workers_note="; --executor local --workers 1 runs every room in "
                           "this process", address_note="; only with --executor dask")
    prep.set_defaults(func=run_prepare)
    ls = s.add_parser("list", help="print the classes with their clip counts and sources")
    ls.set_defaults(func=run_list)
    p.set_defaults(func=lambda a: p.print_help() or 2)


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


def models_to_train(force: bool = False) -> list[tuple[Path, PcmsConfig]]:
    """(path, config) of the models `data prepare` must (re)train: those missing, older than
    the library's manifest or made with other settings (all with force)."""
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
    return todo


def train_models(todo: list[tuple[Path, PcmsConfig]], executor: Executor | None = None,
                 room_seconds: float | None = None) -> None:
    """Train each (path, config) of todo from the library's train split and save it. The
    simulated rooms of room-condition configs run on `executor` (None: room_training's fork
    pool of 2); the models do not depend on where they ran. room_seconds: see
    PcmsModelSet.train (tests)."""
    import soundfile as sf

    from soundmap import library, room_training

    data = {c: [sf.read(str(f), dtype="float32")[0] for f in library.clips(c, "train")]
            for c in library.classes()}
    groups = {c: library.sources(c, "train") for c in library.classes()}
    for out, cfg in todo:
        if cfg.room_scenes > 0:
            where = executor.describe() if executor is not None else "a fork pool of 2"
            print(f"training {out.name}: simulating {cfg.room_scenes} + "
                  f"{cfg.room_validation_scenes} rooms of separated frames on {where} (about "
                  "8 s per room and core)", flush=True)
        room_training.train_models(data, cfg, groups=groups, executor=executor,
                                   seconds=room_seconds).save(out)


def train_default(force: bool = False, executor: Executor | None = None) -> bool:
    """Train the default (and room-condition) models from the library's train split, each only
    when missing, older than the library or made with other settings; True when any was."""
    todo = models_to_train(force)
    if todo:
        train_models(todo, executor)
    return bool(todo)


def prepare_executor(kind: str, workers: int = 2, address: str | None = None) -> Executor:
    """The executor of `data prepare --executor KIND`: SerialExecutor for local with one
    worker, else soundmap.executors.make_executor's."""
    from soundmap.errors import InputError
    from soundmap.executors import SerialExecutor, make_executor

    if workers < 1:
        raise InputError(f"--workers must be >= 1, got {workers}")
    if kind == "local" and workers == 1 and not address:
        return SerialExecutor()
    return make_executor(kind, workers=workers, address=address)


def run_prepare(args: argparse.Namespace) -> int:
    from soundmap import library
    from soundmap.errors import InputError
    from soundmap.executors import pin_threads

    if args.address and args.executor != "dask":
        raise InputError("--address needs --executor dask")
    if args.workers < 1:
        raise InputError(f"--workers must be >= 1, got {args.workers}")
    t0 = time.perf_counter()
    was = library.is_prepared() and not args.force
    m = library.prepare(force=args.force)
    n = len(m["clips"])
    print(f"sound library: {n} clips, {len(m['classes'])} classes in {library.library_root()} "
          f"({'already prepared' if was else 'prepared'}; synthesized: "
          f"{', '.join(m['synthesized_classes'])})")
    todo = models_to_train(force=args.force or not was)
    if todo:  # the executor (a pool, a Dask cluster or client) only when there is work
        if any(cfg.room_scenes > 0 for _, cfg in todo):
            pin_threads()  # as in the workers: the serial path computes what they compute
        with prepare_executor(args.executor, args.workers, args.address) as ex:
            train_models(todo, ex)
    print(f"default PCMs models: {library.default_models_path()}, room-condition models: "
          f"{library.room_models_path()} ({'trained' if todo else 'up to date'}); "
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
