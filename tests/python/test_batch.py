"""soundmap batch (issue #19): manifests, the local pool, a real Dask cluster, killed workers,
--resume; and soundmap view's rerun recording of a run folder."""

from __future__ import annotations

import csv
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from soundmap.batch import load_manifest
from soundmap.errors import InputError

BIN = Path(sys.executable).parent
SOUNDMAP = str(BIN / "soundmap")
DASK = BIN / "dask"

# Tiny jobs, each once per value of a tracking key: 2 s of the two-talker scene on the
# simulator's poses (demo), a job that fails (no such scenario) and must not stop the batch,
# and `run` on a recording of that scene (paths relative to the manifest).
MANIFEST = """\
[[job]]
kind = "demo"
name = "exp5"
scenario = "paper-exp5"
seed = 0
duration = 2
true_poses = true

[[job]]
kind = "demo"
name = "broken"
scenario = "no-such-scenario"

[[job]]
kind = "run"
name = "rec"
audio = "rec/audio.wav"
array = "soundmap32"
poses = "rec/poses.csv"
truth = "rec/truth.json"

[sweep]
"tracking.max_join_deg" = [5.0, 15.0]
"""

# The kill test's jobs: MANIFEST's two ok jobs (their scene is in the simulator's cache); the
# first ends before its worker is killed.
KILL_MANIFEST = """\
[[job]]
kind = "demo"
name = "exp5"
scenario = "paper-exp5"
seed = 0
duration = 2
true_poses = true

[sweep]
"tracking.max_join_deg" = [5.0, 15.0]
"""


# The simulator's cache of the jobs' scenes: the tests' own, empty at first (as on a fresh
# machine, where a first render and a cached one must give the same numbers).
ENV: dict[str, str] = {}


def _batch(*args: str, check: bool = False) -> subprocess.CompletedProcess:
    p = subprocess.run([SOUNDMAP, "batch", *args], capture_output=True, text=True, timeout=600,
                       env=ENV or None)
    if check:
        assert p.returncode == 0, p.stdout + p.stderr
    return p


def _rows(path: Path, drop_seconds: bool = True) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    if drop_seconds:
        for r in rows:
            r.pop("seconds")
    return rows


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("batch")
    ENV.update({**os.environ, "SOUNDMAP_SIM_CACHE": str(d / "sim-cache")})
    (d / "m.toml").write_text(MANIFEST)
    (d / "kill.toml").write_text(KILL_MANIFEST)
    from soundmap.sim import render

    render("paper-exp5", out_dir=d / "rec", duration=2.0, cache=False, show_progress=False)
    return d


@pytest.fixture(scope="module")
def local_batch(work: Path) -> Path:
    out = work / "local"
    p = _batch(str(work / "m.toml"), "--out", str(out), "--workers", "2")
    assert p.returncode == 1, p.stdout + p.stderr  # the broken jobs failed, the rest ran
    return out


def test_manifest_expands_seeds_and_sweep_and_names_bad_keys(tmp_path: Path) -> None:
    m = tmp_path / "m.toml"
    m.write_text(KILL_MANIFEST.replace("seed = 0", "seed = [0, 1, 2]").split("[sweep]")[0]
                 + '[sweep]\n"tracking.epsilon" = [100.0, 150.0]\n'
                 '"triangulation.window" = [2.0]\n')
    man = load_manifest(m, tmp_path / "out")
    assert [j.name for j in man.jobs] == [f"exp5-seed{s}-s{k:02d}" for s in range(3)
                                          for k in range(2)]
    assert man.sweep_keys == ["tracking.epsilon", "triangulation.window"]
    assert man.jobs[1].config == {"tracking": {"epsilon": 150.0}, "triangulation": {"window": 2.0}}
    assert {j.options["seed"] for j in man.jobs} == {0, 1, 2}
    m.write_text(KILL_MANIFEST.replace("max_join_deg", "max_join_degg"))
    with pytest.raises(InputError, match="tracking.max_join_degg"):
        load_manifest(m, tmp_path / "out")
    m.write_text('[[job]]\nkind = "demo"\naudio = "x.wav"\n')
    with pytest.raises(InputError, match=r"m.toml: \[\[job\]\] #1: unknown key\(s\) audio"):
        load_manifest(m, tmp_path / "out")
    m.write_text('[[job]]\nkind = "run"\narray = "soundmap32"\n')
    with pytest.raises(InputError, match="needs audio and array"):
        load_manifest(m, tmp_path / "out")


