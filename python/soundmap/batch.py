"""``soundmap batch``: many runs and demos from one manifest, on a process pool or Dask (#19).

Manifest (TOML)::

    [[job]]                       # one table per job
    kind = "demo"                 # or "run"
    name = "exp5"                 # optional; default j00, j01, ...
    scenario = "paper-exp5"       # demo: scenario, seed (an integer or a list: one job each),
    seed = [0, 1, 2]              #   duration, config, models, true_poses
    duration = 20

    [[job]]
    kind = "run"                  # run: audio (a path or a list), array, poses | odometry +
    audio = "rec/audio.wav"       #   scans + map (+ start), models, config, truth, resample
    array = "soundmap32"
    poses = "rec/poses.csv"
    truth = "rec/truth.json"

    [sweep]                       # optional: every job once per combination of the values
    "tracking.d_threshold" = [400.0, 600.0]

Relative paths are taken from the manifest's folder. A sweep value overrides the job's config
file (``config``); every combination is checked against the config schema before anything
runs.

DIR (``--out``) gets ``batch.json`` (the expanded jobs), ``jobs/NAME/`` (each job's run folder,
written by the run / demo code through :class:`soundmap.outputs.OutputFolder`),
``jobs/NAME.json`` (the job's record, written by the worker when the job ends) and
``jobs/NAME.log`` (what it printed), ``jobs/NAME.config.json`` (its config), and at the end
``results.csv``, ``summary.md`` and ``sweep.png``.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import hashlib
import io
import itertools
import json
import math
import os
import re
import sys
import time
import tomllib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from soundmap.errors import InputError

DEMO_KEYS = {"kind", "name", "scenario", "seed", "duration", "config", "models", "true_poses"}
RUN_KEYS = {"kind", "name", "audio", "array", "poses", "odometry", "scans", "map", "start",
            "models", "config", "truth", "resample"}
PATH_KEYS = {"config", "models", "truth", "poses", "odometry", "scans"}
FIXED_COLUMNS = ["job", "kind", "status", "error", "seconds"]
NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]*$")


@dataclass
class JobSpec:
    """One job, plain data only (sent to the workers)."""

    name: str
    kind: str  # "run" | "demo"
    options: dict[str, Any]  # the command's options, paths absolute
    sweep: dict[str, Any]  # the dotted config keys this job overrides
    config: dict[str, Any]  # the job's whole config override (its file + the sweep values)
    out: str  # the job's run folder
    log_lines: bool = True


@dataclass
class Manifest:
    path: Path
    jobs: list[JobSpec]
    sweep_keys: list[str] = field(default_factory=list)
    digest: str = ""


# -- manifest ---------------------------------------------------------------------------------

def _read_config_file(path: Path, where: str) -> dict[str, Any]:
    from soundmap.config import Config

    Config.load(path)  # the same checks (and messages) as the commands
    text = path.read_text(encoding="utf-8")
    if path.suffix == ".toml":
        return tomllib.loads(text)
    if path.suffix in (".yaml", ".yml"):
        import yaml

        return yaml.safe_load(text) or {}
    return json.loads(text)


def _is_file(p: Path) -> bool:
    """Path.is_file, False for a name the file system cannot take (too long, a NUL byte)."""
    try:
        return p.is_file()
    except (OSError, ValueError):
        return False


def _set_dotted(data: dict[str, Any], key: str, value: Any) -> None:
    parts = key.split(".")
    d = data
    for p in parts[:-1]:
        nxt = d.setdefault(p, {})
        if not isinstance(nxt, dict):
            raise InputError(f"sweep key {key!r}: {p} is not a config section")
        d = nxt
    d[parts[-1]] = value


def _plain(v: Any) -> Any:
    return v.isoformat() if hasattr(v, "isoformat") else v


def load_manifest(path: str | Path, out: str | Path) -> Manifest:
    """Read and expand a manifest (module docstring); every error names the manifest, the job
    table and the key."""
    from soundmap.config import Config

    p = Path(path)
    if not p.is_file():
        raise InputError(f"manifest {p} does not exist")
    raw = p.read_bytes()
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError, RecursionError) as e:
        raise InputError(f"{p}: not valid TOML ({e})") from e
    unknown = sorted(set(data) - {"job", "sweep"})
    if unknown:
        raise InputError(f"{p}: unknown top-level key(s) {', '.join(unknown)}; a manifest has "
                         "[[job]] tables and an optional [sweep] table")
    tables = data.get("job")
    if not isinstance(tables, list) or not tables:
        raise InputError(f"{p}: no [[job]] tables; add at least one with kind = \"run\" or "
                         "kind = \"demo\"")
    sweep = data.get("sweep", {})
    if not isinstance(sweep, dict):
        raise InputError(f"{p}: [sweep] must be a table of \"dotted.config.key\" = [values]")
    sweep_keys = list(sweep)
    for k, vals in sweep.items():
        if not isinstance(vals, list) or not vals:
            raise InputError(f"{p}: [sweep] {k!r} must be a non-empty list of values")
    from soundmap.limits import MAX_BATCH_JOBS

    n_combos = math.prod(len(v) for v in sweep.values())
    if n_combos * len(tables) > MAX_BATCH_JOBS:
        raise InputError(f"{p}: [sweep] has {n_combos} combinations of its values for "
                         f"{len(tables)} [[job]] table(s), more than the limit of "
                         f"{MAX_BATCH_JOBS} jobs; split the batch")
    combos = [dict(zip(sweep_keys, c, strict=True))
              for c in itertools.product(*(sweep[k] for k in sweep_keys))] or [{}]
    base = p.parent.resolve()
    jobs_dir = Path(out).resolve() / "jobs"
    jobs: list[JobSpec] = []
    for i, t in enumerate(tables):
        where = f"{p}: [[job]] #{i + 1}"
        if not isinstance(t, dict):
            raise InputError(f"{where} must be a table")
        kind = t.get("kind")
        if kind not in ("run", "demo"):
            raise InputError(f"{where}: kind must be \"run\" or \"demo\", got {kind!r}")
        allowed = DEMO_KEYS if kind == "demo" else RUN_KEYS
        bad = sorted(set(t) - allowed)
        if bad:
            raise InputError(f"{where}: unknown key(s) {', '.join(bad)} for kind = \"{kind}\"; "
                             f"known: {', '.join(sorted(allowed))}")
        name = str(t.get("name", f"j{i:02d}"))
        if not NAME_RE.match(name):
            raise InputError(f"{where}: name {name!r} must be letters, digits, _ . + - "
                             "(it names the job's folder)")
        opts: dict[str, Any] = {}
        for k, v in t.items():
            if k in ("kind", "name"):
                continue
            v = _plain(v)
            paths = v if k == "audio" and isinstance(v, list) else [v]
            if k in PATH_KEYS | {"audio"} and not all(isinstance(a, str) for a in paths):
                raise InputError(f"{where}: {k} must be a file name (a string), got {v!r}")
            if k in PATH_KEYS:
                v = str(base / v)
            elif k == "audio":
                v = [str(base / a) for a in paths]
            elif k in ("map", "scenario", "array"):
                v = str(base / v) if _is_file(base / str(v)) else str(v)
            opts[k] = v
        if kind == "run":
            if not opts.get("audio") or not opts.get("array"):
                raise InputError(f"{where}: a run job needs audio and array")
            if not opts.get("poses") and not all(opts.get(k) for k in ("odometry", "scans",
                                                                        "map")):
                raise InputError(f"{where}: a run job needs poses, or odometry, scans and map")
        file_cfg: dict[str, Any] = {}
        if opts.get("config"):
            file_cfg = _read_config_file(Path(opts["config"]), where)
        seeds = opts.pop("seed", None)
        seed_list = seeds if isinstance(seeds, list) else [seeds]
        if len(jobs) + len(seed_list) * len(combos) > MAX_BATCH_JOBS:
            raise InputError(f"{where}: its seeds x sweep combinations make more than the limit "
                             f"of {MAX_BATCH_JOBS} jobs in the batch; split the batch")
        for seed in seed_list:
            if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)
                                     or seed < 0):
                raise InputError(f"{where}: seed must be a non-negative integer or a list of "
                                 f"them, got {seed!r}")
            for k, combo in enumerate(combos):
                cfg = json.loads(json.dumps(file_cfg))
                for key, val in combo.items():
                    _set_dotted(cfg, key, _plain(val))
                try:
                    Config.from_dict(cfg)
                except InputError as e:
                    raise InputError(f"{p}: [sweep] {combo}: {e}") from e
                jname = name + (f"-seed{seed}" if isinstance(seeds, list) else "") + \
                    (f"-s{k:02d}" if sweep_keys else "")
                o = dict(opts)
                if seed is not None:
                    o["seed"] = seed
                jobs.append(JobSpec(jname, kind, o, dict(combo), cfg,
                                    str(jobs_dir / jname)))
    names = [j.name for j in jobs]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise InputError(f"{p}: job names repeat ({', '.join(dup)}); give each [[job]] its own "
                         "name")
    digest = hashlib.sha256(json.dumps([dataclasses.asdict(j) for j in jobs],
                                       sort_keys=True).encode()).hexdigest()
    return Manifest(p, jobs, sweep_keys, digest)


# -- one job (runs in a worker) ---------------------------------------------------------------

def _scenario(name: str, seed: int | None):
    from soundmap.sim import Scenario

    s = Scenario.load(name)
    if seed is None or seed == s.seed:
        return s
    data = dict(s.raw) if s.raw else None
    if not data:
        raise InputError(f"scenario {name}: cannot set its seed")
    data["seed"] = int(seed)
    return Scenario.from_dict(data, base_dir=s.base_dir, default_name=s.name, source=s.source)


def _warm_render_cache(scenario, duration: float | None) -> None:
    """Render the scene into the simulator's cache first (when it is not there), so the demo
    below always reads it from the cache. A fresh render's in-memory result and the cached
    files differ in the last digits (poses.csv), which moves the particle filter's poses by
    ~1e-6 m: without this a job's numbers would depend on whether an earlier job, on whichever
    worker, had rendered the same scene, and local and Dask batches would differ."""
    from soundmap.sim.render import cache_root, render, render_key, sound_files

    root = cache_root()
    if root is None:  # SOUNDMAP_SIM_CACHE=off: every job renders afresh, alike
        return
    scn = scenario.with_duration(duration)
    if not (root / render_key(scn, sound_files(scn)) / "truth.json").is_file():
        import tempfile

        # into a folder of our own: render(out_dir=None) would copy the files into the cache
        # entry in place, under a job of another worker that is reading it
        with tempfile.TemporaryDirectory(prefix="soundmap-batch-sim-") as d:
            render(scn, out_dir=Path(d) / "sim", show_progress=False)


def _write_json(path: Path, data: Any) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, indent=1, sort_keys=False) + "\n")
    os.replace(tmp, path)


def _run_demo(spec: JobSpec, config_path: Path | None) -> None:
    from soundmap.cli import build_parser
    from soundmap.commands import demo
    from soundmap.commands.sim import scenario_inputs
    from soundmap.outputs import OutputFolder

    o = spec.options
    argv = ["demo", "--scenario", o.get("scenario", "paper-mapping"), "--out", spec.out,
            "--force"]
    if o.get("duration") is not None:
        argv += ["--duration", str(o["duration"])]
    if config_path is not None:
        argv += ["--config", str(config_path)]
    if o.get("models"):
        argv += ["--models", o["models"]]
    if o.get("true_poses"):
        argv += ["--true-poses"]
    args = build_parser().parse_args(argv)
    scenario = _scenario(args.scenario, o.get("seed"))
    _warm_render_cache(scenario, args.duration)
    folder = OutputFolder(args.out, force=True,
                          inputs=[*scenario_inputs(scenario), args.config, args.models],
                          will_write=demo.OUTPUTS, command="soundmap batch (demo)")
    with folder as tmp:
        metrics = demo._demo(args, scenario, tmp)  # the demo's own code path
    print(metrics.table())


def _run_run(spec: JobSpec, config_path: Path | None) -> None:
    from soundmap.cli import build_parser
    from soundmap.commands import run

    o = spec.options
    argv = ["run", "--audio", *o["audio"], "--array", o["array"], "--out", spec.out, "--force"]
    for k in ("poses", "odometry", "scans", "map", "models", "truth"):
        if o.get(k):
            argv += [f"--{k}", str(o[k])]
    if o.get("start"):
        argv += [f"--start={o['start']}"]
    if o.get("resample"):
        argv += ["--resample"]
    if config_path is not None:
        argv += ["--config", str(config_path)]
    args = build_parser().parse_args(argv)
    run.run_files(args)


def flatten(data: Any, prefix: str = "") -> dict[str, Any]:
    """The scalar values of a JSON object with dotted keys (lists are left out)."""
    out: dict[str, Any] = {}
    if isinstance(data, dict):
        for k, v in data.items():
            out.update(flatten(v, f"{prefix}{k}."))
    elif isinstance(data, bool):
        out[prefix[:-1]] = int(data)
    elif isinstance(data, (int, float)) or data is None:
        out[prefix[:-1]] = data
    elif isinstance(data, str):
        out[prefix[:-1]] = data
    return out


def execute_job(spec: JobSpec) -> dict[str, Any]:
    """Run one job in this process; returns (and writes to jobs/NAME.json) its record. A job's
    error is recorded, never raised."""
    from soundmap.executors import pin_threads

    pin_threads()
    out = Path(spec.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    status, error = "ok", ""
    config_path = None
    if spec.config:
        config_path = out.parent / f"{out.name}.config.json"
        _write_json(config_path, spec.config)
    log = out.parent / f"{out.name}.log"
    with log.open("w") as f, contextlib.redirect_stdout(f), contextlib.redirect_stderr(f):
        try:
            (_run_demo if spec.kind == "demo" else _run_run)(spec, config_path)
        except Exception as e:  # recorded with the job; the batch goes on
            import traceback

            traceback.print_exc(file=f)
            status = "failed"
            error = f"{type(e).__name__}: {e}".replace("\n", " ")
    seconds = time.perf_counter() - t0
    metrics: dict[str, Any] = {}
    mpath = out / "metrics.json"
    if status == "ok" and mpath.is_file():
        metrics = flatten(json.loads(mpath.read_text()))
    record = {"job": spec.name, "kind": spec.kind, "status": status, "error": error,
              "seconds": round(seconds, 1), "sweep": spec.sweep, "metrics": metrics,
              "threads": os.environ.get("OMP_NUM_THREADS", ""), "pid": os.getpid()}
    _write_json(out.parent / f"{out.name}.json", record)
    return record


# -- the batch --------------------------------------------------------------------------------

def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return "" if math.isnan(v) else repr(v)
    return str(v)


def write_results(path: Path, manifest: Manifest, records: dict[str, dict]) -> list[str]:
    """results.csv in the manifest's job order; returns the metric columns."""
    metric_cols: list[str] = []
    for j in manifest.jobs:
        for k in records.get(j.name, {}).get("metrics", {}):
            if k not in metric_cols:
                metric_cols.append(k)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([*FIXED_COLUMNS, *manifest.sweep_keys, *metric_cols])
    for j in manifest.jobs:
        r = records.get(j.name) or {"job": j.name, "kind": j.kind, "status": "not run",
                                    "error": "", "seconds": None, "metrics": {}}
        w.writerow([r["job"], r["kind"], r["status"], r["error"], _cell(r["seconds"]),
                    *(_cell(j.sweep.get(k)) for k in manifest.sweep_keys),
                    *(_cell(r["metrics"].get(k)) for k in metric_cols)])
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(buf.getvalue())
    os.replace(tmp, path)
    return metric_cols


