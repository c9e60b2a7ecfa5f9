"""Issue #20: the robot knows when it is lost, and recovers; the audition chain trusts only
poses that are not lost or ambiguous."""

import csv
from collections import Counter
from dataclasses import replace

import numpy as np
import pytest

from soundmap import Config, InputError
from soundmap.config import LocalizationConfig
from soundmap.io import ArrayGeometry, read_poses
from soundmap.io.poses import Poses, write_poses
from soundmap.pipeline import GivenPoses, Pipeline, remap
from soundmap.robot import ParticleFilterLocalizer
from soundmap.robot import hard_scenes as hs


def _track(scene, cfg, global_=False):
    loc = ParticleFilterLocalizer(scene.map, cfg)
    if global_:
        loc.init_global()
    else:
        loc.init_pose(scene.data.truth[0])
    return [loc.step(scene.data.odometry[k], scene.data.scans[k], float(scene.data.t[k]))
            for k in range(1, len(scene.data.t))]


@pytest.fixture(scope="module")
def hard():
    """45 s of hard-family seed 3: walkers, the moved box, glass, two slips, a glitch, a
    kidnapping (event times scale with the duration)."""
    return hs.hard_scene(3, duration=45.0)


def test_glitch_and_kidnapping_are_detected_and_recovered(hard):
    cfg = LocalizationConfig()
    est = _track(hard, cfg)
    score = hs.score_recovery(hard, est)
    assert {e.kind for e in hard.events} == {"slip", "glitch", "kidnap"}
    assert score.recovery_s["glitch"] <= hs.RECOVERY_WITHIN_S
    assert score.recovery_s["kidnap"] <= hs.RECOVERY_WITHIN_S
    assert score.rmse_m <= 0.05
    t = np.array([e.t for e in est])
    for e in hard.events:
        if e.kind in ("glitch", "kidnap"):
            near = [x for x, tt in zip(est, t, strict=True) if e.t - 1e-6 <= tt < e.t + 1.0]
            # Said at once, and particles were injected.
            assert near[0].health == "lost" and near[0].injected
    # Not tracking only around the two events (and the slips' short uncertainty).
    assert score.not_tracking_s <= 3.0
    assert score.health["tracking"] >= 0.9 * len(est)


def test_without_injection_the_same_log_stays_lost(hard):
    """The control: the filter with recovery off does not come back from the kidnapping (a
    glitch it sometimes finds back from by itself), and says so (lost) rather than tracking."""
    est = _track(hard, replace(LocalizationConfig(), recovery=False))
    score = hs.score_recovery(hard, est)
    assert score.recovery_s["kidnap"] > hs.RECOVERY_WITHIN_S
    kidnap = next(e.t for e in hard.events if e.kind == "kidnap")
    after = [e for e in est if kidnap <= e.t < kidnap + 5.0]
    assert Counter(e.health for e in after)["lost"] >= 0.8 * len(after)


@pytest.fixture(scope="module")
def symmetric():
    return hs.symmetric_scene(0)


def test_symmetric_room_is_ambiguous_until_the_niche_is_seen(symmetric):
    est = _track(symmetric, LocalizationConfig(), global_=True)
    truth, twin = symmetric.data.truth[1:], symmetric.twin[1:]
    err = np.linalg.norm(np.array([e.mean[:2] for e in est]) - truth[:, :2], axis=1)
    health = [e.health for e in est]
    # While the robot stands facing the left wall (3 s), its twin sees the same: ambiguous,
    # with both candidate poses reported.
    standing = [e for e in est if 0.5 <= e.t < 3.0]
    assert all(e.health == "ambiguous" for e in standing)
    for e in standing:
        assert len(e.modes) == 2
        k = int(round(e.t * 10)) - 1
        d_true = np.min(np.linalg.norm(e.modes[:, :2] - truth[k, :2], axis=1))
        d_twin = np.min(np.linalg.norm(e.modes[:, :2] - twin[k, :2], axis=1))
        assert d_true < 0.3 and d_twin < 0.3
    # The wrong twin is never reported as tracking; once unique, tracking at the truth.
    tracking = np.array([h == "tracking" for h in health])
    assert tracking.sum() >= 0.8 * len(est)
    assert err[tracking].max() < 0.3
    assert np.sqrt(np.mean(err[tracking] ** 2)) < 0.05


