import json
import math

import numpy as np
import pytest

from soundmap import InputError
from soundmap.evaluate import Speaker, evaluate, load_truth
from soundmap.results import EstimateRow, ObservationRow, RunRecord, read_run


def _record() -> RunRecord:
    """Robot drives along x; speaker 1 at (0, 3) heard and mapped, speaker 2 at (5, -3)."""
    rec = RunRecord()
    rng = np.random.default_rng(0)
    for k in range(50):
        t = 0.032 * (k + 1)
        pose = (0.4 * t, 0.0, 0.0)
        rec.frame_times.append(t)
        rec.frame_poses.append(pose)
        az1 = math.degrees(math.atan2(3 - pose[1], 0 - pose[0]))
        az2 = math.degrees(math.atan2(-3 - pose[1], 5 - pose[0]))
        # speaker 1: 40 correct, 10 unknown; speaker 2: 25 correct, 25 wrong labels
        rec.observations.append(ObservationRow(t, az1 + rng.normal(0, 1), 1.0, 0.1,
                                               "duck" if k < 40 else "unknown", 1.0, 1))
        rec.observations.append(ObservationRow(t, az2, 1.0, 0.1,
                                               "bell" if k % 2 else "dog", 1.0, 2))
        rec.observations.append(ObservationRow(t, az1 + 90, 1.0, 0.1, "dog", 1.0, 3))  # spurious
        # map labels: speaker 1's stream unknown for its first 5 steps, speaker 2's ray
        # mislabelled for its first 10
        rec.estimates.append(EstimateRow(t, 1, "duck" if k >= 5 else "unknown", "position",
                                         0.1, 3.2, math.nan))
        rec.estimates.append(EstimateRow(t, 2, "bell" if k >= 10 else "dog", "direction",
                                         pose[0], 0.0, -0.5))
    rec.final_map = {"sources": [], "history": []}
    return rec


def test_table2_metrics_follow_the_association_rules():
    spk = [Speaker(1, "duck", 0.0, 3.0, [(0, 100)]), Speaker(2, "bell", 5.0, -3.0, [])]
    m = evaluate(_record(), spk)
    s1, s2 = m.speakers
    assert s1.distance_error_mm == pytest.approx(1000 * math.hypot(0.1, 0.2), rel=1e-6)
    assert s1.mapped and not s2.mapped and s2.distance_error_mm is None
    assert (s1.correct, s1.unknown, s1.wrong) == pytest.approx((0.8, 0.2, 0.0))
    assert (s2.correct, s2.wrong) == pytest.approx((0.5, 0.5))
    assert m.counts["spurious_detections"] == 50
    assert m.recognition["correct"] == pytest.approx(65 / 100)
    assert m.mean_distance_error_mm == pytest.approx(s1.distance_error_mm)
    # map labels: position estimates by their stream's speaker, rays by bearing
    assert (s1.map_correct, s1.map_wrong, s1.map_unknown) == pytest.approx((0.9, 0.0, 0.1))
    assert (s2.map_correct, s2.map_wrong, s2.map_unknown) == pytest.approx((0.8, 0.2, 0.0))
    assert (s1.map_estimates, s2.map_estimates) == (50, 50)
    assert m.map_recognition == pytest.approx({"correct": 0.85, "wrong": 0.1, "unknown": 0.05})
    assert "282 mm" in m.table() and "map labels" in m.table()


def test_run_folder_roundtrip(tmp_path):
    rec = _record()
    rec.write(tmp_path)
    back = read_run(tmp_path)
    assert len(back.estimates) == len(rec.estimates)
    assert back.observations[3].label == rec.observations[3].label
    assert math.isnan(back.estimates[0].bearing) and back.estimates[1].bearing == -0.5
    with pytest.raises(InputError, match="not a soundmap run folder"):
        read_run(tmp_path / "nope")


def test_truth_errors(tmp_path):
    p = tmp_path / "t.json"
    p.write_text(json.dumps({"speakers": [{"id": 1, "x": 0}]}))
    with pytest.raises(InputError, match="expected"):
        load_truth(p)
    p.write_text(json.dumps({"speakers": []}))
    with pytest.raises(InputError, match="no speakers"):
        load_truth(p)


def test_evaluate_into_a_closed_pipe_keeps_its_metrics(tmp_path):
    """`soundmap evaluate DIR | head -1`: metrics.json is written before the table, the command
    ends quietly (no BrokenPipeError traceback)."""
    import subprocess
    import sys

    rec = _record()
    rec.write(tmp_path)
    truth = tmp_path / "truth.json"
    truth.write_text(json.dumps({"speakers": [
        {"id": 1, "label": "duck", "x": 0.0, "y": 3.0, "active": [[0, 100]]},
        {"id": 2, "label": "bell", "x": 5.0, "y": -3.0}]}))
    p = subprocess.run(f"{sys.executable} -m soundmap evaluate {tmp_path} --truth {truth} "
                       "| head -c 10", shell=True, capture_output=True, text=True, timeout=120,
                       check=False)
    assert "Traceback" not in p.stderr and "BrokenPipe" not in p.stderr, p.stderr
    assert len(p.stdout) == 10
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["map_sources"]["matched"] == 0 and m["map_sources"]["missed"] == 2