def _finished(job: JobSpec) -> dict | None:
    """The record of a job that finished well in an earlier batch, if its run folder is there."""
    out = Path(job.out)
    rec = out.parent / f"{out.name}.json"
    try:
        r = json.loads(rec.read_text())
    except (OSError, ValueError, RecursionError):
        return None
    if r.get("status") == "ok" and (out / ".soundmap-output.json").is_file():
        return r
    return None


@dataclass
class BatchResult:
    records: dict[str, dict]
    ran: int
    skipped: int
    seconds: float

    @property
    def failed(self) -> list[str]:
        return [n for n, r in self.records.items() if r["status"] != "ok"]


def run_batch(manifest: Manifest, out: Path, executor, *, resume: bool = False,
              echo=print) -> BatchResult:
    """Run the manifest's jobs on the executor into out (module docstring)."""
    out = Path(out)
    plan = {"manifest": str(manifest.path), "digest": manifest.digest,
            "sweep_keys": manifest.sweep_keys,
            "jobs": [dataclasses.asdict(j) for j in manifest.jobs]}
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out} exists and is not a folder")
    if resume:
        try:
            old = json.loads((out / "batch.json").read_text())
            if not isinstance(old, dict):
                raise ValueError("not a JSON object")
        except (OSError, ValueError, RecursionError) as e:
            raise InputError(f"--resume: {out}/batch.json is missing or unreadable; --resume "
                             "continues a batch started with the same --out") from e
        if old.get("digest") != manifest.digest:
            raise InputError(f"--resume: {out} holds a batch of another manifest (or another "
                             "version of it); use a new --out or the same manifest")
    elif out.exists() and any(out.iterdir()):
        raise InputError(f"--out {out} is not empty; choose a new or empty folder, or pass "
                         "--resume to continue the batch there")
    (out / "jobs").mkdir(parents=True, exist_ok=True)
    _write_json(out / "batch.json", plan)
    t0 = time.perf_counter()
    records: dict[str, dict] = {}
    todo: list[JobSpec] = []
    for j in manifest.jobs:
        r = _finished(j) if resume else None
        if r is not None:
            records[j.name] = r
        else:
            todo.append(j)
    skipped = len(records)
    if skipped:
        echo(f"resume: {skipped} finished job(s) kept, {len(todo)} to run")
    echo(f"batch: {len(todo)} job(s) on {executor.describe()}")
    for i, r in executor.as_completed(execute_job, todo):
        j = todo[i]
        if isinstance(r, BaseException):  # the worker died: the job's record says so
            r = {"job": j.name, "kind": j.kind, "status": "failed",
                 "error": f"{type(r).__name__}: {r}".replace("\n", " "), "seconds": None,
                 "sweep": j.sweep, "metrics": {}}
            _write_json(Path(j.out).parent / f"{j.name}.json", r)
        records[j.name] = r
        echo(f"  {j.name}: {r['status']}" + (f" ({r['error']})" if r["error"] else "") +
             (f", {r['seconds']} s" if r.get("seconds") is not None else ""))
        write_results(out / "results.csv", manifest, records)  # up to date as jobs end
    cols = write_results(out / "results.csv", manifest, records)
    write_summary(out, manifest, records, cols)
    return BatchResult(records, len(todo), skipped, time.perf_counter() - t0)


