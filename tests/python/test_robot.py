"""soundmap.robot: maps (ROS map_server format), MRPT localization, A*/OMPL planning (issue 5)."""

from __future__ import annotations

import numpy as np
import pytest

from soundmap.config import LocalizationConfig, PlanningConfig
from soundmap.errors import InputError
from soundmap.robot import (
    OccupancyMap,
    ParticleFilterLocalizer,
    plan_trajectory,
    pose_errors,
    simulate_sensors,
)
from soundmap.robot.maps import FREE, OCCUPIED, UNKNOWN


@pytest.fixture(scope="module")
def room() -> OccupancyMap:
    return OccupancyMap.paper_room()


def test_paper_room_matches_the_paper(room: OccupancyMap) -> None:
    assert (room.width, room.height) == (190, 115)  # paper VI-A, Fig. 5
    assert room.resolution == pytest.approx(0.1)
    assert room.extent == pytest.approx((-9.5, 9.5, -5.75, 5.75))
    assert room.is_free(0.0, 0.0) and room.is_free(8.8, 4.8) and room.is_free(-8.8, -4.8)
    assert not room.is_free(0.0, 5.1)  # north wall
    assert room.is_free(6.5, 5.1)  # the doorway
    assert not room.is_free(-4.0, 1.5)  # table
    assert not room.is_free(20.0, 0.0)
    assert {FREE, OCCUPIED, UNKNOWN} == set(np.unique(room.cells).tolist())


def test_save_load_round_trip_and_cpp_loader_agree(room: OccupancyMap, tmp_path) -> None:
    from soundmap import _robot

    p = room.save(tmp_path / "m.yaml")
    again = OccupancyMap.load(p)
    np.testing.assert_array_equal(again.cells, room.cells)
    assert again.origin == pytest.approx(room.origin)
    cpp = _robot.OccupancyMap.load_ros(str(p))
    np.testing.assert_array_equal(np.asarray(cpp.cells), room.cells)
    # PNG images load too (Python side), with negate honoured.
    from PIL import Image

    img = np.where(room.cells[::-1] == OCCUPIED, 255, np.where(room.cells[::-1] == FREE, 0, 128))
    Image.fromarray(img.astype(np.uint8)).save(tmp_path / "neg.png")
    (tmp_path / "neg.yaml").write_text(
        "image: neg.png\nresolution: 0.1\norigin: [-9.5, -5.75, 0]\nnegate: 1\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n")
    np.testing.assert_array_equal(OccupancyMap.load(tmp_path / "neg.yaml").cells, room.cells)


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("image: [unclosed\nresolution: 0.1\n", "malformed YAML"),
        ("resolution: 0.1\norigin: [0, 0, 0]\n", "missing key 'image'"),
        ("image: nothere.pgm\nresolution: 0.1\norigin: [0, 0, 0]\n", "does not exist"),
        ("image: m.pgm\nresolution: -0.1\norigin: [0, 0, 0]\n", "resolution must be > 0"),
        ("image: m.pgm\nresolution: fine\norigin: [0, 0, 0]\n", "'resolution' must be a number"),
        ("image: m.pgm\nresolution: 0.1\norigin: [0, 0]\n", "origin must be a list"),
        ("image: m.pgm\nresolution: 0.1\norigin: [0, 0, 0]\nfree_thresh: 0.9\n", "free_thresh"),
        ("image: bad.pgm\nresolution: 0.1\norigin: [0, 0, 0]\n", "not a readable"),
    ],
)
def test_malformed_maps_give_clear_errors(room: OccupancyMap, tmp_path, text: str,
                                          needle: str) -> None:
    room.save(tmp_path / "m.yaml")
    (tmp_path / "bad.pgm").write_bytes(b"this is no image")
    (tmp_path / "x.yaml").write_text(text)
    with pytest.raises(InputError, match=needle):
        OccupancyMap.load(tmp_path / "x.yaml")


def test_cpp_loader_errors(tmp_path) -> None:
    from soundmap import _robot

    (tmp_path / "x.yaml").write_text("image: gone.pgm\nresolution: 0.1\norigin: [0, 0, 0]\n")
    with pytest.raises(RuntimeError, match="does not exist"):
        _robot.OccupancyMap.load_ros(str(tmp_path / "x.yaml"))
    (tmp_path / "y.yaml").write_text("resolution: 0.1\n")
    with pytest.raises(RuntimeError, match="missing key 'image'"):
        _robot.OccupancyMap.load_ros(str(tmp_path / "y.yaml"))


