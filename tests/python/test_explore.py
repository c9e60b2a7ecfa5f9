"""Exploration (issue #18): the closed loop is causal, a bad goal never stalls the robot, the
segmented renderer is the batch renderer cut into pieces, the information model behaves."""

from __future__ import annotations

import copy
import gc
import json
import math
from types import SimpleNamespace

import numpy as np
import pytest

from soundmap.config import Config, PlanningConfig
from soundmap.explore.gain import BearingModel, Target, direction_hypotheses, expected_gain
from soundmap.explore.loop import ExploreSettings, run_exploration
from soundmap.explore.policy import VIEW_DISTANCE, Candidate, Explorer, interest_probability
from soundmap.explore.route import APPROACH_M, RoutePlanner, solve_route
from soundmap.robot import OccupancyMap
from soundmap.sim import Scenario

# paper_room: a furniture block spans x -4.6..-3.4, y 1.05..1.85 (the dog stands on it)
SCENE = {
    "name": "explore-test", "seed": 3, "duration": 10.0, "map": "paper_room",
    "room": {"size": [18.0, 10.0, 3.0], "origin": [-9.0, -5.0, 0.0], "rt20": 0.15},
    "noise": {"snr_db": 15.0},
    "speakers": [{"id": 1, "position": [-6.5, -2.5, 1.0], "label": "female_voice"},
                 {"id": 2, "position": [-4.0, 1.45, 1.0], "label": "dog"}],
    "trajectory": {"kind": "polyline", "waypoints": [[-7.0, 0.0], [-2.0, 0.0]], "speed": 0.4},
}
CUT = 5.0  # s: the scene's future changes after this


def _scene(cut: bool = False) -> Scenario:
    d = copy.deepcopy(SCENE)
    # the female voice plays from 0 s (same 10-ms fade-in in both), in the changed scene it
    # stops after CUT (its 10-ms fade-out ends at CUT + 0.01 s)
    d["speakers"][0]["active"] = [[0.0, CUT + 0.01 if cut else 100.0]]
    return Scenario.from_dict(d)


@pytest.fixture(scope="module")
def models():
    from soundmap.runner import load_models

    return load_models(None, Config())


@pytest.fixture(scope="module", params=["explore", "route"])
def runs(request, models):
    settings = ExploreSettings(policy=request.param, budget_s=9.0, seed=1, keep_audio=True)
    return (run_exploration(_scene(), settings, models=models),
            run_exploration(_scene(cut=True), settings, models=models))


ROUTE_STATUSES = ("scored", "chosen", "kept", "in_obstacle", "unreachable", "served",
                  "abandoned")


def test_decisions_before_t_ignore_the_scenes_future(runs):
    a, b = runs
    # the loop holds the garbage collector off during each decision only, never after it
    assert gc.isenabled()
    fs = 16000
    n = int(CUT * fs)
    # The audio up to the change is the same, after it differs. Not bit for bit: OMPL's path
    # simplifier draws from a process-wide random generator, so the second run's plans (same
    # goals) differ by ~1e-9 m, and its audio by float rounding (measured <= 1.1e-5).
    assert np.allclose(a.audio[:, :n], b.audio[:, :n], rtol=0, atol=1e-4)
    late = np.abs(a.audio[:, n + fs:] - b.audio[:, n + fs:]).max()
    assert late > 1e-2
    untimed = {"decision_ms": 0, "decision_cpu_ms": 0}
    before_a = [json.dumps(d.to_json() | untimed) for d in a.decisions if d.t <= CUT]
    before_b = [json.dumps(d.to_json() | untimed) for d in b.decisions if d.t <= CUT]
    assert len(before_a) >= 2  # the start and at least one decision on what was heard
    assert any(d.sources for d in a.decisions if d.t <= CUT)
    # each source as the decision read it: a position with its 1-sigma, or a vantage point
    for src in (s for d in a.decisions for s in d.to_json()["sources"]):
        assert ({"x", "y", "std_m"} <= src.keys() and src["std_m"] > 0) if src["positioned"] \
            else len(src["from"]) == 2
    assert before_a == before_b
    # the path driven until then is the same too
    pa, pb = a.true_poses, b.true_poses
    k = pa.t <= CUT
    assert np.allclose(np.c_[pa.x[k], pa.y[k]], np.c_[pb.x[k], pb.y[k]], atol=1e-6)