def test_local_batch_writes_runs_results_and_summary(local_batch: Path) -> None:
    rows = _rows(local_batch / "results.csv", drop_seconds=False)
    assert [r["job"] for r in rows] == ["exp5-s00", "exp5-s01", "broken-s00", "broken-s01",
                                        "rec-s00", "rec-s01"]
    assert list(rows[0])[:6] == ["job", "kind", "status", "error", "seconds",
                                 "tracking.max_join_deg"]
    assert [r["tracking.max_join_deg"] for r in rows] == ["5.0", "15.0"] * 3
    for r in rows[:2] + rows[4:]:
        assert r["status"] == "ok" and r["error"] == ""
        assert float(r["seconds"]) > 0
        metrics = json.loads((local_batch / "jobs" / r["job"] / "metrics.json").read_text())
        assert float(r["mean_distance_error_mm"]) == pytest.approx(
            metrics["mean_distance_error_mm"])
        assert float(r["map_recognition.correct"]) == metrics["map_recognition"]["correct"]
        # the job's config reached its run: the sweep value is in the config it ran with
        cfg = json.loads((local_batch / "jobs" / f"{r['job']}.config.json").read_text())
        assert cfg["tracking"]["max_join_deg"] == float(r["tracking.max_join_deg"])
        assert (local_batch / "jobs" / r["job"] / "map.png").is_file()
        assert json.loads((local_batch / "jobs" / f"{r['job']}.json").read_text())[
            "threads"] == "1"  # BLAS/OpenMP pinned in the worker
    for r in rows[2:4]:
        assert r["status"] == "failed" and "no-such-scenario" in r["error"]
        assert r["mean_distance_error_mm"] == ""
        assert "Traceback" in (local_batch / "jobs" / f"{r['job']}.log").read_text()
    summary = (local_batch / "summary.md").read_text()
    assert "4 ok, 2 failed" in summary and "| mean_distance_error_mm | 4 |" in summary
    assert "tracking.max_join_deg = 5.0" in summary and "sweep.png" in summary
    assert (local_batch / "sweep.png").stat().st_size > 1000


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def dask_cluster(tmp_path_factory, work: Path):
    """A real `dask scheduler` and two `dask worker` processes on 127.0.0.1 (for the one test
    that uses them: torn down right after it, not left running through the module)."""
    if not DASK.is_file():
        pytest.skip("the batch extra (dask.distributed) is not installed")
    d = tmp_path_factory.mktemp("dask")
    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    env = {**ENV, "DASK_DISTRIBUTED__WORKER__DAEMON": "False"}
    procs = [subprocess.Popen([str(DASK), "scheduler", "--host", "127.0.0.1", "--port",
                               str(port), "--no-dashboard"], stdout=subprocess.DEVNULL,
                              stderr=open(d / "scheduler.log", "w"), env=env,
                              start_new_session=True)]
    for k in range(2):
        procs.append(subprocess.Popen(
            [str(DASK), "worker", addr, "--nthreads", "1", "--nworkers", "1", "--no-dashboard",
             "--name", f"w{k}", "--local-directory", str(d / f"w{k}")],
            stdout=subprocess.DEVNULL, stderr=open(d / f"worker{k}.log", "w"), env=env,
            start_new_session=True))
    from distributed import Client

    with Client(addr, timeout=60) as c:
        c.wait_for_workers(2, timeout=120)
    yield addr, procs
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGTERM)
    for p in procs:
        try:
            p.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(timeout=10)
    assert all(p.poll() is not None for p in procs)  # torn down


