"""Robot trajectories for the simulator, in the map frame (x, y in m, theta in rad).

Three kinds (scenario ``[trajectory]``):
- ``timed``: explicit poses [[t, x, y, theta], ...] or a poses CSV (t,x,y,theta), interpolated
  linearly (heading on the circle).
- ``polyline``: waypoints driven at a constant speed along straight segments - soundmap's own
  simple follower, not a planner: position moves at ``speed`` m/s along the polyline, heading is
  the path tangent averaged over +-``heading_smoothing`` m of arc length (the chord direction),
  so the robot turns smoothly through corners (peak rate speed / heading_smoothing rad/s at a
  right angle) instead of pivoting.
- ``planned``: start pose and goals handed to ``soundmap.robot.plan_trajectory`` (A* path and
  curvature-polynomial trajectories, paper IV-B) on the scenario's map.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from soundmap.errors import InputError
from soundmap.io import Poses


@dataclass
class Trajectory:
    """Dense true poses, t strictly increasing from 0."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray

    def at(self, times: np.ndarray) -> np.ndarray:
        """(n, 3) poses at the given times; held constant outside the covered range."""
        times = np.clip(np.asarray(times, dtype=float), self.t[0], self.t[-1])
        th = np.unwrap(self.theta)
        out = np.stack([np.interp(times, self.t, self.x), np.interp(times, self.t, self.y),
                        np.interp(times, self.t, th)], axis=1)
        out[:, 2] = np.angle(np.exp(1j * out[:, 2]))
        return out

    def resampled(self, rate_hz: float, duration: float) -> Poses:
        n = int(np.floor(duration * rate_hz + 1e-9)) + 1
        times = np.arange(n) / rate_hz
        if times[-1] < duration - 1e-9:
            times = np.append(times, duration)
        p = self.at(times)
        return Poses(times, p[:, 0], p[:, 1], p[:, 2])


def timed(rows: np.ndarray) -> Trajectory:
    rows = np.asarray(rows, dtype=float)
    p = Poses(rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 3])  # validates order and finiteness
    return Trajectory(p.t, p.x, p.y, p.theta)


def polyline(waypoints: np.ndarray, speed: float, start_time: float = 0.0,
             heading_smoothing: float = 0.5, rate_hz: float = 100.0,
             initial_heading: float | None = None) -> Trajectory:
    """Constant-speed follower of a polyline (see module docstring)."""
    w = np.asarray(waypoints, dtype=float)
    seg = np.diff(w, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    keep = np.concatenate([[True], seg_len > 1e-9])
    w = w[keep]
    if len(w) < 2:
        raise InputError("trajectory.waypoints: need at least two distinct points")
    seg = np.diff(w, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    s_knots = np.concatenate([[0.0], np.cumsum(seg_len)])
    length = float(s_knots[-1])
    travel = length / speed
    n = int(np.ceil((start_time + travel) * rate_hz)) + 1
    t = np.arange(n) / rate_hz
    s = np.clip((t - start_time) * speed, 0.0, length)
    x = np.interp(s, s_knots, w[:, 0])
    y = np.interp(s, s_knots, w[:, 1])
    # heading: mean unit tangent over +-heading_smoothing of arc length, which for an
    # arc-length parametrised path is exactly the chord p(s + w) - p(s - w): continuous.
    seg_dir = np.arctan2(seg[:, 1], seg[:, 0])
    if heading_smoothing > 0:
        s0 = np.clip(s - heading_smoothing, 0.0, length)
        s1 = np.clip(s + heading_smoothing, 0.0, length)
        dx = np.interp(s1, s_knots, w[:, 0]) - np.interp(s0, s_knots, w[:, 0])
        dy = np.interp(s1, s_knots, w[:, 1]) - np.interp(s0, s_knots, w[:, 1])
        theta = np.arctan2(dy, dx)
    else:
        k = np.clip(np.searchsorted(s_knots, np.minimum(s, length - 1e-9), side="right") - 1,
                    0, len(seg_dir) - 1)
        theta = seg_dir[k]
    if initial_heading is not None:
        theta = np.where(t < start_time, initial_heading, theta)
    return Trajectory(t, x, y, theta)


def planned(map_spec: str | None, start: np.ndarray, goals: np.ndarray,
            planning: dict, base_dir) -> Trajectory:
    """Plan with soundmap.robot.plan_trajectory (built by the robot stage)."""
    try:
        from soundmap import robot
        from soundmap.config import PlanningConfig
    except ImportError as e:
        raise InputError(
            "trajectory.kind = \"planned\" needs soundmap.robot (the planner), which is not "
            f"available in this build ({e}); use kind = \"polyline\" or \"timed\"") from e
    plan: Callable | None = getattr(robot, "plan_trajectory", None)
    occ = getattr(robot, "OccupancyMap", None)
    if plan is None or occ is None:
        raise InputError("trajectory.kind = \"planned\": soundmap.robot has no plan_trajectory/"
                         "OccupancyMap yet; use kind = \"polyline\" or \"timed\"")
    if map_spec is None or map_spec == "paper_room":
        grid = occ.paper_room()
    else:
        from pathlib import Path

        p = Path(map_spec)
        if not p.is_absolute():
            p = Path(base_dir) / p
        if not p.is_file():
            raise InputError(f"map: file {p} does not exist (a ROS map_server YAML)")
        loader = getattr(occ, "load", None) or getattr(occ, "from_yaml", None)
        if loader is None:
            raise InputError("map: soundmap.robot.OccupancyMap has no load() for map files")
        grid = loader(p)
    try:
        cfg = PlanningConfig(**planning)
    except TypeError as e:
        raise InputError(f"trajectory.planning: {e}") from e
    traj = plan(grid, tuple(float(v) for v in start), [tuple(map(float, g)) for g in goals], cfg)
    t = np.asarray(traj.t, dtype=float)
    return Trajectory(t - t[0], np.asarray(traj.x, float), np.asarray(traj.y, float),
                      np.asarray(traj.theta, float))
