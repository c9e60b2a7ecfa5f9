"""Bounded resources (issue #12, acceptance 7): every parameter or header that sizes an
allocation or a loop, set to an absurd value, gets a clear error quickly, in a child process
limited to 2 GB of address space above its start-up size. A case that allocated past the limit
would die or raise MemoryError; one that looped would miss the per-case deadline."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DEADLINE_S = 10.0  # CPU seconds per case: a clear error long before 60 s

# name -> (argv of the soundmap CLI, or "core:" for a direct C++ call; the folder is {d})
CASES: dict[str, list[str]] = {
    "frontend.azimuth_step_deg = 0.001": ["run", "@run", "--config", "{d}/az.toml"],
    "frontend.subbands = 1e6": ["run", "@run", "--config", "{d}/subbands.toml"],
    "localization.global_particles = 1e9": ["run", "@filter", "--config", "{d}/particles.toml"],
    "localization.laser_rays = 1e9": ["run", "@filter", "--config", "{d}/rays.toml"],
    "an integer key = 1e30 (beyond C++ int)": ["run", "@run", "--config", "{d}/int.toml"],
    "triangulation.max_bearings = 1e9": ["run", "@run", "--config", "{d}/bearings.toml"],
    "triangulation.ransac_starts = 1e9": ["run", "@run", "--config", "{d}/starts.toml"],
    "tracking.window = 1e9 s": ["run", "@run", "--config", "{d}/window.toml"],
    "health.window = 1e9 s": ["run", "@run", "--config", "{d}/health.toml"],
    "source_map.max_chunks = 1e9": ["run", "@run", "--config", "{d}/chunks.toml"],
    "map resolution 1e-6 m": ["run", "@filter_map", "{d}/fine.yaml"],
    "map image header 100000 x 100000 (Python)": ["robot", "plan", "--map", "{d}/huge.yaml",
                                                  "--start", "0,0,0", "--goal", "1,1",
                                                  "--out", "{d}/plan_out"],
    "map image header 100000 x 100000 (C++ loader)": ["core:load_ros", "{d}/huge.yaml"],
    "planning.rate_hz = 1e9": ["robot", "plan", "--map", "{d}/room.yaml", "--start", "0,0,0",
                               "--goal", "1,1", "--out", "{d}/plan_out",
                               "--config", "{d}/plan_rate.toml"],
    "planning.robot_radius = 1e6 m": ["robot", "plan", "--map", "{d}/room.yaml", "--start",
                                      "0,0,0", "--goal", "1,1", "--out", "{d}/plan_out",
                                      "--config", "{d}/radius.toml"],
    "planning.max_accel = 1e-9 m/s^2": ["robot", "plan", "--map", "{d}/room.yaml", "--start",
                                        "0,0,0", "--goal", "1,1", "--out", "{d}/plan_out",
                                        "--config", "{d}/accel.toml"],
    "scenario duration = 1e9 s": ["sim", "render", "{d}/long.toml", "--out", "{d}/sim_out"],
    "scenario trajectory speed = 1e-9 m/s": ["sim", "render", "{d}/slow.toml", "--out",
                                             "{d}/sim_out"],
    "scenario room 1e6 m": ["sim", "render", "{d}/bigroom.toml", "--out", "{d}/sim_out"],
    "scenario rt20 = 1e6 s": ["sim", "render", "{d}/rt.toml", "--out", "{d}/sim_out"],
    "scenario render.pose_step_s = 1e-9": ["sim", "render", "{d}/steps.toml", "--out",
                                           "{d}/sim_out"],
    "demo --duration 1e9": ["demo", "--duration", "1e9", "--out", "{d}/demo_out"],
    "explore --budget-s 1e9": ["explore", "--budget-s", "1e9", "--out", "{d}/explore_out"],
    "WAV header at 1 Hz (localize resamples)": ["localize", "--audio", "{d}/slow.wav",
                                                "--array", "{d}/array.json", "--csv",
                                                "{d}/loc.csv"],
    "WAV header at 1 Hz (run --resample)": ["run", "@run_slow_audio", "--resample"],
    "FLAC header claiming 2^36 frames (read whole)": ["localize", "--audio", "{d}/huge.flac",
                                                      "--array", "{d}/array4.json", "--csv",
                                                      "{d}/loc.csv"],
    "scans .npz header claiming 1e10 x 181": ["run", "@filter_scans", "{d}/hugescans.npz"],
    "batch sweep of 10 keys x 10 values (1e10 jobs)": ["batch", "{d}/sweep.toml", "--out",
                                                       "{d}/batch_out"],
}


def _toml(section: str, key: str, value: str) -> str:
    return f"[{section}]\n{key} = {value}\n"


def make_inputs(d: Path) -> None:
    """The base run (tools/bad_inputs.py) plus one broken input per case."""
    import numpy as np
    import soundfile as sf

    sys.path.insert(0, str(ROOT / "tools"))
    from bad_inputs import MAP_YAML, SCENE
    from soundmap.io import ArrayGeometry, write_audio

    geo = ArrayGeometry.load("soundmap32")
    (d / "array.json").write_text(json.dumps({"name": "a32", "mics": geo.mics.tolist()}))
    rng = np.random.default_rng(0)
    write_audio(d / "rec.wav", rng.normal(0, 0.05, (32, 8000)).astype(np.float32), 16000)
    t = np.linspace(0.0, 0.5, 11)
    (d / "poses.csv").write_text("t,x,y,theta\n" + "".join(
        f"{v:.4f},{0.1 * v:.4f},0.0,0.0\n" for v in t))
    ts = np.arange(0.0, 0.55, 0.1)
    (d / "odom.csv").write_text("t,dx,dy,dtheta\n" + "".join(f"{v:.4f},0.01,0.0,0.0\n"
                                                               for v in ts))
    np.savez(d / "scans.npz", t=ts, ranges=np.full((len(ts), 181), 3.0))
    img = np.full((80, 120), 254, np.uint8)
    img[0, :] = img[-1, :] = img[:, 0] = img[:, -1] = 0
    (d / "room.pgm").write_bytes(b"P5\n120 80\n255\n" + img.tobytes())
    (d / "room.yaml").write_text(MAP_YAML)
    for name, (sec, key, val) in {
        "az": ("frontend", "azimuth_step_deg", "0.001"),
        "subbands": ("frontend", "subbands", "1000000"),
        "particles": ("localization", "global_particles", "1000000000"),
        "rays": ("localization", "laser_rays", "1000000000"),
        "int": ("tracking", "min_observations", "1" + "0" * 30),
        "bearings": ("triangulation", "max_bearings", "1000000000"),
        "starts": ("triangulation", "ransac_starts", "1000000000"),
        "window": ("tracking", "window", "1e9"),
        "health": ("health", "window", "1e9"),
        "chunks": ("source_map", "max_chunks", "1000000000"),
        "plan_rate": ("planning", "rate_hz", "1e9"),
        "radius": ("planning", "robot_radius", "1e6"),
        "accel": ("planning", "max_accel", "1e-9"),
    }.items():
        (d / f"{name}.toml").write_text(_toml(sec, key, val))
    (d / "fine.yaml").write_text(MAP_YAML.replace("resolution: 0.1", "resolution: 0.000001"))
    (d / "huge.pgm").write_bytes(b"P5\n100000 100000\n255\n" + b"\xfe" * 4096)
    (d / "huge.yaml").write_text(MAP_YAML.replace("room.pgm", "huge.pgm"))
    scene = {
        "long": SCENE.replace("duration = 0.5", "duration = 1e9"),
        "slow": SCENE.replace("speed = 0.4", "speed = 1e-9"),
        "bigroom": SCENE.replace("size = [8.0, 6.0, 3.0]", "size = [1e6, 1e6, 3.0]"),
        "rt": SCENE.replace("rt20 = 0.15", "rt20 = 1e6"),
        "steps": SCENE + "\n[render]\npose_step_s = 1e-9\n",
    }
    for name, text in scene.items():
        assert text != SCENE or name == "steps", name
        (d / f"{name}.toml").write_text(text)
    x = np.random.default_rng(0).normal(0, 0.05, (16000, 32)).astype(np.float32)
    sf.write(str(d / "slow.wav"), x, 1, subtype="FLOAT")
    # a FLAC whose STREAMINFO claims 2^36 samples: 4 channels (the array4 file)
    sf.write(str(d / "huge.flac"), x[:, :4], 16000, subtype="PCM_16")
    raw = bytearray((d / "huge.flac").read_bytes())
    info = raw.index(b"fLaC") + 8  # STREAMINFO body: total samples in bits 108..143
    word = int.from_bytes(raw[info + 13:info + 18], "big")
    word = (word & ~((1 << 36) - 1)) | ((1 << 36) - 1)
    raw[info + 13:info + 18] = word.to_bytes(5, "big")
    (d / "huge.flac").write_bytes(bytes(raw))
    geo = json.loads((d / "array.json").read_text())
    (d / "array4.json").write_text(json.dumps({"name": "a4", "mics": geo["mics"][:4]}))
    # an uncompressed .npz whose ranges header claims 1e10 x 181 float64
    import io

    buf = io.BytesIO()
    np.savez(buf, t=ts, ranges=np.full((len(ts), 181), 3.0))
    data = buf.getvalue()
    old, new = f"'shape': ({len(ts)}, 181), }}".encode(), b"'shape': (10000000000, 181), }"
    k = data.index(old)
    end = data.index(b"\n", k)  # the header is padded with spaces: keep its length
    data = data[:k] + new + data[k + len(old):end - (len(new) - len(old))] + data[end:]
    assert len(data) == len(buf.getvalue())
    (d / "hugescans.npz").write_bytes(data)
    keys = [f'"tracking.{k}"' for k in ("epsilon", "d_threshold", "time_limit",
                                         "occlusion_deg", "window", "prediction_window",
                                         "duplicate_gate_deg", "max_join_deg")]
    keys += ['"triangulation.min_baseline"', '"triangulation.max_range"']
    sweep = "".join(f"{k} = [{', '.join(str(1.0 + i) for i in range(10))}]\n" for k in keys)
    (d / "sweep.toml").write_text('[[job]]\nkind = "run"\naudio = "rec.wav"\narray = '
                                  '"array.json"\nposes = "poses.csv"\n\n[sweep]\n' + sweep)


CHILD = textwrap.dedent("""
    import contextlib, io, json, resource, signal, sys, time
    import soundmap._robot, soundmap.cli
    from soundmap.errors import SoundmapError
    vm = next(int(l.split()[1]) * 1024 for l in open("/proc/self/status")
              if l.startswith("VmSize"))
    lim = vm + 2 * 2**30
    resource.setrlimit(resource.RLIMIT_AS, (lim, lim))
    cases = json.loads(sys.argv[1])
    def alarm(*_):
        raise TimeoutError("CPU-time deadline")
    # the deadline counts this process's CPU time: the machine may be busy with other work
    signal.signal(signal.SIGPROF, alarm)
    out = {}
    for name, argv in cases.items():
        err = io.StringIO()
        t0 = time.process_time()
        signal.setitimer(signal.ITIMER_PROF, float(sys.argv[2]))
        try:
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
                if argv[0] == "core:load_ros":
                    try:
                        soundmap._robot.OccupancyMap.load_ros(argv[1])
                        code = 0
                    except (RuntimeError, ValueError) as e:
                        print(f"soundmap: error: {e}", file=sys.stderr)
                        code = 1
                else:
                    code = soundmap.cli.main(argv)
            what = err.getvalue()
        except BaseException as e:
            code, what = -1, f"{type(e).__name__}: {e}"
        finally:
            signal.setitimer(signal.ITIMER_PROF, 0)
        out[name] = {"code": code, "stderr": what, "s": time.process_time() - t0}
        print(json.dumps({name: out[name]}), flush=True)
