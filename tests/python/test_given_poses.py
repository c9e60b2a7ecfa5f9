"""Given poses (soundmap.pipeline.GivenPoses over the C++ PoseTrack): the same numbers as numpy's
np.unwrap + np.interp, bit for bit, so runs with a poses file are unchanged by the move to C++."""

import math

import numpy as np
import pytest

from soundmap import InputError
from soundmap.io.poses import Poses
from soundmap.pipeline import GivenPoses


def test_given_poses_match_numpy_interp_bit_for_bit():
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.005, 0.2, 400))
    theta = np.angle(np.exp(1j * np.cumsum(rng.normal(0, 0.8, 400))))  # wraps often
    x, y = rng.normal(0, 3, 400), rng.normal(0, 3, 400)
    g = GivenPoses(Poses(t=t, x=x, y=y, theta=theta))
    un = np.unwrap(theta)
    for q in np.concatenate([rng.uniform(t[0], t[-1], 500), t[:20], [t[-1]]]):
        want = (float(np.interp(q, t, x)), float(np.interp(q, t, y)),
                math.remainder(float(np.interp(q, t, un)), 2 * math.pi))
        assert g.pose_at(float(q)) == want


def test_a_frame_outside_the_poses_names_both_spans():
    g = GivenPoses(Poses(t=np.array([0.0, 1.0]), x=np.zeros(2), y=np.zeros(2),
                         theta=np.zeros(2)))
    with pytest.raises(InputError, match=r"poses cover t = 0\.000\.\.1\.000 s but a frame needs "
                       r"t = 1\.500 s"):
        g.pose_at(1.5)
