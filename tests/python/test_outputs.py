"""Output folders (issue #12): --out never loses what soundmap did not write; run's --start and
the first odometry row."""

from __future__ import annotations

import json
import os
import shutil
import stat
from pathlib import Path

import numpy as np
import pytest

from soundmap import Config, InputError
from soundmap.cli import main
from soundmap.outputs import MANIFEST, OutputFolder

RUN_OUTPUTS = {"map.json", "estimates.csv", "observations.csv", "poses.csv", "map.png",
               "tracks.png"}


def snapshot(root: Path) -> dict[str, bytes | None]:
    """Every entry under root: relative path -> bytes (None for folders)."""
    out: dict[str, bytes | None] = {}
    for p in sorted(root.rglob("*")):
        out[p.relative_to(root).as_posix()] = None if p.is_dir() else p.read_bytes()
    return out


def staging_left(parent: Path) -> list[str]:
    return [p.name for p in parent.iterdir() if ".soundmap-" in p.name]


@pytest.fixture
def inputs(exp5, tmp_path: Path) -> Path:
    """A user's folder: the recording under names run does not write, and a note."""
    d = tmp_path / "work"
    d.mkdir()
    shutil.copyfile(exp5.out_dir / "audio.wav", d / "rec.wav")
    shutil.copyfile(exp5.out_dir / "poses.csv", d / "path.csv")
    shutil.copyfile(exp5.out_dir / "truth.json", d / "truth.json")
    (d / "notes.txt").write_text("my notes\n")
    return d


def run_args(audio: Path | str, poses: Path | str, out: Path | str, *extra: str) -> list[str]:
    return ["run", "--audio", str(audio), "--array", "soundmap32", "--poses", str(poses),
            "--out", str(out), *extra]


def test_run_out_dot_keeps_the_working_folder(inputs: Path, monkeypatch, capsys) -> None:
    """Issue #12: `--out .` used to delete the inputs and end in a traceback."""
    monkeypatch.chdir(inputs)
    before = snapshot(inputs)
    assert main(run_args("rec.wav", "path.csv", ".")) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--out . is not empty" in err
    assert "notes.txt" in err and "--force" in err and "new or empty folder" in err
    assert snapshot(inputs) == before
    # --force: the outputs appear next to the inputs, which stay byte for byte.
    assert main(run_args("rec.wav", "path.csv", ".", "--force")) == 0
    after = snapshot(inputs)
    assert {k: v for k, v in after.items() if k in before} == before
    assert set(after) == set(before) | RUN_OUTPUTS | {MANIFEST}
    manifest = json.loads((inputs / MANIFEST).read_text())
    assert manifest["command"] == "soundmap run" and set(manifest["files"]) == RUN_OUTPUTS
    assert staging_left(inputs.parent) == []


def test_run_never_writes_over_its_inputs(exp5, tmp_path: Path, capsys) -> None:
    """--out holding the inputs: refused without --force, and with it too because the run
    writes poses.csv, which is its --poses input; nothing changes."""
    d = tmp_path / "rec"
    shutil.copytree(exp5.out_dir, d)
    before = snapshot(d)
    assert main(run_args(d / "audio.wav", d / "poses.csv", d)) == 1
    assert "is not empty (audio.wav, poses.csv, truth.json)" in capsys.readouterr().err
    assert main(run_args(d / "audio.wav", d / "poses.csv", d, "--force")) == 1
    err = capsys.readouterr().err
    assert f"input {d / 'poses.csv'} would be replaced" in err
    assert snapshot(d) == before and staging_left(tmp_path) == []
    # The same file under another spelling (a symlink to the folder) is the same input.
    link = tmp_path / "link"
    link.symlink_to(d)
    assert main(run_args(link / "audio.wav", link / "poses.csv", d, "--force")) == 1
    assert "would be replaced" in capsys.readouterr().err
    assert snapshot(d) == before


