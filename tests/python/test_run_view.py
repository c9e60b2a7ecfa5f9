"""`soundmap run --view` (issue #19): the rerun recording is written as the run goes, with the
same entity paths as `soundmap view`, and re-read here."""

import json

import numpy as np
import pytest

from soundmap.cli import main


def test_run_view_records_while_running(exp5, tmp_path, capsys):
    from soundmap.view import read_recording

    out = tmp_path / "run"
    assert main(["run", "--audio", str(exp5.out_dir / "audio.wav"), "--array", "soundmap32",
                 "--poses", str(exp5.out_dir / "poses.csv"), "--out", str(out), "--view"]) == 0
    said = capsys.readouterr().out
    assert "view.rrd:" in said and ("no display" in said or "opened" in said)
    rrd = {k.lstrip("/"): v for k, v in read_recording(out / "view.rrd").items()}
    sources = json.loads((out / "map.json").read_text())["sources"]
    poses = np.loadtxt(out / "poses.csv", delimiter=",", skiprows=1, usecols=range(4))
    for path in ("world/robot/pose", "world/robot/heading", "world/robot/path",
                 "world/detections", "world/streams/positions", "spectrum/image"):
        assert path in rrd, path
    # One pose per frame, over the run's time range.
    pose = rrd["world/robot/pose"]
    assert pose["rows"] == len(poses)
    assert min(pose["t"]) == pytest.approx(poses[0, 0], abs=1e-3)
    assert max(pose["t"]) == pytest.approx(poses[-1, 0], abs=1e-3)
    # Every map source of map.json, and no other.
    drawn = {p.split("/")[3] for p in rrd if p.startswith("world/map/sources/")}
    assert sources and drawn == {str(s["id"]) for s in sources}
    # Only soundmap's files, none left behind half-written.
    assert not list(out.glob(".*.tmp"))


def test_run_view_with_a_bag_is_refused_before_anything_runs(tmp_path, capsys):
    code = main(["run", "--bag", str(tmp_path / "x.bag"), "--array", "soundmap32",
                 "--out", str(tmp_path / "o"), "--view"])
    assert code != 0
    assert "soundmap view DIR" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
