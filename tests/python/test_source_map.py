"""The source map (one entry per physical sound over the whole run) through SoundMapper, on
synthetic bearings (soundmap.mapping_scenes): issue acceptance checks 3-5."""

from __future__ import annotations

import math

import numpy as np
import pytest

from soundmap.evaluate import Speaker, score_map_sources
from soundmap.mapping import Observation, SoundMapper
from soundmap.mapping_scenes import EXP4, EXP5, Path, Source, make_scene, score_tracking
from soundmap.pipeline import map_source_json

FRAME = 0.032


def _feed_pass(m: SoundMapper, t0: float, a, b, seconds: float, src, label: str,
               rng: np.random.Generator, noise_deg: float = 1.0) -> float:
    """The robot drives from a to b (heading along the path) hearing one sound."""
    n = int(seconds / FRAME)
    th = math.atan2(b[1] - a[1], b[0] - a[0])
    for k in range(n):
        f = k / max(n - 1, 1)
        x, y = a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])
        az = math.atan2(src[1] - y, src[0] - x) - th + math.radians(noise_deg) * rng.normal()
        m.update(t0 + k * FRAME, (x, y, th), [Observation(math.degrees(az), label)])
    return t0 + n * FRAME


def test_two_separate_passes_from_vantage_points_apart_become_a_position():
    # Each pass drives straight at the sound (its bearings are parallel: direction only). The
    # passes are 2.4 m apart and 20 s apart in time, each a stream of its own.
    rng = np.random.default_rng(0)
    src = (0.0, 5.0)
    m = SoundMapper()
    t = _feed_pass(m, 0.0, (-1.2, 0.0), (-0.96, 1.0), 2.5, src, "duck", rng)
    first = m.map_sources()
    assert [s.kind for s in first] == ["direction"]
    # `from` is a vantage point on the pass, and the ray from it points at the sound
    ox, oy = first[0].origin
    assert abs((oy - 0.0) - (ox + 1.2) * (1.0 / 0.24)) < 0.2 and 0.0 <= oy <= 1.0
    b = first[0].bearing
    assert abs(math.cos(b) * (src[1] - oy) - math.sin(b) * (src[0] - ox)) < 0.3
    # silence, then the second pass
    for k in range(int(20 / FRAME)):
        m.update(t + k * FRAME, (0.0, -2.0, 0.0), [])
    _feed_pass(m, t + 20.0, (1.2, 0.0), (0.96, 1.0), 2.5, src, "duck", rng)
    final = m.map_sources()
    assert len(final) == 1
    s = final[0]
    assert s.kind == "position"
    assert math.dist((s.x, s.y), src) < 0.3
    assert len(s.streams) == 2 and len(s.spans) == 2
    assert s.label == "duck" and s.probabilities["duck"] > 0.9


FOUR = ([Source(-4.0, 2.5, "female"), Source(-1.0, -2.5, "male"), Source(2.0, 3.0, "dog"),
         Source(4.5, -2.0, "duck")], Path(-7.0, 0.0, 7.0))


def _map(scene) -> list:
    m = SoundMapper()
    m.run(scene.t, scene.poses, scene.frame, scene.azimuth_deg, scene.labels)
    return m.map_sources()


def _score(sources, scene_sources) -> dict:
    speakers = [Speaker(i + 1, s.label, s.x, s.y, []) for i, s in enumerate(scene_sources)]
    return score_map_sources([map_source_json(s) for s in sources], speakers)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_wrong_labels_and_gross_outliers_leave_the_source_map_alone(seed):
    clean = make_scene(*FOUR, seed=seed, noise_deg=2.0, label_correct=1.0)
    dirty = make_scene(*FOUR, seed=seed, noise_deg=2.0, label_correct=1.0, outlier_rate=0.1)
    # 20 % of the labels replaced by another source's label, at random
    rng = np.random.default_rng(seed)
    names = [s.label for s in FOUR[0]]
    for k in np.flatnonzero(rng.random(len(dirty.labels)) < 0.2):
        dirty.labels[k] = str(rng.choice([n for n in names if n != dirty.labels[k]]))
    a, b = _score(_map(clean), FOUR[0]), _score(_map(dirty), FOUR[0])
    assert a["matched"] == 4 and a["false"] == 0 and a["duplicates"] == 0
    assert len(_map(dirty)) == len(_map(clean))
    assert b["matched"] == 4 and b["false"] == 0 and b["duplicates"] == 0
    assert b["mean_error_mm"] <= a["mean_error_mm"] + 50.0
    assert a["labels"]["correct"] == 4 and b["labels"]["correct"] == 4


@pytest.mark.parametrize(("name", "scene_def"), [("exp4", EXP4), ("exp5", EXP5)])
def test_crossing_talkers_are_two_sources_at_their_places(name, scene_def):
    for seed in range(3):
        scene = make_scene(*scene_def, seed=seed)
        m = SoundMapper()
        ids = m.run(scene.t, scene.poses, scene.frame, scene.azimuth_deg, scene.labels)
        ids = np.array([m.resolve(int(i)) if i >= 0 else -1 for i in ids])
        assert score_tracking(scene, ids).swaps == 0, (name, seed)
        r = _score(m.map_sources(), scene_def[0])
        assert r["matched"] == 2 and r["false"] == 0 and r["duplicates"] == 0, (name, seed, r)
        assert r["positioned"] == 2, (name, seed, r)
        assert max(a["error_mm"] for a in r["assignment"]) <= 300.0, (name, seed, r)