def test_force_replaces_only_soundmaps_own_files(inputs: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "results"
    (out / "sub").mkdir(parents=True)
    (out / "mine.csv").write_text("a,b\n1,2\n")
    (out / "sub" / "keep.bin").write_bytes(b"\x00\x01")
    before = snapshot(out)
    assert main(run_args(inputs / "rec.wav", inputs / "path.csv", out)) == 1
    err = capsys.readouterr().err
    assert f"--out {out} is not empty (mine.csv, sub)" in err and "--force" in err
    assert snapshot(out) == before
    # --force with --truth: outputs and metrics appear, the user's files stay.
    truth = ["--truth", str(inputs / "truth.json")]
    assert main(run_args(inputs / "rec.wav", inputs / "path.csv", out, "--force", *truth)) == 0
    after = snapshot(out)
    assert {k: after[k] for k in before} == before
    assert set(after) == set(before) | RUN_OUTPUTS | {"metrics.json", MANIFEST}
    # Again without --truth: metrics.json was soundmap's (in the manifest), so it goes; the
    # user's files still stay.
    assert main(run_args(inputs / "rec.wav", inputs / "path.csv", out, "--force")) == 0
    again = snapshot(out)
    assert {k: again[k] for k in before} == before
    assert set(again) == set(before) | RUN_OUTPUTS | {MANIFEST}
    assert staging_left(tmp_path) == []


def test_failed_run_leaves_nothing(exp5, tmp_path: Path, capsys) -> None:
    out = tmp_path / "a" / "b" / "run"
    args = run_args(exp5.out_dir / "audio.wav", exp5.out_dir / "poses.csv", out)
    args[args.index("soundmap32")] = "circular8"  # 32 channels, an 8-mic array
    assert main(args) == 1
    assert "32 channels but the array has 8 mics" in capsys.readouterr().err
    assert not (tmp_path / "a").exists()  # nor the parents the run created
    assert list(tmp_path.iterdir()) == []
    # An existing empty folder stays as it was too.
    empty = tmp_path / "empty"
    empty.mkdir()
    args[args.index(str(out))] = str(empty)
    assert main(args) == 1
    assert list(empty.iterdir()) == [] and sorted(p.name for p in tmp_path.iterdir()) == ["empty"]


def test_bad_out_refused_before_processing(tmp_path: Path, capsys) -> None:
    """The output check comes first: the missing audio would be the error otherwise."""
    note = tmp_path / "note.txt"
    note.write_text("x")
    missing = tmp_path / "missing.wav"
    assert main(run_args(missing, tmp_path / "p.csv", note / "out")) == 1
    err = capsys.readouterr().err
    assert f"{note} is a file, not a folder" in err and "does not exist" not in err
    assert main(run_args(missing, tmp_path / "p.csv", note)) == 1
    assert f"--out {note} exists and is not a folder" in capsys.readouterr().err
    assert main(run_args(missing, tmp_path / "p.csv", "/dev/full", "--force")) == 1
    assert "--out /dev/full exists and is not a folder" in capsys.readouterr().err
    assert note.read_text() == "x" and sorted(p.name for p in tmp_path.iterdir()) == ["note.txt"]
    if os.geteuid() != 0:  # root writes anywhere
        ro = tmp_path / "ro"
        ro.mkdir(mode=0o555)
        assert main(run_args(missing, tmp_path / "p.csv", ro / "out")) == 1
        assert f"cannot write in {ro}" in capsys.readouterr().err


def test_outputs_get_normal_modes(inputs: Path, tmp_path: Path) -> None:
    old = os.umask(0o027)
    try:
        out = tmp_path / "new" / "run"
        assert main(run_args(inputs / "rec.wav", inputs / "path.csv", out)) == 0
    finally:
        os.umask(old)
    assert stat.S_IMODE(out.stat().st_mode) == 0o750  # 0o777 minus the umask, not 0o700
    assert stat.S_IMODE((tmp_path / "new").stat().st_mode) == 0o750
    for p in out.iterdir():
        assert stat.S_IMODE(p.stat().st_mode) == 0o640, p.name
    assert {p.name for p in out.iterdir()} == RUN_OUTPUTS | {MANIFEST}


def test_output_folder_merges_sub_folders_and_keeps_changed_files(tmp_path: Path) -> None:
    out = tmp_path / "o"
    with OutputFolder(out, will_write=["a.txt", "sim/b.txt", "sim/c.txt"]) as tmp:
        (tmp / "sim").mkdir()
        for name in ("a.txt", "sim/b.txt", "sim/c.txt"):
            (tmp / name).write_text(name)
    (out / "sim" / "user.txt").write_text("user")
    (out / "sim" / "c.txt").write_text("edited by the user")
    with pytest.raises(InputError, match="is not empty"):
        OutputFolder(out, will_write=["a.txt"]).__enter__()
    with OutputFolder(out, force=True, will_write=["a.txt"]) as tmp:
        (tmp / "a.txt").write_text("new")
    # b.txt was soundmap's and unchanged: removed; c.txt was changed since: kept; user.txt kept.
    assert snapshot(out) == {MANIFEST: (out / MANIFEST).read_bytes(), "a.txt": b"new",
                             "sim": None, "sim/c.txt": b"edited by the user",
                             "sim/user.txt": b"user"}
    # A file where soundmap needs a folder, or a folder where it writes a file: refused.
    with pytest.raises(InputError, match="is a folder there"):
        OutputFolder(out, force=True, will_write=["sim"]).__enter__()
    with pytest.raises(InputError, match="is a file there"):
        OutputFolder(out, force=True, will_write=["a.txt/x"]).__enter__()
    (out / "link").symlink_to(tmp_path / "elsewhere")  # never written through
    with pytest.raises(InputError, match="is a link there"):
        OutputFolder(out, force=True, will_write=["link/b.txt"]).__enter__()
    assert staging_left(tmp_path) == []


def test_output_folder_interrupted(tmp_path: Path) -> None:
    out = tmp_path / "x" / "y"
    with pytest.raises(KeyboardInterrupt):
        with OutputFolder(out, will_write=["f"]) as tmp:
            (tmp / "f").write_text("half")
            assert tmp.parent == tmp_path / "x" and tmp.name.startswith(".y.soundmap-")
            raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []


def test_demo_default_out_can_be_run_again(tmp_path: Path, monkeypatch, capsys) -> None:
    monkeypatch.chdir(tmp_path)
    args = ["demo", "--scenario", "paper-exp5", "--duration", "2", "--true-poses"]
    assert main(args) == 0
    (tmp_path / "out" / "demo" / "mine.txt").write_text("keep")
    first = snapshot(tmp_path / "out" / "demo")
    assert main(args) == 0  # the default folder is soundmap's own: replaced as with --force
    second = snapshot(tmp_path / "out" / "demo")
    assert set(second) == set(first) and second["mine.txt"] == b"keep"
    assert {"sim/audio.wav", "sim/poses.csv", "sim/truth.json", "metrics.json"} <= set(second)
    capsys.readouterr()
    assert main([*args, "--out", "out/demo"]) == 1  # an explicit --out follows the strict rule
    assert "is not empty" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["demo", "--help"])
    assert "out/demo, is soundmap's own folder" in " ".join(capsys.readouterr().out.split())