# -- summary ----------------------------------------------------------------------------------

def mean_interval(values: Sequence[float]) -> tuple[float, float, float]:
    """Mean and the two ends of its 95 % interval (Student t; the mean itself for one value)."""
    v = [float(x) for x in values if x is not None and not math.isnan(float(x))]
    if not v:
        return (math.nan, math.nan, math.nan)
    m = sum(v) / len(v)
    if len(v) < 2:
        return (m, m, m)
    from scipy import stats

    s = math.sqrt(sum((x - m) ** 2 for x in v) / (len(v) - 1))
    h = float(stats.t.ppf(0.975, len(v) - 1)) * s / math.sqrt(len(v))
    return (m, m - h, m + h)


def _numeric(records: Iterable[dict], col: str) -> list[float]:
    out = []
    for r in records:
        v = r["metrics"].get(col)
        if isinstance(v, (int, float)) and not isinstance(v, bool) and v is not None:
            out.append(float(v))
    return out


def _fmt(t: tuple[float, float, float]) -> str:
    m, lo, hi = t
    if math.isnan(m):
        return "–"
    return f"{m:.4g} [{lo:.4g}, {hi:.4g}]"


#: Metrics drawn in sweep.png when the runs have them.
PLOT_METRICS = ("mean_distance_error_mm", "map_recognition.correct", "map_sources.matched",
                "map_sources.mean_error_mm")