def test_dask_cluster_batch_equals_local(work: Path, local_batch: Path, dask_cluster) -> None:
    addr, procs = dask_cluster
    out = work / "dask"
    p = _batch(str(work / "m.toml"), "--out", str(out), "--executor", "dask", "--address", addr)
    assert p.returncode == 1, p.stdout + p.stderr
    assert f"dask ({addr}), 2 worker(s)" in p.stdout
    assert _rows(out / "results.csv") == _rows(local_batch / "results.csv")
    for job in ("exp5-s00", "exp5-s01", "rec-s00", "rec-s01"):
        for f in ("map.json", "metrics.json", "estimates.csv"):
            assert (out / "jobs" / job / f).read_bytes() == \
                (local_batch / "jobs" / job / f).read_bytes()
    pids = {json.loads((out / "jobs" / f"{j}.json").read_text())["pid"]
            for j in ("exp5-s00", "exp5-s01", "broken-s00", "broken-s01", "rec-s00", "rec-s01")}
    assert len(pids) == 2  # both workers took jobs
    assert all(p.poll() is None for p in procs)


def _wait_for_record(folder: Path, proc: subprocess.Popen, timeout: float = 300) -> dict:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        for f in sorted(folder.glob("jobs/*.json")):
            if not f.name.endswith(".config.json"):
                try:
                    return json.loads(f.read_text())
                except ValueError:
                    pass
        assert proc.poll() is None, "the batch ended before any job did"
        time.sleep(0.2)
    raise AssertionError("no job finished")