""")


def _argv(argv: list[str], d: Path) -> list[str]:
    run = ["--audio", f"{d}/rec.wav", "--array", f"{d}/array.json", "--poses",
           f"{d}/poses.csv", "--out", f"{d}/out"]
    filt = ["--audio", f"{d}/rec.wav", "--array", f"{d}/array.json", "--odometry",
            f"{d}/odom.csv", "--scans", f"{d}/scans.npz", "--map", f"{d}/room.yaml",
            "--out", f"{d}/out"]
    out: list[str] = []
    it = iter(argv)
    for a in it:
        if a == "@run":
            out += run
        elif a == "@filter":
            out += filt
        elif a == "@filter_map":
            out += filt[:filt.index("--map") + 1] + [next(it).format(d=d)] + ["--out",
                                                                               f"{d}/out"]
        elif a == "@filter_scans":
            f = list(filt)
            f[f.index("--scans") + 1] = next(it).format(d=d)
            out += f
        elif a == "@run_slow_audio":
            out += ["--audio", f"{d}/slow.wav"] + run[2:]
        else:
            out.append(a.format(d=d))
    return out


@pytest.fixture(scope="module")
def results(tmp_path_factory) -> dict[str, dict]:
    d = tmp_path_factory.mktemp("limits")
    make_inputs(d)
    cases = {name: _argv(argv, d) for name, argv in CASES.items()}
    env = dict(os.environ, OMP_NUM_THREADS="1")
    flags = ["-S"] if sys.flags.no_site else []  # a worktree run: the child imports the same tree
    p = subprocess.run([sys.executable, *flags, "-c", CHILD, json.dumps(cases),
                        str(int(DEADLINE_S))],
                       capture_output=True, text=True, timeout=60 + DEADLINE_S * len(cases),
                       env=env, cwd=d)
    got: dict[str, dict] = {}
    for line in p.stdout.splitlines():
        if line.startswith("{"):
            got.update(json.loads(line))
    assert p.returncode == 0, f"the child died (code {p.returncode}) after {list(got)[-1:]}: " \
                              f"{p.stderr[-2000:]}"
    return got


@pytest.mark.parametrize("name", list(CASES))
def test_absurd_size_gets_a_clear_error_quickly(results: dict[str, dict], name: str) -> None:
    r = results[name]
    lines = [x for x in r["stderr"].splitlines() if x.strip() and "warning" not in x]
    assert r["code"] == 1, f"{name}: exit {r['code']}: {r['stderr'][-600:]}"
    assert len(lines) == 1 and lines[0].startswith("soundmap"), r["stderr"]
    assert "limit" in lines[0] or "at most" in lines[0] or "outside" in lines[0], lines[0]
    assert r["s"] < DEADLINE_S, f"{name}: {r['s']:.1f} CPU s"


def test_cpp_states_the_same_map_limits() -> None:
    """cpp/include/soundmap/occupancy_map.hpp and soundmap.limits hold the same numbers."""
    import re

    from soundmap import limits

    h = (ROOT / "cpp/include/soundmap/occupancy_map.hpp").read_text()

    def const(name: str) -> float:
        m = re.search(rf"{name} = ([0-9.']+);", h)
        assert m, name
        return float(m.group(1).replace("'", ""))

    assert const("kMaxCells") == limits.MAX_MAP_CELLS
    assert const("kMinResolution") == limits.MIN_MAP_RESOLUTION
    assert const("kMaxResolution") == limits.MAX_MAP_RESOLUTION
    assert const("kMaxInflationCells") == limits.MAX_INFLATION_CELLS