def test_planning_errors(room: OccupancyMap) -> None:
    with pytest.raises(InputError, match="start .* inside an obstacle"):
        plan_trajectory(room, (-4.0, 1.5, 0.0), [(0.0, 0.0)])
    with pytest.raises(InputError, match="goal .* inside an obstacle"):
        plan_trajectory(room, (0.0, 0.0, 0.0), [(3.5, 2.0)])
    with pytest.raises(InputError, match="no goals"):
        plan_trajectory(room, (0.0, 0.0, 0.0), [])
    cells = np.zeros((40, 60), dtype=np.int8)
    cells[:, 30] = OCCUPIED
    split = OccupancyMap(cells, 0.1, (0.0, 0.0))
    with pytest.raises(InputError, match="unreachable"):
        plan_trajectory(split, (1.0, 2.0, 0.0), [(5.0, 2.0)])


def test_planned_drive_is_safe_smooth_and_paper_paced(room: OccupancyMap) -> None:
    cfg = PlanningConfig()
    tr = plan_trajectory(room, (-7.0, -3.5, 0.0), [(-1.5, -2.5), (5.0, 0.5), (0.0, 3.0)], cfg)
    assert np.all(np.diff(tr.t) > 0) and 1 / np.median(np.diff(tr.t)) >= 10
    infl = room.inflated(cfg.robot_radius)
    assert all(infl.is_free(x, y) for x, y in zip(tr.x, tr.y, strict=True))
    assert tr.length <= 1.05 * tr.grid_path_length
    assert np.abs(np.diff(tr.kappa)).max() <= cfg.max_curvature_rate / cfg.rate_hz + 0.01
    assert tr.v.max() <= cfg.max_speed + 1e-9
    assert np.abs(tr.omega).max() <= cfg.max_angular_speed + 1e-6
    assert tr.mean_speed == pytest.approx(0.4, abs=0.03)
    assert (tr.x[-1], tr.y[-1]) == pytest.approx((0.0, 3.0), abs=0.01)


def test_tracking_on_a_planned_drive(room: OccupancyMap) -> None:
    tr = plan_trajectory(room, (-7.0, -3.5, 0.0), [(5.0, 0.5)])
    data = simulate_sensors(room, tr.poses(), seed=3)
    assert data.scans.shape[1] == 181 and np.isnan(data.scans).mean() < 0.5
    loc = ParticleFilterLocalizer(room, LocalizationConfig())
    est = loc.run(data, start=data.truth[0])
    pos, head = pose_errors(est[1:], data.truth[1:])
    # measured 0.17 cm / 0.013 deg (issue target 3 cm); odometry alone drifts by decimetres, so
    # a filter that ignored the scans fails
    assert np.sqrt((pos**2).mean()) <= 0.006
    assert np.degrees(np.sqrt((head**2).mean())) <= 0.1
    assert min(e.particles for e in est[1:]) >= 1000
    assert all(np.all(np.linalg.eigvalsh(e.cov) >= -1e-12) for e in est[1:])


def test_tracking_when_the_world_differs_from_the_map(room: OccupancyMap) -> None:
    """Scans from a world with furniture the filter's map does not have (six 0.5 m boxes near the
    walls and the table moved 1 m east): the filter still tracks."""
    tr = plan_trajectory(room, (-7.0, -3.5, 0.0), [(5.0, 0.5)])
    cells = room.cells.copy()
    for x, y in [(-2.0, -4.5), (2.0, 4.5), (8.5, -1.0), (-8.5, 1.0), (0.0, -4.8), (4.0, -4.6)]:
        ix, iy = room.cell_of(x, y)
        cells[iy - 2:iy + 3, ix - 2:ix + 3] = OCCUPIED
    table = (room.cells == OCCUPIED) & _box_mask(room, (-5.5, -2.5), (0.5, 2.5))
    cells[table] = FREE
    cells[np.roll(table, 10, axis=1)] = OCCUPIED
    world = OccupancyMap(cells, room.resolution, room.origin)
    assert (world.cells != room.cells).sum() > 150
    infl = world.inflated(0.3)
    assert all(infl.is_free(x, y) for x, y in zip(tr.x, tr.y, strict=True))
    data = simulate_sensors(world, tr.poses(), seed=3)
    est = ParticleFilterLocalizer(room, LocalizationConfig()).run(data, start=data.truth[0])
    pos, head = pose_errors(est[1:], data.truth[1:])
    rmse, hdeg = np.sqrt((pos**2).mean()), np.degrees(np.sqrt((head**2).mean()))
    print(f"\nworld != map: RMSE {rmse * 100:.2f} cm, heading {hdeg:.3f} deg")
    assert rmse <= 0.01 and hdeg <= 0.2  # measured 0.24 cm, 0.015 deg