def test_scoring_counts_duplicates_false_and_missed():
    speakers = [Speaker(1, "duck", 0.0, 0.0, []), Speaker(2, "dog", 5.0, 0.0, []),
                Speaker(3, "bell", 0.0, 5.0, [])]
    sources = [
        {"id": 0, "kind": "position", "x": 0.1, "y": 0.0, "label": "duck"},
        {"id": 1, "kind": "position", "x": -0.2, "y": 0.1, "label": "duck"},  # duplicate
        {"id": 2, "kind": "direction", "bearing": 0.0, "from": [1.0, 0.02], "label": "cat"},
        {"id": 3, "kind": "position", "x": 9.0, "y": 9.0, "label": "unknown"},  # false
    ]
    r = score_map_sources(sources, speakers)
    assert (r["matched"], r["missed"], r["false"], r["duplicates"]) == (2, 1, 1, 1)
    assert r["labels"] == {"correct": 1, "wrong": 1, "unknown": 0}
    assert r["mean_error_mm"] == pytest.approx(100.0)
    assert r["positioned"] == 1


def test_intermittent_family_scenes_are_what_they_say():
    from soundmap.robot import OccupancyMap
    from soundmap.sim import Scenario
    from soundmap.sim.families import _LOOP, family_scene, loop_length

    free = OccupancyMap.load("paper_room").inflated(0.3)
    pts = np.asarray([*_LOOP, _LOOP[0]], float)
    assert all(free.is_free(*(a + (b - a) * f)) for a, b in zip(pts[:-1], pts[1:], strict=True)
               for f in np.linspace(0.0, 1.0, 40))
    for seed in (0, 1, 2):
        d = family_scene(f"intermittent-{seed}")
        assert d == family_scene(f"intermittent-{seed}")  # seeded
        assert 6 <= len(d["speakers"]) <= 8
        assert len({s["label"] for s in d["speakers"]}) == len(d["speakers"])
        assert d["duration"] == pytest.approx(2 * loop_length() / 0.4, abs=0.1)  # two laps
        for s in d["speakers"]:
            on = np.asarray(s["active"], float)
            duty = float(np.sum(on[:, 1] - on[:, 0])) / d["duration"]
            assert 0.2 <= duty <= 0.8, (seed, s["label"], duty)
            pauses = on[1:, 0] - on[:-1, 1]
            assert len(pauses) >= 3 and pauses.max() <= 5.0 + 1e-6 and pauses.min() > 0
        scn = Scenario.load(f"intermittent-{seed}")
        assert scn.name == f"intermittent-{seed}" and len(scn.speakers) == len(d["speakers"])


def test_the_paper_rooms_walls_face_into_the_room():
    from soundmap.mapping import walls_of
    from soundmap.robot import OccupancyMap

    walls = walls_of(OccupancyMap.load("paper_room"))
    assert walls.shape[1] == 6 and len(walls) >= 4
    assert np.allclose(np.linalg.norm(walls[:, 4:], axis=1), 1.0)
    length = np.hypot(walls[:, 2] - walls[:, 0], walls[:, 3] - walls[:, 1])
    assert np.all(length >= 2.0 - 1e-9)
    # the long top and bottom walls (y = +-5 in the 18 x 10 m room), normals into the room
    top = walls[(walls[:, 5] < -0.5) & (length > 8.0)]
    bottom = walls[(walls[:, 5] > 0.5) & (length > 8.0)]
    assert len(top) >= 1 and np.all(np.abs(top[:, 1] - 5.0) < 0.15)
    assert len(bottom) >= 1 and np.all(np.abs(bottom[:, 1] + 5.0) < 0.15)
    assert walls_of(None).shape == (0, 6)


def test_a_wall_image_is_a_reflection_not_a_source():
    # A sound at (3, 2) heard along a 6-m drive, then for 3 s from one place together with its
    # image in the top wall y = 5, (3, 8): without walls a false direction-only source, with them a
    # reflection of the sound (map.json `reflections`), and the sound alone in `sources`.
    from soundmap.pipeline import final_map_json

    top = np.array([[-9.0, 5.0, 9.0, 5.0, 0.0, -1.0]])
    got = {}
    for walls in (None, top):
        rng = np.random.default_rng(4)
        m = SoundMapper(walls=walls)
        t = _feed_pass(m, 0.0, (-3.0, -1.0), (3.0, -1.0), 20.0, (3.0, 2.0), "duck", rng)
        for k in range(int(3.0 / FRAME)):  # then from (-3, 0): the sound and its image
            m.update(t + 1.0 + k * FRAME, (-3.0, 0.0, 0.0), [
                Observation(math.degrees(math.atan2(sy - 0.0, sx + 3.0)) + rng.normal(), "duck")
                for sx, sy in ((3.0, 2.0), (3.0, 8.0))])
        got[walls is None] = (m.map_sources(), m.map_reflections(),
                              final_map_json(m.snapshot(), m.map_sources(), None,
                                             m.map_reflections()))
    sources, reflections, _ = got[True]
    assert [s.kind for s in sources] == ["position", "direction"] and reflections == []
    sources, reflections, doc = got[False]
    assert [s.kind for s in sources] == ["position"]
    assert math.dist((sources[0].x, sources[0].y), (3.0, 2.0)) < 0.15
    assert len(reflections) == 1
    r = reflections[0]
    assert r["of"] == sources[0].id and r["wall"]["normal"] == [0.0, -1.0]
    assert math.dist(r["image"], (3.0, 8.0)) < 0.2
    assert doc["reflections"] == reflections and [d["id"] for d in doc["sources"]] == \
        [sources[0].id]
