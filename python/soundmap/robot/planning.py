"""Path planning and path following (paper IV-B, VI-A) behind soundmap._robot: A* (implicit grid)
on the robot-radius-inflated grid, OMPL PathSimplifier, subgoals ~5 m along the path,
fourth-order/cubic curvature polynomials between them (continuous curvature, Newton shooting on
the end pose), and a
velocity profile under 1.1 m/s, 1.3 rad/s with a 0.4 m/s average, sampled at ``rate_hz``."""

from __future__ import annotations

import csv
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from soundmap.config import PlanningConfig, core_params
from soundmap.errors import InputError
from soundmap.io.poses import Poses
from soundmap.robot.maps import OccupancyMap


@dataclass
class Trajectory:
    """Timed poses along the planned motion: t (s), x, y (m), theta (rad), v (m/s), omega (rad/s),
    kappa (1/m); plus the global path it follows and the subgoal poses."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    v: np.ndarray
    omega: np.ndarray
    kappa: np.ndarray
    path: np.ndarray  # (K, 2) OMPL-simplified global path
    grid_path: np.ndarray  # (G, 2) A* cell path
    subgoals: np.ndarray  # (S, 3)
    grid_path_length: float  # m, shortest 8-connected grid path
    length: float  # m, arc length
    spin_duration: float = 0.0  # s of in-place turning (start, sharp goals; v = 0, kappa 0)

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    @property
    def mean_speed(self) -> float:
        return self.length / self.duration if self.duration > 0 else 0.0

    def poses(self) -> Poses:
        return Poses(self.t.copy(), self.x.copy(), self.y.copy(), self.theta.copy())

    def as_array(self) -> np.ndarray:
        """(N, 3) x, y, theta."""
        return np.stack([self.x, self.y, self.theta], axis=1)

    def write_csv(self, path: str | Path) -> None:
        """CSV t,x,y,theta,v,omega,kappa (the first four columns are a soundmap poses file)."""
        with Path(path).open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["t", "x", "y", "theta", "v", "omega", "kappa"])
            for row in zip(self.t, self.x, self.y, self.theta, self.v, self.omega, self.kappa,
                           strict=True):
                w.writerow([f"{v:.6f}" for v in row])


def core_config(cfg: PlanningConfig):  # type: ignore[valid-type]
    from soundmap import _robot

    planners = _robot.global_planners()
    if cfg.global_planner not in planners:
        raise InputError(f"planning.global_planner {cfg.global_planner!r} is not a planner: "
                         f"{', '.join(planners)}")
    if not cfg.planner_time_limit > 0:
        raise InputError(f"planning.planner_time_limit must be > 0 s (got "
                         f"{cfg.planner_time_limit})")
    return core_params(cfg)


def plan_trajectory(map: OccupancyMap, start: Sequence[float], goals: Sequence[Sequence[float]],
                    config: PlanningConfig | None = None) -> Trajectory:
    """Plan from ``start`` (x, y, theta) through ``goals`` [(x, y), ...] in order. Raises
    InputError for a start or goal in an obstacle, an unreachable goal or a bad config."""
    from soundmap import _robot

    cfg = config or PlanningConfig()
    s = np.asarray(start, dtype=float).reshape(-1)
    if s.size == 2:
        s = np.append(s, 0.0)
    if s.size != 3 or not np.all(np.isfinite(s)):
        raise InputError(f"start must be (x, y, theta) numbers, got {start!r}")
    g = [np.asarray(p, dtype=float).reshape(-1) for p in goals]
    if not g:
        raise InputError("no goals given: pass at least one goal (x, y)")
    for p in g:
        if p.size != 2 or not np.all(np.isfinite(p)):
            raise InputError(f"every goal must be (x, y) numbers, got {p.tolist()!r}")
    if cfg.rate_hz < 10:
        raise InputError(f"planning.rate_hz must be >= 10 Hz (got {cfg.rate_hz})")
    from soundmap.limits import CONFIG, MAX_INFLATION_CELLS, check_number

    for key in ("rate_hz", "robot_radius", "path_clearance", "mean_speed", "max_speed",
                "subgoal_distance", "min_subgoal_distance"):
        check_number(f"planning.{key}", getattr(cfg, key), CONFIG[f"planning.{key}"])
    reach = (cfg.robot_radius + max(cfg.path_clearance, 0.0)) / map.resolution
    if reach > MAX_INFLATION_CELLS:
        raise InputError(f"planning.robot_radius + path_clearance = "
                         f"{cfg.robot_radius + cfg.path_clearance:g} m is {reach:.0f} cells of "
                         f"the {map.resolution:g}-m map, more than the limit of "
                         f"{MAX_INFLATION_CELLS} cells")
    try:
        tr = _robot.plan_trajectory(map.to_core(), s, [p[:2] for p in g], core_config(cfg))
    except _robot.PlanningError as e:
        raise InputError(f"planning: {e}") from e
    return Trajectory(np.array(tr.t), np.array(tr.x), np.array(tr.y), np.array(tr.theta),
                      np.array(tr.v), np.array(tr.omega), np.array(tr.kappa), np.array(tr.path),
                      np.array(tr.grid_path), np.array(tr.subgoals), float(tr.grid_path_length),
                      float(tr.length), float(tr.spin_duration))
