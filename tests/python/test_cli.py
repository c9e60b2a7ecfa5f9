"""CLI round trips of commands no other test ran (issue #21): `info` (with --config), `data list`,
`robot plan` -> `robot localize`, and `evaluate`'s error paths. Each checks what the command
printed or wrote against an independent source (the array file, the library on disk, the poses
it was given), so a command that printed defaults or wrote placeholders fails."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from soundmap.cli import main


def test_info_reports_the_array_and_the_config(tmp_path, capsys):
    assert main(["info", "--array", "circular8"]) == 0
    out = capsys.readouterr().out
    assert "array circular8: 8 mics" in out and "azimuth step 1.0 deg" in out
    from soundmap.io import ArrayGeometry

    geo = ArrayGeometry.load("circular8")
    radius = np.hypot(geo.mics[:, 0] - geo.mics[:, 0].mean(),
                      geo.mics[:, 1] - geo.mics[:, 1].mean()).max()
    assert f"horizontal radius {radius:.3f} m" in out
    cfg = tmp_path / "c.toml"
    cfg.write_text("[frontend]\nazimuth_step_deg = 2.0\n")
    assert main(["info", "--array", "soundmap32", "--config", str(cfg)]) == 0
    out = capsys.readouterr().out
    assert "32 mics" in out and "azimuth step 2.0 deg" in out  # --config is applied
    cfg.write_text("[frontend]\nazimuth_stepp = 2.0\n")
    assert main(["info", "--config", str(cfg)]) == 1
    assert "frontend.azimuth_stepp" in capsys.readouterr().err
    assert main(["info", "--array", "no-such-array"]) == 1
    capsys.readouterr()


def test_data_list_matches_the_library_on_disk(capsys):
    from soundmap import library

    library.prepare(verbose=False)  # fast when already prepared
    assert main(["data", "list"]) == 0
    rows = {ln.split()[0]: ln.split() for ln in capsys.readouterr().out.splitlines()
            if ln.split() and ln.split()[0] in library.classes()}
    assert set(rows) == set(library.classes()) and len(rows) == 16
    for c, r in rows.items():
        n_train, n_test = int(r[r.index("train") + 1]), int(r[r.index("test") + 1])
        assert (n_train, n_test) == (len(library.clips(c, "train")),
                                     len(library.clips(c, "test"))), c


def test_robot_plan_then_localize_round_trip(tmp_path, capsys):
    plan = tmp_path / "plan"
    assert main(["robot", "plan", "--start=-7,-3.5,0", "--goal", "0,0", "--out", str(plan)]) == 0
    loc = tmp_path / "loc"
    assert main(["robot", "localize", "--poses", str(plan / "poses.csv"), "--out",
                 str(loc)]) == 0
    capsys.readouterr()
    summary = json.loads((loc / "summary.json").read_text())
    rows = list(csv.DictReader((loc / "estimates.csv").open()))
    assert summary["steps"] == len(rows) - 1 and summary["steps"] > 150
    est = np.array([[float(r[k]) for k in ("x", "y", "true_x", "true_y")] for r in rows[1:]])
    rmse = float(np.sqrt(np.mean(np.sum((est[:, :2] - est[:, 2:]) ** 2, axis=1))))
    assert summary["position_rmse_m"] == pytest.approx(rmse, rel=1e-3, abs=1e-5)
    assert rmse <= 0.01  # measured 0.0017 m
    # the true poses in the output are the plan's, so the filter ran along the given path
    from soundmap.io import read_poses

    p = read_poses(plan / "poses.csv")
    assert est[-1, 2:] == pytest.approx([p.x[-1], p.y[-1]], abs=0.05)
    assert (loc / "localize.png").stat().st_size > 10_000


def test_evaluate_error_paths(tmp_path, capsys):
    from test_evaluate import _record

    run = tmp_path / "run"
    _record().write(run)
    truth = tmp_path / "truth.json"
    assert main(["evaluate", str(tmp_path / "nope"), "--truth", str(truth)]) == 1
    assert "not a soundmap run folder" in capsys.readouterr().err
    assert main(["evaluate", str(run), "--truth", str(truth)]) == 1  # truth file missing
    assert str(truth) in capsys.readouterr().err
    truth.write_text("{not json")
    assert main(["evaluate", str(run), "--truth", str(truth)]) == 1
    capsys.readouterr()
    truth.write_text(json.dumps({"speakers": []}))
    assert main(["evaluate", str(run), "--truth", str(truth)]) == 1
    assert "no speakers" in capsys.readouterr().err
    assert not (run / "metrics.json").exists()  # a refused evaluation writes nothing
    truth.write_text(json.dumps({"speakers": [
        {"id": 1, "label": "duck", "x": 0.0, "y": 3.0, "active": [[0, 100]]}]}))
    assert main(["evaluate", str(run), "--truth", str(truth)]) == 0
    m = json.loads((run / "metrics.json").read_text())
    assert m["speakers"][0]["correct"] == pytest.approx(0.8)  # _record's speaker 1: 40 of 50