def _box_mask(m: OccupancyMap, xs, ys) -> np.ndarray:
    x = m.origin[0] + (np.arange(m.width) + 0.5) * m.resolution
    y = m.origin[1] + (np.arange(m.height) + 0.5) * m.resolution
    return ((x[None, :] >= xs[0]) & (x[None, :] <= xs[1]) & (y[:, None] >= ys[0])
            & (y[:, None] <= ys[1]))


def _dijkstra_length(m: OccupancyMap, start, goal) -> float:
    """Oracle: scipy Dijkstra over the 8-connected free cells of m (edges r and r*sqrt(2), a
    diagonal only when both side cells are free), start cell to goal cell."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    free = m.cells == FREE
    h, w = free.shape
    idx = np.arange(h * w).reshape(h, w)
    r = m.resolution
    diag = free[:-1, :-1] & free[1:, 1:] & free[:-1, 1:] & free[1:, :-1]
    edges = [(idx[:, :-1], idx[:, 1:], free[:, :-1] & free[:, 1:], r),
             (idx[:-1, :], idx[1:, :], free[:-1, :] & free[1:, :], r),
             (idx[:-1, :-1], idx[1:, 1:], diag, r * np.sqrt(2)),
             (idx[:-1, 1:], idx[1:, :-1], diag, r * np.sqrt(2))]
    a = np.concatenate([e[0][e[2]] for e in edges])
    b = np.concatenate([e[1][e[2]] for e in edges])
    wt = np.concatenate([np.full(e[2].sum(), e[3]) for e in edges])
    g = coo_matrix((wt, (a, b)), shape=(h * w, h * w)).tocsr()
    (sx, sy), (gx, gy) = m.cell_of(*start[:2]), m.cell_of(*goal)
    return float(dijkstra(g, directed=False, indices=idx[sy, sx])[idx[gy, gx]])


@pytest.mark.parametrize(("start", "goal"), [((-2.5, 4.5, 0.0), (0.5, 4.5)),
                                             ((-7.0, -3.5, 0.0), (5.0, 0.5)),
                                             ("wall", None)])
def test_astar_length_equals_dijkstra_on_the_inflated_grid(room: OccupancyMap, start,
                                                          goal) -> None:
    """The planner's A* grid path against scipy's Dijkstra on the same robot-radius-inflated
    grid; a planner that ignored obstacles would find the (shorter) obstacle-free length."""
    m = room
    if start == "wall":  # a wall with one gap: the detour is long
        cells = np.zeros((40, 60), dtype=np.int8)
        cells[:32, 30] = OCCUPIED
        m, start, goal = OccupancyMap(cells, 0.1, (0.0, 0.0)), (1.0, 0.5, 0.0), (5.0, 0.5)
    cfg = PlanningConfig()
    tr = plan_trajectory(m, start, [goal], cfg)
    want = _dijkstra_length(m.inflated(cfg.robot_radius), start, goal)
    bare = _dijkstra_length(OccupancyMap(np.zeros_like(m.cells), m.resolution, m.origin),
                            start, goal)
    assert tr.grid_path_length == pytest.approx(want, rel=1e-9)
    assert np.sum(np.linalg.norm(np.diff(tr.grid_path, axis=0), axis=1)) == pytest.approx(
        want, abs=2 * m.resolution)  # the cell path itself (exact start/goal at its ends)
    if goal != (5.0, 0.5) or m is not room:
        assert want > bare + 0.5  # the obstacles really lengthen this path
    infl = m.inflated(cfg.robot_radius)
    assert all(infl.is_free(x, y) for x, y in zip(tr.x, tr.y, strict=True))


def test_localizer_input_errors(room: OccupancyMap) -> None:
    loc = ParticleFilterLocalizer(room)
    with pytest.raises(InputError, match="181 rays"):
        loc.step(np.zeros(3), np.ones(10))
    with pytest.raises(InputError, match="not in free space"):
        loc.init_pose((-4.0, 1.5, 0.0))


def test_cli_plan_writes_trajectory_and_picture(tmp_path) -> None:
    from soundmap.cli import main
    from soundmap.io.poses import read_poses

    out = tmp_path / "plan"
    assert main(["robot", "plan", "--start=-7,-3.5,0", "--goal", "5,0.5", "--out",
                 str(out)]) == 0
    poses = read_poses(out / "poses.csv")
    assert poses.x[-1] == pytest.approx(5.0, abs=0.01)
    assert (out / "plan.png").stat().st_size > 10_000
    # Fresh folders: each refusal must come from the bad start or goal, not a non-empty --out.
    bad = tmp_path / "bad"
    assert main(["robot", "plan", "--start", "0,0", "--goal", "5,0.5", "--out", str(bad)]) == 1
    assert main(["robot", "plan", "--start", "0,0,0", "--goal", "3.5,2.0", "--out",
                 str(bad)]) == 1
    assert not bad.exists()


@pytest.mark.parametrize(("start", "goal", "seed"), [((-7.0, -3.5, 0.0), (5.0, 0.5), 8),
                                                     ((7.5, -2.5, 3.0), (-7.5, -3.5), 5)])
def test_global_localization_converges_within_five_metres(room: OccupancyMap, start, goal,
                                                          seed) -> None:
    # The second start has a near-mirror pose (the room is almost 180-degree symmetric); without
    # tempered weights the filter locked onto the mirror in 3 of 6 seeds.
    tr = plan_trajectory(room, start, [goal])
    data = simulate_sensors(room, tr.poses(), seed=seed)
    n = 250  # 25 s, 10 m of driving
    data = type(data)(data.t[:n], data.odometry[:n], data.scans[:n], data.truth[:n])
    loc = ParticleFilterLocalizer(room)
    est = loc.run(data, start=None)  # uniform prior over free space
    assert est[1].particles >= 10_000
    pos, head = pose_errors(est[1:], data.truth[1:])
    travelled = np.cumsum(np.linalg.norm(np.diff(data.truth[:, :2], axis=0), axis=1))
    bad = np.flatnonzero((pos > 0.1) | (head > np.deg2rad(3)))
    converged_after = 0.0 if len(bad) == 0 else travelled[bad[-1] + 1]
    assert bad[-1] + 1 < len(pos) if len(bad) else True
    assert converged_after <= 5.0
    assert np.sqrt((pos[-100:] ** 2).mean()) <= 0.03


def test_every_trajectory_sample_is_in_free_space_of_the_inflated_grid(room: OccupancyMap) -> None:
    """Random start poses and goals in the paper room: every 20-Hz sample of every plan lies in
    a free cell of the robot-radius-inflated grid. The collision check used to sample the 1-cm
    path chords at their ends only, so a chord that grazed a cell corner let a trajectory sample
    fall in it (1 of 60 plans of one start and goal, depending on OMPL's random state)."""
    cfg = PlanningConfig()
    infl = room.inflated(cfg.robot_radius)
    rng = np.random.default_rng(7)
    free = np.argwhere(infl.cells == 0)
    centre = lambda c: (room.origin[0] + (c[1] + 0.5) * room.resolution,  # noqa: E731
                        room.origin[1] + (c[0] + 0.5) * room.resolution)
    for _ in range(60):
        s, g = centre(free[rng.integers(len(free))]), centre(free[rng.integers(len(free))])
        tr = plan_trajectory(room, (*s, float(rng.uniform(-3, 3))), [g], cfg)
        assert all(infl.is_free(x, y) for x, y in zip(tr.x, tr.y, strict=True)), (s, g)