def test_killed_worker_loses_no_finished_job_and_resume_completes(work: Path, local_batch: Path,
                                                                  capsys) -> None:
    """One local worker runs the two jobs in turn; it is killed after the first ended. The
    first job's run folder and record stay; the other is recorded as failed (its worker died);
    --resume runs just that one, keeps the first untouched, and the results are the local
    batch's."""
    out = work / "kill"
    proc = subprocess.Popen([SOUNDMAP, "batch", str(work / "kill.toml"), "--out", str(out),
                             "--workers", "1"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, env=ENV)
    first = _wait_for_record(out, proc)
    assert first["status"] == "ok"
    os.kill(first["pid"], signal.SIGKILL)  # the worker process, mid-way through the next job
    stdout, _ = proc.communicate(timeout=300)
    assert proc.returncode == 1, stdout
    rows = {r["job"]: r for r in _rows(out / "results.csv")}
    assert rows[first["job"]]["status"] == "ok"
    died = [r for r in rows.values() if r["status"] != "ok"]
    assert died and all("WorkerDied" in r["error"] for r in died), rows
    kept = out / "jobs" / first["job"] / "map.json"
    stamp = (kept.stat().st_mtime_ns, kept.read_bytes())
    p = _batch(str(work / "kill.toml"), "--out", str(out), "--resume", "--workers", "1",
               check=True)
    assert f"resume: {2 - len(died)} finished job(s) kept, {len(died)} to run" in p.stdout
    assert all(r["status"] == "ok" for r in _rows(out / "results.csv"))
    assert _rows(out / "results.csv") == _rows(local_batch / "results.csv")[:2]
    assert (kept.stat().st_mtime_ns, kept.read_bytes()) == stamp
    # a batch folder is not reused without --resume, nor resumed with another manifest (the
    # command's refusals, here in this process: the batch round trips above are subprocesses)
    from soundmap.cli import main

    capsys.readouterr()
    assert main(["batch", str(work / "kill.toml"), "--out", str(out)]) == 1
    assert "not empty" in capsys.readouterr().err
    assert main(["batch", str(work / "m.toml"), "--out", str(out), "--resume"]) == 1
    assert "another manifest" in capsys.readouterr().err


def test_view_writes_a_recording_of_the_run(local_batch: Path, tmp_path: Path,
                                           capsys) -> None:
    from soundmap.view import read_recording

    run = local_batch / "jobs" / "exp5-s01"
    rrd = tmp_path / "run.rrd"
    p = subprocess.run([SOUNDMAP, "view", str(run), "--out", str(rrd), "--no-open"],
                       capture_output=True, text=True, timeout=300, env=ENV)
    assert p.returncode == 0, p.stdout + p.stderr
    got = read_recording(rrd)
    for e in ("/world/robot/pose", "/world/robot/path", "/world/detections",
              "/world/streams/positions", "/world/truth/speakers", "/spectrum/image"):
        assert e in got, sorted(got)
    with (run / "poses.csv").open() as f:
        times = [float(r["t"]) for r in csv.DictReader(f)]
    pose_t = got["/world/robot/pose"]["t"]
    assert len(pose_t) == len(times)
    assert min(pose_t) == pytest.approx(times[0]) and max(pose_t) == pytest.approx(times[-1])
    sources = json.loads((run / "map.json").read_text())["sources"]
    ids = {e.split("/")[4] for e in got if e.startswith("/world/map/sources/")}
    assert sources and ids == {str(s["id"]) for s in sources}
    for s in sources:  # each appears when it was first seen
        assert got[f"/world/map/sources/{s['id']}"]["t"] == [pytest.approx(s["first_seen"])]
    # an existing recording is not overwritten (the refusal, in this process)
    from soundmap.cli import main

    capsys.readouterr()
    assert main(["view", str(run), "--out", str(rrd), "--no-open"]) == 1
    assert "run.rrd exists" in capsys.readouterr().err


def test_room_training_on_the_executor_gives_the_serial_frames() -> None:
    """room_training.collect on a 2-worker LocalExecutor: the same frames, in the same order,
    as serially (the default path is unchanged)."""
    import numpy as np

    from soundmap import room_training
    from soundmap.executors import LocalExecutor

    rng = np.random.default_rng(0)
    t = np.arange(3 * 16000) / 16000
    clips = {name: [(0.3 * np.sin(2 * np.pi * f * t) + 0.02 * rng.standard_normal(len(t))
                     ).astype(np.float32)] for name, f in (("low", 800.0), ("high", 2200.0))}
    # 1-s rooms (the executor distributes whole rooms; the frames of one room are the same code
    # either way): ~60 frames per run to compare, in 2 rooms, so a room lost or out of order shows
    serial = room_training.collect(clips, scenes=2, seed=0, workers=1, seconds=1.0)
    with LocalExecutor(2) as ex:
        pooled = room_training.collect(clips, scenes=2, seed=0, seconds=1.0, executor=ex)
    assert serial and sorted(serial) == sorted(pooled)
    for k in serial:
        assert len(serial[k]) > 0 and np.array_equal(serial[k], pooled[k])


def test_without_the_extras_the_message_names_them(tmp_path: Path) -> None:
    """dask.distributed and rerun made unimportable: each command says which extra to install."""
    (tmp_path / "m.toml").write_text(MANIFEST)
    code = ("import sys; sys.modules['distributed'] = None; sys.modules['rerun'] = None\n"
            "from soundmap.cli import main\n"
            f"a = main(['batch', {str(tmp_path / 'm.toml')!r}, '--out', "
            f"{str(tmp_path / 'out')!r}, '--executor', 'dask'])\n"
            f"b = main(['view', {str(tmp_path)!r}])\n"
            "sys.exit(10 * a + b)\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 11, p.stderr
    assert "install the batch extra, pip install 'soundmap[batch]'" in p.stderr
    assert "install the view extra, pip install 'soundmap[view]'" in p.stderr
    assert not (tmp_path / "out").exists()
