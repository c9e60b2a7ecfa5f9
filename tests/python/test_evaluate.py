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


# ------------------------------------------------- scorer controls: known inputs, known verdicts

SPK3 = [Speaker(1, "duck", 0.0, 3.0, []), Speaker(2, "bell", 4.0, 3.0, []),
        Speaker(3, "dog", 2.0, -3.0, [])]


def _pos(i, x, y, label):
    return {"id": i, "kind": "position", "x": x, "y": y, "label": label}


def test_map_source_scorer_controls():
    from soundmap.evaluate import score_map_sources

    perfect = [_pos(10 + k, s.x, s.y, s.label) for k, s in enumerate(SPK3)]
    r = score_map_sources(perfect, SPK3)
    assert (r["matched"], r["missed"], r["false"], r["duplicates"]) == (3, 0, 0, 0)
    assert r["mean_error_mm"] == pytest.approx(0.0) and r["labels"]["correct"] == 3
    off = [_pos(10, 0.3, 3.0, "duck")] + perfect[1:]
    assert score_map_sources(off, SPK3)["mean_error_mm"] == pytest.approx(100.0)  # 300 / 3
    swapped = [dict(perfect[0], label="bell"), dict(perfect[1], label="duck"), perfect[2]]
    r = score_map_sources(swapped, SPK3)
    assert r["matched"] == 3 and r["labels"] == {"correct": 1, "wrong": 2, "unknown": 0}
    unknown = [dict(p, label="unknown") for p in perfect]
    r = score_map_sources(unknown, SPK3)
    assert r["labels"] == {"correct": 0, "wrong": 0, "unknown": 3}  # unknown is never correct
    dropped = perfect[:2]
    r = score_map_sources(dropped, SPK3)
    assert (r["matched"], r["missed"], r["false"]) == (2, 1, 0)
    close = [Speaker(1, "duck", 0.0, 0.0, []), Speaker(2, "bell", 0.6, 0.0, [])]
    merged = [_pos(1, 0.3, 0.0, "duck")]  # one source for two speakers 0.6 m apart
    r = score_map_sources(merged, close)
    assert (r["matched"], r["missed"], r["false"], r["duplicates"]) == (1, 1, 0, 0)
    dup = perfect + [_pos(20, 0.2, 3.1, "duck")]
    r = score_map_sources(dup, SPK3)
    assert (r["matched"], r["false"], r["duplicates"]) == (3, 0, 1)
    far = perfect + [_pos(21, -5.0, -5.0, "dog")]
    r = score_map_sources(far, SPK3)
    assert (r["matched"], r["false"], r["duplicates"]) == (3, 1, 0)
    # direction-only sources: matched by bearing from their vantage point (gate 8 deg)
    ray = {"id": 30, "kind": "direction", "from": [0.0, 0.0], "label": "dog",
           "bearing": math.atan2(-3.0, 2.0) + math.radians(5)}
    r = score_map_sources(perfect[:2] + [ray], SPK3)
    assert r["matched"] == 3 and r["positioned"] == 2 and r["labels"]["correct"] == 3
    r = score_map_sources(perfect[:2] + [dict(ray, bearing=ray["bearing"] + math.radians(10))],
                          SPK3)
    assert (r["matched"], r["missed"], r["false"]) == (2, 1, 1)


def _scene_record(label_of, stream_xy, n=40):
    """Robot drives along x at y = 0; each frame one detection of every SPK3 speaker at its exact
    bearing, labelled label_of(speaker, k); per stream id the estimate positions stream_xy[sid]."""
    rec = RunRecord()
    for k in range(n):
        t = 0.032 * (k + 1)
        pose = (0.1 * k, 0.0, 0.0)
        rec.frame_times.append(t)
        rec.frame_poses.append(pose)
        for s in SPK3:
            az = math.degrees(math.atan2(s.y - pose[1], s.x - pose[0]))
            rec.observations.append(ObservationRow(t, az, 1.0, 0.1, label_of(s, k), 1.0, s.id))
        for sid, (x, y, lab) in stream_xy.items():
            rec.estimates.append(EstimateRow(t, sid, lab, "position", x, y, math.nan))
    rec.final_map = {"sources": [], "history": []}
    return rec


def test_evaluate_scorer_controls():
    exact = {s.id: (s.x, s.y, s.label) for s in SPK3}
    m = evaluate(_scene_record(lambda s, k: s.label, exact), SPK3)
    assert m.recognition == pytest.approx({"correct": 1.0, "wrong": 0.0, "unknown": 0.0})
    assert m.map_recognition == pytest.approx({"correct": 1.0, "wrong": 0.0, "unknown": 0.0})
    assert m.mean_distance_error_mm == pytest.approx(0.0, abs=1e-6)
    assert all(s.mapped for s in m.speakers) and m.counts["spurious_detections"] == 0
    # swapped labels (duck <-> bell) are wrong, in both readings
    swap = {"duck": "bell", "bell": "duck", "dog": "dog"}
    m = evaluate(_scene_record(lambda s, k: swap[s.label],
                               {i: (x, y, swap[lab]) for i, (x, y, lab) in exact.items()}), SPK3)
    assert m.recognition["wrong"] == pytest.approx(2 / 3)
    assert m.map_recognition["wrong"] == pytest.approx(2 / 3)
    # unknown labels are unknown, never correct
    m = evaluate(_scene_record(lambda s, k: "unknown",
                               {i: (x, y, "unknown") for i, (x, y, _) in exact.items()}), SPK3)
    assert m.recognition == pytest.approx({"correct": 0.0, "wrong": 0.0, "unknown": 1.0})
    assert m.map_recognition["correct"] == 0.0 and m.map_recognition["unknown"] == 1.0
    # a dropped speaker (no stream for dog) is not mapped; a merged stream halfway between duck
    # and bell (2 m from each) is one speaker's, with a 2000 mm error, the other is unmapped
    merged = {1: (2.0, 3.0, "duck"), 3: exact[3]}
    m = evaluate(_scene_record(lambda s, k: s.label, merged), SPK3)
    by = {s.id: s for s in m.speakers}
    assert by[3].mapped and by[3].distance_error_mm == pytest.approx(0.0, abs=1e-6)
    assert sum(by[i].mapped for i in (1, 2)) == 1
    assert max(by[i].distance_error_mm or 0 for i in (1, 2)) == pytest.approx(2000.0)
    m = evaluate(_scene_record(lambda s, k: s.label, {1: exact[1]}), SPK3)
    assert [s.mapped for s in m.speakers] == [True, False, False]
    # a stream far from every speaker is spurious, not anyone's
    m = evaluate(_scene_record(lambda s, k: s.label, {7: (-20.0, 9.0, "dog")}), SPK3)
    assert m.counts["spurious_streams"] == 1 and m.mean_distance_error_mm is None