def write_summary(out: Path, manifest: Manifest, records: dict[str, dict],
                  cols: list[str]) -> None:
    ok = [records[j.name] for j in manifest.jobs if records.get(j.name, {}).get("status") == "ok"]
    numeric = [c for c in cols if _numeric(ok, c)]
    failed = [j.name for j in manifest.jobs if records.get(j.name, {}).get("status") != "ok"]
    lines = [f"# soundmap batch: {manifest.path.name}", "",
             f"{len(manifest.jobs)} jobs: {len(ok)} ok, {len(failed)} failed or not run"
             + (f" ({', '.join(failed)})" if failed else "") + ".", "",
             "Mean and 95 % interval (Student t over the jobs) per metric.", "",
             "| metric | n | all jobs |" + "".join(
                 f" {k} = {_cell(v)} |" for k in manifest.sweep_keys
                 for v in _values(manifest, k)),
             "|---|---|---|" + "---|" * sum(len(_values(manifest, k))
                                             for k in manifest.sweep_keys)]
    for c in numeric:
        row = f"| {c} | {len(_numeric(ok, c))} | {_fmt(mean_interval(_numeric(ok, c)))} |"
        for k in manifest.sweep_keys:
            for v in _values(manifest, k):
                sel = [r for r in ok if r["sweep"].get(k) == v]
                row += f" {_fmt(mean_interval(_numeric(sel, c)))} |"
        lines.append(row)
    if manifest.sweep_keys and ok:
        plotted = _plot_sweep(out / "sweep.png", manifest, ok, numeric)
        if plotted:
            lines += ["", "![the sweep](sweep.png)", ""]
    tmp = out / ".summary.md.tmp"
    tmp.write_text("\n".join(lines) + "\n")
    os.replace(tmp, out / "summary.md")


