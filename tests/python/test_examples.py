"""The C++ examples' outputs (issue #21): the ctest smoke runs of stft_info, localize_wav and
robot_drive check only the exit code; here their printed and written results are checked against
what the inputs imply. The examples are installed next to the venv's python by tools/setup.sh."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).resolve().parents[2] / "python" / "soundmap" / "data"
ARRAY = DATA / "arrays" / "soundmap32.json"


def _exe(name: str) -> str:
    """The installed example, or the one in SOUNDMAP_EXAMPLES (a developer build's
    build/<dir>/cpp/examples, to test a tree's own build)."""
    p = Path(os.environ.get("SOUNDMAP_EXAMPLES", Path(sys.executable).parent)) / name
    assert p.is_file(), f"{name} not installed next to {sys.executable} (run tools/setup.sh)"
    return str(p)


def _run(*args: str) -> subprocess.CompletedProcess:
    p = subprocess.run(list(args), capture_output=True, text=True, timeout=300, check=False)
    assert p.returncode == 0, p.stderr
    return p


def test_stft_info_describes_the_array_and_the_frames():
    out = _run(_exe("stft_info"), str(ARRAY)).stdout
    assert "32 mics" in out and "aperture 0.600 m" in out
    assert "1024 samples at 16000 Hz, hop 512, 513 bins of 15.625 Hz" in out


def test_localize_wav_finds_the_two_synthetic_sources(tmp_path):
    """--synthetic plays two far-field harmonic sources at 40 and 160 deg: every frame must
    report both within 1 deg (measured: at most 0.55 deg) and nothing else."""
    out = tmp_path / "det.csv"
    p = _run(_exe("localize_wav"), str(ARRAY), "--synthetic", str(out))
    assert "real time" in p.stdout + p.stderr
    rows = list(csv.DictReader(out.open()))
    frames = sorted({r["t"] for r in rows})
    assert len(frames) >= 25
    for t in frames:
        az = sorted(float(r["azimuth_deg"]) for r in rows if r["t"] == t)
        assert len(az) == 2 and az == pytest.approx([40.0, 160.0], abs=1.0), (t, az)


def test_robot_drive_localizes_along_its_plan(tmp_path):
    p = _run(_exe("robot_drive"), str(DATA / "maps" / "paper_room.yaml"), str(tmp_path),
             "--seconds", "20")
    line = next(ln for ln in p.stdout.splitlines() if "RMSE" in ln)
    rmse = float(line.split("RMSE")[1].split("m,")[0])
    assert rmse <= 0.01, line  # measured 0.0018 m
    d = np.genfromtxt(tmp_path / "drive.csv", delimiter=",", names=True)
    assert len(d) == 200 and np.all(np.diff(d["t"]) > 0)
    err = np.hypot(d["x"] - d["true_x"], d["y"] - d["true_y"])
    assert np.sqrt(np.mean(err**2)) == pytest.approx(rmse, abs=1e-3)  # the printed RMSE is this
    travelled = np.sum(np.hypot(np.diff(d["true_x"]), np.diff(d["true_y"])))
    assert 6.0 <= travelled <= 8.5  # 20 s at the 0.4 m/s mean speed
    assert (tmp_path / "drive.png").stat().st_size > 10_000


@pytest.mark.parametrize("health", [False, True], ids=["poses", "poses-with-health"])
def test_map_recording_over_a_model_file_writes_what_soundmap_run_writes(tmp_path, health):
    """Issue #14: map_recording and `soundmap run` are one AuditionChain: with the model file
    run uses, the four outputs are byte-identical (4 s of paper-exp5, two talkers crossing);
    with a health column, lost / ambiguous frames stay out of the map in both."""
    from soundmap.cli import main
    from soundmap.io import Poses, read_poses, write_poses
    from soundmap.library import room_models_path
    from soundmap.sim import Scenario, render

    sim = render(Scenario.load("paper-exp5"), out_dir=tmp_path / "sim", duration=4.0)
    wav, poses = sim.out_dir / "audio.wav", sim.out_dir / "poses.csv"
    if health:
        p = read_poses(poses)
        h = np.full(len(p.t), "tracking", dtype=object)
        for state, (a, b) in {"uncertain": (0.8, 1.3), "lost": (1.6, 2.1),
                              "ambiguous": (2.6, 2.9)}.items():
            h[(p.t >= a) & (p.t < b)] = state
        poses = tmp_path / "poses-health.csv"
        write_poses(poses, Poses(p.t, p.x, p.y, p.theta, h))
    assert main(["run", "--audio", str(wav), "--array", "soundmap32", "--poses", str(poses),
                 "--out", str(tmp_path / "py")]) == 0
    p = _run(_exe("map_recording"), "--audio", str(wav), "--array", str(ARRAY), "--poses",
             str(poses), "--models", str(room_models_path()), "--out", str(tmp_path / "cpp"))
    assert "audition chain" in p.stdout
    for name in ("map.json", "estimates.csv", "observations.csv", "poses.csv"):
        assert (tmp_path / "cpp" / name).read_bytes() == (tmp_path / "py" / name).read_bytes(), name
    rows = list(csv.DictReader((tmp_path / "cpp" / "estimates.csv").open()))
    assert any(r["kind"] == "position" for r in rows)  # the comparison covers positions
    obs = list(csv.DictReader((tmp_path / "cpp" / "observations.csv").open()))
    seen = {r["pose_health"] for r in obs}
    assert seen == ({"tracking", "uncertain", "lost", "ambiguous"} if health else {"tracking"})
    # untrusted poses: reported, in no stream
    assert all(r["stream_id"] == "-1" for r in obs if r["pose_health"] in ("lost", "ambiguous"))
