"""Sound streams + RANSAC triangulation (paper IV-C, Table I) on synthetic bearings.

The acceptance checks of issue 6 are the tests named test_acceptance_*; each prints its measured
figure (run pytest with -s -n 0 to see them)."""

import dataclasses
import math

import numpy as np
import pytest

from soundmap import _core
from soundmap.config import SourceMapConfig, TrackingConfig, TriangulationConfig
from soundmap.errors import InputError
from soundmap.mapping import CHI2_2_95, Observation, SoundMapper, triangulate
from soundmap.mapping_scenes import (
    EXP4,
    EXP5,
    make_scene,
    run_scene,
    score_tracking,
    window_bearings,
)


def tracked_cleanly(scene, ids) -> bool:
    """score_tracking's verdict: no swap, no split, at most 2 % of the unambiguous observations
    dropped and a main stream of its own for every source (TrackScore.clean)."""
    return score_tracking(scene, ids).clean


def test_tracking_scorer_controls():
    """Known inputs with known verdicts: the scorer (with tracked_cleanly) must call a perfect
    tracking clean and a swapped, split, merged or dropped one not clean."""
    scene = make_scene(*EXP5, seed=3)
    truth = scene.truth.copy()
    late = scene.t[scene.frame] > scene.t[len(scene.t) // 2]
    perfect = np.where(truth >= 0, truth + 10, -1)
    assert tracked_cleanly(scene, perfect)
    assert tracked_cleanly(scene, run_scene(scene))  # the real tracker, for reference
    swapped = np.where(late & (truth >= 0), 21 - perfect, perfect)  # 10 <-> 11 halfway
    s = score_tracking(scene, swapped)
    assert s.swaps > 0 and not tracked_cleanly(scene, swapped)
    split = np.where(late & (truth == 0), 12, perfect)  # source 0 continues in a new stream
    s = score_tracking(scene, split)
    assert s.splits > 0 and not tracked_cleanly(scene, split)
    merged = np.where(truth >= 0, 10, -1)  # everything in one stream
    assert not tracked_cleanly(scene, merged)
    dropped = np.full_like(perfect, -1)  # every observation dropped
    assert score_tracking(scene, dropped).dropped > 0 and not tracked_cleanly(scene, dropped)
    some = np.where(np.arange(len(truth)) % 10 == 0, -1, perfect)  # 10 % dropped
    assert not tracked_cleanly(scene, some)
    stray = perfect.copy()  # one stray mis-association is not a swap
    stray[np.flatnonzero(truth == 0)[10]] = 11  # early: the two are far apart
    assert tracked_cleanly(scene, stray) and score_tracking(scene, stray).wrong == 1


def test_config_defaults_match_core():
    core_t, core_r = _core.TrackingParams(), _core.TriangulationParams()
    for f in dataclasses.fields(TrackingConfig):
        assert getattr(core_t, f.name) == pytest.approx(getattr(TrackingConfig(), f.name)), f.name
    for f in dataclasses.fields(TriangulationConfig):
        if hasattr(core_r, f.name):
            assert getattr(core_r, f.name) == pytest.approx(
                getattr(TriangulationConfig(), f.name)), f.name
    fusion = _core.FusionParams()
    assert fusion.interval == TriangulationConfig().fusion_interval
    assert fusion.merge_chi2 == pytest.approx(TriangulationConfig().merge_chi2)
    assert fusion.consensus_chi2 == pytest.approx(TriangulationConfig().consensus_chi2)
    labels = _core.LabelVoteParams()  # the C++ examples use the core defaults
    assert labels.min_votes == TriangulationConfig().label_min_votes
    assert labels.min_ratio == pytest.approx(TriangulationConfig().label_vote_ratio)


def test_noiseless_rays_cross_at_the_source():
    x, y, phi, src, _ = window_bearings(75.0, 2.5, seed=0, noise_deg=0.0)
    tri = _core.RansacTriangulator(_core.TriangulationParams())
    pts = tri.cross_points(x[::3], y[::3], phi[::3])
    assert pts.shape[0] == 2 and pts.shape[1] > 10
    assert np.allclose(pts, src[:, None], atol=1e-9)
    e = triangulate(x, y, phi)
    assert e.kind == "position" and e.reason == ""
    assert np.allclose(e.position, src, atol=1e-6)
    assert np.allclose(e.cross_point_mean, src, atol=1e-9)


def test_cross_points_drop_behind_parallel_and_short_baseline():
    tri = _core.RansacTriangulator(_core.TriangulationParams())
    # Two rays pointing away from each other cross only behind both robots.
    assert tri.cross_points(np.array([0.0, 1.0]), np.zeros(2),
                            np.array([np.pi - 0.3, 0.3])).shape[1] == 0
    # Parallel rays and a 0.1 m baseline (< min_baseline 0.3) give nothing.
    assert tri.cross_points(np.array([0.0, 1.0]), np.zeros(2), np.full(2, 1.0)).shape[1] == 0
    assert tri.cross_points(np.array([0.0, 0.1]), np.zeros(2),
                            np.array([1.2, 1.5])).shape[1] == 0
    # A valid pair does cross, in front of both.
    p = tri.cross_points(np.array([0.0, 1.0]), np.zeros(2), np.array([np.pi / 4, 3 * np.pi / 4]))
    assert np.allclose(p[:, 0], [0.5, 0.5])


def test_parallel_bearings_give_direction_with_reason():
    # Driving straight at the source: the global bearing does not change (Table I-2).
    x, y, phi, src, _ = window_bearings(0.0, 4.0, seed=1)
    e = triangulate(x, y, phi)
    assert e.kind == "direction" and e.reason == "bearings_parallel"
    assert abs(e.bearing) < math.radians(2.0)
    assert triangulate(x[:2], y[:2], phi[:2]).reason == "too_few_bearings"


def _feed(mapper, t, pose, azimuths_labels):
    return mapper.update(t, pose, [Observation(a, lab) for a, lab in azimuths_labels])


def test_streams_labels_votes_end_and_history():
    m = SoundMapper()
    t = 0.0
    for k in range(40):
        t = 0.032 * (k + 1)
        label = "female" if k % 5 else ("unknown" if k % 10 else "male")
        snap = _feed(m, t, (0.4 * t, 0.0, 0.0), [(60.0, label), (-100.0, "dog")])
        ids = snap.assignments
        assert len(set(ids)) == 2  # one observation per stream per frame
    assert [s.id for s in snap.sources] == sorted(s.id for s in snap.sources)
    by_label = {s.label: s for s in snap.sources}
    assert set(by_label) == {"female", "dog"}
    f = by_label["female"]
    assert f.votes["female"] == 32 and f.votes["male"] == 4 and f.votes["unknown"] == 4
    assert f.first_seen == pytest.approx(0.032) and f.last_seen == pytest.approx(t)
    # The dog goes quiet: after time_limit (0.5 s) its stream ends and moves to the history.
    for _ in range(20):
        t += 0.032
        snap = _feed(m, t, (0.4 * t, 0.0, 0.0), [(60.0, "female")])
    assert [s.label for s in snap.sources] == ["female"]
    assert [s.label for s in snap.history] == ["dog"]
    assert snap.history[0].last_seen < t - 0.5


def test_rotation_in_place_keeps_one_stream():
    # The robot spins at 1.3 rad/s (paper's maximum): robot-frame azimuth sweeps, but the
    # motion-compensated prediction keeps one stream; no translation -> direction only.
    m = SoundMapper()
    rng = np.random.default_rng(3)
    for k in range(100):
        t = 0.032 * (k + 1)
        th = 1.3 * t
        az = math.degrees(math.atan2(2.0, 1.0) - th) + 3.0 * rng.standard_normal()
        snap = _feed(m, t, (0.0, 0.0, th), [(az % 360.0, "bird")])
    assert len(snap.sources) == 1 and not snap.history
    s = snap.sources[0]
    assert s.kind == "direction" and s.reason in ("bearings_parallel", "too_few_cross_points")
    assert abs(s.bearing - math.atan2(2.0, 1.0)) < math.radians(2.0)


def test_input_errors():
    m = SoundMapper()
    m.update(1.0, (0, 0, 0), [])
    with pytest.raises(InputError, match="backwards"):
        m.update(0.5, (0, 0, 0), [])
    with pytest.raises(InputError, match="pose"):
        m.update(2.0, (0, 0), [])
    with pytest.raises(InputError, match="azimuth"):
        m.update(2.0, (0, 0, 0), [Observation(float("nan"))])
    with pytest.raises(InputError, match="mapping config"):
        SoundMapper(TrackingConfig(max_dt=0.01))
    with pytest.raises(InputError, match="label_min_votes must be a whole number >= 1"):
        SoundMapper(triangulation=TriangulationConfig(label_min_votes=0))
    with pytest.raises(InputError, match="label_vote_ratio must be >= 1"):
        SoundMapper(triangulation=TriangulationConfig(label_vote_ratio=0.5))
    # values that would silently disable the method are refused, naming the key
    with pytest.raises(InputError, match=r"tracking\.d_threshold must be > 0"):
        SoundMapper(TrackingConfig(d_threshold=-1.0))
    with pytest.raises(InputError, match=r"triangulation\.window must be > 0"):
        SoundMapper(triangulation=TriangulationConfig(window=0.0))
    with pytest.raises(InputError, match="gate must be > 0"):
        SoundMapper(source_map=SourceMapConfig(gate=0.0))


def test_batch_run_equals_frame_by_frame():
    scene = make_scene(*EXP5, seed=7)
    a = SoundMapper()
    ids_frames = []
    for f in scene.frames:
        ids_frames.extend(a.update(f.t, tuple(f.pose), f.observations).assignments)
    b = SoundMapper()
    ids_batch = b.run(scene.t, scene.poses, scene.frame, scene.azimuth_deg, scene.labels)
    assert list(ids_batch) == ids_frames
    sa, sb = a.snapshot().sources, b.snapshot().sources
    assert [(s.id, s.kind, s.x) for s in sa] == [(s.id, s.kind, s.x) for s in sb]


def test_map_of_exp5_positions_and_fusion():
    scene = make_scene(*EXP5, seed=11)
    m = SoundMapper()
    ids = m.run(scene.t, scene.poses, scene.frame, scene.azimuth_deg, scene.labels)
    assert (ids >= 0).mean() > 0.99
    # Replay to collect the per-step map: every position of 'female' is near (-3, 0).
    m2 = SoundMapper()
    errs, fused = [], None
    for f in scene.frames:
        snap = m2.update(f.t, tuple(f.pose), f.observations)
        for s in snap.sources:
            if s.label == "female" and s.kind == "position":
                errs.append(math.hypot(s.x + 3.0, s.y))
                if s.fused_x is not None:
                    fused = s
    assert len(errs) > 100 and np.median(errs) < 0.3
    assert fused is not None and fused.fused_covariance is not None
    assert math.hypot(fused.fused_x + 3.0, fused.fused_y) < 0.3
    assert np.trace(fused.fused_covariance) < np.trace(fused.covariance) * 1.01


@pytest.mark.parametrize("name,scene_def", [("exp4", EXP4), ("exp5", EXP5)])
def test_acceptance_1_no_swaps_through_the_crossing(name, scene_def):
    """Paper VI-C geometries, directions crossing, 3 deg noise, 10 % misses, 80 % right labels
    (10 % the other source's, 10 % unknown), 100 seeds: >= 98 seeds without swap or split."""
    clean, swaps, splits, wrong, total = 0, 0, 0, 0, 0
    crossed = 0
    for seed in range(100):
        scene = make_scene(*scene_def, seed=seed)
        d = np.degrees(np.angle(np.exp(1j * (scene.true_azimuth[:, 0] -
                                             scene.true_azimuth[:, 1]))))
        crossed += bool(np.any(d > 0) and np.any(d < 0))
        ids = run_scene(scene)
        score = score_tracking(scene, ids)
        clean += tracked_cleanly(scene, ids)
        swaps += score.swaps
        splits += score.splits
        wrong += score.wrong
        total += score.unambiguous
    print(f"\n{name}: clean seeds {clean}/100, swaps {swaps}, splits {splits}, "
          f"swap/split rate {(100 - clean) / 100:.2%}, stray mis-associations {wrong / total:.2%}")
    assert crossed == 100  # the path really makes the two directions cross
    assert clean >= 98


ANGLES = np.arange(0, 181, 15)


def _error_curve(seeds=60, distance=2.0):
    rows = []
    for a in ANGLES:
        errs, pos = [], 0
        for seed in range(seeds):
            x, y, phi, src, _ = window_bearings(float(a), distance, seed)
            e = triangulate(x, y, phi)
            if e.kind == "position":
                pos += 1
                errs.append(float(np.hypot(*(e.position - src))))
        rows.append((int(a), float(np.mean(errs)) if errs else math.nan, pos / seeds))
    return rows


def test_acceptance_2_error_vs_travel_angle():
    """Paper Fig. 8: source 2 m away, 0.4 m/s, 2-s window, 3 deg noise: mean error < 400 mm for
    60-120 deg and < 300 mm for 30-150 deg; near 0/180 deg no position is claimed."""
    rows = _error_curve()
    print("\nangle_deg  mean_error_mm  position_fraction")
    for a, err, frac in rows:
        print(f"{a:9d}  {err * 1000:13.0f}  {frac:17.2f}")
    for a, err, frac in rows:
        if 30 <= a <= 150:
            assert frac > 0.9 and err < 0.3, (a, err, frac)
        if 60 <= a <= 120:
            assert err < 0.4
    assert rows[0][2] == 0.0 and rows[-1][2] == 0.0  # straight at/away: direction only


def test_acceptance_3_gross_outliers():
    """20 % of the bearings replaced by uniform random directions: the estimate moves by
    <= 100 mm (median and mean over seeds) from the one without outliers (same noise)."""
    shift, shift_oracle = [], []
    for seed in range(150):
        x, y, phi, _, out = window_bearings(90.0, 2.0, seed, outlier_rate=0.2)
        xc, yc, phic, _, _ = window_bearings(90.0, 2.0, seed, outlier_rate=0.0)
        e_out, e_clean = triangulate(x, y, phi), triangulate(xc, yc, phic)
        e_oracle = triangulate(x[~out], y[~out], phi[~out])  # outliers known and removed
        assert e_out.kind == "position" and e_clean.kind == "position"
        assert e_out.inlier_bearings <= (~out).sum() + 5
        shift.append(np.hypot(*(e_out.position - e_clean.position)))
        shift_oracle.append(np.hypot(*(e_out.position - e_oracle.position)))
    shift, shift_oracle = np.array(shift), np.array(shift_oracle)
    print(f"\noutlier shift vs clean: median {np.median(shift) * 1000:.0f} mm, mean "
          f"{shift.mean() * 1000:.0f} mm, p90 {np.percentile(shift, 90) * 1000:.0f} mm; vs "
          f"inliers-only: median {np.median(shift_oracle) * 1000:.0f} mm, mean "
          f"{shift_oracle.mean() * 1000:.0f} mm")
    assert np.median(shift) <= 0.1 and shift.mean() <= 0.1
    assert np.median(shift_oracle) <= 0.05


def test_acceptance_4_covariance_calibration():
    """Over many seeds and geometries (30-150 deg, 1.5-3 m), the true position falls inside the
    95 % ellipse (chi2_2 = 5.99, i.e. 2.45 sigma) ~95 % of the time, and inside the 2-sigma
    ellipse ~86.5 % of the time (the 2-D Gaussian value)."""
    d2 = []
    rng = np.random.default_rng(0)
    for seed in range(600):
        a = rng.uniform(30, 150)
        dist = rng.uniform(1.5, 3.0)
        x, y, phi, src, _ = window_bearings(a, dist, seed + 1000)
        e = triangulate(x, y, phi)
        if e.kind != "position":
            continue
        r = e.position - src
        d2.append(float(r @ np.linalg.solve(e.covariance, r)))
    d2 = np.array(d2)
    cov95, cov2s = np.mean(d2 <= CHI2_2_95), np.mean(d2 <= 4.0)
    print(f"\ncoverage: 95% ellipse {cov95:.3f} (n = {len(d2)}), 2-sigma ellipse {cov2s:.3f}")
    assert len(d2) > 550
    assert 0.88 <= cov95 <= 0.99
    assert 0.78 <= cov2s <= 0.93


def test_cli_map(tmp_path):
    import csv
    import json

    from soundmap.cli import main

    scene = make_scene(*EXP5, seed=3)
    obs = tmp_path / "obs.csv"
    with obs.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t", "azimuth_deg", "label", "power"])
        for f, a, lab in zip(scene.frame, scene.azimuth_deg, scene.labels, strict=True):
            w.writerow([f"{scene.t[f]:.4f}", f"{a:.3f}", lab, 1.0])
    poses = tmp_path / "poses.csv"
    with poses.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t", "x", "y", "theta"])
        for t, p in zip(scene.t, scene.poses, strict=True):
            w.writerow([f"{t:.4f}", *p])
    out = tmp_path / "out"
    assert main(["map", str(obs), "--poses", str(poses), "--out", str(out), "--every", "10"]) == 0
    data = json.loads((out / "sources.json").read_text())
    labels = sorted(s["label"] for s in data["live"])
    assert labels == ["female", "male"]
    female = next(s for s in data["live"] if s["label"] == "female")
    assert female["votes"]["female"] > 300
    rows = list(csv.DictReader((out / "timeline.csv").open()))
    pos = [r for r in rows if r["label"] == "female" and r["kind"] == "position"]
    assert len(pos) > 20
    assert np.median([math.hypot(float(r["x"]) + 3, float(r["y"])) for r in pos]) < 0.3
    bad = tmp_path / "bad.csv"
    bad.write_text("t,az\n0,1\n")
    # A fresh folder: the refusal must come from the bad CSV, not from a non-empty --out.
    assert main(["map", str(bad), "--poses", str(poses), "--out", str(tmp_path / "o2")]) == 1
    assert not (tmp_path / "o2").exists()


def test_paper_mode_reports_cross_point_mean_with_bias_in_covariance():
    x, y, phi, src, _ = window_bearings(90.0, 2.0, seed=4)
    refined = triangulate(x, y, phi)
    paper = triangulate(x, y, phi, TriangulationConfig(refine=False))
    assert paper.kind == "position"
    assert np.allclose(paper.position, paper.cross_point_mean)
    assert np.allclose(paper.cross_point_mean, refined.cross_point_mean)
    # The bias term (cross-point mean - least-squares point) widens the covariance.
    bias = paper.position - refined.position
    assert np.allclose(paper.covariance, refined.covariance + np.outer(bias, bias), atol=1e-9)


def test_occluded_stream_waits_behind_an_observed_one():
    """A front end cannot separate two sounds at nearly one direction: while only the louder
    one is detected (sources within 8 deg), the hidden stream (predicted within occlusion_deg of
    a detection) waits instead of ending and coming back as a new stream. Not an acceptance
    check: this harder condition still splits in ~1/4 of the seeds (see the report)."""
    ended_on = ended_off = clean_on = 0
    for seed in range(20):
        scene = make_scene(*EXP4, seed=seed, resolution_deg=8.0)
        on, off = SoundMapper(), SoundMapper(TrackingConfig(occlusion_time_limit=0.0))
        clean_on += tracked_cleanly(scene, run_scene(scene, on))
        run_scene(scene, off)
        ended_on += len(on.history)
        ended_off += len(off.history)
    assert ended_off >= 15  # without it the hidden stream ends in most seeds
    assert ended_on <= ended_off / 2 and clean_on >= 10