def test_a_sound_inside_an_obstacle_never_stalls_the_robot(runs):
    a, _ = runs
    statuses = [c.status for d in a.decisions for c in d.candidates]
    if a.settings.policy == "explore":
        # the dog stands on furniture: its viewpoints are moved off it into free space (a
        # candidate left in an obstacle carries its reason: the test below)
        assert all(s in ("scored", "chosen", "kept", "in_obstacle", "unreachable") or
                   s.startswith("planner: ") for s in statuses)
    else:
        # the route's entry points are free nodes of the travel grid, also around the dog on
        # its table; every neighbourhood left out says why
        assert all(s in ROUTE_STATUSES or s.startswith("planner: ") for s in statuses)
        occ = a.occupancy.inflated(PlanningConfig().robot_radius)
        assert all(occ.is_free(*d.goal) for d in a.decisions if d.goal is not None)
        assert any(c.kind.startswith("route:0:") for d in a.decisions for c in d.candidates)
    # every decision planned a goal, kept the plan being driven, or says why not; the robot
    # kept driving
    assert all(d.plan is not None or d.kept or d.note for d in a.decisions)
    assert all(d.goal is not None and d.plan is None for d in a.decisions if d.kept)
    assert a.path_length_m > 1.5
    moving = np.hypot(np.diff(a.true_poses.x), np.diff(a.true_poses.y)) > 1e-4
    assert moving[len(moving) // 2:].any()  # still driving in the second half


def test_the_planner_skips_unreachable_goals_with_a_reason():
    # a room with a walled-in pocket (free but unreachable) and a solid block
    cells = np.zeros((60, 100), np.int8)
    cells[0, :] = cells[-1, :] = cells[:, 0] = cells[:, -1] = 100
    cells[10:30, 60:90] = 100
    cells[14:26, 64:86] = 0  # the pocket inside the walls
    cells[40:52, 20:35] = 100  # a block
    occ = OccupancyMap(cells, 0.1, (0.0, 0.0))
    ex = Explorer(occ, PlanningConfig(), Config().source_map)
    pocket, block, ok = (7.5, 2.0), (2.7, 4.6), (2.0, 2.0)
    order = [Candidate(pocket, "uniform"), Candidate(block, "uniform"), Candidate(ok, "uniform")]
    chosen, tries = ex.plan_first((1.0, 1.0, 0.0), order)
    assert chosen is not None and chosen[0] == ok and tries == 3
    assert order[0].status.startswith("planner: ") and order[1].status.startswith("planner: ")
    assert order[2].status == "chosen"
    # the decision itself never offers them: the grid search marks them first
    d = ex.decide(0.0, (1.0, 1.0, 0.0), [], "start")
    assert d.plan is not None
    for c in d.candidates:
        if c.status != "chosen":
            assert c.status in ("scored", "in_obstacle", "unreachable")
    d.candidates += order
    js = d.to_json()
    assert any(c["status"].startswith("planner: ") for c in js["candidates"])


def _wall_room() -> OccupancyMap:
    cells = np.zeros((50, 100), np.int8)  # 10 x 5 m, 0.1-m cells
    cells[0, :] = cells[-1, :] = cells[:, 0] = cells[:, -1] = 100
    return OccupancyMap(cells, 0.1, (0.0, 0.0))


def _position(sid: int, xy, cov) -> Target:
    return Target(sid, True, np.array([xy], float), np.linalg.inv(np.asarray(cov))[None], 1.0,
                  1.0, np.array(xy, float))


def test_a_sound_by_a_wall_gets_viewpoints_in_free_space():
    """A loudspeaker in a 5-m wide room, uncertain along it: the straight views across its
    uncertainty (2.5 m either side) are in the walls; the candidates move into the sector in
    front of it, free and 1.5-3 m away. A sound deep inside a block keeps its straight views,
    which the decision skips as in_obstacle, and the robot still drives."""
    occ = _wall_room()
    ex = Explorer(occ, PlanningConfig(), Config().source_map)
    for sgn in (1.0, -1.0):
        straight = (5.0, 2.5 + sgn * VIEW_DISTANCE)
        assert ex.paths.node(*straight) < 0, straight
    loose = _position(1, (5.0, 2.5), np.diag([0.5, 0.01]))  # minor axis y: views along y
    views = [c for c in ex.candidates([loose], np.random.default_rng(0))
             if c.kind == "view:1"]
    assert len(views) == 2
    assert {c.xy[1] > 2.5 for c in views} == {True, False}  # one on either side
    for c in views:
        assert ex.paths.node(*c.xy) >= 0, c.xy
        assert 1.5 - 1e-9 <= math.dist(c.xy, (5.0, 2.5)) <= 3.0 + 1e-9
    # a block 5 m deep: no free point within 3 m of a sound inside it
    cells = occ.cells.copy()
    cells[:, 50:] = 100
    deep = Explorer(OccupancyMap(cells, 0.1, (0.0, 0.0)), PlanningConfig(),
                    Config().source_map)
    src = SimpleNamespace(id=2, kind="position", x=8.5, y=2.5, covariance=[[0.01, 0], [0, 0.5]],
                          spans=[(0.0, 5.0)], first_seen=0.0, probabilities={}, label="dog")
    d = deep.decide(5.0, (2.0, 2.5, 0.0), [src], "new_source 2")
    views = [c for c in d.candidates if c.kind == "view:2"]
    assert [c.status for c in views] == ["in_obstacle", "in_obstacle"]
    assert d.plan is not None and d.goal is not None


def test_a_plan_far_slower_than_its_estimate_is_skipped_with_a_reason():
    """A goal is scored on its estimated travel time (path / mean_speed + overhead); a plan that
    takes far longer would hold the robot on a goal chosen for a time it will not keep, so it
    is skipped with the reason and the next candidate is tried. Real plans: a robot whose speed
    limit (0.04 m/s) is a tenth of the mean speed its goals were scored with."""
    cells = np.zeros((60, 100), np.int8)
    cells[0, :] = cells[-1, :] = cells[:, 0] = cells[:, -1] = 100
    occ = OccupancyMap(cells, 0.1, (0.0, 0.0))
    pose = (2.0, 3.0, 0.0)

    def candidates(cfg):
        out = [Candidate((6.0, 3.0), "uniform"), Candidate((2.0, 5.0), "uniform")]
        for c in out:
            c.time_s = math.dist(c.xy, pose[:2]) / cfg.mean_speed + 2.0
        return out

    crawl = PlanningConfig(max_speed=0.04)
    order = candidates(crawl)
    chosen, tries = Explorer(occ, crawl, Config().source_map).plan_first(pose, order)
    assert chosen is None and tries == 2
    for c in order:
        assert c.status.startswith("planner: too slow"), c.status
    order = candidates(PlanningConfig())
    chosen, tries = Explorer(occ, PlanningConfig(), Config().source_map).plan_first(pose, order)
    assert chosen is not None and chosen[0] == (6.0, 3.0) and tries == 1
    assert order[0].status == "chosen"


def test_bearing_gain_prefers_the_view_across_the_uncertainty():
    model = BearingModel.from_config(Config().source_map)
    # a source known well along x, badly along y: bearings from the side (along x) pin y
    cov = np.diag([0.01, 1.0])
    tg = Target(1, True, np.array([[0.0, 0.0]]), np.linalg.inv(cov)[None], 1.0, 1.0,
                np.zeros(2))
    side = np.array([[[3.0, y] for y in np.linspace(-1, 1, 5)]])
    front = np.array([[[x, 3.0] for x in np.linspace(-1, 1, 5)]])
    views = np.concatenate([side, front])
    dt = np.full((2, 5), 2.0)
    gain, _, _ = expected_gain([tg], views, dt, model)
    assert gain[0] > gain[1] > 0
    # a direction-only source converts when the path sees it from across its ray
    pts, info = direction_hypotheses(np.array([0.0, 0.0]), 0.0, 8.0, 60, model)
    ray = Target(2, False, pts, info, 1.0, 1.0, np.zeros(2))
    across = np.array([[[4.0, y] for y in np.linspace(-4, -1, 6)]])
    along = np.array([[[x, 0.05] for x in np.linspace(-3, -0.5, 6)]])
    gain, conv, _ = expected_gain([ray], np.concatenate([across, along]), np.full((2, 6), 2.0),
                                  model)
    assert conv[0] > 0.5 > conv[1] and gain[0] > gain[1]


def test_segmented_rendering_matches_the_batch_renderer():
    from soundmap.sim import render
    from soundmap.sim.causal import CausalRenderer
    from soundmap.sim.render import build_trajectory

    d = {"name": "causal-check", "seed": 2, "duration": 3.0,
         "room": {"size": [8.0, 6.0, 3.0], "origin": [-4.0, -3.0, 0.0], "rt20": 0.15},
         "noise": {"snr_db": math.inf, "sensor_snr_db": math.inf},
         "speakers": [{"id": 1, "position": [2.0, 1.5, 1.0], "label": "male_voice"}],
         "trajectory": {"kind": "polyline", "waypoints": [[-2.0, -1.0], [1.0, -1.0]],
                        "speed": 0.4}}
    scn = Scenario.from_dict(d)
    batch = render(scn, cache=False)
    traj = build_trajectory(scn)
    cr = CausalRenderer(scn, 3.0)
    parts = []
    # segment ends on the batch renderer's own key times (every 0.25 s at 0.4 m/s), as the
    # loop's 1-s segments are: the same keys, so the same audio up to float rounding
    for t0, t1 in ((0.0, 0.75), (0.75, 2.0), (2.0, 3.0)):
        tt = np.linspace(t0, t1, int((t1 - t0) * 50) + 1)
        parts.append(cr.advance(tt, traj.at(tt)))
    seg = np.concatenate(parts, axis=1)
    ref = batch.audio / np.float32(batch.truth["output_gain"])
    assert seg.shape == ref.shape
    err = float(np.sqrt(np.mean((seg - ref) ** 2) / np.mean(ref**2)))
    assert err < 1e-3, err  # measured 4e-5: float32 rounding of the block sums


def test_randroom_family_scenes_are_drivable_rooms_with_furniture():
    from soundmap.sim.families import family_scene, is_family_name
    from soundmap.sim.render import build_trajectory

    assert is_family_name("randroom-4") and not is_family_name("randroom-x")
    for seed in (1, 2):
        d = family_scene(f"randroom-{seed}")
        assert d == family_scene(f"randroom-{seed}")  # seeded: the same scene every time
        scn = Scenario.load(f"randroom-{seed}")
        assert 6 <= len(scn.speakers) <= 10
        assert len({s.label for s in scn.speakers}) == len(scn.speakers)
        occ = OccupancyMap.load(scn.map)
        lo, hi = scn.room.origin[:2], scn.room.origin[:2] + scn.room.size[:2]
        inside = [(x, y) for x in np.arange(lo[0] + 0.05, hi[0], 0.1)
                  for y in np.arange(lo[1] + 0.05, hi[1], 0.1)]
        blocked = sum(not occ.is_free(x, y) for x, y in inside)
        assert blocked > 0.01 * len(inside)  # furniture
        # the fixed tour keeps the planner's clearance from walls and furniture
        cfg = PlanningConfig()
        free = occ.inflated(cfg.robot_radius + cfg.path_clearance)
        tour = build_trajectory(scn)
        assert all(free.is_free(x, y) for x, y in zip(tour.x[::10], tour.y[::10], strict=True))


def test_interest_weighs_the_most_label_like_sound_even_when_the_map_says_unknown():
    # the map cannot name it yet, but among the library's classes it resembles a dog most
    unsure = {"unknown": 0.992, "dog": 0.0075, "clock": 0.0004, "duck": 0.0001}
    named_other = {"running_water": 1.0, "dog": 1e-12, "unknown": 1e-9}
    assert interest_probability(unsure, "dog") > 0.9
    assert interest_probability(named_other, "dog") < 1e-6
    assert interest_probability(unsure, "clock") < 0.1
    # no evidence yet: every class alike; no class at all: nothing to weigh
    assert interest_probability({"unknown": 1.0, "dog": 0.0, "clock": 0.0}, "dog") == 0.5
    assert interest_probability({"unknown": 1.0}, "dog") == 0.0


def test_route_order_is_the_shortest_through_every_neighbourhood():
    # nodes on a line; groups of one or two nodes: brute force over orders and entry points
    from itertools import permutations, product

    xs = np.array([0.0, 1.0, 2.5, 4.0, 5.0, -3.0, -1.5, 7.0])
    dist = np.abs(xs[:, None] - xs[None, :])
    d0 = np.abs(xs - 0.2)
    groups = [np.array([1, 5]), np.array([3]), np.array([6, 7]), np.array([2, 4])]

    def length(order, picks, w):
        ahead = sum(w[g] - 1 for g in order)
        c, prev = 0.0, None
        for g, n in zip(order, picks, strict=True):
            c += (1 + ahead) * (d0[n] if prev is None else dist[prev, n])
            ahead -= w[g] - 1
            prev = n
        return c

    for w in (np.ones(4), np.array([1.0, 1.0, 10.0, 1.0])):
        best = min(length(o, p, w) for o in permutations(range(4))
                   for p in product(*[groups[g] for g in o]))
        order, nodes, cost = solve_route(d0, dist, groups, w)
        assert sorted(order) == [0, 1, 2, 3]
        assert all(n in groups[g] for g, n in zip(order, nodes, strict=True))
        assert cost == pytest.approx(length(order, nodes, w))
        assert cost <= best * 1.05 + 1e-9  # 2-opt/or-opt: at (or near) the optimum here
    # a heavy group is pulled to the front
    order, _, _ = solve_route(d0, dist, groups, np.array([1.0, 1.0, 10.0, 1.0]))
    assert order[0] == 2


def test_route_neighbourhoods_finish_a_source_only_when_approached_and_tight():
    cells = np.zeros((80, 120), np.int8)
    cells[0, :] = cells[-1, :] = cells[:, 0] = cells[:, -1] = 100
    occ = OccupancyMap(cells, 0.1, (0.0, 0.0))
    rp = RoutePlanner(occ, PlanningConfig(), Config().source_map)
    pose = (1.5, 1.5, 0.0)
    rp.visit(np.array([pose[:2]]))
    tight = np.linalg.inv(np.diag([0.05, 0.03]) ** 2)
    loose = np.linalg.inv(np.diag([0.6, 0.1]) ** 2)
    far = Target(1, True, np.array([[9.0, 6.0]]), tight[None], 1.0, 1.0, np.zeros(2))
    near = Target(2, True, np.array([[2.5, 1.5]]), tight[None], 1.0, 1.0, np.zeros(2))
    wide = Target(3, True, np.array([[3.0, 2.5]]), loose[None], 1.0, 1.0, np.zeros(2))
    reach = np.ones(len(rp.coarse.fine), bool)
    groups, _ = rp.groups([far, near, wide], pose, reach)
    need = {g.key: g.need for g in groups}
    # far: confident but never approached -> visit its disc; near: done; wide: approached
    # but loose -> crossing views along its minor axis (y), so at x ~ 3 +- 1.5..3 m
    assert need.get("source:1") == "approach" and "source:2" not in need
    assert need.get("source:3") == "views"
    g1 = next(g for g in groups if g.key == "source:1")
    d1 = np.hypot(*(rp.coarse.xy[g1.nodes] - [9.0, 6.0]).T)
    assert np.all(d1 <= APPROACH_M + 1e-9)
    g3 = next(g for g in groups if g.key == "source:3")
    v = rp.coarse.xy[g3.nodes] - [3.0, 2.5]
    assert np.all(np.abs(v[:, 0]) <= np.hypot(v[:, 0], v[:, 1]) * math.sin(math.radians(36)))
    # the unheard space is in the route too; the robot's own surroundings are never a goal
    assert any(g.need == "unheard" for g in groups)
    assert all(np.all(np.hypot(*(rp.coarse.xy[g.nodes] - pose[:2]).T) > 2.0) for g in groups)
    # a decision drives to the first entry point of the route
    d = rp.decide(0.0, pose, [], "start")
    assert d.plan is not None and d.candidates[0].status == "chosen"
