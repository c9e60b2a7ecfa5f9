"""The MRPT particle filter is repeatable within one process: MRPT draws from one process-wide
generator, and its normal distribution keeps the second value of a Box-Muller pair across
reseeding unless it is reset (localization.cpp)."""

import numpy as np

from soundmap.config import Config
from soundmap.robot import OccupancyMap, ParticleFilterLocalizer, simulate_sensors


def test_two_filters_with_one_seed_give_the_same_poses():
    cfg = Config()
    occ = OccupancyMap.load("paper_room")
    t = np.arange(0.0, 6.0, 0.1)
    from soundmap.io.poses import Poses

    truth = Poses(t, -3.0 + 0.4 * t, np.full_like(t, -1.0), np.zeros_like(t))
    data = simulate_sensors(occ, truth, cfg.localization, seed=3)
    runs = []
    for k in range(2):
        if k == 1:  # an odd number of normal draws in between (333 particles x 3), as another
            # filter of the same process may make
            import dataclasses

            odd = dataclasses.replace(cfg.localization, min_particles=333)
            ParticleFilterLocalizer(occ, odd).init_pose(data.truth[0])
        loc = ParticleFilterLocalizer(occ, cfg.localization)
        loc.init_pose(data.truth[0])
        runs.append(np.array([loc.step(np.asarray(data.odometry[i], float),
                                       np.asarray(data.scans[i], float), float(data.t[i])).mean
                              for i in range(1, len(t))]))
    assert np.array_equal(runs[0], runs[1])