def _values(manifest: Manifest, key: str) -> list[Any]:
    vals: list[Any] = []
    for j in manifest.jobs:
        if j.sweep.get(key) not in vals:
            vals.append(j.sweep.get(key))
    return vals


def _plot_sweep(path: Path, manifest: Manifest, ok: list[dict], numeric: list[str]) -> bool:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    metrics = [m for m in PLOT_METRICS if m in numeric] or numeric[:4]
    if not metrics:
        return False
    keys = manifest.sweep_keys
    fig, axes = plt.subplots(len(metrics), len(keys), squeeze=False,
                             figsize=(4.2 * len(keys), 2.6 * len(metrics)))
    for a, key in enumerate(keys):
        vals = _values(manifest, key)
        numeric_x = all(isinstance(v, (int, float)) for v in vals)
        xs = list(vals) if numeric_x else list(range(len(vals)))
        for b, m in enumerate(metrics):
            ax = axes[b][a]
            stats = [mean_interval(_numeric([r for r in ok if r["sweep"].get(key) == v], m))
                     for v in vals]
            for v, x in zip(vals, xs, strict=True):
                pts = _numeric([r for r in ok if r["sweep"].get(key) == v], m)
                ax.plot([x] * len(pts), pts, ".", color="0.7")
            mean = [s[0] for s in stats]
            err = [[s[0] - s[1] for s in stats], [s[2] - s[0] for s in stats]]
            ax.errorbar(xs, mean, yerr=err, fmt="o-", capsize=3)
            ax.set_ylabel(m, fontsize=8)
            if not numeric_x:
                ax.set_xticks(xs, [str(v) for v in vals])
            if b == len(metrics) - 1:
                ax.set_xlabel(key)
    fig.suptitle("mean and 95 % interval per sweep value (grey: the jobs)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return True


def main_echo(msg: str) -> None:
    print(msg, flush=True)
    sys.stdout.flush()
