"""The robot (paper IV-A, IV-B, V-A): occupancy maps, MRPT particle-filter localization, A*/OMPL
planning with curvature-polynomial trajectories, and simulated odometry + laser."""

from soundmap.robot.localization import (
    ParticleFilterLocalizer,
    PoseEstimate,
    SensorData,
    pose_errors,
    simulate_sensors,
)
from soundmap.robot.maps import OccupancyMap, load_map, save_map
from soundmap.robot.planning import Trajectory, plan_trajectory

__all__ = [
    "OccupancyMap",
    "load_map",
    "save_map",
    "ParticleFilterLocalizer",
    "PoseEstimate",
    "SensorData",
    "simulate_sensors",
    "pose_errors",
    "Trajectory",
    "plan_trajectory",
]
