"""A hard robot scenario family (issue #20): what a real robot's localization meets, simulated.

Each scene is a room map the filter is given, a *world* that differs from it, a true drive and
the odometry + laser the robot would log there:

- people walking through the laser's view (moving discs that shorten the rays they cross);
- furniture displaced from the map (a box moved 0.3 m and turned 10 deg);
- a 2-m glass section of a wall (mapped as wall, the laser sees through it: no return);
- wheel slip (odometry reports double the distance for 1 s), twice;
- an odometry glitch (one bogus increment of 2 m and -60 deg);
- kidnapping (the true pose teleports by 2-5 m, up to 180 deg, while odometry reports nothing);
- and a separate symmetric room (180-degree rotational twin poses) for global localization.

Everything is deterministic per seed. ``score_recovery`` measures what the issue asks: recovery
(the error stays below 0.3 m for 5 s) within 5 s of each glitch or kidnapping, and the tracking
RMSE outside the 5 s after every event.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from soundmap.config import LocalizationConfig
from soundmap.robot.localization import PoseEstimate, SensorData, simulate_sensors
from soundmap.robot.maps import FREE, OCCUPIED, OccupancyMap

RES = 0.1  # m per cell
RECOVERED_M = 0.3  # error below this for RECOVERY_HOLD_S counts as recovered
RECOVERY_HOLD_S = 5.0
RECOVERY_WITHIN_S = 5.0
EVENT_WINDOW_S = 5.0  # steps this long after an event are left out of the tracking RMSE


@dataclass
class Event:
    kind: str  # "slip", "glitch", "kidnap"
    t: float  # s, when it happens
    detail: str = ""


@dataclass
class HardScene:
    """A map, the world the sensors see, the true drive and the logged sensors."""

    name: str
    seed: int
    map: OccupancyMap  # what the filter is given
    world: OccupancyMap  # what the laser sees (displaced furniture, glass)
    data: SensorData  # t, odometry (with slips / glitch / kidnap), scans (with people), truth
    events: list[Event] = field(default_factory=list)
    twin: np.ndarray | None = None  # symmetric room: the twin of each true pose (N, 3)


def _box(cells: np.ndarray, x0: float, x1: float, y0: float, y1: float, value: int) -> None:
    iy0, iy1, ix0, ix1 = (int(round(v / RES)) for v in (y0, y1, x0, x1))
    cells[iy0:iy1, ix0:ix1] = value


def _rotated_box(cells: np.ndarray, cx: float, cy: float, w: float, h: float, deg: float) -> None:
    ys, xs = np.mgrid[0:cells.shape[0], 0:cells.shape[1]]
    px, py = (xs + 0.5) * RES - cx, (ys + 0.5) * RES - cy
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    u, v = c * px + s * py, -s * px + c * py
    cells[(np.abs(u) <= w / 2) & (np.abs(v) <= h / 2)] = OCCUPIED


def _room(width: float, height: float) -> np.ndarray:
    cells = np.full((int(round(height / RES)), int(round(width / RES))), FREE, np.int8)
    wall = 0.2
    _box(cells, 0, width, 0, wall, OCCUPIED)
    _box(cells, 0, width, height - wall, height, OCCUPIED)
    _box(cells, 0, wall, 0, height, OCCUPIED)
    _box(cells, width - wall, width, 0, height, OCCUPIED)
    return cells


def hard_room() -> tuple[OccupancyMap, OccupancyMap]:
    """The 12 x 9 m room (map, world): a table, a shelf, a cabinet, a pillar, a box that the
    world has moved 0.3 m and turned 10 deg, and a 2-m glass section of the top wall."""
    cells = _room(12.0, 9.0)
    _box(cells, 5.0, 7.0, 4.0, 5.0, OCCUPIED)  # table
    _box(cells, 1.0, 3.0, 8.3, 8.8, OCCUPIED)  # shelf on the top wall
    _box(cells, 10.5, 11.8, 1.0, 2.0, OCCUPIED)  # cabinet on the right wall
    _box(cells, 9.8, 10.2, 7.3, 7.7, OCCUPIED)  # pillar
    world = cells.copy()
    _box(cells, 0.8, 1.4, 4.2, 4.8, OCCUPIED)  # the box, where the map has it
    _rotated_box(world, 1.1 + 0.2, 4.5 + 0.22, 0.6, 0.6, 10.0)  # where it is now (0.3 m, 10 deg)
    _box(world, 6.0, 8.0, 8.8, 9.0, FREE)  # glass: the laser sees through (nothing behind)
    return OccupancyMap(cells, RES, (0.0, 0.0)), OccupancyMap(world, RES, (0.0, 0.0))


def symmetric_room() -> OccupancyMap:
    """A 10 x 6 m room whose walls and boxes repeat under a 180-degree turn about its centre,
    except a niche in the top wall at x 5.4..6.2 that only the middle of the room can see."""
    cells = _room(10.0, 6.0)
    for x0, y0 in ((2.0, 4.6), (7.4, 0.8)):  # a box and its twin
        _box(cells, x0, x0 + 0.6, y0, y0 + 0.6, OCCUPIED)
    _box(cells, 5.4, 6.2, 5.8, 6.0, FREE)  # the niche (cells beyond stay outside the grid)
    return OccupancyMap(cells, RES, (0.0, 0.0))


def _ellipse(t: np.ndarray, centre, a: float, b: float, v: float, phase0: float,
             direction: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Poses along an ellipse at speed v from phase0 (phase per time step integrated), and the
    phases."""
    phi = np.empty(len(t))
    phi[0] = phase0
    dt = np.diff(t, prepend=t[0])
    for k in range(1, len(t)):
        speed = math.hypot(a * math.sin(phi[k - 1]), b * math.cos(phi[k - 1]))
        phi[k] = phi[k - 1] + direction * v * dt[k] / speed
    x, y = centre[0] + a * np.cos(phi), centre[1] + b * np.sin(phi)
    dx, dy = -a * np.sin(phi) * direction, b * np.cos(phi) * direction
    return np.stack([x, y, np.arctan2(dy, dx)], axis=1), phi