def test_other_commands_follow_the_rule(exp5, tmp_path: Path, capsys) -> None:
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "keep.txt").write_text("k")
    for args in (["sim", "render", "paper-exp5", "--duration", "6"],
                 ["map", str(tmp_path / "missing.csv"), "--poses", str(tmp_path / "p.csv")],
                 ["robot", "plan", "--start", "-7,-3.5,0", "--goal", "5,0.5"],
                 ["robot", "localize", "--poses", str(tmp_path / "p.csv")],
                 ["robot", "demo"]):
        assert main([*args, "--out", str(busy)]) == 1, args
        err = capsys.readouterr().err
        assert f"--out {busy} is not empty (keep.txt)" in err, args
    assert main(["sim", "render", "paper-exp5", "--duration", "6", "--out", str(busy),
                 "--force"]) == 0
    assert snapshot(busy)["keep.txt"] == b"k"
    assert (busy / "audio.wav").read_bytes() == (exp5.out_dir / "audio.wav").read_bytes()
    assert f"{busy}: 32 channels" in capsys.readouterr().out
    assert staging_left(tmp_path) == []


def _sensor_log(exp5, d: Path, first_increment) -> tuple[Path, Path, np.ndarray]:
    """Simulated odometry + scans along the exp5 drive, with a made-up first increment."""
    from soundmap.robot import OccupancyMap, simulate_sensors

    data = simulate_sensors(OccupancyMap.paper_room(), exp5.poses, Config().localization, seed=3)
    odo = data.odometry.copy()
    odo[0] = first_increment
    d.mkdir(exist_ok=True)
    (d / "odom.csv").write_text("t,dx,dy,dtheta\n" + "".join(
        f"{t:.4f},{a:.6f},{b:.6f},{c:.6f}\n" for t, (a, b, c) in zip(data.t, odo, strict=True)))
    np.savez(d / "scans.npz", t=np.round(data.t, 4), ranges=data.scans)
    return d / "odom.csv", d / "scans.npz", data.truth


