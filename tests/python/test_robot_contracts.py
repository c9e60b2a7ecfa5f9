"""The robot-input contracts of issue #12 (acceptance 8) that no other test pins down:
- `soundmap run --help` states the laser ray layout and the time base;
- a pose extrapolated between filter steps stays within the last step's motion (it used to fly
  off by up to 1.6 m during global localization).
Row 0 of the odometry and `--start` with negative numbers: tests/python/test_outputs.py
(test_first_odometry_increment_is_ignored, test_run_start_with_negative_numbers_and_odometry_row_0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from soundmap.cli import build_parser
from soundmap.pipeline import LocalizedPoses, SensorStep


def _help(*cmd: str) -> str:
    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    p = sub.choices[cmd[0]]
    for c in cmd[1:]:
        p = next(a for a in p._actions
                 if a.__class__.__name__ == "_SubParsersAction").choices[c]
    return " ".join(p.format_help().split())


def test_run_help_states_ray_layout_and_time_base() -> None:
    h = _help("run")
    assert "counts in seconds from the first audio sample" in h
    assert "ray 0 at -fov/2" in h and "anticlockwise" in h and "both ends included" in h
    assert "Ray i points at -fov/2 + i * fov / (rays - 1) in the robot frame" in h
    assert "first row's increment is ignored" in h
    assert "--start -1,2,0 and --start=-1,2,0 both work" in h


@dataclass
class _Estimate:
    mean: np.ndarray
    cov: np.ndarray
    health: str = "tracking"


class _Scripted:
    """A localizer whose step() returns the given poses in turn (a filter's jumps included)."""

    def __init__(self, poses: list[tuple[float, float, float]]):
        self.poses = [np.asarray(p, float) for p in poses]
        self.k = 0

    def step(self, odometry, ranges, t):
        p = self.poses[self.k]
        self.k += 1
        return _Estimate(p, np.eye(3) * 1e-4)


def test_extrapolated_pose_stays_within_the_last_steps_motion() -> None:
    # 10-Hz steps: a 1.2-m jump of the estimate (a global fix), a turn through +-pi, a stop
    poses = [(0.0, 0.0, 0.0), (0.04, 0.0, 0.05), (1.24, 0.3, 0.4), (1.28, 0.31, 3.1),
             (1.30, 0.32, -3.0), (1.30, 0.32, -3.0)]
    steps = [SensorStep(0.1 * k, (0.0, 0.0, 0.0), np.full(5, 3.0)) for k in range(len(poses))]
    prov = LocalizedPoses(_Scripted(poses), steps)
    worst = 0.0
    for t in np.arange(0.0, 0.1 * len(poses) + 1.0, 0.016):  # past the last step too
        x, y, th = prov.pose_at(float(t))
        k = min(int(math.floor(t / 0.1 + 1e-9)), len(poses) - 1)
        p1 = np.asarray(poses[k])
        p0 = np.asarray(poses[k - 1]) if k else p1
        step_move = math.hypot(*(p1[:2] - p0[:2]))
        step_turn = abs(math.remainder(p1[2] - p0[2], 2 * math.pi))
        move = math.hypot(x - p1[0], y - p1[1])
        turn = abs(math.remainder(th - p1[2], 2 * math.pi))
        assert move <= step_move + 1e-9, (t, move, step_move)
        assert turn <= step_turn + 1e-9, (t, turn, step_turn)
        worst = max(worst, move)
    # the bound is reached (the 1.2-m jump is extrapolated at most one step ahead), not vacuous
    assert 1.0 < worst <= math.hypot(1.2, 0.3) + 1e-9