def _people(t: np.ndarray, rng: np.random.Generator) -> list[tuple[np.ndarray, np.ndarray]]:
    """Two walkers (centre x, y over time) pacing straight lines through the room at ~1 m/s."""
    walkers = []
    for (p0, p1), speed in ((((1.0, 7.8), (11.0, 7.8)), 1.0), (((11.0, 0.8), (4.0, 8.2)), 0.8)):
        p0, p1 = np.asarray(p0), np.asarray(p1)
        length = float(np.linalg.norm(p1 - p0))
        s = (rng.uniform(0, 2 * length) + speed * t) % (2 * length)
        s = np.where(s > length, 2 * length - s, s)  # back and forth
        pos = p0 + (p1 - p0) * (s / length)[:, None]
        walkers.append((pos[:, 0], pos[:, 1]))
    return walkers


def _occlude(scans: np.ndarray, truth: np.ndarray, walkers, cfg: LocalizationConfig,
             radius: float = 0.22) -> None:
    """Shorten every ray that crosses a walker (a disc of ``radius``) before its return."""
    ang = np.linspace(-np.radians(cfg.laser_fov_deg) / 2, np.radians(cfg.laser_fov_deg) / 2,
                      cfg.laser_rays)
    for k in range(len(truth)):
        x, y, th = truth[k]
        dirs = np.stack([np.cos(th + ang), np.sin(th + ang)], axis=1)
        for wx, wy in walkers:
            c = np.array([wx[k] - x, wy[k] - y])
            along = dirs @ c
            miss2 = c @ c - along**2
            hit = (along > 0) & (miss2 < radius**2)
            r = along - np.sqrt(np.maximum(radius**2 - miss2, 0.0))
            cur = scans[k]
            closer = hit & ((~np.isfinite(cur)) | (r < cur))
            cur[closer] = r[closer]


def hard_scene(seed: int, duration: float = 90.0, config: LocalizationConfig | None = None,
               *, people: bool = True, events: bool = True) -> HardScene:
    """One seed of the hard family in the 12 x 9 m room: a 0.4 m/s ellipse tour, walkers,
    the moved box and the glass, two slips, a glitch and a kidnapping at seeded times."""
    cfg = config or LocalizationConfig()
    rng = np.random.default_rng(10_000 + seed)
    occ, world = hard_room()
    dt = 1.0 / cfg.rate_hz
    t = np.arange(0.0, duration + 1e-9, dt)
    centre, a, b, v = (6.0, 4.5), 3.8, 2.6, 0.4
    direction = 1.0 if rng.uniform() < 0.5 else -1.0
    truth, phi = _ellipse(t, centre, a, b, v, rng.uniform(0, 2 * math.pi), direction)
    ev: list[Event] = []
    k_kidnap = None
    if events:
        t_slip = [rng.uniform(8, 14), rng.uniform(64, 72) * duration / 90.0]
        t_glitch = rng.uniform(20, 30) * duration / 90.0
        t_kidnap = rng.uniform(42, 52) * duration / 90.0
        # Kidnapping: the robot is carried to another point of the tour (2-5 m away), maybe
        # facing the other way round, and goes on from there.
        k_kidnap = int(round(t_kidnap / dt))
        here = truth[k_kidnap - 1]
        options = []
        for p in np.linspace(0, 2 * math.pi, 720, endpoint=False):
            q = np.array([centre[0] + a * math.cos(p), centre[1] + b * math.sin(p)])
            if 2.0 <= np.linalg.norm(q - here[:2]) <= 5.0:
                options.append(p)
        p_new = float(rng.choice(options))
        d_new = direction if rng.uniform() < 0.5 else -direction
        rest, _ = _ellipse(t[k_kidnap:] - t[k_kidnap], centre, a, b, v, p_new, d_new)
        truth[k_kidnap:] = rest
        jump = truth[k_kidnap] - here
        ev.append(Event("kidnap", float(t[k_kidnap]),
                        f"{np.hypot(*jump[:2]):.1f} m, "
                        f"{abs(np.degrees(math.remainder(jump[2], 2 * math.pi))):.0f} deg"))
        ev += [Event("slip", float(ts), "odometry x2 for 1 s") for ts in t_slip]
        ev.append(Event("glitch", float(t[int(round(t_glitch / dt))]), "2 m, -60 deg"))
        ev.sort(key=lambda e: e.t)
    data = simulate_sensors(world, truth, cfg, seed=seed)
    data = SensorData(t, data.odometry, data.scans, truth)
    odo = data.odometry
    for e in ev:
        k = int(round(e.t / dt))
        if e.kind == "slip":
            sl = slice(k, k + int(round(1.0 / dt)))
            odo[sl, :2] *= 2.0
        elif e.kind == "glitch":
            ang = rng.uniform(-math.pi, math.pi)
            odo[k] += (2.0 * math.cos(ang), 2.0 * math.sin(ang), math.radians(-60.0))
        elif e.kind == "kidnap":
            # Carried: the wheels report nothing but their noise.
            odo[k] = rng.normal(0, [cfg.odom_std_xy, cfg.odom_std_xy,
                                    math.radians(cfg.odom_std_phi_deg)])
    if people:
        _occlude(data.scans, truth, _people(t, rng), cfg)
    return HardScene(f"hard-{seed}", seed, occ, world, data, ev)