def test_run_start_with_negative_numbers_and_odometry_row_0(exp5, tmp_path: Path) -> None:
    """`--start -2.1,2.6,3.14159` without '=' (issue #12, acceptance 8), and the first odometry
    row's increment (here 1.5 m) is ignored: the filter starts at that row at --start."""
    odom, scans, truth = _sensor_log(exp5, tmp_path / "log", (1.5, -0.7, 0.9))
    out = tmp_path / "pf"
    assert main(["run", "--audio", str(exp5.out_dir / "audio.wav"), "--array", "soundmap32",
                 "--odometry", str(odom), "--scans", str(scans), "--map", "paper_room",
                 "--start", "-2.1,2.6,3.14159", "--out", str(out)]) == 0
    first = np.loadtxt(out / "poses.csv", delimiter=",", skiprows=1, max_rows=1, usecols=range(4))
    assert np.hypot(first[1] - truth[0, 0], first[2] - truth[0, 1]) < 0.1
    # robot plan/--goal take negative values the same way
    from soundmap.cli import build_parser

    a = build_parser().parse_args(["robot", "plan", "--start", "-7,-3.5,0", "--goal", "-1,2",
                                   "--out", "x"])
    assert (a.start, a.goal) == ("-7,-3.5,0", ["-1,2"])


def test_first_odometry_increment_is_ignored(exp5, tmp_path: Path) -> None:
    from soundmap.runner import localized_poses, read_sensor_log

    junk = _sensor_log(exp5, tmp_path / "junk", (1.5, -0.7, 0.9))
    zero = _sensor_log(exp5, tmp_path / "zero", (0.0, 0.0, 0.0))
    steps = read_sensor_log(junk[0], junk[1])
    assert steps[0].odometry == (0.0, 0.0, 0.0)
    assert [s.odometry for s in steps[1:]] == [s.odometry for s in read_sensor_log(*zero[:2])[1:]]
    poses = []
    for odom, scans, truth in (junk, zero):
        prov = localized_poses(Path("paper_room"), odom, scans, Config(), tuple(truth[0]))
        poses.append([prov.pose_at(t) for t in (0.0, 0.5, 1.0)])
    assert poses[0] == poses[1]
    assert np.hypot(poses[0][0][0] - junk[2][0, 0], poses[0][0][1] - junk[2][0, 1]) < 0.1