def test_exactly_symmetric_room_never_picks_a_twin(symmetric):
    """The control: without the niche the twins stay indistinguishable for the whole drive; the
    filter must keep saying so."""
    cells = symmetric.map.cells.copy()
    cells[-2:, 54:62] = hs.OCCUPIED
    m = hs.OccupancyMap(cells, symmetric.map.resolution, symmetric.map.origin)
    cfg = LocalizationConfig()
    scene = replace(symmetric, map=m, world=m,
                    data=hs.simulate_sensors(m, symmetric.data.truth, cfg, seed=0))
    est = _track(scene, cfg, global_=True)
    health = Counter(e.health for e in est)
    assert health["tracking"] == 0
    assert health["ambiguous"] >= 0.95 * len(est)


# ---- the audition chain and the files --------------------------------------------------------

def test_bearings_heard_while_lost_are_kept_but_not_triangulated(exp5, tmp_path):
    from soundmap.runner import load_models
    from soundmap.sim import Scenario

    cfg = Config()
    geo = ArrayGeometry.load(Scenario.load("paper-exp5").array)
    p = exp5.poses
    health = np.where((p.t >= 2.0) & (p.t < 4.0), "lost", "tracking").astype(object)
    poses = Poses(p.t, p.x, p.y, p.theta, health)
    rec = Pipeline(geo, load_models(None, cfg), GivenPoses(poses), cfg).run(exp5.audio)
    lost = [o for o in rec.observations if 2.0 + 0.05 <= o.t < 4.0 - 0.05]
    kept = [o for o in rec.observations if o.t < 1.9 or o.t >= 4.1]
    assert lost and kept
    assert all(o.stream_id == -1 and o.pose_health == "lost" for o in lost)
    assert sum(o.stream_id >= 0 for o in kept) >= 0.5 * len(kept)
    assert all(o.pose_health == "tracking" for o in kept)
    # The map's evidence says where its poses came from: only trusted ones.
    sources = rec.final_map["sources"]
    assert sources and all(set(s["pose_health"]) == {"tracking"} for s in sources)
    assert sum(s["pose_health"]["tracking"] for s in sources) <= sum(
        o.stream_id >= 0 for o in rec.observations)
    # The files carry the health; a replay of the record gives the run back.
    rec.write(tmp_path)
    with (tmp_path / "poses.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["t", "x", "y", "theta", "health"]
    assert {r["health"] for r in rows if 2.1 <= float(r["t"]) < 3.9} == {"lost"}
    with (tmp_path / "observations.csv").open() as f:
        assert next(csv.reader(f))[-1] == "pose_health"
    assert remap(rec, cfg, list(load_models(None, cfg).labels)) == rec
    # poses.csv of a run is a poses file for another run, health included.
    again = read_poses(tmp_path / "poses.csv")
    assert list(again.health[(again.t > 2.1) & (again.t < 3.9)]) and \
        set(again.health[(again.t > 2.1) & (again.t < 3.9)]) == {"lost"}


def test_poses_file_health_column(tmp_path):
    t = np.arange(5) * 0.1
    x = np.array([0.0, 0.04, 2.5, 2.54, 2.58])  # a 2.5-m jump: a filter that recovered
    h = np.array(["tracking", "lost", "uncertain", "tracking", "tracking"], dtype=object)
    write_poses(tmp_path / "p.csv", Poses(t, x, np.zeros(5), np.zeros(5), h))
    p = read_poses(tmp_path / "p.csv")
    assert list(p.health) == list(h)
    p.check_plausible()  # the jump is not a unit error: the pose was not tracking there
    with pytest.raises(InputError, match="m/s"):
        Poses(t, x, np.zeros(5), np.zeros(5)).check_plausible()
    given = GivenPoses(p)
    assert given.health_at(0.0) == "lost"  # between a tracking and a lost pose: the worse
    assert given.health_at(0.35) == "tracking"
    (tmp_path / "bad.csv").write_text("t,x,y,theta,health\n0,0,0,0,fine\n")
    with pytest.raises(InputError, match="health 'fine' is not one of tracking"):
        read_poses(tmp_path / "bad.csv")


def test_run_prints_how_long_the_robot_was_not_tracking():
    from soundmap.runner import localization_summary

    assert localization_summary({"tracking": 60.0, "uncertain": 0.0, "lost": 0.0,
                                 "ambiguous": 0.0}) == "localization: tracking the whole 60.0 s"
    line = localization_summary({"tracking": 57.0, "uncertain": 2.0, "lost": 1.0,
                                 "ambiguous": 0.0})
    assert line.startswith("localization: not tracking for 3.0 of 60.0 s (uncertain 2.0 s, "
                           "lost 1.0 s)")
    assert "not triangulated" in line
