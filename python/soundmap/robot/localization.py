"""Particle-filter localization on a known map (paper IV-A, V-A) — MRPT's CMonteCarloLocalization2D
behind soundmap._robot, plus simulated odometry and laser scans for the built-in scenarios.

Tuning (the defaults in :class:`soundmap.config.LocalizationConfig`): likelihood-field sigma 0.1 m
on a 4x supersampled copy of the map (MRPT measures to cell centres, 5 cm behind the faces a laser
hits on a 0.1 m grid), Gaussian odometry motion model with exactly the odometry's noise, KLD
sampling in 1000..3000 particles, and a scan-to-map Gauss-Newton refinement of the mean on a
signed sub-cell distance field whose result also re-centres the particle cloud.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from soundmap.config import LocalizationConfig, core_params
from soundmap.errors import InputError
from soundmap.io.poses import Poses
from soundmap.robot.maps import OccupancyMap


def core_config(cfg: LocalizationConfig):  # type: ignore[valid-type]
    """The C++ LocalizationConfig (laser_* keys into its nested LaserConfig)."""
    return core_params(cfg)


HEALTH_STATES = ("tracking", "uncertain", "lost", "ambiguous")
UNTRUSTED = ("lost", "ambiguous")  # poses the audition chain does not triangulate from


@dataclass
class PoseEstimate:
    """One localization step: pose mean (x, y, theta) in the map frame and its 3x3 covariance."""

    t: float
    mean: np.ndarray
    cov: np.ndarray
    pf_mean: np.ndarray  # MRPT's particle mean before the scan-matching refinement
    particles: int
    refined: bool
    # Localization health (soundmap.robot.HEALTH_STATES): tracking, uncertain, lost, ambiguous.
    health: str = "tracking"
    likelihood: float = float("nan")  # mean per-ray scan likelihood at the particles
    agreement: float = float("nan")  # share of the returns the map explains at `mean`
    injected: bool = False  # recovery injected particles after this step
    # Candidate poses (x, y, theta, share), one row per mode; row 0 is the reported one.
    modes: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))


@dataclass
class SensorData:
    """Simulated robot sensors at times t: odometry increments (dx, dy, dtheta) in the robot frame
    since the previous row, laser ranges (NaN = no return) and the true poses they came from."""

    t: np.ndarray
    odometry: np.ndarray  # (N, 3)
    scans: np.ndarray  # (N, rays)
    truth: np.ndarray  # (N, 3)


class ParticleFilterLocalizer:
    """MRPT Monte-Carlo localization (paper IV-A). ``init_pose`` for tracking, ``init_global``
    (the default at construction) for a uniform prior; ``step`` per odometry + scan pair."""

    def __init__(self, map: OccupancyMap, config: LocalizationConfig | None = None) -> None:
        from soundmap import _robot

        self.config = config or LocalizationConfig()
        self.map = map
        try:
            self._core = _robot.ParticleFilterLocalizer(map.to_core(), core_config(self.config))
        except ValueError as e:
            raise InputError(f"localization config: {e}") from e

    def init_pose(self, mean, cov=None) -> None:
        mean = np.asarray(mean, dtype=float).reshape(3)
        cov = np.diag([0.1**2, 0.1**2, np.deg2rad(3) ** 2]) if cov is None else np.asarray(cov)
        if not self.map.is_free(mean[0], mean[1]):
            raise InputError(f"initial pose ({mean[0]:.2f}, {mean[1]:.2f}) is not in free space")
        self._core.init_pose(mean, cov)

    def init_global(self) -> None:
        self._core.init_global()

    def step(self, odometry, ranges, t: float = 0.0) -> PoseEstimate:
        odo = np.asarray(odometry, dtype=float).reshape(3)
        r = np.asarray(ranges, dtype=float).reshape(-1)
        if r.size != self.config.laser_rays:
            raise InputError(f"scan has {r.size} ranges but the laser config has "
                             f"{self.config.laser_rays} rays (LocalizationConfig.laser_rays)")
        e = self._core.step(odo, r, float(t))
        return PoseEstimate(e.t, np.array(e.mean), np.array(e.cov), np.array(e.pf_mean),
                            e.particles, e.refined, e.health, e.likelihood, e.agreement,
                            e.injected, np.array(e.modes).reshape(-1, 4))

    def particles(self) -> np.ndarray:
        return np.asarray(self._core.particles())

    def run(self, data: SensorData, *, start: np.ndarray | None = None) -> list[PoseEstimate]:
        """Localize a whole recording: tracking from ``start`` (or global if None)."""
        from soundmap.progress import progress

        if start is not None:
            self.init_pose(start)
        else:
            self.init_global()
        first = np.asarray(start, dtype=float) if start is not None else np.full(3, np.nan)
        out = [PoseEstimate(float(data.t[0]), first.copy(), np.eye(3), first.copy(), 0, False,
                            "tracking" if start is not None else "lost")]
        for k in progress(range(1, len(data.t)), desc="localize", unit="step"):
            out.append(self.step(data.odometry[k], data.scans[k], float(data.t[k])))
        return out


def simulate_sensors(map: OccupancyMap, poses: Poses | np.ndarray,
                     config: LocalizationConfig | None = None, *, seed: int = 0,
                     rate_hz: float | None = None) -> SensorData:
    """Noisy odometry (odom_std_xy, odom_std_phi_deg per step) and laser scans (MRPT
    laserScanSimulator, Gaussian range noise + clutter) along true poses. ``poses`` is a
    soundmap.io.Poses (resampled to ``rate_hz``, default config.rate_hz) or an (N, 3) array taken
    as is (then t = row / rate)."""
    from soundmap import _robot

    cfg = config or LocalizationConfig()
    rate = rate_hz or cfg.rate_hz
    if isinstance(poses, Poses):
        t = np.arange(poses.t[0], poses.t[-1] + 1e-9, 1.0 / rate)
        truth = poses.interpolate(t)
    else:
        truth = np.asarray(poses, dtype=float)
        if truth.ndim != 2 or truth.shape[1] != 3 or len(truth) == 0:
            raise InputError(f"poses must be (N, 3) x, y, theta; got shape {truth.shape}")
        t = np.arange(len(truth)) / rate
    for k in range(0, len(truth), max(1, len(truth) // 200)):
        if not map.is_free(truth[k, 0], truth[k, 1]):
            raise InputError(f"true pose {k} ({truth[k, 0]:.2f}, {truth[k, 1]:.2f}) is not in free "
                             "space of the map")
    odo, scans = _robot.simulate_sensors(map.to_core(), truth, core_config(cfg).laser,
                                        cfg.odom_std_xy, cfg.odom_std_phi_deg, int(seed))
    return SensorData(t, np.asarray(odo), np.asarray(scans), truth)


def pose_errors(estimates: list[PoseEstimate], truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-step position error (m) and absolute heading error (rad)."""
    est = np.array([e.mean for e in estimates])
    pos = np.linalg.norm(est[:, :2] - truth[:, :2], axis=1)
    head = np.abs(np.angle(np.exp(1j * (est[:, 2] - truth[:, 2]))))
    return pos, head
