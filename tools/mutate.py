#!/usr/bin/env python3
"""Mutation check (issue #21): does the test suite fail when a stage is deliberately broken?

Each mutation below is one plausible broken implementation (a sign error, a lazy shortcut, a
stage that ignores its input). The script applies them one at a time to a COPY of the committed
tree, runs the tests that should catch it, restores the file and prints a table: every mutation
must be *killed* (its tests fail). Nothing under the checkout is ever written.

    .venv/bin/python tools/mutate.py                 # all mutations (~15-25 min on 2 cores)
    .venv/bin/python tools/mutate.py --only mlf_grid_peak pcms_model0
    .venv/bin/python tools/mutate.py --list

How: `git archive HEAD` of the checkout is synced into WORK/src (only changed files are written,
so the C++ build stays incremental), the built sound library and models are copied in, and the
C++ extension is built in WORK/build with CMake + Ninja (Release, as tools/setup.sh; under
`nice`). Tests run with PYTHONPATH=WORK/src/python, the editable install's finder switched off
(a sitecustomize in WORK/site), a private simulator cache per mutation and the copy's own _core
and _robot. A baseline run of every selected test on the unmutated copy must pass first, or the
table means nothing. Exit status 0 only if every mutation was killed.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tarfile
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
PY = Path(sys.executable)
T = "tests/python/"


@dataclass
class Mutation:
    name: str
    what: str  # the broken implementation, in words
    path: str  # file inside the tree
    edits: list[tuple[str, str]]  # (exact original text, replacement); each must occur once
    tests: list[str]  # pytest node ids that must fail
    result: str = ""
    failed: list[str] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def cpp(self) -> bool:
        return self.path.startswith("cpp/")


MUTATIONS = [
    Mutation(
        "dsbf_steering_sign", "DSBF steering delays with the wrong sign", "cpp/src/dsbf.cpp",
        [("  return (rel_.transpose() * u) / kSpeedOfSound;\n",
          "  return -(rel_.transpose() * u) / kSpeedOfSound;\n")],
        [T + "test_frontend.py::test_one_source"]),
    Mutation(
        "mlf_grid_peak", "MLF returns the grid peak (no sub-grid fit)", "cpp/src/mlf.cpp",
        [("    double az = (c.index + delta) * step_;\n",
          "    double az = c.index * step_ + 0.0 * delta;\n")],
        [T + "test_frontend.py::test_one_source"]),
    Mutation(
        "fbs_one_source", "FBS gives every bin to the first source", "cpp/src/fbs.cpp",
        [("      s.owner[k] = static_cast<int>(arg);\n",
          "      arg = 0;\n      s.owner[k] = 0;\n")],
        [T + "test_frontend.py::test_fbs_sir_gain"]),
    Mutation(
        "frontend_no_detections", "the front-end reports no detections at all",
        "cpp/src/frontend.cpp",
        [("  r.detections = mlf_.fit(r.spectrum);\n",
          "  r.detections = mlf_.fit(r.spectrum);\n  r.detections.clear();\n")],
        [T + "test_frontend.py::test_reverberant_spurious"]),
    Mutation(
        "pcms_model0", "PCMs always picks model 0", "cpp/src/pcms.cpp",
        [("  r.model = close && clear ? r.nearest : -1;\n",
          "  r.model = 0;\n  (void)close;\n  (void)clear;\n")],
        [T + "test_pcms.py::test_acceptance_1_single_frames_held_out",
         T + "test_pcms.py::test_distances_and_decisions_recomputed_in_numpy_from_the_saved_file"]),
    Mutation(
        "tracking_merge_all", "tracking puts every observation into one stream",
        "cpp/src/tracking.cpp",
        [("    if (stream_of_obs[m] >= 0) {\n"
          "      index = static_cast<size_t>(stream_of_obs[m]);\n",
          "    if (!live_.empty()) {\n      index = 0;\n")],
        [T + "test_mapping.py::test_acceptance_1_no_swaps_through_the_crossing"]),
    Mutation(
        "triangulation_robot_pos", "triangulation returns the robot position",
        "cpp/src/triangulation.cpp",
        [("  est.kind = EstimateKind::Position;\n  est.reason.clear();\n",
          "  est.position = Eigen::Vector2d(x[n - 1], y[n - 1]);\n"
          "  est.kind = EstimateKind::Position;\n  est.reason.clear();\n")],
        [T + "test_mapping.py::test_acceptance_2_error_vs_travel_angle"]),
    Mutation(
        "filter_ignores_scans", "the particle filter ignores the laser scans (odometry only)",
        "cpp/src/localization.cpp",
        [("    const bool ok = std::isfinite(r) && r > 0 && r < c.laser.max_range;\n",
          "    const bool ok = false && std::isfinite(r) && r > 0 && r < c.laser.max_range;\n"),
         ("    if (!(std::isfinite(r) && r > 0 && r < c.laser.max_range)) continue;\n",
          "    if (true || !(std::isfinite(r) && r > 0 && r < c.laser.max_range))"
          " continue;\n")],
        [T + "test_robot.py::test_tracking_on_a_planned_drive"]),
    Mutation(
        "planner_ignores_obstacles", "A* plans on the grid as if it had no obstacles",
        "cpp/src/planning.cpp",
        [("  const double r = m.resolution(), rd = r * std::sqrt(2.0);\n",
          "  const double r = m.resolution(), rd = r * std::sqrt(2.0);\n"
          "  struct NoWalls { int w, h; bool is_free(int x, int y) const {\n"
          "    return x >= 0 && y >= 0 && x < w && y < h; } } mm{W, H};\n"),
         ("      if (!m.is_free(x, y)) continue;\n"
          "      if (m.is_free(x + 1, y)) boost::add_edge(idx(x, y), idx(x + 1, y), r, g);\n"
          "      if (m.is_free(x, y + 1)) boost::add_edge(idx(x, y), idx(x, y + 1), r, g);\n",
          "      if (!mm.is_free(x, y)) continue;\n"
          "      if (mm.is_free(x + 1, y)) boost::add_edge(idx(x, y), idx(x + 1, y), r, g);\n"
          "      if (mm.is_free(x, y + 1)) boost::add_edge(idx(x, y), idx(x, y + 1), r, g);\n"),
         ("      if (m.is_free(x + 1, y + 1) && m.is_free(x + 1, y) && m.is_free(x, y + 1))\n",
          "      if (mm.is_free(x + 1, y + 1) && mm.is_free(x + 1, y) && mm.is_free(x, y + 1))\n"),
         ("      if (m.is_free(x - 1, y + 1) && m.is_free(x - 1, y) && m.is_free(x, y + 1))\n",
          "      if (mm.is_free(x - 1, y + 1) && mm.is_free(x - 1, y) && mm.is_free(x, y + 1))\n")],
        [T + "test_robot.py::test_astar_length_equals_dijkstra_on_the_inflated_grid"]),
    Mutation(
        "sim_no_reverb", "the simulator drops the reverberation (no diffuse tail)",
        "python/soundmap/sim/acoustics.py",
        [("        if not self.tail_env:\n            return out\n",
          "        if True:\n            return out\n")],
        [T + "test_sim.py::test_acceptance2_rt20_calibrated_paper_room"]),
    Mutation(
        "sim_noise_20db_low", "the simulator's diffuse noise is 20 dB below the requested SNR",
        "python/soundmap/sim/render.py",
        [("        noise *= math.sqrt(p_sig / 10 ** (scn.snr_db / 10)"
          " / float(np.mean(noise**2)))\n",
          "        noise *= 0.1 * math.sqrt(p_sig / 10 ** (scn.snr_db / 10)"
          " / float(np.mean(noise**2)))\n")],
        [T + "test_sim.py::test_moving_render_outputs_cache_and_noise"]),
    Mutation(
        "rt20_estimator_scale", "the RT20 estimator extrapolates the -5..-25 dB slope to 50 dB",
        "python/soundmap/sim/acoustics.py",
        [("    return float(-60.0 / slope) if slope < 0 else float(\"nan\")\n",
          "    return float(-50.0 / slope) if slope < 0 else float(\"nan\")\n")],
        [T + "test_sim.py::test_rt20_estimator_on_synthetic_decays_of_known_t60"]),
    Mutation(
        "evaluate_unknown_correct", "evaluate counts an unknown label as correct",
        "python/soundmap/evaluate.py",
        [('    return "unknown" if label == "unknown" else ("correct" if label == truth else '
          '"wrong")\n',
          '    return "correct" if label in ("unknown", truth) else "wrong"\n')],
        [T + "test_evaluate.py"]),
    Mutation(
        "map_sources_labels_free", "the map-source scorer counts every matched label correct",
        "python/soundmap/evaluate.py",
        [('        labels[_outcome(str(src.get("label", "unknown")), sp.label)] += 1\n',
          '        labels["correct"] += 1\n')],
        [T + "test_evaluate.py::test_map_source_scorer_controls"]),
    Mutation(
        "map_sources_no_gate", "the map-source scorer matches sources at any distance",
        "python/soundmap/evaluate.py",
        [("                if d <= source_gate_m:\n",
          "                if d <= source_gate_m or True:\n")],
        [T + "test_evaluate.py::test_map_source_scorer_controls"]),
    Mutation(
        "tracking_scorer_blind", "score_tracking never counts a swap",
        "python/soundmap/mapping_scenes.py",
        [("        score.swaps += _longest_foreign_run(seq, main) >= run\n",
          "        score.swaps += 0 * (_longest_foreign_run(seq, main) >= run)\n")],
        [T + "test_mapping.py::test_tracking_scorer_controls"]),
    Mutation(
        "pcms_no_rejection", "PCMs never rejects (the unknown threshold is ignored)",
        "python/soundmap/pcms.py",
        [("    d.unknown_scale = float(cfg.unknown_scale)\n",
          "    d.unknown_scale = 1e6 * float(cfg.unknown_scale)\n")],
        [T + "test_pcms.py::test_acceptance_1_single_frames_held_out"]),
    Mutation(
        "room_frames_ignored", "PCMs training ignores the room-condition frames",
        "python/soundmap/pcms.py",
        [("            if frames and label in frames and len(frames[label]):\n",
          "            if False and frames and label in frames and len(frames[label]):\n")],
        [T + "test_room_training.py::test_train_with_room_frames_and_calibration_on_them"]),
]


def run(cmd, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, check=False, text=True, capture_output=True, **kw)


def sync_tree(src: Path) -> str:
    """Bring src to the checkout's HEAD, writing only files whose bytes differ (mtimes of
    unchanged files stay, so Ninja rebuilds only what changed)."""
    head = run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"]).stdout.strip()
    src.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        tar = Path(tmp) / "head.tar"
        with open(tar, "wb") as fh:
            subprocess.run(["git", "-C", str(REPO), "archive", "HEAD"], stdout=fh, check=True)
        with tarfile.open(tar) as tf:
            for member in tf.getmembers():
                if not member.isfile():
                    continue
                data = tf.extractfile(member).read()
                dest = src / member.name
                if dest.is_file() and dest.read_bytes() == data:
                    continue
                dest.parent.mkdir(parents=True, exist_ok=True)
                dest.write_bytes(data)
    data_src = REPO / "python/soundmap/data"
    for sub in ("library", "models"):  # built by `soundmap data prepare`, git-ignored
        if (data_src / sub).is_dir() and not (src / "python/soundmap/data" / sub).is_dir():
            shutil.copytree(data_src / sub, src / "python/soundmap/data" / sub)
    return head


def build(src: Path, bld: Path, log: Path) -> bool:
    if not (bld / "build.ninja").is_file():
        pybind = run([str(PY), "-m", "pybind11", "--cmakedir"]).stdout.strip()
        cfg = ["nice", "-n", "10", str(PY.parent / "cmake"), "-S", str(src), "-B", str(bld),
               "-G", "Ninja", "-DCMAKE_BUILD_TYPE=Release", "-DSOUNDMAP_BUILD_PYTHON=ON",
               "-DSOUNDMAP_BUILD_TESTS=OFF", "-DSOUNDMAP_BUILD_EXAMPLES=OFF",
               f"-DPython_EXECUTABLE={PY}", f"-Dpybind11_DIR={pybind}"]
        p = run(cfg)
        log.write_text(p.stdout + p.stderr)
        if p.returncode:
            return False
    p = run(["nice", "-n", "10", str(PY.parent / "cmake"), "--build", str(bld), "-j2"])
    with open(log, "a") as fh:
        fh.write(p.stdout + p.stderr)
    return p.returncode == 0


SITECUSTOMIZE = """\
# Written by tools/mutate.py: the venv's editable install of soundmap (a meta-path finder and a
# .pth entry for the checkout) would import the checkout instead of the mutated copy.
import sys
sys.meta_path[:] = [f for f in sys.meta_path
                    if not getattr(type(f), "__module__", "").startswith("_editable_skbc")]
