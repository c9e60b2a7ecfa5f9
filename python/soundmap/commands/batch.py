"""``soundmap batch``: many runs and demos from one TOML manifest, locally or on Dask."""

from __future__ import annotations

import argparse
from pathlib import Path

from soundmap.commands.executor_args import add_executor_arguments

DESCRIPTION = """\
Run every job of a TOML manifest, each into its own run folder, and tabulate their metrics.

Manifest
  [[job]]                         one table per job; relative paths from the manifest's folder
  kind = "demo"                   demo: scenario, seed (an integer, or a list: one job each),
  scenario = "paper-exp5"               duration, config, models, true_poses
  seed = [0, 1, 2, 3, 4]
  duration = 20
  [[job]]
  kind = "run"                    run: audio (path or list), array, poses | odometry + scans +
  audio = "rec/audio.wav"              map (+ start), models, config, truth, resample
  array = "soundmap32"
  poses = "rec/poses.csv"
  truth = "rec/truth.json"        (metrics need truth: a demo always has it)
  [sweep]                         optional: every job once per combination of the values,
  "tracking.d_threshold" = [400.0, 600.0]   over the job's config file

Outputs in DIR
  jobs/NAME/        the job's run folder (as `soundmap run` / `soundmap demo` write it)
  jobs/NAME.json    the job's record (status, error, seconds, metrics), written when it ends
  jobs/NAME.log     what the job printed (a failed job's traceback)
  results.csv       one row per job: job, kind, status, error, seconds (wall), the sweep keys,
                    then the scalar metrics of metrics.json flattened with dots
                    (mean_distance_error_mm, map_recognition.correct, ...); rewritten as jobs end
  summary.md        mean and 95 % interval (Student t) per metric, overall and per sweep value,
                    with sweep.png (each metric against each sweep key)
  batch.json        the expanded jobs (what --resume checks)

Executors
  local (default)   a pool of --workers processes on this machine
  dask              dask.distributed: a LocalCluster of --workers one-thread workers, or the
                    scheduler at --address (or DASK_SCHEDULER_ADDRESS), e.g. tcp://host:8786.
                    Every worker must see the manifest's paths and DIR (shared file system) and
                    have soundmap installed. Needs the batch extra: pip install 'soundmap[batch]'
  Jobs carry paths and configs only; each worker pins BLAS/OpenMP to one thread. A failed job
  (or one whose worker died) is recorded with its error; the batch goes on. --resume keeps the
  jobs that finished well in DIR and runs the others.
"""


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("batch", help="run many runs / demos from a manifest (process pool or Dask)",
                       description=DESCRIPTION,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("manifest", type=Path, metavar="MANIFEST", help="the batch's TOML manifest")
    p.add_argument("--out", type=Path, metavar="DIR", required=True,
                   help="batch folder: new or empty, or a batch's folder with --resume")
    add_executor_arguments(p, "the jobs")
    p.add_argument("--resume", action="store_true",
                   help="continue the batch in DIR: keep its finished jobs, run the rest")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from soundmap.batch import load_manifest, main_echo, run_batch
    from soundmap.executors import make_executor, pin_threads

    manifest = load_manifest(args.manifest, args.out)
    pin_threads()  # inherited by the local pool's processes too
    with make_executor(args.executor, workers=args.workers, address=args.address) as ex:
        res = run_batch(manifest, args.out, ex, resume=args.resume, echo=main_echo)
    failed = res.failed
    print(f"wrote {args.out}/ (results.csv, summary.md, jobs/): {res.ran} job(s) run, "
          f"{res.skipped} kept, {len(failed)} failed, in {res.seconds:.0f} s")
    return 1 if failed else 0