def symmetric_scene(seed: int, config: LocalizationConfig | None = None) -> HardScene:
    """The symmetric room: the robot stands 3 s at the left end facing the left wall (where its
    180-degree twin at the right end facing right sees the same), then tours the room, which
    brings the niche into view and tells the twins apart."""
    from soundmap.config import PlanningConfig
    from soundmap.robot.planning import plan_trajectory

    cfg = config or LocalizationConfig()
    occ = symmetric_room()
    rng = np.random.default_rng(20_000 + seed)
    start = np.array([2.0 + rng.uniform(-0.3, 0.3), 3.0 + rng.uniform(-0.3, 0.3),
                      math.pi + rng.uniform(-0.2, 0.2)])
    tr = plan_trajectory(occ, start, [(5.0, 1.6), (8.2, 3.0), (5.0, 4.2), (2.0, 3.0)],
                         PlanningConfig(rate_hz=cfg.rate_hz))
    dt = 1.0 / cfg.rate_hz
    still = np.repeat(start[None, :], int(round(3.0 / dt)), axis=0)
    truth = np.concatenate([still, tr.as_array()])
    t = np.arange(len(truth)) * dt
    data = simulate_sensors(occ, truth, cfg, seed=seed)
    data = SensorData(t, data.odometry, data.scans, truth)
    twin = np.stack([10.0 - truth[:, 0], 6.0 - truth[:, 1],
                     np.angle(np.exp(1j * (truth[:, 2] + math.pi)))], axis=1)
    return HardScene(f"symmetric-{seed}", seed, occ, occ, data, [], twin)


@dataclass
class RecoveryScore:
    """What score_recovery measures on one scene."""

    seed: int
    recovery_s: dict[str, float]  # event kind -> seconds to recover (inf: never)
    rmse_m: float  # tracking RMSE outside the EVENT_WINDOW_S after every event
    max_error_m: float  # outside those windows
    not_tracking_s: float  # time the filter reported anything but `tracking`
    health: dict[str, int]  # steps per health state

    @property
    def recovered(self) -> bool:
        return all(v <= RECOVERY_WITHIN_S for v in self.recovery_s.values())


def score_recovery(scene: HardScene, estimates: list[PoseEstimate]) -> RecoveryScore:
    """Recovery time of every glitch and kidnapping, and the RMSE outside the event windows.
    ``estimates`` are the filter's outputs at scene.data.t[1:] (step k for sensor row k)."""
    t = scene.data.t[1:]
    truth = scene.data.truth[1:]
    est = np.array([e.mean for e in estimates])
    err = np.linalg.norm(est[:, :2] - truth[:, :2], axis=1)
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.1
    hold = int(round(RECOVERY_HOLD_S / dt))
    rec: dict[str, float] = {}
    outside = np.ones(len(t), bool)
    for e in scene.events:
        outside &= ~((t >= e.t - 1e-9) & (t < e.t + EVENT_WINDOW_S))
        if e.kind not in ("glitch", "kidnap"):
            continue
        k0 = int(np.searchsorted(t, e.t - 1e-9))
        good = err < RECOVERED_M
        found = math.inf
        for k in range(k0, len(t)):
            window = good[k:k + hold]
            if len(window) < min(hold, len(t) - k0) or not window.all():
                continue
            found = float(t[k] - e.t)
            break
        rec[e.kind] = found
    health: dict[str, int] = {}
    for e in estimates:
        health[e.health] = health.get(e.health, 0) + 1
    not_tracking = sum(v for k, v in health.items() if k != "tracking") * dt
    inside = err[outside]
    return RecoveryScore(scene.seed, rec, float(np.sqrt(np.mean(inside**2))) if inside.size else
                         math.nan, float(inside.max()) if inside.size else math.nan,
                         float(not_tracking), health)