sys.path[:] = [p for p in sys.path if p != {checkout!r}]
"""


def test_env(src: Path, work: Path) -> dict[str, str]:
    site = work / "site"
    site.mkdir(parents=True, exist_ok=True)
    (site / "sitecustomize.py").write_text(SITECUSTOMIZE.format(checkout=str(REPO / "python")))
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(str(p) for p in (site, src / "python",
                                                         src / "tests/python"))
    return env


def pytest(src: Path, work: Path, tests: list[str], cache: str) -> tuple[int, list[str], str]:
    env = test_env(src, work)
    env.update({
        "SOUNDMAP_SIM_CACHE": str(work / "simcache" / cache),
        "MPLCONFIGDIR": str(work / "mpl"),
        "MPLBACKEND": "Agg",
    })
    # -n 0: one process (pyproject's -n auto would turn -x's stop into rc 2, "interrupted")
    p = run(["nice", "-n", "10", str(PY), "-m", "pytest", "-q", "-x", "-n", "0", "-p",
             "no:cacheprovider", "--rootdir", str(src), *tests], cwd=src, env=env)
    failed = [ln.split(" ", 1)[1].split(" - ")[0] for ln in p.stdout.splitlines()
              if ln.startswith(("FAILED ", "ERROR "))]
    return p.returncode, failed, p.stdout[-3000:] + p.stderr[-2000:]


def check_imports(src: Path, work: Path) -> None:
    env = test_env(src, work)
    p = run([str(PY), "-c", "import soundmap, soundmap._core as c, soundmap._robot as r; "
             "print(soundmap.__file__); print(c.__file__); print(r.__file__)"], env=env, cwd=work)
    where = p.stdout.split()
    if p.returncode or len(where) != 3 or not all(w.startswith(str(src)) for w in where):
        sys.exit(f"mutate: the copy's soundmap is not the one imported: {p.stdout}{p.stderr}")


def apply(src: Path, m: Mutation) -> bytes:
    f = src / m.path
    orig = f.read_bytes()
    text = orig.decode()
    for old, new in m.edits:
        n = text.count(old)
        if n != 1:
            raise RuntimeError(f"{m.name}: expected text found {n} times in {m.path}: {old!r}")
        text = text.replace(old, new)
    f.write_text(text)
    return orig


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", type=Path, default=Path("/tmp/mutate-work"),
                    help="work folder (copy of the tree, build, caches); default %(default)s")
    ap.add_argument("--only", nargs="+", metavar="NAME", help="run only these mutations")
    ap.add_argument("--list", action="store_true", help="list the mutations and exit")
    ap.add_argument("--no-baseline", action="store_true",
                    help="skip the unmutated run of the selected tests (not recommended)")
    a = ap.parse_args(argv)
    muts = [m for m in MUTATIONS if not a.only or m.name in a.only]
    if a.list or not muts:
        for m in MUTATIONS:
            print(f"{m.name:28s} {m.path:34s} {m.what}")
        return 0 if a.list else 2
    work = a.work.resolve()
    if work == REPO or REPO in work.parents:
        sys.exit("mutate: --work must be outside the checkout (it is never modified in place)")
    src, bld = (work / "src").resolve(), (work / "build").resolve()
    head = sync_tree(src)
    print(f"mutate: checkout HEAD {head} copied to {src}; building in {bld}", flush=True)
    if not build(src, bld, work / "build.log"):
        sys.exit(f"mutate: the unmutated copy does not build, see {work / 'build.log'}")
    check_imports(src, work)
    tests = sorted({t for m in muts for t in m.tests})
    if not a.no_baseline:
        t0 = time.time()
        rc, failed, out = pytest(src, work, tests, "baseline")
        print(f"baseline: {len(tests)} test targets, rc {rc}, {time.time() - t0:.0f} s", flush=True)
        if rc != 0:
            print(out)
            sys.exit("mutate: the unmutated tests fail; fix that first")
    dirty_cpp = False
    for m in muts:
        t0 = time.time()
        try:
            orig = apply(src, m)
        except RuntimeError as e:  # the code moved on: this mutation needs updating
            m.result = "NOT APPLIED"
            print(f"  {m.name:28s} {m.result}: {e}", flush=True)
            continue
        try:
            if m.cpp or dirty_cpp:
                if not build(src, bld, work / f"build-{m.name}.log"):
                    m.result = "BUILD ERROR"
                    continue
                dirty_cpp = m.cpp
            rc, m.failed, out = pytest(src, work, m.tests, m.name)
            m.result = {0: "SURVIVED", 1: "killed"}.get(rc, f"error (pytest rc {rc})")
            if rc not in (0, 1):
                (work / f"pytest-{m.name}.log").write_text(out)
        finally:
            (src / m.path).write_bytes(orig)
            m.seconds = time.time() - t0
        print(f"  {m.name:28s} {m.result:10s} {m.seconds:5.0f} s  "
              f"{', '.join(f.split('/')[-1] for f in m.failed)}", flush=True)
    if dirty_cpp:
        build(src, bld, work / "build-restore.log")  # leave the copy's build unmutated
    print(f"\nMutation check on {head} ({len(muts)} mutations, one at a time):\n")
    w = max(len(m.name) for m in muts)
    print(f"| {'mutation':{w}s} | broken implementation | file | result | failing tests |")
    print(f"|{'-' * (w + 2)}|---|---|---|---|")
    for m in muts:
        fails = ", ".join(f.split("/")[-1] for f in m.failed) or "-"
        print(f"| {m.name:{w}s} | {m.what} | {m.path} | {m.result} | {fails} |")
    killed = sum(m.result == "killed" for m in muts)
    # a mutation whose text is gone (NOT APPLIED) counts as not killed: update it
    print(f"\n{killed} of {len(muts)} mutations killed")
    return 0 if killed == len(muts) else 1


if __name__ == "__main__":
    sys.exit(main())
